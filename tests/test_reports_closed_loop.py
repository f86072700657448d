"""`scmil report` on real `scmil run` output: every requirement the scenarios refer to appears
with the verdict the run recorded, the traceability block carries the run's provenance, the
images decode and the JUnit XML validates."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import lxml.html
import matplotlib.image
import pytest

from harness.commands import run
from harness.scenario import load_scenario
from reports import report
from reports.html import PNG_MAGIC
from reports.junit import validate_junit

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = [REPO / "harness" / "scenario" / "scenarios" / f"{s}.toml"
             for s in ("overtake_high_risk", "overtake_low_risk", "overtake_return")]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    results = tmp_path_factory.mktemp("results")
    with contextlib.redirect_stdout(io.StringIO()):
        run.main([*map(str, SCENARIOS), "--out", str(results), "--no-progress"])
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert report.main([str(results)]) == 0
    return results, buf.getvalue()


def test_every_referenced_requirement_has_its_verdict(rendered: tuple[Path, str]) -> None:
    results, printed = rendered
    assert f"report: {results / 'report.html'}" in printed
    doc = lxml.html.fromstring((results / "report.html").read_text(encoding="utf-8"))
    for path in SCENARIOS:
        sc = load_scenario(path)
        recorded = {v["id"]: v["passed"] for v in json.loads(
            (results / sc.stem / "metrics.json").read_text(encoding="utf-8"))["verdicts"]}
        section = doc.get_element_by_id(sc.stem)
        shown = {}
        for tr in section.xpath(".//table[@class='verdicts']//tr[td]"):
            cells = [c.text_content().strip() for c in tr.xpath("./td")]
            shown[cells[0]] = cells[-1]
        for rid in sc.requirements:
            assert shown[rid] == ("PASS" if recorded[rid] else "FAIL"), rid


def test_traceability_and_images(rendered: tuple[Path, str]) -> None:
    results, _ = rendered
    html = (results / "report.html").read_text(encoding="utf-8")
    doc = lxml.html.fromstring(html)
    for path in SCENARIOS:
        runj = json.loads((results / path.stem / "run.json").read_text(encoding="utf-8"))
        section = lxml.html.tostring(doc.get_element_by_id(path.stem), encoding="unicode")
        assert runj["scenario"]["sha256"] in section
        assert runj["git"]["commit"] in section
        for fmu in runj["fmus"].values():
            assert fmu["sha256"] in section and fmu["guid"] in section
    imgs = doc.xpath("//img")
    assert len(imgs) == 2 * len(SCENARIOS)
    for img in imgs:
        raw = base64.b64decode(img.get("src").split(",", 1)[1], validate=True)
        assert raw.startswith(PNG_MAGIC)
        assert matplotlib.image.imread(io.BytesIO(raw), format="png").std() > 0.01


def test_junit_matches_the_verdicts(rendered: tuple[Path, str]) -> None:
    results, _ = rendered
    validate_junit(results / "junit.xml")
    root = ET.parse(results / "junit.xml").getroot()
    summary = json.loads((results / "summary.json").read_text(encoding="utf-8"))
    for stem, sc in summary["scenarios"].items():
        suite = next(s for s in root.iter("testsuite") if s.get("name") == stem)
        failed = {c.get("name").split(":")[0] for c in suite.iter("testcase")
                  if c.find("failure") is not None}
        assert failed == {v["id"] for v in sc["verdicts"] if not v["passed"]}
