"""One entry point for every FMU: :func:`open_fmu` picks the unit from the modelDescription.

=========================  ===================================================
FMU                        unit
=========================  ===================================================
FMI 2.0 co-simulation      :class:`harness.fmi.fmu_unit.FmuUnit`
FMI 3.0 co-simulation      :class:`harness.fmi.fmu3_unit.Fmu3Unit`
FMI 2.0 / 3.0 Model Exch.  :class:`harness.fmi.me_unit.MeUnit` (integrated by the harness)
=========================  ===================================================

Co-simulation is preferred when an FMU has both interfaces; ``interface="me"`` asks for Model
Exchange. The port map written for an FMU may carry these choices (``[fmu] interface, solver,
tolerance, internal_step``, :mod:`harness.fmi.portmap`), so ``scmil run --fmu M=x.fmu --portmap
M=x.toml`` imports it the way its map says; arguments given here win over the map. The archive
is checked (:func:`~harness.fmi.fmu_unit.check_archive`) before anything is loaded, so a bad
file is an :class:`~harness.fmi.fmu_unit.FmuArchiveError` naming it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from harness.fmi.fmu_unit import FmuArchiveError, FmuUnit, check_archive
from harness.fmi.portmap import PortMap, load_portmap

INTERFACES = ("cs", "me")


def open_fmu(
    path: str | Path,
    name: str | None = None,
    portmap: PortMap | str | Path | None = None,
    parameters: Mapping[str, float] | None = None,
    step_size: float | None = None,
    logging_on: bool = False,
    *,
    interface: str | None = None,
    solver: str | None = None,
    tolerance: float | None = None,
    internal_step: float | None = None,
) -> FmuUnit:
    """The unit for the FMU at ``path`` (arguments as :class:`FmuUnit`'s).

    ``interface``: ``None`` (co-simulation if the FMU has it, else Model Exchange), ``"cs"`` or
    ``"me"``. Model Exchange only: ``solver`` (``"cvode"``: CVode BDF with relative tolerance
    ``tolerance``; ``"rk4"`` / ``"euler"``: fixed step of at most ``internal_step`` s, default
    one sub-step per communication step), see :class:`harness.fmi.me_unit.MeUnit`. Any of these
    left ``None`` is taken from the port map's ``[fmu]`` table, else the default.
    """
    if portmap is not None and not isinstance(portmap, PortMap):
        portmap = load_portmap(portmap)
    opts = portmap.import_options if portmap is not None else {}
    interface = interface if interface is not None else opts.get("interface")
    solver = solver if solver is not None else opts.get("solver", "cvode")
    tolerance = tolerance if tolerance is not None else opts.get("tolerance", 1e-6)
    if internal_step is None:
        internal_step = opts.get("internal_step")
    if interface is not None and interface not in INTERFACES:
        raise FmuArchiveError(f"{path}: interface must be 'cs' or 'me', got {interface!r}")
    try:
        info = check_archive(path, interface)
    except FmuArchiveError as exc:
        if "interface" in opts and exc.where is not None and interface == opts["interface"]:
            raise FmuArchiveError(f"{exc.what} (interface = {interface!r} from the port map "
                                  f"{portmap.where})", where=exc.where) from exc
        raise
    common = dict(name=name, portmap=portmap, parameters=parameters, step_size=step_size,
                  logging_on=logging_on)
    if info.interface == "me":
        from harness.fmi.me_unit import MeUnit

        return MeUnit(path, **common, solver=solver, tolerance=tolerance,
                      internal_step=internal_step)
    if info.fmi_version == "3.0":
        from harness.fmi.fmu3_unit import Fmu3Unit

        return Fmu3Unit(path, **common)
    return FmuUnit(path, **common)
