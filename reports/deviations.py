"""The deviation register (``reports/deviations.toml``): failing requirements that have been
analysed and accepted, kept as data.

An entry names one requirement of one scenario and the range of measured values its analysis
covers (``accepted_range``); it applies only while it is approved and not expired, and only to
a verdict that failed with a measured value inside that range. The judge then gives the verdict
the status ``deviation`` with the entry's id, and every output shows "accepted deviation
(DEV-n)". A change that moves the value out of the analysed range fails again, as does an
expired entry: a deviation is never a standing pass.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.inputs import pair, read_toml, table

DEFAULT_REGISTER = Path(__file__).with_name("deviations.toml")
_KEYS = ("id", "requirement", "scenario", "accepted_range", "rationale", "evidence",
         "approver", "date", "expiry")


class DeviationError(UserError):
    """The deviation register is malformed (names file, entry and key)."""


@dataclass(frozen=True)
class Deviation:
    id: str
    requirement: str
    scenario: str
    accepted_range: tuple[float, float]
    rationale: str
    evidence: tuple[str, ...]
    approver: str
    date: dt.date
    expiry: dt.date

    def covers(self, scenario: str, requirement: str, measured: float | None,
               today: dt.date) -> tuple[bool, str]:
        """Whether this entry accepts that failed verdict; the reason when it does not."""
        if scenario != self.scenario or requirement != self.requirement:
            return False, ""
        if today > self.expiry:
            return False, f"deviation {self.id} expired on {self.expiry.isoformat()}"
        lo, hi = self.accepted_range
        if measured is None or not lo <= measured <= hi:
            return False, (f"deviation {self.id} covers measured values in [{lo:g}, {hi:g}] "
                           f"only; this run's value is outside it")
        return True, ""

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "requirement": self.requirement, "scenario": self.scenario,
                "accepted_range": list(self.accepted_range), "rationale": self.rationale,
                "evidence": list(self.evidence), "approver": self.approver,
                "date": self.date.isoformat(), "expiry": self.expiry.isoformat()}


def _date(value: Any, where: str) -> dt.date:
    if isinstance(value, dt.datetime):
        return value.date()
    if isinstance(value, dt.date):
        return value
    raise DeviationError(f"{where}: expected a TOML date (YYYY-MM-DD), got {value!r}")


def load_register(path: str | Path | None = None,
                  catalogue: Mapping[str, Any] | None = None) -> dict[str, Deviation]:
    """Read and check the register; each entry's requirement must be in ``catalogue`` (when
    given) for the same scenario. Returns the entries by id, in file order."""
    path = Path(path) if path is not None else DEFAULT_REGISTER
    data = read_toml(path, "deviation register", DeviationError)
    table(data, "", ("deviation",), error=DeviationError)
    entries = data.get("deviation", [])
    if not isinstance(entries, list):
        raise DeviationError(f"{path}: 'deviation' must be an array of tables [[deviation]]")
    out: dict[str, Deviation] = {}
    for i, e in enumerate(entries):
        where = f"{path}: deviation #{i + 1}"
        if not isinstance(e, dict):
            raise DeviationError(f"{where}: not a table")
        if isinstance(e.get("id"), str):
            where = f"{path}: deviation {e['id']!r}"
        table(e, where, _KEYS, error=DeviationError)
        missing = [k for k in _KEYS if k not in e]
        if missing:
            raise DeviationError(f"{where}: missing key(s) {', '.join(missing)}")
        for k in ("id", "requirement", "scenario", "rationale", "approver"):
            if not isinstance(e[k], str) or not e[k].strip():
                raise DeviationError(f"{where}: key {k!r} must be a non-empty string")
        ev = e["evidence"]
        if not isinstance(ev, list) or not ev or not all(isinstance(x, str) for x in ev):
            raise DeviationError(f"{where}: key 'evidence' must be a non-empty list of strings")
        lo, hi = pair(e["accepted_range"], f"{where}: key 'accepted_range'", DeviationError)
        if lo > hi:
            raise DeviationError(f"{where}: key 'accepted_range' has low {lo:g} > high {hi:g}")
        d = Deviation(id=e["id"], requirement=e["requirement"], scenario=e["scenario"],
                      accepted_range=(lo, hi), rationale=e["rationale"].strip(),
                      evidence=tuple(ev), approver=e["approver"],
                      date=_date(e["date"], f"{where}: key 'date'"),
                      expiry=_date(e["expiry"], f"{where}: key 'expiry'"))
        if d.expiry < d.date:
            raise DeviationError(f"{where}: key 'expiry' is before its 'date'")
        if d.id in out:
            raise DeviationError(f"{where}: duplicate id")
        if catalogue is not None:
            req = catalogue.get(d.requirement)
            if req is None:
                raise DeviationError(f"{where}: key 'requirement': {d.requirement!r} is not in "
                                     "the requirements catalogue")
            if getattr(req, "scenario", d.scenario) != d.scenario:
                raise DeviationError(f"{where}: key 'scenario': {d.requirement} is written for "
                                     f"{req.scenario!r}, not {d.scenario!r}")
        out[d.id] = d
    return out
