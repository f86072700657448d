"""Plots of a run: the paper's Figure 4 layout and a bird's-eye view of road, ego and traffic.

Both read a results ``timeseries.csv`` (or an already-read series) and tolerate missing
columns (a panel without data says so), so they work on partial runs and on third-party vehicle
FMUs that record fewer signals. Each is written as PNG (150 dpi, embedded in the reports) and
SVG (vector, next to it). Colours are the Okabe-Ito palette (distinguishable with the common
colour-vision deficiencies); line styles differ too, so the curves can be told apart in grey.

Requirement limits and the instant of each metric's extreme are drawn when given as marks
(:class:`Mark`; the report builds them from the verdicts and ``metrics.metric_traces``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap  # noqa: E402

from reports.timeseries import Series, read_timeseries  # noqa: E402

LANE_WIDTH = 3.5  # m, default when the run does not say (two-lane road, ego lane centred at 0)
TTC_CLIP = 10.0  # s, = harness.world.risk.TTC_MAX (the data's clip; a test keeps them equal)
PNG_DPI = 150

#: Okabe & Ito (2008), "Color Universal Design": safe for protan-, deutan- and tritanopia
OKABE_ITO = {"black": "#000000", "orange": "#E69F00", "sky": "#56B4E9", "green": "#009E73",
             "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00",
             "purple": "#CC79A7"}
C = OKABE_ITO
#: ego path colour by LoSA: vermillion = manual (0) ... blue = automated (1), both dark on white
LOSA_CMAP = LinearSegmentedColormap.from_list("losa", [C["vermillion"], C["purple"], C["blue"]])
LIMIT_COLOUR = "#444444"

# (column, label, colour, style, width) per curve; torques are named T_..., authorities Lo.A
_TORQUES = [("T_driver", "T_driver (driver)", C["blue"], "-", 1.4),
            ("T_assist", "T_assist (applied assist)", C["vermillion"], "-", 2.6),
            ("T_mpc_applied", "LoSA·T_mpc (MPC share)", C["green"], "--", 1.2),
            ("T_loha", "T_loha (stiffness torque)", C["purple"], ":", 1.6)]
_AUTHORITY = [("LoHA", "LoHA (haptic authority)", C["purple"], "-", 1.4),
              ("LoSA", "LoSA (shared authority)", C["orange"], "--", 1.6)]


@dataclass(frozen=True)
class Mark:
    """A requirement drawn on the plot of its signal: ``limits`` (horizontal lines, in the
    signal's unit) and the extreme at ``t`` (a marker on the curve), labelled ``label``."""

    signal: str
    label: str
    limits: tuple[float, ...] = ()
    t: float | None = None


def _series(src: str | Path | Mapping[str, np.ndarray]) -> Series:
    return read_timeseries(src) if isinstance(src, str | Path) else dict(src)


def _legend(ax: plt.Axes) -> None:
    # outside the plotting area: never on top of a curve or of the LoSA = 1 line
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=7, frameon=False,
                  borderaxespad=0.0)


def _panel(ax: plt.Axes, s: Series, cols: Sequence[tuple[str, str, str, str, float]],
           ylabel: str) -> bool:
    drawn = False
    for col, label, colour, style, lw in cols:
        if col in s:
            ax.plot(s["time"], s[col], color=colour, ls=style, lw=lw, label=label)
            drawn = True
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if not drawn:
        _no_data(ax, ", ".join(c[0] for c in cols))
    return drawn


def _shade(axes: Sequence[plt.Axes], t: np.ndarray, flag: np.ndarray) -> None:
    """Grey bands over every time panel where ``flag`` holds (the left car alongside)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], flag.astype(int), [0]))))
    for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
        for ax in axes:
            ax.axvspan(t[i0], t[min(i1, len(t) - 1)], color="0.88", zorder=0, lw=0)
    axes[-1].text(t[edges[0]], TTC_CLIP * 0.95, " alongside", va="top", fontsize=8, color="0.3")


def _no_data(ax: plt.Axes, what: str) -> None:
    ax.text(0.5, 0.5, f"not recorded: {what}", transform=ax.transAxes, ha="center",
            va="center", color="0.4", fontsize=9)


def _marks(ax: plt.Axes, s: Series, marks: Sequence[Mark], signals: Sequence[str]) -> None:
    """Limit lines and extreme markers of the marks whose signal this panel shows."""
    for mk in marks:
        if mk.signal not in signals or mk.signal not in s:
            continue
        for lim in mk.limits:
            ax.axhline(lim, color=LIMIT_COLOUR, ls=(0, (6, 3)), lw=0.9)
            ax.annotate(f"{mk.label} limit", (1.0, lim), xycoords=("axes fraction", "data"),
                        xytext=(-2, 2), textcoords="offset points", ha="right", va="bottom",
                        fontsize=6, color=LIMIT_COLOUR)
        if mk.t is not None:
            t = s["time"]
            k = int(np.clip(np.searchsorted(t, mk.t - 1e-9), 0, len(t) - 1))
            y = s[mk.signal][k]
            ax.plot([t[k]], [y], marker="v" if y >= 0 else "^", color=C["black"], ms=6,
                    zorder=5)
            ax.annotate(f"{mk.label}: {y:.3g} at {t[k]:.2f} s", (t[k], y),
                        xytext=(4, 6 if y >= 0 else -10), textcoords="offset points",
                        fontsize=6)


def _with_derived(s: Series) -> Series:
    """The applied MPC share LoSA·T_mpc: T_mpc alone is what the MPC would command with full
    authority, and at LoSA = 0 it is computed but not applied."""
    if "T_mpc" in s and "LoSA" in s and "T_mpc_applied" not in s:
        s = dict(s)
        s["T_mpc_applied"] = s["LoSA"] * s["T_mpc"]
    return s


def _draw_birds_eye(fig: plt.Figure, ax: plt.Axes, s: Series, lane_width: float,
                    controller_on: bool) -> None:
    lines = road_lines(s, lane_width)
    if lines:
        for name, (lx, ly) in lines.items():
            ax.plot(lx, ly, color="0.45", lw=0.9, ls="--" if name == "centre line" else "-")
    t = s["time"]
    marks = np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, 2.0))
    marks = marks[marks < len(t)]
    if "x" in s and "y" in s:
        x, y = s["x"], s["y"]
        if "LoSA" in s and controller_on:
            # at most ~600 coloured segments: finer than the plot resolves, and fast to draw
            k = np.unique(np.append(np.arange(0, len(x), max(len(x) // 600, 1)), len(x) - 1))
            pts = np.column_stack([x[k], y[k]]).reshape(-1, 1, 2)
            lc = LineCollection(np.concatenate([pts[:-1], pts[1:]], axis=1), cmap=LOSA_CMAP,
                                norm=plt.Normalize(0, 1), lw=2.2)
            lc.set_array(s["LoSA"][k][:-1])
            ax.add_collection(lc)
            # inside the axes, bottom right, below the right lane edge (no curve there), so
            # the trajectory keeps the width of the time panels below it
            cax = ax.inset_axes([0.80, 0.07, 0.18, 0.05])
            cb = fig.colorbar(lc, cax=cax, orientation="horizontal")
            cb.set_label("ego colour: LoSA [-]", fontsize=7, labelpad=2)
            cb.ax.xaxis.set_label_position("top")
            cb.ax.tick_params(labelsize=6)
        else:
            ax.plot(x, y, color=C["blue"], lw=2.0, label="ego")
        ax.plot(x[marks], y[marks], "o", color=C["black"], ms=3, label="ego every 2 s")
        for k in marks[1::2]:  # every 4 s: enough to pair ego and traffic markers by time
            ax.annotate(f"{t[k]:g} s", (x[k], y[k]), textcoords="offset points",
                        xytext=(0, -11), ha="center", fontsize=6.5, color=C["black"])
        ax.set_xlim(float(np.min(x)), float(np.max(x)))
    else:
        _no_data(ax, "x, y")
    styles = [(C["green"], "s"), (C["orange"], "D"), (C["sky"], "^"), (C["purple"], "v")]
    for i, (name, (tx, ty)) in enumerate(traffic_tracks(s).items()):
        colour, marker = styles[i % len(styles)]
        ax.plot(tx, ty, color=colour, lw=1.4, ls="-.", label=name)
        ax.plot(tx[marks], ty[marks], marker, color=colour, ms=3.5, ls="none")
    if lines:  # lane names in the middle of each lane, clear of the lines
        x0 = float(np.min(s["x"])) if "x" in s else 0.0
        for text, off in (("ego lane", 0.0), ("left lane", lane_width)):
            ax.annotate(text, (x0, off), xytext=(4, 0), textcoords="offset points",
                        va="center", fontsize=7, color="0.35",
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                              "alpha": 0.8})
    ax.set_xlabel("x [m] (markers every 2 s)")
    ax.set_ylabel("y [m] (left +)")
    ax.grid(True, alpha=0.3)
    _legend(ax)


def _save(fig: plt.Figure, png_path: Path, svg: bool, svg_path: Path | None = None) -> Path:
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=PNG_DPI)
    if svg:  # text as text (searchable, smaller), not as glyph outlines
        fig.set_layout_engine("none")  # keep the layout of the PNG: computed once
        with plt.rc_context({"svg.fonttype": "none"}):
            fig.savefig(svg_path or png_path.with_suffix(".svg"), format="svg")
    plt.close(fig)
    return png_path


def plot_figure4(src: str | Path | Mapping[str, np.ndarray], png_path: str | Path,
                 title: str = "", lane_width: float = LANE_WIDTH, marks: Sequence[Mark] = (),
                 controller_on: bool = True, svg: bool = True, svg_path: Path | None = None
                 ) -> Path:
    """The paper's Figure 4 layout: the trajectory (bird's-eye) row, then five panels sharing
    time: torques, LoHA/LoSA, lateral error with lane markings, lateral acceleration, TTC with
    the left-lane vehicle (clipped). ``controller_on`` False (a manual baseline): the
    authorities, which do not act, are not drawn."""
    s = _with_derived(_series(src))
    png_path = Path(png_path)
    # a fixed layout (legends in the right margin): constrained layout cost a third of the
    # drawing time and the panels have the same shape in every run
    fig = plt.figure(figsize=(10, 12))
    top = fig.add_subplot(fig.add_gridspec(1, 1, left=0.08, right=0.76, top=0.935,
                                           bottom=0.775)[0])
    _draw_birds_eye(fig, top, s, lane_width, controller_on)
    top.set_title("trajectory (bird's-eye, axes not to scale)", fontsize=9)
    gs = fig.add_gridspec(5, 1, height_ratios=[1.2, 0.9, 1, 0.9, 0.8], left=0.08,
                          right=0.76, top=0.72, bottom=0.045, hspace=0.2)
    axes = [fig.add_subplot(gs[0])]
    axes += [fig.add_subplot(gs[i], sharex=axes[0]) for i in range(1, 5)]
    t = s["time"]

    torques = _TORQUES if controller_on else _TORQUES[:1]
    _panel(axes[0], s, torques, "torque [N·m]")
    _marks(axes[0], s, marks, [c[0] for c in torques])
    _legend(axes[0])

    ax = axes[1]
    if controller_on:
        _panel(ax, s, _AUTHORITY, "authority [-]")
        _marks(ax, s, marks, ["LoHA", "LoSA"])
        _legend(ax)
    else:
        _no_data(ax, "authorities: controller off (controller_enabled = 0), none acts")
        ax.set_ylabel("authority [-]")
    ax.set_ylim(-0.05, 1.05)

    ax = axes[2]
    if "e_y" in s:
        half = lane_width / 2
        for y_line, style in ((-half, "-"), (half, "--"), (half + lane_width, "-")):
            ax.axhline(y_line, color="0.45", ls=style, lw=0.9)
        ax.plot(t, s["e_y"], color=C["blue"], lw=1.4, label="e_y (lateral error)")
        for text, y_mid in (("ego lane", -half / 2), ("left lane", half + lane_width / 2)):
            ax.annotate(text, (1.0, y_mid), xycoords=("axes fraction", "data"), xytext=(-3, 0),
                        textcoords="offset points", ha="right", va="center", fontsize=7,
                        color="0.35")
        _marks(ax, s, marks, ["e_y"])
        _legend(ax)
    else:
        _no_data(ax, "e_y")
    ax.set_ylabel("lateral error [m]")
    ax.grid(True, alpha=0.3)

    _panel(axes[3], s, [("ay", "ay (lateral acc.)", C["blue"], "-", 1.4)],
           "lateral acc. [m/s²]")
    _marks(axes[3], s, marks, ["ay"])
    _legend(axes[3])

    ax = axes[4]
    if "ttc_left" in s:
        ttc = np.clip(np.where(np.isfinite(s["ttc_left"]), s["ttc_left"], TTC_CLIP), 0, TTC_CLIP)
        along = s["alongside_left"] > 0.5 if "alongside_left" in s else np.zeros_like(t, bool)
        # alongside there is no longitudinal TTC (the risk signal reads 0): not drawn as one
        ax.plot(t, np.where(along, np.nan, ttc), color=C["vermillion"], lw=1.4,
                label="TTC, left-lane vehicle")
        ax.set_ylim(0.0, TTC_CLIP * 1.05)
        if along.any():
            _shade(axes, t, along)
            if "clearance_left" in s:
                ax2 = ax.twinx()
                ax2.plot(t, np.where(along, s["clearance_left"], np.nan), color=C["purple"],
                         lw=1.4, ls="--", label="clearance left (alongside) [m]")
                ax2.set_ylabel("clearance [m]", color=C["purple"])
                ax2.set_ylim(bottom=min(0.0, float(np.nanmin(s["clearance_left"][along]))))
                ax2.legend(loc="lower left", bbox_to_anchor=(1.005, 0.0), fontsize=7,
                           frameon=False, borderaxespad=0.0)
        _legend(ax)
    else:
        _no_data(ax, "ttc_left")
    ax.set_ylabel(f"TTC [s] (≤{TTC_CLIP:g})")
    ax.grid(True, alpha=0.3)
    for a in axes[:-1]:
        a.tick_params(labelbottom=False)
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(t[0], t[-1])
    if title:
        fig.suptitle(title)
    return _save(fig, png_path, svg, svg_path)


def traffic_tracks(s: Mapping[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Paths of other vehicles: every ``<name>_x`` / ``<name>_y`` column pair (ego is ``x, y``)."""
    tracks = {}
    for col in s:
        m = re.fullmatch(r"(.+)_x", col)
        if m and f"{m.group(1)}_y" in s:
            tracks[m.group(1)] = (s[col], s[f"{m.group(1)}_y"])
    return tracks


def road_lines(s: Mapping[str, np.ndarray], lane_width: float = LANE_WIDTH
               ) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """Lane boundaries reconstructed from the ego pose and its errors to the reference path.

    The reference point is the ego position moved back by ``e_y`` along the path normal, whose
    heading is ``psi - e_psi``; this draws curved roads without the road model.
    """
    if not all(c in s for c in ("x", "y", "psi", "e_y")):
        return None
    heading = s["psi"] - s.get("e_psi", np.zeros_like(s["psi"]))
    nx, ny = -np.sin(heading), np.cos(heading)
    cx, cy = s["x"] - s["e_y"] * nx, s["y"] - s["e_y"] * ny
    half = lane_width / 2
    return {name: (cx + off * nx, cy + off * ny) for name, off in
            (("right edge", -half), ("centre line", half), ("left edge", half + lane_width))}


def plot_birds_eye(src: str | Path | Mapping[str, np.ndarray], png_path: str | Path,
                   title: str = "", lane_width: float = LANE_WIDTH, controller_on: bool = True,
                   svg: bool = True) -> Path:
    """Road lanes, the ego path (coloured by LoSA when the controller acts) and the traffic
    vehicles' paths, with markers every 2 s so relative positions can be read off."""
    s = _series(src)
    fig, ax = plt.subplots(figsize=(10, 3.6))
    fig.subplots_adjust(left=0.08, right=0.8, top=0.9, bottom=0.14)
    _draw_birds_eye(fig, ax, s, lane_width, controller_on)
    ax.set_title(title or "bird's-eye view (axes not to scale)", fontsize=10)
    return _save(fig, Path(png_path), svg)


# --- validation plots (scmil validate) -------------------------------------------------------

#: units of the signals the validation overlays (y axes say them)
SIGNAL_UNITS = {"x": "m", "y": "m", "psi": "rad", "vx": "m/s", "vy": "m/s", "r": "rad/s",
                "ay": "m/s²", "Fyf": "N", "theta": "rad", "omega": "rad/s", "delta": "rad",
                "T_assist": "N·m", "T_mpc": "N·m", "T_loha": "N·m", "LoHA": "-", "LoSA": "-",
                "e_y": "m"}


def plot_overlay(path: str | Path, title: str, t: np.ndarray, fmu: Mapping[str, np.ndarray],
                 ref: Mapping[str, np.ndarray], signals: Sequence[str], svg: bool = False
                 ) -> Path:
    """An FMU's signals over their reference: reference thick, light and solid, FMU thin,
    dark and dashed (distinguishable in colour and in grey), one panel per signal with its
    unit; the title is wrapped so it is never cut off."""
    import textwrap

    fig, axes = plt.subplots(len(signals), 1, sharex=True, figsize=(7, 1.5 * len(signals) + 0.9),
                             constrained_layout=True)
    axes = np.atleast_1d(axes)
    for ax, s in zip(axes, signals, strict=True):
        ax.plot(t, ref[s], color=C["sky"], lw=3.2, label="reference")
        ax.plot(t, fmu[s], color=C["vermillion"], lw=1.1, ls=(0, (4, 2)), label="FMU")
        ax.set_ylabel(f"{s} [{SIGNAL_UNITS.get(s, '-')}]")
        ax.grid(True, alpha=0.3)
    _legend(axes[0])
    fig.suptitle(textwrap.fill(title, 70), fontsize=9)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, Path(path), svg)


def plot_convergence(path: str | Path, curves: Sequence[tuple[str, Sequence[float],
                                                               Sequence[float]]],
                     svg: bool = False) -> Path:
    """Error against the communication step (log-log) with an order-1 reference line per
    curve; ticks at the steps themselves in ms (no overlapping minor labels)."""
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    fig, ax = plt.subplots(figsize=(6.5, 3.8), constrained_layout=True)
    styles = [(C["blue"], "o"), (C["vermillion"], "s"), (C["green"], "^")]
    ticks: set[float] = set()
    for i, (label, steps, errors) in enumerate(curves):
        h = np.asarray(steps) * 1e3
        colour, marker = styles[i % len(styles)]
        ax.loglog(h, errors, marker=marker, color=colour, label=label)
        ax.loglog(h, errors[-1] * h / h[-1], "--", color="0.5", lw=1)
        ticks.update(float(x) for x in h)
    ax.xaxis.set_major_locator(FixedLocator(sorted(ticks)))
    ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda x, _: f"{x:g}"))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("communication step of the plant [ms]  (dashed grey: order 1)")
    ax.set_ylabel("max error [m]")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, Path(path), svg)
