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
from dataclasses import dataclass

import numpy as np

Series = Mapping[str, np.ndarray]

#: a MPC status different from this means the solve failed (controller FMU contract)
MPC_OK = 0.0
#: N m, driver torque counted as a high effort by ``t_driver_above_4_duration``
DRIVER_EFFORT_HIGH = 4.0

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
    "t_driver_above_4_duration", "solve_time_max", "solve_time_p99", "solve_cpu_time_max",
    "solve_cpu_time_p99", "omega_abs_max_released", "omega_damping_released", "loha_at_release",
})

#: measured by a real-time HiL run itself (``harness.hil.loop.HilSession.metrics``: lateness of
#: its steps against the wall clock, frame round trips), not from the time series
HIL_METRIC_NAMES: frozenset[str] = frozenset({
    "hil_miss_rate", "hil_misses", "hil_lateness_p50_ms", "hil_lateness_p99_ms",
    "hil_lateness_max_ms", "hil_rtt_p50_ms", "hil_rtt_p99_ms",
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


def half_waves(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Peak |x| and duration of each half-wave (a run of samples of one sign; zeros end a run)."""
    sign = np.sign(x)
    peaks: list[float] = []
    spans: list[float] = []
    cur, run_sign, t_start = 0.0, 0.0, float(t[0]) if len(t) else 0.0
    for ti, v, sg in zip(t, np.abs(x), sign, strict=True):
        if sg != run_sign:
            if run_sign != 0.0:
                peaks.append(cur)
                spans.append(float(ti) - t_start)
            cur, run_sign, t_start = 0.0, sg, float(ti)
        cur = max(cur, float(v)) if sg != 0.0 else 0.0
    if run_sign != 0.0:
        peaks.append(cur)
        spans.append(float(t[-1]) - t_start)
    return np.asarray(peaks, dtype=float), np.asarray(spans, dtype=float)


#: s, longest half-period counted as an oscillation of the wheel (1 Hz): the column's own modes
#: are at 3-6 Hz; a slower "half-wave" is the wheel unwinding as the car returns to its lane
MAX_HALF_PERIOD = 0.5


def damping_ratio(t: np.ndarray, x: np.ndarray, significant: float = 0.2,
                  max_half_period: float = MAX_HALF_PERIOD) -> float:
    """Damping ratio of an oscillation from the logarithmic decrement of successive peaks.

    Successive half-wave peaks of a damped oscillation ``exp(-zeta wn t) sin(wd t)`` are half a
    period apart, so their ratio is ``exp(-delta)`` with ``delta = pi zeta / sqrt(1 - zeta^2)``,
    i.e. ``zeta = delta / sqrt(pi^2 + delta^2)``. Every pair of successive half-waves counts
    whose first peak is at least ``significant`` times the largest and whose second half-wave
    lasts at most ``max_half_period`` (a slower one is not a swing of the wheel); the smallest
    zeta is returned (the least damped swing; 0 when the peaks grow). No such pair: the
    response is aperiodic, 1.0. NaN for an empty signal.
    """
    peaks, spans = half_waves(np.asarray(t, dtype=float), np.asarray(x, dtype=float))
    if len(peaks) == 0 or not np.isfinite(peaks).all():
        return math.nan
    a_max = float(np.max(peaks))
    best = 1.0
    for i in range(len(peaks) - 1):
        a, b = peaks[i], peaks[i + 1]
        if a < significant * a_max or a == 0.0 or spans[i + 1] > max_half_period or b <= 0.0:
            continue
        delta = math.log(a / b)
        best = min(best, delta / math.hypot(math.pi, delta) if delta > 0 else 0.0)
    return best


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
    if "T_driver" in s and m.any():  # S2's "5 N m in a short period"
        big = np.abs(s["T_driver"][m]) > DRIVER_EFFORT_HIGH
        out["t_driver_above_4_duration"] = float(np.sum(_durations(tw)[big]))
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
    for name in ("solve_time", "solve_cpu_time"):  # wall / thread CPU time of the QP solves
        if name in s and m.any():
            out[f"{name}_max"] = float(np.max(s[name][m]))
            out[f"{name}_p99"] = float(np.percentile(s[name][m], 99.0))
    out.update(_hands_off(s, t, ev["t_release"]))
    return out


def _hands_off(s: Series, t: np.ndarray, t_release: float) -> dict[str, float]:
    """The wheel after the driver lets go (``released`` = 1 until the grip is back):
    ``omega_abs_max_released`` and ``omega_damping_released`` (see :func:`damping_ratio`)."""
    out = {"omega_abs_max_released": math.nan, "omega_damping_released": math.nan,
           "loha_at_release": math.nan}
    if math.isnan(t_release) or "omega" not in s or "released" not in s:
        return out
    r = (t >= t_release) & (s["released"] > 0.5)
    if not r.any():
        return out
    w = np.asarray(s["omega"], dtype=float)[r]
    tr = t[r]
    if "LoHA" in s:
        out["loha_at_release"] = float(s["LoHA"][int(np.argmax(r))])
    out["omega_abs_max_released"] = float(np.max(np.abs(w)))
    out["omega_damping_released"] = damping_ratio(tr, w)
    return out


def json_safe(metrics: Mapping[str, float]) -> dict[str, float | None]:
    """Non-finite values as ``None`` (JSON has no NaN/inf)."""
    return {k: (float(v) if math.isfinite(v) else None) for k, v in metrics.items()}


# --- traceability: which signals, window and instant each metric used ---------------------------

#: signals each metric reads (besides ``time``); the event flags are the driver's
METRIC_SIGNALS: dict[str, tuple[str, ...]] = {
    "t_assist_abs_max": ("T_assist",), "t_driver_abs_max": ("T_driver",),
    "ay_abs_max": ("ay",), "e_y_abs_max": ("e_y",), "e_y_abs_final": ("e_y",),
    "left_lane_offset_final": ("e_y",), "e_y_abs_max_settled": ("e_y",),
    "recovery_time_0p3": ("e_y", "released"), "min_clearance_left": ("clearance_left",),
    "min_clearance_min": ("clearance_min",), "losa_min": ("LoSA",), "losa_final": ("LoSA",),
    "losa_initial": ("LoSA", "intention"), "losa_max_rise": ("LoSA", "intention"),
    "losa_rise_after_manual": ("LoSA", "intention"), "losa_mid_duration": ("LoSA",),
    "losa_step_duration": ("LoSA",), "losa_transition_duration": ("LoSA",),
    "loha_max": ("LoHA",), "loha_rise_time": ("LoHA", "intention"),
    "mpc_failed_steps": ("mpc_status",), "t_intention": ("intention",),
    "t_release": ("released",), "t_return": ("intention", "released"),
    "t_driver_above_4_duration": ("T_driver",), "solve_time_max": ("solve_time",),
    "solve_time_p99": ("solve_time",), "solve_cpu_time_max": ("solve_cpu_time",),
    "solve_cpu_time_p99": ("solve_cpu_time",), "omega_abs_max_released": ("omega", "released"),
    "omega_damping_released": ("omega", "released"), "loha_at_release": ("LoHA", "released"),
}


@dataclass(frozen=True)
class MetricTrace:
    """Where a metric's value comes from: the signals it read, the time window it judged
    (start, end in s) and the instant of its extreme (or of the event it measures; None for
    durations and counts, which have no single instant)."""

    signals: tuple[str, ...]
    window: tuple[float, float]
    t_extreme: float | None

    def to_dict(self) -> dict[str, object]:
        return {"signals": list(self.signals), "window": list(self.window),
                "t_extreme": self.t_extreme}


def _arg(t: np.ndarray, x: np.ndarray, m: np.ndarray, how: str) -> float | None:
    if not m.any():
        return None
    idx = np.nonzero(m)[0]
    v = x[idx]
    k = {"absmax": np.argmax(np.abs(v)), "max": np.argmax(v), "min": np.argmin(v)}[how]
    return float(t[idx[k]])


def metric_traces(s: Series, window: str = "all", settle_time: float = 0.0
                  ) -> dict[str, MetricTrace]:
    """For every metric :func:`compute_metrics` gives on ``s`` (same ``window`` and
    ``settle_time``): its signals, judged window and instant of the extreme. It does not
    compute values; a test checks the instants against the values."""
    t = np.asarray(s["time"], dtype=float)
    ev = event_times(s)
    t_end = float(t[-1])
    if window == "return":
        t0 = ev["t_return"]
        m = np.zeros_like(t, dtype=bool) if math.isnan(t0) else t >= t0
    else:
        t0, m = float(t[0]), np.ones_like(t, dtype=bool)
    win = (t0, t_end)
    out: dict[str, MetricTrace] = {}

    def put(name: str, w: tuple[float, float], te: float | None) -> None:
        if all(c in s for c in METRIC_SIGNALS[name] if c not in ("intention", "released")):
            out[name] = MetricTrace(METRIC_SIGNALS[name], w, te)

    for name, col in (("t_assist_abs_max", "T_assist"), ("t_driver_abs_max", "T_driver"),
                      ("ay_abs_max", "ay"), ("e_y_abs_max", "e_y")):
        if col in s:
            put(name, win, _arg(t, s[col], m, "absmax"))
    if "e_y" in s:
        put("e_y_abs_final", win, t_end)
        put("left_lane_offset_final", win, t_end)
        ms = m & (t >= settle_time)
        put("e_y_abs_max_settled", (max(t0, settle_time), t_end), _arg(t, s["e_y"], ms,
                                                                          "absmax"))
        tr = ev["t_release"]
        if not math.isnan(tr):
            bad = np.nonzero((t >= tr) & (np.abs(s["e_y"]) >= 0.3))[0]
            back = (tr if len(bad) == 0 else float(t[bad[-1] + 1])
                    if bad[-1] < len(t) - 1 else None)
            put("recovery_time_0p3", (tr, t_end), back)
    for name in ("clearance_left", "clearance_min"):
        if name in s:
            put(f"min_{name}", win, _arg(t, s[name], m, "min"))
    if "LoSA" in s and m.any():
        losa = s["LoSA"]
        put("losa_min", win, _arg(t, losa, m, "min"))
        put("losa_final", win, t_end)
        t_start = ev["t_intention"] if window == "all" else t0
        i = 0 if math.isnan(t_start) else max(int(np.searchsorted(t, t_start)) - 1, 0)
        put("losa_initial", win, float(t[np.nonzero(m)[0][0]] if math.isnan(t_start)
                                       else t[i]))
        if window == "all" and not math.isnan(ev["t_intention"]):
            sel = m & (t >= ev["t_intention"])
            low = np.nonzero(sel & (losa <= 0.05))[0]
            down_end = float(t[low[0]]) if len(low) else t_end
            put("losa_max_rise", (ev["t_intention"], down_end), None)
            if len(low):
                put("losa_rise_after_manual", (down_end, t_end), None)
        else:
            put("losa_max_rise", win, None)
        for name in ("losa_mid_duration", "losa_step_duration", "losa_transition_duration"):
            put(name, win, None)
    if "LoHA" in s and m.any():
        put("loha_max", win, _arg(t, s["LoHA"], m, "max"))
        ti = ev["t_intention"]
        if not math.isnan(ti):
            hit = np.nonzero((t >= ti) & (s["LoHA"] >= 0.7))[0]
            put("loha_rise_time", (ti, t_end), float(t[hit[0]]) if len(hit) else None)
    if "mpc_status" in s and m.any():
        failed = np.nonzero(m & (s["mpc_status"] != MPC_OK))[0]
        put("mpc_failed_steps", win, float(t[failed[0]]) if len(failed) else None)
    for name in ("t_intention", "t_release", "t_return"):
        if not math.isnan(ev[name]):
            put(name, (float(t[0]), t_end), ev[name])
    return out
