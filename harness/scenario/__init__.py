"""Scenarios: the file format and its loader, building and running a closed loop from one.

Bundled scenarios, the project's port maps and input profiles are package data here
(:mod:`.bundled`). Imports ``cosim``, ``fmi`` and ``world``.
"""

from harness.scenario.loader import Scenario, ScenarioError, load_scenario

__all__ = ["Scenario", "ScenarioError", "load_scenario"]
