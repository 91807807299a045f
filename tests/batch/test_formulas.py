"""The kernel's compiled formulas against the scalar functions they transcribe, value for
value on random inputs (wide ranges, both signs, the branch edges)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavform.batch import formulas as F
from uavform.controllers._formation import (
    Switching,
    g_solve,
    s_terms,
    sliding_terms,
    vk_squared_term,
)
from uavform.governor import approach
from uavform.kinematics import (
    arc_displacement,
    formation_rates,
    formation_rates_sc,
    relative_polar,
)
from uavform.shaping import _toward
from uavform.types import wrap_2pi, wrap_pi

RNG = np.random.default_rng(11)
N = 2000


def _floats(lo, hi, n=N):
    return [float(x) for x in RNG.uniform(lo, hi, n)]


def test_angle_wraps_and_python_modulo():
    xs = [*_floats(-50.0, 50.0), 0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi]
    for x in xs:
        assert F.wrap_pi(x) == wrap_pi(x)
        assert F.wrap_2pi(x) == wrap_2pi(x)
        for b in (2 * math.pi, 0.7, -1.3):
            assert F.py_mod(x, b) == x % b
            assert math.copysign(1.0, F.py_mod(x, b)) == math.copysign(1.0, x % b)


def test_relative_polar_and_arc():
    for ln, le, lp, n, e, p in zip(*(_floats(-500, 500) for _ in range(2)), _floats(-4, 4),
                                   *(_floats(-500, 500) for _ in range(2)), _floats(-4, 4),
                                   strict=True):  # fmt: skip
        assert F.polar(ln, le, lp, n, e, p) == relative_polar(ln, le, lp, n, e, p)
    for v, w, p, dt in zip(_floats(-30, 30), _floats(-1, 1), _floats(-4, 4), _floats(0, 2),
                           strict=True):  # fmt: skip
        assert F.arc(v, w, p, dt) == arc_displacement(v, w, p, dt)
    assert F.arc(20.0, 1e-12, 0.3, 0.5) == arc_displacement(20.0, 1e-12, 0.3, 0.5)  # straight


def test_formation_terms_and_inverse():
    cols = [_floats(1, 300), _floats(0, 2 * math.pi), _floats(-math.pi, math.pi),
            _floats(-35, 35), _floats(0, 30), _floats(-0.5, 0.5), _floats(-2, 2),
            _floats(-0.2, 0.2)]  # fmt: skip
    for args in zip(*cols, strict=True):
        l, eta, gam, v, vj, wj = args[:6]
        trig = (math.sin(gam), math.cos(gam), math.sin(eta), math.cos(eta))
        rest = args[3:]
        # the compiled trig-taking forms against the scalar angle-taking functions
        assert F.s_terms_sc(l, *trig, *rest) == s_terms(*args)
        rates = formation_rates(l, eta, gam, v, vj, wj)
        assert formation_rates_sc(l, *trig, v, vj, wj) == rates
        assert F.sliding_terms_sc(l, *trig, *rest, *rates) == sliding_terms(*args, *rates)
        assert F.vk_squared_term_sc(l, *trig[:2]) == vk_squared_term(l, gam)
        if abs(v) > 0.1:
            w1, w2 = args[4], args[5]
            assert F.g_solve_sc(l, *trig[:2], v, w1, w2) == g_solve(l, gam, v, w1, w2)


@pytest.mark.parametrize(
    ("kind", "code"), [(Switching.SIGN, 0), (Switching.ARCTAN, 1), (Switching.SATURATION, 2)]
)
def test_switching_functions(kind, code):
    for x in [*_floats(-5, 5), 0.0, 1.0, -1.0]:
        for width in (0.5, 1.0, 2.5):
            assert F.switch(code, x, width) == kind.apply(x, width)


def test_governor_approach_and_shaping_slew():
    for x, rate, target in zip(_floats(-50, 50), _floats(-3, 3), _floats(-50, 50),
                               strict=True):  # fmt: skip
        assert F.approach(x, rate, target, 3.0, 0.3, 0.05) == approach(
            x, rate, target, 3.0, 0.3, 0.05
        )
        assert F.toward(x, target, 0.4) == _toward(x, target, 0.4)
    # arrival branch and a zero step
    assert F.approach(1.0, 0.0, 1.0 + 1e-6, 3.0, 0.3, 0.05) == approach(
        1.0, 0.0, 1.0 + 1e-6, 3.0, 0.3, 0.05
    )
    assert F.toward(1.0, 5.0, 0.0) == _toward(1.0, 5.0, 0.0) == 5.0
