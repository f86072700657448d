"""``scmil bench sweep``: sweep throughput on local Dask workers and the per-run fixed cost.

A sweep of S1 (``overtake_high_risk``, its full duration; vehicle mass drawn uniformly within
+-5 %, so every run is a distinct run) runs on an embedded LocalCluster with 1 and then 2 worker
processes (``--runs`` runs each, nothing kept but the rows). Printed:

- runs per minute, steady state: runs finished after each worker's first one (which extracts
  and instantiates the FMUs) over the time they took, on the client's clock; and overall
  (cluster start included);
- parallel efficiency = rate(2 workers) / (2 x rate(1 worker));
- per-run fixed cost, everything but the loop: the same worker function on S1 cut to 10 ms
  of simulated time (build, reset + initialize, terminate, metrics, row), median of
  ``--repeat`` with the worker's reused units, and once with fresh units for comparison;
- the median wall and thread-CPU time per run, the CPU-bound capacity of 2 dedicated cores
  (2 x 60 / CPU per run) and the load average: wall-clock figures drop when other processes
  share the cores, CPU figures much less; and how busy the workers were (sum of run wall
  times over workers x elapsed time: what is missing to 100 % is Dask and client overhead).

Goals (issue 13, 2-core machine): >= 300 S1 runs/min with 2 workers, efficiency >= 85 %,
fixed cost <= 50 ms. The machine is shared: rerun when the figures look noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SPEC = """[sweep]
name = "bench"
scenarios = ["overtake_high_risk"]
design = "random"
samples = {n}
seed = {seed}
[[param]]
path = "plant.Vehicle.m.scale"
distribution = "uniform"
low = 0.95
high = 1.05
"""
GOALS = {"runs_per_min_2": 300.0, "efficiency": 0.85, "fixed_cost_ms": 50.0}


def _placement(paths: dict) -> dict[str, bool]:
    """Out of process or not, per model, decided here as ``scmil sweep`` does: on the worker
    the FMUs sit in its cache, where they no longer look built by this project."""
    from harness.scenario.runner import project_built

    return {m: not project_built(p) for m, p in paths.items()}


def _throughput(workers: int, runs: int, seed: int, tmp: Path, paths: dict,
                hashes: dict) -> dict[str, Any]:
    from harness.sweep.execute import run_sweep
    from harness.sweep.spec import load_sweep

    spec_file = tmp / f"bench_{workers}.toml"
    spec_file.write_text(SPEC.format(n=runs, seed=seed + workers), encoding="utf-8")
    spec = load_sweep(spec_file, hashes)
    t0 = time.perf_counter()
    out = run_sweep(spec, tmp / f"out_{workers}", paths, hashes, workers=workers,
                    keep_series="none", progress=False, isolate=_placement(paths))
    total = time.perf_counter() - t0
    if out.ran != runs or out.counts.get("aborted") or out.counts.get("crashed"):
        raise RuntimeError(f"bench sweep with {workers} worker(s) did not run cleanly: "
                           f"{out.counts}")
    done = sorted(out.finished_at)
    warm = done[workers - 1]  # by then each worker has (most likely) finished its first run
    steady = 60.0 * (len(done) - workers) / (done[-1] - warm)
    from harness.sweep.store import Store

    rows = sorted(Store(tmp / f"out_{workers}").read().to_pylist(), key=lambda r: r["index"])
    busy = sum(r["wall_time"] for r in rows[workers:]) / (workers * (done[-1] - warm))
    rows = rows[workers:]  # without the first runs (extraction, instantiation)
    return {"worker_busy": busy, "workers": workers, "runs": runs, "total_s": total,
            "runs_per_min_overall": 60.0 * runs / total, "runs_per_min": steady,
            "run_wall_median_s": statistics.median(r["wall_time"] for r in rows),
            "run_cpu_median_s": statistics.median(r["cpu_time"] for r in rows),
            "load_average_1min": os.getloadavg()[0]}


def _fixed_cost(repeat: int, paths: dict, hashes: dict) -> dict[str, float]:
    from harness.scenario.loader import read_scenario_data
    from harness.sweep import worker
    from harness.sweep.spec import run_id

    base_path, data = read_scenario_data("overtake_high_risk")
    data["scenario"]["duration"] = 0.01
    worker.FmuCache({hashes[m]: Path(p).read_bytes() for m, p in paths.items()}).setup()
    blobs = dict(hashes)
    task = {"run_id": run_id("overtake_high_risk", data, hashes), "index": 0,
            "scenario": "overtake_high_risk", "values": {}, "data": data,
            "base_path": str(base_path), "timeout": 60.0, "series": "none",
            "isolate": _placement(paths)}
    worker._local.pool = {}
    cold = worker.run_one(task, blobs)["wall_time"]  # fresh units: extract + instantiate
    runs = [worker.run_one(task, blobs) for _ in range(repeat)]
    warm = [r["wall_time"] for r in runs]
    cpu = [r["cpu_time"] for r in runs]
    for unit in worker._local.pool.values():
        unit.release()
    worker._local.pool = {}
    return {"fixed_cost_ms": 1e3 * statistics.median(warm), "fixed_cost_p90_ms":
            1e3 * sorted(warm)[int(0.9 * (len(warm) - 1))], "cold_cost_ms": 1e3 * cold,
            "fixed_cost_cpu_ms": 1e3 * statistics.median(cpu)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil bench sweep", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=60, help="S1 runs per worker count (default 60)")
    ap.add_argument("--repeat", type=int, default=30, help="repeats of the fixed-cost run")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.runs < 4 or args.repeat < 1:
        ap.error("--runs must be >= 4 and --repeat >= 1")
    from harness.commands.sweep import fmus_for_sweep

    paths, hashes = fmus_for_sweep({})
    fixed = _fixed_cost(args.repeat, paths, hashes)
    with tempfile.TemporaryDirectory(prefix="scmil_bench_sweep_") as tmp:
        rows = [_throughput(w, args.runs, args.seed, Path(tmp), paths, hashes) for w in (1, 2)]
    eff = rows[1]["runs_per_min"] / (2 * rows[0]["runs_per_min"])
    print(f"{'workers':>7} {'runs':>5} {'total [s]':>10} {'runs/min overall':>17} "
          f"{'runs/min steady':>16}")
    for r in rows:
        print(f"{r['workers']:>7} {r['runs']:>5} {r['total_s']:>10.1f} "
              f"{r['runs_per_min_overall']:>17.0f} {r['runs_per_min']:>16.0f}")
    print(f"parallel efficiency (2 workers): {100 * eff:.0f} %  (1-min load average during "
          f"the runs: {rows[0]['load_average_1min']:.1f}, {rows[1]['load_average_1min']:.1f} on "
          f"{os.cpu_count()} cores: other work on the machine lowers both figures)")
    cpu1, cpu2 = rows[0]["run_cpu_median_s"], rows[1]["run_cpu_median_s"]
    print(f"per run: wall {rows[0]['run_wall_median_s']:.3f} / {rows[1]['run_wall_median_s']:.3f}"
          f" s, CPU of its thread {cpu1:.3f} / {cpu2:.3f} s (1 / 2 workers, medians); "
          f"CPU-bound capacity with 2 dedicated cores: {2 * 60 / cpu2:.0f} runs/min")
    print(f"workers busy running a run (the rest is Dask + client overhead): "
          f"{100 * rows[0]['worker_busy']:.0f} % / {100 * rows[1]['worker_busy']:.0f} %")
    print(f"per-run fixed cost (S1 cut to 10 ms, reused units): median "
          f"{fixed['fixed_cost_ms']:.1f} ms wall ({fixed['fixed_cost_cpu_ms']:.1f} ms CPU), p90 "
          f"{fixed['fixed_cost_p90_ms']:.1f} ms (fresh units: {fixed['cold_cost_ms']:.0f} ms)")
    got = {"runs_per_min_2": rows[1]["runs_per_min"], "efficiency": eff,
           "fixed_cost_ms": fixed["fixed_cost_ms"]}
    for key, goal in GOALS.items():
        ok = got[key] <= goal if key == "fixed_cost_ms" else got[key] >= goal
        print(f"goal {key} {'<=' if key == 'fixed_cost_ms' else '>='} {goal:g}: "
              f"{got[key]:.3g} ({'met' if ok else 'NOT met'})")
    if args.json:
        doc = {"throughput": rows, "efficiency": eff, **fixed, "goals": GOALS}
        args.json.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
