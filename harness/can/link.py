"""Put a CAN link into an existing closed loop: controller <-> CAN <-> steering wheel unit.

:func:`insert_can_link` rewires a :class:`~harness.cosim.system.System` (e.g. the
scenario loop of ``harness.scenario.runner.build_system``) so that the controller no longer
reads the wheel unit directly:

* wheel ``theta``, ``omega`` and the driver's ``T_driver`` that fed the controller go
  wheel unit -> :class:`~harness.can.wheel_sim.WheelEndpoint` -> bus ->
  :class:`~harness.can.bridge.CanWheelUnit` -> controller;
* the controller's ``T_assist`` (with ``LoHA``, ``LoSA``) goes controller -> bridge -> bus ->
  endpoint, whose ``hw_T_assist`` (what the wheel applies) replaces it at every former
  destination (the steering's ``T_assist``, the driver's feel of it).

With ``wheel_damping`` > 0 the wheel also closes the LoHA haptic damping itself, as a
force-feedback wheel closes its torque loop (>= 1 kHz): a :class:`WheelDamper` at the base
step applies ``hw_T_assist - hw_LoHA * wheel_damping * omega`` to the steering (the controller
then runs with ``B_loha`` = 0: through 10 ms frames that damper would be unstable, see
docs/architecture.md, LoHA loop).

Everything else is unchanged. With real hardware the endpoint and the wheel unit are the wheel
itself; this function is for running the project's own loop with the bus, its delays, its
supervision and injected faults in the middle.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from harness.can.bridge import CanWheelUnit
from harness.can.wheel_sim import WheelEndpoint
from harness.cosim.system import ConfigError, Connection, System
from harness.cosim.unit import Port, PythonUnit

_COMMAND = ("T_assist", "LoHA", "LoSA")


class WheelDamper(PythonUnit):
    """The wheel's local haptic damping: ``T_assist = T_cmd - LoHA * B * omega`` (LoHA and the
    command as the wheel received them, omega the wheel's own rate, every base step)."""

    feedthrough = True

    def __init__(self, damping: float, name: str = "wheel_damper") -> None:
        self.damping = float(damping)
        self.inputs = (Port("T_cmd", "N.m"), Port("LoHA", ""), Port("omega", "rad/s"))
        self.outputs = (Port("T_assist", "N.m", description="assist + the wheel's damping"),)
        self.step_size = None
        super().__init__(name)

    def update(self, t: float) -> None:
        u = self.u
        self.y["T_assist"] = u["T_cmd"] - u["LoHA"] * self.damping * u["omega"]


@dataclass
class CanLink:
    system: System
    bridge: CanWheelUnit
    endpoint: WheelEndpoint
    damper: WheelDamper | None = None


def insert_can_link(
    system: System,
    loop_bus: can.BusABC,
    wheel_bus: can.BusABC,
    *,
    controller: str = "controller",
    wheel_damping: float = 0.0,
    **bridge_kwargs,
) -> CanLink:
    """A new system with the CAN link between ``controller`` and the units feeding it.

    ``loop_bus`` / ``wheel_bus``: the two ends (e.g. two ``interface="virtual"`` buses on one
    channel). ``bridge_kwargs`` go to :class:`CanWheelUnit` (supervision, name, ...).
    ``wheel_damping``: N m s/rad at LoHA = 1 closed by the wheel (:class:`WheelDamper`).
    """
    if controller not in system.units:
        raise ConfigError(f"insert_can_link: no unit {controller!r} in the system")
    bridge = CanWheelUnit(loop_bus, **bridge_kwargs)
    endpoint = WheelEndpoint(wheel_bus)
    damper = WheelDamper(wheel_damping) if wheel_damping > 0.0 else None
    applied = (damper.name, "T_assist") if damper else (endpoint.name, "hw_T_assist")
    rx = {p.name for p in bridge.outputs} & {p.name for p in endpoint.inputs}
    for n in (bridge.name, endpoint.name):
        if n in system.units:
            raise ConfigError(f"insert_can_link: the system already has a unit {n!r}")
    conns: list[Connection] = []
    fed: set[str] = set()
    for c in system.connections:
        if c.dst_unit == controller and c.dst_port in rx:
            if c.dst_port not in fed:
                conns.append(Connection(c.src_unit, c.src_port, endpoint.name, c.dst_port))
                fed.add(c.dst_port)
            conns.append(Connection(bridge.name, c.dst_port, controller, c.dst_port, c.delayed))
        elif c.src_unit == controller and c.src_port == "T_assist":
            conns.append(Connection(*applied, c.dst_unit, c.dst_port))
        else:
            conns.append(c)
    if not fed:
        raise ConfigError(
            f"insert_can_link: nothing feeds {controller!r} with {', '.join(sorted(rx))}"
        )
    units = [*system.units.values(), bridge, endpoint]
    if damper:
        omega_src = next((c for c in conns if c.dst_unit == endpoint.name
                          and c.dst_port == "omega"), None)
        if omega_src is None:
            raise ConfigError("insert_can_link: wheel_damping needs the wheel's omega")
        conns += [Connection(endpoint.name, "hw_T_assist", damper.name, "T_cmd"),
                  Connection(endpoint.name, "hw_LoHA", damper.name, "LoHA"),
                  Connection(omega_src.src_unit, omega_src.src_port, damper.name, "omega")]
        units.append(damper)
    outs = {p.name for p in system.units[controller].outputs}
    for p in _COMMAND:
        if p in outs:
            conns.append(Connection(controller, p, bridge.name, p))
    steps = {n: system.comm_step(n) for n in system.units}
    steps[bridge.name] = bridge.step_size
    steps[endpoint.name] = endpoint.step_size
    if damper:
        steps[damper.name] = system.base_step
    new = System(units, conns, system.base_step, steps)
    new.fixed = dict(system.fixed)
    return CanLink(new, bridge, endpoint, damper)
