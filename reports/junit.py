"""JUnit XML: one test suite per scenario, validation family or regression scenario, one test
case per requirement, check or signal.

CI systems (Jenkins, GitLab, GitHub Actions reporters) read this layout. Every file written
here validates against ``schemas/junit.xsd`` (the common Ant/Surefire layout) and
``schemas/junit-jenkins.xsd`` (what the Jenkins xunit plugin accepts: no ``skipped`` on
``<testsuites>``, plain-decimal times). A failed requirement is a ``<failure>`` whose message
gives the measured value and the limit with their units; a requirement that could not be
evaluated is a ``<failure type="not_evaluable">`` with the reason (never a pass); an accepted
deviation is ``<skipped>`` naming the deviation and its rationale (docs/results-format.md,
"JUnit").

Test names are stable identifiers (the requirement or check ID, the signal), so editing a
requirement's text keeps the test's history in CI; the text, the measured value with its unit
and the limit go into the suite's properties (``<ID>.text``, ``<ID>.measured``,
``<ID>.limit``: the Jenkins schema has no properties on a test case) and into the case's
``system-out``. Each suite carries ``id`` (its index in the file), ``hostname`` and the
``timestamp`` of the run it reports; each case its own measured ``time``.
"""

from __future__ import annotations

import socket
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

SCHEMA = Path(__file__).with_name("schemas") / "junit.xsd"
JENKINS_SCHEMA = Path(__file__).with_name("schemas") / "junit-jenkins.xsd"

#: the value of a ``<case>.time`` property when the case's own duration was not measured
NOT_MEASURED = "not measured"
#: failure ``type`` of a failed requirement / of one that could not be evaluated
REQUIREMENT_FAILED = "RequirementFailed"
NOT_EVALUABLE = "not_evaluable"


@dataclass
class Case:
    name: str
    classname: str
    status: str  # pass | fail | error (could not be run to its end) | n/a (skipped)
    message: str = ""
    details: str = ""
    time: float = 0.0  # s, the case's own measured duration
    properties: dict[str, str] = field(default_factory=dict)  # written as suite properties
    output: str = ""  # system-out (the measured value, for passing cases too)
    failure_type: str = REQUIREMENT_FAILED  # ``type`` of the <failure> (status "fail")


@dataclass
class Suite:
    name: str
    cases: list[Case]
    properties: dict[str, str] = field(default_factory=dict)
    time: float | None = None  # s; None: the sum of the cases' times
    timestamp: str | None = None  # when the suite ran (ISO 8601); None: now
    hostname: str | None = None  # where it ran; None: this machine


def failure_message(measured: str, limit: str, reason: str = "") -> str:
    """``measured 2.434 m/s², required between 4 and 6 m/s²`` (``measured`` and ``limit``
    carry their units), then the reason when it says more than that; the reason alone when
    nothing was measured."""
    if measured in ("", "—"):
        return reason or f"not measured, required {limit}"
    text = f"measured {measured}, required {limit}"
    if reason and not reason.startswith("measured "):  # not a unit-less restatement
        text += f": {reason}"
    return text


def _seconds(t: float) -> str:
    # Surefire time: plain decimal, no exponent; µs resolution (a tube comparison takes µs)
    return f"{max(float(t), 0.0):.6f}"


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
    host = socket.gethostname()
    for index, suite in enumerate(suites):
        n_fail = sum(c.status == "fail" for c in suite.cases)
        n_err = sum(c.status == "error" for c in suite.cases)
        n_skip = sum(c.status == "n/a" for c in suite.cases)
        s_time = suite.time if suite.time is not None else sum(c.time for c in suite.cases)
        el = ET.SubElement(root, "testsuite", name=suite.name, tests=str(len(suite.cases)),
                           failures=str(n_fail), errors=str(n_err), skipped=str(n_skip),
                           time=_seconds(s_time), timestamp=_stamp(suite.timestamp),
                           hostname=suite.hostname or host, id=str(index))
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
                f = ET.SubElement(tc, "failure", message=case.message,
                                  type=case.failure_type)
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


def read_junit(path: str | Path) -> list[Suite]:
    """The suites of a JUnit file (inverse of :func:`write_junit`: case properties come back
    as the suite's ``<case>.<key>`` properties). Raises ``xml.etree.ElementTree.ParseError``."""
    suites = []
    for el in ET.parse(path).getroot().iter("testsuite"):
        cases = []
        for tc in el.findall("testcase"):
            status, message, details, ftype = "pass", "", "", REQUIREMENT_FAILED
            for tag, st in (("failure", "fail"), ("error", "error"), ("skipped", "n/a")):
                node = tc.find(tag)
                if node is not None:
                    status, message = st, node.get("message", "")
                    details, ftype = node.text or "", node.get("type") or ftype
                    break
            out = tc.find("system-out")
            cases.append(Case(name=tc.get("name", ""), classname=tc.get("classname", ""),
                              status=status, message=message, details=details,
                              time=_float(tc.get("time")), failure_type=ftype,
                              output=(out.text or "") if out is not None else ""))
        props = {p.get("name", ""): p.get("value", "") for p in el.iter("property")}
        suites.append(Suite(name=el.get("name", ""), cases=cases, properties=props,
                            time=_float(el.get("time")) if el.get("time") else None,
                            timestamp=el.get("timestamp"), hostname=el.get("hostname")))
    return suites


def _float(text: str | None) -> float:
    try:
        return float((text or "0").replace(",", ""))  # Surefire allows thousands commas
    except ValueError:
        return 0.0


def validate_junit(path: str | Path) -> None:
    """Raise ``xmlschema.XMLSchemaValidationError`` when ``path`` does not match the common
    JUnit schema or the Jenkins xunit one."""
    import xmlschema  # test/CI dependency only

    for schema in (SCHEMA, JENKINS_SCHEMA):
        xmlschema.XMLSchema(schema).validate(str(path))
