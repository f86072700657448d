"""Scenario files: every bundled file loads; bad input is refused naming file, key and problem."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.scenario import ScenarioError, load_scenario
from harness.scenario.bundled import SCENARIO_DIR

BUNDLED = sorted(SCENARIO_DIR.glob("*.toml"))

MINIMAL = """
[scenario]
duration = 5.0
requirements = ["S2-AY"]
[road]
[[road.segment]]
length = 500.0
[ego]
speed = 20.0
[[traffic]]
id = "lead"
lane = 0
gap = 40.0
speed = 15.0
[driver]
[[driver.event]]
action = "lane_change"
at_gap = 20.0
vehicle = "lead"
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "case.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_bundled_scenarios_load_with_their_requirements() -> None:
    from reports.requirements import load_catalogue
    cat = load_catalogue()
    assert {p.stem for p in BUNDLED} >= {"overtake_high_risk", "overtake_low_risk",
                                         "overtake_return", "lane_keep_curve",
                                         "overtake_low_risk_manual", "hands_off_lane_keep"}
    for p in BUNDLED:
        sc = load_scenario(p)
        for rid in sc.requirements:  # each scenario carries the catalogue entries written for it
            assert cat[rid].scenario == sc.stem
    s3 = load_scenario("overtake_return")
    assert s3.metrics_window == "return"
    assert [e.action for e in s3.driver.events] == ["lane_change", "return"]
    ho = load_scenario("hands_off_lane_keep")
    assert [(e.action, e.at_time) for e in ho.driver.events] == [("lane_change", 2.0),
                                                                 ("release", 4.5)]
    manual = load_scenario("overtake_low_risk_manual")
    assert manual.controller.enabled is False and manual.baseline_for == "overtake_low_risk"


def test_minimal_file_and_defaults(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, MINIMAL))
    assert sc.duration == 5.0 and sc.base_step == 0.001 and sc.lane_width == 3.5
    assert sc.traffic[0].speed_profile == ((0.0, 15.0),)
    assert sc.ego.target_speed == ((0.0, 20.0),)
    assert sc.driver.events[0].at_gap == 20.0


@pytest.mark.parametrize(("old", "new", "key", "what"), [
    ("speed = 20.0", "sped = 20.0", "ego.sped", "unknown key (did you mean 'speed'?)"),
    ("speed = 20.0", 'speed = "fast"', "ego.speed", "expected a number"),
    ("speed = 20.0", "speed = 90.0", "ego.speed", "out of range"),
    ("speed = 20.0\n", "\n", "ego.speed", "missing"),
    ('"S2-AY"', '"S9-NOPE"', "scenario.requirements", "unknown requirement ID(s) 'S9-NOPE'"),
    ('vehicle = "lead"', 'vehicle = "ghost"', "driver.event[1].vehicle", "unknown vehicle"),
    ("at_gap = 20.0", "at_gap = 20.0\nat_time = 1.0", "driver.event[1]",
     "exactly one trigger"),
    ("[driver]\n", "[driver]\nletgo_time = -0.1\n", "driver.letgo_time", "out of range"),
    ("[driver]\n", "[driver]\nk_align = 25.0\n", "driver.k_align", "out of range"),
    ("lane = 0", "lane = 2", "traffic[1].lane", "out of range"),
    ("lane = 0", "lane = 0.5", "traffic[1].lane", "integer"),
    ("length = 500.0", "length = -1.0", "road.segment[1].length", "out of range"),
    ("[road]\n", "[rates]\ndriver = 0.0025\n[road]\n", "rates.driver",
     "not an integer multiple"),
    ("duration = 5.0", "duration = 5.0\nrecord_step = 0.0015", "scenario.record_step",
     "not an integer multiple"),
    ('action = "lane_change"', 'action = "jump"', "driver.event[1].action", "not one of"),
    ('action = "lane_change"', 'action = "release"', "driver.event[1].at_gap",
     "a 'release' is triggered at_time only"),
    ("speed = 15.0", "speed = [[0.0, 15.0], [0.0, 16.0]]", "traffic[1].speed[1]",
     "times must increase"),
])
def test_bad_input_names_file_key_and_problem(tmp_path: Path, old: str, new: str, key: str,
                                              what: str) -> None:
    assert old in MINIMAL
    path = _write(tmp_path, MINIMAL.replace(old, new, 1))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert str(path) in msg and key in msg and what in msg, msg


def test_unknown_top_level_table_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"case.toml: weather: unknown key"):
        load_scenario(_write(tmp_path, MINIMAL + "\n[weather]\nrain = 1\n"))
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(_write(tmp_path, "[scenario\n"))
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario(tmp_path / "nope.toml")


def test_plant_overrides_and_scales(tmp_path: Path) -> None:
    text = MINIMAL + "\n[plant.Vehicle]\nm = { scale = 1.1 }\nCf = 90000.0\n"
    sc = load_scenario(_write(tmp_path, text))
    assert sc.plant["Vehicle"]["m"].apply(1500.0) == pytest.approx(1650.0)
    assert sc.plant["Vehicle"]["Cf"].apply(1.0) == 90000.0
    sc2 = sc.with_plant_scales({"Vehicle": {"m": 0.5, "Cr": 0.8, "Cf": 2.0}})
    assert sc2.plant["Vehicle"]["m"].apply(1500.0) == pytest.approx(825.0)
    assert sc2.plant["Vehicle"]["Cr"].apply(100.0) == pytest.approx(80.0)
    assert sc2.plant["Vehicle"]["Cf"].apply(1.0) == pytest.approx(180000.0)
    bad = MINIMAL + "\n[plant.Vehicle]\nm = { scale = 1.1, value = 3.0 }\n"
    with pytest.raises(ScenarioError, match=r"plant\.Vehicle\.m: give exactly one"):
        load_scenario(_write(tmp_path, bad))


def test_return_window_needs_a_return_event(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"metrics\.window: 'return' needs"):
        load_scenario(_write(tmp_path, MINIMAL + '\n[metrics]\nwindow = "return"\n'))
