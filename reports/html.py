"""Self-contained HTML reports: verdict tables first, then plots, then traceability.

One template (``templates/report.html.j2``) serves both the V&V report of the scenarios and the
toolchain validation report. Images are embedded as base64 PNG so the file can be archived and
mailed on its own.
"""

from __future__ import annotations

import base64
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import jinja2

from reports.requirements import Verdict

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
STATUSES = ("pass", "fail", "n/a")


@dataclass
class Row:
    """One line of a verdict table."""

    id: str
    text: str
    measured: str
    limit: str
    status: str  # pass | fail | n/a
    reason: str = ""
    evidence: str = ""  # where the measured value comes from (metric name, file)
    time_s: float | None = None  # s this check's own work took, when measured (JUnit time)

    @classmethod
    def from_verdict(cls, v: Verdict, status: str | None = None) -> Row:
        return cls(id=v.id, text=v.text, measured=v.measured_text(), limit=v.limit_text(),
                   status=status or ("pass" if v.passed else "fail"), reason=v.reason,
                   evidence=f"metric {v.metric}")


@dataclass
class Image:
    caption: str
    data: str  # base64 PNG

    @classmethod
    def from_png(cls, path: str | Path, caption: str) -> Image:
        raw = Path(path).read_bytes()
        if not raw.startswith(PNG_MAGIC):
            raise ValueError(f"{path}: not a PNG file")
        return cls(caption=caption, data=base64.b64encode(raw).decode("ascii"))


@dataclass
class Section:
    anchor: str
    title: str
    rows: list[Row]
    images: list[Image] = field(default_factory=list)
    trace: list[tuple[str, list[tuple[str, str]]]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    description: str = ""
    elapsed: float | None = None  # s of wall time the checks took (JUnit suite time), if timed
    started: str | None = None  # when the checks began (ISO 8601, JUnit timestamp), if timed

    @property
    def counts(self) -> dict[str, int]:
        return {s: sum(r.status == s for r in self.rows) for s in STATUSES}

    @property
    def status(self) -> str:
        c = self.counts
        return "fail" if c["fail"] else ("pass" if c["pass"] else "n/a")


def overall_status(sections: Iterable[Section]) -> str:
    statuses = [s.status for s in sections]
    if "fail" in statuses:
        return "fail"
    return "pass" if "pass" in statuses else "n/a"


def flatten(data: Any, prefix: str = "") -> list[tuple[str, str]]:
    """Nested JSON as ``a.b.c = value`` lines, for the generic part of a traceability block."""
    if isinstance(data, Mapping):
        out: list[tuple[str, str]] = []
        for k, v in data.items():
            out += flatten(v, f"{prefix}.{k}" if prefix else str(k))
        return out or [(prefix, "{}")]
    if isinstance(data, list) and all(not isinstance(v, Mapping | list) for v in data):
        return [(prefix, ", ".join(map(str, data)) or "[]")]
    if isinstance(data, list):
        out = []
        for i, v in enumerate(data):
            out += flatten(v, f"{prefix}[{i}]")
        return out
    return [(prefix, "" if data is None else str(data))]


ENV = jinja2.Environment(
    loader=jinja2.FileSystemLoader(Path(__file__).with_name("templates")),
    autoescape=jinja2.select_autoescape(["html", "j2"], default=True),
    undefined=jinja2.StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
)


def render_html(title: str, sections: list[Section], subtitle: str = "",
                extra: Section | None = None, generated: str | None = None,
                words: tuple[str, str] = ("section", "check"), prelude: str = "") -> str:
    """The whole report as one HTML string; ``words`` name what sections and rows are
    (("scenario", "requirement") in the V&V report); ``prelude`` is an HTML fragment shown
    after the index (the V&V report's reproduction-of-the-paper table)."""
    counts = {s: sum(sec.counts[s] for sec in sections) for s in STATUSES}
    return ENV.get_template("report.html.j2").render(
        title=title,
        subtitle=subtitle,
        generated=generated or datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        sections=sections,
        extra=extra,
        status=overall_status(sections),
        counts=counts,
        words=words,
        prelude=prelude,
    )


def write_html(path: str | Path, text: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path
