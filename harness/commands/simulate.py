"""``scmil simulate``: open-loop vehicle + steering driven by input profiles from a CSV file.

The system is ``profile`` (a :class:`~harness.world.profile_unit.ProfileUnit`) -> ``steering``
(``T_driver``, ``T_assist``) and ``vehicle`` (``Fx``); ``steering.delta -> vehicle.delta`` and
``vehicle.Fyf -> steering.Fyf``. Every profile column must name an input of exactly one of the
two FMUs; inputs without a column keep their start values (``Fx`` = 0: coasting). Profiles are
interpolated linearly between breakpoints (``--hold`` for zero-order hold). Results:
``DIR/timeseries.csv`` (``time`` + every output, canonical names) and ``DIR/timeseries.png``.

Example: ``scmil simulate harness/scenario/profiles/steer_step.csv --duration 5 --out results/demo``
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from harness.cosim.master import Master, SimulationError
from harness.cosim.recorder import Recorder
from harness.cosim.system import ConfigError
from harness.errors import cli_message
from harness.fmi.fmu_unit import FmuArchiveError, FmuError
from harness.fmi.portmap import PortMapError
from harness.scenario.open_loop import open_loop_system
from harness.world.profile_unit import ProfileError, ProfileUnit


def _parse_params(items: list[str]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        unit, dot, name = key.partition(".")
        if not sep or not dot or not name:
            raise ConfigError(f"--param {item!r}: expected unit.name=value, e.g. vehicle.m=1600")
        try:
            out.setdefault(unit.strip(), {})[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def plot(rec: Recorder, path: Path) -> Path:
    """Quick look: steering angle, road-wheel angle, yaw rate, lateral position."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in ("T_driver", "theta", "delta", "r", "ay", "y") if n in rec.names]
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 1.6 * len(names)), sharex=True)
    t = rec["time"]
    for ax, n in zip(list(getattr(axes, "flat", [axes])), names, strict=False):
        ax.plot(t, rec[n], lw=1)
        ax.set_ylabel(n)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]") if len(names) > 1 else None
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="scmil simulate", description=__doc__.split("\n\n")[0].split(": ", 1)[1]
    )
    ap.add_argument("profile", type=Path, help="input profile CSV (time + T_driver/T_assist/Fx)")
    ap.add_argument("--duration", type=float, default=None, help="s (default: profile end)")
    ap.add_argument("--step", type=float, default=1e-3, help="base step in s (default 0.001)")
    ap.add_argument("--record", type=float, default=None, help="record interval in s")
    ap.add_argument("--vehicle", type=Path, help="vehicle FMU (default: the project's)")
    ap.add_argument("--steering", type=Path, help="steering FMU (default: the project's)")
    ap.add_argument(
        "--portmap",
        action="append",
        default=[],
        metavar="UNIT=FILE",
        help="port map for vehicle or steering, e.g. vehicle=my_car.toml",
    )
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="UNIT.NAME=VALUE",
        help="FMU parameter, e.g. vehicle.m=1600 (repeatable)",
    )
    ap.add_argument("--hold", action="store_true", help="hold profile values (no interpolation)")
    ap.add_argument("--out", type=Path, default=Path("results/simulate"), help="output folder")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        maps: dict[str, Path] = {}
        for item in args.portmap:
            unit, sep, file = item.partition("=")
            if not sep or unit not in ("vehicle", "steering"):
                raise ConfigError(f"--portmap {item!r}: expected vehicle=FILE or steering=FILE")
            maps[unit] = Path(file)
        profile = ProfileUnit.from_csv(args.profile, interp="hold" if args.hold else "linear")
        if args.vehicle is None or args.steering is None:
            from fmus.build import ensure_built

            try:
                built = ensure_built(["Vehicle", "Steering"])
            except Exception as e:  # build errors carry the compiler's message
                raise ConfigError(f"cannot build the project's FMUs: {e}") from e
        vehicle = args.vehicle or built["Vehicle"]
        steering = args.steering or built["Steering"]
        system = open_loop_system(
            vehicle,
            steering,
            profile,
            maps.get("vehicle"),
            maps.get("steering"),
            _parse_params(args.param),
            args.step,
        )
        duration = args.duration if args.duration is not None else profile._t[-1]
        n = round(duration / args.step)
        bar = None
        if not args.quiet:
            from tqdm import tqdm

            bar = tqdm(total=n, unit="step", unit_scale=True, leave=False)
        every = max(1, n // 100)
        master = Master(
            system,
            recorder=Recorder(interval=args.record),
            progress=(lambda t, te: bar.update(every)) if bar else None,
            progress_every=every,
        )
        t_wall = time.perf_counter()
        try:
            rec = master.run(duration)
        finally:
            if bar:
                bar.close()
        wall = time.perf_counter() - t_wall
    except (ConfigError, ProfileError, PortMapError, FmuArchiveError) as e:
        print(cli_message(e), file=sys.stderr)
        return 2
    except SimulationError as e:
        out = e.recorder.to_csv(args.out / "timeseries.csv") if e.recorder else None
        print(f"scmil simulate: simulation failed: {e}", file=sys.stderr)
        if out:
            print(f"partial results ({len(e.recorder)} rows): {out}", file=sys.stderr)
        return 1
    except FmuError as e:
        print(cli_message(e), file=sys.stderr)
        return 1
    csv_path = rec.to_csv(args.out / "timeseries.csv")
    print(f"{duration:g} s simulated in {wall:.3f} s wall ({duration / wall:.0f}x real time)")
    print(f"wrote {csv_path}")
    if not args.no_plot:
        print(f"wrote {plot(rec, args.out / 'timeseries.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
