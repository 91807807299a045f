"""Chapter 6 error models (6.3)-(6.9), the exact discrete model and the baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavform.controllers._mpc_model import (
    arc_terms,
    arc_terms2,
    error_step,
    error_step_hess,
    error_step_jac,
    reference_increment,
    unicycle_step,
)
from uavform.controllers.base import OutputKind, VelocityInput
from uavform.controllers.tracking import (
    AicardiController,
    AicardiSettings,
    AlphaAngle,
    InputBounds,
    KanayamaController,
    KanayamaSettings,
    SamsonController,
    SamsonSettings,
    error_inputs,
    error_model_rhs,
    linearized_error_model,
    polar_coordinates,
    polar_rate,
    tracking_error,
    tracking_error_rate,
    virtual_reference,
)
from uavform.errors import InvalidValueError
from uavform.types import LeaderFrameOffset, VehicleState

RNG = np.random.default_rng(20070501)


def _cases(n: int = 20):
    for _ in range(n):
        robot = (*tuple(RNG.uniform(-3, 3, 2)), RNG.uniform(-math.pi, math.pi))
        ref = (*tuple(RNG.uniform(-3, 3, 2)), RNG.uniform(-math.pi, math.pi))
        v, w, vr, wr = (
            RNG.uniform(-2, 2),
            RNG.uniform(-1, 1),
            RNG.uniform(-2, 2),
            RNG.uniform(-1, 1),
        )
        yield robot, ref, v, w, vr, wr


def test_error_rate_64_matches_finite_differences_of_exact_kinematics():
    h = 1e-5
    for robot, ref, v, w, vr, wr in _cases():

        def ze(t, robot=robot, ref=ref, v=v, w=w, vr=vr, wr=wr):
            return np.array(
                tracking_error(unicycle_step(*ref, vr, wr, t), unicycle_step(*robot, v, w, t))
            )

        fd = (ze(h) - ze(-h)) / (2 * h)
        fd[2] = (math.remainder(ze(h)[2] - ze(-h)[2], 2 * math.pi)) / (2 * h)
        got = tracking_error_rate(tuple(ze(0.0)), v, w, vr, wr)
        np.testing.assert_allclose(got, fd, atol=1e-7)


def test_error_model_66_is_64_with_error_inputs_65():
    for robot, ref, v, w, vr, wr in _cases():
        z = tracking_error(ref, robot)
        ue = error_inputs(z, v, w, vr, wr)
        np.testing.assert_allclose(
            error_model_rhs(z, w, vr, ue), tracking_error_rate(z, v, w, vr, wr), atol=1e-12
        )


def test_linearization_67_matches_jacobian_of_66():
    h = 1e-6
    for vr, wr in ((1.0, 0.0), (-0.7, 0.3), (0.0, 0.0)):
        a, b = linearized_error_model(vr, wr)

        def rhs(z, ue, vr=vr, wr=wr):
            # (6.6) with ω = ω_r − u_2
            return error_model_rhs(tuple(z), wr - ue[1], vr, tuple(ue))

        z0, u0 = np.zeros(3), np.zeros(2)
        ja = np.array([(rhs(z0 + h * e, u0) - rhs(z0 - h * e, u0)) / (2 * h) for e in np.eye(3)]).T
        jb = np.array([(rhs(z0, u0 + h * e) - rhs(z0, u0 - h * e)) / (2 * h) for e in np.eye(2)]).T
        np.testing.assert_allclose(a, ja, atol=1e-8)
        np.testing.assert_allclose(b, jb, atol=1e-8)
    a0, b0 = linearized_error_model(0.0, 0.0)
    ctrb = np.hstack([b0, a0 @ b0, a0 @ a0 @ b0])
    assert np.linalg.matrix_rank(ctrb) == 2  # controllability lost when the reference stops


def test_polar_rate_69_matches_finite_differences():
    h = 1e-6
    for robot, _, v, w, _, _ in _cases():

        def zq(t, robot=robot, v=v, w=w):
            return np.array(polar_coordinates(unicycle_step(*robot, v, w, t)))

        d = zq(h) - zq(-h)
        d[1:] = [math.remainder(x, 2 * math.pi) for x in d[1:]]
        np.testing.assert_allclose(polar_rate(tuple(zq(0.0)), v, w), d / (2 * h), atol=1e-6)


def test_polar_coordinates_defined_at_the_origin():
    dist, phi, al = polar_coordinates((0.0, 0.0, 0.5))
    assert (dist, phi, al) == (0.0, 0.0, -0.5)
    rate = polar_rate((0.0, 0.0, 0.3), 1.0, 0.2)
    assert all(math.isfinite(x) for x in rate)


def _closed_form(a):
    sa, ca = math.sin(a), math.cos(a)
    return (
        sa / a,
        (1 - ca) / a,
        (a * ca - sa) / a**2,
        (a * sa - 1 + ca) / a**2,
        -sa / a - 2 * ca / a**2 + 2 * sa / a**3,
        ca / a - 2 * sa / a**2 + 2 * (1 - ca) / a**3,
    )


def test_arc_terms_series_match_closed_forms_below_the_switch():
    for a in (0.019, -0.015, 0.01):
        np.testing.assert_allclose(arc_terms(a) + arc_terms2(a), _closed_form(a), atol=1e-9)
    lo, hi = (
        arc_terms(0.0199999) + arc_terms2(0.0199999),
        arc_terms(0.0200001) + arc_terms2(0.0200001),
    )
    np.testing.assert_allclose(lo, hi, atol=1e-6)
    assert arc_terms(0.0)[:2] == (1.0, 0.0)


def test_unicycle_step_is_exact():
    x, y, th = 1.0, -2.0, 0.7
    v, w, dt = 1.3, 0.9, 0.5
    # fine Runge-Kutta integration of (6.1)
    s = np.array([x, y, th])
    n = 2000
    hh = dt / n
    f = lambda s: np.array([v * math.cos(s[2]), v * math.sin(s[2]), w])  # noqa: E731
    for _ in range(n):
        k1 = f(s)
        k2 = f(s + hh / 2 * k1)
        k3 = f(s + hh / 2 * k2)
        k4 = f(s + hh * k3)
        s = s + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(unicycle_step(x, y, th, v, w, dt), s, atol=1e-12)


def test_error_step_equals_independent_propagation_of_both_robots():
    for robot, ref, v, w, vr, wr in _cases():
        for off in ((0.0, 0.0), (-1.5, 0.7)):
            leader = VehicleState(0.0, *ref[:2], 0.0, ref[2], vr, wr)
            rpose, _, _ = virtual_reference(leader, LeaderFrameOffset(*off))
            z0 = tracking_error(rpose, robot)
            inc = reference_increment(vr, wr, *off, 0.5)
            lead1 = unicycle_step(*ref, vr, wr, 0.5)
            leader1 = VehicleState(0.5, *lead1[:2], 0.0, lead1[2], vr, wr)
            r1, _, _ = virtual_reference(leader1, LeaderFrameOffset(*off))
            want = tracking_error(r1, unicycle_step(*robot, v, w, 0.5))
            got = error_step(z0, v, w, inc, 0.5)
            np.testing.assert_allclose(got[:2], want[:2], atol=1e-12)
            assert math.remainder(got[2] - want[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_error_step_jacobian_and_hessian_match_finite_differences():
    h = 1e-6
    for _, _, v, w, vr, wr in _cases(10):
        z = tuple(RNG.normal(size=3))
        inc = reference_increment(vr, wr, 0.3, -0.2, 0.5)
        x0 = np.array([*z, v, w])

        def f(x, inc=inc):
            return np.array(error_step(tuple(x[:3]), x[3], x[4], inc, 0.5))

        def jac(x, inc=inc):
            _, a, b = error_step_jac(tuple(x[:3]), x[3], x[4], inc, 0.5)
            return np.hstack([np.array(a).reshape(3, 3), np.array(b).reshape(3, 2)])

        jn = np.array([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(5)]).T
        np.testing.assert_allclose(jac(x0), jn, atol=1e-8)
        hn = np.array([(jac(x0 + h * e) - jac(x0 - h * e)) / (2 * h) for e in np.eye(5)])
        hx, hy = error_step_hess(z, v, w, inc, 0.5)
        np.testing.assert_allclose(np.array(hx).reshape(5, 5), hn[:, 0, :], atol=1e-7)
        np.testing.assert_allclose(np.array(hy).reshape(5, 5), hn[:, 1, :], atol=1e-7)


# --------------------------------------------------------------------------------------
# Baselines


def _run(ctrl, ref_fn, start, dt, n):
    x, y, th = start
    us, errs = [], []
    for k in range(n):
        t = k * dt
        r = ref_fn(t)
        own = VehicleState(t, x, y, 0.0, th, 0.0, 0.0)
        res = ctrl.step(t, own, r, LeaderFrameOffset(0.0, 0.0), None)
        assert isinstance(res.output, VelocityInput)
        v, w = res.output.as_tuple()
        us.append((v, w))
        errs.append(tracking_error((r.north_m, r.east_m, r.heading_rad), (x, y, th)))
        x, y, th = unicycle_step(x, y, th, v, w, dt)
    r = ref_fn(n * dt)
    errs.append(tracking_error((r.north_m, r.east_m, r.heading_rad), (x, y, th)))
    return np.array(us), np.array(errs)


def _ref651(t):
    if t < 10 - 1e-9:
        return VehicleState(t, t, 0.0, 0.0, 0.0, 1.0, 0.0)
    if t < 20 - 1e-9:
        return VehicleState(t, 10.0, t - 10, 0.0, math.pi / 2, 1.0, 0.0)
    return VehicleState(t, t - 10, 10.0, 0.0, 0.0, 1.0, 0.0)


@pytest.mark.parametrize(
    ("ctrl", "published"),
    [(KanayamaController(), 596.1606), (SamsonController(), 621.0847)],
)
def test_tracking_baselines_on_651_converge_and_reproduce_table_61(ctrl, published):
    assert ctrl.output_kind is OutputKind.VELOCITY and ctrl.leader_input is VehicleState
    us, errs = _run(ctrl, _ref651, (0.0, 3.0, 0.0), 0.1, 300)
    assert np.linalg.norm(errs[-1]) < 1e-4
    assert np.linalg.norm(errs[99]) < 1e-3  # converged before the first perturbation
    # Table 6.1's metric: Σ‖u_k‖² (no δT) over t_k ≤ 29 s
    assert float(np.sum(us[:291] ** 2)) == pytest.approx(published, abs=1e-3)


def _rest(t):
    return VehicleState(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    "start",
    [
        (1.0, 0.0, math.pi / 2),
        (-0.5, 0.867, math.pi / 2),
        (-0.5, -0.867, math.pi / 2),
        (2.0, 1.0, -2.5),
    ],
)
def test_aicardi_stabilizes(start):
    _, errs = _run(AicardiController(), _rest, start, 0.05, 200)
    assert np.linalg.norm(errs[-1]) < 1e-6


def test_aicardi_thesis_alpha_is_the_wrapped_law_off_the_branch_cut():
    """Away from φ's cut and for |α| < π the two conventions are the same law; on the cut
    (start [1, 0, π/2]) THESIS starts from α = φ − θ = −π − π/2, the wrapped one from π/2."""
    thesis = AicardiController(AicardiSettings(alpha=AlphaAngle.THESIS))
    wrapped = AicardiController()
    off = LeaderFrameOffset(0.0, 0.0)
    own = VehicleState(0.0, -0.5, 0.867, 0.0, math.pi / 2, 0.0, 0.0)
    a = thesis.step(0.0, own, _rest(0.0), off, thesis.reset())
    b = wrapped.step(0.0, own, _rest(0.0), off, None)
    assert a.output.as_tuple() == pytest.approx(b.output.as_tuple(), abs=1e-12)
    assert a.memory == pytest.approx(math.pi / 2)  # the continuous heading is carried
    on_cut = VehicleState(0.0, 1.0, 0.0, 0.0, math.pi / 2, 0.0, 0.0)
    a = thesis.step(0.0, on_cut, _rest(0.0), off, None)
    b = wrapped.step(0.0, on_cut, _rest(0.0), off, None)
    assert a.info["alpha_rad"] == pytest.approx(-3 * math.pi / 2)  # atan2(-0.0, -1) = -π
    assert b.info["alpha_rad"] == pytest.approx(math.pi / 2)
    # the continuous heading: crossing ±π does not jump α by 2π
    m = math.pi - 0.01
    own2 = VehicleState(0.0, -0.5, 0.867, 0.0, -math.pi + 0.01, 0.0, 0.0)
    a = thesis.step(0.0, own2, _rest(0.0), off, m)
    assert a.memory == pytest.approx(math.pi + 0.01)


def test_aicardi_alpha_setting_validated():
    with pytest.raises(InvalidValueError, match="alpha"):
        AicardiSettings(alpha="thesis")  # type: ignore[arg-type]


def test_aicardi_at_goal_gives_zero_and_no_nan():
    ctrl = AicardiController()
    for th in (0.0, 1e-12, math.pi):
        res = ctrl.step(
            0.0, VehicleState(0, 0.0, 0.0, 0, th, 0, 0), _rest(0.0), LeaderFrameOffset(0, 0), None
        )
        v, w = res.output.as_tuple()
        assert math.isfinite(v) and math.isfinite(w) and v == 0.0


def test_samson_at_zero_heading_error_and_bounds_clip():
    s = SamsonSettings(bounds=InputBounds(0.5, 0.3))
    ctrl = SamsonController(s)
    res = ctrl.step(
        0.0, VehicleState(0, 0, 3, 0, 0, 0, 0), _ref651(0.0), LeaderFrameOffset(0, 0), None
    )
    v, w = res.output.as_tuple()
    assert abs(v) <= 0.5 and abs(w) <= 0.3 and res.info["saturated"] == 1.0
    us, _ = _run(
        KanayamaController(KanayamaSettings(bounds=InputBounds(4.0, 0.8))),
        _ref651,
        (0.0, 3.0, 0.0),
        0.1,
        300,
    )
    assert np.all(np.abs(us[:, 0]) <= 4.0) and np.all(np.abs(us[:, 1]) <= 0.8)


def test_offset_setpoint_tracks_virtual_reference():
    off = LeaderFrameOffset(-2.0, 1.0)
    leader = VehicleState(0.0, 1.0, 2.0, 0.0, 0.5, 1.0, 0.0)
    pose, vr, wr = virtual_reference(leader, off)
    c, s = math.cos(0.5), math.sin(0.5)
    assert pose[:2] == pytest.approx((1.0 - 2 * c - s, 2.0 - 2 * s + c))
    assert (vr, wr) == (1.0, 0.0)


@pytest.mark.parametrize(
    ("cls", "field"),
    [(KanayamaSettings, "k_x"), (SamsonSettings, "k_1"), (AicardiSettings, "k_1")],
)
def test_bad_gains_raise(cls, field):
    with pytest.raises(InvalidValueError, match=field):
        cls(**{field: -1.0})
    with pytest.raises(InvalidValueError, match="max_speed_mps"):
        InputBounds(max_speed_mps=0.0)
