"""System validation, master scheduling (multi-rate, ordering, loop breaking) and failures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.cosim.master import Master, SimulationError, simulate
from harness.cosim.recorder import Recorder
from harness.cosim.system import ConfigError, Connection, System
from harness.cosim.unit import Port, PythonUnit
from harness.world.profile_unit import ProfileError, ProfileUnit, read_profile_csv


class Clock(PythonUnit):
    """Outputs the time it was last updated at (no feedthrough)."""

    outputs = (Port("t", "s"),)
    feedthrough = False

    def update(self, t: float) -> None:
        self.y["t"] = t


class Sampler(PythonUnit):
    """Logs every input it is given and every step it takes; outputs its step count."""

    inputs = (Port("u", "s"),)
    outputs = (Port("count", ""),)
    feedthrough = False

    def __init__(self, name: str, step_size: float | None = None) -> None:
        super().__init__(name)
        self.step_size = step_size
        self.given: list[float] = []
        self.steps: list[tuple[float, float]] = []
        self.safe = self.terminated = 0

    def set_inputs(self, values) -> None:
        super().set_inputs(values)
        self.given.append(self.u["u"])

    def step(self, t: float, h: float) -> None:
        self.steps.append((t, h))
        self.y["count"] = len(self.steps)

    def safe_state(self) -> None:
        self.safe += 1

    def terminate(self) -> None:
        self.terminated += 1


class Affine(PythonUnit):
    """y = a * u + b, direct feedthrough."""

    def __init__(self, name: str, a: float, b: float = 0.0, unit: str = "") -> None:
        self.inputs = (Port("u", unit),)
        self.outputs = (Port("y", unit),)
        super().__init__(name)
        self.a, self.b = a, b

    def update(self, t: float) -> None:
        self.y["y"] = self.a * self.u["u"] + self.b


class Integrator(PythonUnit):
    """x' = u by explicit Euler over the communication step; outputs x (no feedthrough)."""

    inputs = (Port("u", ""),)
    outputs = (Port("x", ""),)
    feedthrough = False

    def __init__(self, name: str, fail_at: float | None = None, nan_at: float | None = None):
        super().__init__(name)
        self.fail_at, self.nan_at = fail_at, nan_at
        self.safe = self.terminated = 0

    def step(self, t: float, h: float) -> None:
        if self.fail_at is not None and t >= self.fail_at - 1e-12:
            raise RuntimeError("solver diverged")
        self.y["x"] += h * self.u["u"]
        if self.nan_at is not None and t + h >= self.nan_at - 1e-12:
            self.y["x"] = math.nan

    def safe_state(self) -> None:
        self.safe += 1

    def terminate(self) -> None:
        self.terminated += 1


def test_slow_unit_sees_inputs_held_and_steps_on_integer_grid():
    clock, slow = Clock("clock"), Sampler("slow", step_size=0.005)
    sysm = System([clock, slow], [("clock.t", "slow.u")], base_step=0.001)
    rec = simulate(sysm, 1.0)
    # 1000 base steps, the slow unit steps every 5 of them: 200 steps of exactly 5 ms
    assert len(slow.steps) == 200
    assert [t for t, _ in slow.steps] == [i * 5 * 0.001 for i in range(200)]
    assert all(h == 5 * 0.001 for _, h in slow.steps)
    # given new inputs only at its own step times, each the clock value at that time
    assert slow.given == [t for t, _ in slow.steps]
    # its output is read at its own points only (after its i-th step, at t = 5 i ms) and held
    count = rec["count"]
    assert len(count) == 1001
    np.testing.assert_array_equal(count[:1000], np.repeat(np.arange(200), 5))
    np.testing.assert_array_equal(rec["time"], np.arange(1001) * 0.001)


def test_multirate_time_has_no_drift_over_many_steps():
    clock = Clock("clock")
    sysm = System([clock, Sampler("s", 0.003)], [("clock.t", "s.u")], base_step=0.0001)
    rec = simulate(sysm, 3.0, recorder=Recorder(["t"], interval=0.003))
    n = np.arange(len(rec))
    # t_n = n * k * h exactly as computed from integers (an accumulated sum would drift)
    assert np.array_equal(rec["time"], n * 30 * 0.0001)
    assert np.array_equal(rec["t"], rec["time"])
    assert len(rec) == 1001


def test_order_from_feedthrough_and_gauss_seidel_outputs():
    # declared out of order: the feedthrough chain must still see same-instant values
    g2, g1, clock = Affine("g2", 3.0, unit="s"), Affine("g1", 2.0, 1.0, "s"), Clock("clock")
    sysm = System([g2, g1, clock], [("g1.y", "g2.u"), ("clock.t", "g1.u")])
    m = Master(sysm)
    # the clock's output is a state output: it does not order units, it is read first (phase 0)
    assert m.order == ["g1", "g2", "clock"] and m.early == ["clock"]
    assert m.delayed == []
    rec = m.run(0.01)
    t = rec["time"]
    np.testing.assert_allclose(rec["g2.y"], 3 * (2 * t + 1), rtol=0, atol=1e-15)


def _loop(order: list[str]) -> tuple[Master, Recorder]:
    units = {"A": Affine("A", 1.0, 1.0), "B": Affine("B", 0.5)}
    sysm = System([units[n] for n in order], [("A.y", "B.u"), ("B.y", "A.u")])
    m = Master(sysm, recorder=Recorder(["A.y", "B.y"]))
    return m, m.run(0.01)


def test_algebraic_loop_is_broken_at_first_declared_unit_deterministically():
    m1, r1 = _loop(["A", "B"])
    m2, r2 = _loop(["A", "B"])
    assert [str(c) for c in m1.delayed] == ["B.y -> A.u"]
    assert m1.order == ["A", "B"]
    np.testing.assert_array_equal(r1.data, r2.data)
    # A sees B one step late: A_n = B_{n-1} + 1, B_n = A_n / 2, B_{-1} = 0  =>  A_n = 2 - 2^-n
    n = np.arange(len(r1))
    np.testing.assert_allclose(r1["A.y"], 2 - 2.0**-n, rtol=1e-15)
    np.testing.assert_allclose(r1["B.y"], 1 - 2.0 ** -(n + 1), rtol=1e-15)
    # the other declaration order delays the other connection
    m3, r3 = _loop(["B", "A"])
    assert [str(c) for c in m3.delayed] == ["A.y -> B.u"]
    # B_n = A_{n-1} / 2, A_n = B_n + 1, A_{-1} = 1 (A's output after initialize with u=0)
    np.testing.assert_allclose(r3["B.y"], 1 - 2.0 ** -(n + 1), rtol=1e-15)


def test_explicit_delay_is_honoured_and_self_loop_is_broken():
    a = Affine("A", 0.5, 1.0)
    sysm = System([a], [("A.y", "A.u")])
    m = Master(sysm)
    assert [str(c) for c in m.delayed] == ["A.y -> A.u"]
    rec = m.run(0.005)
    np.testing.assert_allclose(rec["y"][-1], 2 - 2.0 ** -(len(rec)), rtol=1e-15)
    b, c = Affine("B", 1.0), Affine("C", 1.0)
    sysm = System([b, c], [Connection("B", "y", "C", "u", delayed=True), ("C.y", "B.u")])
    m = Master(sysm)
    assert m.order == ["C", "B"]
    assert [str(x) for x in m.delayed] == ["B.y -> C.u (delayed)"]


def test_explicit_delay_holds_when_the_source_is_evaluated_first():
    """No loop forces the order here: A comes first, yet B must see A's previous value."""
    clock = Integrator("A")  # x_n = n * h with u = 1
    b = Affine("B", 1.0)
    sysm = System([clock, b], [Connection("A", "x", "B", "u", delayed=True)])
    sysm.fix("A.u", 1.0)
    m = Master(sysm)
    assert m.order == ["A", "B"]
    rec = m.run(0.01)
    x, y = np.asarray(rec["x"]), np.asarray(rec["B.y"])
    np.testing.assert_allclose(y[1:], x[:-1], rtol=0, atol=1e-15)  # one step late
    assert y[0] == x[0]  # at t0: the source's output after initialization
    # without the delay B follows A at once
    plain = System([Integrator("A"), Affine("B", 1.0)], [("A.x", "B.u")])
    plain.fix("A.u", 1.0)
    rec2 = Master(plain).run(0.01)
    np.testing.assert_array_equal(np.asarray(rec2["B.y"]), np.asarray(rec2["x"]))


class Plant(PythonUnit):
    """State x (x' = u), outputs x (state output) and z = x + 2 u (feedthrough on u)."""

    inputs = (Port("u", ""),)
    outputs = (Port("x", ""), Port("z", ""))
    output_dependencies = {"z": frozenset({"u"})}

    def update(self, t: float) -> None:
        self.y["z"] = self.y["x"] + 2 * self.u["u"]

    def step(self, t: float, h: float) -> None:
        self.y["x"] += h * self.u["u"]


def test_port_level_dependencies_avoid_a_spurious_loop():
    # plant.x -> ctrl.e -> ctrl.u -> plant.u -> plant.z: a loop at unit level only
    plant, ctrl = Plant("plant"), Affine("ctrl", -1.0, 1.0)
    sysm = System([plant, ctrl], [("plant.x", "ctrl.u"), ("ctrl.y", "plant.u")])
    m = Master(sysm, recorder=Recorder(["x", "z", "y"]))
    assert m.delayed == [] and m.order == ["ctrl", "plant"] and m.early == ["plant"]
    rec = m.run(0.01)
    x, z, y = rec["x"], rec["z"], rec["y"]
    # same-instant consistency: y = 1 - x, z = x + 2 y; and Euler x_{n+1} = x_n + h (1 - x_n)
    np.testing.assert_allclose(y, 1 - x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(z, x + 2 * y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(x, 1 - (1 - 0.001) ** np.arange(len(rec)), rtol=0, atol=1e-14)


def _problems(sysm: System) -> str:
    with pytest.raises(ConfigError) as e:
        sysm.validate()
    return str(e.value)


def test_bad_configurations_give_clear_errors():
    clock, s, g = Clock("clock"), Sampler("sampler"), Affine("gain", 1.0)
    msg = _problems(System([clock, s], [("clokc.t", "sampler.u")]))
    assert "unknown unit 'clokc'" in msg and "did you mean 'clock'" in msg
    msg = _problems(System([clock, s], [("clock.tt", "sampler.u")]))
    assert "unit 'clock' has no output 'tt'" in msg and "'t'" in msg
    msg = _problems(System([clock, s], [("clock.t", "sampler.count")]))
    assert "has no input 'count'" in msg and "is an output of 'sampler'" in msg
    msg = _problems(System([clock, g], [("clock.t", "gain.u")]))
    assert "unit mismatch" in msg and "'s'" in msg and "gain.u" in msg
    msg = _problems(
        System([clock, s, Clock("c2")], [("clock.t", "sampler.u"), ("c2.t", "sampler.u")])
    )
    assert "input sampler.u is driven twice: by clock.t and by c2.t" in msg
    msg = _problems(System([clock, Sampler("slow", 0.0025)], base_step=0.001))
    assert "'slow': communication step 0.0025 s is not an integer multiple of the base step" in msg
    msg = _problems(System([clock], steps={"clocc": 0.01}))
    assert "unknown unit 'clocc'" in msg and "'clock'" in msg
    msg = _problems(System([clock, Clock("clock")]))
    assert "two units are named 'clock'" in msg
    # several problems are all reported at once
    msg = _problems(System([clock, s], [("x.t", "sampler.u"), ("clock.t", "sampler.v")]))
    assert "unknown unit 'x'" in msg and "no input 'v'" in msg
    with pytest.raises(ConfigError, match="is not a positive integer multiple"):
        Master(System([Clock("c")], base_step=0.001)).run(0.0105)
    with pytest.raises(ConfigError, match=r"recorder: unknown signal\(s\) 'nope'"):
        Master(System([Clock("c")]), recorder=Recorder(["nope"])).run(0.01)
    with pytest.raises(ConfigError, match="must be written 'unit.port'"):
        System([clock]).connect("clock", "sampler.u")


def test_units_are_spelling_insensitive_and_fixed_inputs_hold():
    class Torque(PythonUnit):
        outputs = (Port("T", "N·m"),)
        feedthrough = False

    class Sink(PythonUnit):
        inputs = (Port("T", "N.m"), Port("k", "", 7.0), Port("c", "", 0.0))
        outputs = (Port("s", "N.m"),)

        def update(self, t: float) -> None:
            self.y["s"] = self.u["T"] + self.u["k"] + self.u["c"]

    sysm = System([Torque("tq"), Sink("sink")], [("tq.T", "sink.T")])
    sysm.fix("sink.c", 2.0)
    rec = simulate(sysm, 0.002)
    np.testing.assert_array_equal(rec["s"], [9.0, 9.0, 9.0])  # start value of k + fixed c


def test_failing_unit_keeps_results_and_shuts_everything_down():
    clock, s = Clock("clock"), Sampler("sampler")
    integ = Integrator("integ", fail_at=0.05)
    one = ProfileUnit("one", [0.0], {"u": [1.0]})
    sysm = System([one, clock, integ, s], [("one.u", "integ.u"), ("clock.t", "sampler.u")])
    with pytest.raises(SimulationError) as e:
        simulate(sysm, 1.0)
    err = e.value
    assert err.unit == "integ" and err.time == pytest.approx(0.05)
    assert "unit 'integ' failed at t = 0.05 s (step): RuntimeError: solver diverged" in str(err)
    rec = err.recorder
    assert not rec.complete
    assert len(rec) == 51  # t = 0 .. 0.05 recorded before the failing step
    np.testing.assert_allclose(rec["x"], np.arange(51) * 0.001, atol=1e-12)
    assert (integ.safe, integ.terminated, s.safe, s.terminated) == (1, 1, 1, 1)


def test_nan_output_is_named_and_stops_the_run(tmp_path):
    one = ProfileUnit("one", [0.0], {"u": [1.0]})
    integ = Integrator("integ", nan_at=0.01)
    with pytest.raises(SimulationError) as e:
        simulate(System([one, integ], [("one.u", "integ.u")]), 1.0)
    err = e.value
    assert (err.unit, err.signal) == ("integ", "x")
    assert "output 'x' is nan at t = 0.01 s" in str(err)
    path = err.recorder.to_csv(tmp_path / "timeseries.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "time,u,x" and len(lines) == 1 + 10


def test_stop_condition_and_progress():
    calls = []
    clock = Clock("clock")
    m = Master(
        System([clock]),
        progress=lambda t, te: calls.append(t),
        progress_every=100,
        stop_condition=lambda t, sig: sig["clock.t"] >= 0.25,
    )
    rec = m.run(1.0)
    assert m.stopped_at == pytest.approx(0.25) and rec.complete
    assert rec["time"][-1] == pytest.approx(0.25)
    assert calls == pytest.approx([0.1, 0.2])


def test_duplicate_output_names_are_qualified(tmp_path):
    sysm = System([Clock("a"), Clock("b")])
    rec = simulate(sysm, 0.002, recorder=Recorder(interval=0.002))
    assert rec.names == ["t", "b.t"]
    assert rec.as_dict().keys() == {"time", "t", "b.t"}
    assert (tmp_path / "x.csv").exists() is False
    text = rec.to_csv(tmp_path / "x.csv").read_text().splitlines()
    assert text == ["time,t,b.t", "0,0,0", "0.002,0.002,0.002"]


def test_profile_interpolation_and_bad_csv(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("# demo\ntime,T_driver,Fx\n0,0,100\n1,2,100\n2,2,300\n")
    times, cols = read_profile_csv(p)
    assert times == [0, 1, 2] and cols["T_driver"] == [0, 2, 2]
    lin = ProfileUnit.from_csv(p)
    assert lin.outputs[0].unit == "N.m" and lin.outputs[1].unit == "N"
    assert lin.values_at(0.25) == pytest.approx([0.5, 100])
    assert lin.values_at(1.5) == pytest.approx([2, 200])
    assert lin.values_at(5.0) == pytest.approx([2, 300])
    hold = ProfileUnit.from_csv(p, interp="hold")
    assert hold.values_at(1.5) == pytest.approx([2, 100])
    cases = {
        "tim,T_driver\n0,1\n": "p.csv:1: column 1 must be 'time'",
        "time,T_driver\n0,1\n1,abc\n": "p.csv:3: column 2 (T_driver): 'abc' is not a number",
        "time,T_driver\n0,1\n1\n": "p.csv:3: 1 columns, the header has 2",
        "time,T_driver\n0,1\n0,2\n": "p.csv:3: column 1 (time): 0 does not increase",
        "time,T driver\n0,1\n": "p.csv:1: column 2 has an invalid signal name 'T driver'",
        "time,T_driver\n0,nan\n": "p.csv:2: column 2 (T_driver): value 'nan' is not finite",
        "time,T_driver\n": "no data rows",
    }
    for text, msg in cases.items():
        p.write_text(text)
        with pytest.raises(ProfileError) as e:
            read_profile_csv(p)
        assert msg in str(e.value), (text, str(e.value))
