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
    code_can = main([*args, str(tmp_path / "can"), "--can-link"])
    assert main([*args, str(tmp_path / "direct"), "--gate", "functional,reproduction,input"]) == 0
    m_can, run_can, ts = _load(tmp_path / "can" / "overtake_high_risk")
    m_dir, run_dir, _ = _load(tmp_path / "direct" / "overtake_high_risk")
    assert "CAN" in run_can["link"] and "direct" in run_dir["link"]
    # the LoHA damping is closed by the wheel (1 kHz), not through the 10 ms frames
    assert run_can["parameters"]["SharedController"]["B_loha"] == 0.0
    assert "closed by the wheel" in run_can["link"]
    assert "wheel_damperT_assist" in ts.dtype.names  # (genfromtxt drops the ".")
    # over the bus the loop is judged like the direct one and its exit status follows the
    # verdicts. Measured: the bus's extra 10-20 ms of latency moves two requirements past
    # their limits, the paper's assist band (11.6 of 11.5 N·m: a reproduction band, not a
    # safety limit) and the hands-off wheel rate (1.63 of 1.5 rad/s: a functional requirement,
    # a real finding of the CAN link); both are named here so that a change shows
    failed = {v["id"]: v for v in m_can["verdicts"] if v["status"] in ("fail", "not_evaluable")}
    assert set(failed) == {"S1-TASSIST-PEAK", "S1-OMEGA-PEAK"}, {
        k: v["reason"] for k, v in failed.items()}
    assert code_can == 1 and m_can["status"] == "fail" and m_can["ok"] is False
    assert failed["S1-TASSIST-PEAK"]["margin"] > -0.5  # N·m past the band's 11.5
    assert failed["S1-OMEGA-PEAK"]["margin"] > -0.3  # rad/s past 1.5
    # frames flowed the whole run, none lost or corrupt, no fault ramp
    assert ts["can_rx_frames"][-1] > 2 * 28.0 / 0.01 * 0.95  # two wheel frames every 10 ms, 28 s
    assert ts["can_rx_errors"].max() == 0 and ts["can_fault"].max() == 0
    # the bus adds a cycle of latency each way, nothing more: the loop behaves like the direct one
    # (against a direct loop whose controller steps at 1 kHz: t_assist 11.6 vs 10.8 N·m measured;
    # 0.5 N·m when the direct loop stepped at 100 Hz too)
    for k, tol in (("t_assist_abs_max", 1.0), ("loha_rise_time", 0.05), ("ay_abs_max", 0.3)):
        assert abs(m_can["metrics"][k] - m_dir["metrics"][k]) <= tol, k
