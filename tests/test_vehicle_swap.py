"""Swapping in a third-party vehicle FMU: only its own port map is needed.

The stand-in third-party vehicle (tests/third_party_vehicle/) is a different model — linear
tyres, no friction limit, no resistances, semi-implicit Euler — whose variables carry none of
scmil's canonical names. The closed loop must run through its port map alone and still keep
the lane; every wrong way of plugging it in must be refused before a step runs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from verdicts import GATE, functional_ok

from fmus.build import build_fmu, ensure_built
from fmus.spec import FmuSpec
from harness.commands.run import main
from harness.scenario import load_scenario

HERE = Path(__file__).with_name("third_party_vehicle")
PORTMAP = HERE / "portmap.toml"


@pytest.fixture(scope="module")
def tp_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = FmuSpec("TpVehicle", HERE / "variables.toml", [HERE / "model.c"])
    return build_fmu(spec, tmp_path_factory.mktemp("tp"))


def _run(tmp: Path, *extra: str, scenario: str = "lane_keep_curve") -> tuple[int, Path]:
    out = tmp / "out"
    rc = main([scenario, "--out", str(out), "--no-progress", "--no-figure", *GATE, *extra])
    return rc, out / Path(scenario).stem


def test_swapped_vehicle_keeps_the_lane(tp_fmu: Path, tmp_path: Path,
                                        built_fmus: dict[str, Path]) -> None:
    rc, res = _run(tmp_path, "--fmu", f"Vehicle={tp_fmu}", "--portmap", f"Vehicle={PORTMAP}")
    assert rc == 0
    metrics = json.loads((res / "metrics.json").read_text())
    assert functional_ok(metrics) and [v["id"] for v in metrics["verdicts"]] == [
        "LK-EY", "LK-MPC-FEASIBLE", "LK-MPC-SOLVE-TIME"]
    run = json.loads((res / "run.json").read_text())
    assert run["fmus"]["Vehicle"]["path"] == str(tp_fmu)
    # the loop really ran on the other plant: same road, visibly different response
    ts = np.genfromtxt(res / "timeseries.csv", delimiter=",", names=True)
    rc0, res0 = _run(tmp_path / "own")
    ts0 = np.genfromtxt(res0 / "timeseries.csv", delimiter=",", names=True)
    assert rc0 == 0
    assert np.max(np.abs(ts["e_y"] - ts0["e_y"])) > 1e-3
    # canonical columns come from the port map (the FMU calls them pos_y, speed, ...)
    assert np.allclose(ts["vx"][:5], load_scenario("lane_keep_curve").ego.speed, atol=0.05)


def test_swapped_vehicle_without_its_port_map_is_refused(tp_fmu: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    rc, res = _run(tmp_path, "--fmu", f"Vehicle={tp_fmu}")
    err = capsys.readouterr().err
    assert rc == 2 and not res.exists()
    assert "harness/scenario/portmaps/Vehicle.toml" in err and "TpVehicle.fmu" in err
    assert "[inputs] delta: FMU variable 'delta' not found" in err


def test_mistyped_variable_in_a_port_map_is_named(tp_fmu: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "map.toml"
    bad.write_text(PORTMAP.read_text().replace('"lat_acc"', '"lat_accel"'))
    rc, _ = _run(tmp_path, "--fmu", f"Vehicle={tp_fmu}", "--portmap", f"Vehicle={bad}")
    err = capsys.readouterr().err
    assert rc == 2
    assert str(bad) in err and "'lat_accel' not found" in err and "lat_acc" in err


def test_plant_overrides_go_through_the_aliases(tp_fmu: Path, tmp_path: Path) -> None:
    from harness.scenario.runner import build_system

    sc_file = tmp_path / "heavy.toml"
    src = (Path(load_scenario("lane_keep_curve").path)).read_text()
    sc_file.write_text(src + "\n[plant.Vehicle]\nm = { scale = 1.1 }\n")
    sc = load_scenario(sc_file)
    own = ensure_built(["Steering", "SharedController"])
    built = build_system(sc, {**own, "Vehicle": tp_fmu}, {"Vehicle": PORTMAP})
    assert built.parameters["Vehicle"]["m"] == pytest.approx(1.1 * 1650.0)  # mass start value


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--fmu", "Vehicle"], "expected MODEL=PATH"),
        (["--fmu", "Car=x.fmu"], "unknown model 'Car'"),
        (["--portmap", "Vehicle=/nonexistent/map.toml"], "/nonexistent/map.toml: port map not "
                                                          "found"),
    ],
)
def test_bad_swap_options(tmp_path: Path, capsys: pytest.CaptureFixture, args: list[str],
                          message: str) -> None:
    from harness.commands import cli

    rc = cli.main(["run", "lane_keep_curve", "--out", str(tmp_path), *args])
    assert rc == 2 and message in capsys.readouterr().err

