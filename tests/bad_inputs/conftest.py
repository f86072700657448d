"""The ``scmil`` fixture of the bad-input suites (see :mod:`bad_inputs.common`)."""

from __future__ import annotations

import pytest

from bad_inputs.common import Scmil


@pytest.fixture()
def scmil(capsys: pytest.CaptureFixture[str]) -> Scmil:
    return Scmil(capsys)
