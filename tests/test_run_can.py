"""`scmil run --can-link`: the paper's high-risk scenario with the wheel <-> controller signals
on a CAN bus (python-can virtual interface, the project's DBC, frame supervision)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harness.commands.run import main


def _load(folder: Path) -> tuple[dict, dict, np.ndarray]:
    metrics = json.loads((folder / "metrics.json").read_text())
    run = json.loads((folder / "run.json").read_text())
    ts = np.genfromtxt(folder / "timeseries.csv", delimiter=",", names=True)
    return metrics, run, ts


def test_high_risk_over_can_meets_its_requirements(built_fmus, tmp_path: Path) -> None:
    args = ["overtake_high_risk", "--no-progress", "--no-figure", "--out"]
    assert main([*args, str(tmp_path / "can"), "--can-link"]) == 0
    assert main([*args, str(tmp_path / "direct")]) == 0
    m_can, run_can, ts = _load(tmp_path / "can" / "overtake_high_risk")
    m_dir, run_dir, _ = _load(tmp_path / "direct" / "overtake_high_risk")
    assert m_can["passed"] and "CAN" in run_can["link"] and "direct" in run_dir["link"]
    # frames flowed the whole run, none lost or corrupt, no fault ramp
    assert ts["can_rx_frames"][-1] > 2 * 14.0 / 0.01 * 0.95  # two wheel frames every 10 ms
    assert ts["can_rx_errors"].max() == 0 and ts["can_fault"].max() == 0
    # the bus adds a cycle of latency each way, nothing more: the loop behaves like the direct one
    for k, tol in (("t_assist_abs_max", 0.5), ("loha_rise_time", 0.05), ("ay_abs_max", 0.3)):
        assert abs(m_can["metrics"][k] - m_dir["metrics"][k]) <= tol, k
