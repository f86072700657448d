"""Helpers of the bad-input suites: run the real CLI in this process, capture what it prints.

Every case asserts the exit status, that no traceback was printed and that the one error line
(``scmil: error: <where>: <what>``) names the file and the key (or option) at fault.
"""

from __future__ import annotations

import pytest

from harness.commands import cli

LATIN1 = "# Fahrbahnkrümmung: straße\n".encode("latin-1")
#: the smallest valid scenario (0.1 s on a straight road), for cases whose fault lies elsewhere
SCENARIO = """\
[scenario]
duration = 0.1
[road]
[[road.segment]]
length = 500.0
[ego]
speed = 20.0
"""


class Scmil:
    def __init__(self, capsys: pytest.CaptureFixture[str]) -> None:
        self.capsys = capsys

    def __call__(self, *args: object) -> tuple[int, str, str]:
        self.capsys.readouterr()
        try:
            rc = cli.main([str(a) for a in args])
        except SystemExit as e:  # argparse's usage errors
            rc = int(e.code or 0)
        out, err = self.capsys.readouterr()
        return rc, out, err

    def error(self, *args: object, names: tuple[str, ...] = (), code: int = 2) -> str:
        """Run; assert exit ``code``, no traceback, one ``scmil: error:`` line naming each of
        ``names``; returns stderr."""
        rc, out, err = self(*args)
        assert "Traceback" not in err + out, err
        assert rc == code, f"exit {rc}, expected {code}\nstdout: {out}\nstderr: {err}"
        lines = [ln for ln in err.splitlines() if ln.startswith("scmil: error: ")]
        assert lines, f"no 'scmil: error:' line in stderr: {err!r}"
        for n in names:
            assert n in err, f"{n!r} not named in {err!r}"
        return err
