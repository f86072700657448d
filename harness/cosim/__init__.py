"""The co-simulation engine: unit interface, system, master (+ its C fast path), recorder.

Knows nothing of cars, FMU files or scenarios (a test keeps it so): a unit is anything with the
interface of :class:`harness.cosim.unit.Unit`.
"""
