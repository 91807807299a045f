"""``uavform identify`` and :mod:`uavform.app.identify`: the step test recovers the
first-order model it flies, reproduces JSBSim's J3Cub, writes its outputs, and always
leaves the vehicle on its trim command (end, link loss, mode change, Ctrl-C)."""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest

from sim.vehicle import InitialState, SimVehicle
from uavform.app import cli_identify, config
from uavform.app.cli import main
from uavform.app.identify import (
    SAMPLE_COLUMNS,
    IdentifyError,
    LockstepIdentifyClock,
    PlanSettings,
    identify_vehicle,
    rms_error,
)
from uavform.app.identify_outputs import RESPONSE_COLUMNS
from uavform.app.outputs import RUN_MARKER
from uavform.app.runner import make_vehicle
from uavform.autopilot import AutopilotMode
from uavform.errors import InvalidValueError, LinkError
from uavform.identification import GRAVITY_MPS2, Channel
from uavform.models import HoldingParams
from uavform.profile import from_toml, to_toml
from uavform.types import HoldCommand, VehicleKind

DT = 0.05
CH4 = "thesis/ch4_c2_turns"
# the first-order model the identification must recover (vehicle "wing" of CH4)
TRUE = {"tau_speed_s": 1.3, "tau_turn_s": 0.7, "tau_alt_a_s": 1.2, "tau_alt_b_s": 5.0,
        "dead_time_s": 0.2, "turn_rate_gain": 0.8}  # fmt: skip
CLIMB, SINK = 2.0, 3.5
SETS = [
    f"scenario.control_period_s={DT}",
    *(f"vehicles.wing.autopilot.{k}={v}" for k, v in TRUE.items()),
    f"vehicles.wing.limits.max_climb_rate_mps={CLIMB}",
    f"vehicles.wing.limits.max_sink_rate_mps={SINK}",
]
STAMP = "2025-06-01T12:00:00Z"


class Recording:
    """A HoldingAutopilot around a SimVehicle that records what it is sent; from
    ``fail_at_s`` (vehicle time) on its link dies, it leaves HOLD, or its tick raises
    KeyboardInterrupt (``how``)."""

    def __init__(self, inner: SimVehicle, how: str | None = None, fail_at_s: float = math.inf):
        self.inner, self.how, self.fail_at_s = inner, how, fail_at_s
        self.sent: list[HoldCommand] = []

    @property
    def failed(self) -> bool:
        return self.inner.t_s >= self.fail_at_s

    @property
    def mode(self) -> AutopilotMode:
        return AutopilotMode.OTHER if self.how == "mode" and self.failed else AutopilotMode.HOLD

    @property
    def link_alive(self) -> bool:
        return not (self.how == "link" and self.failed)

    def send(self, cmd):
        self.sent.append(cmd)
        return self.inner.send(cmd)

    def latest_state(self):
        return self.inner.latest_state()

    def advance(self) -> None:
        if self.how == "interrupt" and self.failed:
            raise KeyboardInterrupt
        self.inner.advance()

    @property
    def t_s(self) -> float:
        return self.inner.t_s


class BankLimited(Recording):
    """Clips the turn-rate command to the coordinated turn of a ``bank_rad`` bank at the
    measured speed: ω ≤ g·tan φ/V (the model's gain must be 1 for ω = g·tan φ/V)."""

    def __init__(self, inner: SimVehicle, bank_rad: float):
        super().__init__(inner)
        self.bank_rad = bank_rad

    def send(self, cmd):
        v = max(abs(self.inner.latest_state().speed_mps), 1e-3)  # a rover starts at rest
        w_max = GRAVITY_MPS2 * math.tan(self.bank_rad) / v
        w = max(-w_max, min(w_max, cmd.turn_rate_rad_s))
        self.sent.append(cmd)
        return self.inner.send(HoldCommand(cmd.speed_mps, w, cmd.alt_m))


def wing(sets=SETS):
    sc = config.load(config.resolve(CH4), sets)
    return sc, sc.vehicle("wing")


def sim_wing(params: HoldingParams | None = None, sets=SETS) -> tuple[SimVehicle, object]:
    _, v = wing(sets)
    i = v.initial
    init = InitialState(i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps)
    return SimVehicle(VehicleKind.FIXED_WING, init, v.limits, params or v.autopilot, DT), v


def run(vehicle, spec, settings: PlanSettings | None = None):
    settings = settings or PlanSettings(hold_s=20.0)
    trim = HoldCommand(spec.initial.speed_mps, 0.0, spec.initial.alt_m)
    result = identify_vehicle(
        vehicle, DT, trim, spec.limits, settings, LockstepIdentifyClock(vehicle),
        name="wing", source="model:holding", created_utc=STAMP,
    )  # fmt: skip
    return trim, result


# -- the first-order model -----------------------------------------------------------------
def test_first_order_model_is_recovered_within_tolerances():
    """τ within 5 %, dead times within one control period, k_ω within 2 %, the climb/sink
    limits of the vehicle within 5 %; no speed rate limit or bank limit (the model has
    none); the plan stays inside the limits and ends on the trim command."""
    sc, spec = wing()
    vehicle = Recording(make_vehicle(spec, sc.dt_s, sc.substeps))
    trim, res = run(vehicle, spec)
    p = res.profile
    assert p.speed.tau_s == pytest.approx(TRUE["tau_speed_s"], rel=0.05)
    assert p.turn_rate.tau_s == pytest.approx(TRUE["tau_turn_s"], rel=0.05)
    assert p.altitude.tau_a_s == pytest.approx(TRUE["tau_alt_a_s"], rel=0.05)
    assert p.altitude.tau_b_s == pytest.approx(TRUE["tau_alt_b_s"], rel=0.05)
    assert p.speed.dead_time_s == pytest.approx(TRUE["dead_time_s"], abs=DT)
    assert p.turn_rate.dead_time_s == pytest.approx(TRUE["dead_time_s"], abs=DT)
    assert p.altitude.dead_time_s == pytest.approx(0.0, abs=DT)  # the model delays V, ω only
    assert p.turn_rate.gain == pytest.approx(TRUE["turn_rate_gain"], rel=0.02)
    assert p.speed.gain == pytest.approx(1.0, rel=0.02)
    assert p.altitude.max_climb_rate_mps == pytest.approx(CLIMB, rel=0.05)
    assert p.altitude.max_sink_rate_mps == pytest.approx(SINK, rel=0.05)
    assert p.speed.rate_up_mps2 is None and p.speed.rate_down_mps2 is None
    assert not p.speed.has_mode and res.speed_mode is None  # RMS ~1e-6: nothing to claim
    assert p.turn_rate.bank_limit_rad is None and res.bank is None
    assert len(res.saturated_turns) == 2 and not any(s.bank_limited for s in res.saturated_turns)
    assert p.holding_params().turn_rate_gain == pytest.approx(0.8, rel=0.02)
    assert (p.trim_speed_mps, p.min_speed_mps, p.max_speed_mps) == (20.0, 12.0, 35.0)
    assert p.speed.rms_error_mps < 1e-3 and p.altitude.rms_error_m < 0.05
    # vehicle time: the whole plan was flown, one sample per control period
    n = math.ceil(res.plan.duration_s / DT)
    assert res.samples.t_s.size == n and vehicle.t_s == pytest.approx(n * DT)
    assert np.allclose(np.diff(res.samples.t_s), DT)
    assert not any(spec.limits.clamp(c)[1].any for c in vehicle.sent)  # inside the limits
    assert {abs(c.turn_rate_rad_s) for c in vehicle.sent} >= {spec.limits.max_turn_rate_rad_s}
    assert vehicle.sent[-1] == trim
    assert {r.channel for r in res.records} == set(Channel)


def test_bank_limit_from_saturated_turns():
    """A vehicle whose turns are bank limited (25°) below its turn-rate hold limit: the two
    max-rate turns fall short of k_ω·ω_c and give φ_max."""
    inner, spec = sim_wing(HoldingParams(1.0, 0.5, 1.0, 4.0))
    vehicle = BankLimited(inner, math.radians(25.0))
    _, res = run(vehicle, spec, PlanSettings(hold_s=10.0))
    assert [s.bank_limited for s in res.saturated_turns] == [True, True]
    speeds = sorted(round(s.speed_mps, 3) for s in res.saturated_turns)
    assert speeds == [20.0, 23.0]  # the plan's two speeds (trim and trim + 3 m/s)
    assert math.degrees(res.profile.turn_rate.bank_limit_rad) == pytest.approx(25.0, abs=0.1)
    assert res.profile.max_turn_rate_rad_s(20.0) == pytest.approx(
        GRAVITY_MPS2 * math.tan(math.radians(25.0)) / 20.0, rel=0.01
    )


# -- settling on trim first ------------------------------------------------------------------
def test_the_plan_starts_once_the_vehicle_has_settled_on_trim():
    """Handed over 30 m below its trim altitude (a real ArduPlane in GUIDED before its
    climb-out ends): trim is flown until the vehicle is within 2 m / 1 m/s / 0.05 rad/s of
    it, and the plan's t = 0 and first sample are there; never settling within the timeout
    is an IdentifyError, the trim command sent again."""
    _, spec = wing()
    low = SimVehicle(
        VehicleKind.FIXED_WING, InitialState(0.0, 0.0, 870.0, 0.0, 20.0), spec.limits,
        spec.autopilot, DT,
    )  # fmt: skip
    vehicle = Recording(low)
    notes: list[str] = []
    trim = HoldCommand(20.0, 0.0, 900.0)
    res = identify_vehicle(
        vehicle, DT, trim, spec.limits, PlanSettings(hold_s=10.0, saturated_turn_s=0.0),
        LockstepIdentifyClock(vehicle), name="wing", source="model:holding",
        created_utc=STAMP, note=notes.append,
    )  # fmt: skip
    assert notes[0] == "settling on trim first (20.0 m/s, 870 m, 0.00 rad/s now)"
    assert len(notes) == 2 and notes[1].startswith("settled on trim after ")
    assert abs(res.samples.alt_m[0] - trim.alt_m) <= 2.0 and res.samples.t_s[0] == 0.0
    settle_s = vehicle.t_s - (res.samples.t_s[-1] + DT)  # flown before t = 0
    assert 5.0 < settle_s < 60.0  # a 30 m climb at ≤ 2 m/s, then into the 2 m band
    assert all(c == trim for c in vehicle.sent[: round(settle_s / DT)])
    assert res.profile.altitude.max_climb_rate_mps == pytest.approx(CLIMB, rel=0.05)
    far = Recording(SimVehicle(
        VehicleKind.FIXED_WING, InitialState(0.0, 0.0, 600.0, 0.0, 20.0), spec.limits,
        spec.autopilot, DT,
    ))  # fmt: skip
    with pytest.raises(IdentifyError, match=r"did not settle .* within 20 s: 20.0 m/s, 6"):
        run(far, spec, PlanSettings(hold_s=10.0, settle_timeout_s=20.0))
    assert far.sent[-1] == trim and far.t_s == pytest.approx(20.0 + DT)
    with pytest.raises(InvalidValueError) as err:
        PlanSettings(settle_alt_m=0.0)
    assert err.value.field == "settle_alt_m"


# -- a ground vehicle ------------------------------------------------------------------------
ROVER = "flight/ardurover_c3_turns"
ROVER_TRUE = {"tau_speed_s": 0.6, "tau_turn_s": 0.25, "dead_time_s": 0.3, "turn_rate_gain": 0.9}
ROVER_SETS = [f"vehicles.follower.autopilot.{k}={v}" for k, v in ROVER_TRUE.items()]


def test_a_unicycle_is_identified_without_an_altitude_channel():
    """A rover's first-order model (starting at rest, 0-5 m/s): the test flies about the
    middle of its forward speed range (2.5 m/s) and recovers τv, τω, the dead time and
    k_ω as for an aircraft; no altitude steps, records or table; its max-rate turns, their
    command clipped to a 2 m/s² lateral acceleration (|ω_c| ≤ a/V, the form of a bank limit
    with tan φ = a/g), give that limit."""
    sc = config.load(config.resolve(ROVER), ROVER_SETS)
    spec = sc.vehicle("follower")
    assert spec.initial.speed_mps == 0.0 and cli_identify.trim_speed_mps(spec) == 2.5
    # about what it drives now (an external rover: --trim current), unless at rest
    assert [cli_identify.trim_speed_mps(spec, v) for v in (0.0, 3.1, 5.0)] == [2.5, 3.1, 2.5]
    plane = wing()[1]
    assert cli_identify.trim_speed_mps(plane) == 20.0 == plane.initial.speed_mps
    a_max = 2.0
    vehicle = BankLimited(make_vehicle(spec, sc.dt_s, sc.substeps), math.atan(a_max / GRAVITY_MPS2))
    trim = HoldCommand(2.5, 0.0, 0.0)
    res = identify_vehicle(
        vehicle, sc.dt_s, trim, spec.limits, PlanSettings(hold_s=15.0, altitude=False),
        LockstepIdentifyClock(vehicle), name="follower", source="model:holding",
        created_utc=STAMP,
    )  # fmt: skip
    p = res.profile
    assert p.altitude is None and res.altitude is None
    assert {r.channel for r in res.records} == {Channel.SPEED, Channel.TURN_RATE}
    assert {c.alt_m for c in vehicle.sent} == {0.0} and vehicle.sent[-1] == trim
    assert p.speed.tau_s == pytest.approx(ROVER_TRUE["tau_speed_s"], rel=0.05)
    assert p.turn_rate.tau_s == pytest.approx(ROVER_TRUE["tau_turn_s"], rel=0.05)
    for d in (p.speed.dead_time_s, p.turn_rate.dead_time_s):
        assert d == pytest.approx(ROVER_TRUE["dead_time_s"], abs=sc.dt_s)
    assert p.turn_rate.gain == pytest.approx(ROVER_TRUE["turn_rate_gain"], rel=0.02)
    assert [s.bank_limited for s in res.saturated_turns] == [True, True]
    # the clip acts on the command, before the gain: the rover turns at most k_ω·a/V
    a_turn = GRAVITY_MPS2 * math.tan(p.turn_rate.bank_limit_rad)
    assert a_turn == pytest.approx(ROVER_TRUE["turn_rate_gain"] * a_max, rel=0.01)
    assert (p.trim_speed_mps, p.min_speed_mps, p.max_speed_mps) == (2.5, 0.0, 5.0)
    assert from_toml(to_toml(p)) == p and "[altitude]" not in to_toml(p)


def test_cli_identifies_a_unicycle(tmp_path, capsys):
    """With ``--step-margin 0.8`` (and the default 3 m/s step): speed steps of 0.8 × 2.5
    m/s about the 2.5 m/s trim, the second speed 4.5 m/s."""
    out = tmp_path / "id"
    args = ["identify", ROVER, "--vehicle", "follower", "--out", str(out), "--hold-s", "10",
            "--step-margin", "0.8"]  # fmt: skip
    assert main([*args, *(x for s in ROVER_SETS for x in ("--set", s))]) == 0
    captured = capsys.readouterr()
    profile = from_toml((out / "profile.toml").read_text())
    assert profile.altitude is None and profile.trim_speed_mps == 2.5
    assert profile.turn_rate.gain == pytest.approx(0.9, rel=0.02)
    assert "altitude   none (a ground vehicle)" in captured.out
    with open(out / "steps.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["segment"] for r in rows} >= {"speed up", "max turn left at 4.5 m/s"}
    cmd = {r["segment"]: float(r["cmd_speed_mps"]) for r in rows}
    assert (cmd["speed up"], cmd["speed down"]) == pytest.approx((4.5, 0.5))
    assert not {"climb", "descend"} & {r["segment"] for r in rows}
    assert {float(r["cmd_alt_m"]) for r in rows} == {0.0}
    data = (out / "identify.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


# -- stopping: link, mode, Ctrl-C ----------------------------------------------------------
@pytest.mark.parametrize(("how", "error"), [("link", LinkError), ("mode", LinkError),
                                            ("interrupt", KeyboardInterrupt)])  # fmt: skip
def test_a_stopped_test_restores_the_trim_command(how, error):
    inner, spec = sim_wing()
    vehicle = Recording(inner, how, fail_at_s=30.0)  # within "speed up" (20-40 s)
    with pytest.raises(error) as err:
        run(vehicle, spec)
    trim = HoldCommand(20.0, 0.0, 900.0)
    assert vehicle.sent[-1] == trim
    assert any(c.speed_mps > 20.0 for c in vehicle.sent)  # it was mid-step when it stopped
    assert vehicle.t_s == pytest.approx(30.0)  # stopped at once: no further period flown
    if error is LinkError:
        text = str(err.value)
        assert ("link died" if how == "link" else "left HOLD (mode other)") in text
        assert "trim command was sent again" in text


# -- JSBSim -----------------------------------------------------------------------------------
J3CUB = "jsbsim/j3cub_c2_turns"


@pytest.mark.jsbsim
@pytest.mark.slow
def test_jsbsim_j3cub_is_identified_and_reproduced():
    """The J3Cub (our autopilot, 30° bank limit, climb ≤ 1.5 m/s by the scenario's limits,
    sink ≤ 3 m/s) with a 0.3 rad/s hold limit, so the max-rate turns reach the bank limit.
    Measured: τv 0.10 s, dv 0.62 s, kv 1.04, accel 0.67, decel 0.54 m/s²; τω 0.30 s,
    dω 0.33 s, kω 1.06; τha 0.53 s, τhb 0.18 s, dh 0, climb 1.55, sink 2.99 m/s; φ_max 29.9°;
    fit RMS 0.091 m/s, 0.0045 rad/s, 0.14 m.  A second plan with other step sizes (not
    fitted) is reproduced within RMS 0.25 m/s, 0.008 rad/s, 0.4 m (measured 0.11 m/s,
    0.0037 rad/s, 0.15 m)."""
    sc = config.load(config.resolve(J3CUB), ["vehicles.wing.limits.max_turn_rate_rad_s=0.3"])
    spec = sc.vehicle("wing")
    vehicle = Recording(make_vehicle(spec, sc.dt_s, sc.substeps))
    trim, res = run(vehicle, spec)
    p = res.profile
    assert vehicle.sent[-1] == trim
    assert res.plan.duration_s <= vehicle.t_s < res.plan.duration_s + sc.dt_s
    assert 0.4 < p.speed.rate_up_mps2 < 1.0 and 0.35 < p.speed.rate_down_mps2 < 0.8
    assert p.speed.gain == pytest.approx(1.0, abs=0.08)
    assert 0.1 < p.turn_rate.tau_s + p.turn_rate.dead_time_s < 1.0
    assert p.turn_rate.gain == pytest.approx(1.0, abs=0.1)
    assert math.degrees(p.turn_rate.bank_limit_rad) == pytest.approx(30.0, abs=1.0)
    assert p.altitude.max_climb_rate_mps == pytest.approx(1.5, rel=0.05)
    assert p.altitude.max_sink_rate_mps == pytest.approx(3.0, rel=0.05)
    assert p.speed.rms_error_mps < 0.15
    assert p.turn_rate.rms_error_rad_s < 0.008
    assert p.altitude.rms_error_m < 0.25
    # cross-validation: a fresh aircraft flies other steps; the profile predicts them
    other = PlanSettings(hold_s=15.0, speed_step_mps=2.0, turn_step_rad_s=0.05,
                         alt_step_m=12.0, saturated_turn_s=0.0)  # fmt: skip
    fresh = make_vehicle(spec, sc.dt_s, sc.substeps)
    _, check = run(fresh, spec, other)
    by = {c: [r for r in check.records if r.channel is c] for c in Channel}
    assert rms_error(p, by[Channel.SPEED]) < 0.25
    assert rms_error(p, by[Channel.TURN_RATE]) < 0.008
    assert rms_error(p, by[Channel.ALTITUDE]) < 0.4


# -- the command line ----------------------------------------------------------------------
CLI_SETS = [x for s in SETS for x in ("--set", s)]


def test_cli_writes_profile_steps_and_plot(tmp_path, capsys):
    out = tmp_path / "id"
    args = ["identify", CH4, "--vehicle", "wing", "--out", str(out), "--hold-s", "10"]
    assert main([*args, *CLI_SETS]) == 0
    captured = capsys.readouterr()
    profile = from_toml((out / "profile.toml").read_text())
    assert profile.vehicle == "wing" and profile.source == "model:holding"
    assert profile.turn_rate.gain == pytest.approx(0.8, rel=0.02)
    assert profile.speed.tau_s == pytest.approx(1.3, rel=0.05)
    assert f"{profile.speed.tau_s:.3f}" in captured.out and "RMS" in captured.out
    assert "[1/22] t = 0.0 s: trim" in captured.err  # a progress line per plan segment
    with open(out / "steps.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(SAMPLE_COLUMNS)
    t = [float(r["t_s"]) for r in rows]
    assert t[0] == 0.0 and np.allclose(np.diff(t), DT)
    assert {r["segment"] for r in rows} >= {"speed up", "climb", "max turn right at 20 m/s"}
    data = (out / "identify.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert (out / RUN_MARKER).is_file()
    # a previous run's output is replaced; --quiet: no progress
    assert main([*args, *CLI_SETS, "--quiet"]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--vehicle", "nope"], "--vehicle"),
        (["--hold-s", "abc"], "--hold-s"),
        (["--hold-s", "1"], "--hold-s"),
        (["--hold-s", "nan"], "--hold-s"),
        (["--set", "vehicles.wing.initial.speed_mps=35.0"], "vehicles.wing.initial.speed_mps"),
        (["--set", "vehicles.wing.initial.alt_m=10.0"], "vehicles.wing.initial.alt_m"),
        (["--sine-dwells", "--dwell-amplitude-mps", "3.3"], "--dwell-amplitude-mps"),
        (["--sine-dwells", "--dwell-amplitude-mps", "x"], "--dwell-amplitude-mps"),
        (["--sine-dwells", "--dwell-freqs-hz", "0.1,abc"], "--dwell-freqs-hz"),
        (["--sine-dwells", "--dwell-freqs-hz", "0.1,12.5"], "--dwell-freqs-hz"),
        (["--sine-dwells", "--dwell-freqs-hz", "0.1,0.1"], "--dwell-freqs-hz"),
        (["--dwell-amplitude-mps", "0.3"], "--dwell-amplitude-mps"),
        (["--dwell-freqs-hz", "0.3"], "--dwell-freqs-hz"),
        (["--speed-step-mps", "x"], "--speed-step-mps"),
        (["--speed-step-mps", "0"], "--speed-step-mps"),
        (["--speed-step-mps", "inf"], "--speed-step-mps"),
        (["--step-margin", "1.0"], "--step-margin"),
        (["--step-margin", "nan"], "--step-margin"),
        (["--step-margin", "0"], "--step-margin"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, args, field):
    out = tmp_path / "id"
    base = ["identify", CH4, "--vehicle", "wing", "--out", str(out)]
    assert main([*base, *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"uavform: error: {field}: ")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_refuses_the_wrong_firmware_and_a_directory_of_user_files(tmp_path, capsys):
    out = tmp_path / "id"
    url = "udpin:127.0.0.1:14999"
    for cfg, vid, firmware, want in (
        (ROVER, "follower", "arduplane", "ardurover (vehicle follower is unicycle)"),
        (CH4, "wing", "ardurover", "arduplane (vehicle wing is fixed_wing)"),
    ):
        args = ["identify", cfg, "--vehicle", vid, "--mavlink", url, "--firmware", firmware,
                "--out", str(out)]  # fmt: skip
        assert main(args) == 2
        assert f"--firmware: got '{firmware}'; allowed: {want}" in capsys.readouterr().err
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    assert main(["identify", CH4, "--vehicle", "wing", "--out", str(out), "--quiet"]) == 2
    assert capsys.readouterr().err.startswith("uavform: error: --out: ")
    assert [p.name for p in out.iterdir()] == ["mine.txt"]


@pytest.mark.parametrize(("how", "code"), [("mode", 1), ("interrupt", 130)])
def test_cli_stopped_test_restores_trim_and_writes_nothing(
    tmp_path, capsys, monkeypatch, how, code
):
    made = []

    def fake(spec, dt_s, substeps):
        made.append(Recording(make_vehicle(spec, dt_s, substeps), how, fail_at_s=25.0))
        return made[0]

    monkeypatch.setattr(cli_identify, "make_vehicle", fake)
    out = tmp_path / "id"
    args = ["identify", CH4, "--vehicle", "wing", "--out", str(out), "--quiet", *CLI_SETS]
    assert main(args) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    if how == "mode":
        assert err[0].startswith("uavform: error: step test stopped: the vehicle left HOLD")
    assert made[0].sent[-1] == HoldCommand(20.0, 0.0, 900.0)
    assert made[0].t_s == pytest.approx(25.0)
    assert not out.exists() and list(tmp_path.iterdir()) == []


# -- sine dwells (--sine-dwells) ------------------------------------------------------------
DWELL_FREQS = (0.1, 0.3, 0.5)


def test_sine_dwells_measure_the_first_order_model():
    """After the steps, sine dwells of ±0.2 m/s at 0.1, 0.3, 0.5 Hz: the profile's
    ``speed_response`` is the flown model's 1/(τ s + 1)·e^{−s(d + δT/2)} (τ 1.3 s, dead time
    d 0.2 s, the commands held over a period δT 0.05 s: half of it late on average) within
    1 % and 1°; the last command sent is the trim; the step fits are those without dwells.
    Measured: gains 0.6 % below at most, phases within 0.4°."""
    settings = PlanSettings(hold_s=10.0, saturated_turn_s=0.0)
    inner, spec = sim_wing()
    vehicle = Recording(inner)
    trim, res = run(vehicle, spec, dataclasses.replace(
        settings, dwell_amplitude_mps=0.2, dwell_freqs_hz=DWELL_FREQS[::-1]))  # fmt: skip
    pts = res.profile.speed_response
    assert [p.freq_hz for p in pts] == list(DWELL_FREQS)
    for p in pts:
        s = 2j * math.pi * p.freq_hz
        g = np.exp(-s * (TRUE["dead_time_s"] + DT / 2)) / (TRUE["tau_speed_s"] * s + 1.0)
        assert p.gain == pytest.approx(abs(g), rel=0.01)
        assert math.degrees(p.phase_rad - np.angle(g)) == pytest.approx(0.0, abs=1.0)
        assert p.coherence > 0.99 and p.input_amplitude == pytest.approx(0.2, rel=1e-3)
    assert vehicle.sent[-1] == trim
    assert max(c.speed_mps for c in vehicle.sent[-70:]) == trim.speed_mps  # the last 4 s gap
    assert from_toml(to_toml(res.profile)) == res.profile
    # without dwells: the same steps, the same fits, no response
    _, plain = run(make_vehicle(spec, DT, 1), spec, settings)
    assert plain.profile.speed_response == () and plain.plan.dwell_windows() == ()
    assert plain.profile.speed == res.profile.speed
    assert res.plan.segments[: len(plain.plan.segments)] == plain.plan.segments


def test_cli_sine_dwells_write_the_response(tmp_path, capsys):
    out = tmp_path / "id"
    args = ["identify", CH4, "--vehicle", "wing", "--out", str(out), "--hold-s", "5",
            "--sine-dwells", "--dwell-freqs-hz", "0.3,0.5", "--dwell-amplitude-mps", "0.5",
            "--quiet", *CLI_SETS]  # fmt: skip
    assert main(args) == 0
    text = capsys.readouterr().out
    toml = (out / "profile.toml").read_text()
    assert toml.count("[[speed_response]]") == 2
    profile = from_toml(toml)
    assert to_toml(profile) == toml  # reads back equal
    assert [p.freq_hz for p in profile.speed_response] == [0.3, 0.5]
    assert all(p.input_amplitude == pytest.approx(0.5) for p in profile.speed_response)
    with open(out / "frequency_response.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(RESPONSE_COLUMNS)
    for r, p in zip(rows, profile.speed_response, strict=True):
        assert float(r["gain"]) == p.gain and float(r["phase_rad"]) == p.phase_rad
        assert float(r["model_gain"]) == pytest.approx(p.gain, rel=0.02)  # the fitted lag
        assert int(r["samples"]) > 100
    assert "speed frequency response" in text and f"{profile.speed_response[1].gain:6.3f}" in text
    data = (out / "frequency_response.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    with open(out / "steps.csv") as fh:
        labels = {r["segment"] for r in csv.DictReader(fh)}
    assert "sine dwell 0.3 Hz ±0.5 m/s" in labels


def test_a_link_lost_in_a_dwell_stops_it_and_restores_trim():
    """The dwells fly through the step test's loop: a link lost mid-dwell stops at once
    with the one-line LinkError, the trim command sent again after the sine's last value."""
    settings = PlanSettings(hold_s=10.0, saturated_turn_s=0.0, dwell_amplitude_mps=0.2,
                            dwell_freqs_hz=DWELL_FREQS)  # fmt: skip
    inner, spec = sim_wing()
    plan = settings.identify_plan(HoldCommand(20.0, 0.0, 900.0), spec.limits, DT)
    fail = plan.dwell_windows()[1].t_from_s + 1.234  # vehicle time = plan time: no settling
    vehicle = Recording(inner, "link", fail_at_s=fail)
    with pytest.raises(LinkError) as err:
        run(vehicle, spec, settings)
    assert "link died" in str(err.value) and "trim command was sent again" in str(err.value)
    assert vehicle.sent[-1] == HoldCommand(20.0, 0.0, 900.0)
    assert abs(vehicle.sent[-2].speed_mps - 20.0) > 0.01  # mid-sine when it stopped
    assert vehicle.t_s == pytest.approx(fail, abs=DT)
