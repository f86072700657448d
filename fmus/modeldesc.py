"""Read a model's ``variables.toml`` and generate ``variables.h`` and ``modelDescription.xml``.

The TOML file is the single declaration of a model's variables (format in docs/architecture.md).
Value references are the variables' indices in the file, so the C table, the XML and the FMU agree
by construction. The XML is generated for FMI 2.0 or 3.0 and for co-simulation and/or Model
Exchange (:func:`model_description_xml`); Model Exchange needs continuous states, declared as
local variables with ``derivative = "<state>"``.
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from harness.errors import UserError

CAUSALITIES = ("parameter", "tunable", "input", "output", "local", "constant")
TYPES = ("Real", "Integer")
_C_CAUSALITY = {
    "parameter": "SCMIL_PARAMETER",
    "tunable": "SCMIL_TUNABLE",
    "input": "SCMIL_INPUT",
    "output": "SCMIL_OUTPUT",
    "local": "SCMIL_LOCAL",
    "constant": "SCMIL_LOCAL",  # read-only, fixed when the FMU was built
}
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MODEL_KEYS = {"name", "description", "internal_step", "default_step", "time_events"}
#: interfaces an FMU can provide
KINDS = ("cs", "me")
FMI_VERSIONS = ("2.0", "3.0")
#: FMI 3.0 needs one independent variable; it gets the value reference after the model's
TIME_VARIABLE = "time"
#: the variable holding the step a model integrates with; [model] internal_step must equal its start
INTERNAL_STEP_VARIABLE = "h_int"
_VAR_KEYS = {
    "name",
    "causality",
    "type",
    "start",
    "min",
    "max",
    "unit",
    "description",
    "depends_on",
    "derivative",
    "event_indicator",
}

# Log categories declared in modelDescription.xml; scmil_fmi2.c uses the same names.
LOG_CATEGORIES = (
    ("logEvents", "information messages of the FMU (initialization, reset)"),
    ("logStatusWarning", "messages logged with status fmi2Warning"),
    ("logStatusDiscard", "messages logged with status fmi2Discard"),
    ("logStatusError", "messages logged with status fmi2Error (always forwarded)"),
    ("logStatusFatal", "messages logged with status fmi2Fatal"),
    ("logStatusPending", "messages logged with status fmi2Pending"),
    ("logAll", "all messages"),
)

# SI exponents (kg, m, s, A, K, mol, cd, rad) and factor of the unit symbols a unit string may use.
_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_SYMBOLS: dict[str, tuple[tuple[int, ...], float]] = {
    "kg": ((1, 0, 0, 0, 0, 0, 0, 0), 1.0),
    "m": ((0, 1, 0, 0, 0, 0, 0, 0), 1.0),
    "s": ((0, 0, 1, 0, 0, 0, 0, 0), 1.0),
    "A": ((0, 0, 0, 1, 0, 0, 0, 0), 1.0),
    "K": ((0, 0, 0, 0, 1, 0, 0, 0), 1.0),
    "mol": ((0, 0, 0, 0, 0, 1, 0, 0), 1.0),
    "cd": ((0, 0, 0, 0, 0, 0, 1, 0), 1.0),
    "rad": ((0, 0, 0, 0, 0, 0, 0, 1), 1.0),
    "deg": ((0, 0, 0, 0, 0, 0, 0, 1), math.pi / 180.0),
    "N": ((1, 1, -2, 0, 0, 0, 0, 0), 1.0),
    "J": ((1, 2, -2, 0, 0, 0, 0, 0), 1.0),
    "W": ((1, 2, -3, 0, 0, 0, 0, 0), 1.0),
    "Pa": ((1, -1, -2, 0, 0, 0, 0, 0), 1.0),
    "Hz": ((0, 0, -1, 0, 0, 0, 0, 0), 1.0),
    "V": ((1, 2, -3, -1, 0, 0, 0, 0), 1.0),
}
_UNIT_TOKEN = re.compile(r"^([A-Za-z]+)(-?\d+)?$")


class ModelDescriptionError(UserError):
    """A variables.toml is invalid; the message names the file, the variable and the key."""


@dataclass(frozen=True)
class Variable:
    name: str
    causality: str
    type: str = "Real"
    start: float = 0.0
    min: float = -math.inf
    max: float = math.inf
    unit: str = ""
    description: str = ""
    depends_on: tuple[str, ...] = ()
    derivative: str = ""  # name of the state this local variable is the time derivative of
    event_indicator: bool = False  # a Model Exchange event indicator (local, Real)


@dataclass
class ModelInfo:
    name: str
    description: str
    default_step: float
    internal_step: float | None  # equals the h_int variable's start if the model has one
    variables: list[Variable] = field(default_factory=list)
    source: Path | None = None
    time_events: bool = False  # the model schedules time events (Model Exchange)

    def index(self, name: str) -> int:
        for i, v in enumerate(self.variables):
            if v.name == name:
                return i
        raise KeyError(name)

    @property
    def derivatives(self) -> list[int]:
        """Value references of the derivatives, in state order (the order in the file)."""
        return [i for i, v in enumerate(self.variables) if v.derivative]

    @property
    def states(self) -> list[int]:
        """Value references of the continuous states, in state order."""
        return [self.index(self.variables[i].derivative) for i in self.derivatives]

    @property
    def event_indicators(self) -> list[int]:
        return [i for i, v in enumerate(self.variables) if v.event_indicator]

    @property
    def has_events(self) -> bool:
        return self.time_events or bool(self.event_indicators)

    @property
    def kinds(self) -> tuple[str, ...]:
        """The interfaces the model can be built with: co-simulation always, Model Exchange
        when it has continuous states."""
        return ("cs", "me") if self.derivatives else ("cs",)


def unit_exponents(unit: str, where: str = "") -> tuple[tuple[int, ...], float]:
    """Parse a unit string like ``N.m.s/rad`` or ``m/s2`` into SI exponents and a factor."""
    exps = [0] * len(_BASE)
    factor = 1.0
    parts = unit.split("/")
    if len(parts) > 2 or not all(parts):
        raise ModelDescriptionError(f"{where}unit {unit!r}: use 'a.b/c.d' with at most one '/'")
    for sign, part in zip((1, -1), parts, strict=False):
        for token in part.split("."):
            if token == "1":  # dimensionless factor, as in "1/m"
                continue
            m = _UNIT_TOKEN.match(token)
            if not m or m.group(1) not in _SYMBOLS:
                known = ", ".join(_SYMBOLS)
                raise ModelDescriptionError(
                    f"{where}unit {unit!r}: unknown symbol {token!r} (known: {known}; "
                    "exponents as suffix, e.g. m2, s-2)"
                )
            base, f = _SYMBOLS[m.group(1)]
            p = int(m.group(2) or 1) * sign
            exps = [e + p * b for e, b in zip(exps, base, strict=True)]
            factor *= f**p
    return tuple(exps), factor


def _num(value: object, where: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ModelDescriptionError(f"{where}key '{key}' must be a number, got {value!r}")
    return float(value)


def load(path: Path | str) -> ModelInfo:
    """Read and validate ``variables.toml``; errors name file, variable and key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ModelDescriptionError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ModelDescriptionError(f"{path}: invalid TOML: {e}") from None

    unknown = set(data) - {"model", "variable"}
    if unknown:
        raise ModelDescriptionError(f"{path}: unknown top-level table(s) {sorted(unknown)}")
    model = data.get("model")
    if not isinstance(model, dict):
        raise ModelDescriptionError(f"{path}: missing [model] table")
    where = f"{path}: [model] "
    bad = set(model) - _MODEL_KEYS
    if bad:
        raise ModelDescriptionError(f"{where}unknown key(s) {sorted(bad)}")
    name = model.get("name")
    if not isinstance(name, str) or not _IDENT.match(name):
        raise ModelDescriptionError(f"{where}key 'name' must be a C identifier, got {name!r}")
    if "default_step" not in model:
        raise ModelDescriptionError(f"{where}missing key 'default_step'")
    default_step = _num(model["default_step"], where, "default_step")
    internal = model.get("internal_step")
    internal_step = None if internal is None else _num(internal, where, "internal_step")
    for key, val in (("default_step", default_step), ("internal_step", internal_step)):
        if val is not None and not (val > 0 and math.isfinite(val)):
            raise ModelDescriptionError(f"{where}key '{key}' must be > 0, got {val}")
    time_events = model.get("time_events", False)
    if not isinstance(time_events, bool):
        raise ModelDescriptionError(f"{where}key 'time_events' must be true or false")

    raw_vars = data.get("variable")
    if not isinstance(raw_vars, list) or not raw_vars:
        raise ModelDescriptionError(f"{path}: no [[variable]] entries")
    info = ModelInfo(
        name=name,
        description=str(model.get("description", "")),
        default_step=default_step,
        internal_step=internal_step,
        source=path,
        time_events=time_events,
    )
    seen: set[str] = set()
    for i, rv in enumerate(raw_vars):
        vname = rv.get("name")
        where = f"{path}: variable #{i + 1} ({vname!r}) "
        if not isinstance(vname, str) or not _IDENT.match(vname):
            raise ModelDescriptionError(f"{where}key 'name' must be a C identifier")
        if vname in seen:
            raise ModelDescriptionError(f"{where}key 'name': duplicate variable name")
        if vname == TIME_VARIABLE:
            raise ModelDescriptionError(
                f"{where}key 'name': {TIME_VARIABLE!r} is reserved (FMI 3.0 independent variable)"
            )
        seen.add(vname)
        bad = set(rv) - _VAR_KEYS
        if bad:
            raise ModelDescriptionError(f"{where}unknown key(s) {sorted(bad)}")
        causality = rv.get("causality")
        if causality not in CAUSALITIES:
            raise ModelDescriptionError(
                f"{where}key 'causality' must be one of {CAUSALITIES}, got {causality!r}"
            )
        vtype = rv.get("type", "Real")
        if vtype not in TYPES:
            raise ModelDescriptionError(f"{where}key 'type' must be one of {TYPES}, got {vtype!r}")
        if "start" not in rv and causality in ("parameter", "tunable", "input", "constant"):
            raise ModelDescriptionError(f"{where}missing key 'start' (required for {causality})")
        start = _num(rv.get("start", 0.0), where, "start")
        vmin = _num(rv.get("min", -math.inf), where, "min")
        vmax = _num(rv.get("max", math.inf), where, "max")
        if not math.isfinite(start):
            raise ModelDescriptionError(f"{where}key 'start' must be finite")
        if vmin > vmax:
            raise ModelDescriptionError(f"{where}key 'min' ({vmin}) is greater than 'max' ({vmax})")
        if not vmin <= start <= vmax:
            raise ModelDescriptionError(
                f"{where}key 'start' ({start}) is outside [min, max] = [{vmin}, {vmax}]"
            )
        if vtype == "Integer":
            for key, val in (("start", start), ("min", vmin), ("max", vmax)):
                if math.isfinite(val) and val != int(val):
                    raise ModelDescriptionError(f"{where}key '{key}' must be an integer")
        unit = rv.get("unit", "")
        if not isinstance(unit, str):
            raise ModelDescriptionError(f"{where}key 'unit' must be a string")
        if unit in ("1", "-"):
            unit = ""
        if unit:
            unit_exponents(unit, where)
        deps = rv.get("depends_on", [])
        if "depends_on" in rv and causality != "output":
            raise ModelDescriptionError(f"{where}key 'depends_on' is only allowed on outputs")
        if not isinstance(deps, list) or not all(isinstance(d, str) for d in deps):
            raise ModelDescriptionError(f"{where}key 'depends_on' must be a list of input names")
        derivative = rv.get("derivative", "")
        event_indicator = rv.get("event_indicator", False)
        if not isinstance(derivative, str) or not isinstance(event_indicator, bool):
            raise ModelDescriptionError(
                f"{where}key 'derivative' must be a state's name, 'event_indicator' true or false"
            )
        if (derivative or event_indicator) and (causality != "local" or vtype != "Real"):
            key = "derivative" if derivative else "event_indicator"
            raise ModelDescriptionError(f"{where}key '{key}' is only allowed on Real locals")
        info.variables.append(
            Variable(
                name=vname,
                causality=causality,
                type=vtype,
                start=start,
                min=vmin,
                max=vmax,
                unit=unit,
                description=str(rv.get("description", "")),
                depends_on=tuple(deps),
                derivative=derivative,
                event_indicator=event_indicator,
            )
        )
    h_int = next((v for v in info.variables if v.name == INTERNAL_STEP_VARIABLE), None)
    if internal_step is not None and h_int is not None and internal_step != h_int.start:
        raise ModelDescriptionError(
            f"{path}: [model] key 'internal_step' ({internal_step}) differs from the start of "
            f"'{INTERNAL_STEP_VARIABLE}' ({h_int.start}), the step the model integrates with"
        )
    by_name = {v.name: v for v in info.variables}
    states_seen: set[str] = set()
    for i, v in enumerate(info.variables):
        if not v.derivative:
            continue
        where = f"{path}: variable #{i + 1} ({v.name!r}) key 'derivative': "
        st = by_name.get(v.derivative)
        if st is None or st.type != "Real" or st.causality not in ("output", "local"):
            raise ModelDescriptionError(f"{where}{v.derivative!r} is not a Real output or local")
        if st.derivative or st.event_indicator:
            raise ModelDescriptionError(f"{where}{v.derivative!r} is itself a derivative/indicator")
        if v.derivative in states_seen:
            raise ModelDescriptionError(f"{where}state {v.derivative!r} has two derivatives")
        states_seen.add(v.derivative)
    if info.has_events and not info.derivatives:
        raise ModelDescriptionError(f"{path}: events need continuous states (Model Exchange)")
    inputs = {v.name for v in info.variables if v.causality == "input"}
    for i, v in enumerate(info.variables):
        for d in v.depends_on:
            if d not in inputs:
                raise ModelDescriptionError(
                    f"{path}: variable #{i + 1} ({v.name!r}) key 'depends_on': {d!r} is not "
                    f"an input (inputs: {sorted(inputs)})"
                )
    return info


def guid(*contents: bytes) -> str:
    """Deterministic GUID from the given contents (fmus.build: inputs, generators, flags)."""
    h = hashlib.sha256()
    for c in contents:
        h.update(len(c).to_bytes(8, "little"))
        h.update(c)
    d = h.hexdigest()
    return f"{{{d[0:8]}-{d[8:12]}-{d[12:16]}-{d[16:20]}-{d[20:32]}}}"


def _c_double(x: float) -> str:
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    return repr(float(x))


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def variables_h(info: ModelInfo, guid_str: str) -> str:
    """The generated C header: VR_<name>, SCMIL_N_VARIABLES, SCMIL_MODEL_NAME, SCMIL_GUID, table."""
    lines = [
        f"/* Generated by fmus.modeldesc from {info.source.name if info.source else '?'}"
        " -- do not edit. */",
        "#ifndef SCMIL_VARIABLES_H",
        "#define SCMIL_VARIABLES_H",
        "",
        "#include <math.h>",
        '#include "scmil_model.h"',
        "",
        f"#define SCMIL_MODEL_NAME {_c_string(info.name)}",
        f"#define SCMIL_GUID {_c_string(guid_str)}",
        f"#define SCMIL_N_VARIABLES {len(info.variables)}",
        "",
    ]
    for i, v in enumerate(info.variables):
        lines.append(f"#define VR_{v.name} {i}")
    lines += [
        "",
        "#if defined(__GNUC__)",
        "#define SCMIL_UNUSED __attribute__((unused))",
        "#else",
        "#define SCMIL_UNUSED",
        "#endif",
        "",
        "static const ScmilVariable SCMIL_VARIABLES[SCMIL_N_VARIABLES] SCMIL_UNUSED = {",
    ]
    for v in info.variables:
        ctype = "SCMIL_REAL" if v.type == "Real" else "SCMIL_INTEGER"
        lines.append(
            f"    {{{_c_string(v.name)}, {ctype}, {_C_CAUSALITY[v.causality]}, "
            f"{_c_double(v.start)}, {_c_double(v.min)}, {_c_double(v.max)}}},"
        )
    lines += ["};", ""]
    # Model Exchange: the state vector (order of the derivatives) and the event indicators
    lines += [
        f"#define SCMIL_N_STATES {len(info.derivatives)}",
        f"#define SCMIL_N_EVENT_INDICATORS {len(info.event_indicators)}",
        f"#define SCMIL_HAS_EVENTS {int(info.has_events)}",
    ]
    for name, vrs in (
        ("SCMIL_STATE_VR", info.states),
        ("SCMIL_DERIVATIVE_VR", info.derivatives),
        ("SCMIL_EVENT_INDICATOR_VR", info.event_indicators),
    ):
        if vrs:
            items = ", ".join(map(str, vrs))
            lines.append(f"static const unsigned {name}[{len(vrs)}] SCMIL_UNUSED = {{{items}}};")
    lines += ["", "#endif /* SCMIL_VARIABLES_H */", ""]
    return "\n".join(lines)


def _fmt(x: float, vtype: str) -> str:
    if vtype == "Integer":
        return str(int(x))
    return repr(float(x))


def _unit_definitions(info: ModelInfo, exposed: list[int]) -> list[str]:
    units = sorted({info.variables[i].unit for i in exposed if info.variables[i].unit})
    if not units:
        return []
    out = ["  <UnitDefinitions>"]
    for u in units:
        exps, factor = unit_exponents(u)
        attrs = " ".join(f'{b}="{e}"' for b, e in zip(_BASE, exps, strict=True) if e)
        if factor != 1.0:
            attrs += f' factor="{factor!r}"'
        out.append(f"    <Unit name={quoteattr(u)}><BaseUnit {attrs}/></Unit>")
    out.append("  </UnitDefinitions>")
    return out


def _categories_and_experiment(info: ModelInfo) -> list[str]:
    q = quoteattr
    out = ["  <LogCategories>"]
    out += [f"    <Category name={q(n)} description={q(d)}/>" for n, d in LOG_CATEGORIES]
    out.append("  </LogCategories>")
    out.append(f'  <DefaultExperiment startTime="0" stepSize="{info.default_step!r}"/>')
    return out


def _fmi_attributes(v: Variable) -> tuple[str, str, str | None]:
    """(causality, variability, initial) of a variable in FMI 2.0 and 3.0 terms."""
    discrete = v.type == "Integer"
    if v.causality in ("parameter", "tunable"):
        return "parameter", ("fixed" if v.causality == "parameter" else "tunable"), "exact"
    if v.causality == "input":
        return "input", ("discrete" if discrete else "continuous"), None
    if v.causality == "constant":  # FMI 2.0: a constant local needs initial="exact"
        return "local", "constant", "exact"
    return v.causality, ("discrete" if discrete else "continuous"), "calculated"


def _exposed(info: ModelInfo, kinds: tuple[str, ...]) -> list[int]:
    """Value references of the variables the modelDescription lists: derivatives and event
    indicators only in a Model Exchange description (a co-simulation model never computes
    them)."""
    me = "me" in kinds
    return [
        i for i, v in enumerate(info.variables) if me or not (v.derivative or v.event_indicator)
    ]


def _output_knowns(info: ModelInfo, i: int, me: bool) -> list[int]:
    """What output ``i`` depends on at the same instant: its feedthrough inputs and, in Model
    Exchange, the continuous states (other than itself)."""
    v = info.variables[i]
    deps = [info.index(d) for d in v.depends_on]
    if me:
        deps += [s for s in info.states if s != i]
    return sorted(deps)


def _initial_unknowns(info: ModelInfo, me: bool) -> list[int]:
    unknown = {i for i, v in enumerate(info.variables) if v.causality == "output"}
    if me:
        unknown |= set(info.derivatives) | set(info.states)
    return sorted(unknown)


def model_description_xml(
    info: ModelInfo,
    guid_str: str,
    source_files: list[str],
    version: str = "",
    fmi_version: str = "2.0",
    kinds: tuple[str, ...] = ("cs",),
) -> str:
    """modelDescription.xml of the model for FMI ``fmi_version`` (2.0 / 3.0) with the
    interfaces ``kinds`` (``cs`` co-simulation, ``me`` Model Exchange)."""
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version must be one of {FMI_VERSIONS}, got {fmi_version!r}")
    if not kinds or set(kinds) - set(KINDS):
        raise ValueError(f"kinds must be a non-empty subset of {KINDS}, got {kinds!r}")
    if "me" in kinds and not info.derivatives:
        raise ModelDescriptionError(
            f"{info.source}: Model Exchange needs continuous states: declare local variables "
            "with derivative = \"<state>\""
        )
    tool = "scmil " + version if version else "scmil"
    fn = _xml_fmi2 if fmi_version == "2.0" else _xml_fmi3
    return fn(info, guid_str, source_files, tool, tuple(k for k in KINDS if k in kinds))


def _xml_fmi2(
    info: ModelInfo, guid_str: str, source_files: list[str], tool: str, kinds: tuple[str, ...]
) -> str:
    q = quoteattr
    me = "me" in kinds
    exposed = _exposed(info, kinds)
    index = {vr: k + 1 for k, vr in enumerate(exposed)}  # FMI 2.0 refers to 1-based positions
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f"  modelName={q(info.name)}",
        f"  guid={q(guid_str)}",
        f"  description={q(info.description)}",
        f"  generationTool={q(tool)}",
        '  variableNamingConvention="flat"',
        f'  numberOfEventIndicators="{len(info.event_indicators) if me else 0}">',
    ]
    common = [
        f"    modelIdentifier={q(info.name)}",
        '    needsExecutionTool="false"',
    ]
    tail = [
        '    canBeInstantiatedOnlyOncePerProcess="false"',
        '    canNotUseMemoryManagementFunctions="true"',
        '    canGetAndSetFMUstate="false"',
        '    canSerializeFMUstate="false"',
        '    providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *(f"      <File name={q(f)}/>" for f in source_files),
        "    </SourceFiles>",
    ]
    if me:
        out += ["  <ModelExchange", *common, '    completedIntegratorStepNotNeeded="true"', *tail]
        out.append("  </ModelExchange>")
    if "cs" in kinds:
        out += [
            "  <CoSimulation",
            *common,
            '    canHandleVariableCommunicationStepSize="true"',
            '    canInterpolateInputs="false"',
            '    maxOutputDerivativeOrder="0"',
            '    canRunAsynchronuously="false"',
            *tail,
            "  </CoSimulation>",
        ]
    out += _unit_definitions(info, exposed)
    out += _categories_and_experiment(info)
    out.append("  <ModelVariables>")
    for i in exposed:
        v = info.variables[i]
        caus, var, init = _fmi_attributes(v)
        attrs = f'name={q(v.name)} valueReference="{i}" causality="{caus}" variability="{var}"'
        if init:
            attrs += f' initial="{init}"'
        if v.description:
            attrs += f" description={q(v.description)}"
        tattrs = []
        if v.unit and v.type == "Real":
            tattrs.append(f"unit={q(v.unit)}")
        if math.isfinite(v.min):
            tattrs.append(f'min="{_fmt(v.min, v.type)}"')
        if math.isfinite(v.max):
            tattrs.append(f'max="{_fmt(v.max, v.type)}"')
        if init != "calculated":
            tattrs.append(f'start="{_fmt(v.start, v.type)}"')
        if v.derivative:
            tattrs.append(f'derivative="{index[info.index(v.derivative)]}"')
        out.append(f"    <!-- {index[i]} -->")
        out.append(f"    <ScalarVariable {attrs}>")
        out.append(f"      <{v.type} {' '.join(tattrs)}/>")
        out.append("    </ScalarVariable>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [i for i, v in enumerate(info.variables) if v.causality == "output"]
    if outputs:
        out.append("    <Outputs>")
        for i in outputs:
            knowns = _output_knowns(info, i, me)
            deps = " ".join(str(index[d]) for d in knowns)
            kinds_attr = " ".join("dependent" for _ in knowns)
            extra = f' dependenciesKind="{kinds_attr}"' if knowns else ""
            out.append(f'      <Unknown index="{index[i]}" dependencies="{deps}"{extra}/>')
        out.append("    </Outputs>")
    if me:
        out.append("    <Derivatives>")
        out += [f'      <Unknown index="{index[i]}"/>' for i in info.derivatives]
        out.append("    </Derivatives>")
    initial = _initial_unknowns(info, me)
    if initial:
        out.append("    <InitialUnknowns>")
        out += [f'      <Unknown index="{index[i]}"/>' for i in initial]
        out.append("    </InitialUnknowns>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def _xml_fmi3(
    info: ModelInfo, guid_str: str, source_files: list[str], tool: str, kinds: tuple[str, ...]
) -> str:
    del source_files  # FMI 3.0 lists sources in sources/buildDescription.xml
    q = quoteattr
    me = "me" in kinds
    caps = (
        '    canGetAndSetFMUState="false"\n    canSerializeFMUState="false"\n'
        '    providesDirectionalDerivatives="false"\n    providesAdjointDerivatives="false"'
    )
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="3.0"',
        f"  modelName={q(info.name)}",
        f"  instantiationToken={q(guid_str)}",
        f"  description={q(info.description)}",
        f"  generationTool={q(tool)}",
        '  variableNamingConvention="flat">',
    ]
    if me:
        out += [
            f"  <ModelExchange\n    modelIdentifier={q(info.name)}",
            '    needsExecutionTool="false"\n    canBeInstantiatedOnlyOncePerProcess="false"',
            f'    needsCompletedIntegratorStep="false"\n{caps}/>',
        ]
    if "cs" in kinds:
        out += [
            f"  <CoSimulation\n    modelIdentifier={q(info.name)}",
            '    needsExecutionTool="false"\n    canBeInstantiatedOnlyOncePerProcess="false"',
            '    canHandleVariableCommunicationStepSize="true"\n    maxOutputDerivativeOrder="0"',
            '    hasEventMode="false"\n    providesIntermediateUpdate="false"',
            '    canReturnEarlyAfterIntermediateUpdate="false"',
            f"{caps}/>",
        ]
    out += _unit_definitions(info, _exposed(info, kinds))
    out += _categories_and_experiment(info)
    out.append("  <ModelVariables>")
    time_vr = len(info.variables)
    out.append(
        f'    <Float64 name="{TIME_VARIABLE}" valueReference="{time_vr}" causality="independent"'
        ' variability="continuous" description="simulation time"/>'
    )
    for i in _exposed(info, kinds):
        v = info.variables[i]
        caus, var, init = _fmi_attributes(v)
        tag = "Float64" if v.type == "Real" else "Int32"
        attrs = [f"name={q(v.name)}", f'valueReference="{i}"']
        if v.description:
            attrs.append(f"description={q(v.description)}")
        attrs += [f'causality="{caus}"', f'variability="{var}"']
        if init:
            attrs.append(f'initial="{init}"')
        if init != "calculated":
            attrs.append(f'start="{_fmt(v.start, v.type)}"')
        if v.unit and v.type == "Real":
            attrs.append(f"unit={q(v.unit)}")
        if math.isfinite(v.min):
            attrs.append(f'min="{_fmt(v.min, v.type)}"')
        if math.isfinite(v.max):
            attrs.append(f'max="{_fmt(v.max, v.type)}"')
        if v.derivative:
            attrs.append(f'derivative="{info.index(v.derivative)}"')
        out.append(f"    <{tag} {' '.join(attrs)}/>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    for i, v in enumerate(info.variables):
        if v.causality != "output":
            continue
        knowns = _output_knowns(info, i, me)
        deps = " ".join(map(str, knowns))
        kinds_attr = " ".join("dependent" for _ in knowns)
        extra = f' dependenciesKind="{kinds_attr}"' if knowns else ""
        out.append(f'    <Output valueReference="{i}" dependencies="{deps}"{extra}/>')
    if me:
        out += [f'    <ContinuousStateDerivative valueReference="{i}"/>' for i in info.derivatives]
    out += [f'    <InitialUnknown valueReference="{i}"/>' for i in _initial_unknowns(info, me)]
    if me:
        out += [f'    <EventIndicator valueReference="{i}"/>' for i in info.event_indicators]
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"
