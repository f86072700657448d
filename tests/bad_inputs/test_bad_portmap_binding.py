"""Port maps whose bindings cannot all hold, through the real ``scmil run`` (and ``simulate``,
``check-fmu``): exit 2, no traceback, one ``scmil: error:`` naming the map and every binding
involved, before the first step.

- one FMU variable bound to two canonical signals (``x`` and ``y``, two inputs, an
  ``[initial]`` quantity and a ``[parameters]`` alias): it can take one value only;
- an ``[initial]`` section in the map of a model that has no initial pose or speed (Steering,
  SharedController): it would be ignored, so it is refused.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bad_inputs.common import SCENARIO
from harness.scenario.bundled import PORTMAP_DIR

VEHICLE = (PORTMAP_DIR / "Vehicle.toml").read_text()
STEERING = (PORTMAP_DIR / "Steering.toml").read_text()
CONTROLLER = (PORTMAP_DIR / "SharedController.toml").read_text()
INITIAL = """
[initial]
x = { variable = "x0", unit = "m" }
y = { variable = "y0", unit = "m" }
psi = { variable = "psi0", unit = "rad" }
speed = { variable = "vx0", unit = "m/s" }
"""


def _sub(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


# (id, model, map text, what the message names besides the map)
CASES = [
    ("outputs-x-and-y-one-variable", "Vehicle",
     _sub(VEHICLE, 'y = { variable = "y", unit = "m" }', 'y = { variable = "x", unit = "m" }'),
     ("[outputs] y", "'x' is already bound to 'x'")),
    ("inputs-two-signals-one-variable", "Vehicle",
     _sub(VEHICLE, 'Fx = { variable = "Fx", unit = "N", safe = 0.0 }',
          'Fx = { variable = "delta", unit = "rad" }'),
     ("[inputs] Fx", "'delta' is already bound to 'delta'")),
    ("initial-x-and-y-one-variable", "Vehicle",
     VEHICLE + _sub(INITIAL, 'y = { variable = "y0"', 'y = { variable = "x0"'),
     ("[initial]", "y is bound to FMU variable 'x0'", "[initial] x also sets")),
    ("initial-psi-and-speed-one-variable", "Vehicle",
     VEHICLE + _sub(INITIAL, 'speed = { variable = "vx0", unit = "m/s" }',
                    'speed = { variable = "psi0", unit = "rad", fmu_unit = "rad" }'),
     ("speed is bound to FMU variable 'psi0'", "[initial] psi also sets")),
    ("initial-and-parameters-alias-one-variable", "Vehicle",
     VEHICLE + '\n[parameters]\nmass = "m"\n' + _sub(
         INITIAL, 'speed = { variable = "vx0", unit = "m/s" }',
         'speed = { variable = "m", unit = "m/s", fmu_unit = "kg", scale = 0.5 }'),
     ("speed is bound to FMU variable 'm'", "[parameters] mass also sets")),
    ("steering-map-with-initial-pose", "Steering",
     STEERING + '\n[initial]\npose = "own"\nspeed = "preroll"\n',
     ("[initial]", "binds none of the vehicle pose outputs x, y, psi", "remove the section")),
    ("steering-map-with-initial-parameters", "Steering",
     STEERING + '\n[initial]\nx = { variable = "theta0", unit = "rad" }\n',
     ("[initial]", "not a vehicle's map")),
    ("controller-map-with-initial", "SharedController",
     CONTROLLER + '\n[initial]\nspeed = { variable = "vx", unit = "m/s" }\n',
     ("[initial]", "binds none of the vehicle pose outputs")),
]


@pytest.mark.parametrize(("model", "text", "names"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_binding_that_cannot_hold(built_fmus, scmil, tmp_path: Path, model: str, text: str,
                                  names: tuple[str, ...]) -> None:
    pm = tmp_path / "map.toml"
    pm.write_text(text)
    sc = tmp_path / "sc.toml"
    sc.write_text(SCENARIO)
    out = tmp_path / "out"
    scmil.error("run", sc, "--portmap", f"{model}={pm}", "--out", out, "--no-progress",
                names=(str(pm), *names))
    assert not (out / "sc" / "timeseries.csv").exists()


def test_initial_in_a_steering_map_for_simulate(plant_fmus, scmil, tmp_path: Path) -> None:
    """``scmil simulate --portmap steering=...`` reads the map before any step too."""
    pm = tmp_path / "map.toml"
    pm.write_text(STEERING + '\n[initial]\npose = "own"\nspeed = "preroll"\n')
    prof = tmp_path / "p.csv"
    prof.write_text("time,T_driver\n0,0\n1,0.5\n")
    scmil.error("simulate", prof, "--portmap", f"steering={pm}", "--out", tmp_path / "o", "-q",
                names=(str(pm), "[initial]", "not a vehicle's map"))


def test_check_fmu_names_both_initial_bindings(built_fmus, scmil, tmp_path: Path) -> None:
    pm = tmp_path / "map.toml"
    pm.write_text(VEHICLE + _sub(INITIAL, 'y = { variable = "y0"', 'y = { variable = "x0"'))
    rc, out, err = scmil("check-fmu", built_fmus["Vehicle"], "--portmap", pm, "--html",
                         tmp_path / "check.html")
    assert rc == 1 and "Traceback" not in out + err, err  # a finding of the check: FAIL
    line = next(ln for ln in out.splitlines() if ln.startswith("FAIL  initial state"))
    assert "y is bound to FMU variable 'x0'" in line and "[initial] x also sets" in line
