"""JUnit XML: one test suite per scenario (or validation group), one test case per requirement.

CI systems (Jenkins, GitLab, GitHub Actions reporters) read this layout. Every file written
here validates against ``schemas/junit.xsd`` (the common Ant/Surefire layout) and
``schemas/junit-jenkins.xsd`` (what the Jenkins xunit plugin accepts: no ``skipped`` on
``<testsuites>``, plain-decimal times). A failed requirement is a ``<failure>`` whose message
gives measured versus limit; a requirement that could not be judged is ``<skipped>``.

Test names are stable identifiers (the requirement ID), so editing a requirement's text keeps
the test's history in CI; the text, the measured value with its unit and the limit go into
the suite's properties (``<ID>.text``, ``<ID>.measured``, ``<ID>.limit``: the Jenkins schema
has no properties on a test case) and into the case's ``system-out``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

SCHEMA = Path(__file__).with_name("schemas") / "junit.xsd"
JENKINS_SCHEMA = Path(__file__).with_name("schemas") / "junit-jenkins.xsd"


@dataclass
class Case:
    name: str
    classname: str
    status: str  # pass | fail | error (could not be run to its end) | n/a
    message: str = ""
    details: str = ""
    time: float = 0.0  # s
    properties: dict[str, str] = field(default_factory=dict)  # written as suite properties
    output: str = ""  # system-out (the measured value, for passing cases too)


@dataclass
class Suite:
    name: str
    cases: list[Case]
    properties: dict[str, str] = field(default_factory=dict)
    time: float | None = None  # s; None: the sum of the cases' times
    timestamp: str | None = None  # when the suite ran (ISO 8601); None: now


def _seconds(t: float) -> str:
    return f"{max(float(t), 0.0):.3f}"  # Surefire time: plain decimal, no exponent


def _stamp(text: str | None) -> str:
    if text:
        try:  # normalise to the Surefire form (no offset): YYYY-MM-DDTHH:MM:SS, in UTC
            dt = datetime.fromisoformat(text.replace("Z", "+00:00"))
            if dt.tzinfo is not None:
                dt = dt.astimezone(UTC)
            return dt.strftime("%Y-%m-%dT%H:%M:%S")
        except ValueError:
            pass
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S")


def to_xml(suites: list[Suite], name: str = "scmil") -> ET.ElementTree:
    root = ET.Element("testsuites", name=name)
    totals = {"tests": 0, "failures": 0, "errors": 0}
    total_time = 0.0
    for suite in suites:
        n_fail = sum(c.status == "fail" for c in suite.cases)
        n_err = sum(c.status == "error" for c in suite.cases)
        n_skip = sum(c.status == "n/a" for c in suite.cases)
        s_time = suite.time if suite.time is not None else sum(c.time for c in suite.cases)
        el = ET.SubElement(root, "testsuite", name=suite.name, tests=str(len(suite.cases)),
                           failures=str(n_fail), errors=str(n_err), skipped=str(n_skip),
                           time=_seconds(s_time), timestamp=_stamp(suite.timestamp))
        props = dict(suite.properties)
        for case in suite.cases:
            props.update({f"{case.name}.{k}": v for k, v in case.properties.items()})
        if props:
            pel = ET.SubElement(el, "properties")
            for k, v in props.items():
                ET.SubElement(pel, "property", name=k, value=str(v))
        for case in suite.cases:
            tc = ET.SubElement(el, "testcase", name=case.name, classname=case.classname,
                               time=_seconds(case.time))
            if case.status == "fail":
                f = ET.SubElement(tc, "failure", message=case.message, type="RequirementFailed")
                f.text = case.details or case.message
            elif case.status == "error":
                e = ET.SubElement(tc, "error", message=case.message, type="RunAborted")
                e.text = case.details or case.message
            elif case.status == "n/a":
                ET.SubElement(tc, "skipped", message=case.message)
            if case.output:
                ET.SubElement(tc, "system-out").text = case.output
        totals["tests"] += len(suite.cases)
        totals["failures"] += n_fail
        totals["errors"] += n_err
        total_time += s_time
    for k, v in totals.items():
        root.set(k, str(v))
    root.set("time", _seconds(total_time))
    ET.indent(root)
    return ET.ElementTree(root)


def write_junit(path: str | Path, suites: list[Suite], name: str = "scmil") -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    to_xml(suites, name).write(path, encoding="utf-8", xml_declaration=True)
    return path


def validate_junit(path: str | Path) -> None:
    """Raise ``xmlschema.XMLSchemaValidationError`` when ``path`` does not match the common
    JUnit schema or the Jenkins xunit one."""
    import xmlschema  # test/CI dependency only

    for schema in (SCHEMA, JENKINS_SCHEMA):
        xmlschema.XMLSchema(schema).validate(str(path))
