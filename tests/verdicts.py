"""What the functional tests ask of a run's verdicts: every requirement met or an accepted
deviation, computation time aside. Solve times are judged in the report and measured by the
benchmarks (`scmil bench mpc`): one busy moment of a shared 2-core CI machine can stretch a
single solve past 1.5 ms, and a test must not fail on the machine's load."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

#: `scmil run --gate` for tests: the exit status follows every kind but timing
GATE = ("--gate", "functional,reproduction,input")


def functional_ok(doc: Mapping[str, Any]) -> bool:
    """metrics.json ``doc``: completed, and every non-timing verdict met or accepted."""
    return doc.get("error") is None and all(
        v["status"] in ("pass", "deviation") for v in doc["verdicts"] if v.get("kind") != "timing")
