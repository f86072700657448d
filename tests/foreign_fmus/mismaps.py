"""Deliberately mis-mapped port maps of the foreign test cars, for ``scmil check-fmu``.

Each case takes a car's right port map (``PORTMAPS``) and gets one port wrong in one way:

- ``x-1``: the sign flipped (SAE J670 against ISO 8855);
- ``xdeg`` / ``/deg``: the scale times pi/180 (a radian port converted as if it were degrees)
  or divided by it (a degree port bound as radians);
- ``x1000`` / ``/1000``: the scale 1000 times too large or too small (mm, kN);
- ``unit``: the FMU unit declared wrongly, with the scale that unit would need (rad for deg,
  rad/s for deg/s, mm for m, km/h for m/s, g for m/s2, kN for N): a map the FMU refuses when
  it declares its units.

:func:`family` writes them; :func:`patched` applies the change a check-fmu finding names
(``Finding.patch``) to a map, as a user would edit the file.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w
from foreign_fmus.make import PORTMAPS

DEG = math.pi / 180.0
#: the ports a vehicle map binds that check-fmu judges, by section
PORTS = (("inputs", "delta"), ("outputs", "x"), ("outputs", "y"), ("outputs", "psi"),
         ("outputs", "vx"), ("outputs", "vy"), ("outputs", "r"), ("outputs", "ay"),
         ("outputs", "Fyf"))
#: kinds of wrong scale: factor on the right scale
SCALE_KINDS = {"x-1": -1.0, "xdeg": DEG, "/deg": 1 / DEG, "x1000": 1e3, "/1000": 1e-3}
KINDS = (*SCALE_KINDS, "unit")
#: the wrong FMU unit a user might believe in, by the right one, and its factor to SI
WRONG_UNIT = {"deg": ("rad", 1.0), "deg/s": ("rad/s", 1.0), "rad": ("deg", DEG),
              "rad/s": ("deg/s", DEG), "m": ("mm", 1e-3), "m/s": ("km/h", 1 / 3.6),
              "m/s2": ("g", 9.80665), "N": ("kN", 1e3)}


@dataclass(frozen=True)
class Mismap:
    car: str
    section: str
    port: str
    kind: str
    path: Path  # the mis-mapped port map
    right: dict[str, Any]  # the port's right entry

    @property
    def name(self) -> str:
        return f"{self.car}-{self.port}-{self.kind}"


def read(path: Path) -> dict[str, Any]:
    return tomllib.loads(Path(path).read_text(encoding="utf-8"))


def wrong_entry(entry: dict[str, Any], kind: str) -> dict[str, Any]:
    """``entry`` (a port's right map entry) made wrong in the way ``kind`` says."""
    e = dict(entry)
    scale = float(e.get("scale", 1.0))
    if kind in SCALE_KINDS:
        e["scale"] = scale * SCALE_KINDS[kind]
        return e
    fmu_unit = e.get("fmu_unit", e["unit"])
    bad_unit, factor = WRONG_UNIT[fmu_unit]
    sign = math.copysign(1.0, scale)
    e["fmu_unit"], e["scale"] = bad_unit, sign * factor
    return e


def family(out: Path, car: str = "SaeCar", ports: tuple[tuple[str, str], ...] = PORTS,
           kinds: tuple[str, ...] = KINDS) -> list[Mismap]:
    """Write one mis-mapped copy of ``car``'s port map per (port, kind) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    base = read(PORTMAPS[car])
    cases = []
    for section, port in ports:
        right = base[section][port]
        for kind in kinds:
            data = read(PORTMAPS[car])
            data[section][port] = wrong_entry(right, kind)
            tag = kind.replace("/", "div").replace("-", "m")
            path = out / f"{car}_{port}_{tag}.toml"
            path.write_text(tomli_w.dumps(data), encoding="utf-8")
            cases.append(Mismap(car, section, port, kind, path, dict(right)))
    return cases


def patched(path: Path, patch: tuple[tuple[str, str, dict[str, Any]], ...], out: Path) -> Path:
    """``path`` with the entries ``patch`` names changed (as check-fmu's fix says), at ``out``."""
    data = read(path)
    for section, port, change in patch:
        data[section][port] = {**data[section][port], **change}
    out.write_text(tomli_w.dumps(data), encoding="utf-8")
    return out


def same_ports(a: Path, b: Path) -> bool:
    """Do two maps bind every port with the same unit and scale (as numbers, to 1e-12)?"""
    da, db = read(a), read(b)
    for section in ("inputs", "outputs", "initial"):
        ta, tb = da.get(section, {}), db.get(section, {})
        if set(ta) != set(tb):
            return False
        for k in ta:
            ea, eb = ta[k], tb[k]
            if isinstance(ea, dict) != isinstance(eb, dict):
                return False
            if not isinstance(ea, dict):
                if ea != eb:
                    return False
                continue
            if (ea.get("fmu_unit", ea.get("unit")) != eb.get("fmu_unit", eb.get("unit"))
                    or not math.isclose(float(ea.get("scale", 1.0)), float(eb.get("scale", 1.0)),
                                        rel_tol=1e-12)):
                return False
    return True
