"""Gains from the profile (uavform.tuning): the delay margin against independent
computations, the demands against the geometry, the search against its constraints."""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import pytest
import scipy.linalg

from uavform import state_space_blocks, tuning
from uavform.controllers import registry
from uavform.controllers.feedback_linearization import FeedbackLinearizationSettings
from uavform.controllers.robust import RobustSettings
from uavform.controllers.sliding_mode import SlidingModeSettings
from uavform.errors import InvalidValueError
from uavform.hold import HoldMapper, HoldMappingSettings
from uavform.models import HoldingParams, HoldingStep
from uavform.profile import AltitudeModel, SpeedModel, TurnRateModel, VehicleProfile
from uavform.speed_channel import speed_channel, speed_resonance
from uavform.types import FormationSetpoint, VehicleLimits, VehicleState

SLOT = FormationSetpoint(100.0, 5 * math.pi / 4)
PERIOD_S = 0.1


def profile(
    speed_dead_s: float = 0.0, turn_dead_s: float = 0.28, turn_gain: float = 0.99, **speed: float
) -> VehicleProfile:
    return VehicleProfile(
        vehicle="test plane",
        source="test",
        created_utc="2026-01-01T00:00:00Z",
        speed=SpeedModel(
            tau_s=0.5, dead_time_s=speed_dead_s, gain=1.0, rms_error_mps=0.01, **speed
        ),
        turn_rate=TurnRateModel(
            tau_s=0.1, dead_time_s=turn_dead_s, gain=turn_gain, rms_error_rad_s=0.001
        ),
        altitude=AltitudeModel(tau_a_s=1.0, tau_b_s=4.0, dead_time_s=0.0, rms_error_m=0.1),
        min_speed_mps=10.0,
        max_speed_mps=30.0,
    )


def problem(controller: str = "C1", settings=None, **kw) -> tuning.TuneProblem:
    _, cls = registry.lookup(controller)
    base = dict(
        controller=controller,
        settings=settings if settings is not None else cls(k1=1.0, k2=1.0),
        setpoint=SLOT,
        leader_speed_mps=20.0,
        leader_turn_rate_rad_s=0.08,
        leader_turn_accel_rad_s2=0.4 / 70.71,
        profile=profile(),
        hold=HoldMappingSettings(tau_speed_s=0.5, tau_turn_s=0.1, speed_ref_bleed_s=1.0),
        limits=VehicleLimits(10.0, 30.0, 0.3),
        control_period_s=PERIOD_S,
    )
    base.update(kw)
    return tuning.TuneProblem(**base)


_PORTS = {"speed": ("Vc", "Vc_d"), "turn_rate": ("wc", "wc_d")}


def _growth(problem_: tuning.TuneProblem, delays_s: dict[str, float]) -> float:
    """The linear loop with the dead times of ``delays_s`` exact delay lines (not Padé
    approximants, not a frequency response): amplitude at the end over amplitude early."""
    chans = list(delays_s)
    g = state_space_blocks.assemble(
        tuning.loop_blocks(problem_, chans),
        (*(_PORTS[c][1] for c in chans), "wj", "wjdot"),
        tuple(_PORTS[c][0] for c in chans),
    )
    k = len(chans)
    a, b, c, d = g.A, g.B[:, :k], g.C, g.D[:, :k]
    h = min(delays_s.values()) / max(1, round(min(delays_s.values()) / 0.005))
    lags = [max(1, round(delays_s[ch] / h)) for ch in chans]  # whole steps of h
    nx = a.shape[0]
    m = scipy.linalg.expm(np.block([[a, b], [np.zeros((k, nx + k))]]) * h)
    ad, bd = m[:nx, :nx], m[:nx, nx:]
    x = np.random.default_rng(1).normal(size=nx) * 1e-3
    lines = [deque([0.0] * n) for n in lags]
    out = []
    for _ in range(round(150.0 / h)):
        ud = np.array([line.popleft() for line in lines])
        y = c @ x + d @ ud
        for line, yi in zip(lines, y, strict=True):
            line.append(float(yi))
        out.append(float(np.max(np.abs(y))))
        x = ad @ x + bd @ ud
    amp = np.array(out)
    tenth = len(amp) // 10
    return float(amp[-tenth:].max() / amp[tenth : 2 * tenth].max())


@pytest.mark.parametrize("controller", ["C1", "C2", "C3"])
@pytest.mark.parametrize("channel", ["speed", "turn_rate"])
def test_delay_margin_against_a_delay_line(controller: str, channel: str) -> None:
    """At 0.9 × the margin the loop with an exact delay decays, at 1.1 × it grows."""
    settings = {
        "C1": FeedbackLinearizationSettings(k1=1.0, k2=1.0),
        "C2": SlidingModeSettings(k1=1.0, k2=1.0, linear_gain=0.3, switching_gain=0.3),
        "C3": RobustSettings(k1=1.5, k2=1.0, beta1=3.0, beta2=2.0, switching_width=2.5),
    }[controller]
    p = problem(controller, settings, profile=profile(speed_dead_s=0.2))
    m = tuning.channel_margin(p, channel)
    assert 0.1 < m.delay_margin_s < 3.0
    assert _growth(p, {channel: 0.9 * m.delay_margin_s}) < 0.1
    assert _growth(p, {channel: 1.1 * m.delay_margin_s}) > 10.0


@pytest.mark.parametrize("controller", ["C1", "C3"])
def test_dead_time_factor_against_two_delay_lines(controller: str) -> None:
    """Both channels' dead times × 0.9 f at once: decays; × 1.1 f: grows."""
    settings = {
        "C1": FeedbackLinearizationSettings(k1=1.0, k2=1.0),
        "C3": RobustSettings(k1=1.5, k2=1.0, beta1=3.0, beta2=2.0, switching_width=2.5),
    }[controller]
    p = problem(controller, settings, profile=profile(speed_dead_s=0.3, turn_dead_s=0.2))
    f = tuning.dead_time_factor_margin(p)
    assert 0.5 < f < 5.0
    # loop at a time is optimistic when both are delayed: f·d below each channel's margin
    for m in (tuning.channel_margin(p, ch) for ch in tuning.CHANNELS):
        assert f * m.dead_time_s < m.delay_margin_s
    for scale, check in ((0.9, lambda g: g < 0.1), (1.1, lambda g: g > 10.0)):
        assert check(_growth(p, {"speed": scale * f * 0.3, "turn_rate": scale * f * 0.2}))


def _nonlinear_error(delay_turn_s: float, problem_: tuning.TuneProblem) -> tuple[float, float]:
    """The real C1, hold mapping and holding model (4.2)-(4.3) with the turn command
    delayed by ``delay_turn_s`` (a delay line of control periods), the leader flying
    straight; the follower starts 1 m off its slot: max |e_l| early and late."""
    p, dt = problem_, problem_.control_period_s
    ctrl = registry.build(p.controller, p.settings)
    prof = p.profile
    step = HoldingStep(
        HoldingParams(tau_speed_s=prof.speed.tau_s, tau_turn_s=prof.turn_rate.tau_s), dt
    )
    mapper = HoldMapper(p.limits, dt, p.hold)
    l0, eta0 = p.setpoint.range_m + 1.0, p.setpoint.bearing_rad
    x = (l0 * math.cos(eta0), l0 * math.sin(eta0), 0.0, 20.0, 0.0, 0.0, 0.0)
    own = VehicleState(0.0, x[0], x[1], 0.0, 0.0, 20.0, 0.0)
    memory = mapper.reset(own)
    line = deque([0.0] * round(delay_turn_s / dt))
    errors = []
    for k in range(round(200.0 / dt)):
        t = k * dt
        leader = VehicleState(t, 20.0 * t, 0.0, 0.0, 0.0, 20.0, 0.0)
        own = VehicleState(t, x[0], x[1], 0.0, x[2], x[3], x[4])
        out = ctrl.step(t, own, leader, p.setpoint).output
        cmd, memory, _ = mapper.map(out, own, 0.0, memory)
        errors.append(abs(math.hypot(x[0] - 20.0 * t, x[1]) - p.setpoint.range_m))
        line.append(cmd.turn_rate_rad_s)
        x = step.step(x, cmd.speed_mps, line.popleft() * prof.turn_rate.gain, 0.0)
    n = len(errors) // 10
    return max(errors[n : 2 * n]), max(errors[-n:])


def test_delay_margin_against_the_nonlinear_loop() -> None:
    """The margin of the linearisation holds for the code that flies: C1, the hold mapping
    and the holding model, the turn command delayed at 0.8 × and 1.2 × the margin (the
    delay line is whole control periods of 0.02 s; at 1.0 × it neither decays nor grows:
    0.46 m early, 0.57 m late)."""
    p = problem(
        "C1",
        profile=profile(turn_dead_s=0.0, turn_gain=1.0),
        control_period_s=0.02,
        limits=VehicleLimits(5.0, 40.0, 1.0),
    )
    margin = tuning.channel_margin(p, "turn_rate").delay_margin_s
    _, late = _nonlinear_error(0.8 * margin, p)
    assert late < 1e-3  # from 1 m
    _, late = _nonlinear_error(1.2 * margin, p)
    assert late > 10.0  # a limit cycle at the turn-rate limit


def test_margin_is_the_phase_margin_over_the_crossover() -> None:
    """At d = the delay margin, 1 + L(jω_c) e^{−jω_c d} = 0 (the characteristic equation)."""
    p = problem()
    loop = tuning.open_loop(p, "turn_rate")
    m = tuning.channel_margin(p, "turn_rate")
    w = m.crossover_rad_s
    value = complex(loop(1j * w)) * np.exp(-1j * w * m.delay_margin_s)
    assert abs(1.0 + value) < 1e-6
    # with the identified 0.28 s in the loop instead: PM = 180° + arg L(jω_c) e^{−jω_c 0.28}
    at_dead_time = complex(loop(1j * w)) * np.exp(-1j * w * 0.28)
    pm = (math.degrees(np.angle(at_dead_time)) + 360.0) % 360.0 - 180.0
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-6)


def test_c1_margin_matches_the_thesis_design_loop_when_the_channels_are_ideal() -> None:
    """Instant channels, no dead time, lead off: the turn loop is (k s + 1)/s² (4.16) behind
    the half-period hold, whose analytic margin is atan(k ω_c)/ω_c − δT/2 at ω_c⁴ = k²ω_c² + 1."""
    prof = dataclasses.replace(
        profile(turn_dead_s=0.0, turn_gain=1.0),
        speed=SpeedModel(tau_s=0.0, dead_time_s=0.0, gain=1.0, rms_error_mps=0.0),
        turn_rate=TurnRateModel(tau_s=0.0, dead_time_s=0.0, gain=1.0, rms_error_rad_s=0.0),
    )
    p = problem("C1", profile=prof, hold=HoldMappingSettings())
    k = 1.0
    wc = math.sqrt((k * k + math.sqrt(k**4 + 4.0)) / 2.0)
    expected = math.atan(k * wc) / wc - 0.5 * PERIOD_S
    for ch in tuning.CHANNELS:  # K = k·I: the channels decouple, both see the same loop
        assert tuning.channel_margin(p, ch).delay_margin_s == pytest.approx(expected, rel=2e-3)


def test_c3_equilibrium_is_offset_by_the_leader_terms_it_cannot_cancel() -> None:
    """C3's V_k² term leaves Ω = [V² sin²γ / l, ...] (4.31) at the slot: e1 ≈ Ω1/(k1² + β1/w)."""
    st = RobustSettings(k1=1.5, k2=1.0, beta1=3.0, beta2=2.0, switching_width=2.5)
    a = tuning.analyse(problem("C3", st))
    omega1 = 20.0**2 * math.sin(SLOT.bearing_rad) ** 2 / SLOT.range_m
    assert a.equilibrium_error[0] == pytest.approx(omega1 / (1.5**2 + 3.0 / 2.5), rel=0.1)
    assert tuning.analyse(problem("C1")).equilibrium_error == pytest.approx((0.0, 0.0), abs=1e-9)


def test_speed_demand_is_the_turn_geometry_plus_the_transient() -> None:
    d = tuning.analyse(problem()).demands
    assert d.steady_speed_change_mps == pytest.approx(0.08 * 100.0 * math.sqrt(0.5))
    assert d.steady_speed_change_mps <= d.speed_change_mps < 1.5 * d.steady_speed_change_mps
    assert 0.08 <= d.turn_rate_rad_s < 0.2
    assert d.speed_room_mps == pytest.approx(10.0)
    assert d.turn_rate_limit_rad_s == pytest.approx(0.3)
    assert d.speed_rate_limit_mps2 is None


def test_tuned_gains_meet_every_constraint_and_are_at_least_as_fast() -> None:
    p = problem("C1", profile=profile(turn_dead_s=0.2))
    res = tuning.tune(p, points=5)
    assert res.tuned.feasible
    for m in res.tuned.margins:
        assert m.delay_margin_s >= 2.0 * m.dead_time_s
    assert res.tuned.dead_time_factor >= 2.0
    d = res.tuned.demands
    assert d.speed_change_mps <= d.speed_room_mps
    assert d.turn_rate_rad_s <= d.turn_rate_limit_rad_s
    assert res.tuned.decay_rate_per_s >= res.hand.decay_rate_per_s
    assert res.tuned.decay_rate_per_s > 0.5  # K = I's 0.5 is not the fastest


def test_a_tighter_margin_gives_slower_gains_or_none() -> None:
    fast = tuning.tune(problem("C1", margin_factor=1.5), points=5).tuned
    slow = tuning.tune(problem("C1", margin_factor=2.4), points=5).tuned
    assert slow.decay_rate_per_s <= fast.decay_rate_per_s
    assert slow.margins[1].delay_margin_s >= 2.4 * 0.28
    with pytest.raises(tuning.InfeasibleGainsError) as err:
        tuning.tune(problem("C1", margin_factor=4.0), points=3)
    assert err.value.field == "turn_rate.delay_margin_s"
    assert isinstance(err.value, ValueError)
    assert "1.120 s" in str(err.value)


def test_an_unreachable_speed_limit_is_named() -> None:
    p = problem("C1", limits=VehicleLimits(17.0, 23.0, 0.3))  # ±3 m/s against ω·d = 5.7 m/s
    with pytest.raises(tuning.InfeasibleGainsError) as err:
        tuning.tune(p, points=3)
    assert err.value.field == "demands.speed_change_mps"


def test_an_identified_speed_rate_limit_is_a_constraint() -> None:
    p = problem("C1", profile=profile(rate_up_mps2=0.05, rate_down_mps2=0.05))
    assert "demands.speed_rate_mps2" in tuning.analyse(p).violations()


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"controller": "DMPC"}, "controller"),
        ({"settings": RobustSettings()}, "settings"),
        ({"margin_factor": 0.0}, "margin_factor"),
        ({"leader_turn_rate_rad_s": -0.1}, "leader_turn_rate_rad_s"),
        ({"control_period_s": math.nan}, "control_period_s"),
        ({"profile": None}, "profile"),
    ],
)
def test_bad_problems_name_the_field(kw: dict, field: str) -> None:
    base = dict(
        controller="C1",
        settings=FeedbackLinearizationSettings(),
        setpoint=SLOT,
        leader_speed_mps=20.0,
        leader_turn_rate_rad_s=0.08,
        leader_turn_accel_rad_s2=0.0,
        profile=profile(),
        hold=HoldMappingSettings(),
        limits=VehicleLimits(),
        control_period_s=0.1,
    )
    with pytest.raises(InvalidValueError) as err:
        tuning.TuneProblem(**{**base, **kw})
    assert err.value.field == field


def test_sign_switching_has_no_linear_part() -> None:
    from uavform.controllers._formation import Switching

    with pytest.raises(InvalidValueError) as err:
        problem("C2", SlidingModeSettings(switching=Switching.SIGN))
    assert err.value.field == "settings.switching"


def test_a_tecs_like_speed_channel_is_linearised_with_its_mode() -> None:
    """The block of a TECS-like profile is the mode's transfer function (against the
    independent polynomial evaluation of uavform.frequency_response), and the loop's
    margins move with it (the first-order lag of the same τ has another loop)."""
    import control

    from uavform.frequency_response import speed_model_response

    tecs = dict(
        rate_up_mps2=1.46, rate_down_mps2=0.82, mode_freq_rad_s=0.76, mode_damping=0.5,
        mode_zero_gain=2.2,
    )  # fmt: skip
    prof = profile(**tecs)
    b = speed_channel(prof.speed)
    sys_ = control.ss(b.a, b.b, b.c, b.d)
    f = np.array([0.03, 0.08, 0.2, 0.45, 1.0, 3.0])
    got = np.array([complex(sys_(2j * math.pi * x)) for x in f])
    np.testing.assert_allclose(got, speed_model_response(prof.speed, f), rtol=1e-9)
    lag = tuning.channel_margin(problem(), "speed")
    mode = tuning.channel_margin(problem(profile=prof), "speed")
    # the mode's fast ×2.2 answer raises the speed loop's crossover (0.95 → 1.51 rad/s)
    # and halves its phase margin (59° → 30°)
    assert mode.crossover_rad_s > 1.3 * lag.crossover_rad_s
    assert mode.phase_margin_deg < 0.7 * lag.phase_margin_deg


def test_a_measured_speed_response_adds_its_resonance_to_the_loop() -> None:
    """With [[speed_response]] points (here made from the mode times a 0.76 Hz, ζ 0.1
    resonance and a 35 ms delay: what real ArduPlane SITL measured) the speed block is the
    mode times that resonance (the delay a Padé approximant: 1e-4 below 1 Hz), and the loop
    that was stable on the mode alone loses its speed margin."""
    import control

    from uavform.frequency_response import (
        ResponsePoint,
        resonance_response,
        speed_model_response,
    )

    tecs = dict(
        rate_up_mps2=1.46, rate_down_mps2=0.82, mode_freq_rad_s=0.76, mode_damping=0.5,
        mode_zero_gain=2.2,
    )  # fmt: skip
    mode = profile(**tecs)
    f = np.array([0.06, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0])
    g = speed_model_response(mode.speed, f) * resonance_response(f, 4.76, 0.097, 0.035)
    pts = tuple(
        ResponsePoint(x, abs(v), float(np.angle(v)), 1.0, 0.2) for x, v in zip(f, g, strict=True)
    )
    measured = dataclasses.replace(mode, speed_response=pts)
    res = speed_resonance(measured.speed, measured.speed_response)
    assert res is not None and res.freq_rad_s == pytest.approx(4.76, rel=1e-3)
    assert speed_resonance(mode.speed, pts[:2]) is None  # too few points: the model
    b = speed_channel(measured.speed, measured.speed_response)
    sys_ = control.ss(b.a, b.b, b.c, b.d)
    got = np.array([complex(sys_(2j * math.pi * x)) for x in f])
    np.testing.assert_allclose(got, g, rtol=1e-4)
    settings = FeedbackLinearizationSettings(k1=1.0, k2=1.0)
    hold = HoldMappingSettings(tau_speed_s=1.44, tau_turn_s=0.1, speed_ref_bleed_s=1.0)
    before = tuning.analyse(problem(settings=settings, profile=mode, hold=hold))
    after = tuning.analyse(problem(settings=settings, profile=measured, hold=hold))
    assert before.stable and before.margins[0].delay_margin_s > 0.05
    assert after.margins[0].delay_margin_s < 0.5 * before.margins[0].delay_margin_s
