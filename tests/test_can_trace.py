"""reports/can_trace.py on traces built here with known timing (independent of the loop)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import can
import pytest

from harness.can.codec import ASSIST_COMMAND, WHEEL_ANGLE, CanDatabase, Mode
from harness.can.trace import TraceWriter, read_trace
from reports.can_trace import can_section, fault_ramps, id_stats, load_frames

DBC = Path(__file__).resolve().parents[1] / "harness" / "can" / "scmil.dbc"


def _cmd(db: CanDatabase, k: int, torque: float, mode: Mode) -> can.Message:
    return db.encode(ASSIST_COMMAND, {"T_assist": torque, "LoHA": 0.5, "LoSA": 1.0,
                                      "Mode": int(mode), "DriverWarning": 0, "FaultKind": 0,
                                      "RxErrorCount": 0}, k)


def _write(path: Path) -> tuple[float, list[float]]:
    """110 cycles: the wheel answers 1 ms after each command, its frame k = 50 comes 3 ms late
    (a 13 ms and a 7 ms period), it is silent from cycle 80 on; the loop ramps 2 N.m to 0 at
    0.1 N.m per frame from cycle 84 (FaultRamp)."""
    db = CanDatabase(DBC)
    t0 = time.time()
    tw = TraceWriter(path)
    torque, wheel_times = 2.0, []
    for k in range(110):
        tc = t0 + 0.01 * k
        if k >= 84:
            torque = max(0.0, round(torque - 0.1, 3))
        tw.add(_cmd(db, k, torque, Mode.FAULT_RAMP if k >= 84 else Mode.AUTOMATED), False, tc)
        if k < 80:
            tr = tc + 0.001 + (0.003 if k == 50 else 0.0)
            wheel_times.append(tr)
            tw.add(db.encode(WHEEL_ANGLE, {"theta": 0.01 * k, "omega": 0.0}, k), True, tr)
    tw.close()
    return t0, wheel_times


def test_counts_jitter_and_decoding_match_the_written_trace(tmp_path) -> None:
    _write(tmp_path)
    frames = load_frames(tmp_path / "can.blf", DBC)
    asc = load_frames(tmp_path / "can.asc", DBC)
    assert len(frames) == len(asc) == 190
    rows = {r["name"]: r for r in id_stats(frames)}
    cmd, wa = rows[ASSIST_COMMAND], rows[WHEEL_ANGLE]
    assert (cmd["count"], cmd["direction"], wa["count"], wa["direction"]) == (110, "tx", 80, "rx")
    assert cmd["period_ms"] == pytest.approx(10.0, abs=1e-3)
    assert cmd["jitter_max_ms"] == pytest.approx(0.0, abs=1e-3)
    assert wa["jitter_max_ms"] == pytest.approx(3.0, abs=1e-3)  # the 13 ms period
    theta = [f.values["theta"] for f in frames if f.name == WHEEL_ANGLE]
    assert theta[:3] == pytest.approx([0.0, 0.01, 0.02])  # DBC scaling 0.0005 rad
    assert len(read_trace(tmp_path / "can.blf")) == 190


def test_fault_ramp_episode_from_the_trace(tmp_path) -> None:
    _write(tmp_path)
    (r,) = fault_ramps(load_frames(tmp_path / "can.blf", DBC))
    assert r["detect"] == pytest.approx(0.84 - 0.791, abs=1e-4)  # last wheel frame at 0.791 s
    assert r["t_assist_at_fault"] == pytest.approx(2.0)
    assert r["ramp_per_frame"] == pytest.approx(0.1, rel=1e-3)
    assert r["zero"] == pytest.approx(0.84 + 0.19 - 0.791, abs=1e-4)  # 2.0 -> 0 in 20 frames


def test_report_section_shows_ids_decoded_frames_events_and_timing(tmp_path) -> None:
    _write(tmp_path)
    run = {"hil": {"dbc": str(DBC), "supervision": {"events": [
        {"time": 0.83, "frame_id": 0x110, "frame": WHEEL_ANGLE, "kind": "timeout",
         "detail": "no valid new frame for 30 ms"}]},
        "timing": {"steps": 100, "miss_after_ms": 1.0, "misses": 1, "miss_rate": 0.01,
                   "lateness_ms": {"p50": 0.1, "p99": 0.9, "max": 1.5, "histogram": {
                       "edges": [0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0],
                       "counts": [50, 40, 5, 4, 1, 0, 0, 0, 0, 0]}},
                   "rtt_ms": {"n": 80, "p50": 1.0, "p99": 1.0, "max": 1.0}}}}
    (tmp_path / "run.json").write_text(json.dumps(run))
    sec = can_section(tmp_path, run, tmp_path, "synthetic")
    groups = dict(sec.trace)
    ids = dict(groups["CAN frames per ID (can.blf)"])
    assert ids["0x100 SCMIL_AssistCommand (tx)"].startswith("110 frames, period 10 ms")
    assert any("theta=0.01" in v for _, v in groups["Frames decoded with the DBC"])
    assert "timeout" in sec.notes[0] and len(sec.images) == 2
    # the trace is named relative to the results folder (the report travels with it)
    assert sec.description.startswith(f"trace: {tmp_path.name}/can.blf")
    assert str(tmp_path.parent) not in sec.description
    assert can_section(tmp_path / "nothing", run, tmp_path, "x") is None
