"""FSC-MPC (6.15): settings validation, the tailored SQP against SLSQP, closed loops of §6.5."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from uavform.controllers._mpc_model import (
    error_step,
    error_step_all,
    error_step_hess,
    error_step_jac,
    polar_output,
    polar_output_derivs,
    unicycle_step,
)
from uavform.controllers._mpc_reference import reference_solve
from uavform.controllers._mpc_sqp import (
    constraint as _constraint,
)
from uavform.controllers._mpc_sqp import (
    cost_and_z1,
    derivatives,
    first_state,
    min_first_state,
    qp_box_one_row,
)
from uavform.controllers.base import Event, LeaderPlan, OutputKind
from uavform.controllers.fsc_mpc import (
    FscMpcController,
    FscMpcMemory,
    FscMpcSettings,
    InputPenalty,
    MpcState,
    Relaxation,
    SolveStatus,
    diag,
)
from uavform.controllers.tracking import (
    polar_coordinates,
    relative_pose,
    tracking_error,
    virtual_reference,
)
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


STARTS_652 = [(1.0, 0.0, math.pi / 2), (-0.5, 0.867, math.pi / 2), (-0.5, -0.867, math.pi / 2)]


@pytest.mark.parametrize("start", STARTS_652)
def test_652_cartesian_state_stalls_at_an_aligned_lateral_offset(start):
    """With z = z_e (6.3) and P = I, (6.15) cannot be met once the robot is aligned beside
    the goal (y_e shrinks only to second order): the error decreases monotonically to a
    small lateral offset and every later step reports CONTRACTION_RELAXED
    (docs/thesis_tables.md) — why stabilization uses the polar state."""
    ctrl = FscMpcController(FscMpcSettings(state=MpcState.CARTESIAN))
    out = _loop(ctrl, _rest, start, 20)
    _check_contract(ctrl, out)
    norms = [float(np.linalg.norm(z0)) for _, z0, _ in out]
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(norms))
    final = out[-1][2]
    assert np.linalg.norm(final) < 0.2 * np.linalg.norm(out[0][1])
    assert abs(final[0]) < 1e-6 and abs(final[2]) < 1e-6  # what is left is lateral
    assert abs(final[1]) > 0.02
    assert Event.CONTRACTION_RELAXED in out[-1][0].events


def _zq(z_e):
    """(6.8) of the goal at the origin seen from the robot (the error's polar form)."""
    return polar_coordinates(relative_pose((0.0, 0.0, 0.0), z_e))


@pytest.mark.parametrize("state", [MpcState.POLAR, MpcState.AUTO])
@pytest.mark.parametrize("start", STARTS_652)
def test_652_polar_state_reaches_the_goal_within_10_s(start, state):
    """§6.5.2: with z = z_q (6.8) the FSC-MPC stabilizes the robot at [0, 0, 0] within the
    thesis' 10 s, contracting ‖z_q‖ (6.15) at every step, inputs within U."""
    ctrl = FscMpcController(FscMpcSettings(state=state))
    dt = ctrl.settings.dt_s
    x, y, th = start
    mem = ctrl.reset()
    s = ctrl.settings
    for k in range(20):
        own = VehicleState(k * dt, x, y, 0.0, th, 0.0, 0.0)
        res = ctrl.step(k * dt, own, _rest(k * dt), ZERO, mem)
        mem = res.memory
        v, w = res.output.as_tuple()
        assert s.min_speed_mps <= v <= s.max_speed_mps
        assert s.min_turn_rate_rad_s <= w <= s.max_turn_rate_rad_s
        assert all(math.isfinite(val) for val in res.info.values())
        x1, y1, th1 = unicycle_step(x, y, th, v, w, dt)
        dist = math.hypot(x, y)
        if dist > s.polar_min_range_m:
            assert res.info["polar"] == 1.0
            status = SolveStatus(int(res.info["status"]))
            assert status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL), k  # never relaxed
            # realized contraction of z_q, with φ, α re-measured by (6.8)
            n0 = float(np.linalg.norm(_zq((x, y, th))))
            n1 = float(np.linalg.norm(_zq((x1, y1, th1))))
            assert n1 <= s.rho * n0 + s.contraction_abs_tol * 1.01, (k, n0, n1)
        x, y, th = x1, y1, th1
    assert math.hypot(x, y) < 1e-2
    assert abs(math.remainder(th, 2 * math.pi)) < 1e-2


def test_653_case1_reference_stops_and_the_robot_parks_on_it():
    """§6.5.3 case 1: the reference backs up on an arc and stops at 5 s; AUTO tracks it in z_e,
    then stabilizes at its final pose in z_q."""
    ctrl = FscMpcController(FscMpcSettings(state=MpcState.AUTO))

    def ref(t):
        x, y, th = unicycle_step(0.0, 0.0, math.pi / 2, -1.0, 0.1, min(t, 5.0))
        v, w = (-1.0, 0.1) if t < 5.0 - 1e-9 else (0.0, 0.0)
        return VehicleState(t, x, y, 0.0, th, v, w)

    out = _loop(ctrl, ref, (10.0, 10.0, math.pi / 2), 60)
    polar = [r.info["polar"] for r, _, _ in out]
    assert polar[:10] == [0.0] * 10  # tracking while the reference moves
    assert 1.0 in polar[10:]
    assert np.linalg.norm(out[-1][2]) < 1e-2


def test_polar_problem_state_is_68_of_the_relative_pose():
    """The polar state the MPC contracts is (6.8) as printed (φ = atan2(−y, −x), α = φ − θ)
    of the robot in the goal frame, and the lifted map of the prediction agrees with it."""
    ctrl = FscMpcController(FscMpcSettings(state=MpcState.POLAR))
    rng = np.random.default_rng(8)
    for _ in range(50):
        lead = VehicleState(0, *rng.uniform(-2, 2, 2), 0.0, rng.uniform(-3, 3), 0.0, 0.0)
        own = VehicleState(0, *rng.uniform(-2, 2, 2), 0.0, rng.uniform(-3, 3), 0.0, 0.0)
        pb = ctrl.problem(own, lead, ZERO)
        rel = relative_pose(
            (lead.north_m, lead.east_m, lead.heading_rad),
            (own.north_m, own.east_m, own.heading_rad),
        )
        np.testing.assert_allclose(pb.output(pb.z0), polar_coordinates(rel), atol=1e-12)
        _, phi, alpha = polar_coordinates(rel)
        assert phi == pytest.approx(math.atan2(-rel[1], -rel[0]), abs=1e-12)
        assert math.remainder(alpha - (phi - rel[2]), 2 * math.pi) == pytest.approx(0, abs=1e-12)


def test_polar_output_derivatives_match_finite_differences():
    rng = np.random.default_rng(4)
    e = 1e-6
    for _ in range(30):
        z = tuple(rng.uniform(-2, 2, 3))
        prev = math.atan2(z[1], z[0]) + rng.choice([-2 * math.pi, 0.0, 2 * math.pi])
        y, jac, hh = polar_output_derivs(z, prev, 2 * math.pi, 1e-9)
        assert y == pytest.approx(polar_output(z, prev, 2 * math.pi))
        assert abs(y[2] - prev) <= math.pi
        jn = np.array(
            [
                (
                    np.array(polar_output(tuple(z + e * d), prev, 0.0))
                    - polar_output(tuple(z - e * d), prev, 0.0)
                )
                / (2 * e)
                for d in np.eye(3)
            ]
        ).T
        np.testing.assert_allclose(np.array(jac).reshape(3, 3), jn, atol=1e-6)
        for m, (ixx, ixy, iyy) in ((0, (0, 1, 2)), (2, (3, 4, 5)), (1, (3, 4, 5))):
            hn = np.array(
                [
                    (
                        np.array(polar_output_derivs(tuple(z + e * d), prev, 0.0, 1e-9)[1])
                        - polar_output_derivs(tuple(z - e * d), prev, 0.0, 1e-9)[1]
                    ).reshape(3, 3)[m, :2]
                    / (2 * e)
                    for d in np.eye(3)[:2]
                ]
            )
            np.testing.assert_allclose(hn, [[hh[ixx], hh[ixy]], [hh[ixy], hh[iyy]]], atol=1e-5)


def test_fused_error_step_matches_the_separate_functions():
    rng = np.random.default_rng(9)
    for _ in range(100):
        z = tuple(rng.uniform(-2, 2, 3))
        v = rng.uniform(-4, 4)
        w = rng.choice([rng.uniform(-0.8, 0.8), rng.uniform(-0.03, 0.03)])
        inc = tuple(rng.uniform(-1, 1, 3))
        zn, a, b, hx, hy = error_step_all(z, v, w, inc, 0.5)
        z2, a2, b2 = error_step_jac(z, v, w, inc, 0.5)
        hx2, hy2 = error_step_hess(z, v, w, inc, 0.5)
        np.testing.assert_allclose(zn, z2, atol=1e-14)
        np.testing.assert_allclose(a, a2, atol=1e-14)
        np.testing.assert_allclose(b, b2, atol=1e-13)
        np.testing.assert_allclose(hx, hx2, atol=1e-12)
        np.testing.assert_allclose(hy, hy2, atol=1e-12)


@pytest.mark.parametrize("state", [MpcState.CARTESIAN, MpcState.POLAR])
def test_feasibility_search_finds_the_box_minimum_of_the_first_state(state):
    """min_first_state (the 2-D search over u_0) against a dense brute-force grid."""
    ctrl = FscMpcController(FscMpcSettings(state=state))
    rng = np.random.default_rng(21)
    vs = np.linspace(-4, 4, 161)
    ws = np.linspace(-0.8, 0.8, 161)
    for _ in range(6):
        own = VehicleState(0, *rng.uniform(-3, 3, 2), 0.0, rng.uniform(-3, 3), 0.0, 0.0)
        lead = VehicleState(0, 0.0, 0.0, 0.0, 0.0, *rng.choice([(0.0, 0.0), (1.0, 0.2)]))
        pb = ctrl.problem(own, lead, ZERO)
        v, w, m = min_first_state(pb, (0.0, 0.0), -math.inf)
        assert -4 <= v <= 4 and -0.8 <= w <= 0.8
        assert m == pytest.approx(_constraint(pb, first_state(pb, v, w)) + pb.kappa, rel=1e-12)
        brute = min(_constraint(pb, first_state(pb, a, b)) for a in vs for b in ws) + pb.kappa
        assert m <= brute + 1e-9 * (1 + brute)


def test_semidefinite_p_is_accepted_and_new_fields_validated():
    FscMpcSettings(p=diag(1.0, 1.0, 0.0))  # §7.3.2
    assert FscMpcSettings().state is MpcState.AUTO
    for kwargs, name in (
        ({"p": diag(0.0, 0.0, 0.0)}, "p"),
        ({"state": "polar"}, "state"),
        ({"polar_min_range_m": -1.0}, "polar_min_range_m"),
        ({"max_relaxed_iterations": 0}, "max_relaxed_iterations"),
    ):
        with pytest.raises(InvalidValueError) as err:
            FscMpcSettings(**kwargs)
        assert err.value.field == name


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
    ctrl = FscMpcController(FscMpcSettings(relaxation=relax, state=MpcState.CARTESIAN))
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


@pytest.mark.parametrize(
    ("state", "lead"),
    [
        (MpcState.CARTESIAN, VehicleState(0, 0, 0, 0, 0.2, 1, 0.3)),
        (MpcState.POLAR, VehicleState(0, 0, 0, 0, 0.2, 0, 0)),
        (MpcState.POLAR, VehicleState(0, 0, 0, 0, 0.2, 1, 0.3)),
    ],
)
def test_exact_hessian_matches_finite_differences(state, lead):
    ctrl = FscMpcController(FscMpcSettings(state=state))
    pb = ctrl.problem(VehicleState(0, 0.3, 2.7, 0, 0.4, 0, 0), lead, ZERO)
    assert pb.polar is (state is MpcState.POLAR)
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
    np.testing.assert_allclose(h, hn, atol=1e-6 * (1 + np.max(np.abs(h))))
    # the constraint (6.15) c(u_0): gradient and Hessian

    def c(x):
        return _constraint(pb, cost_and_z1(pb, x)[1])

    cg, ch = np.array(derivatives(pb, u)[5]), np.array(derivatives(pb, u)[6])
    cgn = [(c(u + e * d) - c(u - e * d)) / (2 * e) for d in np.eye(12)[:2]]
    np.testing.assert_allclose(cg, cgn, atol=1e-7)
    chn = [
        (np.array(derivatives(pb, u + e * d)[5]) - derivatives(pb, u - e * d)[5]) / (2 * e)
        for d in np.eye(12)[:2]
    ]
    np.testing.assert_allclose(ch, chn, atol=1e-6)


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


# ------------------------------------------------------------------------------------------
# §7.2 Step 1: the leader's transmitted plan builds the virtual reference trajectory


def _ch7_settings(**kw):
    """§7.3.2's FSC-MPC data (H = 4, ρ = 0.999, Q = diag(10, 5, 1), P = diag(1, 1, 0))."""
    base = {
        "horizon": 4,
        "rho": 0.999,
        "q": diag(10.0, 5.0, 1.0),
        "p": diag(1.0, 1.0, 0.0),
        "min_turn_rate_rad_s": -0.5,
        "max_turn_rate_rad_s": 0.5,
    }
    return FscMpcSettings(**(base | kw))


def test_class_declares_it_consumes_a_leader_plan():
    assert FscMpcController.leader_input is LeaderPlan


def test_steady_plan_is_bit_for_bit_the_held_input():
    """A plan repeating the leader's current input is exactly the held-input problem (so
    the Ch. 6 runs with a scripted reference are unchanged)."""
    ctrl = FscMpcController()
    own = VehicleState(2.0, 1.5, 2.2, 0.0, 0.4, 0.0, 0.0)
    lead = VehicleState(2.0, 2.0, 0.0, 0.0, 0.1, 1.0, 0.2)
    sp = LeaderFrameOffset(-2.0, 1.0)
    mem = FscMpcMemory((0.7, 0.1) * 6)
    held = ctrl.step(2.0, own, lead, sp, mem)
    for plan in ((), ((1.0, 0.2),) * 64, ((1.0, 0.2),)):
        got = ctrl.step(2.0, own, LeaderPlan(lead, plan, 0.5), sp, mem)
        assert got.output == held.output and got.memory == held.memory and got.info == held.info


def test_planned_reference_trajectory_is_71_of_the_leader_rollout():
    """Independent check of (7.1)-(7.3) along the horizon: roll the leader out with its plan
    and the robot with some inputs (exact arcs), take the virtual reference (7.1) of every
    predicted leader pose and the tracking error (6.3); the problem's one-step-per-horizon-
    step reference increments must give the same z_e(k+i)."""
    g = FscMpcSettings(horizon=5)
    ctrl = FscMpcController(g)
    lead = VehicleState(3.0, 1.0, -2.0, 0.0, 0.7, 1.3, -0.1)
    plan = ((1.3, -0.1), (0.0, 0.0), (-1.0, -0.15), (2.0, 0.4), (0.5, 0.0))
    sp = LeaderFrameOffset(-5.0, 2.0)
    own = VehicleState(3.0, -3.0, -4.0, 0.0, 0.2, 0.0, 0.0)
    pb = ctrl.problem(own, LeaderPlan(lead, plan, g.dt_s), sp)
    u = [(0.5, 0.3), (-1.0, 0.8), (2.0, -0.4), (0.0, 0.0), (3.5, 0.1)]
    ln, le, lh = lead.north_m, lead.east_m, lead.heading_rad
    x, y, th = own.north_m, own.east_m, own.heading_rad
    z = pb.z0
    for i in range(g.horizon):
        ln, le, lh = unicycle_step(ln, le, lh, *plan[i], g.dt_s)
        x, y, th = unicycle_step(x, y, th, *u[i], g.dt_s)
        z = error_step(z, *u[i], pb.ref_inc[i], g.dt_s)
        ref, vr, wr = virtual_reference(VehicleState(0.0, ln, le, 0.0, lh, *plan[i]), sp)
        want = tracking_error(ref, (x, y, th))
        assert z[:2] == pytest.approx(want[:2], abs=1e-12)
        assert math.remainder(z[2] - want[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        # the feed-forward of the error-input penalty (6.5) follows the plan too
        assert (pb.ref_speeds_mps[i], pb.ref_turn_rates_rad_s[i]) == (vr, wr)


def test_plan_sampling_short_plan_stale_state_and_fallbacks():
    ctrl = FscMpcController(FscMpcSettings(horizon=4))
    lead = VehicleState(10.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    # too short: the last planned input is held beyond the plan's end
    _, ui = ctrl.leader_inputs(LeaderPlan(lead, ((0.0, 0.0), (2.0, 0.1)), 0.5), 10.0)
    assert ui == [(0.0, 0.0), (2.0, 0.1), (2.0, 0.1), (2.0, 0.1)]
    # empty: the state's own input over the whole horizon; a bare state likewise
    assert ctrl.leader_inputs(LeaderPlan(lead, (), 0.5), 10.0)[1] == [(1.0, 0.0)] * 4
    assert ctrl.leader_inputs(lead, 10.0) == (lead, [(1.0, 0.0)] * 4)
    # a plan with a finer spacing than δT is sampled at the middle of each δT
    fine = tuple((0.1 * k, 0.0) for k in range(20))
    assert [v for v, _ in ctrl.leader_inputs(LeaderPlan(lead, fine, 0.25), 10.0)[1]] == (
        pytest.approx([0.1, 0.3, 0.5, 0.7])
    )
    # a state 0.3 s older than the sample: moved along the plan to t_s, then sampled
    old = VehicleState(9.7, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    st, ui = ctrl.leader_inputs(LeaderPlan(old, ((2.0, 0.0), (0.0, 0.0)), 0.5), 10.0)
    assert (st.t_s, st.north_m, st.east_m) == pytest.approx((10.0, 0.6, 0.0))
    assert ui == [(0.0, 0.0)] * 4  # 10.0 + 0.25 s falls in the plan's second interval


def test_auto_takes_polar_only_when_the_reference_rests_over_the_whole_horizon():
    """§7.3.2's stops are temporary: with the plan the follower sees the leader drive on
    and keeps tracking in z_e instead of stabilizing in z_q (which could turn it round)."""
    ctrl = FscMpcController(_ch7_settings())
    rest = VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    own = VehicleState(0.0, -5.3, 2.1, 0.0, 0.4, 0.0, 0.0)
    sp = LeaderFrameOffset(-5.0, 2.0)
    assert ctrl.problem(own, LeaderPlan(rest, ((0.0, 0.0),) * 4, 0.5), sp).polar
    assert ctrl.problem(own, rest, sp).polar  # no plan: the current input is held
    moves_on = LeaderPlan(rest, ((0.0, 0.0),) * 3 + ((1.0, 0.0),), 0.5)
    assert not ctrl.problem(own, moves_on, sp).polar


@pytest.mark.parametrize(("eps", "cycles"), [(1e-6, True), (1e-3, False)])
def test_semidefinite_p_deadbeat_position_flips_the_heading_unless_eps_allows_slack(eps, cycles):
    """With P = diag(1, 1, 0) and no position error, (6.15) demands the position error stay
    (within ε) zero; to first order that is θ_e(k+1) = −θ_e(k): a heading 2-cycle that
    never decays (the §7.3.2 robot-5 limit cycle).  ε = 1e-3 m (position bound
    ε/√(1−ρ²) ≈ 0.022 m) lets the cost bring the heading in."""
    ctrl = FscMpcController(_ch7_settings(contraction_abs_tol=eps))
    mem = ctrl.reset()
    x, y, th = 0.0, 0.0, 0.05
    thetas = []
    for k in range(40):
        t = 0.5 * k
        lead = VehicleState(t, t, 0.0, 0.0, 0.0, 1.0, 0.0)
        res = ctrl.step(t, VehicleState(t, x, y, 0.0, th, 0.0, 0.0), lead, ZERO, mem)
        mem = res.memory
        thetas.append(res.info["theta_e_rad"])
        x, y, th = unicycle_step(x, y, th, *res.output.as_tuple(), 0.5)
    assert math.hypot(x - 20.0, y) < 0.03
    if cycles:
        assert thetas[-1] == pytest.approx(-thetas[-2], rel=1e-3)
        assert abs(thetas[-1]) == pytest.approx(0.05, rel=1e-2)
    else:
        assert max(abs(t) for t in thetas[-10:]) < 1e-3
