"""System identification of the holding-mode autopilot (4.3) against independent
simulators: scipy's solve_ivp of the model and sim.vehicle.SimVehicle."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sim.vehicle import InitialState, SimVehicle
from uavform.errors import InvalidValueError
from uavform.identification import (
    GRAVITY_MPS2,
    Channel,
    StepRecord,
    fit_altitude,
    fit_first_order,
    turn_rate_limit,
)
from uavform.models import HoldingParams
from uavform.step_plan import StepPlan
from uavform.step_response import simulate_altitude, simulate_first_order
from uavform.types import HoldCommand, VehicleKind, VehicleLimits

DT = 0.05
T = np.arange(0.0, 40.0, DT)
# a 3 m/s speed step at 2 s, back at 22 s
SPEED_CMD = np.where((T >= 2.0) & (T < 22.0), 23.0, 20.0)


def ode_first_order(t, u, d, tau, k, up=math.inf, down=math.inf):
    """ẏ = clip((k·u(t-d) - y)/τ, -down, up) by solve_ivp, integrated piecewise between the
    delayed command's switch times (independent of the fit's closed form)."""
    change = np.flatnonzero(np.diff(u)) + 1
    edges = [t[0], *(t[change] + d), math.inf]
    values = [u[0], *u[change]]
    y, out = k * u[0], np.empty_like(t)
    for a, b, v in zip(edges[:-1], edges[1:], values, strict=True):
        m = (t >= a) & (t < b)
        end = min(b, t[-1])
        if end <= a:
            break

        def rhs(_t, x, v=v):
            return [np.clip((k * v - x[0]) / tau, -down, up)]

        sol = solve_ivp(rhs, (a, end), [y], dense_output=True, rtol=1e-10, atol=1e-10)
        out[m] = sol.sol(t[m])[0]
        y = sol.y[0, -1]
    return out


def sim_run(params, limits, command, duration_s, dt=DT):
    """Fly ``command(t)`` on a SimVehicle; (t, commands N×3, speed, turn rate, altitude)."""
    c0 = command(0.0)
    v = SimVehicle(
        VehicleKind.FIXED_WING,
        InitialState(0, 0, c0.alt_m, 0, c0.speed_mps),
        limits,
        params,
        dt,
    )
    rows = []
    for k in range(round(duration_s / dt)):
        c, s = command(k * dt), v.latest_state()
        rows.append((k * dt, c.speed_mps, c.turn_rate_rad_s, c.alt_m, s.speed_mps,
                     s.turn_rate_rad_s, s.alt_m))  # fmt: skip
        v.send(c)
        v.advance()
    a = np.array(rows)
    return a[:, 0], a[:, 1:4], a[:, 4], a[:, 5], a[:, 6]


# -- the simulators the fits use are exact --------------------------------------------------
@pytest.mark.parametrize(("up", "down"), [(math.inf, math.inf), (0.5, 0.8), (1.0, math.inf)])
def test_first_order_simulation_matches_ode(up, down):
    ref = ode_first_order(T, SPEED_CMD, 0.33, 1.5, 1.02, up, down)
    got = simulate_first_order(T, SPEED_CMD, 0.33, 1.5, 1.02, up, down)
    assert np.max(np.abs(got - ref)) < 1e-6


@pytest.mark.parametrize(("tau_a", "tau_b"), [(1.0, 4.0), (0.5, 4.0), (3.0, 4.0)])
def test_altitude_simulation_matches_ode_at_any_damping(tau_a, tau_b):
    """Critically damped (τ_hb = 4τ_ha², the default), under- and overdamped; h_ref ramps at
    2 m/s to 120 m, 0.3 s after the command."""
    h_c = np.where(T >= 2.0, 120.0, 100.0)

    def rhs(t, x):
        ref = 100.0 + np.clip(2.0 * (t - 2.3), 0.0, 20.0)
        return [x[1], -x[1] / tau_a - (x[0] - ref) / tau_b]

    ref = solve_ivp(rhs, (0, T[-1]), [100.0, 0.0], t_eval=T, rtol=1e-10, atol=1e-10, max_step=0.1)
    got = simulate_altitude(T, h_c, 0.3, tau_a, tau_b, climb=2.0, sink=1.0)
    assert np.max(np.abs(got - ref.y[0])) < 1e-5


# -- first-order channels -------------------------------------------------------------------
@pytest.mark.parametrize("dead_s", [0.0, 0.2, 0.33])
def test_speed_fit_recovers_parameters_without_noise(dead_s):
    y = ode_first_order(T, SPEED_CMD, dead_s, 1.5, 1.02)
    fit = fit_first_order(StepRecord(Channel.SPEED, T, SPEED_CMD, y))
    assert fit.tau_s == pytest.approx(1.5, rel=1e-3)
    assert fit.dead_time_s == pytest.approx(dead_s, abs=1e-3)
    assert fit.gain == pytest.approx(1.02, rel=1e-4)
    assert fit.rate_up is None and fit.rate_down is None
    assert fit.rms_error < 1e-4 and fit.samples == T.size


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_speed_fit_with_noise_within_tolerances(seed):
    """σ = 0.05 m/s on a 3 m/s step: τ within 5 %, dead time within one sample, gain 2 %;
    no rate limit claimed where there is none; the RMS residual is the noise."""
    rng = np.random.default_rng(seed)
    y = ode_first_order(T, SPEED_CMD, 0.33, 1.5, 1.02) + 0.05 * rng.standard_normal(T.size)
    fit = fit_first_order(StepRecord(Channel.SPEED, T, SPEED_CMD, y))
    assert fit.tau_s == pytest.approx(1.5, rel=0.05)
    assert fit.dead_time_s == pytest.approx(0.33, abs=DT)
    assert fit.gain == pytest.approx(1.02, rel=0.02)
    assert fit.rate_up is None and fit.rate_down is None
    assert fit.rms_error == pytest.approx(0.05, rel=0.1)
    assert fit.max_error < 5 * 0.05


@pytest.mark.parametrize("sigma", [0.0, 0.05])
def test_rate_limited_speed_recovers_both_limits(sigma):
    """a_up = 0.5, a_down = 0.8 m/s² (the unlimited response would reach 2 m/s²)."""
    rng = np.random.default_rng(7)
    y = ode_first_order(T, SPEED_CMD, 0.2, 1.5, 1.0, 0.5, 0.8)
    fit = fit_first_order(
        StepRecord(Channel.SPEED, T, SPEED_CMD, y + sigma * rng.standard_normal(T.size))
    )
    tol = 1e-3 if sigma == 0.0 else 0.05
    assert fit.rate_up == pytest.approx(0.5, rel=tol)
    assert fit.rate_down == pytest.approx(0.8, rel=tol)
    assert fit.tau_s == pytest.approx(1.5, rel=max(tol, 0.05 if sigma else 0))
    assert fit.dead_time_s == pytest.approx(0.2, abs=DT if sigma else 1e-3)


def test_only_the_limit_the_data_show_is_claimed():
    """Accelerating is limited (0.5 m/s²), decelerating is not: rate_down is None; and the
    same data fitted without rate limits (rate_limits=False) fit clearly worse."""
    rng = np.random.default_rng(3)
    y = ode_first_order(T, SPEED_CMD, 0.2, 1.5, 1.0, up=0.5)
    rec = StepRecord(Channel.SPEED, T, SPEED_CMD, y + 0.03 * rng.standard_normal(T.size))
    fit = fit_first_order(rec)
    assert fit.rate_up == pytest.approx(0.5, rel=0.05) and fit.rate_down is None
    assert fit_first_order(rec, rate_limits=False).rms_error > 2 * fit.rms_error


def test_joint_fit_over_separate_records_with_offsets():
    """An up step and a down step recorded separately, one with a trim bias of +0.7 m/s
    (ground speed vs airspeed): fitted jointly, the bias is not taken for gain."""
    up_cmd = np.where(T >= 2.0, 23.0, 20.0)
    down_cmd = np.where(T >= 2.0, 17.0, 20.0)
    rec_up = StepRecord(Channel.SPEED, T, up_cmd, ode_first_order(T, up_cmd, 0.1, 2.0, 0.97))
    y_down = ode_first_order(T, down_cmd, 0.1, 2.0, 0.97) + 0.7
    fit = fit_first_order([rec_up, StepRecord(Channel.SPEED, T, down_cmd, y_down)])
    assert fit.tau_s == pytest.approx(2.0, rel=1e-3)
    assert fit.gain == pytest.approx(0.97, rel=1e-4)
    assert fit.dead_time_s == pytest.approx(0.1, abs=1e-3)
    assert fit.samples == 2 * T.size


def test_turn_rate_fit_from_sim_vehicle_at_two_speeds():
    """SimVehicle with τ_ω = 0.6 s, dead time 0.2 s (4 periods), gain 0.75; ±0.15 rad/s steps
    at 18 and 24 m/s, fitted jointly, with and without σ = 0.003 rad/s of noise."""
    p = HoldingParams(1.0, 0.6, 1.0, 4.0, dead_time_s=0.2, turn_rate_gain=0.75)
    recs = []
    for v, w in ((18.0, 0.15), (24.0, -0.15)):
        t, cmd, speed, rate, _ = sim_run(
            p, VehicleLimits(), lambda s, v=v, w=w: HoldCommand(v, w if 2 <= s < 12 else 0, 100), 20
        )
        recs.append(StepRecord(Channel.TURN_RATE, t, cmd[:, 1], rate, speed))
    fit = fit_first_order(recs)
    assert fit.tau_s == pytest.approx(0.6, rel=1e-6)
    assert fit.dead_time_s == pytest.approx(0.2, abs=1e-6)
    assert fit.gain == pytest.approx(0.75, rel=1e-6)
    rng = np.random.default_rng(5)
    noise = [0.003 * rng.standard_normal(r.t_s.size) for r in recs]
    noisy = [
        StepRecord(r.channel, r.t_s, r.command, r.response + e, r.speed_mps)
        for r, e in zip(recs, noise, strict=True)
    ]
    fit = fit_first_order(noisy)
    assert fit.tau_s == pytest.approx(0.6, rel=0.05)
    assert fit.dead_time_s == pytest.approx(0.2, abs=DT)
    assert fit.gain == pytest.approx(0.75, rel=0.02)
    assert fit.rate_up is None and fit.rate_down is None  # never claimed for turn rate


# -- altitude ---------------------------------------------------------------------------------
ALT_P = HoldingParams(1.0, 0.5, tau_alt_a_s=1.0, tau_alt_b_s=4.0)


def alt_record(limits, sigma=0.0, seed=0):
    t, cmd, _, _, alt = sim_run(
        ALT_P, limits, lambda s: HoldCommand(20, 0, 120 if 2 <= s < 32 else 100), 60
    )
    alt = alt + sigma * np.random.default_rng(seed).standard_normal(t.size)
    return StepRecord(Channel.ALTITUDE, t, cmd[:, 2], alt)


@pytest.mark.parametrize("sigma", [0.0, 0.1])
def test_altitude_fit_recovers_time_constants_and_rate_limits(sigma):
    """SimVehicle's altitude governor slews h_ref at ≤ 2 m/s climb, 3 m/s sink."""
    fit = fit_altitude(alt_record(VehicleLimits(max_climb_rate_mps=2, max_sink_rate_mps=3), sigma))
    tol = 1e-3 if sigma == 0.0 else 0.05
    assert fit.tau_a_s == pytest.approx(1.0, rel=tol)
    assert fit.tau_b_s == pytest.approx(4.0, rel=tol)
    assert fit.max_climb_rate_mps == pytest.approx(2.0, rel=tol)
    assert fit.max_sink_rate_mps == pytest.approx(3.0, rel=tol)
    assert fit.dead_time_s == pytest.approx(0.0, abs=DT)
    assert fit.rms_error_m < max(2 * sigma, 1e-3)


def test_altitude_without_reachable_rate_limits_reports_none():
    """Limits of 1000 m/s: SimVehicle's reference takes the 20 m step in one period (half a
    sample of apparent dead time), which is no rate limit.  (At 100 m/s the 0.2 s ramp is
    indistinguishable from 0.1 s of dead time; neither is claimed as a limit.)"""
    fast = VehicleLimits(max_climb_rate_mps=1000, max_sink_rate_mps=1000)
    fit = fit_altitude(alt_record(fast))
    assert fit.max_climb_rate_mps is None and fit.max_sink_rate_mps is None
    assert fit.tau_a_s == pytest.approx(1.0, rel=0.01)
    assert fit.tau_b_s == pytest.approx(4.0, rel=0.01)
    assert fit.dead_time_s < DT


# -- bank limit -------------------------------------------------------------------------------
def test_bank_limit_from_saturated_turn_rates():
    speeds = np.array([15.0, 20.0, 25.0, 30.0])
    rates = GRAVITY_MPS2 * math.tan(0.5) / speeds
    lim = turn_rate_limit(speeds, -rates)  # left turns: magnitudes are used
    assert lim.bank_limit_rad == pytest.approx(0.5, abs=1e-12)
    assert lim.max_turn_rate_rad_s(20.0) == pytest.approx(rates[1], rel=1e-12)
    noisy = rates * (1 + 0.02 * np.random.default_rng(2).standard_normal(4))
    lim = turn_rate_limit(speeds, noisy)
    assert lim.bank_limit_rad == pytest.approx(0.5, abs=0.02) and lim.rms_error_rad_s > 0
    with pytest.raises(InvalidValueError) as err:
        turn_rate_limit([20.0, 0.0], [0.3, 0.3])
    assert err.value.field == "speeds_mps"
    with pytest.raises(InvalidValueError) as err:
        turn_rate_limit([20.0, 25.0], [0.3])
    assert err.value.field == "max_turn_rates_rad_s"


# -- bad input --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"command": SPEED_CMD[:-1]}, "command"),
        ({"response": np.where(np.arange(T.size) == 100, np.nan, 20.0)}, "response"),
        ({"t_s": np.where(np.arange(T.size) == 50, T[49], T)}, "t_s"),
        ({"t_s": T[:9], "command": SPEED_CMD[:9], "response": SPEED_CMD[:9]}, "t_s"),
        ({"channel": "pitch"}, "channel"),
        ({"channel": "turn_rate"}, "speed_mps"),  # a turn record needs the speed
        ({"speed_mps": [20.0, 21.0]}, "speed_mps"),
    ],
)
def test_bad_records_name_the_field(change, field):
    kw = {"channel": Channel.SPEED, "t_s": T, "command": SPEED_CMD, "response": SPEED_CMD}
    with pytest.raises(InvalidValueError) as err:
        StepRecord(**(kw | change))
    assert err.value.field == field


def test_record_arrays_are_read_only_copies():
    cmd = SPEED_CMD.copy()
    rec = StepRecord("turn_rate", T, cmd, cmd, speed_mps=20)
    cmd[0] = 99.0
    assert rec.command[0] == 20.0 and rec.channel is Channel.TURN_RATE
    assert rec.speed_mps.shape == T.shape and not rec.response.flags.writeable


def test_fits_reject_unusable_record_sets():
    speed = StepRecord(Channel.SPEED, T, SPEED_CMD, SPEED_CMD)
    alt = StepRecord(Channel.ALTITUDE, T, SPEED_CMD, SPEED_CMD)
    early = np.where(
        np.arange(T.size) >= 1, 23.0, 20.0
    )  # the step at the second sample: not settled
    cases = [
        (lambda: fit_first_order([]), "records"),
        (lambda: fit_first_order([speed, alt]), "records[1].channel"),
        (lambda: fit_first_order(alt), "records[0].channel"),
        (lambda: fit_altitude(speed), "records[0].channel"),
        (lambda: fit_first_order(StepRecord(Channel.SPEED, T, early, early)), "records[0].command"),
        (lambda: fit_first_order(StepRecord(Channel.SPEED, T, T * 0, T * 0)), "records"),
    ]
    for call, field in cases:
        with pytest.raises(InvalidValueError) as err:
            call()
        assert err.value.field == field


# -- step plan --------------------------------------------------------------------------------
def check_plan(plan: StepPlan) -> None:
    lim, trim, segs = plan.limits, plan.trim, plan.segments
    for s in segs:
        c = s.command
        assert lim.min_speed_mps < c.speed_mps < lim.max_speed_mps
        assert abs(c.turn_rate_rad_s) <= plan.margin * lim.max_turn_rate_rad_s
        assert c.alt_m > plan.min_alt_m
        assert s.duration_s >= plan.hold_s
    assert segs[0].command == trim and segs[-1].command == trim and segs[-1].channel is None
    assert segs[0].t_start_s == 0.0
    for a, b in itertools.pairwise(segs):
        assert b.t_start_s == pytest.approx(a.t_start_s + a.duration_s)
        if a.channel is not None:  # every step returns to a straight hold at once
            assert b.channel is None and b.command.turn_rate_rad_s == 0.0
    col = {Channel.SPEED: 0, Channel.TURN_RATE: 1, Channel.ALTITUDE: 2}
    signs = set()
    for a, b in itertools.pairwise(segs):
        if b.channel is not None:
            da = np.subtract(
                (b.command.speed_mps, b.command.turn_rate_rad_s, b.command.alt_m),
                (a.command.speed_mps, a.command.turn_rate_rad_s, a.command.alt_m),
            )
            assert np.count_nonzero(da) == 1 and da[col[b.channel]] != 0  # one channel
            signs.add((b.channel, bool(da[col[b.channel]] > 0)))
    assert signs == {(c, up) for c in Channel for up in (True, False)}
    turn_speeds = {s.command.speed_mps for s in segs if s.channel is Channel.TURN_RATE}
    assert len(turn_speeds) == 2


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-5.0, 25.0),
    st.floats(2.0, 40.0),
    st.floats(0.02, 1.5),
    st.floats(0.3, 10.0),
    st.floats(0.3, 10.0),
    st.floats(0.02, 0.98),
    st.floats(25.0, 500.0),
    st.floats(0.1, 0.9),
)
def test_step_plan_stays_inside_the_limits(vmin, span, wmax, climb, sink, frac, alt, margin):
    lim = VehicleLimits(vmin, vmin + span, wmax, climb, sink)
    trim = HoldCommand(vmin + frac * span, 0.0, alt)
    check_plan(StepPlan(trim, lim, hold_s=10.0, margin=margin))


def test_step_plan_steps_and_windows():
    plan = StepPlan(HoldCommand(20.0, 0.0, 100.0), VehicleLimits(12, 35, 0.5), hold_s=15.0)
    check_plan(plan)
    steps = [s for s in plan.segments if s.channel is not None]
    assert [s.command.speed_mps for s in steps[:2]] == [23.0, 17.0]  # min(3, 40 % of room)
    assert {abs(s.command.turn_rate_rad_s) for s in steps[2:6]} == {0.15}
    windows = plan.windows()
    assert [w.segment for w in windows] == steps
    for w in windows:
        assert plan.command_at(w.t_from_s) != w.segment.command  # pre-step samples
        assert plan.command_at(w.t_to_s - 1e-9).turn_rate_rad_s == 0.0
    assert plan.command_at(plan.duration_s + 5.0) == plan.trim
    assert plan.command_at(steps[0].t_start_s + 1.0) == steps[0].command


def test_a_ground_vehicle_plan_has_no_altitude_steps():
    """altitude=False: the speed and turn steps of the full plan, in the same order, at the
    trim's altitude (0 on the ground: not checked against min_alt_m), none of altitude."""
    lim = VehicleLimits(0.0, 5.0, 1.0)
    trim = HoldCommand(2.5, 0.0, 0.0)
    plan = StepPlan(trim, lim, hold_s=10.0, altitude=False)
    full = StepPlan(HoldCommand(2.5, 0.0, 100.0), lim, hold_s=10.0)
    assert [s.label for s in full.segments[-4:]] == ["climb", "trim", "descend", "trim"]
    assert [s.label for s in plan.segments] == [s.label for s in full.segments[:-4]]
    assert {s.command.alt_m for s in plan.segments} == {0.0}
    assert Channel.ALTITUDE not in {s.channel for s in plan.segments}
    assert {s.channel for s in plan.segments} == {None, Channel.SPEED, Channel.TURN_RATE}
    assert plan.segments[-1].command == trim
    assert plan.duration_s == full.segments[-4].t_start_s == 14 * 10.0  # 14 holds of 10 s
    steps = [s.command for s in plan.segments if s.channel is not None]
    assert [c.speed_mps for c in steps[:2]] == [3.5, 1.5]  # 40 % of the room to 5 and to 0
    assert {abs(c.turn_rate_rad_s) for c in steps[2:]} == {0.15}
    assert {c.speed_mps for c in steps[2:]} == {2.5, 3.5}


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"trim": HoldCommand(35.0, 0.0, 100.0)}, "trim.speed_mps"),
        ({"trim": HoldCommand(20.0, 0.1, 100.0)}, "trim.turn_rate_rad_s"),
        ({"trim": HoldCommand(20.0, 0.0, 10.0)}, "trim.alt_m"),
        ({"margin": 1.0}, "margin"),
        ({"hold_s": 0.0}, "hold_s"),
        ({"pre_s": 30.0}, "pre_s"),
    ],
)
def test_step_plan_validation(kw, field):
    args = {"trim": HoldCommand(20.0, 0.0, 100.0), "limits": VehicleLimits()} | kw
    with pytest.raises(InvalidValueError) as err:
        StepPlan(**args)
    assert err.value.field == field


def test_plan_flown_on_sim_vehicle_identifies_every_channel():
    """End to end: fly the plan on a SimVehicle, slice the run with ``records`` and fit."""
    p = HoldingParams(1.2, 0.5, 1.0, 4.0, dead_time_s=0.1, turn_rate_gain=0.8)
    lim = VehicleLimits(12, 35, 0.5, max_climb_rate_mps=2.5, max_sink_rate_mps=3.0)
    plan = StepPlan(HoldCommand(20.0, 0.0, 100.0), lim, hold_s=20.0)
    t, cmd, speed, rate, alt = sim_run(p, lim, plan.command_at, plan.duration_s, dt=0.1)
    recs = plan.records(t, speed, rate, alt, commands=cmd)
    assert [r.channel for r in recs] == [w.segment.channel for w in plan.windows()]
    by = {c: [r for r in recs if r.channel is c] for c in Channel}
    speed_fit = fit_first_order(by[Channel.SPEED])
    assert speed_fit.tau_s == pytest.approx(1.2, rel=1e-3)
    assert speed_fit.dead_time_s == pytest.approx(0.1, abs=1e-3)
    assert speed_fit.rate_up is None and speed_fit.rate_down is None
    turn_fit = fit_first_order(by[Channel.TURN_RATE])
    assert turn_fit.gain == pytest.approx(0.8, rel=1e-3)
    assert turn_fit.tau_s == pytest.approx(0.5, rel=1e-3)
    alt_fit = fit_altitude(by[Channel.ALTITUDE])
    assert alt_fit.max_climb_rate_mps == pytest.approx(2.5, rel=1e-3)
    assert alt_fit.max_sink_rate_mps == pytest.approx(3.0, rel=1e-3)
    assert alt_fit.tau_b_s == pytest.approx(4.0, rel=1e-3)
    # the plan's own commands slice the same records
    again = plan.records(t, speed, rate, alt)
    assert all(np.array_equal(a.command, b.command) for a, b in zip(recs, again, strict=True))
