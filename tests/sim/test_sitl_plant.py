"""The SITL plane's airframe response (sim/sitl/plant.py), measured without sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.sitl.config import PlantParams
from sim.sitl.plant import (
    GRAVITY_MPS2,
    PlaneAirframe,
    PlaneDemand,
    cruise_airspeed_mps,
    overshoot_for_damping,
)
from uavform.models import HoldingParams
from uavform.types import VehicleLimits

DT = 0.01
LIM = VehicleLimits(min_speed_mps=12.0, max_speed_mps=35.0, max_climb_rate_mps=5.0)


def _run(af: PlaneAirframe, s, demand: PlaneDemand, t_s: float):
    out = []
    for _ in range(round(t_s / af.dt_s)):
        s = af.step(s, demand)
        out.append(s)
    return s, out


def _realistic(dt: float = DT, **kw) -> PlaneAirframe:
    return PlaneAirframe(PlantParams(**kw), HoldingParams(), LIM, dt, realistic=True)


def test_turn_dead_time_overshoot_and_frequency() -> None:
    af = _realistic()
    s0 = af.initial(0.0, 0.0, 100.0, 0.0, 20.0)
    phi = math.radians(20.0)
    _, traj = _run(af, s0, PlaneDemand(phi, 20.0, 100.0), 8.0)
    t = np.arange(1, len(traj) + 1) * DT
    w = np.array([s.turn_rate_rad_s for s in traj])
    roll = np.array([s.roll_rad for s in traj])
    # dead time: nothing moves before 0.23 s, then it does
    first = t[np.argmax(np.abs(roll) > 1e-3 * phi)]
    assert 0.23 <= first <= 0.26
    # overshoot of the lightly damped roll mode, within the measured 12-25 %
    over = roll.max() / roll[-1] - 1.0
    assert 0.12 <= over <= 0.25
    assert over == pytest.approx(overshoot_for_damping(0.48), abs=0.01)
    # ~0.8 Hz: time from the first peak to the next trough is half a period
    k_peak = int(np.argmax(roll))
    k_trough = k_peak + int(np.argmin(roll[k_peak : k_peak + 200]))
    assert (t[k_trough] - t[k_peak]) == pytest.approx(0.5 / 0.8, rel=0.05)
    # steady turn rate: 0.75 g tan φ / V_tas with V_tas = 1.07 V_eas
    v_tas = 1.07 * 20.0
    assert w[-1] == pytest.approx(0.75 * GRAVITY_MPS2 * math.tan(phi) / v_tas, rel=1e-3)


def test_roll_mode_discretisation_matches_fine_integration() -> None:
    """The exact (ZOH) roll step against an independent RK4 of φ̈ = ωn²(u-φ) - 2ζωn φ̇."""
    p = PlantParams(dead_time_s=0.0)
    af = PlaneAirframe(p, HoldingParams(), LIM, 0.05, realistic=True)
    s, _ = _run(af, af.initial(0, 0, 100, 0, 20), PlaneDemand(0.3, 20.0, 100.0), 1.0)
    zeta = p.roll_damping
    wn = 2 * math.pi * p.roll_freq_hz / math.sqrt(1 - zeta**2)

    def f(x: np.ndarray) -> np.ndarray:
        return np.array([x[1], wn**2 * (0.3 - x[0]) - 2 * zeta * wn * x[1]])

    x = np.zeros(2)
    h = 1e-4
    for _ in range(10000):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert s.roll_rad == pytest.approx(x[0], abs=1e-9)
    assert s.roll_rate_rad_s == pytest.approx(x[1], abs=1e-8)


def test_airspeed_demand_is_rate_limited_up_and_down() -> None:
    p = PlantParams(speed_rate_ref_mps=0.0)  # constant rates
    af = _realistic(speed_rate_ref_mps=0.0)
    s = af.initial(0.0, 0.0, 100.0, 0.0, 20.0)
    s, traj = _run(af, s, PlaneDemand(0.0, 28.0, 100.0), 3.0)
    # the demand ramps at the TECS rate (a rate limit, not a lag)
    assert traj[-1].eas_demand_mps == pytest.approx(20.0 + p.speed_rate_up_mps2 * 3.0, abs=1e-9)
    s, _ = _run(af, s, PlaneDemand(0.0, 28.0, 100.0), 40.0)
    assert s.eas_mps == pytest.approx(28.0, abs=0.01)
    assert s.speed_mode == pytest.approx((0.0, 0.0), abs=1e-3)  # the mode dies out in trim
    s, traj = _run(af, s, PlaneDemand(0.0, 20.0, 100.0), 2.0)
    assert traj[-1].eas_demand_mps == pytest.approx(28.0 - p.speed_rate_down_mps2 * 2.0, abs=1e-9)


def test_airspeed_demand_slews_at_the_tecs_rates_of_the_airspeed_flown() -> None:
    """Each step's demand increment is AP_TECS's limit at that step's airspeed
    (uavform.tecs): the rise from 20 to 28 m/s slows as 1/V, the fall from 28 m/s starts
    faster than the cruise rate (above the cruise airspeed, AIRSPEED_CRUISE 22 m/s)."""
    from uavform.tecs import tecs_speed_rate_limits_mps2

    p = PlantParams()
    af = _realistic()
    s = af.initial(0.0, 0.0, 100.0, 0.0, 20.0)
    cruise = cruise_airspeed_mps(p, LIM)
    assert cruise == 22.0
    for target in (28.0, 14.0):
        slews = []
        for _ in range(1500):
            nxt = af.step(s, PlaneDemand(0.0, target, 100.0))
            up, down = tecs_speed_rate_limits_mps2(
                s.eas_mps, p.speed_rate_up_mps2, p.speed_rate_down_mps2,
                p.speed_rate_ref_mps, cruise, LIM.max_speed_mps, p.tecs_sink_max_over_min,
            )  # fmt: skip
            rate = (nxt.eas_demand_mps - s.eas_demand_mps) / DT
            if abs(target - nxt.eas_demand_mps) > 1e-9:  # still slewing
                slews.append((s.eas_mps, rate, up if target > s.eas_demand_mps else -down))
            s = nxt
        assert len(slews) > 100
        assert max(abs(r - want) for _, r, want in slews) < 1e-9
        if target > 20.0:  # up: slower at the higher airspeed, 1/V exactly
            v0, r0, _ = slews[0]
            v1, r1, _ = slews[-1]
            assert r1 * v1 == pytest.approx(r0 * v0, rel=1e-9) and r1 < 0.85 * r0
        else:  # down from 28 m/s: faster than the cruise rate until below the cruise speed
            assert -slews[0][1] > 1.2 * p.speed_rate_down_mps2
            assert -slews[-1][1] == pytest.approx(p.speed_rate_down_mps2, rel=1e-9)


@pytest.mark.parametrize(("resonance", "tol"), [(0.0, 0.01), (4.68, 0.02)])
def test_tecs_energy_mode_is_its_transfer_function(resonance, tol) -> None:
    """A 3 m/s step (17 → 20 → 23 m/s of ground speed is what the identification flies):
    EAS against an independent computation, scipy's lsim of (k s²/ω² + 1)/((τ s + 1)
    (s²/ω² + 2ζ s/ω + 1)), times the resonance ω_r²/(s² + 2ζ_r ω_r s + ω_r²) where it is
    on, on the plant's own rate-limited demand (linear between samples, as the plant takes
    it); the shape real ArduPlane's TECS has: most of the step at once, then a dip before
    the slow rest, then an overshoot.  The error is the lag's (and the resonance's) hold of
    its input over δt = 0.01 s: measured 0.005 m/s without the resonance, 0.016 with."""
    from scipy import signal

    p = PlantParams(speed_resonance_freq_rad_s=resonance)
    af = _realistic(speed_resonance_freq_rad_s=resonance)
    _, traj = _run(af, af.initial(0.0, 0.0, 100.0, 0.0, 20.0), PlaneDemand(0.0, 23.0, 100.0), 30.0)
    t = np.arange(len(traj) + 1) * DT
    dem = np.array([20.0] + [x.eas_demand_mps for x in traj]) - 20.0
    eas = np.array([20.0] + [x.eas_mps for x in traj]) - 20.0
    w, z, k = p.speed_mode_freq_rad_s, p.speed_mode_damping, p.speed_mode_zero_gain
    den = np.polymul([p.speed_lag_s, 1.0], [1.0 / w**2, 2.0 * z / w, 1.0])
    if resonance > 0.0:
        wr, zr = p.speed_resonance_freq_rad_s, p.speed_resonance_damping
        den = np.polymul(den, [1.0 / wr**2, 2.0 * zr / wr, 1.0])
    assert (traj[-1].speed_res != ()) == (resonance > 0.0)
    _, want, _ = signal.lsim(signal.lti([k / w**2, 0.0, 1.0], den), dem, t)
    assert np.max(np.abs(eas - want)) < tol
    first_peak = int(np.argmax(eas[: round(4.0 / DT)]))
    dip = first_peak + int(np.argmin(eas[first_peak : first_peak + round(4.0 / DT)]))
    assert eas[first_peak] > 0.6 * 3.0 and eas[first_peak] - eas[dip] > 0.3
    assert eas.max() > 3.0 * 1.05 and abs(eas[-1] - 3.0) < 0.05
    # the ideal plant has none of it
    ideal = PlaneAirframe(PlantParams(), HoldingParams(tau_speed_s=1.0), LIM, DT, False)
    _, traj = _run(ideal, ideal.initial(0, 0, 100, 0, 20.0), PlaneDemand(0.0, 23.0, 100.0), 5.0)
    v = np.array([x.eas_mps for x in traj])
    assert np.all(np.diff(v) >= 0.0) and {x.speed_mode for x in traj} == {(0.0, 0.0)}


def test_ground_speed_is_true_airspeed() -> None:
    af = _realistic()
    s, _ = _run(af, af.initial(0, 0, 100, 0.3, 20.0), PlaneDemand(0.0, 20.0, 100.0), 2.0)
    st = af.vehicle_state(s, 2.0)
    assert st.speed_mps == pytest.approx(1.07 * 20.0)
    assert math.hypot(s.north_m, s.east_m) == pytest.approx(1.07 * 20.0 * 2.0, rel=1e-9)
    assert math.atan2(s.east_m, s.north_m) == pytest.approx(0.3)


def test_ideal_plane_is_the_holding_model() -> None:
    """realistic=False: ω̇ = (g tan φ_d / V - ω)/τ_ω (4.3), no dead time, EAS = TAS."""
    params = HoldingParams(tau_speed_s=1.0, tau_turn_s=0.5)
    af = PlaneAirframe(PlantParams.ideal(), params, LIM, 0.02, realistic=False)
    s = af.initial(0.0, 0.0, 100.0, 0.0, 20.0)
    phi = 0.3
    s, _ = _run(af, s, PlaneDemand(phi, 20.0, 100.0), 1.0)
    wc = GRAVITY_MPS2 * math.tan(phi) / 20.0
    assert s.turn_rate_rad_s == pytest.approx(wc * (1 - math.exp(-1.0 / 0.5)), rel=1e-9)
    s, _ = _run(af, s, PlaneDemand(0.0, 25.0, 100.0), 2.0)
    assert s.eas_mps == pytest.approx(25.0 - 5.0 * math.exp(-2.0), rel=1e-9)
    assert af.vehicle_state(s, 0).speed_mps == s.eas_mps


def test_altitude_respects_climb_limit_and_settles() -> None:
    af = _realistic()
    s = af.initial(0.0, 0.0, 100.0, 0.0, 20.0)
    s, traj = _run(af, s, PlaneDemand(0.0, 20.0, 150.0), 60.0)
    assert max(x.climb_rate_mps for x in traj) <= 5.0 + 1e-6
    assert s.alt_m == pytest.approx(150.0, abs=0.05)


def test_demand_validation() -> None:
    with pytest.raises(ValueError, match="roll_rad"):
        PlaneDemand(float("nan"), 20.0, 100.0)
    with pytest.raises(ValueError, match="roll_damping"):
        PlantParams(roll_damping=1.0)


def test_the_nose_skids_and_the_path_rings_as_on_arduplane_sitl() -> None:
    """PlantParams' yaw mode against the step measured on ArduPlane SITL (15° roll-in at
    20 m/s): β = χ − ψ dips (adverse yaw) then rings above its steady κω, the course rate
    overshoots the bank's k g tan φ / V; a straight, level plane has no skid."""
    af = _realistic()
    p = af.plant
    s0 = af.initial(0.0, 0.0, 100.0, 0.0, 20.0)
    phi = math.radians(15.2)
    s, traj = _run(af, s0, PlaneDemand(phi, 20.0, 100.0), 6.0)
    beta = np.array([x.skid_rad for x in traj])
    w = np.array([x.turn_rate_rad_s for x in traj])
    w_bank = p.turn_gain * GRAVITY_MPS2 * math.tan(s.roll_rad) / (1.07 * 20.0)
    assert -0.02 < beta.min() < -0.01  # the nose first swings out of the turn
    assert beta.max() == pytest.approx(0.043, abs=0.006)  # measured +0.043
    assert s.skid_rad == pytest.approx(p.skid_per_turn_rate_s * w_bank, rel=0.02)
    assert 1.3 < w.max() / w_bank < 1.7  # measured 1.4-1.5
    assert s.turn_rate_rad_s == pytest.approx(w_bank, rel=1e-3)  # steady: the bank's rate
    level, _ = _run(af, s0, PlaneDemand(0.0, 20.0, 100.0), 1.0)
    assert level.skid_rad == 0.0 and level.heading_rad == 0.0
    # the ideal plant's nose is on the course
    ideal = PlaneAirframe(PlantParams.ideal(), HoldingParams(), LIM, DT, realistic=False)
    s, _ = _run(ideal, ideal.initial(0, 0, 100, 0, 20), PlaneDemand(phi, 20.0, 100.0), 2.0)
    assert s.skid_rad == 0.0


def test_roll_rate_is_capped() -> None:
    # a 60° bank reversal: the 2nd-order mode alone would roll at ~3.6 rad/s
    af = _realistic()
    s0 = af.initial(0.0, 0.0, 100.0, 0.0, 20.0)
    s, _ = _run(af, s0, PlaneDemand(math.radians(30.0), 20.0, 100.0), 4.0)
    _, traj = _run(af, s, PlaneDemand(math.radians(-30.0), 20.0, 100.0), 5.0)
    rates = [abs(x.roll_rate_rad_s) for x in traj]
    assert max(rates) == pytest.approx(af.plant.roll_rate_max_rad_s)
    assert traj[-1].roll_rad == pytest.approx(math.radians(-30.0), abs=0.01)
