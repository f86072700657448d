"""Running a sweep's runs on Dask and recording them as they finish.

The default is an embedded ``dask.distributed.LocalCluster`` on 127.0.0.1, one single-threaded
worker process per core (``workers``); ``scheduler="tcp://HOST:PORT"`` uses an existing cluster
instead (``dask scheduler`` + ``dask worker``, dask-jobqueue, dask-kubernetes: see the README).
The FMUs go to the workers once, as bytes under their SHA-256 (a worker plugin, so workers that
restart or join get them too); a worker never needs the submitting machine's paths.

Each worker thread gets one run at a time, so a worker process that dies (a segfault in an FMU,
the per-run watchdog) takes only its own run with it. That run is submitted once more (on the
embedded cluster, whose scheduler fails such a task at once: ``allowed-failures = 0``; an
external scheduler retries by its own ``distributed.scheduler.allowed-failures``, default 3)
and then recorded as ``crashed``; the other runs go on. Rows are written in batches (every few
seconds), so an interrupted sweep
(Ctrl-C, a kill, a lost scheduler) keeps what finished and the same command resumes it.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.outputs import atomic_write_text
from harness.sweep.spec import Run, SweepSpec
from harness.sweep.store import Store, flatten_row
from harness.sweep.worker import FmuCache, Worst, run_one

KEEP_SERIES = ("failed", "worst", "all", "none")
#: rows are written at least this often (s; SCMIL_SWEEP_FLUSH_SECONDS overrides) or per 50 rows
FLUSH_SECONDS = 2.0
FLUSH_ROWS = 50


class SchedulerError(UserError):
    """The Dask scheduler given with --scheduler cannot be reached."""


@dataclass
class Outcome:
    total: int  # runs of the sweep
    skipped: int  # already in the store (resumed)
    ran: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    wall: float = 0.0
    dashboard: str | None = None
    interrupted: bool = False
    workers: int = 0
    #: client clock (perf_counter) when each run's result arrived, for throughput figures
    finished_at: list[float] = field(default_factory=list)

    @property
    def not_passed(self) -> int:
        return sum(v for k, v in self.counts.items() if k != "passed")


def write_scenarios(spec: SweepSpec, store: Store) -> None:
    """Each run's scenario as a TOML file ``scmil run`` accepts (written once per run id)."""
    import tomli_w

    for run in spec.runs:
        path = store.scenario_dir / f"{run.run_id}.toml"
        if path.is_file():
            continue
        shown = ", ".join(f"{k} = {v:.6g}" for k, v in run.values.items())
        head = (f"# sweep {spec.name!r} ({spec.path.name}), run {run.index} ({run.run_id}):\n"
                f"# scenario {run.scenario} with {shown or 'no varied values'}\n")
        atomic_write_text(path, head + tomli_w.dumps(dict(run.data)))


def _task(run: Run, spec: SweepSpec, keep: str, worst: int, token: str,
          isolate: Mapping[str, bool], fmu_timeout: float) -> dict[str, Any]:
    return {"sweep": token, "isolate": dict(isolate), "fmu_timeout": fmu_timeout,
            "run_id": run.run_id, "index": run.index, "scenario": run.scenario,
            "values": dict(run.values), "data": run.data, "base_path": str(run.base_path),
            "timeout": spec.timeout, "judge": list(spec.judge),
            "series": keep, "worst": worst}


def _crashed(run: Run, exc: BaseException) -> dict[str, Any]:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        text = ("the worker process died running this run (a crash inside an FMU, or a hang "
                "past the timeout), also when retried: " + str(exc))
    else:
        text = f"{type(exc).__name__}: {exc}"
    return {"run_id": run.run_id, "index": run.index, "scenario": run.scenario,
            "status": "crashed", "error": text, "metrics": {}, "verdicts": {}, "margins": {},
            "wall_time": None, "cpu_time": None, "sim_time": 0.0, "worker": None,
            "series": None}


class _Feeder:
    """Submits runs so that each worker thread has one run at a time (as many in flight as the
    cluster has threads, refreshed every second), so a worker that dies takes only its own run
    with it; and on the embedded cluster (``allowed-failures = 0`` there) submits a run whose
    worker died once more before recording it as crashed."""

    def __init__(self, client: Any, runs: list[Run], task: Any, fmus: Mapping[str, Any],
                 retry: bool) -> None:
        from distributed import as_completed

        self.client, self.queue, self.task, self.fmus, self.retry = client, runs, task, fmus, retry
        self.futures: dict[str, Any] = {}  # key -> future in flight
        self.runs: dict[str, tuple[Run, int]] = {}  # key -> (run, attempt)
        self.completed = as_completed()
        self._threads, self._checked = 1, -math.inf
        self._top_up()

    def _limit(self) -> int:
        if time.perf_counter() - self._checked > 1.0:
            self._threads = max(1, sum(self.client.nthreads().values()))
            self._checked = time.perf_counter()
        return self._threads

    def _submit(self, run: Run, attempt: int) -> None:
        key = f"scmil-run-{run.run_id}-{attempt}-{os.getpid()}-{id(self):x}"
        fut = self.client.submit(run_one, self.task(run), self.fmus, key=key, pure=False)
        self.futures[key] = fut
        self.runs[key] = (run, attempt)
        self.completed.add(fut)

    def _top_up(self) -> None:
        while self.queue and len(self.futures) < self._limit():
            self._submit(self.queue.pop(0), 0)

    def result(self, fut: Any) -> tuple[Run, dict[str, Any]] | None:
        from distributed import KilledWorker

        self.futures.pop(fut.key, None)
        run, attempt = self.runs.pop(fut.key)
        try:
            if fut.status == "finished":
                return run, fut.result()
            exc = fut.exception()
            if isinstance(exc, KilledWorker) and self.retry and attempt == 0:
                self._submit(run, 1)
                return None
            return run, _crashed(run, exc)
        finally:
            fut.release()
            self._top_up()


def _client(workers: int | None, scheduler: str | None) -> tuple[Any, Any]:
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:
            raise SchedulerError(f"cannot connect: {e}", where=f"--scheduler {scheduler}") from None
    n = workers or os.cpu_count() or 1
    # a task whose worker dies fails at once (KilledWorker); _Feeder retries it once itself
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


def run_sweep(spec: SweepSpec, out: str | Path, fmu_paths: Mapping[str, Path],
              fmu_hashes: Mapping[str, str], workers: int | None = None,
              scheduler: str | None = None, keep_series: str = "worst", worst: int = 3,
              progress: bool = True, isolate: Mapping[str, bool] | None = None,
              fmu_timeout: float = 10.0) -> Outcome:
    """Run every run of ``spec`` not yet in the store at ``out`` (see the module docstring).
    ``isolate``: model -> run that FMU out of process on the worker (default: none)."""
    store = Store(out)
    manifest = {**spec.manifest(), "fmus": dict(sorted(fmu_hashes.items()))}
    store.check(manifest)
    done = store.done_ids()
    todo: dict[str, Run] = {}
    for r in spec.runs:
        if r.run_id not in done and r.run_id not in todo:
            todo[r.run_id] = r
    unique = len({r.run_id for r in spec.runs})
    outcome = Outcome(total=unique, skipped=unique - len(todo))
    picker = Worst(worst)
    failed_ids: set[str] = set()
    prior = store.read()
    if prior is not None:
        cols = [c for c in prior.column_names if c.startswith("margin.")]
        for rec in prior.select(["run_id", "status", *cols]).to_pylist():
            if rec["status"] != "passed":
                failed_ids.add(rec["run_id"])
            if keep_series == "worst":
                picker.offer(rec["run_id"], {c[7:]: rec[c] for c in cols if rec[c] is not None})
    t0 = time.perf_counter()
    client, cluster = _client(workers, scheduler) if todo else (None, None)
    try:  # the folder is written once the cluster is there
        store.prepare(manifest, spec.path.read_text(encoding="utf-8"))
        write_scenarios(spec, store)
    except BaseException:
        if client is not None:
            client.close()
            if cluster is not None:
                cluster.close()
        raise
    if not todo:
        _finish(store, keep_series, picker)
        store.close()
        return outcome
    bar = None
    pending: list[dict[str, Any]] = []
    last_flush = time.perf_counter()
    flush_s = float(os.environ.get("SCMIL_SWEEP_FLUSH_SECONDS", FLUSH_SECONDS))
    futures: dict[str, Any] = {}
    try:
        outcome.workers = len(client.scheduler_info().get("workers", {}))
        if client.scheduler_info().get("services", {}).get("dashboard"):
            outcome.dashboard = client.dashboard_link
            if progress or scheduler:
                print(f"dask dashboard: {client.dashboard_link}", file=sys.stderr)
        if scheduler:
            print(f"scheduler {scheduler}: {outcome.workers} worker(s)", file=sys.stderr)
        plugin = FmuCache({fmu_hashes[m]: Path(p).read_bytes() for m, p in fmu_paths.items()})
        client.register_plugin(plugin, name=plugin.name)
        fmus = {m: fmu_hashes[m] for m in fmu_paths}
        token = f"{spec.name}-{os.getpid()}-{time.time_ns()}"
        feeder = _Feeder(client, list(todo.values()),
                         lambda r: _task(r, spec, keep_series, worst, token,
                                         isolate or {}, fmu_timeout), fmus,
                         retry=cluster is not None)
        futures = feeder.futures
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc=spec.name, unit="run", file=sys.stderr,
                       initial=0, dynamic_ncols=True)
            if outcome.skipped:
                bar.write(f"{spec.name}: {outcome.skipped} of {unique} runs already in {out}, "
                          f"{len(todo)} to go")
        for fut in feeder.completed:
            result = feeder.result(fut)
            if result is None:  # its worker died: submitted again
                continue
            run, row = result
            _record(row, run, store, keep_series, picker, pending, failed_ids)
            outcome.ran += 1
            outcome.finished_at.append(time.perf_counter())
            outcome.counts[row["status"]] = outcome.counts.get(row["status"], 0) + 1
            if bar is not None:
                bar.set_postfix_str(f"failed {outcome.not_passed}, remaining "
                                    f"{len(todo) - outcome.ran}", refresh=False)
                bar.update(1)
            if len(pending) >= FLUSH_ROWS or time.perf_counter() - last_flush >= flush_s:
                store.append(pending)
                pending.clear()
                last_flush = time.perf_counter()
    except KeyboardInterrupt:
        outcome.interrupted = True
    finally:
        store.append(pending)
        if bar is not None:
            bar.close()
        for f in futures.values():
            if not f.done():
                f.cancel()
        client.close()
        if cluster is not None:
            cluster.close()
    outcome.wall = time.perf_counter() - t0
    if not outcome.interrupted:
        _finish(store, keep_series, picker)
    store.close()
    return outcome


def _record(row: dict[str, Any], run: Run, store: Store, keep: str, picker: Worst,
            pending: list[dict[str, Any]], failed_ids: set[str]) -> None:
    """Queue the row; write or drop time series as ``keep`` says."""
    series = row.pop("series", None)
    failed = row["status"] != "passed"
    if failed:
        failed_ids.add(run.run_id)
    before = picker.ids()
    in_worst = keep == "worst" and picker.offer(run.run_id, row.get("margins") or {})
    if series is not None and (keep == "all" or failed or in_worst):
        store.write_series(run.run_id, series)
    for gone in before - picker.ids() - failed_ids:
        store.drop_series(gone)
    pending.append(flatten_row(row, run.values))


def _finish(store: Store, keep: str, picker: Worst) -> None:
    store.compact()
    if keep != "worst":
        return
    table = store.read()
    if table is None:
        return
    failed = {r["run_id"] for r in table.select(["run_id", "status"]).to_pylist()
              if r["status"] != "passed"}
    for rid in store.kept_series() - failed - picker.ids():
        store.drop_series(rid)
