"""The shared FMI 2.0 layer (fmus/src/scmil_fmi2.c), exercised through both plant FMUs."""

from __future__ import annotations

import fmpy
import pytest
from fmpy.validation import validate_fmu


@pytest.mark.parametrize("name", ["Vehicle", "Steering"])
def test_validate_fmu_reports_no_problems(plant_fmus, name):
    assert validate_fmu(str(plant_fmus[name])) == []


def test_simulate_fmu_runs_vehicle(plant_fmus):
    res = fmpy.simulate_fmu(
        str(plant_fmus["Vehicle"]), stop_time=1.0, output_interval=0.1, start_values={"vx0": 15.0}
    )
    assert res["time"][-1] == pytest.approx(1.0)
    # straight line, no steering: the car rolls forward slowing only by drag and rolling resistance
    assert res["x"][-1] == pytest.approx(15.0 * 1.0, rel=0.02)
    assert abs(res["y"][-1]) < 1e-12
