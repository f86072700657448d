"""Reading what a user gives us: one set of checks behind every loader.

Every loader of the project (scenario, port map, profile CSV, requirement catalogue, tolerance
file, baselines, results folder, CAN configuration, CLI options) reads its file through
:func:`read_text` / :func:`read_toml` / :func:`read_json` and checks its values with
:func:`number`, :func:`table`, :func:`pair`, :func:`check_size` and :func:`finite_signals`
(:func:`sha256_file` is the one file hash the records name their inputs by).
So a missing file, a folder, a device or FIFO, a file too big to be what it claims, a Latin-1 or
binary file, a TOML or JSON syntax error (with its line), a wrong shape or type, a non-finite
number and a size beyond its stated limit all give the same kind of message,
``<file>[:<line or key>]: <what is wrong and what is allowed>``, raised as the loader's own
:class:`~harness.errors.UserError` family (``error=``).

This module imports nothing of the project but :mod:`harness.errors`, so ``reports`` may use it.

Limits (documented in docs/architecture.md, "Errors"):

- :data:`MAX_INPUT_BYTES`: an input file (scenario, port map, profile, catalogue, tolerances,
  CAN config, JSON) is at most 64 MiB; a time series (results CSV, baseline) at most
  :data:`MAX_SERIES_FILE_BYTES` = 2 GiB; anything bigger is refused before it is read.
- :data:`MAX_ROWS`: at most 10^8 rows of a time series (recorded or resampled).
- :data:`MAX_SERIES_BYTES`: at most 4 GiB of float64 values for one time series (rows x
  columns x 8 bytes), checked before the arrays are allocated.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import re
import stat
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from harness.errors import UserError

MAX_INPUT_BYTES = 64 * 2**20
MAX_SERIES_FILE_BYTES = 2 * 2**30
MAX_ROWS = 10**8
MAX_SERIES_BYTES = 4 * 2**30

ErrorType = type[UserError]


def _human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if abs(n) < 1024 or unit == "EiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"  # pragma: no cover


def check_file(path: str | Path, what: str = "input file", error: ErrorType = UserError,
               max_bytes: int = MAX_INPUT_BYTES) -> Path:
    """``path`` as a Path once it is an existing, readable regular file of at most
    ``max_bytes``; else ``error`` naming the file and what it is instead."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        parent = next((p for p in path.parents if p.exists()), None)
        if parent is not None and not parent.is_dir():
            raise error(f"{what} not found: {parent} is a file, not a folder",
                        where=str(path)) from None
        raise error(f"{what} not found", where=str(path)) from None
    except NotADirectoryError:
        raise error(f"{what} not found: a part of the path is a file, not a folder",
                    where=str(path)) from None
    except OSError as e:
        raise error(f"cannot read the {what}: {e.strerror or e}", where=str(path)) from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"is a folder; expected a {what}", where=str(path))
    if not stat.S_ISREG(st.st_mode):
        raise error(f"is not a regular file (device, FIFO or socket); expected a {what}",
                    where=str(path))
    if st.st_size > max_bytes:
        raise error(f"{_human_bytes(st.st_size)}: too big for a {what} (limit "
                    f"{_human_bytes(max_bytes)})", where=str(path))
    if not os.access(path, os.R_OK):
        raise error(f"cannot read the {what}: permission denied", where=str(path))
    return path


def read_text(path: str | Path, what: str = "input file", error: ErrorType = UserError,
              max_bytes: int = MAX_INPUT_BYTES) -> str:
    """The UTF-8 text of ``path`` (a BOM is allowed), checked by :func:`check_file`."""
    path = check_file(path, what, error, max_bytes)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise error(f"cannot read the {what}: {e.strerror or e}", where=str(path)) from None
    if b"\0" in raw:
        line = raw.count(b"\n", 0, raw.index(b"\0")) + 1
        raise error(f"a NUL byte: this is a binary file, not a {what}", where=f"{path}:{line}")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise error(f"byte 0x{raw[e.start]:02x} is not UTF-8 ({what}s are UTF-8 "
                    "text; re-save it as UTF-8, e.g. from Latin-1 / Windows-1252)",
                    where=f"{path}:{line}") from None


_TOML_AT = re.compile(r"\(at line (\d+), column (\d+)\)")


def read_toml(path: str | Path, what: str = "TOML file", error: ErrorType = UserError
              ) -> dict[str, Any]:
    """The parsed TOML of ``path``; a syntax error names the line."""
    path = Path(path)
    text = read_text(path, what, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = _TOML_AT.search(msg)
        where = f"{path}:{m.group(1)}" if m else str(path)
        msg = _TOML_AT.sub("", msg).strip() + (f" (column {m.group(2)})" if m else "")
        raise error(f"not valid TOML: {msg}", where=where) from None


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows (write null)")


def read_json(path: str | Path, what: str = "JSON file", error: ErrorType = UserError,
              kind: type = dict) -> Any:
    """The parsed JSON of ``path`` (``NaN``/``Infinity`` refused), checked to be a ``kind``."""
    path = Path(path)
    text = read_text(path, what, error)
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as e:
        raise error(f"not valid JSON: {e.msg} (column {e.colno}); truncated file?",
                    where=f"{path}:{e.lineno}") from None
    except ValueError as e:
        raise error(f"not valid JSON: {e}", where=str(path)) from None
    if not isinstance(data, kind):
        raise error(f"expected a JSON {'object' if kind is dict else kind.__name__}, got "
                    f"{type(data).__name__}", where=str(path))
    return data


# -- values -------------------------------------------------------------------------------------
def _type_name(v: Any) -> str:
    return {dict: "table", list: "array", str: "string", bool: "boolean"}.get(
        type(v), type(v).__name__)


def number(value: Any, where: str, error: ErrorType = UserError, *, lo: float | None = None,
           hi: float | None = None, lo_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite float inside [lo, hi] (``lo_open``: > lo), else ``error``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"expected a number, got {_type_name(value)} {value!r}", where=where)
    v = float(value)
    if not math.isfinite(v):
        raise error(f"must be a finite number, got {value!r}", where=where)
    u = f" {unit}" if unit else ""
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise error(f"out of range: {v:g}{u} must be {'>' if lo_open else '>='} {lo:g}{u}",
                    where=where)
    if hi is not None and v > hi:
        raise error(f"out of range: {v:g}{u} must be <= {hi:g}{u}", where=where)
    return v


def table(value: Any, where: str, allowed: Iterable[str] | None = None,
          required: Iterable[str] = (), error: ErrorType = UserError) -> dict[str, Any]:
    """``value`` as a table with only ``allowed`` keys (close-name hint) and every
    ``required`` one; ``where`` is the table's dotted key ("" for the top level)."""
    if not isinstance(value, dict):
        raise error(f"expected a table, got {_type_name(value)} {value!r}"[:200],
                    where=where or None)
    if allowed is not None:
        allowed = set(allowed)
        for k in value:
            if k not in allowed:
                close = difflib.get_close_matches(k, sorted(allowed), n=1, cutoff=0.6)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise error(f"unknown key{hint}; allowed: {', '.join(sorted(allowed))}",
                            where=f"{where}.{k}" if where else k)
    for k in sorted(required):
        if k not in value:
            raise error("missing (required)", where=f"{where}.{k}" if where else k)
    return value


def pair(value: Any, where: str, error: ErrorType = UserError) -> tuple[float, float]:
    """``[low, high]``: two finite numbers, ``low <= high``."""
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise error(f"expected [low, high], got {value!r}", where=where)
    a = number(value[0], f"{where}[0]", error)
    b = number(value[1], f"{where}[1]", error)
    if a > b:
        raise error(f"[{a:g}, {b:g}]: low must not exceed high", where=where)
    return a, b


def check_size(rows: float, columns: int, where: str, what: str, error: ErrorType = UserError,
               hint: str = "") -> int:
    """Refuse a time series of ``rows`` x ``columns`` float64 values beyond :data:`MAX_ROWS`
    or :data:`MAX_SERIES_BYTES`, naming the size it would have needed; returns ``rows``."""
    need = float(rows) * max(int(columns), 1) * 8
    if not math.isfinite(float(rows)) or rows > MAX_ROWS or need > MAX_SERIES_BYTES:
        rows_text = f"{rows:.3g}" if math.isfinite(float(rows)) else str(rows)
        raise error(f"{what} would need {rows_text} rows x {columns} signals "
                    f"({_human_bytes(need) if math.isfinite(need) else 'unbounded memory'}); "
                    f"the limit is {MAX_ROWS:.0e} rows and {_human_bytes(MAX_SERIES_BYTES)}"
                    + (f"; {hint}" if hint else ""), where=where)
    return int(rows)


def finite_signals(series: Mapping[str, Any], where: str, error: ErrorType = UserError,
                   names: Iterable[str] | None = None, allow_inf: Iterable[str] = ()) -> None:
    """Refuse NaN (and inf, except in ``allow_inf``) in the judged signals of a time series,
    naming the signal and the first time it happens."""
    import numpy as np

    t = np.asarray(series["time"], dtype=float)
    allow = set(allow_inf)
    for name in (list(series) if names is None else names):
        if name == "time" or name not in series:
            continue
        y = np.asarray(series[name], dtype=float)
        bad = np.isnan(y) if name in allow else ~np.isfinite(y)
        if bad.any():
            k = int(np.argmax(bad))
            raise error(f"signal {name!r} is {y[k]} at t = {t[k]:.6g} s (first of "
                        f"{int(bad.sum())} non-finite sample(s)); a run with non-finite values "
                        "cannot pass", where=where)


def sha256_file(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MiB chunks: what run.json, the report and the
    sweep record of every input and FMU file."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
