"""Build the foreign test FMUs (never committed): each from sources in this folder, with the
project's FMI layer, some post-processed to be imperfect the way foreign FMUs are.

- ``SaeCar``: the third-party test vehicle behind an SAE J670 / degrees interface (sae_car.c).
- ``BareCar``: the same vehicle without initial-state parameters (they become constants: it
  starts at rest at its own origin), its modelDescription stripped of every unit, of the
  ``dependencies`` of its outputs and of the entries of ``ModelStructure/InitialUnknowns``.
- ``FaultyCar``: the same vehicle whose doStep segfaults (fault = 1) or hangs (fault = 2) from
  ``fault_time`` on (fault.c).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from fmus.build import build_fmu
from fmus.spec import FmuSpec

HERE = Path(__file__).resolve().parent
TP = HERE.parent / "third_party_vehicle"
PORTMAPS = {"SaeCar": HERE / "sae_car_portmap.toml", "BareCar": HERE / "bare_car_portmap.toml",
            "FaultyCar": HERE / "faulty_car_portmap.toml", "TpVehicle": TP / "portmap.toml"}

_FAULT_VARS = '''
[[variable]]
name = "fault"
causality = "parameter"
start = 0.0
min = 0.0
max = 2.0
description = "0 = none, 1 = segfault, 2 = hang in doStep from fault_time on"

[[variable]]
name = "fault_time"
causality = "parameter"
start = 1.0
unit = "s"
description = "simulated time of the fault"
'''


def _renamed(text: str, name: str) -> str:
    return re.sub(r'^name = "TpVehicle"', f'name = "{name}"', text, count=1, flags=re.M)


def sae_car(out: Path) -> Path:
    return build_fmu(FmuSpec("SaeCar", HERE / "sae_car.toml", [HERE / "sae_car.c"],
                             include_dirs=[TP]), out)


def faulty_car(out: Path) -> Path:
    toml = out / "faulty_car.toml"
    toml.write_text(_renamed((TP / "variables.toml").read_text(), "FaultyCar") + _FAULT_VARS)
    return build_fmu(FmuSpec("FaultyCar", toml, [HERE / "fault.c"], include_dirs=[TP]), out)


def bare_car(out: Path) -> Path:
    text = _renamed((TP / "variables.toml").read_text(), "BareCar")
    blocks = text.split("[[variable]]")
    for i, b in enumerate(blocks):
        if re.search(r'^name = "(x_init|y_init|yaw_init|speed_init)"', b, re.M):
            b = b.replace('causality = "parameter"', 'causality = "constant"')
            blocks[i] = re.sub(r"^start = .*$", "start = 0.0", b, count=1, flags=re.M)
    toml = out / "bare_car.toml"
    toml.write_text("[[variable]]".join(blocks))
    fmu = build_fmu(FmuSpec("BareCar", toml, [TP / "model.c"]), out)
    strip_model_description(fmu)
    return fmu


def strip_model_description(fmu: Path) -> None:
    """Remove units, output dependencies and InitialUnknowns entries (re-zip in place)."""
    with zipfile.ZipFile(fmu) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    root = ET.fromstring(members["modelDescription.xml"])
    ud = root.find("UnitDefinitions")
    if ud is not None:
        root.remove(ud)
    for el in root.iter():
        el.attrib.pop("unit", None)
        el.attrib.pop("displayUnit", None)
    ms = root.find("ModelStructure")
    for u in ms.find("Outputs"):
        u.attrib.pop("dependencies", None)
        u.attrib.pop("dependenciesKind", None)
    iu = ms.find("InitialUnknowns")
    if iu is None:
        iu = ET.SubElement(ms, "InitialUnknowns")
    for u in list(iu):
        iu.remove(u)
    members["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)


def build_all(out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    return {"SaeCar": sae_car(out), "BareCar": bare_car(out), "FaultyCar": faulty_car(out)}


if __name__ == "__main__":  # `make run`'s third-party-FMU evidence: python make.py OUT_DIR
    import sys

    if len(sys.argv) != 2:
        sys.exit("usage: python tests/foreign_fmus/make.py OUT_DIR")
    build_all(Path(sys.argv[1]))
