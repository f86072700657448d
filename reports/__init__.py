"""scmil reports: V&V reports, JUnit XML, metrics and regression verdicts from recorded results."""
