"""The V&V report as PDF: the same HTML document, laid out by WeasyPrint with the print CSS.

Why WeasyPrint: it installs from PyPI as a pure-Python wheel on top of the system's Pango
(Debian: ``libpango-1.0-0``, ``libpangoft2-1.0-0``), works offline, and implements CSS paged
media (``@page`` sizes and margins, running page numbers, ``target-counter`` for the page
numbers of the table of contents). Headless Chromium would need a browser build that the
package registries do not ship (and a 100+ MB download).
"""

from __future__ import annotations

from pathlib import Path

from harness.errors import UserError


class PdfError(UserError):
    """The PDF cannot be written (WeasyPrint or its system libraries missing)."""


def html_to_pdf(html: str, pdf_path: str | Path, base_url: str | Path) -> Path:
    """Lay out ``html`` (relative links resolved against ``base_url``) into ``pdf_path``."""
    try:
        from weasyprint import HTML
    except (ImportError, OSError) as exc:  # OSError: Pango not found by its cffi binding
        raise PdfError(f"WeasyPrint is not usable ({exc}); install it with pip install "
                       "weasyprint and the Pango library (Debian: apt-get install "
                       "libpango-1.0-0 libpangoft2-1.0-0)", where="scmil report --pdf") from None
    import logging

    logging.getLogger("fontTools").setLevel(logging.WARNING)  # font subsetting chatter
    pdf_path = Path(pdf_path)
    HTML(string=html, base_url=str(base_url)).write_pdf(pdf_path)
    return pdf_path
