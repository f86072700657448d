"""The configuration index of a V&V report: what produced these results, identified exactly.

- every installed Python distribution (``importlib.metadata``) with its version and a hash: the
  SHA-256 of the distribution's ``RECORD`` file, which pip writes at install time with the
  SHA-256 of every installed file, so one hash fingerprints the whole installed content (a
  changed file shows as a mismatch when ``RECORD`` is re-verified); a wheel or archive hash
  instead when pip recorded one in ``direct_url.json`` (direct-URL installs); an editable
  install (this tool) is identified by its git commit, not by a hash of its metadata;
- Python version and implementation, OS, CPU model (``/proc/cpuinfo``), C compiler (the
  command ``fmus.build`` uses, and the compiler recorded in each FMU binary's ``.comment``),
  the flags the FMUs are built with (``fmus.build``'s base flags + each FMU's own);
- the FMUs the runs used, their recorded SHA-256 and whether the file at that path still has it
  (a stale or rebuilt FMU shows here);
- SHA-256 of the baselines and tolerances, the requirements catalogue, the deviation register
  (``absent`` while there is none), the qualification data and known anomalies, the
  abnormal-operation JUnit and every result file of the results folder (the report's own
  outputs excepted: they are written after the index).

The report and ``summary.json`` keep full hashes; the PDF prints 12-hex-digit prefixes.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import sys
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from harness.inputs import sha256_file
from reports.evidence import REPO, shown_path

#: files a report writes into the results folder: outputs, not inputs of the report
REPORT_OUTPUTS = ("report.html", "report.pdf", "junit.xml", "summary.json")
REPORT_DIRS = ("figures",)
BASELINES = REPO / "tests" / "baselines"
DEVIATIONS = REPO / "reports" / "deviations.toml"
_GCC_COMMENT = re.compile(rb"(GCC: \([^\x00]{1,200}|clang version [^\x00]{1,200})")


@dataclass(frozen=True)
class Distribution:
    name: str
    version: str
    hash: str  # sha256 hex, or "" (see hash_kind)
    hash_kind: str  # "RECORD" | "archive" | "editable" | "none"
    note: str = ""


@dataclass(frozen=True)
class IndexedFile:
    role: str
    path: str  # as the report shows it (relative to the report or the repository)
    sha256: str | None  # None: absent
    size: int | None = None


@dataclass(frozen=True)
class FmuRecord:
    name: str
    path: str
    recorded_sha256: str
    current_sha256: str | None  # None: the file is not there any more
    guid: str
    interface: str
    isolated: str
    compiler: str  # from the binary's .comment section ("" when not found)
    scenarios: tuple[str, ...]

    @property
    def status(self) -> str:
        if self.current_sha256 is None:
            return "missing"
        return "matches" if self.current_sha256 == self.recorded_sha256 else "differs"


@dataclass
class ConfigIndex:
    platform: list[tuple[str, str]]
    build: list[tuple[str, str]]
    fmus: list[FmuRecord]
    distributions: list[Distribution]
    files: list[IndexedFile]
    version_mismatches: list[tuple[str, str, str]] = field(default_factory=list)
    hash_choice: str = ("SHA-256 of the distribution's RECORD file (pip's list of every "
                        "installed file with its SHA-256); the archive hash where pip recorded "
                        "one (direct_url.json); editable installs: their git commit")

    @property
    def fmu_check(self) -> tuple[str, str]:
        """(status, text): do the FMU files the runs used still have the recorded hashes?"""
        if not self.fmus:
            return "absent", "no FMU recorded in the runs"
        bad = [f for f in self.fmus if f.status != "matches"]
        if not bad:
            return "pass", f"all {len(self.fmus)} FMU files match the SHA-256 the runs recorded"
        return "fail", "; ".join(f"{f.name} ({f.path}) {f.status}" for f in bad)

    @property
    def version_check(self) -> tuple[str, str]:
        """(status, text): are the versions the runs recorded the ones installed here?"""
        if self.version_mismatches:
            return "fail", "; ".join(f"{n}: run {r}, installed {i}"
                                     for n, r, i in self.version_mismatches)
        return "pass", "every version recorded in run.json is the one installed"

    def to_dict(self) -> dict[str, Any]:
        return {"platform": dict(self.platform), "build": dict(self.build),
                "hash_choice": self.hash_choice,
                "fmus": [asdict(f) | {"status": f.status} for f in self.fmus],
                "distributions": [asdict(d) for d in self.distributions],
                "files": [asdict(f) for f in self.files],
                "version_mismatches": [list(m) for m in self.version_mismatches],
                "checks": {"fmu_hashes": list(self.fmu_check),
                           "versions": list(self.version_check)}}


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def distributions() -> list[Distribution]:
    """Every distribution importable from this interpreter, once per name (the first one on
    ``sys.path`` wins, as for imports), sorted by name."""
    seen: dict[str, Distribution] = {}
    by_name: dict[str, list[Any]] = {}
    for dist in metadata.distributions():
        by_name.setdefault(_canonical(dist.metadata["Name"] or "?"), []).append(dist)
    # a source tree's own *.egg-info (setuptools' editable build leaves one beside the sources,
    # found first when the tree is the working directory) says less than the installed
    # dist-info of the same name: prefer the one pip recorded how it was installed
    ordered = [next((d for d in ds if _direct_url(d)), ds[0]) for ds in by_name.values()]
    for dist in ordered:
        name = dist.metadata["Name"] or "?"
        key = _canonical(name)
        if key in seen:
            continue
        direct = _direct_url(dist)
        if direct.get("dir_info", {}).get("editable"):
            seen[key] = Distribution(name, dist.version, "", "editable",
                                     "editable install: identified by the git commit")
            continue
        archive = direct.get("archive_info", {})
        digest = (archive.get("hashes") or {}).get("sha256") or (
            archive.get("hash", "").removeprefix("sha256=") if str(
                archive.get("hash", "")).startswith("sha256=") else "")
        if digest:
            seen[key] = Distribution(name, dist.version, digest, "archive",
                                     str(direct.get("url", "")))
            continue
        record = _record_bytes(dist)
        if record is None:
            seen[key] = Distribution(name, dist.version, "", "none", "no RECORD file")
        else:
            seen[key] = Distribution(name, dist.version, hashlib.sha256(record).hexdigest(),
                                     "RECORD")
    return sorted(seen.values(), key=lambda d: _canonical(d.name))


def _direct_url(dist: metadata.Distribution) -> dict[str, Any]:
    try:
        text = dist.read_text("direct_url.json")
        data = json.loads(text) if text else {}
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _record_bytes(dist: metadata.Distribution) -> bytes | None:
    path = getattr(dist, "_path", None)  # PathDistribution: read the file's bytes as they are
    if isinstance(path, Path) and (path / "RECORD").is_file():
        return (path / "RECORD").read_bytes()
    text = dist.read_text("RECORD")
    return text.encode("utf-8") if text is not None else None


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's ``model name`` (Linux), else what :mod:`platform` knows."""
    try:
        for line in cpuinfo.read_text(encoding="utf-8", errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "not recorded"


def _recorded(runs: Mapping[str, Mapping[str, Any]], key: str) -> Any:
    """The first run's record of ``key`` (run.json; every run of one folder has the same)."""
    for run in runs.values():
        v = run.get(key)
        if v:
            return v
    return None


def platform_rows(runs: Mapping[str, Mapping[str, Any]] | None = None) -> list[tuple[str, str]]:
    versions = _recorded(runs or {}, "versions") or {}
    return [
        ("Python", f"{platform.python_version()} ({platform.python_implementation()}, "
                   f"{sys.implementation.cache_tag})"),
        ("operating system", platform.platform()),
        ("CPU", f"{cpu_model()} ({os.cpu_count()} logical CPUs, {platform.machine()})"),
        ("C compiler (recorded by the runs)", str(versions.get("compiler") or "not recorded")),
    ]


def build_rows(runs: Mapping[str, Mapping[str, Any]] | None = None) -> list[tuple[str, str]]:
    """The compiler flags of the FMUs as the runs recorded them (run.json ``build_flags``,
    written by the harness, which builds them: reports imports no build code)."""
    flags = _recorded(runs or {}, "build_flags")
    if not isinstance(flags, Mapping):
        return [("FMU build flags", "not recorded by these runs (results older than the "
                                    "record: re-run)")]
    return [(str(k), str(v)) for k, v in flags.items()]


def binary_compiler(fmu: Path) -> str:
    """The compiler named in the FMU binary's ``.comment`` section (GCC and clang write it)."""
    try:
        with zipfile.ZipFile(fmu) as zf:
            for name in zf.namelist():
                if name.startswith("binaries/") and not name.endswith("/"):
                    m = _GCC_COMMENT.search(zf.read(name))
                    if m:
                        return m.group(1).decode("utf-8", "replace").strip()
    except (OSError, zipfile.BadZipFile):
        return ""
    return ""


def fmu_records(runs: Mapping[str, Mapping[str, Any]]) -> list[FmuRecord]:
    """The FMUs of the runs (``{label: run.json}``), once per (name, path, recorded hash)."""
    found: dict[tuple[str, str, str], dict[str, Any]] = {}
    for label, run in runs.items():
        for name, info in (run.get("fmus") or {}).items():
            if not isinstance(info, Mapping):
                continue
            key = (str(name), str(info.get("path", "")), str(info.get("sha256", "")))
            entry = found.setdefault(key, {"info": info, "scenarios": []})
            entry["scenarios"].append(label)
    out = []
    for (name, path, sha), entry in found.items():
        p = Path(path)
        p = p if p.is_absolute() else REPO / p
        info = entry["info"]
        out.append(FmuRecord(
            name=name, path=path, recorded_sha256=sha,
            current_sha256=sha256_file(p) if p.is_file() else None,
            guid=str(info.get("guid", "")), interface=str(info.get("interface", "")),
            isolated="yes" if info.get("isolated") else "no",
            compiler=binary_compiler(p) if p.is_file() else "",
            scenarios=tuple(entry["scenarios"])))
    return out


def version_mismatches(runs: Iterable[Mapping[str, Any]],
                       installed: Iterable[Distribution]) -> list[tuple[str, str, str]]:
    """(package, version in a run.json, version installed now) for each disagreement."""
    have = {_canonical(d.name): d.version for d in installed}
    out: list[tuple[str, str, str]] = []
    for run in runs:
        for name, ver in (run.get("versions") or {}).items():
            if name == "compiler":
                continue
            now = have.get(_canonical(str(name)))
            item = (str(name), str(ver), now or "not installed")
            if now != str(ver) and item not in out:
                out.append(item)
    return out


def _file(role: str, path: Path, out_dir: Path) -> IndexedFile:
    if not path.is_file():
        return IndexedFile(role, shown_path(path, out_dir), None)
    return IndexedFile(role, shown_path(path, out_dir), sha256_file(path), path.stat().st_size)


def result_files(results_dir: Path) -> list[Path]:
    """Every file of the results folder but the report's own outputs and hidden files."""
    out = []
    for p in sorted(results_dir.rglob("*")):
        rel = p.relative_to(results_dir)
        if not p.is_file() or any(part.startswith(".") for part in rel.parts):
            continue
        if (len(rel.parts) == 1 and rel.name in REPORT_OUTPUTS) or rel.parts[0] in REPORT_DIRS:
            continue
        out.append(p)
    return out


def indexed_files(results_dir: Path, out_dir: Path, inputs: Mapping[str, Path | None]
                  ) -> list[IndexedFile]:
    """Baselines and tolerances, the tool's data files (``inputs``: role -> path, None:
    absent), the deviation register and every result file."""
    files = [_file("baseline" if p.suffix == ".csv" else "tolerances", p, out_dir)
             for p in sorted(BASELINES.glob("*")) if p.is_file()]
    for role, path in inputs.items():
        files.append(_file(role, path, out_dir) if path is not None
                     else IndexedFile(role, "—", None))
    if "deviation register" not in inputs:
        files.append(_file("deviation register", DEVIATIONS, out_dir))
    named = {p.resolve() for p in inputs.values() if p is not None}  # listed with their role
    files += [_file("result", p, out_dir) for p in result_files(results_dir)
              if p.resolve() not in named]
    return files


def config_index(results_dir: str | Path, out_dir: str | Path,
                 runs: Mapping[str, Mapping[str, Any]], inputs: Mapping[str, Path | None]
                 ) -> ConfigIndex:
    """The index for a results folder: ``runs`` = {scenario label: run.json}, ``inputs`` =
    the report's data files by role (catalogue, qualification data, ...)."""
    dists = distributions()
    return ConfigIndex(platform=platform_rows(runs), build=build_rows(runs), fmus=fmu_records(runs),
                       distributions=dists,
                       files=indexed_files(Path(results_dir), Path(out_dir), inputs),
                       version_mismatches=version_mismatches(runs.values(), dists))
