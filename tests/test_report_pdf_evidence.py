"""`scmil report --pdf` and the evidence it embeds: the PDF is the same document (its first
page rendered to an image here), the validation and regression verdicts are inside with their
files' hashes, and missing evidence is said, not hidden."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
from pathlib import Path

import lxml.html
import numpy as np
import pytest
from test_reports_synth import make_results

from reports import report
from reports.junit import Case, Suite, write_junit

pdfium = pytest.importorskip("pypdfium2", reason="pypdfium2 renders the PDF pages (test extra)")


def _weasyprint_usable() -> str | None:
    try:
        import weasyprint  # noqa: F401
    except (ImportError, OSError) as exc:  # OSError: the system's Pango is missing
        return f"WeasyPrint not usable here: {exc}"
    return None


@pytest.fixture(scope="module")
def with_evidence(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = make_results(tmp_path_factory.mktemp("results"), ("overtake_low_risk",))
    val = root / "validation"
    val.mkdir()
    (val / "validation.json").write_text(json.dumps({"passed": False, "checks": [
        {"section": "Provenance", "id": "PROV-GIT", "text": "commit recorded", "status": "pass",
         "measured": "fedcba9876543210", "limit": "recorded", "reason": ""},
        {"section": "MPC", "id": "IND-MPC-QP", "text": "QP vs OSQP", "status": "fail",
         "measured": "0.6 N·m", "limit": "≤ 1e-06 N·m", "reason": "measured 0.6"}]}))
    (val / "validation.html").write_text("<html>validation</html>")
    write_junit(root / "regress.xml", [Suite("regress.overtake_low_risk", [
        Case("e_y", "scmil.regress.overtake_low_risk", "pass"),
        Case("LoSA", "scmil.regress.overtake_low_risk", "fail",
             message="FAIL LoSA 3 of 280 samples outside the tube")])])
    return root


def test_pdf_first_page_renders(with_evidence: Path, tmp_path: Path) -> None:
    why = _weasyprint_usable()
    if why:
        pytest.skip(why)
    out = tmp_path / "out"
    with contextlib.redirect_stdout(io.StringIO()):
        assert report.main([str(with_evidence), "--out", str(out), "--pdf",
                            "--revision", "7"]) == 0
    pdf_path = out / "report.pdf"
    assert pdf_path.read_bytes().startswith(b"%PDF-")
    pdf = pdfium.PdfDocument(str(pdf_path))
    try:
        assert len(pdf) >= 5  # title, contents, summary, scenario, ... on pages of their own
        page = pdf[0]
        w, h = page.get_size()
        assert (w, h) == pytest.approx((595.3, 841.9), abs=1.0)  # A4 in points (@page size)
        text = page.get_textpage().get_text_range()
        for needle in ("SCMIL-VVR-01234567", "Tool identification", "Reviewer", "Approval"):
            assert needle in text, needle
        assert "rev" not in text.split("SCMIL-VVR")[0]  # no running header on the title page
        png = tmp_path / "page1.png"
        image = page.render(scale=1.0).to_pil()
        image.save(png)
        assert png.read_bytes().startswith(b"\x89PNG")
        pixels = np.asarray(image.convert("L"), dtype=float)
        assert abs(pixels.shape[0] - h) <= 1 and abs(pixels.shape[1] - w) <= 1
        assert pixels.std() > 10  # ink on the page, not blank
        later = " ".join(pdf[i].get_textpage().get_text_range() for i in range(1, len(pdf)))
        assert "S2 low risk" in later and "rev. 7" in later  # same document, the header
    finally:
        pdf.close()


def test_validation_and_regression_embedded_with_hashes(with_evidence: Path,
                                                       tmp_path: Path) -> None:
    paths = report.write_report(with_evidence, tmp_path / "o")
    doc = lxml.html.fromstring(paths["html"].read_text(encoding="utf-8"))
    val = doc.get_element_by_id("qualification").text_content()
    for name in ("validation.json", "validation.html"):
        p = with_evidence / "validation" / name
        assert hashlib.sha256(p.read_bytes()).hexdigest() in val
    assert "IND-MPC-QP" in val and "measured 0.6" in val
    assert hashlib.sha256((with_evidence / "regress.xml").read_bytes()).hexdigest() in val
    assert "3 of 280 samples outside the tube" in val
    links = {a.get("href") for a in doc.xpath("//section[@id='qualification']//a")}
    assert all(not h.startswith("/") for h in links)  # relative links only
    title = doc.get_element_by_id("title").text_content()
    assert "fedcba9876543210" in title  # the validation run's commit, next to the runs'
    summary = json.loads(paths["summary"].read_text())
    assert summary["evidence"]["validation"]["status"] == "fail"
    assert summary["evidence"]["regression"]["counts"] == {"pass": 1, "fail": 1, "n/a": 0}
    # a failing validation makes the document's verdict FAIL even with every requirement met
    badge = doc.xpath("//section[@id='summary']/h2/span")[0].text_content()
    assert badge == "FAIL"


def test_missing_evidence_is_said(tmp_path: Path) -> None:
    root = make_results(tmp_path / "r")
    paths = report.write_report(root, tmp_path / "o")
    text = paths["html"].read_text(encoding="utf-8")
    assert "no validation report found" in text and "scmil validate --out" in text
    assert "no regression verdicts found" in text


def test_bad_evidence_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    from harness.commands import cli  # its handler turns a UserError into exit 2

    root = make_results(tmp_path / "r")
    assert cli.main(["report", str(root), "--validation", str(tmp_path / "none")]) == 2
    assert "validation report not found" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[document]\ntitle = 'x'\n")
    assert cli.main(["report", str(root), "--qualification", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("scmil: error: ") and "bad.toml" in err and "id_prefix" in err
