"""piecewise_linear (speed targets, traffic speed profiles) against numpy.interp."""

import numpy as np

from harness.world.profile_unit import piecewise_linear


def test_matches_numpy_interp_inside_and_holds_outside() -> None:
    rng = np.random.default_rng(7)
    ts = np.cumsum(rng.uniform(0.1, 2.0, 12))
    vs = rng.uniform(-5.0, 30.0, 12)
    pts = list(zip(ts.tolist(), vs.tolist(), strict=True))
    for t in np.concatenate([rng.uniform(ts[0] - 3, ts[-1] + 3, 500), ts]):
        assert abs(piecewise_linear(pts, float(t)) - np.interp(t, ts, vs)) <= 1e-12 * 30
    assert piecewise_linear([(0.0, 4.0)], 10.0) == 4.0
