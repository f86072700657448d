"""Sweep files (TOML): what is varied, how it is sampled, and the runs that come out.

```toml
[sweep]
name = "robustness"
scenarios = ["overtake_high_risk"]     # bundled names, or files relative to this file
design = "lhs"           # how distributions are sampled: random | lhs | sobol | saltelli
samples = 16             # points drawn (saltelli: base samples N; runs = N * (D + 2))
seed = 7                 # same file -> same runs, whatever the workers
pass_threshold = 0.95    # JUnit: a requirement passes when its pass rate is >= this
thresholds = { "S1-AY" = 1.0 }   # per requirement (optional)
map = ["S1-CLEARANCE"]   # what the pass/fail map of a grid shows (default: every requirement)
timeout = 120            # s of wall time per run before it is stopped (aborted)

[set]                    # fixed values for every run
"scenario.duration" = 10.0

[[param]]                # a list ...
path = "plant.Vehicle.m.scale"
values = [0.9, 1.0, 1.1]
[[param]]                # ... a range with a count (both: full grid) ...
path = "plant.Vehicle.Cf.scale"
range = [0.8, 1.2]
count = 3
also = ["plant.Vehicle.Cr.scale"]    # the same value goes to these paths too
[[param]]                # ... or a distribution: uniform, normal, truncnorm, loguniform
path = "plant.Vehicle.mu"
distribution = "uniform"
low = 0.5
high = 1.0

[[param]]                # no path: a variable for [derive] only
name = "closing_speed"
range = [1.0, 12.0]
count = 8

[derive]                 # paths computed from sweep variables (by name) and scenario paths
"traffic.left.speed" = "ego.speed + closing_speed"
```

Runs = the grid (every combination of the list/range parameters) x the drawn points of the
distribution parameters x the scenarios. Each run's scenario tables are the base scenario's
with the values set at their paths, validated by the scenario loader before anything runs.

Limits (docs/architecture.md, "Sweeps"): the number of runs is computed from the file
before any array is drawn, and a sweep of more than :data:`MAX_RUNS` runs is refused naming
the key that makes it that big; at most :data:`MAX_PARAMS` ``[[param]]``; a ``[derive]``
expression of at most 1000 characters and 100 levels of nesting (:mod:`harness.sweep.paths`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import warnings
from collections.abc import Mapping
from copy import deepcopy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import UserError
from harness.inputs import read_toml
from harness.scenario.bundled import SWEEP_DIR
from harness.scenario.loader import Scenario, read_scenario_data, scenario_from_data
from harness.sweep.paths import (
    PathError,
    check_expression,
    evaluate,
    get_path,
    set_path,
    split_path,
)

DESIGNS = ("random", "lhs", "sobol", "saltelli")
#: most runs one sweep may plan: each planned run holds its validated scenario tables
#: (~5 KB) and costs ~0.4 ms to plan (measured: 10^5 S1 runs in 44 s, 504 MB resident; and
#: 10^5 scenario files in the store); split a bigger study into several sweeps
MAX_RUNS = 100_000
#: most ``[[param]]`` of one sweep (each is a column of every row and a dimension of the design)
MAX_PARAMS = 100
DISTRIBUTIONS = {  # name: required keys
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "truncnorm": ("mean", "std", "low", "high"),
    "loguniform": ("low", "high"),
}


class SweepError(UserError):
    """A sweep file that cannot run: names the file, the key or sample, and the problem."""


@dataclass(frozen=True)
class Param:
    name: str
    path: str | None
    also: tuple[str, ...] = ()
    values: tuple[float, ...] | None = None  # grid parameter
    distribution: str | None = None  # sampled parameter
    args: Mapping[str, float] = field(default_factory=dict)
    description: str = ""

    @property
    def is_grid(self) -> bool:
        return self.values is not None

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Unit-interval points to values (inverse CDF)."""
        from scipy import stats

        a = self.args
        if self.distribution == "uniform":
            d = stats.uniform(loc=a["low"], scale=a["high"] - a["low"])
        elif self.distribution == "normal":
            d = stats.norm(loc=a["mean"], scale=a["std"])
        elif self.distribution == "truncnorm":
            d = stats.truncnorm((a["low"] - a["mean"]) / a["std"],
                                (a["high"] - a["mean"]) / a["std"], loc=a["mean"], scale=a["std"])
        else:
            d = stats.loguniform(a["low"], a["high"])
        return d.ppf(np.clip(u, 1e-12, 1.0 - 1e-12))


@dataclass(frozen=True)
class Run:
    """One run of the sweep: its scenario tables (validated) and where its values came from."""

    index: int
    run_id: str
    scenario: str  # stem of the base scenario
    values: Mapping[str, float]  # sweep variable name -> value
    data: Mapping[str, Any]  # the scenario's TOML tables with the values set
    base_path: Path


@dataclass
class SweepSpec:
    path: Path
    name: str
    description: str
    scenarios: tuple[Path, ...]
    design: str
    samples: int
    seed: int
    pass_threshold: float
    timeout: float
    params: tuple[Param, ...]
    fixed: Mapping[str, Any]
    derive: Mapping[str, str]
    #: per-requirement pass-rate thresholds overriding ``pass_threshold``
    thresholds: Mapping[str, float] = field(default_factory=dict)
    #: requirements the pass/fail map shows (empty: a run passes when all its requirements do)
    map_requirements: tuple[str, ...] = ()
    #: kinds of requirement the runs are judged on (reports/requirements.py KINDS): by
    #: default the functional ones, which must hold for every driver; the paper's
    #: reproduction bands describe its one driver and are judged only when a sweep asks
    judge: tuple[str, ...] = ("functional",)
    runs: list[Run] = field(default_factory=list)
    #: the unit-cube design of the sampled parameters (rows = points), for Sobol' analysis
    unit_points: np.ndarray | None = None

    def manifest(self) -> dict[str, Any]:
        """What the report needs to know about the sweep (JSON-safe)."""
        return {
            "name": self.name, "description": self.description, "file": str(self.path),
            "scenarios": [p.stem for p in self.scenarios], "design": self.design,
            "samples": self.samples, "seed": self.seed, "pass_threshold": self.pass_threshold,
            "thresholds": dict(self.thresholds), "map": list(self.map_requirements),
            "judge": list(self.judge), "timeout": self.timeout, "runs": len(self.runs),
            "params": [{"name": p.name, "path": p.path, "also": list(p.also),
                        "values": list(p.values) if p.values is not None else None,
                        "distribution": p.distribution, "args": dict(p.args),
                        "description": p.description} for p in self.params],
            "fixed": dict(self.fixed), "derive": dict(self.derive),
            "grid_shape": [len(p.values) for p in self.params if p.is_grid],
        }


def _num(c: Any, where: str, path: Path) -> float:
    if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
        raise SweepError(f"{path}: {where}: expected a finite number, got {c!r}")
    return float(c)


def _param(raw: Any, i: int, path: Path) -> Param:
    w = f"param[{i + 1}]"
    if not isinstance(raw, dict):
        raise SweepError(f"{path}: {w}: expected a table [[param]]")
    allowed = {"path", "name", "also", "values", "range", "count", "distribution",
               "description", "low", "high", "mean", "std"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise SweepError(f"{path}: {w}.{unknown[0]}: unknown key; allowed: "
                         f"{', '.join(sorted(allowed))}")
    p = raw.get("path")  # None: a variable of [derive] expressions only
    if p is None and "name" not in raw:
        raise SweepError(f"{path}: {w}: give a path (where the value goes) or a name (a "
                         "variable for [derive])")
    try:
        if p is not None:
            split_path(p)
        also = tuple(raw.get("also", ()))
        for a in also:
            split_path(a)
    except PathError as e:
        raise SweepError(f"{path}: {w}.path: {e}") from None
    name = raw.get("name", p)
    if not isinstance(name, str) or not name:
        raise SweepError(f"{path}: {w}.name: expected a non-empty string")
    kinds = [k for k in ("values", "range", "distribution") if k in raw]
    if len(kinds) != 1:
        raise SweepError(f"{path}: {w}: give exactly one of values, range (+ count) or "
                         f"distribution (got {', '.join(kinds) or 'none'})")
    desc = str(raw.get("description", ""))
    if kinds[0] == "values":
        vals = raw["values"]
        if not isinstance(vals, list) or not vals:
            raise SweepError(f"{path}: {w}.values: expected a non-empty list of numbers")
        if len(vals) > MAX_RUNS:
            raise SweepError(f"{path}: {w}.values: {len(vals)} values; a sweep has at most "
                             f"{MAX_RUNS} runs")
        return Param(name, p, also, tuple(_num(v, f"{w}.values", path) for v in vals),
                     description=desc)
    if kinds[0] == "range":
        r, n = raw["range"], raw.get("count")
        if not isinstance(r, list) or len(r) != 2:
            raise SweepError(f"{path}: {w}.range: expected [low, high]")
        lo, hi = (_num(v, f"{w}.range", path) for v in r)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise SweepError(f"{path}: {w}.count: a range needs an integer count >= 1, got {n!r}")
        if n > MAX_RUNS:  # before linspace allocates it
            raise SweepError(f"{path}: {w}.count: {n} values; a sweep has at most {MAX_RUNS} "
                             "runs")
        vals = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
        return Param(name, p, also, tuple(float(v) for v in vals), description=desc)
    dist = raw["distribution"]
    if dist not in DISTRIBUTIONS:
        raise SweepError(f"{path}: {w}.distribution: {dist!r} is not one of "
                         f"{', '.join(DISTRIBUTIONS)}")
    args = {}
    for k in DISTRIBUTIONS[dist]:
        if k not in raw:
            raise SweepError(f"{path}: {w}.{k}: missing (a {dist} distribution needs "
                             f"{', '.join(DISTRIBUTIONS[dist])})")
        args[k] = _num(raw[k], f"{w}.{k}", path)
    extra = sorted(set(raw) & {"low", "high", "mean", "std"} - set(args))
    if extra:
        raise SweepError(f"{path}: {w}.{extra[0]}: not used by a {dist} distribution")
    if "low" in args and not args["low"] < args["high"]:
        raise SweepError(f"{path}: {w}: low {args['low']:g} must be < high {args['high']:g}")
    if "std" in args and args["std"] <= 0:
        raise SweepError(f"{path}: {w}.std: must be > 0")
    if dist == "loguniform" and args["low"] <= 0:
        raise SweepError(f"{path}: {w}.low: a log-uniform distribution needs low > 0")
    return Param(name, p, also, None, dist, args, desc)


def _unit_points(spec: SweepSpec, dims: int) -> np.ndarray:
    """The design in the unit cube: ``samples`` x ``dims`` (same seed -> same points)."""
    from scipy.stats import qmc

    n = spec.samples
    if spec.design == "random":
        return np.random.default_rng(spec.seed).random((n, dims))
    if spec.design == "lhs":
        return qmc.LatinHypercube(d=dims, seed=np.random.default_rng(spec.seed)).random(n)
    if spec.design == "sobol":
        with warnings.catch_warnings():  # balance properties want a power of 2; allowed anyway
            warnings.simplefilter("ignore", UserWarning)
            return qmc.Sobol(d=dims, scramble=True, seed=np.random.default_rng(spec.seed)).random(n)
    from SALib.sample import sobol as salib_sobol

    problem = {"num_vars": dims, "names": [f"x{i}" for i in range(dims)],
               "bounds": [[0.0, 1.0]] * dims}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return salib_sobol.sample(problem, n, calc_second_order=False, seed=spec.seed)


def run_id(scenario: str, data: Mapping[str, Any], fmu_hashes: Mapping[str, str]) -> str:
    """Hash of everything a run depends on: its full scenario tables and the FMUs' contents."""
    doc = json.dumps({"scenario": scenario, "data": data, "fmus": dict(sorted(fmu_hashes.items()))},
                     sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


def _resolve_scenario(item: Any, spec_path: Path, i: int) -> Path:
    if not isinstance(item, str) or not item:
        raise SweepError(f"{spec_path}: sweep.scenarios[{i + 1}]: expected a scenario name or file")
    rel = spec_path.parent / item
    return rel if rel.is_file() else Path(item)


def load_sweep(path: str | Path, fmu_hashes: Mapping[str, str] | None = None) -> SweepSpec:
    """Read a sweep file, draw its samples and validate every run's scenario (see module doc).

    A bare name means a bundled sweep (``harness/scenario/sweeps/<name>.toml``).
    ``fmu_hashes`` (model -> SHA-256) go into the run ids.
    """
    path = Path(path)
    if not path.is_file() and not path.suffix and (SWEEP_DIR / f"{path}.toml").is_file():
        path = SWEEP_DIR / f"{path}.toml"
    # a folder, a FIFO, a binary or Latin-1 file, a syntax error: one line naming the file
    raw = read_toml(path, "sweep file", SweepError)
    unknown = sorted(set(raw) - {"sweep", "param", "set", "derive"})
    if unknown:
        raise SweepError(f"{path}: {unknown[0]}: unknown table; allowed: sweep, param, set, derive")
    sw = raw.get("sweep")
    if not isinstance(sw, dict):
        raise SweepError(f"{path}: sweep: missing (required): a [sweep] table")
    allowed = {"name", "description", "scenarios", "design", "samples", "seed",
               "pass_threshold", "thresholds", "map", "timeout", "judge"}
    bad = sorted(set(sw) - allowed)
    if bad:
        raise SweepError(f"{path}: sweep.{bad[0]}: unknown key; allowed: "
                         f"{', '.join(sorted(allowed))}")
    scen = sw.get("scenarios")
    if isinstance(scen, str):
        scen = [scen]
    if not isinstance(scen, list) or not scen:
        raise SweepError(f"{path}: sweep.scenarios: missing (required): a list of scenarios")
    design = sw.get("design", "lhs")
    if design not in DESIGNS:
        raise SweepError(f"{path}: sweep.design: {design!r} is not one of {', '.join(DESIGNS)}")
    samples, seed = sw.get("samples", 0), sw.get("seed", 0)
    for key, v in (("samples", samples), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise SweepError(f"{path}: sweep.{key}: expected an integer >= 0, got {v!r}")
    threshold = _num(sw.get("pass_threshold", 1.0), "sweep.pass_threshold", path)
    if not 0.0 <= threshold <= 1.0:
        raise SweepError(f"{path}: sweep.pass_threshold: {threshold:g} must be in [0, 1]")
    thresholds = sw.get("thresholds", {})
    if not isinstance(thresholds, dict):
        raise SweepError(f"{path}: sweep.thresholds: expected a table of ID = pass rate")
    for rid, v in thresholds.items():
        if not 0.0 <= _num(v, f"sweep.thresholds.{rid}", path) <= 1.0:
            raise SweepError(f"{path}: sweep.thresholds.{rid}: {v:g} must be in [0, 1]")
    map_ids = sw.get("map", [])
    if not isinstance(map_ids, list) or not all(isinstance(x, str) for x in map_ids):
        raise SweepError(f"{path}: sweep.map: expected a list of requirement IDs")
    from reports.requirements import load_catalogue

    unknown_ids = [x for x in (*thresholds, *map_ids) if x not in load_catalogue()]
    if unknown_ids:
        raise SweepError(f"{path}: sweep: unknown requirement ID {unknown_ids[0]!r} "
                         "(not in the catalogue)")
    from reports.requirements import KINDS

    kinds = sw.get("judge", ["functional"])
    if (not isinstance(kinds, list) or not kinds
            or not all(isinstance(k, str) and k in KINDS for k in kinds)):
        raise SweepError(f"{path}: sweep.judge: expected a non-empty list of requirement kinds "
                         f"({', '.join(KINDS)}), got {kinds!r}")
    cat = load_catalogue()
    unjudged = [x for x in (*thresholds, *map_ids) if cat[x].kind not in kinds]
    if unjudged:
        raise SweepError(f"{path}: sweep: {unjudged[0]} is a {cat[unjudged[0]].kind!r} "
                         f"requirement, which this sweep does not judge (sweep.judge = "
                         f"{kinds!r}); add its kind to sweep.judge")
    timeout = _num(sw.get("timeout", 300.0), "sweep.timeout", path)
    if timeout <= 0:
        raise SweepError(f"{path}: sweep.timeout: must be > 0")
    params_raw = raw.get("param", [])
    if not isinstance(params_raw, list):
        raise SweepError(f"{path}: param: expected an array of tables [[param]]")
    if len(params_raw) > MAX_PARAMS:
        raise SweepError(f"{path}: param: {len(params_raw)} [[param]] tables; a sweep varies "
                         f"at most {MAX_PARAMS}")
    params = tuple(_param(p, i, path) for i, p in enumerate(params_raw))
    names = [p.name for p in params]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SweepError(f"{path}: param: duplicate name {dup[0]!r}")
    fixed = raw.get("set", {})
    derive = raw.get("derive", {})
    for key, table in (("set", fixed), ("derive", derive)):
        if not isinstance(table, dict):
            raise SweepError(f"{path}: {key}: expected a table of \"path\" = value")
    for p, expr in derive.items():
        if not isinstance(expr, str):
            raise SweepError(f"{path}: derive.{p}: expected an expression string, got {expr!r}")
        try:
            check_expression(expr)
        except PathError as e:
            raise SweepError(f"{path}: derive.{p}: {e}") from None
    sampled = [p for p in params if not p.is_grid]
    if sampled and samples < 1:
        raise SweepError(f"{path}: sweep.samples: distributions need samples >= 1")
    if design == "saltelli" and any(p.is_grid for p in params):
        raise SweepError(f"{path}: sweep.design: 'saltelli' needs every param to be a "
                         "distribution (Sobol' indices)")
    _check_plant_paths(path, params, fixed, derive)
    check_run_count(path, params, samples, design, len(scen))
    spec = SweepSpec(path, str(sw.get("name", path.stem)), str(sw.get("description", "")),
                     tuple(_resolve_scenario(s, path, i) for i, s in enumerate(scen)),
                     design, samples, seed, threshold, timeout, params, fixed, derive,
                     thresholds={k: float(v) for k, v in thresholds.items()},
                     map_requirements=tuple(map_ids), judge=tuple(kinds))
    spec.unit_points = _unit_points(spec, len(sampled)) if sampled else None
    spec.runs = _plan(spec, fmu_hashes or {})
    return spec


def _check_plant_paths(path: Path, params: tuple[Param, ...], fixed: Mapping[str, Any],
                       derive: Mapping[str, str]) -> None:
    """A ``plant.<FMU>...`` path must name a plant FMU the runner has (a typo would fail every
    run instead of the sweep file)."""
    from harness.scenario.runner import PLANT_UNITS

    where = [(f"param[{i + 1}].path" if q == p.path else f"param[{i + 1}].also", q)
             for i, p in enumerate(params) for q in (p.path, *p.also) if q]
    where += [(f"set.{q}", q) for q in fixed] + [(f"derive.{q}", q) for q in derive]
    for key, q in where:
        try:
            parts = split_path(q)
        except PathError as e:
            raise SweepError(f"{path}: {key}: {e}") from None
        if parts[0] == "plant" and len(parts) > 1 and parts[1] not in PLANT_UNITS:
            import difflib

            close = difflib.get_close_matches(str(parts[1]), list(PLANT_UNITS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SweepError(f"{path}: {key}: {q!r}: unknown FMU {parts[1]!r}{hint}; plant "
                             f"overrides exist for {', '.join(PLANT_UNITS)}")


def _count(n: int) -> str:
    """A count for a message: exact while short, else in powers of ten (never overflows)."""
    return str(n) if n < 10**7 else f"{float(n):.3g}" if n < 10**300 else "more than 1e300"


def check_run_count(path: Path, params: tuple[Param, ...], samples: int, design: str,
                    n_scenarios: int) -> int:
    """The number of runs the file asks for, computed from its keys before anything is drawn
    (grid = product of the list / range lengths; drawn points = ``samples``, Saltelli
    ``samples * (D + 2)``; times the scenarios); more than :data:`MAX_RUNS` is a
    :class:`SweepError` naming the key that makes the sweep that big."""
    factors: list[tuple[str, int]] = [(f"param[{i + 1}] ({p.name})", len(p.values or ()))
                                      for i, p in enumerate(params) if p.is_grid]
    dims = sum(not p.is_grid for p in params)
    if dims:
        points = samples * (dims + 2) if design == "saltelli" else samples
        factors.append(("sweep.samples", points))
    factors.append(("sweep.scenarios", n_scenarios))
    total = math.prod(n for _, n in factors)  # Python ints: no overflow
    if total > MAX_RUNS:
        key = max(factors, key=lambda f: f[1])[0]
        grid = math.prod(n for k, n in factors if k.startswith("param"))
        drawn = (f"{_count(samples)} x ({dims} + 2) Saltelli points"
                 if design == "saltelli" and dims
                 else f"{_count(samples)} drawn points" if dims else "no drawn points")
        raise SweepError(f"{path}: {key}: the sweep would have {_count(total)} runs (grid "
                         f"{_count(grid)} x {drawn} x {n_scenarios} scenario(s)); the limit is "
                         f"{MAX_RUNS} runs: make it smaller or split it into several sweeps")
    return total


def _points(spec: SweepSpec) -> list[dict[str, float]]:
    """Every combination of values: grid (first parameter slowest) x drawn points."""
    grid = [p for p in spec.params if p.is_grid]
    sampled = [p for p in spec.params if not p.is_grid]
    combos = list(itertools.product(*(p.values for p in grid))) if grid else [()]
    draws: list[dict[str, float]] = [{}]
    if sampled:
        cols = [p.ppf(spec.unit_points[:, j]) for j, p in enumerate(sampled)]
        draws = [{p.name: float(cols[j][k]) for j, p in enumerate(sampled)}
                 for k in range(spec.unit_points.shape[0])]
    out = []
    for combo in combos:
        g = {p.name: float(v) for p, v in zip(grid, combo, strict=True)}
        out += [{**g, **d} for d in draws]
    return [{p.name: pt[p.name] for p in spec.params} for pt in out]  # file order


def _plan(spec: SweepSpec, fmu_hashes: Mapping[str, str]) -> list[Run]:
    points = _points(spec)
    runs: list[Run] = []
    from reports.requirements import load_catalogue

    catalogue = load_catalogue()
    for scen_path in spec.scenarios:
        base_path, base = read_scenario_data(scen_path)
        stem = base_path.stem
        for k, pt in enumerate(points):
            index = len(runs)
            where = f"{spec.path}: sample {index} (scenario {stem}, point {k})"
            data = deepcopy(base)
            try:
                for p, v in spec.fixed.items():
                    set_path(data, p, deepcopy(v))
                for prm in spec.params:
                    for p in (prm.path, *prm.also) if prm.path else prm.also:
                        set_path(data, p, pt[prm.name])
                for p, expr in spec.derive.items():
                    set_path(data, p, evaluate(expr, pt, data))
            except PathError as e:
                raise SweepError(f"{where}: {e}") from None
            except ZeroDivisionError:
                raise SweepError(f"{where}: derive: division by zero") from None
            try:
                scenario_from_data(data, base_path, catalogue)
            except UserError as e:
                shown = ", ".join(f"{n} = {v:.6g}" for n, v in pt.items())
                raise SweepError(f"{where} [{shown}]: {e}") from None
            runs.append(Run(index, run_id(stem, data, fmu_hashes), stem, pt, data, base_path))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        dups = len(ids) - len(set(ids))
        warnings.warn(f"{spec.path}: {dups} run(s) repeat another run's parameters exactly "
                      "(they run once)", stacklevel=2)
    return runs


def check_fmu_parameters(spec: SweepSpec, fmu_paths: Mapping[str, Path]) -> None:
    """Every run's plant and controller parameters against the FMUs' modelDescriptions (name,
    and the value against the variable's min/max), before anything runs."""
    from harness.fmi.fmu_unit import check_archive
    from harness.fmi.portmap import load_portmap
    from harness.scenario.bundled import default_portmap

    params: dict[str, dict[str, Any]] = {}
    for model, fmu in fmu_paths.items():
        md = check_archive(fmu).model_description  # a broken archive: one clear line
        pm = default_portmap(md.modelName)
        aliases = load_portmap(pm).parameters if pm is not None else {}
        by_name = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
        params[model] = {a: by_name[v] for a, v in aliases.items() if v in by_name} | by_name
    for run in spec.runs:
        tables = [(f"plant.{m}", m, t) for m, t in (run.data.get("plant") or {}).items()]
        ctl = (run.data.get("controller") or {}).get("parameters") or {}
        tables.append(("controller.parameters", "SharedController", ctl))
        for where, model, table in tables:
            known = params.get(model)
            shown = ", ".join(f"{n} = {v:.6g}" for n, v in run.values.items())
            at_run = f"{spec.path}: sample {run.index} (scenario {run.scenario}) [{shown}]"
            if known is None and where.startswith("plant."):  # else every run would fail
                from harness.scenario.runner import PLANT_UNITS

                raise SweepError(f"{at_run}: {where}: unknown FMU {model!r}; plant overrides "
                                 f"exist for {', '.join(PLANT_UNITS)}")
            if known is None or not isinstance(table, dict):
                continue  # the loader names a malformed table
            for name, value in table.items():
                var = known.get(name)
                at = f"{at_run}: {where}.{name}"
                if var is None:
                    raise SweepError(f"{at}: unknown parameter of {model}.fmu; it has "
                                     f"{', '.join(sorted(known))}")
                if isinstance(value, dict):
                    start = float(var.start) if var.start is not None else 0.0
                    value = (start * float(value["scale"]) if "scale" in value
                             else float(value["value"]))
                lo = float(var.min) if var.min is not None else -math.inf
                hi = float(var.max) if var.max is not None else math.inf
                if not lo <= float(value) <= hi:
                    raise SweepError(f"{at}: {float(value):.6g} is outside the FMU's range "
                                     f"[{lo:g}, {hi:g}]")


def scenario_of(run: Run, catalogue: Mapping[str, Any] | None = None) -> Scenario:
    """The validated scenario of a run (the tables were checked at planning)."""
    return scenario_from_data(run.data, run.base_path, catalogue)


def value_at(run: Run, path: str) -> Any:
    return get_path(run.data, path)
