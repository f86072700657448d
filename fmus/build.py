"""``scmil build``: compile the FMI layer + each model into a validated FMI 2.0 co-simulation FMU.

Python API (used by tests and the harness):

- ``build_fmu(spec, out_dir) -> Path``: build one FMU unconditionally.
- ``build_all(out_dir=None, only=None) -> dict[name, Path]``: build every registered FMU.
- ``ensure_built(names=None, out_dir=None) -> dict[name, Path]``: build only what is missing or
  whose inputs (variables, sources, layer, generator) changed since the last build; the inputs'
  content hash is kept next to the FMU in ``.<Name>.inputs``.

The registry: every ``models/<dir>/variables.toml`` (+ ``model.c``), and ``SharedController`` from
``controller.codegen.fmu_spec(work_dir)`` when that function exists.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from fmus import modeldesc
from fmus.spec import FmuSpec
from harness.errors import cli_message

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent
LAYER_DIR = PACKAGE_DIR / "src"
LAYER_SOURCES = [LAYER_DIR / "scmil_fmi2.c"]
LAYER_HEADERS = [LAYER_DIR / "scmil_model.h"]
MODELS_DIR = REPO_ROOT / "models"
DEFAULT_OUT = PACKAGE_DIR / "build"
CONTROLLER = "SharedController"
_GENERATORS = [PACKAGE_DIR / "build.py", PACKAGE_DIR / "modeldesc.py"]
_BASE_CFLAGS = ["-O2", "-fPIC", "-shared", "-Wall", "-fvisibility=hidden", "-std=c99"]


class BuildError(RuntimeError):
    """An FMU could not be built; the message names the FMU and the cause."""


def fmi_headers_dir() -> Path:
    """The FMI 2.0 headers that ship with the installed FMPy (not vendored here)."""
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise BuildError(f"FMI 2.0 headers not found in {d} (is FMPy installed completely?)")
    return d


def _platform() -> tuple[str, str]:
    import fmpy

    return fmpy.platform, fmpy.sharedLibraryExtension


def plant_specs() -> list[FmuSpec]:
    """One spec per ``models/<dir>/`` holding a ``variables.toml``."""
    specs = []
    for toml in sorted(MODELS_DIR.glob("*/variables.toml")):
        info = modeldesc.load(toml)
        sources = sorted(toml.parent.glob("*.c"))
        specs.append(
            FmuSpec(name=info.name, variables=toml, sources=sources, description=info.description)
        )
    return specs


def controller_spec(out_dir: Path) -> tuple[FmuSpec | None, str]:
    """The SharedController spec from ``controller.codegen``, or ``(None, reason)``."""
    try:
        import controller.codegen as codegen
    except ModuleNotFoundError as e:
        if e.name in ("controller", "controller.codegen"):
            return None, f"module {e.name} does not exist yet"
        raise
    fn = getattr(codegen, "fmu_spec", None)
    if fn is None:
        return None, "controller.codegen has no fmu_spec(work_dir)"
    work_dir = out_dir / "src" / CONTROLLER
    work_dir.mkdir(parents=True, exist_ok=True)
    spec = fn(work_dir)
    if not isinstance(spec, FmuSpec):
        raise BuildError(
            f"{CONTROLLER}: controller.codegen.fmu_spec returned {type(spec).__name__}, "
            "expected fmus.spec.FmuSpec"
        )
    return spec, ""


def registry(out_dir: Path, names: Iterable[str] | None = None) -> list[FmuSpec]:
    """Specs to build; unknown names are an error, a not-yet-existing controller is skipped."""
    wanted = None if names is None else list(names)
    specs = plant_specs()
    known = {s.name for s in specs} | {CONTROLLER}
    if wanted is not None:
        bad = [n for n in wanted if n not in known]
        if bad:
            raise BuildError(f"unknown FMU name(s) {bad}; known: {sorted(known)}")
        specs = [s for s in specs if s.name in wanted]
    if wanted is None or CONTROLLER in wanted:
        spec, reason = controller_spec(out_dir)
        if spec is None:
            if wanted is not None:
                raise BuildError(f"cannot build {CONTROLLER}: {reason}")
            print(f"skipping {CONTROLLER}: {reason}")
        else:
            specs.append(spec)
    return specs


def _headers(spec: FmuSpec) -> list[Path]:
    """The model's own headers: every ``*.h`` in its include dirs (compiled in and shipped)."""
    return [h for d in spec.include_dirs for h in sorted(Path(d).glob("*.h"))]


def _inputs(spec: FmuSpec) -> list[Path]:
    return [
        Path(spec.variables),
        *map(Path, spec.sources),
        *_headers(spec),
        *LAYER_SOURCES,
        *LAYER_HEADERS,
    ]


def _guid(spec: FmuSpec) -> str:
    """GUID over everything that shapes modelDescription.xml and the binary's interface: the
    inputs, the generator code (XML and variables.h generation), flags, libraries and the tool
    version written into generationTool. Not the compiler: the same sources give the same GUID
    on every machine."""
    parts = [p.read_bytes() for p in [*_inputs(spec), *_GENERATORS]]
    parts.append(repr((spec.name, spec.cflags, spec.libs, _version())).encode())
    return modeldesc.guid(*parts)


def fingerprint(spec: FmuSpec) -> str:
    """SHA-256 over everything that determines the FMU: inputs, generator code, flags."""
    h = hashlib.sha256()
    for p in [*_inputs(spec), *_GENERATORS]:
        h.update(str(p.name).encode() + b"\0")
        h.update(p.read_bytes())
    h.update(repr((spec.name, spec.cflags, spec.libs, _compiler())).encode())
    return h.hexdigest()


def _compiler() -> list[str]:
    cc = os.environ.get("CC")
    if cc:
        return shlex.split(cc)
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return [name]
    raise BuildError("no C compiler found: install gcc/clang or set $CC")


def compiler_version() -> str | None:
    """First line of ``$CC --version`` (the compiler the build uses), None if there is none."""
    try:
        cmd = _compiler()
        out = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=20)
    except (BuildError, OSError, subprocess.SubprocessError):
        return None
    return out.stdout.splitlines()[0].strip() if out.returncode == 0 and out.stdout else None


def _sha_short(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def build_fmu(spec: FmuSpec, out_dir: Path | str) -> Path:
    """Generate, compile, package and validate one FMU; return the path of ``<name>.fmu``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        info = modeldesc.load(spec.variables)
    except modeldesc.ModelDescriptionError as e:
        raise BuildError(f"{spec.name}: {e}") from None
    if info.name != spec.name:
        raise BuildError(
            f"{spec.name}: [model] name in {spec.variables} is {info.name!r}, "
            f"expected {spec.name!r}"
        )
    for p in _inputs(spec):
        if not p.is_file():
            raise BuildError(f"{spec.name}: input file {p} does not exist")
    sources = [Path(s) for s in spec.sources]
    if not sources:
        raise BuildError(f"{spec.name}: no model sources")
    names = [s.name for s in [*LAYER_SOURCES, *sources]]
    if len(set(names)) != len(names):
        raise BuildError(f"{spec.name}: source file names must be unique, got {names}")

    guid = _guid(spec)
    platform, ext = _platform()
    with tempfile.TemporaryDirectory(prefix=f".tmp-{spec.name}-", dir=out_dir) as tmp:
        tmpd = Path(tmp)
        gen = tmpd / "gen"
        gen.mkdir()
        (gen / "variables.h").write_text(modeldesc.variables_h(info, guid))
        xml = modeldesc.model_description_xml(info, guid, names, _version())
        (gen / "modelDescription.xml").write_text(xml)

        lib = tmpd / f"{spec.name}{ext}"
        cmd = [
            *_compiler(),
            *_BASE_CFLAGS,
            *spec.cflags,
            f"-I{gen}",
            f"-I{LAYER_DIR}",
            f"-I{fmi_headers_dir()}",
            *(f"-I{d}" for d in spec.include_dirs),
            *map(str, LAYER_SOURCES),
            *map(str, sources),
            "-o",
            str(lib),
            *spec.libs,
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(
                f"{spec.name}: C compilation failed (exit {proc.returncode}):\n"
                f"$ {shlex.join(cmd)}\n{proc.stderr.strip()}"
            )
        if proc.stderr.strip():
            print(f"{spec.name}: compiler warnings:\n{proc.stderr.strip()}", file=sys.stderr)

        fmu_tmp = tmpd / f"{spec.name}.fmu"
        members: dict[str, bytes] = {
            "modelDescription.xml": xml.encode(),
            f"binaries/{platform}/{spec.name}{ext}": lib.read_bytes(),
            "sources/variables.h": (gen / "variables.h").read_bytes(),
            "sources/buildDescription.xml": _build_description(spec.name, names).encode(),
        }
        for src in [*LAYER_SOURCES, *LAYER_HEADERS, *sources, *_headers(spec)]:
            members.setdefault(f"sources/{src.name}", src.read_bytes())  # generated ones win
        with zipfile.ZipFile(fmu_tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            for arcname, data in members.items():
                # fixed timestamps: identical inputs give a byte-identical FMU
                info_z = zipfile.ZipInfo(arcname, date_time=(1980, 1, 1, 0, 0, 0))
                info_z.compress_type = zipfile.ZIP_DEFLATED
                info_z.external_attr = 0o644 << 16
                zf.writestr(info_z, data)

        from fmpy.validation import validate_fmu

        problems = validate_fmu(str(fmu_tmp))
        if problems:
            raise BuildError(
                f"{spec.name}: fmpy.validation found problems:\n  " + "\n  ".join(problems)
            )
        target = out_dir / f"{spec.name}.fmu"
        os.replace(fmu_tmp, target)  # atomic: a concurrent reader sees the old or the new FMU
    (out_dir / f".{spec.name}.inputs").write_text(fingerprint(spec) + "\n")
    print(f"built {spec.name}: {target} (sha256 {_sha_short(target)}, GUID {guid})")
    return target


def _build_description(name: str, sources: list[str]) -> str:
    files = "\n".join(f'      <SourceFile name="{s}"/>' for s in sources)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<fmiBuildDescription fmiVersion="3.0">\n'
        f'  <BuildConfiguration modelIdentifier="{name}">\n'
        '    <SourceFileSet language="C99">\n'
        f"{files}\n"
        "    </SourceFileSet>\n"
        '    <Library name="m"/>\n'
        "  </BuildConfiguration>\n"
        "</fmiBuildDescription>\n"
    )


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("scmil")
    except Exception:  # not installed: the tool name alone is fine
        return ""


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """Serialise builds into one folder across processes (tests and harness may run together)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / ".build.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def build_all(
    out_dir: Path | str | None = None, only: Iterable[str] | None = None
) -> dict[str, Path]:
    """Build every registered FMU (or those named in ``only``) unconditionally."""
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT
    with _locked(out):
        return {s.name: build_fmu(s, out) for s in registry(out, only)}


def ensure_built(
    names: Iterable[str] | None = None, out_dir: Path | str | None = None
) -> dict[str, Path]:
    """Return the FMU paths, rebuilding only those whose inputs changed since their last build."""
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT
    result = {}
    with _locked(out):
        wanted = None if names is None else list(names)
        with_controller = wanted is None or CONTROLLER in wanted
        # the controller's C is generated by CasADi (~0.5 s): when nothing it is generated from
        # changed since its last build, the FMU is fresh without running the generator
        src_stamp = out / f".{CONTROLLER}.sources"
        controller_fmu = out / f"{CONTROLLER}.fmu"
        src_hash = controller_sources_fingerprint() if with_controller else ""
        fresh_controller = (
            with_controller and controller_fmu.is_file() and src_stamp.is_file()
            and (out / f".{CONTROLLER}.inputs").is_file()
            and src_stamp.read_text().strip() == src_hash
        )
        if fresh_controller:
            wanted = [s.name for s in plant_specs()] if wanted is None else [
                n for n in wanted if n != CONTROLLER]
        for spec in registry(out, wanted):
            fmu = out / f"{spec.name}.fmu"
            stamp = out / f".{spec.name}.inputs"
            fresh = (
                fmu.is_file() and stamp.is_file() and stamp.read_text().strip() == fingerprint(spec)
            )
            result[spec.name] = fmu if fresh else build_fmu(spec, out)
            if spec.name == CONTROLLER:
                src_stamp.write_text(src_hash + "\n")
        if fresh_controller:
            result[CONTROLLER] = controller_fmu
    return result


def controller_sources_fingerprint() -> str:
    """SHA-256 over what the controller's generated C is made from: the ``controller`` package's
    files (code, parameters, rules, the C wrapper), the CasADi version, this generator's code and
    the FMI layer. Computed without importing CasADi or running the generator."""
    import importlib.metadata
    import importlib.util

    spec = importlib.util.find_spec("controller")
    if spec is None or not spec.submodule_search_locations:
        return ""
    root = Path(next(iter(spec.submodule_search_locations)))
    h = hashlib.sha256()
    files = sorted(p for p in root.rglob("*") if p.is_file()
                   and p.suffix in (".py", ".toml", ".c", ".h") and "__pycache__" not in p.parts)
    for p in [*files, *_GENERATORS, *LAYER_SOURCES, *LAYER_HEADERS]:
        h.update(str(p.relative_to(p.parents[1])).encode() + b"\0")
        h.update(p.read_bytes())
    try:
        h.update(importlib.metadata.version("casadi").encode())
    except importlib.metadata.PackageNotFoundError:
        h.update(b"no casadi")
    h.update(repr(_compiler()).encode())
    return h.hexdigest()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scmil build", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--out", type=Path, default=None, help=f"output folder (default {DEFAULT_OUT})"
    )
    parser.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        help="build only these FMUs (Vehicle, Steering, SharedController)",
    )
    parser.add_argument(
        "--if-changed",
        action="store_true",
        help="skip FMUs whose inputs did not change since the last build",
    )
    args = parser.parse_args(argv)
    try:
        if args.if_changed:
            built = ensure_built(args.only, args.out)
        else:
            built = build_all(args.out, args.only)
    except (BuildError, modeldesc.ModelDescriptionError) as e:
        print(cli_message(e), file=sys.stderr)
        return 1
    for name, path in built.items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
