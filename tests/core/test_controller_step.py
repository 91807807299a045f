"""The per-step fast paths of C1-C3 (issue 11) against the plain composition of their
equations: each ``step()`` must return, to the bit, what the one-function-per-equation
forms give when called one by one as the thesis writes the laws (4.15), (4.24), (4.30) —
the switching closures with their folded unit constants, the info mapping, the α-β
tracker built inline and the gains' products taken once."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest

from uavform.controllers._formation import (
    Guards,
    Switching,
    g_solve,
    measure,
    s_terms,
    sliding_terms,
    vk_squared_term,
)
from uavform.controllers.base import ControllerStep, ExtendedInput, StepInfo
from uavform.controllers.feedback_linearization import (
    FeedbackLinearizationController,
    FeedbackLinearizationSettings,
)
from uavform.controllers.robust import (
    LeaderTrack,
    LeaderTrackerSettings,
    RobustController,
    RobustSettings,
    track_leader,
)
from uavform.controllers.sliding_mode import SlidingModeController, SlidingModeSettings
from uavform.kinematics import formation_rates
from uavform.types import FormationSetpoint, Pose, VehicleState, wrap_pi

RNG = np.random.default_rng(23)
KINDS = (Switching.SIGN, Switching.ARCTAN, Switching.SATURATION)


def _s(kind: Switching, x: float, width: float) -> float:
    """s(x) written independently of Switching's closures."""
    if kind is Switching.ARCTAN:
        return math.atan(x / width)
    if kind is Switching.SATURATION:
        return min(max(x / width, -1.0), 1.0)
    return float((x > 0.0) - (x < 0.0))


def _bits(x: float) -> str:
    return float(x).hex()


def _xs() -> list[float]:
    return [*(float(x) for x in RNG.uniform(-6.0, 6.0, 300)), 0.0, -0.0, 1.0, -1.0, 1e-300]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("width", [0.5, 1.0, 2.5])
@pytest.mark.parametrize(("c", "a"), [(1.0, 1.0), (0.3, 0.8), (0.0, 1.0), (1.0, 0.5), (2.0, 1.0)])
def test_switching_closures_are_the_componentwise_terms(kind, width, c, a):
    """φ(r) = c·r + a·s(r) and β1 s(e) per component, the unit constants folded (x·1 and
    x/1 are x exactly): the same bits as the unfolded arithmetic."""
    phi = SlidingModeSettings(linear_gain=c, switching_gain=a, switching=kind,
                              switching_width=width).phi_function()  # fmt: skip
    beta_s = kind.closure(width, "e1, e2", "b1 * S(e1), b2 * S(e2)", b1=a, b2=c)
    s = kind.function(width)
    xs = _xs()
    for x1, x2 in zip(xs, reversed(xs), strict=True):
        want = (c * x1 + a * _s(kind, x1, width), c * x2 + a * _s(kind, x2, width))
        assert [_bits(v) for v in phi(x1, x2)] == [_bits(v) for v in want]
        want = (a * _s(kind, x1, width), c * _s(kind, x2, width))
        assert [_bits(v) for v in beta_s(x1, x2)] == [_bits(v) for v in want]
        assert _bits(s(x1)) == _bits(_s(kind, x1, width)) == _bits(kind.apply(x1, width))


def test_switching_closure_folds_only_unit_constants():
    unit_width = Switching.ARCTAN.closure(1.0, "r", "c * r + a * S(r)", c=1.0, a=0.5)
    assert unit_width(0.7) == 0.7 + 0.5 * math.atan(0.7)
    assert {"atan", "a"} == set(unit_width.__code__.co_names)  # c·r and r/1 folded
    wide = Switching.ARCTAN.closure(2.0, "r", "c * r + a * S(r)", c=1.0, a=0.5)
    assert wide(0.7) == 0.7 + 0.5 * math.atan(0.7 / 2.0)
    assert {"atan", "a", "width"} == set(wide.__code__.co_names)


def test_step_info_reads_as_its_dict():
    kind = StepInfo.named("e1", "e2", "r1")
    info = kind()
    info._values = (1.5, -0.25, 3.0)
    plain = {"e1": 1.5, "e2": -0.25, "r1": 3.0}
    assert info == plain and plain == info and dict(info) == plain
    assert list(info) == list(plain) and list(info.items()) == list(plain.items())
    assert len(info) == 3
    assert info["e2"] == -0.25 and info.get("nope", 7.0) == 7.0 and "r1" in info
    assert "nope" not in info and repr(info) == repr(plain)
    with pytest.raises(KeyError):
        info["nope"]
    with pytest.raises(TypeError):
        hash(info)
    other = kind()
    other._values = (1.5, -0.25, 3.0)
    assert other == info and {**other} == plain
    other._values = (1.5, -0.25, 3.5)
    assert other != info and info != {"e1": 1.5, "e2": -0.25}
    with pytest.raises(ValueError, match="repeated"):
        StepInfo.named("e1", "e1")
    assert StepInfo.named("e1", "e2", "r1") is kind
    again = pickle.loads(pickle.dumps(info))
    assert type(again) is kind and again == info and copy.deepcopy(info) == info
    step = ControllerStep(ExtendedInput(0.1, 0.2), None, frozenset(), info)
    assert step == ControllerStep(ExtendedInput(0.1, 0.2), None, frozenset(), plain)
    assert pickle.loads(pickle.dumps(step)) == step


def _alpha_beta(memory: LeaderTrack, pose: Pose, a: float, b: float) -> LeaderTrack:
    """The α-β update as written in robust.track_leader's docstring, checked constructor."""
    dt = pose.t_s - memory.t_s
    pn = memory.north_m + memory.vel_north_mps * dt
    pe = memory.east_m + memory.vel_east_mps * dt
    ph = memory.heading_rad + memory.turn_rate_rad_s * dt
    rn, re, rh = pose.north_m - pn, pose.east_m - pe, wrap_pi(pose.heading_rad - ph)
    return LeaderTrack(
        pose.t_s, pn + a * rn, pe + a * re, wrap_pi(ph + a * rh),
        memory.vel_north_mps + b * rn / dt, memory.vel_east_mps + b * re / dt,
        memory.turn_rate_rad_s + b * rh / dt, memory.samples + 1,
    )  # fmt: skip


@pytest.mark.parametrize(("a", "b"), [(1.0, 1.0), (0.5, 0.2)])
def test_track_leader_is_the_alpha_beta_update(a, b):
    settings = LeaderTrackerSettings(alpha=a, beta=b)
    poses = [
        Pose(0.1 * k, 3.0 * k + float(RNG.normal()), -2.0 * k, 0.0,
             wrap_pi(3.1 + 0.05 * k + 0.01 * float(RNG.normal())))
        for k in range(40)
    ]  # fmt: skip
    track = track_leader(None, poses[0], settings)
    assert track == LeaderTrack(0.0, poses[0].north_m, poses[0].east_m, poses[0].heading_rad,
                                0.0, 0.0, 0.0, 1)  # fmt: skip
    second = track_leader(track, poses[1], settings)
    assert second.samples == 2 and second.vel_north_mps == (
        (poses[1].north_m - poses[0].north_m) / 0.1
    )
    track = second
    for pose in poses[2:]:
        assert track_leader(track, dataclasses.replace(pose, t_s=track.t_s), settings) is track
        new = track_leader(track, pose, settings)
        assert type(new) is LeaderTrack and new == _alpha_beta(track, pose, a, b)
        with pytest.raises(dataclasses.FrozenInstanceError):
            new.t_s = 0.0  # type: ignore[misc]
        track = new


def _random_case():
    """A follower, a leader (with V̇_j, ω̇_j) and a set point with rates, none guarded."""
    while True:
        nj, ej, nk, ek = (float(x) for x in RNG.uniform(-400, 400, 4))
        psij, psik = (float(x) for x in RNG.uniform(-math.pi, math.pi, 2))
        vk = float(RNG.uniform(2.0, 35.0)) * float(RNG.choice([-1.0, 1.0]))
        leader = VehicleState(1.0, nj, ej, 100.0, psij, float(RNG.uniform(5.0, 30.0)),
                              float(RNG.uniform(-0.3, 0.3)), 0.0, float(RNG.uniform(-1, 1)),
                              float(RNG.uniform(-0.05, 0.05)))  # fmt: skip
        own = VehicleState(1.0, nk, ek, 100.0, psik, vk, 0.0)
        sp = FormationSetpoint(*(float(x) for x in RNG.uniform(
            [5.0, 1.6, 0.0, -2.0, -0.1, -0.5, -0.01], [300.0, 4.7, 0.0, 2.0, 0.1, 0.5, 0.01]
        )))  # fmt: skip
        if math.hypot(nj - nk, ej - ek) > 2.0:
            return own, leader, sp


def _errors(own, lead_pose, vj, wj, sp):
    l, eta, gam, v, e1, e2, events = measure(own, lead_pose, sp, Guards())
    assert not events
    ldot, etadot = formation_rates(l, eta, gam, v, vj, wj)
    ed1, ed2 = sp.range_rate_mps - ldot, sp.bearing_rate_rad_s - etadot
    return l, eta, gam, v, e1, e2, ed1, ed2, ldot, etadot


@pytest.mark.parametrize("k", [(2.0, 2.0), (1.5, 0.7)])
def test_c1_step_is_4_15_composed(k):
    ctrl = FeedbackLinearizationController(FeedbackLinearizationSettings(*k))
    for _ in range(300):
        own, lead, sp = _random_case()
        l, eta, gam, v, e1, e2, ed1, ed2, _, _ = _errors(
            own, lead, lead.speed_mps, lead.turn_rate_rad_s, sp
        )
        s1, s2 = s_terms(l, eta, gam, v, lead.speed_mps, lead.turn_rate_rad_s,
                         lead.speed_rate_mps2, lead.turn_accel_rad_s2)  # fmt: skip
        w1 = -sp.range_accel_mps2 + s1 - k[0] * ed1 - e1
        w2 = -sp.bearing_accel_rad_s2 + s2 - k[1] * ed2 - e2
        res = ctrl.step(1.0, own, lead, sp, None)
        assert res.output.as_tuple() == g_solve(l, gam, v, w1, w2)
        assert dict(res.info) == {"e1": e1, "e2": e2, "e1_dot": ed1, "e2_dot": ed2}
        assert type(res) is ControllerStep and type(res.output) is ExtendedInput


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("c", "a", "width"), [(1.0, 1.0, 1.0), (0.3, 0.8, 0.5)])
def test_c2_step_is_4_24_composed(kind, c, a, width):
    st = SlidingModeSettings(k1=1.5, k2=2.0, linear_gain=c, switching_gain=a, switching=kind,
                             switching_width=width)  # fmt: skip
    ctrl = SlidingModeController(st)
    for _ in range(200):
        own, lead, sp = _random_case()
        vj, wj = lead.speed_mps, lead.turn_rate_rad_s
        l, eta, gam, v, e1, e2, ed1, ed2, ldot, etadot = _errors(own, lead, vj, wj, sp)
        t1, t2 = sliding_terms(l, eta, gam, v, vj, wj, lead.speed_rate_mps2,
                               lead.turn_accel_rad_s2, ldot, etadot)  # fmt: skip
        r1, r2 = ed1 + st.k1 * e1, ed2 + st.k2 * e2
        phi1 = c * r1 + a * _s(kind, r1, width)
        phi2 = c * r2 + a * _s(kind, r2, width)
        w1 = -sp.range_accel_mps2 - t1 - st.k1 * ed1 - phi1
        w2 = -sp.bearing_accel_rad_s2 - t2 - st.k2 * ed2 - phi2
        res = ctrl.step(1.0, own, lead, sp, None)
        assert res.output.as_tuple() == g_solve(l, gam, v, w1, w2)
        assert dict(res.info) == {"e1": e1, "e2": e2, "e1_dot": ed1, "e2_dot": ed2,
                                  "r1": r1, "r2": r2}  # fmt: skip


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("k1", "k2", "width"), [(2.0, 2.0, 1.0), (1.5, 0.7, 2.5)])
def test_c3_step_is_4_30_composed(kind, k1, k2, width):
    st = RobustSettings(k1=k1, k2=k2, beta1=5.0, beta2=1.0, switching=kind,
                        switching_width=width, tracker=LeaderTrackerSettings(0.6, 0.3))  # fmt: skip
    ctrl = RobustController(st)
    for _ in range(200):
        own, lead, sp = _random_case()
        own = dataclasses.replace(own, t_s=1.25)
        pose = lead.pose()  # t = 1.0, extrapolated to 1.25 by the track
        memory = LeaderTrack(0.9, lead.north_m - 1.5, lead.east_m + 0.5, lead.heading_rad - 0.02,
                             -14.0, 6.0, 0.15, 5)  # fmt: skip
        track = track_leader(memory, pose, st.tracker)
        dt = own.t_s - track.t_s
        lead_now = Pose(own.t_s, track.north_m + track.vel_north_mps * dt,
                        track.east_m + track.vel_east_mps * dt, 0.0,
                        track.heading_rad + track.turn_rate_rad_s * dt)  # fmt: skip
        vj, wj = track.speed_mps, track.turn_rate_rad_s
        l, _, gam, v, e1, e2, ed1, ed2, _, _ = _errors(own, lead_now, vj, wj, sp)
        q1, q2 = vk_squared_term(l, gam)
        w1 = (-sp.range_accel_mps2 + q1 * v * v - 2.0 * k1 * ed1 - k1 * k1 * e1
              - st.beta1 * _s(kind, e1, width))  # fmt: skip
        w2 = (-sp.bearing_accel_rad_s2 + q2 * v * v - 2.0 * k2 * ed2 - k2 * k2 * e2
              - st.beta2 * _s(kind, e2, width))  # fmt: skip
        res = ctrl.step(1.25, own, pose, sp, memory)
        assert res.output.as_tuple() == g_solve(l, gam, v, w1, w2)
        assert res.memory == track
        assert dict(res.info) == {
            "e1": e1, "e2": e2, "e1_dot": ed1, "e2_dot": ed2,
            "leader_speed_est_mps": vj, "leader_turn_rate_est_rad_s": wj,
        }  # fmt: skip
