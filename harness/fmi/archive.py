"""FMU archive checks, made before anything is extracted or loaded.

:func:`check_archive` refuses (with :class:`FmuArchiveError` naming the file and the problem)
what must never reach extraction or FMPy's parser:

- not a file, not a zip, a corrupt zip, encrypted entries;
- a member whose data does not match its CRC-32 (every member is read once per file version
  and process: a binary damaged in transit is refused here, not half-way through extraction);
- hostile entries: absolute paths, ``..`` components (zip-slip), symbolic links, more than
  :data:`MAX_ENTRIES` entries, an uncompressed total above :data:`MAX_UNPACKED` or an entry
  compressed more than :data:`MAX_RATIO` : 1 (zip bombs; sizes are read from the central
  directory and ``modelDescription.xml`` is read with a size cap, so the check itself cannot
  be bombed);
- ``modelDescription.xml`` missing, not well-formed XML, not an ``fmiModelDescription``, two
  variables with the same name (value references would be ambiguous), an FMI version other
  than 2.0 / 3.0, the requested interface missing, no binary for this platform.

What the harness can cope with is *not* refused: FMPy's validator runs without raising and its
findings become warnings (:attr:`ArchiveInfo.problems`, reported by
:mod:`harness.fmi.diagnostics`). Extraction (by the units) goes into a private
``tempfile.mkdtemp`` folder only after these checks.
"""

from __future__ import annotations

import re
import stat
import xml.etree.ElementTree as ET
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fmpy

from harness.cosim.system import ConfigError

#: refuse archives that would unpack to more than this (bytes)
MAX_UNPACKED = 1 << 30
#: refuse archives with more entries than this
MAX_ENTRIES = 20_000
#: refuse an entry larger than 1 MiB compressed more than this ratio (zip bomb)
MAX_RATIO = 200
#: modelDescription.xml larger than this is refused before it is read
MAX_MODEL_DESCRIPTION = 64 << 20


class FmuArchiveError(ConfigError):
    """An FMU file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class ArchiveInfo:
    path: Path
    model_description: Any  # fmpy.model_description.ModelDescription
    binary: str  # archive member of this platform's shared library
    fmi_version: str = "2.0"  # "2.0" or "3.0"
    interface: str = "cs"  # the interface checked: "cs" (CoSimulation) or "me" (ModelExchange)
    #: FMPy validator findings the harness copes with (reported as warnings)
    problems: tuple[str, ...] = field(default=())
    #: ``ModelStructure/InitialUnknowns`` present but empty while outputs exist
    empty_initial_unknowns: bool = False

    @property
    def model_identifier(self) -> str:
        md = self.model_description
        return (md.coSimulation if self.interface == "cs" else md.modelExchange).modelIdentifier


_INTERFACE_TAGS = {"cs": "CoSimulation", "me": "ModelExchange"}


def _entries(path: Path, fail: Any) -> tuple[set[str], bytes]:
    """The entry names and the bytes of modelDescription.xml, every entry checked first."""
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
            if len(infos) > MAX_ENTRIES:
                raise fail(f"archive has {len(infos)} entries (limit {MAX_ENTRIES})")
            total = 0
            for info in infos:
                name = info.filename
                parts = name.replace("\\", "/").split("/")
                if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name):
                    raise fail(f"unsafe archive entry {name!r}: absolute path")
                if ".." in parts:
                    raise fail(f"unsafe archive entry {name!r}: '..' path component (zip-slip)")
                mode = info.external_attr >> 16
                if info.create_system == 3 and stat.S_ISLNK(mode):
                    raise fail(f"unsafe archive entry {name!r}: symbolic link")
                if info.flag_bits & 0x1:
                    raise fail(f"archive entry {name!r} is encrypted")
                if info.file_size > 1 << 20 and info.file_size > MAX_RATIO * max(
                        info.compress_size, 1):
                    raise fail(f"archive entry {name!r} expands {info.compress_size} -> "
                               f"{info.file_size} bytes (ratio > {MAX_RATIO}: zip bomb?)")
                total += info.file_size
            if total > MAX_UNPACKED:
                raise fail(f"archive unpacks to {total} bytes (limit {MAX_UNPACKED})")
            names = {i.filename for i in infos}
            if "modelDescription.xml" not in names:
                raise fail("modelDescription.xml is missing at the archive root")
            if z.getinfo("modelDescription.xml").file_size > MAX_MODEL_DESCRIPTION:
                raise fail(f"modelDescription.xml is larger than {MAX_MODEL_DESCRIPTION} bytes")
            with z.open("modelDescription.xml") as f:
                xml = f.read(MAX_MODEL_DESCRIPTION + 1)
    except zipfile.BadZipFile as e:
        raise fail(f"corrupt zip archive: {e}") from e
    except (OSError, EOFError, ValueError, NotImplementedError) as e:  # e.g. bad CRC, method
        raise fail(f"corrupt zip archive: {type(e).__name__}: {e}") from e
    return names, xml


#: (resolved path, size, mtime) of archives whose members all matched their CRC-32
_CRC_OK: set[tuple[str, int, int]] = set()


def _check_crc(path: Path, fail: Any) -> None:
    """Read every member once (bounded by the size checks of :func:`_entries`)."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key in _CRC_OK:
        return
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if not info.is_dir():
                    with z.open(info) as f:
                        while f.read(1 << 20):
                            pass
    except zipfile.BadZipFile as e:  # "Bad CRC-32 for file '...'"
        raise fail(f"corrupt zip archive: {e}") from e
    except (OSError, EOFError, ValueError, NotImplementedError, zlib.error) as e:
        raise fail(f"corrupt zip archive: {type(e).__name__}: {e}") from e
    _CRC_OK.add(key)


def _parse(xml: bytes, fail: Any) -> ET.Element:
    if b"<!ENTITY" in xml or b"<!DOCTYPE" in xml:  # no entity expansion (billion laughs)
        raise fail("modelDescription.xml declares a DOCTYPE/ENTITY, which FMI does not use")
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise fail(f"modelDescription.xml is not well-formed XML: {e}") from e
    if root.tag != "fmiModelDescription":
        raise fail(f"modelDescription.xml root element is {root.tag!r}, not fmiModelDescription")
    mv = root.find("ModelVariables")
    seen: set[str] = set()
    dups: list[str] = []
    for v in mv if mv is not None else ():
        name = v.get("name")
        if name in seen and name not in dups:
            dups.append(name)
        seen.add(name)
    if dups:
        raise fail(f"modelDescription.xml: duplicate variable name(s) "
                   f"{', '.join(map(repr, dups[:5]))}")
    return root


def _empty_initial_unknowns(root: ET.Element) -> bool:
    ms = root.find("ModelStructure")
    if ms is None:
        return False
    iu = ms.find("InitialUnknowns")
    outs = ms.find("Outputs")
    return iu is not None and len(iu) == 0 and outs is not None and len(outs) > 0


def check_archive(path: str | Path, interface: str | None = None) -> ArchiveInfo:
    """Check an FMU file without extracting or loading it; raise :class:`FmuArchiveError`.

    ``interface``: ``"cs"`` or ``"me"`` to require that interface, ``None`` for the FMU's own
    choice (CoSimulation when it has both)."""
    path = Path(path)

    def fail(what: str) -> FmuArchiveError:
        return FmuArchiveError(what, where=str(path))

    if not path.is_file():
        raise fail("no such FMU file")
    if not zipfile.is_zipfile(path):
        raise fail("not an FMU: the file is not a zip archive")
    names, xml = _entries(path, fail)
    root = _parse(xml, fail)
    version = root.get("fmiVersion")
    if version != "2.0" and not re.fullmatch(r"3\.0(\.\d+)?", version or ""):
        raise fail(
            f"fmiVersion {version!r} is not supported (this harness drives FMI 2.0 and 3.0 FMUs)"
        )
    fmi_version = "2.0" if version == "2.0" else "3.0"
    present = [k for k, tag in _INTERFACE_TAGS.items() if root.find(tag) is not None]
    if interface is None:
        if not present:
            raise fail("neither a CoSimulation nor a ModelExchange interface")
        interface = present[0]
    elif interface not in present:
        kinds = [e.tag for e in root if e.tag in _INTERFACE_TAGS.values()]
        raise fail(
            f"no {_INTERFACE_TAGS[interface]} interface "
            f"(the FMU provides {', '.join(kinds) or 'none'})"
        )
    try:
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as e:  # FMPy raises many types on malformed descriptions
        raise fail(f"invalid modelDescription.xml: {type(e).__name__}: {e}") from e
    try:
        from fmpy.validation import validate_model_description
        problems = tuple(validate_model_description(md, validate_model_structure=True))
    except Exception as e:  # the validator itself failing is a finding, not a crash
        problems = (f"FMPy's validator could not run: {type(e).__name__}: {e}",)
    ident = (md.coSimulation if interface == "cs" else md.modelExchange).modelIdentifier
    folder = fmpy.platform if fmi_version == "2.0" else fmpy.platform_tuple
    binary = f"binaries/{folder}/{ident}{fmpy.sharedLibraryExtension}"
    if binary not in names:
        platforms = sorted(
            {n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2}
        )
        raise fail(
            f"no binary for this platform: {binary} is missing "
            f"(binaries for: {', '.join(p for p in platforms if p) or 'none'})"
        )
    _check_crc(path, fail)
    return ArchiveInfo(path, md, binary, fmi_version, interface, problems,
                       _empty_initial_unknowns(root))
