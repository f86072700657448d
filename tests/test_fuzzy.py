"""Fuzzy arbitration: CasADi expressions vs an independent simpful system from the same file."""

from __future__ import annotations

import itertools
import logging

import casadi as ca
import numpy as np
import pytest

from controller import fuzzy

ARB = fuzzy.load_arbitration()


@pytest.fixture(scope="module")
def casadi_fn() -> ca.Function:
    x = ca.SX.sym("x", 4)
    loha, losa = fuzzy.arbitrate(ARB, x[0], x[1], x[2], x[3])
    return ca.Function("arb", [x], [loha, losa])


def _simpful_set(sf, term: fuzzy.Term, name: str):
    p = term.points
    if term.shape == "left":  # simpful's trapezoid with a == b == c is a left shoulder
        return sf.TrapezoidFuzzySet(p[0], p[0], p[0], p[1], term=name)
    if term.shape == "right":
        return sf.TrapezoidFuzzySet(p[0], p[1], p[1], p[1], term=name)
    if term.shape == "triangle":
        return sf.TriangleFuzzySet(*p, term=name)
    return sf.TrapezoidFuzzySet(*p, term=name)


@pytest.fixture(scope="module")
def simpful_systems():
    import simpful as sf

    logging.getLogger("simpful").setLevel(logging.ERROR)
    systems = {}
    for out in fuzzy.OUTPUTS:
        fs = sf.FuzzySystem(show_banner=False, verbose=False)  # AND = min (default)
        for name in fuzzy.INPUTS:
            sets = [_simpful_set(sf, t, tn) for tn, t in ARB.inputs[name].items()]
            fs.add_linguistic_variable(name, sf.LinguisticVariable(sets, concept=name))
        for term, value in ARB.outputs[out].items():
            fs.set_crisp_output_value(f"{out}_{term}", value)
        rules = []
        for r in ARB.rules:
            ante = " AND ".join(f"({n} IS {t})" for n, t in zip(fuzzy.INPUTS, r.antecedent,
                                                                 strict=True))
            rules.append(f"IF {ante} THEN ({out} IS {out}_{r.consequent[out]})")
        fs.add_rules(rules, verbose=False)
        systems[out] = fs
    return systems


def np_crisp(e_y: float, dey: float, T: float, ttc: float) -> list[float]:
    """The preprocessing described in arbitration.toml, re-implemented with numpy."""
    away = dey * e_y / np.sqrt(e_y**2 + ARB.e0**2)
    return [abs(e_y), away, abs(T), ttc]


def test_surface_matches_simpful(casadi_fn, simpful_systems) -> None:
    rng = np.random.default_rng(3)
    pts = np.column_stack([
        rng.uniform(-2.0, 2.0, 300), rng.uniform(-1.0, 1.0, 300),
        rng.uniform(-4.0, 4.0, 300), rng.uniform(0.0, 10.0, 300),
    ])
    # add the break points of every membership function, where errors would hide
    for e, d, t, c in itertools.product([0.25, 0.35, 0.45, 0.8, 1.1], [-0.15, 0.05],
                                        [0.3, 0.65, 1.0], [3.0, 4.5, 6.0]):
        pts = np.vstack([pts, [e, d / (e / np.sqrt(e * e + ARB.e0**2)), t, c]])
    for x in pts:
        loha, losa = (float(v) for v in casadi_fn(x))
        crisp = np_crisp(*x)
        for out, val in (("LoHA", loha), ("LoSA", losa)):
            fs = simpful_systems[out]
            for name, c in zip(fuzzy.INPUTS, crisp, strict=True):
                fs.set_variable(name, c, verbose=False)
            expected = fs.Sugeno_inference([out])[out]
            assert val == pytest.approx(expected, abs=1e-9), (out, x)
        assert 0.0 <= loha <= 1.0 and 0.0 <= losa <= 1.0


# cell cores: a value in each term's full-membership region
EY = {"Low": 0.1, "Med": 0.6, "High": 1.5}
DEY_AWAY = {"toward": -0.6, "steady": 0.0, "away": 0.6}  # speed away from the reference
T_DRV = {"zero": 0.0, "nonzero": 3.0}
TTC = {"High": 1.5, "Low": 20.0}
TABLE3_LOHA = {  # shared/design.md section 6, the paper's Table 3
    "zero": "L L L L M H H H H".split(),
    "nonzero": "L M M M M H H H H".split(),
}
TABLE2_LOSA = {  # shared/design.md section 6, the low-risk reconstruction
    "zero": "A A A A A A M M M".split(),
    "nonzero": "A A T M T M M M M".split(),
}
COLS = [(e, d) for e in EY for d in DEY_AWAY]
SINGLE = {"L": 0.0, "M": 0.5, "H": 1.0}
LOSA = {"A": 1.0, "T": 0.5, "M": 0.0}


def _at(casadi_fn, ey_term, dey_term, t_term, risk, sign=1.0):
    e_y = sign * EY[ey_term]
    dey = sign * DEY_AWAY[dey_term]  # same sign as e_y = moving away
    return [float(v) for v in casadi_fn([e_y, dey, sign * T_DRV[t_term], TTC[risk]])]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_high_risk_table3(casadi_fn, sign) -> None:
    for row in ("zero", "nonzero"):
        for (e, d), cell in zip(COLS, TABLE3_LOHA[row], strict=True):
            loha, losa = _at(casadi_fn, e, d, row, "High", sign)
            assert losa == pytest.approx(1.0, abs=1e-12), (row, e, d)
            assert loha == pytest.approx(SINGLE[cell], abs=1e-12), (row, e, d)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_low_risk_table2(casadi_fn, sign) -> None:
    for row in ("zero", "nonzero"):
        for (e, d), cell in zip(COLS, TABLE2_LOSA[row], strict=True):
            loha, losa = _at(casadi_fn, e, d, row, "Low", sign)
            assert loha == pytest.approx(0.0, abs=1e-12)
            assert losa == pytest.approx(LOSA[cell], abs=1e-12), (row, e, d)


def test_low_risk_driver_torque_large_error_is_manual(casadi_fn) -> None:
    for e_y in (1.2, 2.0, 3.5, -1.5):
        for dey in (-0.5, 0.0, 0.5):
            _, losa = (float(v) for v in casadi_fn([e_y, dey, 3.0, 50.0]))
            assert losa == pytest.approx(0.0, abs=1e-12)


def test_high_risk_is_automated_everywhere(casadi_fn) -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        x = [rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(-6, 6), rng.uniform(0, 3.0)]
        assert float(casadi_fn(x)[1]) == pytest.approx(1.0, abs=1e-12)


def test_direction_uses_sign_of_ey_times_deydt(casadi_fn) -> None:
    # same |e_y| and |de_y/dt|: moving away (same signs) vs toward (opposite signs)
    away = float(casadi_fn([0.6, 0.6, 3.0, 1.5])[0])
    toward = float(casadi_fn([0.6, -0.6, 3.0, 1.5])[0])
    assert away == pytest.approx(1.0) and toward == pytest.approx(0.5)


@pytest.mark.parametrize(
    "old,new,match",
    [
        ('Low = { shape = "left", points = [0.25, 0.45] }',
         'Low = { shape = "lefty", points = [0.25, 0.45] }', r"inputs.e_y\] terms.Low: shape"),
        ('LoSA.nonzero = ["A", "A", "T", "M", "T", "M", "M", "M", "M"]',
         'LoSA.nonzero = ["A", "A", "T", "M", "T", "M", "M", "M", "X"]',
         r"tables.Low\] LoSA.nonzero: cell 9 = 'X'"),
        ('LoHA.zero    = ["L", "L", "L", "L", "M", "H", "H", "H", "H"]',
         'LoHA.zero    = ["L", "L", "L", "L", "M", "H", "H", "H"]',
         r"tables.High\] LoHA.zero: needs 9 cells"),
    ],
)
def test_bad_data_file_names_the_entry(tmp_path, old, new, match) -> None:
    text = fuzzy.ARBITRATION_FILE.read_text()
    assert old in text
    bad = tmp_path / "arbitration.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ValueError, match=match):
        fuzzy.load_arbitration(bad)
