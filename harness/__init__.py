"""scmil harness: units, systems, the co-simulation master, scenarios and the CLI."""
