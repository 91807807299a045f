import math

import pytest

from sim.vehicle import InitialState, SimVehicle
from uavform.models import HoldingParams
from uavform.prediction import (
    channel_terms,
    extrapolate,
    predict_own,
    predict_own_terms,
    predictor_model,
)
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


def _assert_same(pred: VehicleState, later: VehicleState) -> None:
    assert pred.t_s == pytest.approx(later.t_s)
    assert (pred.north_m, pred.east_m) == pytest.approx((later.north_m, later.east_m), abs=1e-9)
    assert pred.speed_mps == pytest.approx(later.speed_mps, abs=1e-12)
    assert pred.turn_rate_rad_s == pytest.approx(later.turn_rate_rad_s, abs=1e-12)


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
    _assert_same(pred, later)


@pytest.mark.parametrize(("n_speed", "n_turn"), [(4, 1), (4, 2), (3, 3)])
def test_channel_terms_predict_a_vehicle_with_a_dead_time_per_channel(n_speed, n_turn):
    """A vehicle whose speed channel answers n_speed periods late and its turn channel
    n_turn (the delays kept here by index, the dynamics SimVehicle's without dead time):
    n_turn periods on, it is where the queue of the last n_speed commands, each channel's
    taken at its own delay, predicts it; equal delays: the queue as it is."""
    dt = 0.1
    v = SimVehicle(
        VehicleKind.UNICYCLE, InitialState(0, 0, 0, 0.2, 2.5), VehicleLimits(-5, 5, 1),
        HoldingParams(0.3, 0.05, 0.0, 0.0), dt,
    )  # fmt: skip
    sent = [HoldCommand(2.5 + math.sin(0.7 * k), 0.4 * math.cos(0.3 * k), 0.0) for k in range(40)]

    def acting(j: int) -> HoldCommand:  # the speed of command j - n_speed, the turn of j - n_turn
        vs, ws = sent[max(j - n_speed, 0)], sent[max(j - n_turn, 0)]
        return HoldCommand(vs.speed_mps, ws.turn_rate_rad_s, 0.0)

    now_k = 30
    for j in range(now_k):
        v.send(acting(j))
        v.advance()
    now = v.latest_state()
    model = predictor_model(0.3, 0.05, dt)
    queue = [
        model.planar_terms(c.speed_mps, c.turn_rate_rad_s) for c in sent[now_k - n_speed : now_k]
    ]
    terms = channel_terms(queue, n_turn)
    assert len(terms) == n_turn
    if n_speed == n_turn:
        assert terms == queue
    pred = predict_own_terms(now, terms, dt, model)
    for j in range(now_k, now_k + n_turn):
        v.send(acting(j))
        v.advance()
    later = v.latest_state()
    _assert_same(pred, later)
    # predicted with both channels at the speed channel's delay instead: not the vehicle
    if n_speed != n_turn:
        wrong = predict_own_terms(now, queue[:n_turn], dt, model)
        assert abs(wrong.turn_rate_rad_s - later.turn_rate_rad_s) > 1e-3


def test_channel_terms_refuses_a_horizon_beyond_the_queue():
    with pytest.raises(ValueError, match="horizon"):
        channel_terms([(1.0, 0.0, 0.0, 0.0, 0.0, 0.0)], 2)
