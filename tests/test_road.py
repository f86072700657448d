"""Road geometry against analytic references: circles (exact distance to the centre) and
clothoids (Fresnel integrals from scipy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import fresnel

from harness.world.road import Road, RoadUnit, Segment, wrap_angle


@pytest.mark.parametrize("radius", [500.0, -300.0])
def test_projection_on_a_circle_matches_the_analytic_distance(radius: float) -> None:
    road = Road([Segment(1500.0, 1.0 / radius)])
    centre = np.array([0.0, radius])  # the path starts at the origin heading +x
    rng = np.random.default_rng(1)
    for _ in range(50):
        phi = rng.uniform(0.0, 1.2 / 500.0 * 1000.0) * math.copysign(1.0, radius)
        rho = abs(radius) + rng.uniform(-4.0, 4.0)
        # point at polar (rho, phi) around the centre, phi measured from the start point
        x = rho * math.sin(abs(phi))
        y = centre[1] - math.copysign(rho, radius) * math.cos(phi)
        s, d = road.project(x, y)
        assert s == pytest.approx(abs(radius) * abs(phi), abs=1e-7)
        # left positive: on a left turn the inside (closer to the centre) is left
        assert d == pytest.approx((abs(radius) - rho) * math.copysign(1.0, radius), abs=1e-7)


def test_clothoid_matches_fresnel_integrals() -> None:
    c = 1e-4  # curvature rate 1/m^2: kappa(s) = c*s
    road = Road([Segment(300.0, 0.0, 300.0 * c)])
    for s in (10.0, 123.4, 299.0):
        z = s * math.sqrt(c / math.pi)
        S, C = fresnel(z)
        x_ref, y_ref = math.sqrt(math.pi / c) * C, math.sqrt(math.pi / c) * S
        x, y, psi, k = road.pose(s)
        assert x == pytest.approx(x_ref, abs=1e-9)
        assert y == pytest.approx(y_ref, abs=1e-9)
        assert psi == pytest.approx(0.5 * c * s * s, abs=1e-12)
        assert k == pytest.approx(c * s, abs=1e-15)


def test_offset_points_on_a_composite_road_project_back() -> None:
    road = Road([Segment(100.0), Segment(80.0, 0.0, 0.004), Segment(200.0, 0.004),
                 Segment(60.0, 0.004, -0.002), Segment(150.0, -0.002)])
    guess = None
    for s_true in np.linspace(-50.0, 700.0, 300):
        for d_true in (-1.5, 0.0, 3.5):
            x, y = road.to_global(s_true, d_true)[:2]
            s, d = road.project(x, y, guess)
            assert s == pytest.approx(s_true, abs=1e-7)
            assert d == pytest.approx(d_true, abs=1e-7)
        guess = s


def test_continuity_across_knots_and_segment_ends() -> None:
    road = Road([Segment(10.3, 0.01), Segment(7.7, 0.01, -0.02)])
    for s in (10.3, 18.0, 0.5, 5.0):
        a, b = road.pose(s - 1e-9), road.pose(s + 1e-9)
        assert np.allclose(a[:3], b[:3], atol=1e-8)


def test_extensions_before_start_and_after_end() -> None:
    road = Road([Segment(100.0, 0.0), Segment(50.0, 0.002)])
    x, y, psi, k = road.pose(-200.0)
    assert (x, y, psi, k) == pytest.approx((-200.0, 0.0, 0.0, 0.0), abs=1e-9)
    assert road.curvature(149.0) == pytest.approx(0.002)
    assert road.curvature(1000.0) == 0.0  # straight beyond the end


def test_road_unit_errors_and_preview() -> None:
    c = 2e-5
    road = Road([Segment(400.0, 0.0, 400.0 * c)])
    unit = RoadUnit(road, preview_n=5, preview_dt=0.1)
    s_true, d_true, dpsi = 150.0, 0.7, 0.03
    x, y, psi = road.to_global(s_true, d_true)
    unit.set_inputs([x, y, psi + dpsi, 20.0])
    unit.initialize(0.0)
    out = dict(zip([p.name for p in unit.outputs], unit.get_outputs(), strict=True))
    assert out["e_y"] == pytest.approx(d_true, abs=1e-8)
    assert out["e_psi"] == pytest.approx(dpsi, abs=1e-10)
    assert out["kappa"] == pytest.approx(c * s_true, rel=1e-9)
    assert out["s"] == pytest.approx(s_true, abs=1e-8)
    assert out["lane_index"] == 0.0
    for k in range(1, 6):
        assert out[f"kappa_preview_{k}"] == pytest.approx(c * (s_true + 20.0 * 0.1 * k), rel=1e-9)


def test_wrap_angle() -> None:
    assert wrap_angle(3 * math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert wrap_angle(-0.2) == pytest.approx(-0.2)


def test_bad_road_is_refused() -> None:
    with pytest.raises(ValueError, match="segment 2 length"):
        Road([Segment(10.0), Segment(0.0)])


def test_preview_curvatures_across_segment_boundaries() -> None:
    road = Road([Segment(30.0), Segment(20.0, 0.0, 0.01), Segment(40.0, 0.01),
                 Segment(25.0, 0.01, -0.004)])
    for s0 in (-5.0, 12.3, 47.0, 99.0):
        got = road.curvatures(s0, 1.1, 40)
        assert got == pytest.approx([road.curvature(s0 + 1.1 * k) for k in range(1, 41)])
    # the clothoid's curvature at its middle, straight beyond the end
    assert road.curvature(40.0) == pytest.approx(0.005)
    assert road.curvature(200.0) == 0.0
