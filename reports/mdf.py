"""The results time series as ASAM MDF 4 (``timeseries.mf4``), written with asammdf.

Automotive measurement tools (CANape, INCA, asammdfgui, MDF viewers) open MDF 4 directly. One
channel group holds every recorded signal on the master's record times: float64 samples
(lossless, the same values as ``timeseries.csv``), the unit and a comment (which unit output
it) per channel; the file header names the scenario and carries the FMU paths, SHA-256 and
GUIDs, so a measurement can be traced to the exact FMUs that produced it.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

#: MDF version written (4.10: the version every current MDF 4 reader supports)
MDF_VERSION = "4.10"


def header_text(title: str, fmus: Mapping[str, Mapping[str, Any]]) -> str:
    """The header comment: the title, then one line per FMU with path, SHA-256 and GUID."""
    lines = [title]
    for name, info in fmus.items():
        lines.append(f"{name}.fmu path={info.get('path')} sha256={info.get('sha256')} "
                     f"guid={info.get('guid')}")
    return "\n".join(lines)


def write_mf4(path: str | Path, series: Mapping[str, np.ndarray], units: Mapping[str, str],
              comments: Mapping[str, str], title: str,
              fmus: Mapping[str, Mapping[str, Any]], date: str | None = None) -> Path:
    """Write ``series`` (``time`` = the master channel) to ``path`` as MDF 4."""
    from asammdf import MDF, Signal  # imported here: it pulls in pandas (slow to import)

    path = Path(path)
    t = np.asarray(series["time"], dtype=float)
    signals = [Signal(np.asarray(v, dtype=float), t, name=name, unit=units.get(name, ""),
                      comment=comments.get(name, ""))
               for name, v in series.items() if name != "time"]
    mdf = MDF(version=MDF_VERSION)
    try:
        mdf.header.author = "scmil"
        mdf.header.project = "scmil"
        mdf.header.subject = title
        mdf.header.comment = header_text(title, fmus)
        if date:
            mdf.header.start_time = _dt.datetime.fromisoformat(date)
        mdf.append(signals, comment=title)
        path.parent.mkdir(parents=True, exist_ok=True)
        mdf.save(path, overwrite=True)
    finally:
        mdf.close()
    return path


def read_mf4(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, str], str]:
    """(series with ``time``, units by channel, header comment) of an MDF 4 file."""
    from asammdf import MDF

    mdf = MDF(str(path))
    try:
        series: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        for group, ch in ((g, c) for g, grp in enumerate(mdf.groups)
                          for c in range(len(grp.channels))):
            sig = mdf.get(group=group, index=ch)
            if sig.name == "time" or sig.name in series:
                continue
            series.setdefault("time", np.asarray(sig.timestamps, dtype=float))
            series[sig.name] = np.asarray(sig.samples, dtype=float)
            units[sig.name] = sig.unit
        return series, units, str(mdf.header.comment)
    finally:
        mdf.close()
