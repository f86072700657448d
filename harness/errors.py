"""The one exception type for user errors (bad file, bad value, bad FMU, bad option).

A :class:`UserError` carries *where* (a file, optionally with ``:key`` or ``:line``, a variable,
an FMU or an option) and *what* is wrong. The CLI's single top-level handler
(:func:`harness.commands.cli.main`) prints ``scmil: error: <where>: <what>`` on stderr and exits
2; anything else is an internal bug and keeps its traceback. This module imports nothing of the
project, so every layer (and ``reports``) may raise it.
"""

from __future__ import annotations


class UserError(ValueError):
    """A problem with what the user gave us, not a bug.

    ``UserError(what)`` or ``UserError(what, where=...)``. Subclasses keep their own names
    (``ScenarioError``, ``PortMapError``, ...) so callers can catch a family, and the message of
    those raised with a single pre-formatted text (``"<file>: <key>: <what>"``) is kept as is.
    """

    def __init__(self, what: str, where: str | None = None) -> None:
        self.what = str(what)
        self.where = None if where is None else str(where)
        super().__init__(self.what if self.where is None else f"{self.where}: {self.what}")


def cli_message(exc: UserError) -> str:
    """The one line the CLI prints for ``exc``: ``scmil: error: <where>: <what>``."""
    return f"scmil: error: {exc}"
