import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim.vehicle import InitialState, SimVehicle
from uavform.errors import InvalidValueError
from uavform.models import HoldingParams, HoldingStep, holding_rhs
from uavform.types import HoldCommand, VehicleKind, VehicleLimits

P = HoldingParams(tau_speed_s=1.3, tau_turn_s=0.6, tau_alt_a_s=1.0, tau_alt_b_s=4.0)


@pytest.mark.parametrize(("dt", "substeps"), [(0.01, 1), (0.1, 1), (0.5, 4)])
def test_exact_step_matches_ode_solution(dt, substeps):
    """HoldingStep against an independent high-accuracy integration of (4.2)-(4.3)."""
    x0 = np.array([10.0, -5.0, 0.3, 20.0, -0.2, 900.0, 1.0])
    u = np.array([26.0, 0.4, 1000.0])
    ref = solve_ivp(lambda t, x: holding_rhs(t, x, u, P), (0, dt), x0, rtol=1e-12, atol=1e-12)
    got = HoldingStep(P, dt, substeps).step(tuple(x0), *u)
    assert np.allclose(got, ref.y[:, -1], rtol=0, atol=1e-8)


def test_halving_the_integrator_step_changes_nothing():
    x = (0.0, 0.0, math.pi, 20.0, 0.0, 900.0, 0.0)
    coarse, fine = HoldingStep(P, 0.05, 1), HoldingStep(P, 0.05, 2)
    xa = xb = x
    for k in range(2000):
        w = 0.4 * math.sin(0.05 * k)
        xa = coarse.step(xa, 22.0, w, 1000.0)
        xb = fine.step(xb, 22.0, w, 1000.0)
    assert np.allclose(xa, xb, atol=1e-6)


def test_zero_time_constants_follow_commands_instantly():
    p = HoldingParams(0.0, 0.0, 0.0, 0.0)
    x = HoldingStep(p, 0.1).step((0, 0, 0, 5.0, 0.0, 10.0, 0.0), 7.0, 0.5, 12.0)
    assert x[3] == 7.0 and x[4] == 0.5 and x[5] == 12.0
    assert x[2] == pytest.approx(0.05)
    # exact arc: chord of a circle of radius V/ω over angle ωΔt
    r = 7.0 / 0.5
    assert x[0] == pytest.approx(r * math.sin(0.05), rel=1e-9)
    assert x[1] == pytest.approx(r * (1 - math.cos(0.05)), rel=1e-6)


def test_altitude_second_order_unit_dc_gain():
    v = SimVehicle(
        VehicleKind.FIXED_WING,
        InitialState(0, 0, 900, 0, 20),
        VehicleLimits(max_climb_rate_mps=50.0, max_sink_rate_mps=50.0),
        P,
        0.05,
    )
    v.send(HoldCommand(20, 0, 1000))
    for _ in range(2000):
        v.advance()
    assert v.latest_state().alt_m == pytest.approx(1000.0, abs=1e-3)


def test_climb_rate_limit_enforced_and_reported():
    v = SimVehicle(
        VehicleKind.FIXED_WING,
        InitialState(0, 0, 900, 0, 20),
        VehicleLimits(max_climb_rate_mps=2.0),
        P,
        0.05,
    )
    v.send(HoldCommand(20, 0, 1000))
    climbs = []
    for _ in range(400):
        v.advance()
        climbs.append(v.latest_state().climb_rate_mps)
    assert max(climbs) <= 2.0 + 1e-6
    assert v.last_saturation.alt_rate


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"tau_speed_s": -1.0}, "tau_speed_s"),
        ({"tau_turn_s": float("nan")}, "tau_turn_s"),
        ({"tau_alt_a_s": 0.0, "tau_alt_b_s": 4.0}, "tau_alt_a_s"),
        ({"dead_time_s": -0.1}, "dead_time_s"),
        ({"turn_rate_gain": 0.0}, "turn_rate_gain"),
    ],
)
def test_params_validation(kw, field):
    with pytest.raises(InvalidValueError) as err:
        HoldingParams(**kw)
    assert err.value.field == field


def test_vehicle_clips_commands_and_reports():
    v = SimVehicle(
        VehicleKind.FIXED_WING, InitialState(0, 0, 100, 0, 20), VehicleLimits(12, 35, 0.5), P, 0.01
    )
    sat = v.send(HoldCommand(80.0, 3.0, 100.0))
    assert sat.speed and sat.turn_rate
    assert v.command == HoldCommand(35.0, 0.5, 100.0)


def test_dead_time_delays_response_and_gain_scales_turn_rate():
    p = HoldingParams(0.0, 0.0, 0.0, 0.0, dead_time_s=0.2, turn_rate_gain=0.75)
    v = SimVehicle(
        VehicleKind.UNICYCLE, InitialState(0, 0, 0, 0, 5.0), VehicleLimits(-10, 10, 1.0), p, 0.01
    )
    v.send(HoldCommand(5.0, 0.4, 0.0))
    rates = []
    for _ in range(40):
        v.advance()
        rates.append(v.latest_state().turn_rate_rad_s)
    assert rates[18] == 0.0  # still inside the 0.2 s dead time
    assert rates[-1] == pytest.approx(0.3)


def test_unicycle_reverses():
    v = SimVehicle(
        VehicleKind.UNICYCLE,
        InitialState(0, 0, 0, 0, -17.5),
        VehicleLimits(-40, 40, 1.0),
        HoldingParams(0, 0, 0, 0),
        0.1,
    )
    for _ in range(10):
        v.advance()
    assert v.latest_state().north_m == pytest.approx(-17.5)


def test_initial_speed_outside_limits_rejected():
    with pytest.raises(InvalidValueError, match=r"initial\.speed_mps"):
        SimVehicle(VehicleKind.FIXED_WING, InitialState(0, 0, 0, 0, 5.0), VehicleLimits(), P, 0.01)


def test_bad_step_settings():
    with pytest.raises(InvalidValueError, match="dt_s"):
        HoldingStep(P, 0.0)
    with pytest.raises(InvalidValueError, match="substeps"):
        HoldingStep(P, 0.1, 0)


@pytest.mark.parametrize("substeps", [1, 2])
def test_planar_steps_are_step_to_the_bit(substeps):
    """HoldingStep.step_planar (the dead-time predictor's loop) is step() once per command,
    planar channels, bit for bit — the unrolled one-interval form and the general one."""
    rng = np.random.default_rng(7)
    model = HoldingStep(HoldingParams(0.4, 0.21, 0.0, 0.0), 0.05, substeps)
    cmds = [
        HoldCommand(float(v), float(w), 100.0)
        for v, w in zip(rng.uniform(15, 35, 40), rng.uniform(-0.5, 0.5, 40), strict=True)
    ]
    x = (12.0, -40.0, 3.1, 27.0, 0.3, 100.0, 0.0)  # heading near π: the wrap is exercised
    for c in cmds:
        x = model.step(x, c.speed_mps, c.turn_rate_rad_s, x[5], 0.0)
    assert model.step_planar(12.0, -40.0, 3.1, 27.0, 0.3, cmds) == x[:5]
