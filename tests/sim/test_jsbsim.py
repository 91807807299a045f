"""JSBSim aircraft under our holding-mode autopilot (sim/jsbsim): holds, limits, frames,
bad input.  Every figure is on vehicle time (lockstep), never wall time."""

from __future__ import annotations

import math
import shutil
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import jsbsim
import numpy as np
import pymap3d
import pytest

from sim.jsbsim import (
    DEFAULT_HOME,
    AirframeLimits,
    AutopilotGains,
    JsbsimSettings,
    JsbsimVehicle,
    TrimError,
    Turbulence,
    Wind,
    fdm,
    fdm_steps,
)
from sim.jsbsim.fdm import _Geodesy
from sim.vehicle import InitialState
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand, VehicleLimits, wrap_pi

pytestmark = pytest.mark.jsbsim

LIM = VehicleLimits(20.0, 35.0, 0.5, 1.5, 3.0)
DT = 0.05


def _fly(plan, t_end_s, *, settings=None, v0=25.0, alt0=300.0, dt=DT):
    """Fly a command plan [(t_s, HoldCommand)]; returns the vehicle and rows of
    (t, V, ω, alt, roll, airspeed, course)."""
    init = InitialState(0.0, 0.0, alt0, 0.5, v0)
    veh = JsbsimVehicle(init, LIM, settings or JsbsimSettings(), dt)
    rows, i = [], 0
    while veh.t_s < t_end_s - 1e-9:
        while i + 1 < len(plan) and veh.t_s >= plan[i + 1][0] - 1e-9:
            i += 1
        veh.send(plan[i][1])
        veh.advance()
        s = veh.latest_state()
        roll, _, _ = veh.attitude()
        rows.append((s.t_s, s.speed_mps, s.turn_rate_rad_s, s.alt_m, roll, veh._raw[0] * 0.3048,
                     s.heading_rad))  # fmt: skip
    return veh, np.array(rows)


def _window(a, t0, t1):
    return a[(a[:, 0] >= t0) & (a[:, 0] <= t1)]


def test_trimmed_start_holds_its_flight():
    veh, a = _fly([(0.0, HoldCommand(25.0, 0.0, 300.0))], 20.0)
    assert np.abs(a[:, 1] - 25.0).max() < 0.1
    assert np.abs(a[:, 2]).max() < 0.005
    assert np.abs(a[:, 3] - 300.0).max() < 0.3
    # the start is where it was asked, in the local frame about home
    assert veh.trim.throttle > 0.0


def test_speed_turn_and_altitude_steps_are_held():
    plan = [
        (0.0, HoldCommand(25.0, 0.0, 300.0)),
        (5.0, HoldCommand(28.0, 0.0, 300.0)),
        (30.0, HoldCommand(28.0, 0.1, 300.0)),
        (55.0, HoldCommand(25.0, 0.0, 315.0)),
    ]
    _, a = _fly(plan, 90.0)
    assert abs(_window(a, 22.0, 30.0)[:, 1].mean() - 28.0) < 0.3  # speed step settled
    w = _window(a, 42.0, 55.0)
    assert abs(w[:, 2].mean() - 0.1) < 0.005 and w[:, 2].std() < 0.005  # turn-rate hold
    assert np.abs(_window(a, 30.0, 55.0)[:, 3] - 300.0).max() < 3.0  # altitude kept in the turn
    assert abs(_window(a, 80.0, 90.0)[:, 3].mean() - 315.0) < 1.0  # altitude step
    assert abs(_window(a, 80.0, 90.0)[:, 1].mean() - 25.0) < 0.5


def test_saturated_commands_never_stall_never_overbank_bounded_height_loss():
    """Max-rate turns both ways at the lowest speed, then a dive-and-slow demand: the bank
    overshoots its 30° limit by at most 6° on a full-rate reversal (measured 5.3°, at the
    reversal only), airspeed never falls below the stall, and the height lost in the
    max-rate turns stays under 3 m (measured < 1 m)."""
    lim = AirframeLimits()
    plan = [
        (0.0, HoldCommand(20.0, 0.5, 300.0)),
        (30.0, HoldCommand(20.0, -0.5, 300.0)),
        (60.0, HoldCommand(10.0, 0.5, 250.0)),  # below every limit: clipped
    ]
    veh, a = _fly(plan, 90.0)
    stall = 17.0
    assert np.abs(a[:, 4]).max() <= lim.bank_limit_rad + math.radians(6.0)
    assert np.abs(_window(a, 10.0, 30.0)[:, 4]).max() <= lim.bank_limit_rad + math.radians(1.0)
    assert a[:, 5].min() > stall
    assert 300.0 - _window(a, 0.0, 60.0)[:, 3].min() < 3.0
    # a turn at the bank limit turns at about g·tan(φmax)/V
    w = _window(a, 15.0, 30.0)[:, 2].mean()
    assert w == pytest.approx(lim.max_turn_rate_rad_s(20.0), rel=0.1)
    assert veh.command.speed_mps == 20.0  # the hold limits clipped the 10 m/s demand


def test_inner_loops_in_jsbsim_fly_as_the_python_law():
    """The inner loops as JSBSim system components (the default) and as
    HoldAutopilotLaw.inner in Python fly the same steps, a max-rate reversal included
    (measured: 0.02 m/s, 0.002 rad/s, 0.01 m, 0.23° apart; they differ by one FDM step of
    latency: the FDM's system runs after its state update, Python before the next one)."""
    plan = [
        (0.0, HoldCommand(25.0, 0.0, 300.0)),
        (5.0, HoldCommand(28.0, 0.1, 300.0)),
        (25.0, HoldCommand(24.0, -0.5, 310.0)),
    ]
    _, cpp = _fly(plan, 45.0)
    _, py = _fly(plan, 45.0, settings=JsbsimSettings(inner_loops="python"))
    assert np.abs(cpp[:, 1] - py[:, 1]).max() < 0.1  # speed
    assert np.abs(cpp[:, 2] - py[:, 2]).max() < 0.01  # turn rate
    assert np.abs(cpp[:, 3] - py[:, 3]).max() < 0.2  # altitude
    assert np.abs(cpp[:, 4] - py[:, 4]).max() < math.radians(1.0)  # bank


def test_inner_loop_gains_and_slew_reach_the_jsbsim_system():
    """A vehicle's own gains and bank slew are what the FDM's system flies with; the system
    runs only once engaged (after the trim)."""
    gains = replace(AutopilotGains(), bank_p_per_rad=2.5, yaw_damper_per_rad_s=0.7)
    limits = AirframeLimits(bank_slew_rad_s=math.radians(15.0))
    veh = JsbsimVehicle(
        InitialState(0, 0, 300, 0, 25), LIM, JsbsimSettings(gains=gains, limits=limits), DT
    )
    f = veh.air.fdm
    assert f["uavform/engaged"] == 1.0
    assert f["uavform/gain/bank-p"] == 2.5 and f["uavform/gain/yaw-damper"] == 0.7
    assert f["uavform/gain/bank-slew-rad_sec"] == pytest.approx(math.radians(15.0))
    assert f["uavform/elevator-trim-norm"] == pytest.approx(veh.trim.elevator)


def test_private_aircraft_copy_is_made_again_when_gone():
    """The aircraft copy carrying the inner-loop system lives in this process's temp
    directory; removed (a temp cleaner, a forked child's exit), the next vehicle makes it
    again instead of failing to load."""
    root = fdm._aircraft_root_with_autopilot("J3Cub")
    shutil.rmtree(root)
    veh = JsbsimVehicle(InitialState(0, 0, 300, 0, 25), LIM, JsbsimSettings(), DT)
    veh.send(HoldCommand(25.0, 0.0, 300.0))
    veh.advance()
    assert fdm._aircraft_root_with_autopilot("J3Cub") != root


def test_what_the_private_copy_drops_changes_nothing_airborne(monkeypatch):
    """The private copy has no ground contacts (they cost ≈ 14 % of an FDM step, and a
    lockstep aircraft never touches the ground) and none of the FCS components whose
    outputs nothing reads (≈ 4 %); airborne, a copy that keeps them all flies the same
    trajectory to the bit — a descent to 40 m and a max-rate reversal included."""
    root = fdm._aircraft_root_with_autopilot("J3Cub")
    xml = (Path(root) / "J3Cub" / "J3Cub.xml").read_text()
    assert "<contact" not in xml and "uavform_autopilot.xml" in xml
    bundled = Path(jsbsim.get_default_root_dir()) / "aircraft" / "J3Cub"
    for rel, names in fdm.UNREAD_COMPONENTS["J3Cub"].items():
        system = (Path(root) / "J3Cub" / rel).read_text()
        assert not any(f'name="{n}"' in system for n in names)
        # what they write is read by no other part of the bundled aircraft
        source = ET.parse(bundled / rel).getroot()
        written = {
            o.text.strip()
            for c in source.iter()
            if c.get("name") in names
            for o in c.iter("output")
        }
        assert written
        rest = (bundled / "J3Cub.xml").read_text()
        rest += "".join(p.read_text() for p in (bundled / "Engines").glob("*.xml"))
        rest += "".join(
            (e.text or "")
            for channel in source.iter("channel")
            for c in channel
            if c.get("name") not in names
            for e in c.iter()
            if e.tag in ("input", "property")
        )
        assert not any(w in rest for w in written)
    plan = [
        (0.0, HoldCommand(25.0, 0.0, 300.0)),
        (3.0, HoldCommand(30.0, 0.5, 40.0)),
        (40.0, HoldCommand(22.0, -0.5, 60.0)),
    ]
    _, without = _fly(plan, 60.0, alt0=80.0)
    assert without[:, 3].min() < 45.0  # it did fly low
    original = fdm._aircraft_root_with_autopilot
    monkeypatch.setattr(
        fdm, "_aircraft_root_with_autopilot", lambda a: original(a, as_bundled=True)
    )
    kept = fdm._aircraft_root_with_autopilot("J3Cub")
    assert "<contact" in (Path(kept) / "J3Cub" / "J3Cub.xml").read_text()
    _, as_bundled = _fly(plan, 60.0, alt0=80.0)
    assert np.array_equal(without, as_bundled)


def test_reported_state_is_kinematically_consistent():
    """Position differences match V·[cos ψ, sin ψ] and heading differences match ω: the
    state the controllers see obeys (4.2)."""
    plan = [(0.0, HoldCommand(25.0, 0.08, 300.0)), (20.0, HoldCommand(30.0, -0.05, 300.0))]
    veh = JsbsimVehicle(InitialState(0.0, 0.0, 300.0, 0.0, 25.0), LIM, JsbsimSettings(), DT)
    states = []
    i = 0
    while veh.t_s < 40.0:
        while i + 1 < len(plan) and veh.t_s >= plan[i + 1][0]:
            i += 1
        veh.send(plan[i][1])
        veh.advance()
        states.append(veh.latest_state())
    n = np.array([s.north_m for s in states])
    e = np.array([s.east_m for s in states])
    v = np.array([s.speed_mps for s in states])
    psi = np.unwrap([s.heading_rad for s in states])
    w = np.array([s.turn_rate_rad_s for s in states])
    vm, pm = 0.5 * (v[1:] + v[:-1]), 0.5 * (psi[1:] + psi[:-1])
    assert np.abs(np.diff(n) / DT - vm * np.cos(pm)).max() < 0.02
    assert np.abs(np.diff(e) / DT - vm * np.sin(pm)).max() < 0.02
    assert np.abs(np.diff(psi) / DT - 0.5 * (w[1:] + w[:-1])).max() < 0.01


def test_fast_geodesy_matches_pymap3d():
    geo = _Geodesy(DEFAULT_HOME)
    h = DEFAULT_HOME
    for n, e, up in [(0.0, 0.0, 0.0), (1500.0, -800.0, 300.0), (-5000.0, 4000.0, 1000.0)]:
        lat, lon, alt = pymap3d.ned2geodetic(n, e, -up, h.lat_deg, h.lon_deg, h.alt_amsl_m)
        got = geo.north_east(math.radians(lat), math.radians(lon), alt)
        assert got == pytest.approx((n, e), abs=1e-3)


def test_initial_position_and_heading_in_the_local_frame():
    init = InitialState(150.0, 20.0, 900.0, math.pi, 28.0)
    s = JsbsimVehicle(init, LIM, JsbsimSettings(), DT).latest_state()
    assert (s.north_m, s.east_m) == pytest.approx((150.0, 20.0), abs=0.05)
    assert s.alt_m == pytest.approx(900.0, abs=0.05)
    assert abs(wrap_pi(s.heading_rad - math.pi)) < 0.01
    assert s.speed_mps == pytest.approx(28.0, abs=0.05)


def test_fdm_rate_is_at_least_100_hz_and_divides_the_period():
    assert fdm_steps(0.05, 100.0) == 5
    assert fdm_steps(0.01, 100.0) == 1
    assert fdm_steps(0.1, 120.0) == 12
    assert fdm_steps(0.03, 100.0) == 3
    veh = JsbsimVehicle(InitialState(0, 0, 300, 0, 25), LIM, JsbsimSettings(), 0.03)
    assert veh.fdm_dt_s == pytest.approx(0.01)


@pytest.mark.parametrize("ground", [True, False], ids=["ground-referenced", "air-referenced"])
def test_steady_wind_ground_speed_or_airspeed_held(ground):
    """A 5 m/s tailwind on an eastbound course: ground referenced (the default) the hold
    flies ground speed 25 at airspeed 20; air referenced (ArduPlane's way) airspeed 25 at
    ground speed 30.  Either way the course is held."""
    wind = Wind(north_mps=0.0, east_mps=5.0)
    lim = VehicleLimits(15.0, 35.0, 0.5, 1.5, 3.0)
    air = AirframeLimits(min_airspeed_mps=18.0)
    settings = JsbsimSettings(wind=wind, ground_referenced=ground, limits=air)
    veh = JsbsimVehicle(InitialState(0.0, 0.0, 300.0, math.pi / 2, 25.0), lim, settings, DT)
    for _ in range(round(40.0 / DT)):
        veh.send(HoldCommand(25.0, 0.0, 300.0))
        veh.advance()
    s = veh.latest_state()
    airspeed = veh._raw[0] * 0.3048
    if ground:
        assert s.speed_mps == pytest.approx(25.0, abs=0.3)
        assert airspeed == pytest.approx(20.0, abs=0.5)
    else:
        assert airspeed == pytest.approx(25.0, abs=0.3)
        assert s.speed_mps == pytest.approx(30.0, abs=0.5)
    assert abs(wrap_pi(s.heading_rad - math.pi / 2)) < 0.02


@pytest.mark.parametrize("seed", [0, 1])
def test_light_turbulence_keeps_the_stall_margin(seed):
    """Light Dryden turbulence at 1000 m (gusts 1.2-2.2 m/s σ; up- and downdraughts of
    3-5 m/s for tens of seconds, more than the Cub climbs or sinks at its limits): the
    bounded climb integrator, the speed priority and the underspeed pitch cap trade
    height for speed, so the airspeed stays above the stall (measured ≥ 19.6 / 18.7 m/s for
    seeds 0 / 1; before them, the climb integrator winding up in a downdraught and the
    height held first, 17.5 / 16.9 m/s: the stall is 17) and the ground speed within
    ± 2.5 m/s σ (before: ± 3.5 / 2.6)."""
    lim = VehicleLimits(20.0, 35.0, 0.2, 1.5, 3.0)
    w = Wind(turbulence=Turbulence.LIGHT, seed=seed)
    veh = JsbsimVehicle(InitialState(0, 0, 1000, 0.0, 25), lim, JsbsimSettings(wind=w), DT)
    air, gs = [], []
    while veh.t_s < 200.0:
        veh.send(HoldCommand(25.0, 0.0, 1000.0))
        veh.advance()
        if veh.t_s > 20.0:
            air.append(veh.airframe_sample()[3])
            gs.append(veh.latest_state().speed_mps)
    assert min(air) > 18.0
    assert np.std(gs) < 2.8


def test_turbulence_is_reproducible_from_its_seed():
    def run(seed):
        w = Wind(turbulence=Turbulence.MODERATE, seed=seed)
        veh = JsbsimVehicle(InitialState(0, 0, 300, 0, 25), LIM, JsbsimSettings(wind=w), DT)
        for _ in range(100):
            veh.send(HoldCommand(25.0, 0.0, 300.0))
            veh.advance()
        return veh.latest_state()

    # seeds 0 and 1 too (JSBSim's generator takes 0 as 1: a leader and its follower, seeds
    # n and n + 1, flew the same gusts)
    a, b, c = run(0), run(0), run(1)
    assert a == b
    assert (a.north_m, a.east_m, a.alt_m) != (c.north_m, c.east_m, c.alt_m)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"settings": JsbsimSettings(), "v0": 18.0}, "initial.speed_mps"),  # below the hold floor
        (
            {"settings": JsbsimSettings(limits=AirframeLimits(min_airspeed_mps=12.0)), "v0": 14.0},
            "initial.speed_mps",
        ),
        ({"settings": JsbsimSettings(), "alt0": 10.0}, "initial.alt_m"),
    ],
)
def test_bad_initial_flight_is_refused_before_any_time(kwargs, field):
    with pytest.raises(InvalidValueError) as err:
        _fly([(0.0, HoldCommand(25.0, 0.0, 300.0))], 0.05, **kwargs)
    assert err.value.field == field


def test_untrimmable_speed_raises_trim_error():
    """Below the stall the trim fails: the error names the initial speed."""
    lim = AirframeLimits(min_airspeed_mps=10.0)
    with pytest.raises(TrimError) as err:
        JsbsimVehicle(
            InitialState(0, 0, 300, 0, 12.0),
            VehicleLimits(10.0, 35.0),
            JsbsimSettings(limits=lim),
            DT,
        )
    assert err.value.field == "initial.speed_mps"


def test_unknown_aircraft_and_bad_settings_name_the_field():
    with pytest.raises(InvalidValueError) as err:
        JsbsimSettings(aircraft="Spitfire")
    assert err.value.field == "aircraft" and "J3Cub" in err.value.allowed
    with pytest.raises(InvalidValueError) as err:
        JsbsimSettings(min_fdm_rate_hz=50.0)
    assert err.value.field == "min_fdm_rate_hz"
    with pytest.raises(InvalidValueError) as err:
        JsbsimSettings(inner_loops="c++")
    assert err.value.field == "inner_loops"
    with pytest.raises(InvalidValueError):
        AirframeLimits(bank_limit_rad=math.radians(80.0))
    with pytest.raises(InvalidValueError):
        Wind(north_mps=40.0)
