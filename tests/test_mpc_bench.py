"""`scmil bench mpc` runs end to end (a smoke test: speed is printed, never asserted)."""

from __future__ import annotations

from harness.commands import bench_mpc


def test_bench_mpc_runs_and_reports(capsys) -> None:
    rc = bench_mpc.main(["--duration", "1.0", "--python-samples", "3", "--repeats", "2"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "100 MPC solves" in out and "failed solves: 0" in out
    for label in ("FMU solve_time", "thread CPU time", "timed directly", "IPOPT", "OSQP", "ratio"):
        assert label in out, label
    # the replay through the Python reference reproduces the FMU exactly
    assert "max |T_mpc(reference) - T_mpc(FMU)| = 0.00e+00" in out
