"""The open-loop system of ``scmil simulate``: vehicle + steering FMUs driven by input profiles."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

from harness.cosim.system import ConfigError, System
from harness.fmi.fmu_unit import check_archive
from harness.fmi.isolated import DEFAULT_TIMEOUT, open_unit
from harness.scenario.bundled import default_portmap
from harness.world.profile_unit import ProfileUnit


def open_loop_system(
    vehicle: str | Path,
    steering: str | Path,
    profile: ProfileUnit | None = None,
    vehicle_portmap: str | Path | None = None,
    steering_portmap: str | Path | None = None,
    parameters: Mapping[str, Mapping[str, float]] | None = None,
    base_step: float = 1e-3,
    steps: Mapping[str, float] | None = None,
    isolate: bool | None = False,
    timeout: float = DEFAULT_TIMEOUT,
) -> System:
    """Vehicle + steering FMUs coupled, inputs from ``profile``; units named as below.

    ``parameters`` maps unit name ('vehicle' / 'steering') to FMU parameter values. Port maps
    default to the committed ones of the project's FMUs (``harness/scenario/portmaps/<model>.toml``)
    when the FMU's model has one, else the identity map. ``isolate``: each FMU in its own
    worker process (True), in this one (False), or out of process exactly when it was not built
    by this project (None, as ``scmil run``); ``timeout``: their per-call watchdog (s).
    """
    from harness.scenario.runner import project_built

    parameters = parameters or {}
    unknown = set(parameters) - {"vehicle", "steering"}
    if unknown:
        raise ConfigError(f"parameters for unknown unit(s) {sorted(unknown)}: use vehicle/steering")
    units = []
    for name, path, pm in (
        ("vehicle", vehicle, vehicle_portmap),
        ("steering", steering, steering_portmap),
    ):
        if pm is None:
            pm = default_portmap(check_archive(path).model_description.modelName)
        iso = not project_built(Path(path)) if isolate is None else isolate
        units.append(open_unit(path, name=name, portmap=pm, parameters=parameters.get(name),
                               isolate=iso, timeout=timeout))
    veh, ste = units
    conns = [("steering.delta", "vehicle.delta"), ("vehicle.Fyf", "steering.Fyf")]
    if profile is not None:
        units.insert(0, profile)
        driven = {c[1] for c in conns}
        for p in profile.outputs:
            targets = [
                u.name
                for u in (veh, ste)
                if any(i.name == p.name for i in u.inputs) and f"{u.name}.{p.name}" not in driven
            ]
            if len(targets) != 1:
                what = "no free input" if not targets else f"inputs of both {targets}"
                raise ConfigError(
                    f"profile column {p.name!r} matches {what} "
                    f"(free inputs: vehicle {[i.name for i in veh.inputs if i.name != 'delta']}, "
                    f"steering {[i.name for i in ste.inputs if i.name != 'Fyf']})"
                )
            conns.append((f"{profile.name}.{p.name}", f"{targets[0]}.{p.name}"))
        # a CSV carries no units: its values are in the unit of the input they drive
        unit_of = {i.name: i.unit for u in (veh, ste) for i in u.inputs}
        profile.outputs = tuple(replace(p, unit=unit_of[p.name]) for p in profile.outputs)
    return System(units, conns, base_step=base_step, steps=steps)
