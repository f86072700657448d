"""The results store of a sweep folder: one Parquet row per run, resumable.

```
DIR/sweep.json             the sweep (file, design, parameters, thresholds) and the run count
DIR/sweep.toml             a copy of the sweep file
DIR/runs/part-*.parquet    result rows, written in batches as runs finish (never rewritten
                           except by compaction at the end of a sweep)
DIR/scenarios/<id>.toml    each run's scenario as a plain scenario file (``scmil run`` it)
DIR/series/<id>.parquet    time series kept (failed runs and the worst few per requirement)
```

Columns: ``run_id`` (hash of the run's full scenario tables and FMU contents), ``index``,
``scenario``, ``param.<name>`` (varied values), ``metric.<name>``, ``verdict.<ID>`` (bool,
null when the requirement was not judged), ``margin.<ID>``, ``status`` (passed / failed /
aborted / crashed), ``error``, ``wall_time``, ``cpu_time`` (the run's thread), ``sim_time``,
``worker``. A rerun reads every
part and runs only the ids not there yet.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from harness.errors import UserError
from harness.inputs import read_json
from harness.outputs import OutputLock, atomic_path, atomic_write_text, prepare_out_dir
from reports.sweep_results import read_runs

#: columns that depend on the machine and the moment, not on the run's parameters
TIMING_COLUMNS = ("wall_time", "cpu_time", "worker")
#: time-series columns measured on the clock (computing times of the controller FMU); metrics
#: named after them, and the margins of requirements on those metrics, are timing too
TIMING_SERIES = ("solve_time", "solve_cpu_time", "step_time")


def is_timing_column(column: str, catalogue: Mapping[str, Any] | None = None) -> bool:
    """True for a store column that measures the machine rather than the run (see above)."""
    if column in TIMING_COLUMNS:
        return True
    kind, _, name = column.partition(".")
    if kind == "metric":
        return name.startswith(TIMING_SERIES)
    if kind == "margin":
        if catalogue is None:
            from reports.requirements import load_catalogue

            catalogue = load_catalogue()
        req = catalogue.get(name)
        return req is not None and req.metric.startswith(TIMING_SERIES)
    return False


class StoreError(UserError):
    """A sweep folder that cannot be used (names the folder and the problem)."""


def flatten_row(row: Mapping[str, Any], values: Mapping[str, float]) -> dict[str, Any]:
    out: dict[str, Any] = {k: row.get(k) for k in ("run_id", "index", "scenario")}
    out.update({f"param.{k}": float(v) for k, v in values.items()})
    out.update({f"metric.{k}": v for k, v in (row.get("metrics") or {}).items()})
    out.update({f"verdict.{k}": v for k, v in (row.get("verdicts") or {}).items()})
    out.update({f"margin.{k}": v for k, v in (row.get("margins") or {}).items()})
    for k in ("status", "error", "wall_time", "cpu_time", "sim_time", "worker"):
        out[k] = row.get(k)
    return out


class Store:
    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.runs_dir = self.root / "runs"
        self.series_dir = self.root / "series"
        self.scenario_dir = self.root / "scenarios"

    def check(self, manifest: Mapping[str, Any] | None = None) -> None:
        """Refuse a folder that is a file (or below one), whose ``sweep.json`` cannot be read
        or is not a sweep's manifest, or (``manifest`` given) that holds another sweep or
        another version of this one. Writes nothing."""
        old = self.root / "sweep.json"
        for p in (self.root, *self.root.parents):
            if p.exists():
                if not p.is_dir():
                    raise StoreError("exists and is not a folder" if p == self.root else
                                     f"{p} is a file, not a folder", where=f"--out {self.root}")
                break
        if old.exists() or old.is_symlink():
            # a folder, binary, truncated or non-object sweep.json: one line naming it
            prev = read_json(old, "sweep manifest", StoreError)
            if not isinstance(prev.get("name"), str):
                raise StoreError("not the manifest of a sweep (no \"name\"); this folder was "
                                 "not written by 'scmil sweep' or its manifest is damaged: use "
                                 "another --out folder", where=str(old))
            if manifest is None:
                return
            if prev.get("name") != manifest.get("name"):
                raise StoreError(f"holds the sweep {prev.get('name')!r}, not "
                                 f"{manifest.get('name')!r}: use another --out folder",
                                 where=str(self.root))
            same = {k: v for k, v in prev.items() if k != "file"} == json.loads(json.dumps(
                {k: v for k, v in manifest.items() if k != "file"}))
            if not same:
                changed = sorted(k for k in set(prev) | set(manifest) if k != "file"
                                 and json.dumps(prev.get(k)) != json.dumps(manifest.get(k)))
                raise StoreError(f"holds another version of sweep {prev.get('name')!r} "
                                 f"(changed: {', '.join(changed)}); resuming would mix them: "
                                 "use another --out folder", where=str(self.root))

    def prepare(self, manifest: Mapping[str, Any], spec_text: str) -> None:
        """Check (see :meth:`check`), create the folder (tested writable), take its lock (one
        writer at a time; released by :meth:`close`), write the manifest."""
        self.check(manifest)
        prepare_out_dir(self.root)
        self._lock = OutputLock(self.root)
        self._lock.acquire()
        for d in (self.runs_dir, self.series_dir, self.scenario_dir):
            d.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.root / "sweep.json", json.dumps(manifest, indent=2) + "\n")
        atomic_write_text(self.root / "sweep.toml", spec_text)

    def close(self) -> None:
        """Release the folder's lock."""
        lock = getattr(self, "_lock", None)
        if lock is not None:
            lock.release()
            self._lock = None

    def parts(self) -> list[Path]:
        return sorted(self.runs_dir.glob("part-*.parquet")) if self.runs_dir.is_dir() else []

    def read(self) -> pa.Table | None:
        """Every row recorded so far (see :func:`reports.sweep_results.read_runs`)."""
        return read_runs(self.runs_dir)

    def done_ids(self) -> set[str]:
        t = self.read()
        return set() if t is None else set(t.column("run_id").to_pylist())

    def append(self, rows: Iterable[Mapping[str, Any]]) -> None:
        rows = list(rows)
        if not rows:
            return
        name = f"part-{len(self.parts()):06d}-{uuid.uuid4().hex[:8]}.parquet"
        keys = list(dict.fromkeys(k for r in rows for k in r))  # rows of several scenarios
        table = pa.table({k: [r.get(k) for r in rows] for k in keys})  # differ in columns
        _write_table(self.runs_dir / name, table)

    def compact(self) -> None:
        """Every part into one, rows in index order (the sweep's order, whatever the workers)."""
        parts = self.parts()
        table = self.read()
        if table is None or len(parts) <= 1 and _sorted(table):
            return
        final = self.runs_dir / "part-000000-all.parquet"
        _write_table(final, table.sort_by("index"))  # a kill before the unlinks: rows dedup
        for p in parts:
            if p != final:
                p.unlink(missing_ok=True)

    def write_series(self, run_id: str, series: Mapping[str, Any]) -> Path:
        path = self.series_dir / f"{run_id}.parquet"
        _write_table(path, pa.table({k: pa.array(v) for k, v in series.items()}))
        return path

    def drop_series(self, run_id: str) -> None:
        (self.series_dir / f"{run_id}.parquet").unlink(missing_ok=True)

    def kept_series(self) -> set[str]:
        return {p.stem for p in self.series_dir.glob("*.parquet")} if self.series_dir.is_dir() \
            else set()


def _sorted(table: pa.Table) -> bool:
    idx = table.column("index").to_pylist()
    return idx == sorted(idx)


def _write_table(path: Path, table: pa.Table) -> None:
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
