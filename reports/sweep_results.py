"""Reading a sweep folder (written by ``scmil sweep``; layout in :mod:`harness.sweep.store`).

The reader lives here, with the reports, because reports never import the harness that runs
sweeps; the sweep's own store uses :func:`read_runs` too.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from harness.errors import UserError


class SweepResultsError(UserError):
    """A sweep folder that cannot be reported (names the folder or file and the problem)."""


def is_sweep(folder: str | Path) -> bool:
    return (Path(folder) / "sweep.json").is_file()


def read_runs(runs_dir: str | Path) -> pa.Table | None:
    """Every row of ``runs_dir/part-*.parquet`` (schemas unified; a run id recorded twice counts
    once; a part cut short by a kill is skipped: its runs simply run again)."""
    runs_dir = Path(runs_dir)
    tables = []
    for p in sorted(runs_dir.glob("part-*.parquet")) if runs_dir.is_dir() else []:
        try:
            tables.append(pq.read_table(p))
        except (OSError, pa.ArrowInvalid):
            continue
    if not tables:
        return None
    table = pa.concat_tables(tables, promote_options="default")
    ids = table.column("run_id").to_pylist()
    seen: set[str] = set()
    keep = [i for i, r in enumerate(ids) if not (r in seen or seen.add(r))]
    return table.take(keep) if len(keep) != len(ids) else table


@dataclass
class SweepResults:
    folder: Path
    manifest: dict[str, Any]
    rows: list[dict[str, Any]]  # one per run, in index order
    series: set[str]  # run ids with a kept time series

    @property
    def params(self) -> list[dict[str, Any]]:
        return list(self.manifest.get("params", []))


def load_sweep_results(folder: str | Path) -> SweepResults:
    folder = Path(folder)
    try:
        manifest = json.loads((folder / "sweep.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepResultsError("no sweep.json: not a sweep folder", where=str(folder)) from None
    except json.JSONDecodeError as e:
        raise SweepResultsError(f"sweep.json is not valid JSON: {e}", where=str(folder)) from None
    table = read_runs(folder / "runs")
    if table is None:
        raise SweepResultsError("no runs recorded yet (runs/part-*.parquet)", where=str(folder))
    rows = sorted(table.to_pylist(), key=lambda r: r["index"])
    series_dir = folder / "series"
    series = {p.stem for p in series_dir.glob("*.parquet")} if series_dir.is_dir() else set()
    return SweepResults(folder, manifest, rows, series)
