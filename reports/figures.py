"""Plots of a run: the paper's Figure 4 layout and a bird's-eye view of road, ego and traffic.

Both read a results ``timeseries.csv`` and tolerate missing columns (a panel without data says
so), so they work on partial runs and on third-party vehicle FMUs that record fewer signals.
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from reports.timeseries import Series, read_timeseries  # noqa: E402

LANE_WIDTH = 3.5  # m, default when the run does not say (two-lane road, ego lane centred at 0)
TTC_CLIP = 10.0  # s, = harness.world.risk.TTC_MAX (the data's clip; a test keeps them equal)

# (column, label, colour) per panel of Figure 4
_TORQUES = [("T_driver", "driver", "tab:blue"), ("T_assist", "assist", "tab:red"),
            ("T_mpc", "MPC", "tab:green"), ("T_loha", "LoHA", "tab:purple")]
_AUTHORITY = [("LoHA", "LoHA", "tab:purple"), ("LoSA", "LoSA", "tab:orange")]


def _panel(ax: plt.Axes, s: Series, cols: list[tuple[str, str, str]], ylabel: str) -> bool:
    drawn = False
    for col, label, colour in cols:
        if col in s:
            ax.plot(s["time"], s[col], color=colour, lw=1.2, label=label)
            drawn = True
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if drawn:
        ax.legend(loc="upper right", fontsize=8, ncol=len(cols))
    else:
        _no_data(ax, ", ".join(c for c, _, _ in cols))
    return drawn


def _shade(axes, t: np.ndarray, flag: np.ndarray) -> None:
    """Grey bands over every panel where ``flag`` holds (the left car alongside)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], flag.astype(int), [0]))))
    for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
        for ax in axes:
            ax.axvspan(t[i0], t[min(i1, len(t) - 1)], color="0.85", zorder=0, lw=0)
    axes[-1].text(t[edges[0]], TTC_CLIP * 0.95, " alongside", va="top", fontsize=8, color="0.3")


def _no_data(ax: plt.Axes, what: str) -> None:
    ax.text(0.5, 0.5, f"not recorded: {what}", transform=ax.transAxes, ha="center",
            va="center", color="0.4", fontsize=9)


def plot_figure4(csv_path: str | Path, png_path: str | Path, title: str = "",
                 lane_width: float = LANE_WIDTH) -> Path:
    """Five stacked panels sharing time, as in the paper's Figure 4: torques, LoHA/LoSA, lateral
    error with lane markings, lateral acceleration, TTC with the left-lane vehicle (clipped)."""
    s = read_timeseries(csv_path)
    png_path = Path(png_path)
    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(9, 9.5), constrained_layout=True)
    t = s["time"]

    _panel(axes[0], s, _TORQUES, "torque [N·m]")
    _panel(axes[1], s, _AUTHORITY, "authority [-]")
    axes[1].set_ylim(-0.05, 1.05)

    ax = axes[2]
    if "e_y" in s:
        half = lane_width / 2
        for y_line, style in ((-half, "-"), (half, "--"), (half + lane_width, "-")):
            ax.axhline(y_line, color="0.35", ls=style, lw=1.0)
        ax.plot(t, s["e_y"], color="tab:blue", lw=1.2, label="e_y")
        ax.text(t[0], half + lane_width / 2, " left lane", va="center", fontsize=8, color="0.35")
        ax.text(t[0], -half / 2, " ego lane", va="center", fontsize=8, color="0.35")
        ax.legend(loc="upper right", fontsize=8)
    else:
        _no_data(ax, "e_y")
    ax.set_ylabel("lateral error [m]")
    ax.grid(True, alpha=0.3)

    _panel(axes[3], s, [("ay", "ay", "tab:blue")], "lateral acc. [m/s²]")

    ax = axes[4]
    if "ttc_left" in s:
        ttc = np.clip(np.where(np.isfinite(s["ttc_left"]), s["ttc_left"], TTC_CLIP), 0, TTC_CLIP)
        along = s["alongside_left"] > 0.5 if "alongside_left" in s else np.zeros_like(t, bool)
        # alongside there is no longitudinal TTC (the risk signal reads 0): not drawn as one
        ax.plot(t, np.where(along, np.nan, ttc), color="tab:red", lw=1.2, label="TTC left")
        ax.set_ylim(0.0, TTC_CLIP * 1.05)
        if along.any():
            _shade(axes, t, along)
            if "clearance_left" in s:
                ax2 = ax.twinx()
                ax2.plot(t, np.where(along, s["clearance_left"], np.nan), color="tab:purple",
                         lw=1.2, label="clearance left (alongside)")
                ax2.set_ylabel("clearance [m]", color="tab:purple")
                ax2.set_ylim(bottom=min(0.0, float(np.nanmin(s["clearance_left"][along]))))
                ax2.legend(loc="lower right", fontsize=8)
        ax.legend(loc="upper right", fontsize=8)
    else:
        _no_data(ax, "ttc_left")
    ax.set_ylabel(f"TTC [s] (≤{TTC_CLIP:g})")
    ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(t[0], t[-1])
    if title:
        fig.suptitle(title)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return png_path


def traffic_tracks(s: Series) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Paths of other vehicles: every ``<name>_x`` / ``<name>_y`` column pair (ego is ``x, y``)."""
    tracks = {}
    for col in s:
        m = re.fullmatch(r"(.+)_x", col)
        if m and f"{m.group(1)}_y" in s:
            tracks[m.group(1)] = (s[col], s[f"{m.group(1)}_y"])
    return tracks


def road_lines(s: Series, lane_width: float = LANE_WIDTH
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


def plot_birds_eye(csv_path: str | Path, png_path: str | Path, title: str = "",
                   lane_width: float = LANE_WIDTH) -> Path:
    """Road lanes, the ego path (coloured by LoSA when recorded) and the traffic vehicles'
    paths, with markers every 2 s so relative positions can be read off."""
    s = read_timeseries(csv_path)
    png_path = Path(png_path)
    fig, ax = plt.subplots(figsize=(10, 3.6), constrained_layout=True)
    lines = road_lines(s, lane_width)
    if lines:
        for name, (lx, ly) in lines.items():
            ax.plot(lx, ly, color="0.35", lw=1.0, ls="--" if name == "centre line" else "-")
    t = s["time"]
    marks = np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, 2.0))
    marks = marks[marks < len(t)]
    if "x" in s and "y" in s:
        if "LoSA" in s:
            sc = ax.scatter(s["x"], s["y"], c=s["LoSA"], cmap="viridis", vmin=0, vmax=1, s=2,
                            label="ego (colour: LoSA)")
            fig.colorbar(sc, ax=ax, label="LoSA", pad=0.01)
        else:
            ax.plot(s["x"], s["y"], color="tab:blue", lw=1.5, label="ego")
        ax.plot(s["x"][marks], s["y"][marks], "o", color="tab:blue", ms=3)
        for k in marks[1::2]:  # every 4 s: enough to pair ego and traffic markers by time
            ax.annotate(f"{t[k]:g} s", (s["x"][k], s["y"][k]), textcoords="offset points",
                        xytext=(0, 6), ha="center", fontsize=7, color="tab:blue")
    else:
        _no_data(ax, "x, y")
    for i, (name, (tx, ty)) in enumerate(traffic_tracks(s).items()):
        colour = f"C{(i + 3) % 10}"
        ax.plot(tx, ty, color=colour, lw=1.5, label=name)
        ax.plot(tx[marks], ty[marks], "s", color=colour, ms=3)
    ax.set_xlabel("x [m] (markers every 2 s)")
    ax.set_ylabel("y [m] (left +)")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8, ncol=4)
    ax.set_title(title or "bird's-eye view (axes not to scale)")
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return png_path
