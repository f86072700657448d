"""``scmil run SCENARIO... --out DIR``: closed-loop runs of scenario files, with results.

Per scenario it writes ``DIR/<stem>/`` (see :mod:`harness.scenario.runner`). The exit status is
1 when a requirement fails or a run fails (its partial results are kept), 2 for a bad scenario
file or command line (the call's other scenarios still run).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from harness.cosim.system import ConfigError
from harness.errors import cli_message
from harness.scenario.loader import ScenarioError, load_scenario
from harness.scenario.runner import FMU_MODELS, add_baselines, run_scenario


def _fmt(v: float | None) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.4g}"


def _model_paths(items: Sequence[str], option: str) -> dict[str, Path]:
    """``["Vehicle=my.fmu", ...]`` -> ``{"Vehicle": Path("my.fmu")}``, every file checked."""
    out: dict[str, Path] = {}
    for item in items:
        model, sep, path = item.partition("=")
        if not sep or not path:
            raise ConfigError(f"{option} {item!r}: expected MODEL=PATH")
        if model not in FMU_MODELS:
            raise ConfigError(f"{option} {item!r}: unknown model {model!r}; one of "
                              f"{', '.join(FMU_MODELS)}")
        if not Path(path).is_file():
            raise ConfigError(f"{option} {item!r}: no such file {path}")
        out[model] = Path(path)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil run", description=__doc__.split("\n")[0])
    ap.add_argument("scenarios", nargs="+", metavar="SCENARIO",
                    help="scenario files (or names of bundled ones, e.g. overtake_high_risk)")
    ap.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--no-figure", action="store_true", help="skip figure4.png")
    ap.add_argument("--fmu", action="append", default=[], metavar="MODEL=PATH",
                    help=f"use this FMU for MODEL ({', '.join(FMU_MODELS)}), e.g. a third-party "
                         "vehicle; repeatable")
    ap.add_argument("--portmap", action="append", default=[], metavar="MODEL=MAP",
                    help="port map (TOML) for MODEL; a swapped-in FMU needs one unless its "
                         "variables carry the canonical names; repeatable")
    ap.add_argument("--can-link", action="store_true",
                    help="route wheel angle/rate/driver torque and the assist command through a "
                         "virtual CAN bus (DBC frames with counter + CRC, frame supervision)")
    args = ap.parse_args(argv)
    try:
        fmu_over = _model_paths(args.fmu, "--fmu")
        portmaps = _model_paths(args.portmap, "--portmap")
        scenarios = [load_scenario(p) for p in args.scenarios]
    except (ScenarioError, ConfigError) as e:
        print(cli_message(e), file=sys.stderr)
        return 2
    from fmus.build import ensure_built
    own = [m for m in FMU_MODELS if m not in fmu_over]
    fmu_paths = {**(ensure_built(own) if own else {}), **fmu_over}
    results = []
    status = 0
    for sc in scenarios:
        try:
            r = run_scenario(sc, args.out, fmu_paths, progress=not args.no_progress,
                             figure=not args.no_figure, portmaps=portmaps,
                             can_link=args.can_link)
        except (ScenarioError, ConfigError) as e:  # this one cannot be built: run the rest
            print(cli_message(e), file=sys.stderr)
            status = 2
            continue
        results.append(r)
        mark = "PASS" if r.passed else "FAIL"
        print(f"{mark} {sc.stem}: {len(r.verdicts)} requirement(s), "
              f"{sc.duration:g} s simulated in {r.wall_time:.2f} s -> {r.out_dir}")
        if r.error:
            print(f"  run failed: {r.error}")
        for v in r.verdicts:
            flag = "ok  " if v.passed else "FAIL"
            print(f"  {flag} {v.id:<18} {v.metric:<26} {_fmt(v.measured):>10}  "
                  f"(required {v.limit_text()})")
        if not r.passed:
            status = max(status, 1)
    add_baselines(results)
    return status


if __name__ == "__main__":
    sys.exit(main())
