"""``uavform identify`` over MAVLink (:mod:`uavform.app.identify_mavlink`): the real-time
clock on vehicle time and the supervision (lost HEARTBEAT on vehicle time, GUIDED left, a
rejected command) against a scripted adapter; then our SITL plane identified over real
MAVLink (ideal plant: its configured time constants recovered; realistic plant: what the
ArduPlane-like response is identified as), a stopped test's outputs and processes, and an
external autopilot found flying in GUIDED.

Every figure is on vehicle time (telemetry ``t_s``), never wall time."""

from __future__ import annotations

import csv
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bridges.mavlink.vocabulary import PlaneMode
from sim.sitl.config import PlantParams
from tests.fixtures.fake_autopilot import FakeAdapter
from uavform.app import config
from uavform.app.cli import main
from uavform.app.identify import PlanSettings, identify_vehicle
from uavform.app.identify_mavlink import MavlinkSession, MavlinkVehicle, VehicleTimeClock
from uavform.app.mavlink_clocks import LinkedVehicle
from uavform.app.mavlink_run import DEFAULT_HOME, MavlinkRunOptions
from uavform.app.outputs import RUN_MARKER
from uavform.app.sitl_process import SitlProcess, free_udp_port
from uavform.errors import LinkError
from uavform.frequency_response import speed_model_response
from uavform.profile import SpeedModel, from_toml, to_toml
from uavform.scenario import MavlinkSpec
from uavform.types import HoldCommand

REPO = Path(__file__).resolve().parents[2]
CH4 = "thesis/ch4_c2_turns"
DT = 0.1  # the control period of the SITL runs (0.05 s, the MAVLink minimum, doubles them)
# the SITL's configured response (sitl_argv passes them as --time-constants / --limits)
TAU_V, TAU_W, TAU_HA, TAU_HB, CLIMB, SINK = 1.3, 0.7, 1.2, 5.0, 2.0, 3.5
SETS = [
    f"scenario.control_period_s={DT}",
    f"vehicles.wing.autopilot.tau_speed_s={TAU_V}",
    f"vehicles.wing.autopilot.tau_turn_s={TAU_W}",
    f"vehicles.wing.autopilot.tau_alt_a_s={TAU_HA}",
    f"vehicles.wing.autopilot.tau_alt_b_s={TAU_HB}",
    f"vehicles.wing.limits.max_climb_rate_mps={CLIMB}",
    f"vehicles.wing.limits.max_sink_rate_mps={SINK}",
]
CLI_SETS = [x for s in SETS for x in ("--set", s)]
TRIM = HoldCommand(20.0, 0.0, 900.0)
FAKE_DEAD_TIME_S = 0.2  # the scripted vehicle's (speed and turn channels)


def wing():
    return config.load(config.resolve(CH4), SETS).vehicle("wing")


def fake(**fault) -> FakeAdapter:
    return FakeAdapter(wing(), FAKE_DEAD_TIME_S, **fault)


def fake_run(ad: FakeAdapter, settings: PlanSettings | None = None):
    vehicle = MavlinkVehicle(LinkedVehicle(wing(), ad), stepped=False)
    clock = VehicleTimeClock(vehicle, 0.05, timeout_s=1.0)
    clock.start()
    settings = settings or PlanSettings(hold_s=10.0, saturated_turn_s=0.0)
    rows: list = []
    try:
        res = identify_vehicle(
            vehicle, 0.05, TRIM, wing().limits, settings, clock,
            name="wing", source="fake", created_utc="2025-06-01T12:00:00Z", rows=rows,
        )  # fmt: skip
    except LinkError as e:
        return vehicle, clock, rows, e
    return vehicle, clock, rows, res


def test_vehicle_time_clock_one_command_per_instant_late_instants_skipped():
    """Control instants every 0.05 s of vehicle time, telemetry every 0.04 s: each tick
    waits for the first state at or past its instant and the one command of that instant
    goes out; a loop that falls 0.4 s behind skips the instants it missed (counted) instead
    of bunching them.  The first-order model (τv 1.3 s, τω 0.7 s, dead time 0.2 s, k_ω 1)
    is recovered from these irregular samples."""
    ad = fake(stall=(30.0, 10))
    _, clock, _, res = fake_run(ad)
    t = res.samples.t_s
    assert np.allclose(np.round(t / 0.04) * 0.04, t)  # the telemetry's instants
    gaps = np.round(np.diff(t), 6)
    assert set(gaps) == {0.04, 0.08, 0.4}  # 0.04 / 0.08 around each 0.05 instant; the stall
    assert clock.missed == 7  # 0.4 s late: 7 whole instants skipped, not sent
    assert len(ad.sent) == clock.ticks + 1  # one per tick, then the trim again
    assert ad.sent[-1] == TRIM
    assert res.plan.duration_s <= t[-1] + 0.08
    p = res.profile
    assert p.speed.tau_s == pytest.approx(TAU_V, rel=0.05)
    assert p.turn_rate.tau_s == pytest.approx(TAU_W, rel=0.05)
    assert p.speed.dead_time_s == pytest.approx(FAKE_DEAD_TIME_S, abs=0.04)
    assert p.turn_rate.dead_time_s == pytest.approx(FAKE_DEAD_TIME_S, abs=0.04)
    assert p.turn_rate.gain == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"heartbeat_until_s": 20.0},
         "vehicle wing: no HEARTBEAT for 3.1 s of vehicle time (timeout 3 s)"),
        ({"guided_until_s": 20.0}, "vehicle wing left GUIDED (now LOITER)"),
        ({"reject_at_s": 20.0},
         "MAV_CMD_GUIDED_CHANGE_SPEED rejected by the ArduPlane vehicle: DENIED (2)"),
    ],
)  # fmt: skip
def test_supervision_stops_the_test_and_restores_trim(fault, message):
    """A lost HEARTBEAT (on vehicle time), leaving GUIDED, a rejected command: the test
    stops at once with one line, the trim command sent again; the samples so far kept."""
    ad = fake(**fault)
    vehicle, _, rows, err = fake_run(ad)
    assert isinstance(err, LinkError)
    text = str(err)
    assert text.startswith(f"step test stopped: {message}")
    assert text.endswith("; the trim command was sent again") and "\n" not in text
    assert ad.sent[-1] == TRIM and any(c.speed_mps > 20.0 for c in ad.sent)
    # stopped at once (vehicle time): GUIDED / the rejection at 20 s, the HEARTBEAT of
    # 19 s lapsing 3 s later (seen at the 22.05 s instant, telemetry of 22.08 s); no
    # period flown after the stop
    assert 20.0 <= ad.sim.t_s < (22.1 if "heartbeat_until_s" in fault else 20.1)
    assert ad.sim.t_s - 0.081 < rows[-1][0] <= ad.sim.t_s  # the last instant's sample
    assert vehicle.left_hold == ("guided_until_s" in fault)


@pytest.mark.parametrize(
    ("aborted", "engaged", "left", "expected"),
    [(True, True, False, ["rtl"]), (True, True, True, []), (True, False, False, []),
     (False, True, False, [])],
)  # fmt: skip
def test_an_external_vehicle_is_left_in_its_safe_mode_only_after_a_test_it_flew(
    aborted, engaged, left, expected
):
    """Safe mode after a stopped test — not when it left GUIDED by itself (someone else
    has it), nor when the test never commanded it, nor after a test that finished."""
    ad = fake()
    ext = MavlinkSpec("udpin:0.0.0.0:14550", "arduplane")
    opts = MavlinkRunOptions(clock="realtime", safe_mode="rtl")
    s = MavlinkSession(wing(), 0.1, opts, ext)
    s.lv = LinkedVehicle(wing(), ad)
    s.vehicle = SimpleNamespace(left_hold=left)
    s.engaged = engaged
    s.close(aborted)
    assert ad.safe_modes == expected


# ------------------------------------------------------------------------------------------
# the command line: bad input


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--via", "mavlink", "--trim", "current"], "--trim"),
        (["--via", "mavlink", "--safe-mode", "rtl"], "--safe-mode"),
        (["--via", "mavlink", "--speedup", "0"], "--speedup"),
        (["--via", "mavlink", "--clock", "realtime", "--speedup", "100"], "--speedup"),
        (["--via", "mavlink", "--home", "1,2"], "--home"),
        (["--via", "mavlink", "--set", "vehicles.wing.initial.speed_mps=35.0"],
         "vehicles.wing.initial.speed_mps"),
        (["--mavlink", "udpin:0.0.0.0:14550", "--clock", "stepped"], "--clock"),
        (["--mavlink", "udpin:0.0.0.0:14550", "--ideal"], "--ideal"),
        (["--mavlink", "udpin:0.0.0.0:14550", "--firmware", "ardurover"], "--firmware"),
        (["--mavlink", "udpin:0.0.0.0:14550", "--sysid", "x"], "--sysid"),
        (["--mavlink", "nonsense"], "--mavlink"),
        (["--via", "lockstep", "--mavlink", "udpin:0.0.0.0:14550"], "--mavlink"),
        (["--clock", "stepped"], "--clock"),
        (["--realistic"], "--realistic"),
    ],
)  # fmt: skip
def test_cli_bad_mavlink_input_exits_2_with_one_line(tmp_path, capsys, args, field):
    out = tmp_path / "id"
    assert main(["identify", CH4, "--vehicle", "wing", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"uavform: error: {field}: "), err
    assert not out.exists() and list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------
# our SITL over real MAVLink


def sitl_children(parent: int) -> list[int]:
    """pids of the live ``sim.sitl`` processes below ``parent`` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat[1]) == parent and b"sim.sitl" in cmd and stat[0] != "Z":
            out.append(int(d.name))
    return out


def gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def identify_sitl(tmp_path, capsys, *extra: str):
    out = tmp_path / "id"
    args = ["identify", CH4, "--vehicle", "wing", "--via", "mavlink", "--speedup", "50",
            "--hold-s", "10", "--out", str(out), *CLI_SETS, *extra]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    captured = capsys.readouterr()
    assert sitl_children(os.getpid()) == []  # the SITL was stopped
    with open(out / "steps.csv", encoding="utf-8") as fh:
        t = np.array([float(r["t_s"]) for r in csv.DictReader(fh)])
    return from_toml((out / "profile.toml").read_text()), t, captured


@pytest.mark.mavlink
@pytest.mark.slow
def test_ideal_sitl_plane_is_identified_as_configured(tmp_path, capsys):
    """The ideal SITL plane (the holding model (4.3) behind ArduPlane's GUIDED heading
    controller: the bank demand atan(V·ω_c/g) of the adapter's turn hold, ω̇ = (g tan φ/V −
    ω)/τω; no dead time) on the stepped clock: τv, τω within 2 %, τha, τhb within 5 %, dead
    times below one telemetry period (0.04 s), gains within 0.5 %, the climb/sink limits
    within 3 %; no speed rate limit, no bank limit (LIM_ROLL 70°).  Measured: τv 1.301 s,
    τω 0.693 s, dead times 0.000 / 0.001 s, k 1.000 / 1.000, τha 1.226 s, τhb 5.143 s, climb
    2.00, sink 3.56 m/s.  Samples every 0.08 / 0.12 s of vehicle time (25 Hz telemetry,
    0.1 s control period)."""
    p, t, captured = identify_sitl(tmp_path, capsys, "--ideal")
    assert p.source == "sitl:holding-ideal" and "stepped clock" in captured.err
    assert p.speed.tau_s == pytest.approx(TAU_V, rel=0.02)
    assert p.turn_rate.tau_s == pytest.approx(TAU_W, rel=0.02)
    assert p.altitude.tau_a_s == pytest.approx(TAU_HA, rel=0.05)
    assert p.altitude.tau_b_s == pytest.approx(TAU_HB, rel=0.05)
    for d in (p.speed.dead_time_s, p.turn_rate.dead_time_s, p.altitude.dead_time_s):
        assert 0.0 <= d < 0.04
    assert p.speed.gain == pytest.approx(1.0, abs=0.005)
    assert p.turn_rate.gain == pytest.approx(1.0, abs=0.005)
    assert p.altitude.max_climb_rate_mps == pytest.approx(CLIMB, rel=0.03)
    assert p.altitude.max_sink_rate_mps == pytest.approx(SINK, rel=0.03)
    assert p.speed.rate_up_mps2 is None and p.speed.rate_down_mps2 is None
    assert p.turn_rate.bank_limit_rad is None
    # vehicle time: the whole plan, a sample at each 0.1 s instant (telemetry 0.04 s grid)
    assert t[0] == 0.0 and t[-1] >= 251.0
    assert set(np.round(np.diff(t), 6)) <= {0.08, 0.12}


@pytest.mark.mavlink
@pytest.mark.slow
def test_realistic_sitl_plane_is_identified(tmp_path, capsys):
    """The ArduPlane-like SITL (sim/sitl/config.py PlantParams: roll dead time 0.23 s and a
    0.8 Hz, ζ 0.48 roll mode, airframe turn gain 0.75, TECS +1.28/−0.77 m/s² on EAS and its
    energy mode, EAS2TAS 1.07, LIM_ROLL 45°) through the adapters of ``simulate --via
    mavlink`` (turn hold for k = 0.75, ground-speed commands turned into airspeed).
    Measured: the speed channel TECS-like, the plant's numbers (:func:`assert_tecs_recovered`;
    its first-order fit τ 3.7 s, RMS 0.54 m/s, as poor as on the firmware); turn τ 0.11 s,
    dead time 0.37 s, gain 1.01 (the airframe's 0.75 × 1.01 = 0.76 once the adapter's
    compensation is taken out), bank limit 36.7° = atan(0.75·tan 45°); altitude as the
    ideal plane's."""
    p, _, _ = identify_sitl(tmp_path, capsys)
    assert p.source == "sitl:holding-realistic"
    assert_tecs_recovered(p)
    assert p.turn_rate.gain * 0.75 == pytest.approx(0.75, abs=0.02)
    assert 0.23 < p.turn_rate.dead_time_s < 0.5 and p.turn_rate.tau_s < 0.3
    bank = math.degrees(math.atan(0.75 * math.tan(math.radians(45.0))))
    assert math.degrees(p.turn_rate.bank_limit_rad) == pytest.approx(bank, abs=1.0)
    assert p.altitude.tau_a_s == pytest.approx(TAU_HA, rel=0.05)
    assert p.altitude.max_climb_rate_mps == pytest.approx(CLIMB, rel=0.03)
    assert p.turn_rate.rms_error_rad_s < 0.01


def assert_tecs_recovered(p) -> None:
    """The speed channel is identified TECS-like (the profile's mode_* keys) with about
    the plant's own numbers (sim/sitl PlantParams; rates on ground speed, EAS2TAS 1.07):
    rates and ζ within 6 %, ω within 3 %, k within 5 %, τ within 0.05 s; the up rate at the
    trim speed, ∝ 1/V about it as the plant's (TECS's).  Measured with these tests' 10 s
    holds (the return step comes before the slow tail is done): +1.50 / −0.784 m/s² (the
    plant's 1.47 at 20 m/s of ground speed / 0.824), τ 0.204 s, ω 0.758 rad/s, ζ 0.482,
    k 2.19, RMS 0.13 m/s (its first-order fit τ 3.55 s, RMS 0.55); with the default 20 s
    holds (configs/profiles/arduplane_sitl.toml): 1.46 / 0.823, 0.222 s, 0.761, 0.499, 2.21,
    RMS 0.006 m/s."""
    plant, s = PlantParams(), p.speed
    assert s.has_mode and s.dead_time_s == 0.0 and s.gain == 1.0
    # the up rate is TECS's power: fitted at the trim (ground) speed, the plant's at its
    # reference EAS, ∝ 1/V (uavform.tecs), in the same units
    assert s.rate_ref_mps == p.trim_speed_mps
    ref_ground = plant.speed_rate_ref_mps * plant.eas2tas
    up_at_trim = plant.speed_rate_up_mps2 * plant.eas2tas * ref_ground / p.trim_speed_mps
    assert s.rate_up_mps2 == pytest.approx(up_at_trim, rel=0.06)
    assert s.rate_down_mps2 == pytest.approx(plant.speed_rate_down_mps2 * plant.eas2tas, rel=0.06)
    assert s.tau_s == pytest.approx(plant.speed_lag_s, abs=0.05)
    assert s.mode_freq_rad_s == pytest.approx(plant.speed_mode_freq_rad_s, rel=0.03)
    assert s.mode_damping == pytest.approx(plant.speed_mode_damping, rel=0.06)
    assert s.mode_zero_gain == pytest.approx(plant.speed_mode_zero_gain, rel=0.05)
    assert s.rms_error_mps < 0.2


@pytest.mark.mavlink
@pytest.mark.slow
def test_sine_dwells_recover_the_realistic_sitl_planes_speed_channel(tmp_path, capsys):
    """``--sine-dwells`` at 0.1, 0.3, 0.5 Hz, ±0.2 m/s, on the ArduPlane-like SITL over
    MAVLink (stepped clock): the measured speed / speed command is the plant's own speed
    channel (sim/sitl PlantParams: (k s²/ω² + 1)/((τ s + 1)(s²/ω² + 2ζ s/ω + 1)), τ 0.21 s,
    ω 0.76 rad/s, ζ 0.5, k 2.2, through :func:`speed_model_response`) times a pure delay:
    gains within 5 %, the best single delay within 0.05-0.10 s and the phases within 2° of
    it.  The gain is 1 end to end: the adapter sends EAS_c = V_c/1.07 and the plant flies
    ground speed = 1.07·EAS (no wind).  The delay: the command is held over the 0.1 s control
    period (0.05 s on average), and the TECS rate limit (0.77 m/s² on 0.02 s physics steps)
    slews each 0.1 s stair of the held sine (up to 0.06 m/s at 0.5 Hz) over most of a period;
    the ideal plant (no rate limit) shows 0.055 s.  0.2 m/s asks 0.63 m/s² at 0.5 Hz: the
    rate limit does not clip the sine itself.  Measured: gains 0.544 / 2.032 / 1.820 (plant
    0.564 / 2.038 / 1.839: −3.5 % at 0.1 Hz, just above the channel's zero at 0.082 Hz where
    the 5 s settle leaves most of the transient, −0.3 %, −1.0 %), phases 100.1° / −3.5° /
    −33.5° (plant 103.4° / 4.1° / −19.0°), best delay 0.078 s, residuals below 1°.  The steps
    are identified as without dwells (:func:`assert_tecs_recovered`); the profile's
    ``[[speed_response]]`` reads back equal."""
    freqs = (0.1, 0.3, 0.5)
    p, _, captured = identify_sitl(
        tmp_path, capsys, "--sine-dwells", "--dwell-freqs-hz", ",".join(map(str, freqs))
    )
    assert_tecs_recovered(p)
    pts = p.speed_response
    assert [x.freq_hz for x in pts] == list(freqs)
    assert all(x.input_amplitude == pytest.approx(0.2, rel=1e-3) for x in pts)
    assert all(x.coherence > 0.98 for x in pts)
    plant = PlantParams()
    model = SpeedModel(
        tau_s=plant.speed_lag_s, dead_time_s=0.0, gain=1.0, rms_error_mps=0.0,
        rate_up_mps2=plant.speed_rate_up_mps2, rate_down_mps2=plant.speed_rate_down_mps2,
        mode_freq_rad_s=plant.speed_mode_freq_rad_s, mode_damping=plant.speed_mode_damping,
        mode_zero_gain=plant.speed_mode_zero_gain,
    )  # fmt: skip
    g = speed_model_response(model, np.array(freqs))
    w = 2.0 * math.pi * np.array(freqs)
    meas = np.array([x.complex_gain for x in pts])
    assert np.abs(meas) == pytest.approx(np.abs(g), rel=0.05)
    lag = np.angle(meas / g)  # the measured phase less the plant's
    delay = -float(np.sum(w * lag) / np.sum(w * w))
    assert 0.05 <= delay <= 0.10
    assert np.degrees(np.abs(lag + w * delay)).max() < 2.0
    text = (tmp_path / "id" / "profile.toml").read_text()
    assert text.count("[[speed_response]]") == 3 and to_toml(from_toml(text)) == text
    assert "speed frequency response" in captured.out
    assert (tmp_path / "id" / "frequency_response.png").stat().st_size > 20_000


ROVER_TAU_V, ROVER_TAU_W = 0.6, 0.25


@pytest.mark.mavlink
@pytest.mark.slow
def test_sitl_rover_is_identified_over_mavlink(tmp_path, capsys):
    """A ground vehicle over MAVLink: our SITL rover (ArduRover GUIDED emulation, the
    unicycle with the configured time constants) of the rover acceptance config, held at
    rest until the test starts, is step-tested about 2.5 m/s (the middle of 0-5 m/s)
    through the ArduRover adapter: τv, τω within 3 %, no dead time beyond a telemetry
    period, no altitude channel.  Measured: τv 0.599 s, τω 0.250 s, dead times 0.007 / 0.000
    s, gains 1.000."""
    out = tmp_path / "id"
    sets = [f"vehicles.follower.autopilot.tau_speed_s={ROVER_TAU_V}",
            f"vehicles.follower.autopilot.tau_turn_s={ROVER_TAU_W}"]  # fmt: skip
    args = ["identify", "flight/ardurover_c3_turns", "--vehicle", "follower", "--via",
            "mavlink", "--speedup", "50", "--hold-s", "10", "--out", str(out),
            *(x for s in sets for x in ("--set", s))]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    captured = capsys.readouterr()
    assert sitl_children(os.getpid()) == []  # the SITL was stopped
    p = from_toml((out / "profile.toml").read_text())
    assert p.source == "sitl:holding-realistic" and "stepped clock" in captured.err
    assert p.altitude is None and "altitude   none" in captured.out
    assert p.speed.tau_s == pytest.approx(ROVER_TAU_V, rel=0.03)
    assert p.turn_rate.tau_s == pytest.approx(ROVER_TAU_W, rel=0.03)
    for d in (p.speed.dead_time_s, p.turn_rate.dead_time_s):
        assert 0.0 <= d < 0.04
    assert p.speed.gain == pytest.approx(1.0, abs=0.01)
    assert p.turn_rate.gain == pytest.approx(1.0, abs=0.01)
    assert (p.trim_speed_mps, p.min_speed_mps, p.max_speed_mps) == (2.5, 0.0, 5.0)


class InterruptAt:
    """The test's clock, Ctrl-C once the vehicle has flown ``t_s`` of the plan."""

    def __init__(self, inner, vehicle, t_s: float) -> None:
        self.inner, self.vehicle, self.t_s = inner, vehicle, t_s
        self.t0 = vehicle.latest_state().t_s

    def tick(self) -> None:
        self.inner.tick()
        if self.vehicle.latest_state().t_s - self.t0 >= self.t_s:
            raise KeyboardInterrupt


@pytest.mark.mavlink
@pytest.mark.slow
def test_an_interrupted_test_flies_the_trim_command_again():
    """Ctrl-C in the middle of the 0.15 rad/s right turn at 20 m/s: the SITL goes back to
    straight and level at the trim speed (measured on it, 10 s of vehicle time later; the
    trim's heading target is the heading when it was sent, held by at most the 0.05 m/s²
    floor of the lateral-acceleration limit: |ω| <= 0.05/V = 0.0025 rad/s)."""
    spec = wing()
    opts = MavlinkRunOptions(speedup=50.0, realistic=False, clock="stepped")
    with MavlinkSession(spec, DT, opts) as s:
        s.open()
        clock = s.engage(TRIM)
        assert s.vehicle is not None
        with pytest.raises(KeyboardInterrupt):
            identify_vehicle(
                s.vehicle, DT, TRIM, spec.limits, PlanSettings(hold_s=10.0),
                InterruptAt(clock, s.vehicle, 55.0), name="wing", source=s.source,
                created_utc="2025-06-01T12:00:00Z",
            )  # fmt: skip
        assert s.vehicle.sent == TRIM
        turning = s.vehicle.latest_state()
        assert turning.turn_rate_rad_s == pytest.approx(0.15, abs=0.01)
        for _ in range(round(10.0 / DT)):
            clock.tick()
        st = s.vehicle.latest_state()
        assert st.t_s - turning.t_s == pytest.approx(10.0, abs=0.05)
        assert abs(st.turn_rate_rad_s) < 0.003
        assert st.speed_mps == pytest.approx(20.0, abs=0.01)
        assert st.alt_m == pytest.approx(900.0, abs=0.5)
    assert s.process is not None and s.process.proc.poll() is not None


def identify_cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "identify", CH4, "--vehicle", "wing",
         *CLI_SETS, "--hold-s", "10", *args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def read_until(stream, text: str) -> list[str]:
    lines = []
    for line in stream:
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"{text!r} never came; got:\n{''.join(lines)}")


@pytest.mark.mavlink
@pytest.mark.slow
@pytest.mark.parametrize(("how", "code", "why"), [
    ("kill-sitl", 1, "step test stopped: vehicle wing: SITL process exited with code -9"),
    ("sigterm", 143, "terminated"),
])  # fmt: skip
def test_a_stopped_test_writes_what_was_recorded_and_leaves_no_process(tmp_path, how, code, why):
    """The SITL killed (SIGKILL) or the command terminated (SIGTERM) once the plan reached
    its first turn (50 s of vehicle time): exit 1 with one line naming the vehicle and where
    the samples are / 143; no process left; the output directory holds steps.csv (the
    samples up to the stop, vehicle time) and stopped.txt (why), no profile."""
    out = tmp_path / "id"
    p = identify_cli("--via", "mavlink", "--ideal", "--speedup", "20", "--out", str(out))
    try:
        read_until(p.stderr, "[6/22] t = 50.0 s: turn right")
        sitls = sitl_children(p.pid)
        assert len(sitls) == 1
        if how == "kill-sitl":
            os.kill(sitls[0], signal.SIGKILL)
        else:
            p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == code, err
    assert gone(sitls[0]) and sitl_children(p.pid) == []
    last = err.strip().splitlines()[-1]
    if code == 1:
        assert last.startswith(f"uavform: error: {why}"), err
        assert "the trim command was sent again" in last or "trim not restored" in last
        assert last.endswith(f"are in {out / 'steps.csv'}; no profile")
    else:
        assert last == "uavform: terminated" and f"{why}: the " in err
    assert sorted(x.name for x in out.iterdir()) == sorted([RUN_MARKER, "steps.csv",
                                                           "stopped.txt"])  # fmt: skip
    assert (out / "stopped.txt").read_text().startswith(why.split(":")[0])
    with open(out / "steps.csv", encoding="utf-8") as fh:
        t = [float(r["t_s"]) for r in csv.DictReader(fh)]
    assert t[0] == 0.0 and 50.0 - DT - 0.04 <= t[-1] < 251.0  # to the 50 s instant or so


# ------------------------------------------------------------------------------------------
# an external autopilot already flying in GUIDED (our SITL started by itself, loitering)


#: the external vehicle's speed-up (its 251 s of flight in ≈ 32 s)
EXT_SPEEDUP = 8.0


def external_sitl(port: int, speedup: float) -> SitlProcess:
    home = ",".join(repr(x) for x in DEFAULT_HOME)
    p = SitlProcess("ext", [
        sys.executable, "-m", "sim.sitl", "--model=holding", "--firmware=arduplane",
        f"--home={home}", f"--port={port}", f"--speedup={speedup!r}", "--airborne",
        "--prearm-s=0", "--quiet", "--initial=0,0,150,0,20", "--limits=12,35,0.5,2,3.5",
        f"--time-constants={TAU_V},{TAU_W},{TAU_HA},{TAU_HB}", "--control-stdin",
    ])  # fmt: skip
    p.read_line("uavform sitl: ready", time.monotonic() + 30.0)
    p.say("start")  # flying from now on; it stops when we close its stdin
    p.read_line("uavform sitl: 1 arduplane", time.monotonic() + 30.0)
    return p


def guided_mode_of(port: int) -> int | None:
    from bridges.mavlink import AdapterConfig, GeoPoint, LinkConfig, connect_autopilot

    ad = connect_autopilot(
        "arduplane", AdapterConfig(LinkConfig(f"udpout:127.0.0.1:{port}"), GeoPoint(*DEFAULT_HOME))
    )
    try:
        ad.connect(10.0, request_rates=False)
        return ad.status.custom_mode
    finally:
        ad.close()


@pytest.fixture
def external():
    """(URL, port) of an ArduPlane-like vehicle (realistic plant) loitering in GUIDED at
    150 m: our SITL started by itself, not by the command."""
    port = free_udp_port()
    sitl = external_sitl(port, EXT_SPEEDUP)
    try:
        yield f"udpout:127.0.0.1:{port}", port
    finally:
        sitl.stop()


#: its GUIDED loiter: AIRSPEED_CRUISE (PlantParams: plane.parm's 22 m/s) × EAS2TAS, at 150 m
EXT_TRIM_MPS = round(PlantParams().cruise_airspeed_mps * PlantParams().eas2tas, 1)


@pytest.mark.mavlink
@pytest.mark.slow
def test_external_autopilot_interrupted_is_left_in_loiter(tmp_path, external):
    """An external vehicle found in GUIDED: the test flies about its current speed and
    altitude, in real time on the vehicle's clock; Ctrl-C during the second segment sends
    the trim command again and leaves the vehicle in LOITER (the default --safe-mode); what
    was recorded (vehicle time) is in steps.csv."""
    url, port = external
    out = tmp_path / "ext"
    p = identify_cli("--mavlink", url, "--speedup", str(EXT_SPEEDUP), "--out", str(out))
    try:
        lines = read_until(p.stderr, "[3/22] t = 20.0 s")
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    # the trim is what the vehicle flew when the test began, to 0.1 m/s and 1 m: its GUIDED
    # loiter's speed, 23.5 m/s (the TECS mode's slow tail after the climb-out may leave it
    # off by tenths; the exact string "trim 25.1 m/s" of the old 23.5 m/s cruise failed a
    # clean CI run); not the config's 20 m/s at 900 m
    trims = [re.search(r"realtime clock.*; trim ([\d.]+) m/s at ([\d.-]+) m;", x) for x in lines]
    (speed, alt), = [tuple(map(float, m.groups())) for m in trims if m]  # fmt: skip
    assert abs(speed - EXT_TRIM_MPS) <= 0.8 and abs(alt - 150.0) <= 2.0, (speed, alt)
    assert "wing: left in loiter mode" in err and "interrupted: the " in err
    assert (out / "stopped.txt").read_text() == "interrupted\n"
    with open(out / "steps.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    # up to the 20 s instant (the Ctrl-C may come before that instant's row is kept)
    assert float(rows[-1]["t_s"]) >= 20.0 - 0.1 - 0.04
    assert {r["segment"] for r in rows} == {"trim", "speed up"}
    assert guided_mode_of(port) == PlaneMode.LOITER


@pytest.mark.mavlink
@pytest.mark.slow
@pytest.mark.realtime
def test_external_autopilot_identified_about_its_current_flight(tmp_path, external):
    """The whole test on the external vehicle in real time (speed-up 8: 251 s of flight in
    ≈ 32 s) identifies it as the stepped test identifies the spawned plane
    (test_realistic_sitl_plane_is_identified), a little looser (a loaded machine delays
    telemetry and the loop skips instants: -m realtime); it is left in GUIDED.  Measured:
    speed TECS-like with the plant's numbers (:func:`assert_tecs_recovered`); turn τ 0.11 s, dead
    time 0.37 s, gain 1.01, bank limit 36.9°; 0 instants missed."""
    url, port = external
    out = tmp_path / "ext"
    p = identify_cli("--mavlink", url, "--speedup", str(EXT_SPEEDUP), "--out", str(out))
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    prof = from_toml((out / "profile.toml").read_text())
    assert prof.source == f"mavlink:arduplane {url}"
    # its speed when the test starts: the cruise speed, within the TECS mode's slow tail
    # after the climb-out (24.7-25.1 m/s measured)
    assert prof.trim_speed_mps == pytest.approx(EXT_TRIM_MPS, abs=0.8)
    assert_tecs_recovered(prof)
    assert prof.turn_rate.gain == pytest.approx(1.0, abs=0.05)
    assert 0.2 < prof.turn_rate.dead_time_s < 0.55
    assert math.degrees(prof.turn_rate.bank_limit_rad) == pytest.approx(36.9, abs=1.5)
    assert prof.altitude.max_climb_rate_mps == pytest.approx(CLIMB, rel=0.05)
    assert guided_mode_of(port) == PlaneMode.GUIDED  # a finished test leaves it so
