"""Bad scenario files through the real ``scmil run``: exit 2, no traceback, file and key named.

Every case fails before any FMU is built or any step runs (the loader refuses it), except the
few marked ``built`` whose problem shows only against the FMUs (an alias of a parameter the
runner sets).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bad_inputs.common import LATIN1
from harness.scenario.loader import load_scenario

GOOD = """\
[scenario]
duration = 0.2
requirements = []

[road]
lanes = 2
[[road.segment]]
length = 500.0

[ego]
speed = 20.0
"""


def _with(section_text: str, replace: dict[str, str] | None = None) -> str:
    text = GOOD
    for a, b in (replace or {}).items():
        assert a in text
        text = text.replace(a, b)
    return text + section_text


# (id, file text, what the message must name besides the file)
CASES = [
    ("toml-syntax", GOOD + "bad = = 1\n", (":12", "not valid TOML")),
    ("empty", "", ("scenario", "missing (required)")),
    ("top-level-typo", GOOD + "[trafic]\n", ("trafic", "did you mean 'traffic'")),
    ("duration-string", _with("", {"duration = 0.2": 'duration = "10"'}),
     ("scenario.duration", "expected a number")),
    ("duration-nan", _with("", {"duration = 0.2": "duration = nan"}),
     ("scenario.duration", "finite")),
    ("duration-inf", _with("", {"duration = 0.2": "duration = inf"}),
     ("scenario.duration", "finite")),
    ("duration-zero", _with("", {"duration = 0.2": "duration = 0"}),
     ("scenario.duration", "out of range")),
    ("duration-1e12", _with("", {"duration = 0.2": "duration = 1e12"}),
     ("scenario.duration", "<= 3600")),
    ("duration-not-multiple", _with("", {"duration = 0.2": "duration = 1.0005"}),
     ("scenario.duration", "integer multiple of the base step")),
    ("base-step-zero", _with("", {"duration = 0.2": "duration = 0.2\nbase_step = 0"}),
     ("scenario.base_step", "out of range")),
    ("record-step-huge-run", _with("", {"duration = 0.2": "duration = 3600\nbase_step = 1e-5\n"
                                        "record_step = 1e-5"}),
     ("scenario.record_step", "3.6e+08 rows", "limit")),
    ("record-step-not-multiple", _with("", {"duration = 0.2": "duration = 0.2\n"
                                            "record_step = 0.0015"}),
     ("scenario.record_step", "integer multiple")),
    ("requirements-not-list", _with("", {"requirements = []": 'requirements = "LK-EY"'}),
     ("scenario.requirements", "list")),
    ("requirement-unknown", _with("", {"requirements = []": 'requirements = ["NOPE-1"]'}),
     ("scenario.requirements", "NOPE-1")),
    ("road-not-table", "road = 5\n" + GOOD.replace(
        "[road]\nlanes = 2\n[[road.segment]]\nlength = 500.0\n", ""), ("road", "expected a table")),
    ("no-segments", GOOD.replace("[[road.segment]]\nlength = 500.0\n", ""),
     ("road.segment", "missing")),
    ("segment-1e300", _with("", {"length = 500.0": "length = 1e300"}),
     ("road.segment[1].length", "out of range")),
    ("road-total-too-long", _with("[[road.segment]]\nlength = 150000.0\n"
                                  "[[road.segment]]\nlength = 150000.0\n"),
     ("road.segment", "250000 m")),
    ("segment-length-zero", _with("", {"length = 500.0": "length = 0"}),
     ("road.segment[1].length", "out of range")),
    ("radius-1m", _with("", {"length = 500.0": "length = 500.0\nradius = 1.0"}),
     ("road.segment[1].radius", "minimum 5 m")),
    ("radius-negative-2m", _with("", {"length = 500.0": "length = 500.0\nradius = -2.0"}),
     ("road.segment[1].radius", "minimum 5 m")),
    ("radius-tiny", _with("", {"length = 500.0": "length = 500.0\nradius = 1e-300"}),
     ("road.segment[1].radius", "minimum")),
    ("curvature-0.5", _with("", {"length = 500.0": "length = 500.0\ncurvature = 0.5"}),
     ("road.segment[1].curvature", "out of range")),
    ("clothoid-end", _with("", {"length = 500.0": "length = 500.0\ncurvature_start = 0.0\n"
                                                  "curvature_end = -1.0"}),
     ("road.segment[1].curvature_end", "out of range")),
    ("radius-and-curvature", _with("", {"length = 500.0": "length = 500.0\nradius = 50.0\n"
                                                          "curvature = 0.02"}),
     ("road.segment[1]", "only one of")),
    ("lanes-zero", _with("", {"lanes = 2": "lanes = 0"}), ("road.lanes", "1..6")),
    ("lanes-float", _with("", {"lanes = 2": "lanes = 1.5"}), ("road.lanes", "1..6")),
    ("lane-width-negative", _with("", {"lanes = 2": "lanes = 2\nlane_width = -1"}),
     ("road.lane_width", "out of range")),
    ("ego-speed-zero", _with("", {"speed = 20.0": "speed = 0"}), ("ego.speed", "out of range")),
    ("ego-speed-missing", _with("", {"speed = 20.0": ""}), ("ego.speed", "missing")),
    ("ego-key-typo", _with("", {"speed = 20.0": "speed = 20.0\nsped = 3"}),
     ("ego.sped", "did you mean 'speed'")),
    ("ego-off-road", _with("", {"speed = 20.0": "speed = 20.0\nlateral_offset = 5.0",
                                "lanes = 2": "lanes = 1"}),
     ("ego.lateral_offset", "off the road")),
    ("vx0-contradicts-ego-speed", _with("[plant.Vehicle]\nvx0 = 0\n"),
     ("plant.Vehicle.vx0", "ego.speed", "contradicts")),
    ("x0-contradicts-pose", _with("[plant.Vehicle]\nx0 = 10.0\n"),
     ("plant.Vehicle.x0", "ego.s0")),
    ("plant-value-nan", _with("[plant.Vehicle]\nm = nan\n"), ("plant.Vehicle.m", "finite")),
    ("plant-scale-and-value", _with("[plant.Vehicle]\nm = { scale = 1.1, value = 1500 }\n"),
     ("plant.Vehicle.m", "exactly one")),
    ("plant-not-table", "plant = 3\n" + GOOD, ("plant", "expected tables")),
    ("controller-param-bool", _with("[controller.parameters]\nw_T = true\n"),
     ("controller.parameters.w_T", "expected a number")),
    ("lane-change-one-lane", _with("[[driver.event]]\naction = \"lane_change\"\nat_time = 0.1\n",
                                   {"lanes = 2": "lanes = 1"}),
     ("driver.event[1].action", "road.lanes = 1")),
    ("event-two-triggers", _with("[[traffic]]\nid = \"lead\"\nlane = 0\ngap = 40\nspeed = 15\n"
                                 "[[driver.event]]\naction = \"lane_change\"\nat_time = 1.0\n"
                                 "at_gap = 10\nvehicle = \"lead\"\n"),
     ("driver.event[1]", "exactly one trigger")),
    ("event-unknown-vehicle", _with("[[driver.event]]\naction = \"lane_change\"\nat_gap = 10\n"
                                    "vehicle = \"ghost\"\n"),
     ("driver.event[1].vehicle", "ghost")),
    ("event-action-typo", _with("[[driver.event]]\naction = \"overtake\"\nat_time = 0.1\n"),
     ("driver.event[1].action", "'lane_change'")),
    ("traffic-overlaps-ego", _with("[[traffic]]\nid = \"ghost\"\nlane = 0\ngap = 2.0\n"
                                   "speed = 20\n"),
     ("traffic[1].gap", "overlaps 'ego'")),
    ("traffic-overlap-each-other", _with(
        "[[traffic]]\nid = \"a\"\nlane = 1\ngap = 30.0\nspeed = 20\n"
        "[[traffic]]\nid = \"b\"\nlane = 1\ngap = 32.0\nspeed = 20\n"),
     ("traffic[2].gap", "overlaps 'a'")),
    ("traffic-lane-missing", _with("[[traffic]]\nid = \"a\"\nlane = 5\ngap = 30.0\nspeed = 20\n"),
     ("traffic[1].lane", "lanes 0..1")),
    ("traffic-id-not-identifier", _with("[[traffic]]\nid = \"1car\"\nlane = 1\ngap = 30.0\n"
                                        "speed = 20\n"), ("traffic[1].id", "identifier")),
    ("traffic-speed-nan", _with("[[traffic]]\nid = \"a\"\nlane = 1\ngap = 30.0\nspeed = nan\n"),
     ("traffic[1].speed", "out of range")),
    ("traffic-speed-times", _with("[[traffic]]\nid = \"a\"\nlane = 1\ngap = 30.0\n"
                                  "speed = [[0.0, 10.0], [0.0, 12.0]]\n"),
     ("traffic[1].speed[1]", "times must increase")),
    ("traffic-not-array", "traffic = 3\n" + GOOD, ("traffic", "array of tables")),
    ("rates-not-multiple", _with("[rates]\ndriver = 0.0015\n"),
     ("rates.driver", "integer multiple")),
    ("rates-unknown", _with("[rates]\nwheel = 0.01\n"), ("rates.wheel", "unknown key")),
    ("window-return-without-return", _with("[metrics]\nwindow = \"return\"\n"),
     ("metrics.window", "action = 'return'")),
    ("settle-after-end", _with("[metrics]\nsettle_time = 10.0\n"),
     ("metrics.settle_time", "out of range")),
    ("s0-beyond-road", _with("", {"speed = 20.0": "speed = 20.0\ns0 = 1e9"}),
     ("ego.s0", "beyond the end of the road")),
    ("traffic-speed-1e6", _with("[[traffic]]\nid = \"a\"\nlane = 1\ngap = 30.0\n"
                                "speed = [[0.0, 10.0], [2.0, 1e6]]\n"),
     ("traffic[1].speed[1]", "[0, 100]")),
    ("target-speed-negative-time", _with("[ego.speed_keeping]\ntarget = [[-1.0, 20.0]]\n"),
     ("ego.speed_keeping.target[0]", "time must be >= 0")),
    ("traffic-off-road", _with("[[traffic]]\nid = \"far\"\nlane = 1\ngap = -900.0\n"
                               "speed = 20\n"), ("traffic[1].gap", "off the road")),
]

# out of the range the FMU declares: found when the system is built, before any step
RANGES = [
    ("mass-negative", "[plant.Vehicle]\nm = -1500.0\n", ("plant.Vehicle.m", "[100, 50000]")),
    ("mass-scale-huge", "[plant.Vehicle]\nm = { scale = 1e6 }\n", ("plant.Vehicle.m",)),
    ("friction-zero", "[plant.Vehicle]\nmu = 0.0\n", ("plant.Vehicle.mu", "outside the range")),
    ("controller-T-max", "[controller.parameters]\nT_max = 100.0\n",
     ("controller.parameters.T_max", "SharedController.fmu")),
]


@pytest.mark.parametrize(("section", "names"), [c[1:] for c in RANGES],
                         ids=[c[0] for c in RANGES])
def test_value_outside_the_fmu_range(built_fmus, scmil, tmp_path: Path, section: str,
                                     names: tuple[str, ...]) -> None:
    path = tmp_path / "sc.toml"
    path.write_text(_with(section))
    out = tmp_path / "out"
    scmil.error("run", path, "--out", out, "--no-progress", names=(str(path), *names))
    assert not (out / "sc").exists()


@pytest.mark.parametrize(("text", "names"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_scenario_file(scmil, tmp_path: Path, text: str, names: tuple[str, ...]) -> None:
    path = tmp_path / "sc.toml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    scmil.error("run", path, "--out", out, "--no-progress", names=(str(path), *names))
    assert not (out / "sc").exists()  # refused before anything was written


# bad files of another kind: (id, make(path) -> path given, what the message names)
def _latin1(p: Path) -> Path:
    p.write_bytes(GOOD.encode() + LATIN1)
    return p


def _binary(p: Path) -> Path:
    p.write_bytes(b"\x7fELF\x00\x00\x01")
    return p


def _folder(p: Path) -> Path:
    p.mkdir()
    return p


def _fifo(p: Path) -> Path:
    import os
    os.mkfifo(p)
    return p


FILES = [
    ("missing", lambda p: p, ("not found",)),
    ("directory", _folder, ("is a folder",)),
    ("latin-1", _latin1, (":12", "not UTF-8")),
    ("binary", _binary, ("NUL byte", "binary")),
    ("fifo", _fifo, ("not a regular file",)),
    ("below-a-file", lambda p: (p.parent / "x").write_text("") or p.parent / "x" / "sc.toml",
     ("is a file, not a folder",)),
]


@pytest.mark.parametrize(("make", "names"), [c[1:] for c in FILES], ids=[c[0] for c in FILES])
def test_bad_scenario_path(scmil, tmp_path: Path, make, names: tuple[str, ...]) -> None:
    path = make(tmp_path / "sc.toml")
    scmil.error("run", path, "--out", tmp_path / "out", names=(str(path), *names))


@pytest.mark.parametrize("name", ["...toml", "..toml", ".hidden.toml"])
def test_stem_that_is_not_a_plain_name(scmil, tmp_path: Path, name: str) -> None:
    """``...toml`` has the stem ``..``: its results would land in the parent of --out."""
    path = tmp_path / name
    path.write_text(GOOD)
    out = tmp_path / "deep" / "out"
    scmil.error("run", path, "--out", out, names=(str(path), "not a plain folder name"))
    assert not (tmp_path / "deep").exists()


def test_same_stem_twice_in_one_call(scmil, tmp_path: Path) -> None:
    a, b = tmp_path / "a" / "s.toml", tmp_path / "b" / "s.toml"
    for p in (a, b):
        p.parent.mkdir()
        p.write_text(GOOD)
    scmil.error("run", a, b, "--out", tmp_path / "out", names=(str(b), "repeats", str(a)))
    assert not (tmp_path / "out").exists()


def test_every_bad_file_of_a_call_is_reported(scmil, tmp_path: Path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(GOOD.replace("speed = 20.0", "speed = -1"))
    b.write_text(GOOD.replace("lanes = 2", "lanes = 9"))
    err = scmil.error("run", a, b, "--out", tmp_path / "out", names=("ego.speed", "road.lanes"))
    assert err.count("scmil: error:") == 2


def test_event_after_the_end_is_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "late.toml"
    path.write_text(_with("[[driver.event]]\naction = \"lane_change\"\nat_time = 5.0\n"))
    sc = load_scenario(path)
    assert len(sc.warnings) == 1
    assert "driver.event[1].at_time" in sc.warnings[0] and "scenario.duration" in sc.warnings[0]


def test_event_after_the_end_is_printed_and_recorded(built_fmus, scmil, tmp_path: Path) -> None:
    import json

    path = tmp_path / "late.toml"
    path.write_text(_with("[[driver.event]]\naction = \"lane_change\"\nat_time = 5.0\n"))
    rc, _, err = scmil("run", path, "--out", tmp_path / "out", "--no-progress", "--no-figure")
    assert rc == 0 and "scmil: warning:" in err and "driver.event[1].at_time" in err
    run = json.loads((tmp_path / "out" / "late" / "run.json").read_text())
    assert run["completed"] is True and "driver.event[1].at_time" in run["warnings"][0]


def test_alias_of_a_runner_set_parameter(built_fmus, scmil, tmp_path: Path) -> None:
    """An override through a port-map alias of vx0 contradicts ego.speed as much as vx0."""
    from harness.scenario.bundled import PORTMAP_DIR

    pm = tmp_path / "Vehicle.toml"
    pm.write_text((PORTMAP_DIR / "Vehicle.toml").read_text(encoding="utf-8")
                  + "\n[parameters]\nstart_speed = \"vx0\"\n"
                  if "[parameters]" not in (PORTMAP_DIR / "Vehicle.toml").read_text()
                  else (PORTMAP_DIR / "Vehicle.toml").read_text().replace(
                      "[parameters]", "[parameters]\nstart_speed = \"vx0\""))
    path = tmp_path / "alias.toml"
    path.write_text(_with("[plant.Vehicle]\nstart_speed = 0.0\n"))
    scmil.error("run", path, "--portmap", f"Vehicle={pm}", "--out", tmp_path / "out",
                "--no-progress", names=(str(path), "plant.Vehicle.start_speed", "vx0",
                                        "ego.speed"))
