"""Port maps: bind the harness's canonical signals to an FMU's variables.

A port map is a small TOML file per FMU (the project's own are in ``harness/scenario/portmaps/``)::

    [fmu]
    model = "Vehicle"                 # optional: the modelName it is written for (checked)
    interface = "me"                  # optional: "cs" or "me" (an FMU with both: CS by default)
    solver = "cvode"                  # optional, Model Exchange: "cvode", "rk4" or "euler"
    tolerance = 1e-6                  # optional, CVode's relative tolerance
    internal_step = 0.0005            # optional, fixed-step solvers' largest sub-step (s)

    [inputs]                          # canonical name -> FMU input
    delta = { variable = "delta", unit = "rad" }
    T_assist = { variable = "T_assist", unit = "N.m", safe = 0.0 }

    [outputs]                         # canonical name -> FMU output (or local)
    x = { variable = "x", unit = "m" }
    vx = { variable = "speed_kmh", unit = "m/s", fmu_unit = "km/h", scale = 0.2777777777777778 }

    [parameters]                      # optional aliases: harness name -> FMU parameter
    mass = "m"

    [initial]                         # how the scenario's initial pose and speed reach the FMU
    x = { variable = "x_start", unit = "m" }          # parameters or start values, any name,
    y = { variable = "y_start", unit = "m", scale = -1 }  # with unit / scale / offset
    psi = { variable = "yaw_start", unit = "rad", fmu_unit = "deg", scale = 0.017453292519943295 }
    speed = { variable = "v_start", unit = "m/s" }
    # or: pose = "own"      the FMU starts from its own pose; the harness maps it onto the
    #                       scenario's by a rigid transform (see harness.scenario.initial_state)
    # or: speed = "preroll" the scenario's speed controller brings the car to speed before t0
    #                       (needs pose = "own"; preroll_time = 20.0 s by default)

Per entry: ``variable`` (required), ``unit`` (the canonical, SI unit the harness sees,
required), ``fmu_unit`` (the unit the FMU declares; default ``unit``), ``scale`` and ``offset``
(``canonical = scale * fmu + offset`` for outputs, the inverse for inputs; default 1, 0),
``safe`` (canonical value commanded by ``safe_state()`` after a failed run, inputs only),
``description``. Only mapped variables become ports; other FMU inputs keep their start values.

``[initial]`` (optional): ``x``, ``y``, ``psi``, ``speed`` entries as above (``variable``: a
parameter, or a variable with ``initial = "exact"/"approx"`` whose start value may be set; the
FMU value is ``(canonical - offset) / scale``), or ``pose = "own"``, ``speed = "preroll"``,
``preroll_time``. Without the section the runner sets the parameters ``x0, y0, psi0, vx0``
(through ``[parameters]`` aliases), as the project's own FMUs expect; a map that settles neither
way is refused by :func:`initial_plan` with the options that fix it. Only a vehicle's map has
the section (one that binds the pose outputs ``x``, ``y``, ``psi``): in the map of a model
without that initial state (Steering, the controller) it would be ignored, so it is refused.
One FMU variable takes one value: two ``[initial]`` entries bound to the same variable, or one
bound to a variable a ``[parameters]`` alias also sets, are refused naming both.

:func:`bind` resolves a map against a model description: a missing or mistyped variable, a
wrong causality or type, or a unit different from the one the FMU declares is a
:class:`PortMapError` naming the variable, the FMU file and the map file, raised before any
step runs.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from harness.cosim.system import ConfigError, normalize_unit
from harness.inputs import read_toml

#: where the port maps of the project's own FMUs live (``<modelName>.toml``)

_ENTRY_KEYS = {"variable", "unit", "fmu_unit", "scale", "offset", "safe", "description"}
#: variable types that can become ports (FMI 2.0 names, then FMI 3.0 ones)
EXCHANGEABLE = ("Real", "Integer", "Boolean", "Float64", "Int32")


class PortMapError(ConfigError):
    """A port map that does not fit its FMU (or is malformed)."""


@dataclass(frozen=True)
class Binding:
    """One canonical port bound to one FMU variable."""

    name: str
    variable: str
    unit: str
    fmu_unit: str
    scale: float = 1.0
    offset: float = 0.0
    safe: float | None = None
    description: str = ""

    @property
    def identity(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0


#: canonical initial-state quantities of ``[initial]`` and the legacy parameters for them
INITIAL_KEYS = ("x", "y", "psi", "speed")
LEGACY_INITIAL = {"x": "x0", "y": "y0", "psi": "psi0", "speed": "vx0"}
DEFAULT_PREROLL = 20.0  # s


@dataclass(frozen=True)
class InitialSection:
    """The ``[initial]`` section: bindings for x/y/psi/speed, or ``pose="own"`` / preroll."""

    values: dict[str, Binding] = field(default_factory=dict)
    pose_own: bool = False
    preroll: bool = False
    preroll_time: float = DEFAULT_PREROLL


@dataclass(frozen=True)
class PortMap:
    inputs: tuple[Binding, ...]
    outputs: tuple[Binding, ...]
    parameters: dict[str, str] = field(default_factory=dict)
    model: str | None = None
    source: Path | None = None
    initial: InitialSection | None = None
    #: how to import the FMU (``[fmu]`` interface / solver / tolerance / internal_step): the
    #: choices travel with the map written for it; explicit arguments of ``open_fmu`` win
    import_options: dict[str, Any] = field(default_factory=dict)

    @property
    def where(self) -> str:
        return str(self.source) if self.source else "<identity port map>"


def _entry(name: str, raw: Any, section: str, src: str, is_input: bool) -> Binding:
    if isinstance(raw, str):  # shorthand: name = "variable" (unit taken from the FMU)
        raw = {"variable": raw}
    if not isinstance(raw, dict):
        raise PortMapError(f"{src}: [{section}] {name}: expected a table, got {raw!r}")
    unknown = set(raw) - _ENTRY_KEYS
    if unknown:
        raise PortMapError(
            f"{src}: [{section}] {name}: unknown key(s) {', '.join(sorted(unknown))} "
            f"(allowed: {', '.join(sorted(_ENTRY_KEYS))})"
        )
    var = raw.get("variable")
    if not isinstance(var, str) or not var:
        raise PortMapError(f"{src}: [{section}] {name}: 'variable' must be a non-empty string")
    nums = {}
    for key, default in (("scale", 1.0), ("offset", 0.0)):
        v = raw.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise PortMapError(f"{src}: [{section}] {name}: {key} must be a finite number")
        nums[key] = float(v)
    if nums["scale"] == 0.0:
        raise PortMapError(f"{src}: [{section}] {name}: scale must not be 0")
    safe = raw.get("safe")
    if safe is not None:
        if not is_input:
            raise PortMapError(f"{src}: [{section}] {name}: 'safe' applies to inputs only")
        if isinstance(safe, bool) or not isinstance(safe, int | float) or not math.isfinite(safe):
            raise PortMapError(f"{src}: [{section}] {name}: safe must be a finite number")
        safe = float(safe)
    unit = raw.get("unit")
    fmu_unit = raw.get("fmu_unit", unit)
    for key, v in (("unit", unit), ("fmu_unit", fmu_unit)):
        if v is not None and not isinstance(v, str):
            raise PortMapError(f"{src}: [{section}] {name}: {key} must be a string")
    return Binding(
        name=name,
        variable=var,
        unit="\0" if unit is None else unit,  # "\0": take the FMU's declared unit in bind()
        fmu_unit="\0" if fmu_unit is None else fmu_unit,
        scale=nums["scale"],
        offset=nums["offset"],
        safe=safe,
        description=str(raw.get("description", "")),
    )


def load_portmap(path: str | Path) -> PortMap:
    """Read and check the syntax of a port map file (see the module docstring)."""
    path = Path(path)
    data = read_toml(path, "port map", PortMapError)
    src = str(path)
    extra = set(data) - {"fmu", "inputs", "outputs", "parameters", "initial"}
    if extra:
        raise PortMapError(
            f"{src}: unknown section(s) {', '.join(sorted(extra))} "
            "(allowed: fmu, inputs, outputs, parameters, initial)"
        )
    fmu = data.get("fmu", {})
    if not isinstance(fmu, dict) or set(fmu) - _FMU_KEYS:
        extra = sorted(set(fmu) - _FMU_KEYS) if isinstance(fmu, dict) else []
        raise PortMapError(f"{src}: [fmu] must be a table of {', '.join(sorted(_FMU_KEYS))}"
                           + (f" (unknown: {', '.join(extra)})" if extra else ""))
    model = fmu.get("model")
    if model is not None and not isinstance(model, str):
        raise PortMapError(f"{src}: [fmu] model must be a string, got {model!r}")
    options = _import_options(fmu, src)
    sections = {}
    for section in ("inputs", "outputs"):
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise PortMapError(f"{src}: [{section}] must be a table")
        sections[section] = tuple(
            _entry(k, v, section, src, section == "inputs") for k, v in table.items()
        )
    params = data.get("parameters", {})
    if not isinstance(params, dict) or not all(isinstance(v, str) for v in params.values()):
        raise PortMapError(f"{src}: [parameters] must map names to FMU variable names (strings)")
    initial = _initial(data["initial"], src) if "initial" in data else None
    pose = {"x", "y", "psi"} & {b.name for b in sections["outputs"]}
    if initial is not None and not pose:
        raise PortMapError(f"{src}: [initial]: this map binds none of the vehicle pose outputs "
                           "x, y, psi, so it is not a vehicle's map, and only a vehicle has the "
                           "initial pose and speed [initial] sets (a Steering or controller "
                           "FMU starts from its own start values): remove the section")
    return PortMap(sections["inputs"], sections["outputs"], dict(params), model, path, initial,
                   options)


_FMU_KEYS = {"model", "interface", "solver", "tolerance", "internal_step"}
_CHOICES = {"interface": ("cs", "me"), "solver": ("cvode", "rk4", "euler")}


def _import_options(fmu: dict[str, Any], src: str) -> dict[str, Any]:
    """``[fmu]`` interface / solver / tolerance / internal_step, checked."""
    out: dict[str, Any] = {}
    for key, allowed in _CHOICES.items():
        if key in fmu:
            if fmu[key] not in allowed:
                raise PortMapError(f"{src}: [fmu] {key} must be one of "
                                   f"{', '.join(map(repr, allowed))}, got {fmu[key]!r}")
            out[key] = fmu[key]
    for key, (lo, hi) in {"tolerance": (0.0, 1.0), "internal_step": (0.0, math.inf)}.items():
        if key in fmu:
            v = fmu[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not lo < v < hi:
                raise PortMapError(f"{src}: [fmu] {key} must be a number in ({lo:g}, {hi:g}), "
                                   f"got {v!r}")
            out[key] = float(v)
    return out


def _initial(raw: Any, src: str) -> InitialSection:
    if not isinstance(raw, dict):
        raise PortMapError(f"{src}: [initial] must be a table")
    unknown = set(raw) - {*INITIAL_KEYS, "pose", "preroll_time"}
    if unknown:
        raise PortMapError(f"{src}: [initial]: unknown key(s) {', '.join(sorted(unknown))} "
                           f"(allowed: {', '.join(INITIAL_KEYS)}, pose, preroll_time)")
    pose = raw.get("pose")
    if pose not in (None, "own"):
        raise PortMapError(f"{src}: [initial] pose: {pose!r}; the only value is \"own\" (the "
                           "FMU starts from its own pose); or map x, y, psi instead")
    speed = raw.get("speed")
    preroll = speed == "preroll"
    if isinstance(speed, str) and not preroll:
        raise PortMapError(f"{src}: [initial] speed: {speed!r}; expected \"preroll\" or a "
                           "table { variable = ..., unit = ... }")
    values = {k: _entry(k, raw[k], "initial", src, True) for k in INITIAL_KEYS
              if k in raw and not (k == "speed" and preroll)}
    for b in values.values():
        if b.safe is not None:
            raise PortMapError(f"{src}: [initial] {b.name}: 'safe' applies to inputs only")
    t = raw.get("preroll_time", DEFAULT_PREROLL)
    if isinstance(t, bool) or not isinstance(t, int | float) or not 0 < t <= 600:
        raise PortMapError(f"{src}: [initial] preroll_time: must be a number in (0, 600] s")
    if "preroll_time" in raw and not preroll:
        raise PortMapError(f"{src}: [initial] preroll_time is given but speed is not "
                           "\"preroll\"")
    return InitialSection(values, pose == "own", preroll, float(t))


def declared_unit(var: Any) -> str:
    """The unit an FMPy ModelVariable declares (directly or through its declaredType)."""
    if getattr(var, "unit", None):
        return var.unit
    dt = getattr(var, "declaredType", None)
    return (dt.unit or "") if dt is not None else ""


def identity_portmap(md: Any) -> PortMap:
    """Every FMU input and output, under its own name and declared unit."""
    ins, outs = [], []
    for v in md.modelVariables:
        if v.causality in ("input", "output") and v.type in EXCHANGEABLE:
            u = declared_unit(v)
            b = Binding(v.name, v.name, u, u, description=v.description or "")
            (ins if v.causality == "input" else outs).append(b)
    return PortMap(tuple(ins), tuple(outs), {}, md.modelName, None)


def bind(pm: PortMap, md: Any, fmu_path: str | Path) -> PortMap:
    """Check ``pm`` against model description ``md``; returns it with units filled in."""
    variables = {v.name: v for v in md.modelVariables}
    fmu = f"FMU {Path(fmu_path).name} (model {md.modelName!r})"
    problems = []
    if pm.model is not None and pm.model != md.modelName:
        problems.append(f"the map is written for model {pm.model!r}, the FMU is {md.modelName!r}")
    resolved: dict[str, list[Binding]] = {"inputs": [], "outputs": []}
    for section, allowed in (("inputs", ("input",)), ("outputs", ("output", "local"))):
        seen: dict[str, str] = {}
        for b in getattr(pm, section):
            v = variables.get(b.variable)
            if v is None:
                close = difflib.get_close_matches(b.variable, list(variables), n=3, cutoff=0.6)
                hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
                problems.append(
                    f"[{section}] {b.name}: FMU variable {b.variable!r} not found in {fmu}{hint}"
                )
                continue
            if v.causality not in allowed:
                problems.append(
                    f"[{section}] {b.name}: FMU variable {b.variable!r} has causality "
                    f"{v.causality!r}, expected {' or '.join(allowed)}"
                )
            if v.type not in EXCHANGEABLE:
                problems.append(
                    f"[{section}] {b.name}: FMU variable {b.variable!r} is of type {v.type}; "
                    "only Real / Float64, Integer / Int32 and Boolean can be exchanged"
                )
            if b.variable in seen:
                problems.append(
                    f"[{section}] {b.name}: FMU variable {b.variable!r} is already bound to "
                    f"{seen[b.variable]!r}"
                )
            seen[b.variable] = b.name
            resolved[section].append(_units(b, v, section, fmu, problems))
    for alias, var in pm.parameters.items():
        if var not in variables:
            problems.append(f"[parameters] {alias}: FMU variable {var!r} not found in {fmu}")
    initial = pm.initial
    if initial is not None:
        values = {}
        for key, b in initial.values.items():
            v = variables.get(b.variable)
            if v is None:
                close = difflib.get_close_matches(b.variable, list(variables), n=3, cutoff=0.6)
                hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
                problems.append(f"[initial] {key}: FMU variable {b.variable!r} not found in "
                                f"{fmu}{hint}")
                continue
            if not start_settable(v):
                problems.append(
                    f"[initial] {key}: FMU variable {b.variable!r} (causality {v.causality!r}, "
                    f"variability {v.variability!r}, initial {v.initial!r}) is neither a "
                    "parameter nor a variable whose start value may be set (initial = 'exact' "
                    "or 'approx'); map another variable or use pose = \"own\" / speed = "
                    "\"preroll\"")
            values[key] = _units(b, v, "initial", fmu, problems)
        initial = replace(initial, values=values)
    if problems:
        raise PortMapError(
            f"port map {pm.where} does not fit {Path(fmu_path)}:\n  - " + "\n  - ".join(problems)
        )
    return PortMap(tuple(resolved["inputs"]), tuple(resolved["outputs"]), pm.parameters,
                   pm.model, pm.source, initial)


def start_settable(v: Any) -> bool:
    """May the harness set this variable before initialization (FMI 2.0: a non-constant
    parameter, or a variable with ``initial`` exact / approx)?"""
    if v.variability == "constant" or v.type not in EXCHANGEABLE:
        return False
    return v.causality == "parameter" or (v.causality in ("local", "output")
                                          and v.initial in ("exact", "approx"))


def _units(b: Binding, v: Any, section: str, fmu: str, problems: list[str]) -> Binding:
    """``b`` with its units filled in from the FMU; unit problems appended to ``problems``."""
    fmu_decl = declared_unit(v)
    fmu_unit = fmu_decl if b.fmu_unit == "\0" else b.fmu_unit
    unit = fmu_unit if b.unit == "\0" else b.unit
    if fmu_decl and normalize_unit(fmu_decl) != normalize_unit(fmu_unit):
        problems.append(
            f"[{section}] {b.name}: unit mismatch, the map expects {b.variable!r} in "
            f"{fmu_unit!r} but {fmu} declares {fmu_decl!r}"
        )
    if b.identity and normalize_unit(unit) != normalize_unit(fmu_unit):
        problems.append(
            f"[{section}] {b.name}: unit {unit!r} differs from fmu_unit {fmu_unit!r} "
            "but no scale/offset converts between them"
        )
    return replace(b, unit=unit, fmu_unit=fmu_unit)


@dataclass(frozen=True)
class InitialPlan:
    """How the scenario's initial pose and speed reach one vehicle FMU (see :func:`initial_plan`).

    ``legacy``: the parameters ``x0, y0, psi0, vx0`` (aliased by ``[parameters]``); else the
    ``[initial]`` bindings, ``pose_own`` (rigid transform of the FMU's own pose) and
    ``preroll`` (speed reached before t0 in ``preroll_time`` s)."""

    legacy: bool
    bindings: dict[str, Binding] = field(default_factory=dict)
    pose_own: bool = False
    preroll: bool = False
    preroll_time: float = DEFAULT_PREROLL

    def parameters(self, x: float, y: float, psi: float, speed: float) -> dict[str, float]:
        """The values to set before initialization, keyed as the FMU unit resolves them."""
        canon = {"x": x, "y": y, "psi": psi, "speed": speed}
        if self.legacy:
            return {LEGACY_INITIAL[k]: canon[k] for k in INITIAL_KEYS}
        return {b.variable: (canon[k] - b.offset) / b.scale for k, b in self.bindings.items()}


_FIX = ("add an [initial] section to the port map: x, y, psi = { variable = \"<parameter or "
        "start value>\", unit = ..., scale = ..., offset = ... } or pose = \"own\" (the FMU "
        "starts from its own pose; the harness maps it onto the scenario's by a rigid "
        "transform); and speed = { variable = ... } or speed = \"preroll\" (the speed "
        "controller brings the car to the scenario's speed before t = 0)")


def initial_plan(pm: PortMap, md: Any, fmu_path: str | Path) -> InitialPlan:
    """Check that ``pm`` (bound) settles the initial pose and speed; refuse with the fix."""
    where = f"port map {pm.where} for {Path(fmu_path).name}"
    ini = pm.initial
    if ini is None:
        params = {v.name for v in md.modelVariables if v.causality == "parameter"}
        missing = [n for n in LEGACY_INITIAL.values() if pm.parameters.get(n, n) not in params]
        if missing:
            raise PortMapError(
                f"{where}: the initial state is not settled: without an [initial] section the "
                f"runner sets the parameters {', '.join(LEGACY_INITIAL.values())} (or their "
                f"[parameters] aliases), and the FMU has no parameter for "
                f"{', '.join(map(repr, missing))}; fix: {_FIX}")
        return InitialPlan(legacy=True)
    problems = []
    pose = [k for k in ("x", "y", "psi") if k in ini.values]
    if ini.pose_own and pose:
        problems.append(f"pose = \"own\" and {', '.join(pose)} are both given: keep one")
    elif not ini.pose_own and len(pose) < 3:
        lack = [k for k in ("x", "y", "psi") if k not in pose]
        problems.append(f"{', '.join(lack)} not settled: map {' and '.join(lack)} "
                        "(= { variable = ... }) or set pose = \"own\"")
    if not ini.preroll and "speed" not in ini.values:
        problems.append("speed not settled: map speed = { variable = ... } or set "
                        "speed = \"preroll\"")
    if ini.preroll and not ini.pose_own:
        problems.append("speed = \"preroll\" moves the car before t = 0, so the pose must be "
                        "mapped from where it ends: set pose = \"own\"")
    taken: dict[str, str] = {var: f"[parameters] {alias}" for alias, var in pm.parameters.items()}
    for key, b in ini.values.items():
        if pm.parameters.get(LEGACY_INITIAL[key]) == b.variable:
            continue  # the legacy alias of this very quantity (x0 for x): the same value
        if b.variable in taken:  # one variable, two values: which one would win?
            problems.append(f"{key} is bound to FMU variable {b.variable!r}, which "
                            f"{taken[b.variable]} also sets: each initial quantity needs a "
                            "variable of its own")
        taken.setdefault(b.variable, f"[initial] {key}")
    if problems:
        raise PortMapError(f"{where}: [initial]: " + "; ".join(problems))
    return InitialPlan(False, dict(ini.values), ini.pose_own, ini.preroll, ini.preroll_time)
