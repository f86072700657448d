"""FMU import: archive checks, FMU units driven through FMPy, port maps. Imports ``cosim`` only.

``open_fmu(path, name=None, portmap=None, parameters=None, step_size=None, logging_on=False, *,
interface=None, solver=None, tolerance=None, internal_step=None)`` returns the unit for any
FMI 2.0 / 3.0 co-simulation or Model Exchange FMU (:mod:`harness.fmi.factory`); the options left
``None`` come from the port map's ``[fmu]`` table, else CVode at 1e-6.
"""


def open_fmu(*args, **kwargs):  # noqa: ANN002, ANN003, ANN201 - re-export, see factory.open_fmu
    """:func:`harness.fmi.factory.open_fmu` (imported on first use: FMPy loads only then)."""
    from harness.fmi.factory import open_fmu as _open

    return _open(*args, **kwargs)
