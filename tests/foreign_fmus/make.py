"""Build the foreign test FMUs (never committed): each from sources in this folder, with the
project's FMI layer, some post-processed to be imperfect the way foreign FMUs are.

- ``SaeCar``: the third-party test vehicle behind an SAE J670 / degrees interface (sae_car.c).
- ``BareCar``: the same vehicle without initial-state parameters (they become constants: it
  starts at rest at its own origin), its modelDescription stripped of every unit, of the
  ``dependencies`` of its outputs and of the entries of ``ModelStructure/InitialUnknowns``.
- ``FaultyCar``: the same vehicle whose doStep segfaults (fault = 1) or hangs (fault = 2) from
  ``fault_time`` on, or whose initialisation / doStep / output computation fails (fault = 3 /
  4 / 5) or which aborts (6) (fault.c).

Broken binaries (:func:`build_broken`, each refused or coped with before any scenario): the
third-party vehicle built as declared, with some of the FMI functions hidden from the binary
by a linker version script (``HollowMe2``: FMI 2.0 Model Exchange lacking
fmi2CompletedIntegratorStep and fmi2GetDerivatives; ``HalfMe2`` / ``HalfMe3``: co-simulation +
Model Exchange whose Model Exchange functions are missing; ``HollowCs3``: FMI 3.0
co-simulation lacking fmi3DoStep / fmi3EnterStepMode; ``HollowMe3``: FMI 3.0 Model Exchange
lacking fmi3GetContinuousStateDerivatives), binaries whose initialisation code segfaults
(``CtorCrash``) or hangs (``CtorHang``), one linked against a library the archive does not
ship (``NoDepCar``) and one whose binary is not a shared library (``NotElf``). Broken copies of
FaultyCar for the worker-failure kinds (:func:`build_worker_faults`): a GUID that does not match
the binary (instantiate fails) and a member with a bad CRC-32.
"""

from __future__ import annotations

import re
import struct
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from fmus.build import FMI2_ME, FMI3_CS, FMI3_ME, Variant, build_fmu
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
max = 6.0
description = "0 none, 1 segfault, 2 hang, 3-5 init / doStep / outputs fail, 6 abort"

[[variable]]
name = "fault_time"
causality = "parameter"
start = 1.0
unit = "s"
description = "simulated time of the fault"

[[variable]]
name = "fault_clock"
causality = "local"
unit = "s"
description = "the model's time (for faults of the output computation)"
'''


def _renamed(text: str, name: str) -> str:
    return re.sub(r'^name = "TpVehicle"', f'name = "{name}"', text, count=1, flags=re.M)


def sae_car(out: Path) -> Path:
    return build_fmu(FmuSpec("SaeCar", HERE / "sae_car.toml", [HERE / "sae_car.c"],
                             include_dirs=[TP]), out)


def faulty_car(out: Path, fault: float = 0.0, fault_time: float = 1.0) -> Path:
    """FaultyCar; ``fault`` / ``fault_time``: the start values of those parameters (for
    commands that set no parameter, e.g. check-fmu)."""
    toml = out / "faulty_car.toml"
    extra = _FAULT_VARS.replace("start = 0.0\nmin = 0.0", f"start = {fault!r}\nmin = 0.0", 1)
    extra = extra.replace("start = 1.0\nunit", f"start = {fault_time!r}\nunit", 1)
    toml.write_text(_renamed((TP / "variables.toml").read_text(), "FaultyCar") + extra)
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


# -- broken binaries ----------------------------------------------------------------------------
FMI2_BOTH = Variant("2.0", ("cs", "me"), "fmi2both")
FMI3_BOTH = Variant("3.0", ("cs", "me"), "fmi3both")
_CTOR = {"CtorCrash": "volatile int *volatile nowhere = 0; *nowhere = 1; /* SIGSEGV */",
         "CtorHang": "const struct timespec s = {1, 0}; for (;;) nanosleep(&s, 0);"}
#: name -> (variant, FMI functions hidden from its binary)
HOLLOW: dict[str, tuple[Variant, tuple[str, ...]]] = {
    "HollowMe2": (FMI2_ME, ("fmi2CompletedIntegratorStep", "fmi2GetDerivatives")),
    "HalfMe2": (FMI2_BOTH, ("fmi2CompletedIntegratorStep", "fmi2GetDerivatives",
                            "fmi2NewDiscreteStates")),
    "HollowCs3": (FMI3_CS, ("fmi3DoStep", "fmi3EnterStepMode")),
    "HollowMe3": (FMI3_ME, ("fmi3GetContinuousStateDerivatives",)),
    "HalfMe3": (FMI3_BOTH, ("fmi3GetContinuousStateDerivatives", "fmi3CompletedIntegratorStep",
                            "fmi3ActivateModelPartition")),
}


def _tp_spec(out: Path, name: str, sources: list[Path] | None = None, **kw: object) -> FmuSpec:
    toml = out / f"{name.lower()}.toml"
    toml.write_text(_renamed((TP / "variables.toml").read_text(), name))
    return FmuSpec(name, toml, sources or [TP / "model.c"], include_dirs=[TP], **kw)


def hollow(out: Path, name: str) -> Path:
    """The vehicle as ``HOLLOW[name]`` declares it, the listed functions hidden from the
    binary (a version script: exact names win over the wildcard)."""
    variant, hide = HOLLOW[name]
    script = out / f"{name}.map"
    script.write_text("{ global: *; local: " + "; ".join(hide) + "; };\n")
    return build_fmu(_tp_spec(out, name, cflags=[f"-Wl,--version-script={script}"]), out,
                     variant)


def ctor(out: Path, name: str) -> Path:
    """The vehicle with an ELF constructor (code run by dlopen) that crashes or hangs."""
    src = out / f"{name.lower()}_ctor.c"
    src.write_text("#define _POSIX_C_SOURCE 200809L\n#include <time.h>\n"
                   f"__attribute__((constructor)) static void scmil_test_ctor(void) {{ "
                   f"{_CTOR[name]} }}\n")
    return build_fmu(_tp_spec(out, name, [TP / "model.c", src]), out)


def no_dep_car(out: Path) -> Path:
    """Linked against libscmil_gone.so, which is deleted after the build (not shipped)."""
    src, lib = out / "scmil_gone.c", out / "libscmil_gone.so"
    src.write_text("int scmil_gone(void) { return 0; }\n")
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    use = out / "use_gone.c"
    use.write_text("int scmil_gone(void);\nint scmil_use_gone(void) { return scmil_gone(); }\n")
    fmu = build_fmu(_tp_spec(out, "NoDepCar", [TP / "model.c", use],
                             libs=["-lm", "-Wl,--no-as-needed", f"-L{out}", "-lscmil_gone"]), out)
    lib.unlink()
    return fmu


def _rezip(src: Path, dst: Path, change: dict[str, bytes], stored: bool = False) -> Path:
    with zipfile.ZipFile(src) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    members.update(change)
    with zipfile.ZipFile(dst, "w", zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return dst


def not_elf(out: Path, base: Path) -> Path:
    """``base`` with its binary replaced by text."""
    with zipfile.ZipFile(base) as z:
        binary = next(n for n in z.namelist() if n.startswith("binaries/"))
    return _rezip(base, out / "NotElf.fmu", {binary: b"#!/bin/sh\necho not a library\n"})


def build_broken(out: Path) -> dict[str, Path]:
    """Every broken-binary FMU of the module docstring, by name."""
    out.mkdir(parents=True, exist_ok=True)
    fmus = {name: hollow(out, name) for name in HOLLOW}
    fmus.update({name: ctor(out, name) for name in _CTOR})
    fmus["NoDepCar"] = no_dep_car(out)
    fmus["NotElf"] = not_elf(out, fmus["HalfMe2"])
    return fmus


def build_worker_faults(out: Path, faulty_car: Path) -> dict[str, Path]:
    """Copies of FaultyCar that fail in the worker's archive or instantiate stage."""
    out.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(faulty_car) as z:
        md = z.read("modelDescription.xml")
    guid = re.search(rb'guid="([^"]+)"', md).group(1)
    bad_guid = _rezip(faulty_car, out / "FaultyCarGuid.fmu",
                      {"modelDescription.xml": md.replace(guid, b"{00000000-bad0-guid}")})
    crc = _rezip(faulty_car, out / "FaultyCarCrc.fmu", {}, stored=True)
    with zipfile.ZipFile(crc) as z:
        info = next(i for i in z.infolist() if i.filename.startswith("binaries/"))
    data = bytearray(crc.read_bytes())
    n, m = struct.unpack_from("<HH", data, info.header_offset + 26)
    data[info.header_offset + 30 + n + m + info.file_size // 2] ^= 0xFF  # one byte of the data
    crc.write_bytes(bytes(data))
    return {"guid": bad_guid, "crc": crc}


def build_all(out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    return {"SaeCar": sae_car(out), "BareCar": bare_car(out), "FaultyCar": faulty_car(out)}


if __name__ == "__main__":  # `make run`'s third-party-FMU evidence: python make.py OUT_DIR
    import sys

    if len(sys.argv) != 2:
        sys.exit("usage: python tests/foreign_fmus/make.py OUT_DIR")
    build_all(Path(sys.argv[1]))
