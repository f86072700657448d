"""Evidence the V&V report embeds: the validation report (``scmil validate``), the regression
verdicts (``scmil regress --junit``) and the files they come from, each with its SHA-256.

Links are relative to the report's folder so the folder can be moved or archived as a whole.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from harness.errors import UserError
from harness.inputs import sha256_file


class EvidenceError(UserError):
    """An evidence file given to the report is missing or malformed."""


def rel_link(path: str | Path, start: str | Path) -> str:
    """``path`` relative to the folder ``start`` (POSIX separators), for links and records."""
    return Path(os.path.relpath(Path(path).resolve(), Path(start).resolve())).as_posix()


REPO = Path(__file__).resolve().parents[1]


def shown_path(path: str | Path, start: str | Path) -> str:
    """How a file the report cites is named: relative to the report's folder when it is
    inside it, relative to the repository for the tool's own files (catalogue, qualification
    data), else as given. Never this machine's absolute location of the repository."""
    p, s = Path(path).resolve(), Path(start).resolve()
    if p.is_relative_to(s):
        return p.relative_to(s).as_posix()
    if p.is_relative_to(REPO):
        return p.relative_to(REPO).as_posix()
    return rel_link(p, s) if not Path(path).is_absolute() else str(path)


@dataclass
class EvidenceFile:
    link: str  # relative to the report's folder
    sha256: str


@dataclass
class Check:
    group: str
    id: str
    text: str
    status: str  # pass | fail | n/a
    measured: str = ""
    limit: str = ""
    reason: str = ""


@dataclass
class Evidence:
    kind: str  # "validation" | "regression"
    status: str  # pass | fail | n/a
    files: list[EvidenceFile] = field(default_factory=list)
    checks: list[Check] = field(default_factory=list)
    note: str = ""
    commit: str | None = None

    @property
    def counts(self) -> dict[str, int]:
        return {s: sum(c.status == s for c in self.checks) for s in ("pass", "fail", "n/a")}

    def by_group(self) -> list[dict[str, object]]:
        """One line per group (scenario): checks passed of total, the passing ones by name,
        the others with their reason: the compact form of long per-signal lists."""
        out: list[dict[str, object]] = []
        for g in dict.fromkeys(c.group for c in self.checks):
            cs = [c for c in self.checks if c.group == g]
            out.append({"group": g, "status": _status(cs), "n": len(cs),
                        "passed": [c.id for c in cs if c.status == "pass"],
                        "other": [c for c in cs if c.status != "pass"]})
        return out


def _status(checks: list[Check]) -> str:
    if any(c.status == "fail" for c in checks):
        return "fail"
    return "pass" if checks and all(c.status == "pass" for c in checks) else "n/a"


def load_validation(path: str | Path | None, results_dir: Path, out_dir: Path) -> Evidence:
    """``scmil validate``'s verdicts: ``path`` (its folder or validation.json), else
    ``RESULTS/validation/``. Not found: an n/a evidence saying how to make it."""
    if path is None:
        cand = results_dir / "validation" / "validation.json"
        if not cand.is_file():
            return Evidence("validation", "n/a", note=(
                f"no validation report found ({rel_link(cand, out_dir)}); run "
                f"'scmil validate --out {results_dir / 'validation'}' before the report"))
        path = cand
    path = Path(path)
    if path.is_dir():
        path = path / "validation.json"
    if not path.is_file():
        raise EvidenceError("validation report not found (scmil validate writes "
                            "validation.json)", where=str(path))
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        checks = [Check(group=str(c["section"]), id=str(c["id"]), text=str(c["text"]),
                        status=str(c["status"]), measured=str(c.get("measured", "")),
                        limit=str(c.get("limit", "")), reason=str(c.get("reason", "")))
                  for c in data["checks"]]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise EvidenceError(f"not a scmil validate summary ({exc})", where=str(path)) from None
    files = [EvidenceFile(rel_link(p, out_dir), sha256_file(p))
             for p in (path.with_name("validation.html"), path, path.with_name("validation.xml"))
             if p.is_file()]
    commit = data.get("git", {}).get("commit") if isinstance(data.get("git"), dict) else None
    commit = commit or next((c.measured for c in checks if c.id == "PROV-GIT"), None)
    return Evidence("validation", _status(checks), files, checks, commit=commit)


def load_regression(path: str | Path | None, results_dir: Path, out_dir: Path) -> Evidence:
    """``scmil regress --junit``'s verdicts: ``path``, else ``RESULTS/regress.xml``."""
    if path is None:
        cand = results_dir / "regress.xml"
        if not cand.is_file():
            return Evidence("regression", "n/a", note=(
                f"no regression verdicts found ({rel_link(cand, out_dir)}); run "
                f"'scmil regress {results_dir} --junit {cand}' before the report"))
        path = cand
    path = Path(path)
    if not path.is_file():
        raise EvidenceError("regression verdicts not found (scmil regress --junit FILE)",
                            where=str(path))
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise EvidenceError(f"not valid XML ({exc})", where=str(path)) from None
    checks = []
    for suite in root.iter("testsuite"):
        group = str(suite.get("name", "")).removeprefix("scmil.regression.").removeprefix(
            "regress.")  # the suite name of scmil regress --junit, today's and the old one
        for case in suite.iter("testcase"):
            bad = case.find("failure")
            if bad is None:
                bad = case.find("error")
            skipped = case.find("skipped") is not None
            msg = bad.get("message", "") if bad is not None else ""
            checks.append(Check(group=group, id=str(case.get("name")), text="inside its tube",
                                status="n/a" if skipped else "fail" if bad is not None
                                else "pass", reason=msg))
    return Evidence("regression", _status(checks),
                    [EvidenceFile(rel_link(path, out_dir), sha256_file(path))], checks)
