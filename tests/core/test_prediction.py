import math

import pytest

from sim.vehicle import InitialState, SimVehicle
from uavform.models import HoldingParams
from uavform.prediction import extrapolate, predict_own, predictor_model
from uavform.types import HoldCommand, VehicleKind, VehicleLimits, VehicleState


def test_extrapolate_is_the_exact_arc():
    v = SimVehicle(
        VehicleKind.UNICYCLE,
        InitialState(5, -3, 0, 0.7, 12.0, 0.3),
        VehicleLimits(-20, 20, 1),
        HoldingParams(0, 0, 0, 0),
        0.01,
    )
    v.send(HoldCommand(12.0, 0.3, 0.0))
    s0 = v.latest_state()
    for _ in range(150):
        v.advance()
    s1 = v.latest_state()
    p = extrapolate(s0, 1.5)
    assert p.t_s == pytest.approx(s1.t_s)
    assert (p.north_m, p.east_m) == pytest.approx((s1.north_m, s1.east_m), abs=1e-9)
    assert p.heading_rad == pytest.approx(s1.heading_rad, abs=1e-12)
    straight = extrapolate(VehicleState(0, 0, 0, 0, math.pi / 2, 10.0, 0.0), 2.0)
    assert (straight.north_m, straight.east_m) == pytest.approx((0.0, 20.0), abs=1e-12)


def test_predict_own_matches_a_delayed_vehicle():
    """A vehicle with dead time d reaches, d later, the state its in-flight commands imply."""
    p = HoldingParams(1.0, 0.5, 0.0, 0.0, dead_time_s=0.3)
    dt = 0.1
    v = SimVehicle(VehicleKind.FIXED_WING, InitialState(0, 0, 100, 0, 20.0), VehicleLimits(), p, dt)
    sent = []
    for k in range(30):  # a varying command history
        cmd = HoldCommand(20.0 + 0.2 * k, 0.02 * math.sin(k), 100.0)
        v.send(cmd)
        sent.append(cmd)
        v.advance()
    now = v.latest_state()
    in_flight = sent[-3:]  # sent within the last 0.3 s, not yet acting
    pred = predict_own(now, in_flight, dt, predictor_model(1.0, 0.5, dt))
    for _ in range(3):
        v.send(HoldCommand(25.0, 0.0, 100.0))  # later commands do not matter yet
        v.advance()
    later = v.latest_state()
    assert pred.t_s == pytest.approx(later.t_s)
    assert (pred.north_m, pred.east_m) == pytest.approx((later.north_m, later.east_m), abs=1e-9)
    assert pred.speed_mps == pytest.approx(later.speed_mps, abs=1e-12)
    assert pred.turn_rate_rad_s == pytest.approx(later.turn_rate_rad_s, abs=1e-12)
