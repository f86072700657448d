"""Synthetic results folders for the unit tests of rendering (no simulation involved).

The regression and closed-loop tests use real ``scmil run`` output; these only need files in the
results-folder format of docs/architecture.md, with plausible shapes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from reports.requirements import evaluate, ids_for_scenario, load_catalogue
from reports.timeseries import write_timeseries


def synth_series(duration: float = 12.0, rate: float = 100.0) -> dict[str, np.ndarray]:
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    s = np.clip((t - 3.0) / 3.0, 0.0, 1.0)
    e_y = 3.5 * (s - np.sin(2 * np.pi * s) / (2 * np.pi))  # smooth lane change 3 s..6 s
    vx = np.full_like(t, 25.0)
    x = 25.0 * t
    psi = np.gradient(e_y, t) / vx
    losa = np.clip(1.0 - (t - 3.0) / 2.0, 0.0, 1.0)
    return {
        "time": t, "x": x, "y": e_y, "psi": psi, "vx": vx, "vy": 0.1 * psi * vx,
        "r": np.gradient(psi, t), "omega": 2.0 * np.gradient(psi, t),
        "ay": vx * np.gradient(psi, t), "theta": 2.0 * psi,
        "e_y": e_y, "e_psi": np.zeros_like(t), "kappa": np.zeros_like(t),
        "T_driver": 4.0 * np.exp(-((t - 3.5) ** 2)), "T_assist": -2.0 * np.exp(-((t - 4) ** 2)),
        "T_mpc": -3.0 * np.exp(-((t - 4) ** 2)), "T_loha": np.zeros_like(t),
        "LoHA": 0.1 + 0.0 * t, "LoSA": losa,
        "ttc_left": np.where(t < 5, np.inf, 20.0 - t),
        "mpc_status": np.zeros_like(t),
        "lead_x": 40.0 + 20.0 * t, "lead_y": np.zeros_like(t),
    }


def make_results(root: Path, stems: tuple[str, ...] = ("overtake_low_risk",),
                 series: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``root/<stem>/{timeseries.csv, metrics.json, run.json}`` for each stem."""
    cat = load_catalogue()
    for stem in stems:
        d = root / stem
        d.mkdir(parents=True, exist_ok=True)
        write_timeseries(d / "timeseries.csv", series or synth_series())
        ids = ids_for_scenario(stem, cat)
        # every metric measured as a value that passes, except the first one, which fails
        metrics = {}
        for i, rid in enumerate(ids):
            req = cat[rid]
            lim = req.limit[0] if isinstance(req.limit, tuple) else req.limit
            ok = {"<=": lim, ">=": lim, "<": lim - 0.01, ">": lim + 0.01, "between": lim}[req.op]
            bad = {"<=": lim + 1, ">=": lim - 1, "<": lim + 1, ">": lim - 1,
                   "between": lim - 1}[req.op]
            metrics[req.metric] = bad if i == 0 else ok
        verdicts = evaluate(ids, metrics, cat)
        (d / "metrics.json").write_text(json.dumps({
            "scenario": stem, "metrics": metrics,
            "verdicts": [v.to_dict() for v in verdicts],
            "passed": all(v.passed for v in verdicts)}, indent=2), encoding="utf-8")
        (d / "run.json").write_text(json.dumps({
            "scenario": {"path": f"harness/scenario/scenarios/{stem}.toml", "sha256": "ab" * 32},
            "fmus": {"Vehicle": {"path": "fmus/build/Vehicle.fmu", "sha256": "cd" * 32,
                                 "guid": "{1234-vehicle}"}},
            "parameters": {"lane_width": 3.5, "steering.B": 0.5},
            "versions": {"python": "3.11.7", "fmpy": "0.3.32", "gcc": "12.2"},
            "platform": "Linux-x86_64", "date": "2026-12-13T08:00:00Z",
            "git": {"commit": "0123456789abcdef", "dirty": False},
            "wall_time_s": 1.25}, indent=2), encoding="utf-8")
    return root
