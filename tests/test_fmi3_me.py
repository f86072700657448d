"""FMI 3.0 and Model Exchange: the project's FMUs in every variant, the units that drive them.

Test FMUs are built here from sources (never committed): the project's Vehicle / Steering as
FMI 3.0 co-simulation and the Vehicle as FMI 2.0 / 3.0 Model Exchange; the third-party
stand-in car (tests/third_party_vehicle/, non-canonical names, its own port map) as FMI 3.0
co-simulation and FMI 2.0 / 3.0 Model Exchange; a bouncing ball with a time event
(tests/me_models/bouncing_ball/) as FMI 2.0 / 3.0 Model Exchange. Every build runs
fmpy.validation.validate_fmu (the build fails on any problem); one test asserts it again.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu
from verdicts import GATE, functional_ok

from fmus.build import FMI2_ME, FMI3_CS, FMI3_ME, build_fmu
from fmus.build import main as build_main
from fmus.spec import FmuSpec
from harness.cosim.system import ConfigError
from harness.fmi.factory import open_fmu
from harness.fmi.fmu3_unit import Fmu3Unit
from harness.fmi.fmu_unit import FmuArchiveError, FmuError, FmuUnit
from harness.fmi.me_unit import MeUnit
from harness.fmi.portmap import PortMapError

REPO = Path(__file__).resolve().parents[1]
TP = REPO / "tests" / "third_party_vehicle"
BALL = REPO / "tests" / "me_models" / "bouncing_ball"
TP_MAP = TP / "portmap.toml"
H = 0.001


@pytest.fixture(scope="session")
def variants(tmp_path_factory: pytest.TempPathFactory, plant_fmus) -> dict[str, Path]:
    from fmus.build import plant_specs

    out = tmp_path_factory.mktemp("variants")
    own = {s.name: s for s in plant_specs()}
    tp = FmuSpec("TpVehicle", TP / "variables.toml", [TP / "model.c"])
    ball = FmuSpec("BouncingBall", BALL / "variables.toml", [BALL / "model.c"])
    built = {"Vehicle": Path(plant_fmus["Vehicle"]), "Steering": Path(plant_fmus["Steering"])}
    for key, spec, variant in [
        ("Vehicle3", own["Vehicle"], FMI3_CS), ("Steering3", own["Steering"], FMI3_CS),
        ("VehicleME2", own["Vehicle"], FMI2_ME), ("VehicleME3", own["Vehicle"], FMI3_ME),
        ("Tp3", tp, FMI3_CS), ("TpME2", tp, FMI2_ME), ("TpME3", tp, FMI3_ME),
        ("BallME2", ball, FMI2_ME), ("BallME3", ball, FMI3_ME),
    ]:
        built[key] = build_fmu(spec, out / variant.subdir, variant)
    return built


def test_every_variant_passes_fmpy_validation(variants: dict[str, Path]) -> None:
    for key, path in variants.items():
        assert validate_fmu(str(path)) == [], key


def test_factory_picks_the_unit_from_the_model_description(variants: dict[str, Path],
                                                           tmp_path: Path) -> None:
    kinds = {"Vehicle": FmuUnit, "Vehicle3": Fmu3Unit, "VehicleME2": MeUnit, "VehicleME3": MeUnit,
             "Tp3": Fmu3Unit, "BallME3": MeUnit}
    for key, cls in kinds.items():
        pm = TP_MAP if key.startswith("Tp") else None
        assert type(open_fmu(variants[key], portmap=pm)) is cls, key
    with pytest.raises(FmuArchiveError, match="no CoSimulation interface"):
        open_fmu(variants["VehicleME2"], interface="cs")
    with pytest.raises(FmuArchiveError, match="FMI 3.0 co-simulation FMU, which FmuUnit"):
        FmuUnit(variants["Vehicle3"])
    with pytest.raises(ConfigError, match="solver must be one of"):
        open_fmu(variants["VehicleME2"], solver="dopri")
    assert not Fmu3Unit(variants["Vehicle3"]).kernel_capable()  # the kernel makes FMI 2.0 calls
    # units come from the FMI 3.0 UnitDefinitions: a map declaring another unit is refused
    bad = tmp_path / "deg.toml"
    bad.write_text(TP_MAP.read_text().replace('variable = "steer_angle", unit = "rad"',
                                              'variable = "steer_angle", unit = "deg"'))
    with pytest.raises(PortMapError, match="declares 'rad'"):
        open_fmu(variants["Tp3"], portmap=bad)


def _drive(unit, n: int = 2000, inputs=None) -> np.ndarray:
    """Open-loop run of a vehicle unit: a steering sine and a traction step, 1 ms steps."""
    inputs = inputs or (lambda t: [0.03 * math.sin(2.0 * t), 800.0 if t >= 0.5 else 0.0])
    unit.initialize(0.0)
    try:
        rows = []
        for k in range(n):
            t = k * H
            unit.set_inputs(inputs(t))
            rows.append(list(unit.get_outputs()))
            unit.step(t, H)
        rows.append(list(unit.get_outputs()))
    finally:
        unit.terminate()
    return np.array(rows)


def test_fmi3_cs_is_the_fmi2_model_bit_for_bit(variants: dict[str, Path]) -> None:
    params = {"vx0": 20.0}
    a = _drive(open_fmu(variants["Vehicle"], parameters=params))
    b = _drive(open_fmu(variants["Vehicle3"], parameters=params))
    assert np.array_equal(a, b) and np.ptp(a[:, 1]) > 0.1  # y moved: a real manoeuvre


def test_me_rk4_at_the_models_step_is_the_cs_fmu_bit_for_bit(variants: dict[str, Path]) -> None:
    # The CS Vehicle integrates itself with RK4 at h_int = 0.5 ms; the ME unit's RK4 with the same
    # sub-step on the same right-hand side must make exactly the same floating-point operations.
    params = {"vx0": 20.0}
    cs = _drive(open_fmu(variants["Vehicle"], parameters=params))
    for key in ("VehicleME2", "VehicleME3"):
        me = _drive(open_fmu(variants[key], parameters=params, solver="rk4",
                             internal_step=0.0005))
        assert np.array_equal(me, cs), key


def _map_with(tmp_path: Path, extra: str) -> Path:
    from harness.scenario.bundled import PORTMAP_DIR

    text = (PORTMAP_DIR / "Vehicle.toml").read_text(encoding="utf-8")
    assert 'model = "Vehicle"\n' in text
    p = tmp_path / "vehicle_map.toml"
    p.write_text(text.replace('model = "Vehicle"\n', f'model = "Vehicle"\n{extra}\n', 1),
                 encoding="utf-8")
    return p


def test_the_port_map_chooses_interface_and_solver(variants: dict[str, Path],
                                                   tmp_path: Path) -> None:
    """``[fmu] solver / internal_step`` in the map reach the integrator (RK4 at the model's
    0.5 ms is the CS build bit for bit, CVode is not); arguments win over the map; an interface
    the FMU lacks is refused naming the map; bad values name the key."""
    params = {"vx0": 20.0}
    cs = _drive(open_fmu(variants["Vehicle"], parameters=params))
    rk4 = _map_with(tmp_path, 'solver = "rk4"\ninternal_step = 0.0005')
    unit = open_fmu(variants["VehicleME2"], portmap=rk4, parameters=params)
    assert (unit.solver, unit.internal_step) == ("rk4", 0.0005)
    assert np.array_equal(_drive(unit), cs)
    euler = _drive(open_fmu(variants["VehicleME2"], portmap=rk4, parameters=params,
                            solver="euler"))
    assert not np.array_equal(euler, cs)
    assert np.max(np.abs(euler[:, 1] - cs[:, 1])) < 1e-3  # the same car, another integrator
    cs_only = _map_with(tmp_path, 'interface = "cs"')
    with pytest.raises(FmuArchiveError, match="from the port map .*vehicle_map.toml"):
        open_fmu(variants["VehicleME2"], portmap=cs_only)
    for bad, what in (('solver = "dopri"', "solver must be one of"),
                      ("tolerance = 2.0", "tolerance must be a number in"),
                      ("internal_step = -1.0", "internal_step must be a number in"),
                      ('colour = "red"', "unknown: colour")):
        with pytest.raises(PortMapError, match=what):
            open_fmu(variants["VehicleME2"], portmap=_map_with(tmp_path, bad))


def test_me_cvode_against_an_independent_reference(variants: dict[str, Path]) -> None:
    # harness.validation.reference_models: the documented vehicle equations in Python, DOP853
    # at rtol 1e-11. CVode at rtol 1e-9 restarts only where the inputs switch (3 times); the
    # global error of its local error control over 2 s stays far below 1e-6 of each swing.
    from harness.validation.reference_models import VEHICLE_STATES, vehicle_reference

    schedule = [(0.0, {"delta": 0.0, "Fx": 0.0}), (0.3, {"delta": 0.04, "Fx": 0.0}),
                (1.0, {"delta": -0.02, "Fx": 1500.0}), (1.6, {"delta": 0.0, "Fx": -2000.0})]

    def inputs(t: float) -> list[float]:
        u = [s for s in schedule if s[0] <= t + 1e-12][-1][1]
        return [u["delta"], u["Fx"]]

    t = np.arange(2001) * H
    ref = vehicle_reference(t, schedule, {"vx": 20.0})
    for key in ("VehicleME2", "VehicleME3"):
        unit = open_fmu(variants[key], parameters={"vx0": 20.0}, tolerance=1e-9)
        names = [p.name for p in unit.outputs]
        out = _drive(unit, 2000, inputs)
        assert unit.restarts <= 5  # initial + the three switches (+1 slack): no needless ones
        for s in VEHICLE_STATES:
            swing = np.ptp(ref[s]) or 1.0
            err = np.max(np.abs(out[:, names.index(s)] - ref[s]))
            assert err <= 1e-6 * swing, (key, s, err, swing)


def _ball_reference(h0=1.0, g=9.81, e=0.8, t_kick=0.3005, dv=1.5, t_end=3.0):
    """Bounce times of the ball (parabolas between events) and its height at t_end."""
    t, h, v, kicked, bounces = 0.0, h0, 0.0, False, []
    while True:
        s = (v + math.sqrt(v * v + 2 * g * h)) / g  # time to the ground from (h, v)
        if not kicked and t + s > t_kick:
            dt = t_kick - t
            h, v, t, kicked = h + v * dt - 0.5 * g * dt * dt, v - g * dt + dv, t_kick, True
            continue
        if t + s > t_end:
            dt = t_end - t
            return bounces, h + v * dt - 0.5 * g * dt * dt
        t += s
        v, h = -e * (v - g * s), 0.0
        bounces.append(t)


@pytest.mark.parametrize("key", ["BallME2", "BallME3"])
@pytest.mark.parametrize(("solver", "kw", "tol"), [
    # CVode locates the root of an interpolant of a solution accurate to ~tolerance
    ("cvode", {"tolerance": 1e-9}, 1e-7),
    # RK4 is exact on parabolas; bisection to 1e-10 s, each bounce's error feeds the next
    ("rk4", {}, 1e-8),
])
def test_time_and_state_events_at_their_analytic_times(variants, key, solver, kw, tol) -> None:
    bounces, h_end = _ball_reference()
    unit = open_fmu(variants[key], step_size=H, solver=solver, **kw)
    unit.initialize(0.0)
    names = [p.name for p in unit.outputs]
    counts = []
    for k in range(3000):
        unit.step(k * H, H)
        counts.append(unit.get_outputs()[names.index("bounces")])
    log = unit.event_log
    y = unit.get_outputs()
    unit.terminate()
    assert log[0] == (0.0, "initial")
    assert [t for t, kind in log if kind == "time"] == [0.3005]  # inside a 1 ms step, exactly
    state = np.array([t for t, kind in log if kind == "state"])
    assert len(state) == len(bounces) == 9
    assert np.max(np.abs(state - bounces)) < tol
    assert abs(y[names.index("h")] - h_end) < 1e3 * tol
    # the discrete output counts the bounces at the first communication point after each
    assert [int(c) for c in counts][int(math.ceil(bounces[0] / H)) - 1] == 1
    assert unit.events == {"time": 1, "state": 9, "step": 0}


@pytest.mark.parametrize("key", ["BallME2", "BallME3"])
def test_events_agree_with_fmpys_own_model_exchange_simulation(variants, key) -> None:
    # a second importer: fmpy.simulate_fmu integrates the same FMU with its CVode loop
    import fmpy

    res = fmpy.simulate_fmu(str(variants[key]), stop_time=3.0, output_interval=H,
                            relative_tolerance=1e-9, record_events=True, output=["bounces"])
    fmpy_bounces = res["time"][np.nonzero(np.diff(res["bounces"]))[0] + 1]
    unit = open_fmu(variants[key], step_size=H, tolerance=1e-9)
    unit.initialize(0.0)
    for k in range(3000):
        unit.step(k * H, H)
    ours = [t for t, kind in unit.event_log if kind == "state"]
    unit.terminate()
    assert len(ours) == len(fmpy_bounces) == 9
    assert np.max(np.abs(np.array(ours) - fmpy_bounces)) < 1e-6  # both CVode at rtol 1e-9


def test_me_errors_name_the_fmu_the_call_and_the_time(variants: dict[str, Path]) -> None:
    for key, call in (("VehicleME2", "fmi2SetReal"), ("VehicleME3", "fmi3SetFloat64")):
        unit = open_fmu(variants[key], parameters={"vx0": 20.0})
        unit.initialize(0.0)
        try:
            unit.set_inputs([0.0, 0.0])
            unit.step(0.0, H)
            with pytest.raises(FmuError) as e:
                unit.set_inputs([1.5, 0.0])  # delta beyond its range [-0.7, 0.7]
            msg = str(e.value)
            assert call in msg and "delta = 1.5 refused" in msg and "t = 0 s" in msg
        finally:
            unit.terminate()
    unit = open_fmu(variants["Vehicle3"])
    unit.initialize(0.0)
    try:
        with pytest.raises(FmuError, match=r"fmi3SetFloat64 returned fmi3Error.*delta = 2 refused"):
            unit.set_inputs([2.0, 0.0])
    finally:
        unit.terminate()


def _run(out: Path, scenarios: list[str], *extra: str) -> int:
    from harness.commands.run import main

    return main([*scenarios, "--out", str(out), "--no-progress", "--no-figure", *GATE, *extra])


SCENARIOS = ["overtake_high_risk", "overtake_low_risk", "overtake_return", "lane_keep_curve"]


@pytest.mark.parametrize("key", ["Tp3", "TpME2", "TpME3"])
def test_each_foreign_car_variant_passes_every_requirement(variants, key, tmp_path,
                                                          built_fmus) -> None:
    rc = _run(tmp_path, SCENARIOS, "--fmu", f"Vehicle={variants[key]}",
              "--portmap", f"Vehicle={TP_MAP}")
    assert rc == 0
    for stem in SCENARIOS:
        doc = json.loads((tmp_path / stem / "metrics.json").read_text())
        # every requirement met, or failing only where the deviation register accepts it
        assert functional_ok(doc) and doc["verdicts"], (key, stem)
        run = json.loads((tmp_path / stem / "run.json").read_text())
        assert run["fmus"]["Vehicle"]["path"] == str(variants[key])


@pytest.mark.parametrize("isolate", [False, True])
def test_scmil_run_imports_a_vehicle_as_its_port_map_says(variants, tmp_path, built_fmus,
                                                          isolate: bool) -> None:
    """End to end: the map's [fmu] solver reaches the run, in process and in a worker, and
    run.json records how each FMU was imported."""
    pm = _map_with(tmp_path, 'solver = "rk4"\ninternal_step = 0.0005')
    rc = _run(tmp_path / "out", ["lane_keep_curve"], "--fmu", f"Vehicle={variants['VehicleME2']}",
              "--portmap", f"Vehicle={pm}", "--isolate" if isolate else "--no-isolate")
    assert rc == 0
    fmus = json.loads((tmp_path / "out" / "lane_keep_curve" / "run.json").read_text())["fmus"]
    assert fmus["Vehicle"]["isolated"] is isolate
    assert (fmus["Vehicle"]["interface"], fmus["Vehicle"]["solver"],
            fmus["Vehicle"]["internal_step"]) == ("me", "rk4", 0.0005)
    assert fmus["Steering"]["interface"] == "cs"


def test_s1_with_fmi3_fmus_gives_the_fmi2_series(variants, tmp_path, built_fmus) -> None:
    # all three FMUs as FMI 3.0 (the controller also has Int32 outputs): the same C core and
    # model code behind another API, so the series must be the same to the last bit
    from fmus.build import ensure_built

    controller3 = ensure_built(["SharedController"], variant=FMI3_CS)["SharedController"]
    assert _run(tmp_path / "fmi2", ["overtake_high_risk"]) == 0
    assert _run(tmp_path / "fmi3", ["overtake_high_risk"], "--fmu",
                f"Vehicle={variants['Vehicle3']}", "--fmu", f"Steering={variants['Steering3']}",
                "--fmu", f"SharedController={controller3}") == 0
    a, b = (np.genfromtxt(tmp_path / v / "overtake_high_risk" / "timeseries.csv",
                          delimiter=",", names=True) for v in ("fmi2", "fmi3"))
    assert a.dtype.names == b.dtype.names and len(a) == len(b) > 1000
    timing = {"solve_time", "solve_cpu_time", "step_time"}  # wall-clock columns of the MPC
    for name in a.dtype.names:
        if name not in timing:
            assert np.array_equal(a[name], b[name]), name


def test_scmil_build_variants(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert build_main(["--out", str(tmp_path), "--only", "Steering", "--fmi", "3"]) == 0
    fmu = tmp_path / "fmi3" / "Steering.fmu"
    assert fmu.is_file() and validate_fmu(str(fmu)) == []
    assert not (tmp_path / "Steering.fmu").exists()  # the FMI 2.0 FMU the loop uses untouched
    assert build_main(["--out", str(tmp_path), "--only", "Steering", "--me"]) == 1
    assert "no continuous states" in capsys.readouterr().err


@pytest.mark.parametrize(("flags", "what"), [
    ((False, False, True, 0.0105), "returned early at t = 0.0105 s"),
    ((False, True, False, 0.011), "asked to terminate the simulation at t = 0.011 s"),
    ((True, False, False, 0.011), "asked for event handling"),
])
def test_fmi3_do_step_flags_are_refused_with_a_clear_message(variants, flags, what) -> None:
    # The project's FMI 3.0 FMUs never set these flags; a stand-in fmi3DoStep does, so the unit's
    # handling of a foreign FMU that would is checked (earlyReturnAllowed was false).
    import harness.fmi as fmi

    unit = fmi.open_fmu(variants["Steering3"], step_size=H)
    unit.initialize(0.0)
    for k in range(10):
        unit.step(k * H, H)
    real = unit._doStep3

    def do_step(comp, t, h, no_set, *refs):
        st = real(comp, t, h, no_set, *refs)
        for ref, value in zip(unit._flags, flags, strict=True):
            ref.value = value
        return st

    unit._doStep3 = do_step
    try:
        with pytest.raises(FmuError) as e:
            unit.step(0.01, H)
        assert what in str(e.value) and "fmi3DoStep from t = 0.01 s" in str(e.value)
    finally:
        unit.terminate()


@pytest.mark.parametrize(("solver", "kw"), [("rk4", {"internal_step": 0.0005}), ("cvode", {})])
def test_step_events_after_completed_integrator_steps(variants, solver, kw) -> None:
    # The project's FMUs never need CompletedIntegratorStep; a stand-in for it (called by the C
    # step through the same pointer) asks for a step event at its 7th call: the unit must call
    # it after every fixed sub-step / every CVode return and then run an event iteration there.
    import ctypes

    unit = open_fmu(variants["VehicleME2"], parameters={"vx0": 20.0}, solver=solver, **kw)
    unit.initialize(0.0)
    calls: list[int] = []
    proto = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_int,
                             ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int))

    @proto
    def completed(comp, no_set, enter, terminate):  # noqa: ANN001 - ctypes callback
        calls.append(1)
        enter[0], terminate[0] = int(len(calls) == 7), 0
        return 0

    unit._me.completed = ctypes.cast(completed, ctypes.c_void_p).value
    try:
        for k in range(10):
            unit.set_inputs([0.01, 0.0])
            unit.step(k * H, H)
        sub = 2 if solver == "rk4" else 1  # per 1 ms step: two 0.5 ms sub-steps / one return
        assert len(calls) == 10 * sub
        assert unit.events["step"] == 1
        t_event = [t for t, kind in unit.event_log if kind == "step"]
        assert t_event == [pytest.approx(7 * H / sub, abs=1e-12)]
    finally:
        unit.terminate()


def test_fast_path_drives_the_me_car_bit_identically(variants, built_fmus) -> None:
    # The ME unit's C step has fmi2-shaped entry points, so the master's kernel drives it; the
    # Python path (fast_path=False) makes the same calls and must give the same numbers.
    from harness.cosim.master import Master
    from harness.cosim.recorder import Recorder
    from harness.scenario import load_scenario
    from harness.scenario.runner import Placement, build_system

    sc = load_scenario("lane_keep_curve")
    fmus = {**built_fmus, "Vehicle": variants["TpME3"]}
    runs = []
    for fast in (True, False):  # in this process (a foreign FMU would run in a worker)
        built = build_system(sc, fmus, {"Vehicle": TP_MAP}, placement=Placement(isolate=False))
        master = Master(built.system, recorder=Recorder(interval=sc.record_step),
                        fast_path=fast)
        rec = master.run(5.0)
        runs.append((master.fast_steps, rec.as_dict()))
    (fast_steps, a), (slow_steps, b) = runs
    assert fast_steps > 1000 and slow_steps == 0
    for name in a:
        if name not in ("solve_time", "solve_cpu_time", "step_time"):
            assert np.array_equal(a[name], b[name]), name
