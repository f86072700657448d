"""JUnit XML: one test suite per scenario (or validation group), one test case per requirement.

CI systems (Jenkins, GitLab, GitHub Actions reporters) read this layout; ``schemas/junit.xsd``
is the schema the tests validate against. A failed requirement is a ``<failure>`` whose message
gives measured versus limit; a requirement that could not be judged is ``<skipped>``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

SCHEMA = Path(__file__).with_name("schemas") / "junit.xsd"


@dataclass
class Case:
    name: str
    classname: str
    status: str  # pass | fail | error (could not be run to its end) | n/a
    message: str = ""
    details: str = ""


@dataclass
class Suite:
    name: str
    cases: list[Case]
    properties: dict[str, str] = field(default_factory=dict)


def to_xml(suites: list[Suite], name: str = "scmil") -> ET.ElementTree:
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S")
    root = ET.Element("testsuites", name=name)
    totals = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    for suite in suites:
        n_fail = sum(c.status == "fail" for c in suite.cases)
        n_err = sum(c.status == "error" for c in suite.cases)
        n_skip = sum(c.status == "n/a" for c in suite.cases)
        el = ET.SubElement(root, "testsuite", name=suite.name, tests=str(len(suite.cases)),
                           failures=str(n_fail), errors=str(n_err), skipped=str(n_skip),
                           time="0", timestamp=stamp)
        if suite.properties:
            props = ET.SubElement(el, "properties")
            for k, v in suite.properties.items():
                ET.SubElement(props, "property", name=k, value=str(v))
        for case in suite.cases:
            tc = ET.SubElement(el, "testcase", name=case.name, classname=case.classname,
                               time="0")
            if case.status == "fail":
                f = ET.SubElement(tc, "failure", message=case.message, type="RequirementFailed")
                f.text = case.details or case.message
            elif case.status == "error":
                e = ET.SubElement(tc, "error", message=case.message, type="RunAborted")
                e.text = case.details or case.message
            elif case.status == "n/a":
                ET.SubElement(tc, "skipped", message=case.message)
        totals["tests"] += len(suite.cases)
        totals["failures"] += n_fail
        totals["errors"] += n_err
        totals["skipped"] += n_skip
    root.set("tests", str(totals["tests"]))
    root.set("failures", str(totals["failures"]))
    root.set("errors", str(totals["errors"]))
    root.set("skipped", str(totals["skipped"]))
    root.set("time", "0")
    ET.indent(root)
    return ET.ElementTree(root)


def write_junit(path: str | Path, suites: list[Suite], name: str = "scmil") -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    to_xml(suites, name).write(path, encoding="utf-8", xml_declaration=True)
    return path


def validate_junit(path: str | Path) -> None:
    """Raise ``xmlschema.XMLSchemaValidationError`` when ``path`` does not match the schema."""
    import xmlschema  # test/CI dependency only

    xmlschema.XMLSchema(SCHEMA).validate(str(path))
