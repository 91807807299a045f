"""FSC-MPC (6.15): settings validation, the tailored SQP against SLSQP, closed loops of §6.5."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from uavform.controllers._mpc_model import unicycle_step
from uavform.controllers._mpc_sqp import cost_and_z1, derivatives, qp_box_one_row
from uavform.controllers.base import Event, OutputKind
from uavform.controllers.fsc_mpc import (
    FscMpcController,
    FscMpcMemory,
    FscMpcSettings,
    InputPenalty,
    Relaxation,
    SolveStatus,
    diag,
    reference_solve,
)
from uavform.controllers.tracking import tracking_error
from uavform.errors import InvalidValueError
from uavform.types import LeaderFrameOffset, VehicleState

ZERO = LeaderFrameOffset(0.0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"rho": 0.0}, "rho"),
        ({"rho": 1.0}, "rho"),
        ({"rho": 1.5}, "rho"),
        ({"horizon": 0}, "horizon"),
        ({"q": diag(5.0, 0.0, 1.0)}, "q"),
        ({"r": ((1.0, 2.0), (0.0, 1.0))}, "r"),
        ({"p": diag(1.0, 1.0)}, "p"),
        ({"p": diag(1.0, -1.0, 1.0)}, "p"),
        ({"min_speed_mps": 4.0, "max_speed_mps": 4.0}, "max_speed_mps"),
        ({"min_turn_rate_rad_s": 1.0, "max_turn_rate_rad_s": -1.0}, "max_turn_rate_rad_s"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"max_speed_mps": math.inf}, "max_speed_mps"),
    ],
)
def test_bad_settings_raise_naming_the_field(kwargs, field):
    with pytest.raises(InvalidValueError) as err:
        FscMpcSettings(**kwargs)
    assert err.value.field == field


def _ref651(t):
    if t < 10 - 1e-9:
        return VehicleState(t, t, 0.0, 0.0, 0.0, 1.0, 0.0)
    if t < 20 - 1e-9:
        return VehicleState(t, 10.0, t - 10, 0.0, math.pi / 2, 1.0, 0.0)
    return VehicleState(t, t - 10, 10.0, 0.0, 0.0, 1.0, 0.0)


def _rest(t):
    return VehicleState(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _loop(ctrl, ref_fn, start, n, solver="sqp"):
    dt = ctrl.settings.dt_s
    x, y, th = start
    mem = ctrl.reset()
    out = []
    for k in range(n):
        t = k * dt
        own = VehicleState(t, x, y, 0.0, th, 0.0, 0.0)
        lead = ref_fn(t)
        if solver == "sqp":
            res = ctrl.step(t, own, lead, ZERO, mem)
        else:
            pb = ctrl.problem(own, lead, ZERO)
            res = ctrl._result(pb, reference_solve(pb, ctrl._warm(mem)))
        z0 = tracking_error((lead.north_m, lead.east_m, lead.heading_rad), (x, y, th))
        v, w = res.output.as_tuple()
        x, y, th = unicycle_step(x, y, th, v, w, dt)
        lead1 = ref_fn(t + dt)
        z1 = tracking_error((lead1.north_m, lead1.east_m, lead1.heading_rad), (x, y, th))
        out.append((res, z0, z1))
        mem = res.memory
    return out


def _check_contract(ctrl, out, jumps=()):
    s = ctrl.settings
    p = np.array(s.p)
    for k, (res, z0, z1) in enumerate(out):
        v, w = res.output.as_tuple()
        assert s.min_speed_mps <= v <= s.max_speed_mps
        assert s.min_turn_rate_rad_s <= w <= s.max_turn_rate_rad_s
        assert all(math.isfinite(x) for x in res.info.values())
        status = SolveStatus(int(res.info["status"]))
        n0 = math.sqrt(np.array(z0) @ p @ np.array(z0))
        n1 = math.sqrt(np.array(z1) @ p @ np.array(z1))
        if status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL):
            assert Event.CONTRACTION_RELAXED not in res.events
            # predicted and (exact model, no reference jump) realized contraction
            assert res.info["contraction_ratio"] <= s.rho * (1 + 1e-9) + 1e-6 / max(n0, 1e-9)
            if k + 1 not in jumps:
                assert n1 <= s.rho * n0 + s.contraction_abs_tol * 1.01, (k, n0, n1)
        else:
            assert status is SolveStatus.RELAXED and Event.CONTRACTION_RELAXED in res.events


def test_651_tracking_converges_respects_bounds_and_contracts():
    ctrl = FscMpcController()
    assert ctrl.output_kind is OutputKind.VELOCITY
    out = _loop(ctrl, _ref651, (0.0, 3.0, 0.0), 60)
    _check_contract(ctrl, out, jumps=(20, 40))
    assert np.linalg.norm(out[19][1]) < 1e-3  # at t = 9.5 s, before the first perturbation
    assert np.linalg.norm(out[-1][2]) < 1e-3
    relaxed = [k for k, (r, _, _) in enumerate(out) if Event.CONTRACTION_RELAXED in r.events]
    assert 0 in relaxed and len(relaxed) <= 3  # the start, and rarely near a lateral offset


def test_closed_loop_matches_accurate_slsqp_reference_solve():
    ctrl = FscMpcController()
    a = _loop(ctrl, _ref651, (0.0, 3.0, 0.0), 30)
    b = _loop(ctrl, _ref651, (0.0, 3.0, 0.0), 30, solver="slsqp")
    ua = np.array([r.output.as_tuple() for r, _, _ in a])
    ub = np.array([r.output.as_tuple() for r, _, _ in b])
    np.testing.assert_allclose(ua, ub, atol=1e-4)
    # and the costs agree (the SQP is not worse than the reference)
    for (ra, _, _), (rb, _, _) in zip(a, b, strict=True):
        assert ra.info["cost"] <= rb.info["cost"] * (1 + 1e-5) + 1e-6


@pytest.mark.parametrize(
    "start", [(1.0, 0.0, math.pi / 2), (-0.5, 0.867, math.pi / 2), (-0.5, -0.867, math.pi / 2)]
)
def test_652_stabilization_contracts_until_an_aligned_lateral_offset(start):
    """With z = z_e (6.3) and P = I, (6.15) cannot be met once the robot is aligned beside
    the goal (y_e shrinks only to second order): the error decreases monotonically to a
    small lateral offset and every later step reports CONTRACTION_RELAXED (the thesis'
    Figs. 6.6-6.12 reach the goal; see docs/thesis_tables.md)."""
    ctrl = FscMpcController()
    out = _loop(ctrl, _rest, start, 20)
    _check_contract(ctrl, out)
    norms = [float(np.linalg.norm(z0)) for _, z0, _ in out]
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(norms))
    final = out[-1][2]
    assert np.linalg.norm(final) < 0.2 * np.linalg.norm(out[0][1])
    assert abs(final[0]) < 1e-6 and abs(final[2]) < 1e-6  # what is left is lateral
    assert Event.CONTRACTION_RELAXED in out[-1][0].events


def test_653_case2_stop_and_reverse():
    s = FscMpcSettings(min_speed_mps=-5.0, max_speed_mps=5.0)
    ctrl = FscMpcController(s)

    def ref(t):
        if t <= 15:
            return VehicleState(t, t, 0.0, 0.0, 0.0, 1.0, 0.0)
        if t < 20:
            return VehicleState(t, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        x, y, th = unicycle_step(15.0, 0.0, 0.0, -1.0, -0.1, t - 20)
        return VehicleState(t, x, y, 0.0, th, -1.0, -0.1)

    out = _loop(ctrl, ref, (0.0, 3.0, 0.0), 60)
    _check_contract(ctrl, out, jumps=(31,))  # the reference's unannounced stop at 15 s
    # stops while the reference is at rest (t in [15, 20]) and ends on the reference
    speeds = [abs(r.output.speed_mps) for r, _, _ in out[31:40]]
    assert all(b < a for a, b in itertools.pairwise(speeds))
    assert max(abs(x) for x in out[39][0].output.as_tuple()) < 1e-3
    assert np.linalg.norm(out[-1][2]) < 1e-3


def test_step_is_pure_and_warm_start_is_the_shifted_plan():
    ctrl = FscMpcController()
    own = VehicleState(0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0)
    mem = ctrl.reset()
    assert mem == FscMpcMemory((0.0,) * 12)
    r1 = ctrl.step(0.0, own, _ref651(0.0), ZERO, mem)
    r2 = ctrl.step(0.0, own, _ref651(0.0), ZERO, mem)
    assert r1.output == r2.output and r1.memory == r2.memory
    assert mem == FscMpcMemory((0.0,) * 12)
    plan = np.array(r1.plan).ravel()
    np.testing.assert_array_equal(np.array(r1.memory.warm)[:10], plan)
    np.testing.assert_array_equal(np.array(r1.memory.warm)[10:], plan[-2:])


def test_zero_error_tracks_the_reference_input():
    ctrl = FscMpcController()
    own = VehicleState(0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0)
    lead = VehicleState(0.0, 0.0, 0.0, 0.0, 0.3, 1.2, 0.2)
    res = ctrl.step(0.0, own, lead, ZERO, None)
    assert res.output.as_tuple() == pytest.approx((1.2, 0.2), abs=1e-5)
    assert Event.SOLVER_FAILED not in res.events


@pytest.mark.parametrize("relax", list(Relaxation))
def test_lateral_offset_at_rest_is_infeasible_and_reported(relax):
    # aligned, 0.5 m to the side of a goal at rest: y_e can only shrink to second order
    ctrl = FscMpcController(FscMpcSettings(relaxation=relax))
    own = VehicleState(0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0)
    res = ctrl.step(0.0, own, _rest(0.0), ZERO, None)
    assert Event.CONTRACTION_RELAXED in res.events
    assert SolveStatus(int(res.info["status"])) is SolveStatus.RELAXED
    assert res.info["rho_used"] > ctrl.settings.rho
    v, w = res.output.as_tuple()
    assert math.isfinite(v) and math.isfinite(w) and abs(v) <= 4 and abs(w) <= 0.8


def test_absolute_input_penalty_also_converges():
    ctrl = FscMpcController(FscMpcSettings(input_penalty=InputPenalty.ABSOLUTE))
    out = _loop(ctrl, _ref651, (0.0, 3.0, 0.0), 20)
    _check_contract(ctrl, out, jumps=(20,))
    assert np.linalg.norm(out[-1][1]) < 0.05


def test_exact_hessian_matches_finite_differences():
    ctrl = FscMpcController()
    pb = ctrl.problem(
        VehicleState(0, 0.3, 2.7, 0, 0.4, 0, 0), VehicleState(0, 0, 0, 0, 0.2, 1, 0.3), ZERO
    )
    u = np.random.default_rng(3).uniform(-0.7, 0.7, 12)
    f, g, h, _, _, _, _ = derivatives(pb, u)
    assert f == pytest.approx(cost_and_z1(pb, u)[0], rel=1e-12)
    e = 1e-5
    gn = np.array(
        [
            (cost_and_z1(pb, u + e * d)[0] - cost_and_z1(pb, u - e * d)[0]) / (2 * e)
            for d in np.eye(12)
        ]
    )
    np.testing.assert_allclose(g, gn, atol=1e-6)
    hn = np.array(
        [
            (derivatives(pb, u + e * d)[1] - derivatives(pb, u - e * d)[1]) / (2 * e)
            for d in np.eye(12)
        ]
    )
    np.testing.assert_allclose(h, hn, atol=1e-6)


def test_qp_matches_slsqp_on_random_problems():
    rng = np.random.default_rng(11)
    for _ in range(20):
        n = 8
        m = rng.normal(size=(n, n))
        hm = m @ m.T + 0.1 * np.eye(n)
        g = rng.normal(size=n) * 3
        lo, hi = -rng.uniform(0.1, 1, n), rng.uniform(0.1, 1, n)
        a = np.zeros(n)
        a[:2] = rng.normal(size=2)
        b = 0.05
        x, _, _, ok = qp_box_one_row(
            hm, g, lo, hi, a, b, np.zeros(n), np.zeros(n, bool), np.zeros(n, bool), False
        )
        assert ok

        def q(x, hm=hm, g=g):
            return 0.5 * x @ hm @ x + g @ x

        ref = minimize(
            q,
            np.zeros(n),
            jac=lambda x, hm=hm, g=g: hm @ x + g,
            method="SLSQP",
            bounds=list(zip(lo, hi, strict=True)),
            constraints=[
                {"type": "ineq", "fun": lambda x, a=a, b=b: b - a @ x, "jac": lambda x, a=a: -a}
            ],
            options={"ftol": 1e-14},
        )
        assert q(x) <= q(ref.x) + 1e-9
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12) and a @ x <= b + 1e-12
