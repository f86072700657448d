"""Traffic kinematics, time-to-collision and rectangle clearance against independent
calculations (quadrature, root finding on the bumper gap, brute-force boundary sampling)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from harness.world.risk import RiskUnit, polygon_clearance, rect_clearance, time_to_collision
from harness.world.road import Road, Segment
from harness.world.traffic import TrafficUnit, TrafficVehicle, footprint


def _outputs(unit):
    return dict(zip([p.name for p in unit.outputs], unit.get_outputs(), strict=True))


def test_speed_profile_distance_matches_quadrature() -> None:
    v = TrafficVehicle("a", 1, 0.0, ((1.0, 20.0), (4.0, 26.0), (6.0, 18.0)))
    for t0, t1 in ((0.0, 0.7), (0.5, 5.2), (3.9, 9.0), (6.5, 7.0)):
        ref, _ = quad(v.speed, t0, t1, points=[1.0, 4.0, 6.0], epsabs=1e-12)
        assert v.distance(t0, t1) == pytest.approx(ref, abs=1e-9)


def test_traffic_unit_moves_along_its_lane() -> None:
    road = Road([Segment(100.0), Segment(300.0, 0.002)])
    veh = TrafficVehicle("left", 1, -30.0, ((0.0, 25.0), (5.0, 30.0)))
    unit = TrafficUnit(road, [veh], s0_ego=10.0)
    unit.initialize(0.0)
    h, t = 0.01, 0.0
    for _ in range(800):
        unit.step(t, h)
        t += h
    out = _outputs(unit)
    s_ref = 10.0 - 30.0 + quad(veh.speed, 0.0, t, points=[5.0])[0]
    assert out["left_s"] == pytest.approx(s_ref, abs=1e-9)
    x, y, psi = road.to_global(s_ref, 3.5)
    assert (out["left_x"], out["left_y"], out["left_psi"]) == pytest.approx((x, y, psi), abs=1e-8)
    assert out["left_v"] == pytest.approx(30.0)
    # the offset is really the lane centre: it projects back to d = lane_width
    assert road.project(out["left_x"], out["left_y"])[1] == pytest.approx(3.5, abs=1e-8)


@pytest.mark.parametrize(("ds", "v_ego", "v_other"), [
    (40.0, 25.0, 18.0),    # ego catching a slower vehicle ahead
    (-35.0, 20.0, 30.0),   # faster vehicle approaching from behind
    (12.0, 22.0, 21.5),
])
def test_ttc_matches_the_root_of_the_bumper_gap(ds: float, v_ego: float, v_other: float) -> None:
    l_ego, l_other = 4.7, 4.5

    def bumper_gap(t: float) -> float:
        rel = ds + (v_other - v_ego) * t
        return abs(rel) - 0.5 * (l_ego + l_other)

    t_centres_meet = ds / (v_ego - v_other)  # the gap is closed before the centres meet
    t_hit = brentq(bumper_gap, 0.0, t_centres_meet)
    ttc, gap = time_to_collision(ds, v_ego, v_other, l_ego, l_other, ttc_max=1e9)
    assert ttc == pytest.approx(t_hit, rel=1e-9)
    assert gap == pytest.approx(bumper_gap(0.0))


def test_ttc_without_conflict_and_side_by_side() -> None:
    assert time_to_collision(30.0, 20.0, 25.0, 4.7, 4.7, 20.0)[0] == 20.0  # opening gap
    assert time_to_collision(-30.0, 25.0, 20.0, 4.7, 4.7, 20.0)[0] == 20.0
    assert time_to_collision(2.0, 20.0, 25.0, 4.7, 4.7, 20.0)[0] == 0.0  # alongside
    assert time_to_collision(500.0, 30.0, 10.0, 4.7, 4.7, 20.0)[0] == 20.0  # capped


def _sampled_distance(a, b, n: int = 250) -> float:
    def boundary(p):
        pts = []
        for i in range(4):
            p0, p1 = np.array(p[i]), np.array(p[(i + 1) % 4])
            pts.append(p0 + np.linspace(0, 1, n, endpoint=False)[:, None] * (p1 - p0))
        return np.vstack(pts)
    pa, pb = boundary(a), boundary(b)
    return float(np.min(np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)))


def test_clearance_of_disjoint_rectangles_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    checked = 0
    while checked < 25:
        a = footprint(0.0, 0.0, rng.uniform(-0.5, 0.5), 4.7, 1.85)
        b = footprint(rng.uniform(-9, 9), rng.uniform(-5, 5), rng.uniform(-3.1, 3.1), 4.5, 1.8)
        c = polygon_clearance(a, b)
        if c <= 0.05:
            continue
        # boundary sampling overestimates the distance by at most the sample spacing
        ref = _sampled_distance(a, b)
        assert ref - 0.02 <= c <= ref + 1e-9
        checked += 1


def test_clearance_known_cases() -> None:
    a = footprint(0.0, 0.0, 0.0, 4.0, 2.0)
    # side by side, 0.5 m apart
    assert polygon_clearance(a, footprint(0.0, 2.5, 0.0, 4.0, 2.0)) == pytest.approx(0.5)
    # corner to corner along the diagonal: hypot of the two gaps
    assert polygon_clearance(a, footprint(7.0, 6.0, 0.0, 4.0, 2.0)) == pytest.approx(
        math.hypot(3.0, 4.0))
    # touching
    assert polygon_clearance(a, footprint(4.0, 0.0, 0.0, 4.0, 2.0)) == pytest.approx(0.0)
    # overlapping by 0.3 m laterally: minus the penetration depth
    assert polygon_clearance(a, footprint(1.0, 1.7, 0.0, 4.0, 2.0)) == pytest.approx(-0.3)
    # rotated 45 deg, corner poking 0.2 m into the side
    h = math.sqrt(2.0)  # half-diagonal of a 2x2 square
    sq = footprint(0.0, 1.0 + h - 0.2, math.pi / 4, 2.0, 2.0)
    assert polygon_clearance(a, sq) == pytest.approx(-0.2)


def test_fast_rectangle_clearance_equals_the_polygon_one() -> None:
    rng = np.random.default_rng(7)
    overlaps = 0
    for _ in range(400):
        a = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3.2, 3.2),
             rng.uniform(3, 5), rng.uniform(1.5, 2))
        b = (rng.uniform(-8, 8), rng.uniform(-5, 5), rng.uniform(-3.2, 3.2),
             rng.uniform(3, 5), rng.uniform(1.5, 2))
        ref = polygon_clearance(footprint(*a), footprint(*b))
        overlaps += ref < 0
        assert rect_clearance(*a, *b) == pytest.approx(ref, abs=1e-9)
    assert 20 < overlaps < 380  # both branches exercised


def test_risk_unit_on_a_two_lane_road() -> None:
    road = Road([Segment(1000.0)])
    left = TrafficVehicle("left", 1, -30.0, ((0.0, 30.0),), length=4.5)
    lead = TrafficVehicle("lead", 0, 25.0, ((0.0, 15.0),), length=4.5)
    unit = RiskUnit([left, lead], ego_length=4.7, ego_width=1.85, ttc_max=20.0)
    ego = {"x": 100.0, "y": 0.0, "psi": 0.0, "vx": 20.0, "s": 100.0}
    veh = {}
    for v in (left, lead):
        s = 100.0 + v.gap
        x, y, psi = road.to_global(s, road.lane_center(v.lane))
        veh.update({f"{v.id}_s": s, f"{v.id}_x": x, f"{v.id}_y": y, f"{v.id}_psi": psi,
                    f"{v.id}_v": v.speed(0.0)})
    values = {**ego, **veh}
    unit.set_inputs([values[p.name] for p in unit.inputs])
    unit.update(0.0)
    out = _outputs(unit)
    assert out["ttc_left"] == pytest.approx((30.0 - 4.6) / 10.0)
    assert out["gap_left"] == pytest.approx(30.0 - 4.6)
    assert out["gap_lead"] == pytest.approx(25.0 - 4.6)
    assert out["v_lead"] == 15.0
    assert out["collision"] == 0.0
    # the ego moved into the left lane right next to the left vehicle: overlap
    x, y, psi = road.to_global(100.0, 3.0)
    values.update({"y": y, "left_s": 101.0, "left_x": 101.0})
    unit.set_inputs([values[p.name] for p in unit.inputs])
    unit.update(0.0)
    out = _outputs(unit)
    assert out["ttc_left"] == 0.0
    assert out["clearance_left"] == pytest.approx(-(1.85 - 0.5))
    assert out["collision"] == 1.0
    assert out["alongside_left"] == 1.0
    # alongside in the own lane: flagged, the arbitration still reads TTC 0 (high risk), and
    # the risk of this phase is the lateral clearance between the sides: 3.5 - 1.85/2 - 1.8/2
    values.update({"y": road.to_global(100.0, 0.0)[1]})
    unit.set_inputs([values[p.name] for p in unit.inputs])
    unit.update(0.0)
    out = _outputs(unit)
    assert out["alongside_left"] == 1.0 and out["ttc_left"] == 0.0 and out["collision"] == 0.0
    assert out["clearance_left"] == pytest.approx(3.5 - 1.85 / 2 - left.width / 2)
    # 1 m of bumper gap: not alongside any more, a longitudinal TTC again (closing 10 m/s)
    values.update({"left_s": 100.0 - 4.6 - 1.0, "left_x": 100.0 - 4.6 - 1.0})
    unit.set_inputs([values[p.name] for p in unit.inputs])
    unit.update(0.0)
    out = _outputs(unit)
    assert out["alongside_left"] == 0.0 and out["ttc_left"] == pytest.approx(0.1)


def test_one_ttc_clip_in_data_and_plots() -> None:
    from harness.world.risk import TTC_MAX
    from reports.figures import TTC_CLIP

    assert TTC_MAX == TTC_CLIP
    assert RiskUnit([]).ttc_max == TTC_MAX
