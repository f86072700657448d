"""FMU import: archive checks, FMU units driven through FMPy, port maps. Imports ``cosim`` only."""
