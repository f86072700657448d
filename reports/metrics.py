"""Metrics of a closed-loop run, computed from its time series only.

The names are those of ``reports/requirements.toml``. Event times come from the recorded flags
of the driver unit: the intention's rising edge (``intention`` 0 -> 1), the release
(``released`` 0 -> 1) and the return (``intention`` 1 -> 0 while not released). A run is
judged on a *window*: ``all`` (the whole run) or ``return`` (from the return's start to the end,
for S3 when it shares one continuous run with S2). Durations are sums of sample intervals
(sample-and-hold), so they are exact to one recording step.

A metric that cannot be measured (e.g. a recovery time without a release) is NaN; the verdict
then fails with a reason instead of passing silently.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

Series = Mapping[str, np.ndarray]

#: a MPC status different from this means the solve failed (controller FMU contract)
MPC_OK = 0.0

#: every metric :func:`compute_metrics` can measure (a catalogue may name only these;
#: tests/test_metrics.py checks this set against a full run's keys)
METRIC_NAMES: frozenset[str] = frozenset({
    "t_intention", "t_release", "t_return", "window_start",
    "t_assist_abs_max", "t_driver_abs_max", "ay_abs_max", "e_y_abs_max",
    "e_y_abs_final", "left_lane_offset_final", "e_y_abs_max_settled", "recovery_time_0p3",
    "min_clearance_left", "min_clearance_min",
    "losa_min", "losa_final", "losa_initial", "losa_max_rise", "losa_rise_after_manual",
    "losa_mid_duration", "losa_step_duration", "losa_transition_duration",
    "loha_max", "loha_rise_time", "mpc_failed_steps",
})


def _edge(
    t: np.ndarray,
    flag: np.ndarray,
    rising: bool = True,
    after: float = -math.inf,
    where: np.ndarray | None = None,
) -> float:
    """Time of the first sample where ``flag`` crosses 0.5 (up or down) after ``after``."""
    f = flag > 0.5
    idx = np.nonzero((f[1:] & ~f[:-1]) if rising else (~f[1:] & f[:-1]))[0] + 1
    for i in idx:
        if t[i] > after and (where is None or where[i]):
            return float(t[i])
    return math.nan


def event_times(s: Series) -> dict[str, float]:
    """``t_intention``, ``t_release``, ``t_return`` (NaN when the event did not happen)."""
    t = s["time"]
    out = {"t_intention": math.nan, "t_release": math.nan, "t_return": math.nan}
    if "intention" in s:
        out["t_intention"] = _edge(t, s["intention"])
    if "released" in s:
        out["t_release"] = _edge(t, s["released"])
    if "intention" in s and not math.isnan(out["t_intention"]):
        not_rel = s["released"] < 0.5 if "released" in s else None
        out["t_return"] = _edge(
            t, s["intention"], rising=False, after=out["t_intention"], where=not_rel
        )
    return out


def _durations(t: np.ndarray) -> np.ndarray:
    """Interval each sample holds for (the last sample holds for the previous interval)."""
    dt = np.diff(t)
    return np.append(dt, dt[-1] if len(dt) else 0.0)


def _longest_run(t: np.ndarray, cond: np.ndarray) -> float:
    dt = _durations(t)
    best = cur = 0.0
    for c, d in zip(cond, dt, strict=True):
        cur = cur + d if c else 0.0
        best = max(best, cur)
    return float(best)


def _longest_hold(t: np.ndarray, x: np.ndarray, lo: float, hi: float, band: float) -> float:
    """Longest time ``x`` stays inside [lo, hi] *and* within a ``band``-wide level (max - min
    <= band): a held intermediate step, which a ramp through [lo, hi] is not."""
    dt = _durations(t)
    inside = (x >= lo) & (x <= hi)
    best = 0.0
    i = 0
    n = len(x)
    while i < n:
        if not inside[i]:
            i += 1
            continue
        j = i  # widest window [i, j] inside the range whose spread stays within the band
        x_min = x_max = x[i]
        while j + 1 < n and inside[j + 1]:
            x_min, x_max = min(x_min, x[j + 1]), max(x_max, x[j + 1])
            if x_max - x_min > band:
                break
            j += 1
        best = max(best, float(np.sum(dt[i : j + 1])))
        i += 1
    return best


def _max_rise(x: np.ndarray) -> float:
    """Largest rise above the running minimum (how much a falling signal went back up)."""
    if len(x) == 0:
        return math.nan
    return float(np.max(x - np.minimum.accumulate(x)))


def _absmax(s: Series, name: str, m: np.ndarray) -> float:
    return float(np.max(np.abs(s[name][m]))) if name in s and m.any() else math.nan


def compute_metrics(
    s: Series, lane_width: float = 3.5, window: str = "all", settle_time: float = 0.0
) -> dict[str, float]:
    """All metrics of one run; see the module docstring for the window and the events."""
    t = np.asarray(s["time"], dtype=float)
    ev = event_times(s)
    if window == "return":
        t0 = ev["t_return"]
        if math.isnan(t0):  # no return happened: nothing to judge, every metric NaN below
            m = np.zeros_like(t, dtype=bool)
        else:
            m = t >= t0
    elif window == "all":
        t0 = float(t[0])
        m = np.ones_like(t, dtype=bool)
    else:
        raise ValueError(f"unknown metrics window {window!r} (all, return)")
    tw = t[m]
    out: dict[str, float] = dict(ev)
    out["window_start"] = t0
    out["t_assist_abs_max"] = _absmax(s, "T_assist", m)
    out["t_driver_abs_max"] = _absmax(s, "T_driver", m)
    out["ay_abs_max"] = _absmax(s, "ay", m)
    out["e_y_abs_max"] = _absmax(s, "e_y", m)
    if "e_y" in s and m.any():
        e = s["e_y"][m]
        out["e_y_abs_final"] = float(abs(e[-1]))
        out["left_lane_offset_final"] = float(abs(e[-1] - lane_width))
        ms = m & (t >= settle_time)
        out["e_y_abs_max_settled"] = _absmax(s, "e_y", ms)
        tr = ev["t_release"]
        if math.isnan(tr):
            out["recovery_time_0p3"] = math.nan
        else:
            after = t >= tr
            bad = np.nonzero(after & (np.abs(s["e_y"]) >= 0.3))[0]
            if len(bad) == 0:
                out["recovery_time_0p3"] = 0.0
            elif bad[-1] == len(t) - 1:
                out["recovery_time_0p3"] = math.inf  # still out at the end of the run
            else:
                out["recovery_time_0p3"] = float(t[bad[-1] + 1] - tr)
    for name in ("clearance_left", "clearance_min"):
        if name in s and m.any():
            out[f"min_{name}"] = float(np.min(s[name][m]))
    if "LoSA" in s and m.any():
        losa = s["LoSA"]
        lw = losa[m]
        out["losa_min"] = float(np.min(lw))
        out["losa_final"] = float(lw[-1])
        # initial: just before the event that starts the judged phase
        t_start = ev["t_intention"] if window == "all" else t0
        if math.isnan(t_start):
            out["losa_initial"] = float(lw[0])
        else:
            i = max(int(np.searchsorted(t, t_start)) - 1, 0)
            out["losa_initial"] = float(losa[i])
        if window == "all" and not math.isnan(ev["t_intention"]):
            # the way down: from the intention until LoSA first reaches 0.05 (or the end);
            # what it does after reaching manual is reported separately
            x = losa[m & (t >= ev["t_intention"])]
            low = np.nonzero(x <= 0.05)[0]
            out["losa_max_rise"] = _max_rise(x[: low[0] + 1] if len(low) else x)
            out["losa_rise_after_manual"] = _max_rise(x[low[0]:]) if len(low) else math.nan
        else:
            out["losa_max_rise"] = _max_rise(lw)
        out["losa_mid_duration"] = _longest_run(tw, (lw >= 0.3) & (lw <= 0.7))
        out["losa_step_duration"] = _longest_hold(tw, lw, 0.3, 0.7, band=0.1)
        out["losa_transition_duration"] = float(np.sum(_durations(tw)[(lw > 0.2) & (lw < 0.8)]))
    if "LoHA" in s and m.any():
        out["loha_max"] = float(np.max(s["LoHA"][m]))
        ti = ev["t_intention"]
        if math.isnan(ti):
            out["loha_rise_time"] = math.nan
        else:
            hit = np.nonzero((t >= ti) & (s["LoHA"] >= 0.7))[0]
            out["loha_rise_time"] = float(t[hit[0]] - ti) if len(hit) else math.inf
    if "mpc_status" in s and m.any():
        out["mpc_failed_steps"] = float(np.count_nonzero(s["mpc_status"][m] != MPC_OK))
    return out


def json_safe(metrics: Mapping[str, float]) -> dict[str, float | None]:
    """Non-finite values as ``None`` (JSON has no NaN/inf)."""
    return {k: (float(v) if math.isfinite(v) else None) for k, v in metrics.items()}
