"""What a Dask worker does for one run: FMUs from the content-hash cache, units reused, no
plots; it returns one result row (and the time series when asked).

FMUs reach a worker as bytes keyed by their SHA-256, in a worker plugin (:class:`FmuCache`)
registered once with the scheduler, which writes each to ``<tmp>/scmil-fmu-cache/<sha>.fmu``
on every worker (also on workers that start later); tasks name FMUs by hash only. The units
stay alive in a per-thread pool between runs: each new run reconfigures their parameters and
resets them with ``fmi2Reset`` (see :func:`harness.scenario.runner.build_system`), so a run
costs the loop plus a few ms.

A run longer than the sweep's ``timeout`` is stopped at the next progress check (status
``aborted``); a run stuck inside an FMU call past ``timeout`` + grace kills its worker process
(a watchdog), which Dask reports and the sweep records as ``crashed`` after its one retry.
"""

from __future__ import annotations

import hashlib
import heapq
import math
import os
import socket
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from distributed import WorkerPlugin

from harness.errors import UserError
from harness.outputs import atomic_path

STATUSES = ("passed", "failed", "aborted", "crashed")
#: extra wall time a stuck run gets past its timeout before the watchdog kills the process
WATCHDOG_GRACE = 30.0

#: how harness.fmi.isolated words the death of an FMU's own process (crash, watchdog, gone)
ISOLATED_FAILURE = ("worker process was killed by signal", "worker process exited with status",
                    "(watchdog; the worker was killed)", "the worker process is gone")
_local = threading.local()
_catalogue: Any = None


class RunTimeout(RuntimeError):
    """The run went past the sweep's per-run timeout."""


def fmu_cache_dir() -> Path:
    d = Path(os.environ.get("SCMIL_FMU_CACHE", Path(tempfile.gettempdir()) / "scmil-fmu-cache"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def cached_fmu(sha: str, blob: bytes) -> Path:
    """The FMU with content hash ``sha`` on this machine (written once, atomically)."""
    path = fmu_cache_dir() / f"{sha}.fmu"
    if path.is_file():
        return path
    if hashlib.sha256(blob).hexdigest() != sha:
        raise RuntimeError(f"FMU bytes do not match their hash {sha[:12]}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(blob)
    return path


class FmuCache(WorkerPlugin):
    """Dask worker plugin carrying the sweep's FMUs (SHA-256 -> bytes): registered once with
    the scheduler, it writes them into every worker's FMU cache at the worker's start, also on
    workers that join or restart later (scattered data would die with the workers holding it).
    """

    def __init__(self, blobs: Mapping[str, bytes]) -> None:
        self.blobs = dict(blobs)
        self.name = "scmil-fmus-" + hashlib.sha256("".join(sorted(blobs)).encode()).hexdigest()[:12]

    def setup(self, worker: Any = None) -> None:
        for sha, blob in self.blobs.items():
            cached_fmu(sha, blob)



def fmu_from_cache(sha: str) -> Path:
    path = fmu_cache_dir() / f"{sha}.fmu"
    if not path.is_file():
        raise RuntimeError(f"FMU {sha[:12]} is not in this worker's cache {path.parent} "
                           "(the FmuCache plugin was not registered)")
    return path


def _pool() -> dict[str, Any]:
    if not hasattr(_local, "pool"):
        _local.pool = {}
    return _local.pool


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def margins(verdicts: list[Any]) -> dict[str, float]:
    """How far each measured value is inside its limit (negative: outside; NaN: not judged)."""
    out = {}
    for v in verdicts:
        m = v.measured
        if m is None or not math.isfinite(m):
            out[v.id] = -math.inf
            continue
        if v.op == "between":
            lo, hi = v.limit
            out[v.id] = min(m - lo, hi - m)
        elif v.op in ("<=", "<"):
            out[v.id] = float(v.limit) - m
        else:
            out[v.id] = m - float(v.limit)
    return out


class Worst:
    """Which time series to keep: failed runs and the ``k`` lowest margins per requirement."""

    def __init__(self, k: int) -> None:
        self.k = k
        self.heaps: dict[str, list[tuple[float, str]]] = {}  # max-heap of (-margin, id)

    def offer(self, run_id: str, margins: Mapping[str, float]) -> bool:
        kept = False
        for req, m in margins.items():
            m = -math.inf if m is None or math.isnan(m) else m
            h = self.heaps.setdefault(req, [])
            if len(h) < self.k:
                heapq.heappush(h, (-m, run_id))
                kept = True
            elif -h[0][0] > m:
                heapq.heapreplace(h, (-m, run_id))
                kept = True
        return kept

    def ids(self) -> set[str]:
        return {rid for h in self.heaps.values() for _, rid in h}


def run_one(task: Mapping[str, Any], fmus: Mapping[str, str]) -> dict[str, Any]:
    """Run one sweep run. ``task``: run_id, index, scenario, values, data, base_path, timeout,
    series (``--keep-series``: all, failed, none, or worst: failed runs and those among the
    ``worst`` smallest margins per requirement this worker thread has seen, a superset of the
    sweep's worst), worst. ``fmus``: model ->
    SHA-256 of its FMU in this machine's cache. Returns the result row (``series`` holds the
    time series or None)."""
    global _catalogue
    from harness.scenario.loader import scenario_from_data
    from harness.scenario.runner import Placement, judge, simulate_scenario

    t_start = time.perf_counter()
    cpu_start = time.thread_time()
    row: dict[str, Any] = {"run_id": task["run_id"], "index": task["index"],
                           "scenario": task["scenario"], "worker": _worker_name()}
    timeout = float(task["timeout"])
    watchdog = threading.Timer(timeout + WATCHDOG_GRACE, os._exit, args=(70,))
    watchdog.daemon = True
    watchdog.start()
    series: dict[str, np.ndarray] = {}
    try:
        if _catalogue is None:
            from reports.requirements import load_catalogue

            _catalogue = load_catalogue()
        paths = {m: fmu_from_cache(sha) for m, sha in fmus.items()}
        sc = scenario_from_data(task["data"], Path(task["base_path"]), _catalogue)

        def check_time(t: float, t_end: float) -> None:
            if time.perf_counter() - t_start > timeout:
                raise RunTimeout(f"run exceeded the sweep's timeout of {timeout:g} s of wall "
                                 f"time at t = {t:.3f} s of {t_end:.3f} s")

        placement = Placement(timeout=float(task.get("fmu_timeout", 10.0)),
                              models=dict(task.get("isolate") or {}))
        series, _built, error, _wall = simulate_scenario(sc, paths, check_time,
                                                         placement=placement, pool=_pool())
        metrics, verdicts, passed = judge(sc, series, complete=error is None, monitor=False,
                                          kinds=tuple(task.get("judge") or ("functional",)))
        row["metrics"] = {k: float(v) for k, v in metrics.items()}
        row["verdicts"] = {v.id: bool(v.passed) for v in verdicts}
        row["margins"] = margins(verdicts)
        row["error"] = error
        # an out-of-process FMU that crashed or hung (its worker process died; this one lives)
        crashed = error is not None and any(w in error for w in ISOLATED_FAILURE)
        row["status"] = ("crashed" if crashed else "aborted" if error
                         else "passed" if passed else "failed")
        row["sim_time"] = float(series["time"][-1]) if len(series.get("time", ())) else 0.0
    except UserError as e:  # e.g. an FMU refused a parameter value of this sample
        row.update(status="aborted", error=str(e), metrics={}, verdicts={}, margins={},
                   sim_time=0.0)
    finally:
        watchdog.cancel()
    row["wall_time"] = time.perf_counter() - t_start
    row["cpu_time"] = time.thread_time() - cpu_start  # this thread only: robust to machine load
    keep = task.get("series", "none")
    failed = row["status"] != "passed"
    if keep == "worst":
        if getattr(_local, "worst_of", None) != task.get("sweep"):  # one heap per sweep call
            _local.worst, _local.worst_of = Worst(int(task.get("worst", 3))), task.get("sweep")
        want = _local.worst.offer(row["run_id"], row["margins"]) or failed
    else:
        want = keep == "all" or (keep == "failed" and failed)
    row["series"] = {k: np.asarray(v) for k, v in series.items()} if want and series else None
    return row
