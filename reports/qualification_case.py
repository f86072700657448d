"""The ISO 26262-8 §11 case of a V&V report, decided on the results: which tool requirement
(TR-n) is evidenced, which use case is qualified, what the abnormal-operation tests say.

Nothing here takes a status from the qualification data: each evidence reference of a tool
requirement (``check:``, ``test:``, ``req:``, ``regression``, ``config:``, ``result:``, see
``docs/qualification.toml``) is looked up in what the report has — the ``scmil validate``
checks, the ``--tests`` JUnit (pytest's), the verdicts, the regression, the configuration index
and the files of the results folder — and is ``pass``, ``fail``, ``partial`` or ``absent``. A
tool requirement is *evidenced* when all its references pass, *failed* when one fails, else
*not evidenced* / *partly evidenced*; a use case is *qualified* only when every tool requirement
it relies on is evidenced (*with restrictions* while a known anomaly affects it).
"""

from __future__ import annotations

import fnmatch
import json
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.inputs import sha256_file
from reports.config_index import ConfigIndex
from reports.evidence import Check, Evidence, rel_link, shown_path
from reports.qualification import Anomaly, Malfunction, Qualification, ToolRequirement, UseCase

#: the abnormal-operation JUnit the report picks up when --tests is not given
DEFAULT_TESTS = "tests.xml"
NOT_RUN = "not run for this report"
_CHECK_FMU_ROW = re.compile(r"<tr class='(ok|warn|fail|skip)'>")


class PytestJunitError(UserError):
    """The --tests JUnit file is missing or not a JUnit report."""


# --- the --tests JUnit (pytest) ---------------------------------------------------------------


@dataclass(frozen=True)
class PytestCase:
    file: str  # repository path of the test module, e.g. tests/bad_inputs/test_bad_scenario.py
    name: str
    status: str  # pass | fail | error | skipped
    message: str = ""


@dataclass
class SuiteTally:
    file: str
    tests: int = 0
    failures: int = 0
    errors: int = 0
    skipped: int = 0

    @property
    def passed(self) -> int:
        return self.tests - self.failures - self.errors - self.skipped


@dataclass
class PytestEvidence:
    """A pytest JUnit file: its tally overall and per test module, its SHA-256."""

    path: str  # as the report shows it
    link: str  # relative to the report
    sha256: str
    cases: list[PytestCase]
    timestamp: str = ""
    hostname: str = ""
    time_s: float | None = None

    @property
    def total(self) -> SuiteTally:
        t = SuiteTally("all")
        for s in self.suites:
            t.tests += s.tests
            t.failures += s.failures
            t.errors += s.errors
            t.skipped += s.skipped
        return t

    @property
    def suites(self) -> list[SuiteTally]:
        by: dict[str, SuiteTally] = {}
        for c in self.cases:
            t = by.setdefault(c.file, SuiteTally(c.file))
            t.tests += 1
            t.failures += c.status == "fail"
            t.errors += c.status == "error"
            t.skipped += c.status == "skipped"
        return sorted(by.values(), key=lambda t: t.file)

    @property
    def skipped(self) -> list[PytestCase]:
        return [c for c in self.cases if c.status == "skipped"]

    def split(self, paths: Iterable[str]) -> tuple[list[SuiteTally], SuiteTally | None]:
        """(the modules under ``paths``, one tally of every other module or None): a whole
        ``make test`` JUnit shows the suites the tool requirements name, the rest summed."""
        want = [p.rstrip("/") for p in paths]
        named, rest = [], SuiteTally("other test modules")
        for t in self.suites:
            if any(t.file == w or t.file.startswith(w + "/") for w in want):
                named.append(t)
            else:
                for k in ("tests", "failures", "errors", "skipped"):
                    setattr(rest, k, getattr(rest, k) + getattr(t, k))
        return named, (rest if rest.tests else None)

    def status_for(self, path: str) -> tuple[str, str]:
        """(status, text) of the test file or folder ``path`` (repository-relative)."""
        folder = path.endswith("/")
        want = path.rstrip("/")
        cases = [c for c in self.cases
                 if (c.file.startswith(want + "/") if folder else c.file == want)]
        if not cases:
            return "absent", f"not in the JUnit {self.path}"
        bad = [c for c in cases if c.status in ("fail", "error")]
        skipped = sum(c.status == "skipped" for c in cases)
        passed = len(cases) - len(bad) - skipped
        text = f"{passed} passed, {len(bad)} failed, {skipped} skipped of {len(cases)}"
        if bad:
            return "fail", text + " (" + ", ".join(c.name for c in bad[:3]) + ")"
        return ("pass" if passed else "absent"), text


def _module_file(classname: str, file_attr: str | None) -> str:
    """tests.bad_inputs.test_bad_cli_options(.Class) -> tests/bad_inputs/test_bad_cli_options.py
    (pytest's JUnit names a case by the dotted module path and class)."""
    if file_attr:
        return file_attr
    parts = classname.split(".")
    for i in range(len(parts), 0, -1):
        if parts[i - 1].startswith("test"):
            return "/".join(parts[:i]) + ".py"
    return "/".join(parts) + ".py"


def load_tests(path: str | Path | None, results_dir: Path, out_dir: Path
               ) -> PytestEvidence | None:
    """The abnormal-operation JUnit: ``path`` (``--tests``), else ``RESULTS/tests.xml`` when
    there; None when neither is given (the chapter says "not run for this report")."""
    if path is None:
        cand = results_dir / DEFAULT_TESTS
        if not cand.is_file():
            return None
        path = cand
    path = Path(path)
    if not path.is_file():
        raise PytestJunitError("JUnit file not found (pytest --junitxml FILE writes it)",
                              where=str(path))
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise PytestJunitError(f"not valid XML ({exc})", where=str(path)) from None
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    if root.tag not in ("testsuite", "testsuites") or not suites:
        raise PytestJunitError("not a JUnit report (no <testsuite>)", where=str(path))
    cases = []
    for case in root.iter("testcase"):
        status, msg = "pass", ""
        for tag, word in (("failure", "fail"), ("error", "error"), ("skipped", "skipped")):
            el = case.find(tag)
            if el is not None:
                status, msg = word, str(el.get("message") or (el.text or "").strip())
                break
        cases.append(PytestCase(_module_file(str(case.get("classname", "")), case.get("file")),
                              str(case.get("name", "")), status, msg))
    first = suites[0]
    times = [float(s.get("time")) for s in suites if _is_number(s.get("time"))]
    return PytestEvidence(path=shown_path(path, out_dir), link=rel_link(path, out_dir),
                        sha256=sha256_file(path), cases=cases,
                        timestamp=str(first.get("timestamp") or ""),
                        hostname=str(first.get("hostname") or ""),
                        time_s=sum(times) if times else None)


def _is_number(text: str | None) -> bool:
    try:
        return text is not None and math.isfinite(float(text))
    except ValueError:
        return False


# --- evidence of a tool requirement -----------------------------------------------------------


@dataclass(frozen=True)
class RefStatus:
    ref: str
    status: str  # pass | fail | partial | absent
    text: str


@dataclass
class TRStatus:
    req: ToolRequirement
    refs: list[RefStatus]
    also: list[RefStatus] = field(default_factory=list)  # verified_by, in the --tests JUnit

    @property
    def status(self) -> str:
        """evidenced | failed | partly evidenced | not evidenced"""
        st = [r.status for r in self.refs]
        if "fail" in st or any(r.status == "fail" for r in self.also):
            return "failed"
        if st and all(s == "pass" for s in st):
            return "evidenced"
        return "partly evidenced" if "pass" in st or "partial" in st else "not evidenced"

    @property
    def why(self) -> str:
        """The references that keep it from being evidenced."""
        return "; ".join(f"{r.ref}: {r.text}" for r in (*self.refs, *self.also)
                         if r.status == "fail" or (r.status != "pass" and r in self.refs))


@dataclass
class ResultFile:
    """A file of the results folder that evidences UC-3 / UC-4, with what it says."""

    kind: str
    path: str
    sha256: str
    status: str
    text: str


@dataclass
class Sources:
    """What the evidence references are looked up in."""

    validation: Evidence
    regression: Evidence
    tests: PytestEvidence | None
    rows: Mapping[str, Sequence[Any]]  # scenario label -> trace rows (id, status, deviation)
    runs: Mapping[str, Mapping[str, Any]]  # scenario label -> run.json
    statuses: Mapping[str, str]  # scenario label -> scenario status
    config: ConfigIndex | None
    result_files: list[ResultFile] = field(default_factory=list)


def _check_ref(pattern: str, checks: Iterable[Check], ref: str) -> RefStatus:
    hit = [c for c in checks if fnmatch.fnmatchcase(c.id, pattern)]
    if not hit:
        return RefStatus(ref, "absent", "no such scmil validate check in these results")
    bad = [c.id for c in hit if c.status == "fail"]
    na = [c.id for c in hit if c.status not in ("pass", "fail")]
    ok = len(hit) - len(bad) - len(na)
    text = f"{ok} of {len(hit)} checks pass"
    if bad:
        return RefStatus(ref, "fail", text + f" (failed: {', '.join(bad)})")
    if na:
        return RefStatus(ref, "partial" if ok else "absent", text + f" (n/a: {', '.join(na)})")
    return RefStatus(ref, "pass", text)


def _req_ref(rid: str, rows: Mapping[str, Sequence[Any]], ref: str) -> RefStatus:
    for label, rs in rows.items():
        for r in rs:
            if r.id != rid:
                continue
            st = str(r.status)
            if st == "pass":
                return RefStatus(ref, "pass", f"{rid} ({label}): PASS")
            if st == "deviation":
                return RefStatus(ref, "pass", f"{rid} ({label}): accepted deviation "
                                              f"{getattr(r, 'deviation', '')}".rstrip())
            return RefStatus(ref, "fail", f"{rid} ({label}): {st.upper()}")
    return RefStatus(ref, "absent", f"{rid}: not judged in these results")


def _result_ref(kind: str, files: Sequence[ResultFile], ref: str) -> RefStatus:
    hit = [f for f in files if f.kind == kind]
    if not hit:
        what = {"check-fmu": "no scmil check-fmu report (check-fmu-*.html)",
                "foreign-vehicle-run": "no run with a vehicle FMU not built by this project",
                "bench-hil": "no scmil bench hil --json output"}[kind]
        return RefStatus(ref, "absent", f"{what} in the results folder")
    text = "; ".join(f"{f.path}: {f.text}" for f in hit)
    if any(f.status == "fail" for f in hit):
        return RefStatus(ref, "fail", text)
    return RefStatus(ref, "pass", text)


def resolve(ref: str, src: Sources) -> RefStatus:
    """One evidence reference of a tool requirement, looked up in ``src``."""
    kind, _, arg = ref.partition(":")
    if kind == "check":
        if src.validation.status == "n/a" and not src.validation.checks:
            return RefStatus(ref, "absent", "no scmil validate report")
        return _check_ref(arg, src.validation.checks, ref)
    if kind == "test":
        if src.tests is None:
            return RefStatus(ref, "absent", f"tests {NOT_RUN} (no --tests JUnit)")
        st, text = src.tests.status_for(arg)
        return RefStatus(ref, st, text)
    if kind == "req":
        return _req_ref(arg, src.rows, ref)
    if kind == "regression":
        ev = src.regression
        if ev.status == "n/a":
            return RefStatus(ref, "absent", "no scmil regress verdicts")
        c = ev.counts
        return RefStatus(ref, "pass" if ev.status == "pass" else "fail",
                         f"regression: {c['pass']} signals inside their tubes, {c['fail']} "
                         "outside")
    if kind == "config":
        if src.config is None:
            return RefStatus(ref, "absent", "no configuration index")
        st, text = src.config.fmu_check if arg == "fmu-hashes" else src.config.version_check
        return RefStatus(ref, st, text)
    return _result_ref(arg, src.result_files, ref)


# --- UC-3 / UC-4 evidence: files of the results folder --------------------------------------


def _built_here(path: str) -> bool:
    return Path(path).as_posix().startswith("fmus/build/")


def find_result_files(results_dir: Path, out_dir: Path, runs: Mapping[str, Mapping[str, Any]],
                      statuses: Mapping[str, str]) -> list[ResultFile]:
    """check-fmu reports, runs with a vehicle FMU not built here, bench hil JSON outputs."""
    out: list[ResultFile] = []
    for p in sorted(results_dir.rglob("check-fmu*.html")):
        levels = _CHECK_FMU_ROW.findall(p.read_text(encoding="utf-8", errors="replace"))
        n = {k: levels.count(k) for k in ("ok", "warn", "fail", "skip")}
        out.append(ResultFile("check-fmu", shown_path(p, out_dir), sha256_file(p),
                              "fail" if n["fail"] or not levels else "pass",
                              f"{n['ok']} ok, {n['warn']} warnings, {n['fail']} failed, "
                              f"{n['skip']} skipped"))
    for label, run in runs.items():
        veh = (run.get("fmus") or {}).get("Vehicle")
        if not isinstance(veh, Mapping) or _built_here(str(veh.get("path", ""))):
            continue
        st = statuses.get(label, "fail")
        ok = st in ("pass", "accepted") and run.get("completed", True) is not False
        out.append(ResultFile("foreign-vehicle-run", f"{label}: {veh.get('path')}",
                              str(veh.get("sha256", "")), "pass" if ok else "fail",
                              f"vehicle FMU {veh.get('path')} ran {label}: scenario "
                              f"{st.upper()}"))
    # runs one level deeper (e.g. RESULTS/uc3/<stem>/, written by `make run`): a third-party
    # vehicle FMU through a scenario, judged by the one judge (their metrics.json status)
    for run_path in sorted(results_dir.glob("*/*/run.json")):
        try:
            run = json.loads(run_path.read_text(encoding="utf-8"))
            status = json.loads((run_path.parent / "metrics.json").read_text(
                encoding="utf-8")).get("status", "fail")
        except (OSError, ValueError):
            continue
        veh = (run.get("fmus") or {}).get("Vehicle") if isinstance(run, dict) else None
        if not isinstance(veh, Mapping) or _built_here(str(veh.get("path", ""))):
            continue
        ok = status in ("pass", "accepted") and run.get("completed", True) is not False
        label = shown_path(run_path.parent, out_dir)
        out.append(ResultFile("foreign-vehicle-run", f"{label}: {veh.get('path')}",
                              str(veh.get("sha256", "")), "pass" if ok else "fail",
                              f"vehicle FMU {veh.get('path')} ran {label}: scenario "
                              f"{str(status).upper()}"))
    for p in sorted(results_dir.rglob("*.json")):
        if p.stat().st_size > 1_000_000 or p.name in ("metrics.json", "run.json"):
            continue
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and {"lateness_ms", "rtt_ms", "miss_rate"} <= data.keys():
            out.append(_bench_hil(p, data, out_dir))
    return out


def _bench_hil(path: Path, data: Mapping[str, Any], out_dir: Path) -> ResultFile:
    # the goals come with the figures (`scmil bench hil --json` writes them): reports does not
    # import the harness
    try:
        goals = data["goals"]
        lat, rtt, miss = (float(data["lateness_ms"]["p99"]), float(data["rtt_ms"]["p99"]),
                          float(data["miss_rate"]))
        goal = {k: float(goals[k]) for k in ("lateness_p99_ms", "miss_rate", "rtt_p99_ms")}
    except (KeyError, TypeError, ValueError):
        return ResultFile("bench-hil", shown_path(path, out_dir), sha256_file(path), "fail",
                          "not a scmil bench hil output (lateness / round trip / goals "
                          "unreadable)")
    ok = (lat <= goal["lateness_p99_ms"] and miss <= goal["miss_rate"]
          and rtt <= goal["rtt_p99_ms"])
    fault = data.get("fault") or {}
    zero = fault.get("zero_ms") if isinstance(fault, Mapping) else None
    if zero is None:
        ok = False
    text = (f"lateness p99 {lat:.3g} ms (goal ≤ {goal['lateness_p99_ms']:g}), misses "
            f"{100 * miss:.3g} % (≤ {100 * goal['miss_rate']:g} %), round trip p99 {rtt:.3g} "
            f"ms (≤ {goal['rtt_p99_ms']:g}), assist zero "
            + (f"{float(zero):.0f} ms after the wheel was lost" if zero is not None
               else "not measured"))
    return ResultFile("bench-hil", shown_path(path, out_dir), sha256_file(path),
                      "pass" if ok else "fail", text)


# --- the chapter ------------------------------------------------------------------------------


@dataclass
class UseCaseStatus:
    uc: UseCase
    status: str  # qualified | qualified with restrictions | not qualified
    reason: str
    trs: list[TRStatus]
    anomalies: list[Anomaly]
    short: str = ""  # the reason in one line (page 1)


@dataclass
class MalfunctionStatus:
    mf: Malfunction
    status: str  # "detection evidenced" | "detection not evidenced" | "detection failed"
    trs: list[TRStatus]


@dataclass
class Chapter:
    qual: Qualification
    trs: list[TRStatus]
    use_cases: list[UseCaseStatus]
    malfunctions: list[MalfunctionStatus]
    tests: PytestEvidence | None
    tally: dict[str, dict[str, int]]
    result_files: list[ResultFile]
    environment_ids: list[str]
    families: list[dict[str, Any]] = field(default_factory=list)

    @property
    def abnormal(self) -> list[TRStatus]:
        return [t for t in self.trs if t.req.abnormal_operation]

    @property
    def test_modules(self) -> tuple[list[SuiteTally], SuiteTally | None]:
        """The --tests JUnit's modules that a tool requirement names, and the rest summed."""
        if self.tests is None:
            return [], None
        paths = [r.partition(":")[2] for t in self.trs
                 for r in (*t.req.evidence, *t.req.verified_by) if r.startswith("test:")]
        return self.tests.split(paths)

    def use_case(self, uc_id: str) -> UseCaseStatus:
        return next(u for u in self.use_cases if u.uc.id == uc_id)

    def to_dict(self) -> dict[str, Any]:
        return {
            "use_cases": {u.uc.id: {"status": u.status, "reason": u.reason, "summary": u.short,
                                    "tcl": u.uc.tcl,
                                    "requirements": [t.req.id for t in u.trs],
                                    "anomalies": [a.id for a in u.anomalies]}
                          for u in self.use_cases},
            "tool_requirements": {t.req.id: {"status": t.status, "evidence": [
                {"ref": r.ref, "status": r.status, "text": r.text} for r in t.refs],
                "verified_by": [{"ref": r.ref, "status": r.status, "text": r.text}
                                for r in t.also]} for t in self.trs},
            "malfunctions": {m.mf.id: m.status for m in self.malfunctions},
            "validation_tally": self.tally,
            "abnormal_operation": None if self.tests is None else {
                "file": self.tests.path, "sha256": self.tests.sha256,
                "tests": self.tests.total.tests, "failures": self.tests.total.failures,
                "errors": self.tests.total.errors, "skipped": self.tests.total.skipped,
                "suites": {s.file: {"tests": s.tests, "failures": s.failures,
                                    "errors": s.errors, "skipped": s.skipped}
                           for s in self.tests.suites}},
            "result_evidence": [vars(f) for f in self.result_files],
            "known_anomalies": [a.id for a in self.qual.anomalies if a.status == "open"],
        }


def tally(checks: Iterable[Check], environment: Sequence[str]) -> tuple[dict[str, dict[str, int]],
                                                                        list[str]]:
    """Validation checks counted apart: environment (a package or tool is installed) and
    functional (the tool computes what it should)."""
    out = {k: {"pass": 0, "fail": 0, "n/a": 0} for k in ("environment", "functional")}
    env_ids = []
    for c in checks:
        env = any(fnmatch.fnmatchcase(c.id, p) for p in environment)
        if env:
            env_ids.append(c.id)
        bucket = out["environment" if env else "functional"]
        bucket[c.status if c.status in bucket else "n/a"] += 1
    for v in out.values():
        v["total"] = v["pass"] + v["fail"] + v["n/a"]
    return out, env_ids


def _cause(ref: RefStatus, tests: PytestEvidence | None) -> str:
    """What is missing for one reference, in the words of page 1."""
    kind, _, arg = ref.ref.partition(":")
    if kind == "test":
        return f"tests {NOT_RUN}" if tests is None else "tests not in the --tests JUnit"
    if kind == "result":
        return {"check-fmu": "no check-fmu report in the results",
                "foreign-vehicle-run": "no run with a third-party vehicle FMU",
                "bench-hil": "no scmil bench hil output in the results"}[arg]
    return {"check": "scmil validate checks missing", "regression": "no regression verdicts",
            "config": "configuration not identified", "req": "requirement not judged"}[kind]


#: a validation family with more checks than this is summarised (its passing ids in one line)
FAMILY_ROWS = 12


def validation_families(checks: Sequence[Check], environment_ids: Sequence[str]
                        ) -> list[dict[str, Any]]:
    """The validation checks by family (section), environment families marked: the rows to
    show in full (all of a small family, only the non-passing ones of a big family) and the
    passing ids of a big family in one line."""
    out = []
    env = set(environment_ids)
    for group in dict.fromkeys(c.group for c in checks):
        cs = [c for c in checks if c.group == group]
        big = len(cs) > FAMILY_ROWS
        out.append({
            "group": group, "n": len(cs), "environment": all(c.id in env for c in cs),
            "counts": {s: sum(c.status == s for c in cs) for s in ("pass", "fail", "n/a")},
            "rows": [c for c in cs if not big or c.status != "pass"],
            "passed": [c for c in cs if big and c.status == "pass"]})
    return out


def _conclude(trs: list[TRStatus], anomalies: list[Anomaly], tests: PytestEvidence | None
              ) -> tuple[str, str, str]:
    """(status, reason, the reason in one line for page 1)."""
    failed = [t for t in trs if t.status == "failed"]
    missing = [t for t in trs if t.status in ("not evidenced", "partly evidenced")]
    if failed or missing:
        reason = "; ".join([f"{t.req.id} failed: {t.why}" for t in failed]
                           + [f"{t.req.id} {t.status}: {t.why}" for t in missing])
        short = [f"{', '.join(t.req.id for t in failed)} failed"] if failed else []
        causes: dict[str, list[str]] = {}
        for t in missing:
            for r in t.refs:
                if r.status != "pass":
                    ids = causes.setdefault(_cause(r, tests), [])
                    if t.req.id not in ids:
                        ids.append(t.req.id)
        short += [f"{', '.join(ids)} not evidenced: {cause}" for cause, ids in causes.items()]
        return "not qualified", reason, "; ".join(short)
    if anomalies:
        reason = "open known anomalies " + ", ".join(f"{a.id} ({a.title})" for a in anomalies)
        return ("qualified with restrictions", reason,
                f"{', '.join(t.req.id for t in trs)} evidenced; restricted by known anomalies "
                + ", ".join(a.id for a in anomalies))
    reason = f"{', '.join(t.req.id for t in trs)} evidenced"
    return "qualified", reason, reason


def build_chapter(qual: Qualification, src: Sources) -> Chapter:
    trs = [TRStatus(t, [resolve(r, src) for r in t.evidence],
                    [resolve(r, src) for r in t.verified_by if src.tests is not None])
           for t in qual.tool_requirements]
    by = {t.req.id: t for t in trs}
    ucs = []
    for uc in qual.use_cases:
        mine = [by[r] for r in uc.requirements]
        anomalies = [a for a in qual.anomalies if a.status == "open" and uc.id in a.use_cases]
        status, reason, short = _conclude(mine, anomalies, src.tests)
        ucs.append(UseCaseStatus(uc, status, reason, mine, anomalies, short))
    mfs = []
    for mf in qual.malfunctions:
        mine = [by[r] for r in mf.requirements]
        st = [t.status for t in mine]
        mfs.append(MalfunctionStatus(mf, "detection failed" if "failed" in st else
                                     "detection evidenced" if all(s == "evidenced" for s in st)
                                     else "detection not evidenced", mine))
    counts, env_ids = tally(src.validation.checks, qual.environment_checks)
    return Chapter(qual, trs, ucs, mfs, src.tests, counts, src.result_files, env_ids,
                   validation_families(src.validation.checks, env_ids))


# --- page 1 -----------------------------------------------------------------------------------


def controller_result(summary: Mapping[str, Any], uncovered: Sequence[tuple[str, str]] = ()
                      ) -> dict[str, Any]:
    """The controller against its requirements (every kind but the paper's reproduction bands
    and scripted inputs), from the report's summary (the one judge's verdicts); ``uncovered``:
    (id, scenario stem) of the catalogue requirements no scenario judged."""
    rows = [(sc.get("label", stem), r) for stem, sc in summary.get("scenarios", {}).items()
            for r in sc.get("trace", []) if r.get("id") != "RUN"]
    own = [(lab, r) for lab, r in rows if r.get("kind", "functional") not in
           ("reproduction", "input")]
    by = {s: [(lab, r) for lab, r in own if r.get("status") == s]
          for s in ("pass", "fail", "not_evaluable", "deviation")}
    aborted = [sc.get("label", stem) for stem, sc in summary.get("scenarios", {}).items()
               if sc.get("run_error")]
    if by["fail"] or by["not_evaluable"] or aborted:
        status = "fail"
    elif by["deviation"]:
        status = "accepted"
    else:
        status = "pass" if own else "n/a"
    parts = [f"{len(by['pass'])} of {len(own)} met"]
    if by["fail"]:
        parts.append("failed: " + ", ".join(f"{r['id']} ({lab})" for lab, r in by["fail"]))
    if by["not_evaluable"]:
        parts.append("not evaluable: " + ", ".join(r["id"] for _, r in by["not_evaluable"]))
    if by["deviation"]:
        parts.append("accepted deviations: " + ", ".join(
            f"{r['id']} ({r.get('deviation') or '?'})" for _, r in by["deviation"]))
    if aborted:
        parts.append("runs not completed: " + ", ".join(aborted))
    # catalogue requirements not judged: of a scenario that ran (results older than the
    # catalogue: incomplete), or of a scenario not in these results (said, not held against)
    ran = set(summary.get("scenarios", {}))
    stale = [rid for rid, sc in uncovered if sc in ran]
    absent: dict[str, int] = {}
    for _, sc in uncovered:
        if sc not in ran:
            absent[sc] = absent.get(sc, 0) + 1
    if stale:
        parts.append("not judged although their scenario ran: " + ", ".join(stale))
        status = "incomplete" if status in ("pass", "accepted") else status
    if absent:
        parts.append("requirements of scenarios not in these results: " + ", ".join(
            f"{sc} ({n})" for sc, n in absent.items()))
    return {"status": status, "reason": "; ".join(parts), "counts": {
        k: len(v) for k, v in by.items()} | {"total": len(own)}}


def paper_result(counts: Mapping[str, int] | None) -> dict[str, Any]:
    """The controller against the paper: the reproduction table's counts of claims."""
    if not counts or not counts.get("claims"):
        return {"status": "n/a", "reason": "no claim of the paper in these results"}
    c = counts
    parts = [f"{c.get('pass', 0)} of {c['claims']} claims reproduced"]
    for key, word in (("deviation", "not reproduced, accepted deviation"),
                      ("fail", "not reproduced"), ("not_evaluable", "not evaluable"),
                      ("n/a", "not run")):
        if c.get(key):
            parts.append(f"{c[key]} {word}")
    if c.get("inputs"):
        parts.append(f"{c['inputs']} scripted input(s) not counted")
    status = ("fail" if c.get("fail") or c.get("not_evaluable") else
              "incomplete" if c.get("n/a") else "accepted" if c.get("deviation") else "pass")
    return {"status": status, "reason": "; ".join(parts)}
