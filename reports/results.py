"""Loading a results folder written by ``scmil run`` (format in docs/architecture.md).

``DIR/<stem>/{timeseries.csv, metrics.json, run.json}`` per scenario. Everything a report needs
is checked here, once, with errors that name the folder, the file and the key, so a missing or
truncated folder never turns into a half-written report.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.inputs import finite_signals, read_json, sha256_file
from harness.outputs import active_writer
from reports.requirements import (
    DEFAULT_CATALOGUE,
    Requirement,
    Verdict,
    load_catalogue,
    lookup,
)
from reports.timeseries import read_timeseries

REQUIRED_FILES = ("timeseries.csv", "metrics.json", "run.json")
#: signals where inf has a meaning (no vehicle in the left lane: no time to collision); NaN in
#: any signal, inf in any other, fails the scenario
INF_MEANS_NONE = ("ttc_left",)


class ResultsError(UserError):
    """A results folder is missing, incomplete or malformed."""


@dataclass
class ScenarioResult:
    stem: str
    folder: Path
    metrics: dict[str, float]
    #: the verdicts of the one judge, as the run recorded them (metrics.json): every output
    #: shows these; nothing re-judges them
    verdicts: list[Verdict]
    run: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    #: metrics.json ``judged_with`` (catalogue and deviation register hashes, date)
    judged_with: dict[str, Any] | None = None
    #: a non-finite value in the recorded signals (named, with its first time): never a pass
    series_error: str | None = None

    @property
    def timeseries(self) -> Path:
        return self.folder / "timeseries.csv"

    @property
    def run_error(self) -> str | None:
        """Why the run stopped early (run.json ``completed`` false or ``error``), else None."""
        if self.run.get("completed") is False or self.run.get("error"):
            return str(self.run.get("error") or "no reason recorded")
        return self.series_error

    @property
    def recorded(self) -> list[Verdict]:  # the name older callers use
        return self.verdicts

    @property
    def status(self) -> str:
        """``pass`` / ``accepted`` / ``fail`` (:func:`reports.judge.scenario_status`); a run
        that did not complete, or whose series holds a non-finite value, never passes."""
        from reports.judge import scenario_status

        return scenario_status(self.verdicts, self.run_error is None)

    @property
    def passed(self) -> bool:
        """Not failed: every requirement met or covered by an accepted deviation, and the run
        completed (verdicts on a partial time series never make a pass)."""
        return self.status != "fail"


def scenario_folders(results_dir: str | Path) -> list[Path]:
    """Sub-folders of ``results_dir`` that hold a scenario run (any of the result files)."""
    root = Path(results_dir)
    if not root.exists():
        raise ResultsError(f"results folder not found: {root}")
    if not root.is_dir():
        raise ResultsError(f"not a folder: {root}")
    writer = active_writer(root)
    if writer is not None:  # a run is still writing into it: its results are not final
        raise ResultsError(f"is being written by scmil process PID {writer.get('pid')} on host "
                           f"{writer.get('host')} ({writer.get('command', '?')!r}); wait for it "
                           "to finish", where=str(root))
    folders = sorted(p for p in root.iterdir() if p.is_dir() and
                     any((p / f).exists() for f in REQUIRED_FILES))
    if not folders:
        raise ResultsError(f"{root}: no scenario results (expected <scenario>/"
                           f"{{{', '.join(REQUIRED_FILES)}}}; run 'scmil run ... --out {root}')")
    return folders


def _read_json(path: Path) -> dict[str, Any]:
    return read_json(path, "results file", ResultsError)


def _read_metrics(path: Path) -> tuple[dict[str, float], list[Verdict], dict[str, Any] | None]:
    data = _read_json(path)
    for key in ("scenario", "metrics", "verdicts"):
        if key not in data:
            raise ResultsError(f"{path}: missing key {key!r}")
    if not isinstance(data["metrics"], dict):
        raise ResultsError(f"{path}: key 'metrics' must be an object of name: number")
    metrics: dict[str, float] = {}
    for name, value in data["metrics"].items():
        if value is None:
            metrics[name] = math.nan  # JSON has no NaN; the runner writes null
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ResultsError(f"{path}: metrics.{name} is not a number: {value!r}")
        else:
            metrics[name] = float(value)
    if not isinstance(data["verdicts"], list):
        raise ResultsError(f"{path}: key 'verdicts' must be a list")
    verdicts = []
    for i, v in enumerate(data["verdicts"]):
        if not isinstance(v, dict):
            raise ResultsError(f"{path}: verdicts[{i}] is not an object")
        try:
            verdicts.append(Verdict.from_dict(v, where=f"{path}: verdicts[{i}]"))
        except (TypeError, ValueError) as exc:
            raise ResultsError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from None
    jw = data.get("judged_with")
    return metrics, verdicts, jw if isinstance(jw, dict) else None


def load_scenario(folder: str | Path, catalogue: Mapping[str, Requirement] | None = None
                  ) -> ScenarioResult:
    """One scenario folder, checked, with its verdicts judged against ``catalogue``.

    Its verdicts are those the run's judge recorded (nothing is judged again here); an ID the
    catalogue does not know is an error naming the file, and a catalogue entry for this
    scenario that the run did not judge, or a catalogue changed since, is a note.
    """
    folder = Path(folder)
    missing = [f for f in REQUIRED_FILES if not (folder / f).exists()]
    if missing:
        raise ResultsError(f"{folder}: incomplete scenario results, missing "
                           f"{', '.join(missing)} (run interrupted?)")
    series = read_timeseries(folder / "timeseries.csv")  # raises on a truncated/corrupt file
    try:
        finite_signals(series, str(folder / "timeseries.csv"), ResultsError,
                       allow_inf=INF_MEANS_NONE)
        series_error = None
    except ResultsError as exc:
        series_error = str(exc)
    metrics, verdicts, judged_with = _read_metrics(folder / "metrics.json")
    run = _read_json(folder / "run.json")
    cat = load_catalogue() if catalogue is None else catalogue
    try:
        lookup([v.id for v in verdicts], cat)
    except KeyError as exc:
        raise ResultsError(f"{folder / 'metrics.json'}: {exc}") from None
    notes = []
    if run.get("completed") is False or run.get("error"):
        notes.append(f"the run did not complete: {run.get('error') or 'no reason recorded'}; "
                     "no verdict of its partial series is a pass")
    judged = {v.id for v in verdicts}
    missing = [r.id for r in cat.values() if r.scenario == folder.name and r.id not in judged]
    if missing:
        notes.append(f"the catalogue has {', '.join(missing)} for this scenario, which the run "
                     "did not judge (results older than the catalogue): re-run it")
    for v in verdicts:
        req = cat[v.id]
        if req.limit != v.limit or req.op != v.op:
            notes.append(f"{v.id}: judged by the run against {v.limit_text()}; the current "
                         f"catalogue says {req.limit_text()} (the verdict shown is the run's: "
                         "re-run the scenario to judge it with this catalogue)")
    cur = sha256_file(DEFAULT_CATALOGUE)
    if judged_with is None:
        notes.append("metrics.json does not say what it was judged with (results written "
                     "before the one judge): re-run the scenario")
    elif judged_with.get("catalogue_sha256") not in (None, cur):
        notes.append("judged with another version of the requirements catalogue (sha256 "
                     f"{str(judged_with.get('catalogue_sha256'))[:12]}, now {cur[:12]}): "
                     "re-run the scenario to judge it with this one")
    if series_error:
        notes.append(series_error)
    return ScenarioResult(stem=folder.name, folder=folder, metrics=metrics, verdicts=verdicts,
                          run=run, notes=notes, series_error=series_error,
                          judged_with=judged_with)


def load_results(results_dir: str | Path, catalogue: Mapping[str, Requirement] | None = None
                 ) -> list[ScenarioResult]:
    """Every scenario of ``results_dir``, checked (see :func:`load_scenario`)."""
    cat = load_catalogue() if catalogue is None else catalogue
    return [load_scenario(f, cat) for f in scenario_folders(results_dir)]
