"""``uavform sitl --model jsbsim[:AIRCRAFT]``: the SITL plane flying a JSBSim aircraft
(sim/sitl/jsbsim_plant.py, sim/jsbsim/bank_hold.py) — the bank hold, the air starts, the
CLI's refusals, and a MAVLink client flying it through the ArduPlane adapter.  Every figure
is on vehicle time (the SITL's stepped clock), never wall time."""

from __future__ import annotations

import argparse
import math
import socket
import subprocess
import sys

import pytest

from bridges.mavlink import (
    AdapterConfig,
    ArduPlaneAutopilot,
    GeoPoint,
    LinkConfig,
    PlaneTurnHold,
    SpeedSource,
    TelemetryConfig,
    TimeBase,
)
from sim.sitl import Firmware, InitialState, PlaneMode, SitlConfig, SitlServer, cli
from sim.sitl.firmware import (
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    Command,
    PlaneEmulator,
)
from sim.sitl.jsbsim_plant import AIR_START_MIN_ALT_M, JsbsimAirframe, isa_eas2tas
from sim.sitl.plant import GRAVITY_MPS2, PlaneDemand
from uavform.autopilot import AutopilotMode
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand, VehicleLimits

pytestmark = pytest.mark.jsbsim

HOME = GeoPoint(-35.363262, 149.165237, 584.0)
LIMITS = VehicleLimits(20.0, 35.0, 0.2, 1.5, 3.0)
INIT = InitialState(0.0, 0.0, 1000.0, math.pi, 25.0)


def _cfg(**kw) -> SitlConfig:
    base = dict(
        model="jsbsim", firmware=Firmware.ARDUPLANE, home=HOME, port=0, limits=LIMITS,
        initial=INIT, start_airborne_guided=True,
    )  # fmt: skip
    return SitlConfig(**{**base, **kw})


# ------------------------------------------------------------------------------------------
# the airframe and the emulator, in process


def test_bank_demand_flies_a_coordinated_turn_at_the_speed_and_altitude_asked():
    """Bank 15° → ω = g tan φ / V_tas; the EAS demand is held as TAS = EAS · EAS2TAS; the
    altitude held; the state is the FDM's (heading = course, speed over the ground)."""
    air = JsbsimAirframe("J3Cub", LIMITS, 0.02, HOME)
    s = air.initial(0.0, 0.0, 1000.0, 0.0, 25.0)
    assert air.vehicle_state(s, 0.0).speed_mps == 25.0  # the initial speed is TAS
    eas = 25.0 / isa_eas2tas(HOME.alt_amsl_m + 1000.0)
    bank = math.radians(15.0)
    for _ in range(round(20.0 / 0.02)):  # 20 s
        s = air.step(s, PlaneDemand(bank, eas, 1000.0))
    assert air.starts == 1
    v = air.ground_speed_mps(s)
    assert v == pytest.approx(25.0, abs=0.1)
    assert s.eas_mps == pytest.approx(eas, abs=0.1)
    assert air.eas2tas == pytest.approx(v / s.eas_mps, abs=0.01)
    assert s.roll_rad == pytest.approx(bank, abs=math.radians(0.5))
    assert s.turn_rate_rad_s == pytest.approx(GRAVITY_MPS2 * math.tan(bank) / v, rel=0.03)
    assert abs(s.alt_m - 1000.0) < 1.0 and abs(s.climb_rate_mps) < 0.2
    # a bank beyond the aircraft's limit (30°) is flown at the limit
    for _ in range(round(10.0 / 0.02)):
        s = air.step(s, PlaneDemand(math.radians(-60.0), eas, 1000.0))
    assert s.roll_rad == pytest.approx(math.radians(-30.0), abs=math.radians(1.5))
    assert s.turn_rate_rad_s < 0.0


def test_a_state_it_did_not_return_restarts_the_fdm_there():
    air = JsbsimAirframe("J3Cub", LIMITS, 0.02, HOME)
    s = air.step(air.initial(10.0, 20.0, 500.0, 1.0, 24.0), PlaneDemand(0.0, 22.0, 500.0))
    s = air.step(s, PlaneDemand(0.0, 22.0, 500.0))
    assert air.starts == 1
    s2 = air.step(air.initial(-300.0, 40.0, 700.0, -2.0, 30.0), PlaneDemand(0.0, 28.0, 700.0))
    assert air.starts == 2
    assert math.hypot(s2.north_m + 300.0, s2.east_m - 40.0) < 0.7  # one 0.02 s step at 30 m/s
    assert s2.heading_rad == pytest.approx(-2.0, abs=1e-3)
    assert s2.alt_m == pytest.approx(700.0, abs=0.05)
    assert air.ground_speed_mps(s2) == pytest.approx(30.0, abs=0.05)


def test_ground_start_takes_off_by_air_starting_at_the_end_of_the_roll():
    """TAKEOFF from the ground: the emulation's kinematic roll to the lowest airspeed, then
    the JSBSim aircraft air-started there (≥ 5 m) climbs to TKOFF_ALT and loiters."""
    emu = PlaneEmulator(_cfg(start_airborne_guided=False, initial=None, prearm_s=0.0))
    emu.handle_command(Command(400, 0, 1.0, 0.0, 0.0, 0.0, 0, 0, 0.0))  # arm
    assert emu.armed and emu.set_mode(PlaneMode.TAKEOFF)
    t = 0.0
    while not emu.flying and t < 20.0:
        emu.step(0.02)
        t += 0.02
    assert emu.flying and emu.airframe.starts == 0
    emu.step(0.02)
    assert emu.airframe.starts == 1
    assert emu.vehicle_state().alt_m == pytest.approx(AIR_START_MIN_ALT_M, abs=0.2)
    for _ in range(round(60.0 / 0.02)):
        emu.step(0.02)
    st = emu.vehicle_state()
    assert st.alt_m == pytest.approx(emu.plant.takeoff_alt_m, abs=3.0)
    assert emu.airframe.starts == 1 and not emu.airframe.crashed
    assert st.speed_mps > LIMITS.min_speed_mps


def test_guided_targets_over_the_command_handler():
    """GUIDED_CHANGE_HEADING/SPEED/ALTITUDE as a GCS sends them: the plane turns towards
    the heading at ≤ the lateral-acceleration limit, reaches the airspeed and the altitude."""
    emu = PlaneEmulator(_cfg())
    assert emu.mode == PlaneMode.GUIDED and emu.flying
    # left turn to 090° (from 180°), EAS 27, +10 m
    for c in (
        Command(MAV_CMD_GUIDED_CHANGE_HEADING, 0, 1.0, 90.0, 2.0, 0.0, 0, 0, 0.0),
        Command(MAV_CMD_GUIDED_CHANGE_SPEED, 0, 0.0, 27.0, 0.0, 0.0, 0, 0, 0.0),
        Command(MAV_CMD_GUIDED_CHANGE_ALTITUDE, 3, 0.0, 0.0, 0.0, 0.0, 0, 0, 1010.0),
    ):
        assert emu.handle_command(c) == 0
    rates = []
    for _ in range(round(40.0 / 0.02)):
        emu.step(0.02)
        rates.append(emu.vehicle_state().turn_rate_rad_s)
    st = emu.vehicle_state()
    assert min(rates) < -0.05 and max(rates) < 0.01  # turned left only
    # p3 = 2 m/s²: |ω| ≤ a / V, bank ≤ atan(a/g)
    assert min(rates) > -2.0 / 25.0 * 1.15
    assert math.degrees(st.heading_rad) == pytest.approx(90.0, abs=2.0)
    assert emu.airspeed_mps() == pytest.approx(27.0, abs=0.3)
    assert st.alt_m == pytest.approx(1010.0, abs=1.0)
    assert emu.throttle_pct() > 0


def test_config_refuses_what_a_jsbsim_plane_cannot_be():
    with pytest.raises(InvalidValueError, match="aircraft"):
        _cfg(aircraft="Concorde")
    with pytest.raises(InvalidValueError, match="firmware"):
        _cfg(firmware=Firmware.ARDUROVER, initial=None, start_airborne_guided=False)
    with pytest.raises(InvalidValueError, match=r"initial\.speed_mps.*hold speed"):
        _cfg(limits=VehicleLimits(15.0, 35.0, 0.2), initial=InitialState(0, 0, 1000, 0, 18.0))
    with pytest.raises(InvalidValueError, match=r"initial\.alt_m"):
        _cfg(initial=InitialState(0, 0, 10.0, 0, 25.0))
    # without --limits: the aircraft's envelope, LIM_ROLL = its bank limit
    c = _cfg(limits=None)
    assert (c.effective_limits.min_speed_mps, c.effective_limits.max_speed_mps) == (20.0, 35.0)
    assert c.effective_plant.roll_limit_rad == pytest.approx(math.radians(30.0))


# ------------------------------------------------------------------------------------------
# the CLI


def _run(argv: list[str], capsys) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    rc = cli.run(parser.parse_args(argv))
    return rc, capsys.readouterr().err


BASE = ["--home=-35.363262,149.165237,584", "--port", "14550", "--airborne"]


@pytest.mark.parametrize(
    ("argv", "field", "words"),
    [
        (["--model", "jsbsim:Concorde"], "--model", ("J3Cub",)),
        (["--model", "holding:J3Cub"], "--model", ("jsbsim[:AIRCRAFT]",)),
        (["--model", "jsbsim", "--firmware", "ardurover"], "--firmware", ("arduplane",)),
        (["--model", "jsbsim", "--firmware", "arducopter"], "--firmware", ("arduplane",)),
        (["--model", "jsbsim", "--ideal"], "--ideal", ("jsbsim",)),
        (["--model", "jsbsim", "--roll-limit-deg", "40"], "--roll-limit-deg", ("jsbsim",)),
        (["--model", "jsbsim", "--time-constants", "1,1,1,1"], "--time-constants", ("jsbsim",)),
        # below the hold floor (20 m/s), though within --limits
        (["--model", "jsbsim", "--initial", "0,0,1000,0,18", "--limits", "15,35,0.3"],
         "--initial", ("hold speed",)),
        # within the hold range but beyond the Cub's power: the trim fails
        (["--model", "jsbsim:J3Cub", "--initial", "0,0,1000,0,50", "--limits", "20,60,0.3"],
         "--initial", ("trimmed",)),
        (["--model", "jsbsim", "--initial", "0,0,10,0,25"], "--initial", ("above home",)),
    ],
)  # fmt: skip
def test_bad_jsbsim_options_exit_2_with_one_line(argv, field, words, capsys):
    rc, err = _run([*BASE, *argv], capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"uavform sitl: {field}:") and "allowed" in lines[0], lines
    assert all(w in lines[0] for w in words), lines


def test_untrimmable_start_exits_before_listening():
    """With --control-stdin the child prints 'ready' once its arguments are good, and binds
    its port on 'start': a bad --initial ends it first (its port is taken here, so had it
    tried to listen it would have named --port), one line on stderr."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "sim.sitl", "--model=jsbsim", "--home=47,8,400",
             f"--port={port}", "--airborne", "--control-stdin", "--initial=0,0,500,0,50",
             "--limits=20,60,0.3"],
            input="start\n", capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert proc.returncode == 2
    assert "ready" not in proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--initial" in lines[0], proc.stderr


# ------------------------------------------------------------------------------------------
# over MAVLink


@pytest.mark.mavlink
def test_airborne_jsbsim_plane_answers_hold_commands_over_mavlink():
    """The SITL with --model jsbsim (here its SitlConfig) comes up airborne in GUIDED; the
    ArduPlane adapter (ground speed as state speed, the coordinated-turn hold: gain 1) asks
    for a right turn, then a left one, a faster speed and a climb; the vehicle answers with
    the turn rate's sign and size, the ground speed asked (flown as EAS = V·ρ̂) and the
    altitude.  Stepped clock: vehicle time only."""
    with SitlServer([_cfg(speedup=1.0)]) as srv:
        cli._hold_initial(srv)  # --hold-initial: straight at its initial EAS, not loitering
        veh = srv.vehicles[0]
        ap = ArduPlaneAutopilot(
            AdapterConfig(
                LinkConfig(f"udpout:127.0.0.1:{veh.port}", heartbeat_timeout_s=5.0),
                HOME,
                limits=LIMITS,
                telemetry=TelemetryConfig(
                    speed_source=SpeedSource.GROUNDSPEED, time_base=TimeBase.VEHICLE
                ),
            ),
            PlaneTurnHold(turn_gain=1.0, lead_rad=1.5),
        )
        seq = 0
        cmd = HoldCommand(25.0, 0.0, 1000.0)

        def advance(seconds: float) -> list[tuple[float, float, float, float]]:
            """Step ``seconds``, the command re-sent every 0.1 s as an agent does; the
            states (t, ω, V, alt) the adapter received."""
            nonlocal seq
            out = []
            for i in range(round(seconds / 0.02)):
                if i % 5 == 0:
                    ap.send(cmd)
                seq += 1
                assert srv.step(0.02, seq)
                if i % 5 == 4:
                    t_v = veh.time_boot_ms / 1000.0
                    assert ap.link.wait_until(lambda t=t_v: ap.latest_state().t_s >= t - 0.041, 5.0)
                    s = ap.latest_state()
                    out.append((s.t_s, s.turn_rate_rad_s, s.speed_mps, s.alt_m))
            return out

        try:
            assert veh.mode == PlaneMode.GUIDED and veh.armed and veh.flying
            ap.bring_up(cmd, timeout_s=10.0)
            assert ap.mode is AutopilotMode.HOLD
            straight = advance(5.0)
            assert max(abs(w) for _, w, _, _ in straight) < 0.005
            cmd = HoldCommand(25.0, 0.1, 1000.0)
            right = advance(15.0)
            tail = [w for t, w, _, _ in right if t >= right[0][0] + 8.0]
            # measured 0.1006-0.1017 rad/s
            assert min(tail) > 0.095 and max(tail) < 0.105, (min(tail), max(tail))
            cmd = HoldCommand(28.0, -0.1, 1010.0)
            left = advance(25.0)
            tail = [w for t, w, _, _ in left if t >= left[0][0] + 15.0]
            assert max(tail) < -0.095 and min(tail) > -0.105, (min(tail), max(tail))
            _, _, v, alt = left[-1]
            assert v == pytest.approx(28.0, abs=0.3)
            assert alt == pytest.approx(1010.0, abs=1.0)
            truth = veh.state()
            assert truth.speed_mps == pytest.approx(28.0, abs=0.3)
            # the airspeed flown is the EAS of that ground speed (still air, ≈ 1584 m AMSL)
            rho = ap.airspeed_per_ground_speed
            assert rho == pytest.approx(1.0 / isa_eas2tas(HOME.alt_amsl_m + 1010.0), abs=0.01)
        finally:
            ap.close()
