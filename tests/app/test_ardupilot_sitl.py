"""Real ArduPilot SITL binaries as vehicles (uavform/app/ardupilot_sitl.py): settings,
command line, process lifetime, and — with a build (UAVFORM_ARDUPILOT_BIN,
UAVFORM_ARDUPILOT_DEFAULTS) — a formation flown on them."""

from __future__ import annotations

import csv
import json
import math
import os
import stat
from pathlib import Path

import pytest

from uavform.app import config
from uavform.app.ardupilot_sitl import (
    ENV_BIN,
    ENV_DEFAULTS,
    ArdupilotProcess,
    ardupilot_argv,
    free_instance,
    gcs_url,
    resolve_binary,
    resolve_defaults,
)
from uavform.app.bring_up import bring_up_command, first_command
from uavform.app.cli import main
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand

CFG = config.resolve("flight/arduplane_c2_turns")


def _with_ardupilot(extra: str = "") -> list[str]:
    table = '{firmware = "arduplane"' + extra + "}"
    return [f"vehicles.leader.ardupilot={table}", f"vehicles.wing.ardupilot={table}"]


def test_the_ardupilot_table_is_validated():
    sc = config.load(CFG, _with_ardupilot(", takeoff_alt_m = 60.0"))
    assert sc.vehicle("wing").ardupilot.takeoff_alt_m == 60.0
    with pytest.raises(config.ConfigError) as err:
        config.load(CFG, ['vehicles.wing.ardupilot={firmware = "ardurover"}'])
    assert err.value.field == "vehicles.wing.ardupilot.firmware"
    with pytest.raises(config.ConfigError) as err:
        config.load(CFG, [
            'vehicles.wing.ardupilot={firmware = "arduplane"}',
            'vehicles.wing.mavlink={url = "udpin:0.0.0.0:14550", firmware = "arduplane"}',
        ])  # fmt: skip
    assert err.value.field == "vehicles.wing.ardupilot"


def _fake_binary(tmp_path: Path) -> Path:
    b = tmp_path / "arduplane"
    b.write_text("#!/bin/sh\nexec sleep 60\n")
    b.chmod(b.stat().st_mode | stat.S_IXUSR)
    return b


def test_binaries_and_defaults_resolve_from_the_table_or_the_environment(tmp_path, monkeypatch):
    v = config.load(CFG, _with_ardupilot()).vehicle("wing")
    monkeypatch.delenv(ENV_BIN, raising=False)
    monkeypatch.delenv(ENV_DEFAULTS, raising=False)
    with pytest.raises(InvalidValueError) as err:
        resolve_binary(v)
    assert err.value.field == "vehicles.wing.ardupilot.binary" and ENV_BIN in err.value.allowed
    with pytest.raises(InvalidValueError) as err:
        resolve_defaults(v)
    assert ENV_DEFAULTS in err.value.allowed
    b = _fake_binary(tmp_path)
    (tmp_path / "plane.parm").write_text("SIM_SPEEDUP 1\n")
    monkeypatch.setenv(ENV_BIN, str(tmp_path))
    monkeypatch.setenv(ENV_DEFAULTS, str(tmp_path))
    assert resolve_binary(v) == b and resolve_defaults(v) == tmp_path / "plane.parm"
    b.chmod(0o644)
    with pytest.raises(InvalidValueError) as err:
        resolve_binary(v)
    assert err.value.field == ENV_BIN


def test_a_missing_binary_is_bad_input_before_anything_starts(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(ENV_BIN, raising=False)
    out = tmp_path / "run"
    args = ["simulate", str(CFG), "--via", "mavlink", "--out", str(out), "--quiet"]
    for s in _with_ardupilot():
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ardupilot.binary" in err, err
    assert not out.exists()


def test_the_command_line_places_each_vehicle_at_its_initial_pose(tmp_path):
    v = config.load(CFG, _with_ardupilot()).vehicle("wing")
    argv = ardupilot_argv(Path("/x/arduplane"), v, 3, 2, (-35.1, 149.2, 584.0), 4.0,
                          Path("/x/plane.parm"))  # fmt: skip
    assert argv[:5] == ["/x/arduplane", "--model", "plane", "--speedup", "4"]
    i = argv.index("--home")
    lat, lon, alt, hdg = map(float, argv[i + 1].split(","))
    assert (lat, lon, alt) == (-35.1, 149.2, 584.0)
    assert hdg == pytest.approx(math.degrees(v.initial.heading_rad) % 360.0)
    assert argv[argv.index("-I") + 1] == "3" and argv[argv.index("--sysid") + 1] == "2"
    assert "-w" in argv and argv[argv.index("--defaults") + 1] == "/x/plane.parm"
    assert gcs_url(3) == "tcp:127.0.0.1:5790"
    assert free_instance({0, 1}) >= 2


def test_the_process_is_stopped_and_its_directory_removed(tmp_path):
    p = ArdupilotProcess("wing", [str(_fake_binary(tmp_path))])
    assert p.died() is None and p.workdir.is_dir()
    p.stop()
    assert p.proc.returncode is not None and not p.workdir.exists()
    assert (
        not Path(f"/proc/{p.pid}").exists()
        or "zombie" not in Path(f"/proc/{p.pid}/status").read_text(errors="replace").lower()
    )


HAVE_BUILD = bool(os.environ.get(ENV_BIN)) and bool(os.environ.get(ENV_DEFAULTS))
#: real ArduPlane SITL's figures count from here (after the acquisition)
METRICS_FROM_S = 80.0


@pytest.mark.ardupilot
@pytest.mark.slow
@pytest.mark.skipif(not HAVE_BUILD, reason=f"{ENV_BIN} / {ENV_DEFAULTS} not set (no build)")
@pytest.mark.parametrize("name", ["flight/arduplane_c1_turns", "flight/arduplane_c2_turns",
                                  "flight/arduplane_c3_turns"])  # fmt: skip
def test_acceptance_flight_on_real_arduplane_sitl(tmp_path, name):
    """Both planes real ArduPlane SITL (plane.parm defaults), brought up from the ground in
    parallel; the figures count from 80 s (the parallel take-offs start the follower ≈ 150 m
    from its slot) and are reported in docs/flight.md.  A real-time run: a loaded machine
    distorts it (the summary's missed ticks say so)."""
    out = tmp_path / "run"
    args = ["simulate", str(config.resolve(name)), "--via", "mavlink", "--speedup", "4",
            "--set", f"scenario.metrics_from_s={METRICS_FROM_S}",
            "--out", str(out), "--quiet", "--no-plots"]  # fmt: skip
    for s in _with_ardupilot():
        args += ["--set", s]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    wing = summary["followers"]["wing"]
    assert wing["metrics_from_s"] == METRICS_FROM_S
    assert wing["rms_range_error_m"] <= 3.0 and wing["max_abs_range_error_m"] <= 10.0
    assert wing["rms_bearing_error_rad"] <= 0.03
    # the speed limit cycle through TECS's resonance (docs/flight.md) stays bounded:
    # measured 0.73-0.90 m/s at 0.39-0.55 Hz
    assert wing["speed_oscillation_rms_mps"] < 1.5
    print(name, {k: wing[k] for k in wing if k.startswith(("rms_", "max_abs_r", "speed_osc"))})
    with (out / "log.csv").open() as f:
        w = [float(r["cmd_turn_rate_rad_s"]) for r in csv.DictReader(f)
             if r["vehicle"] == "wing" and float(r["t_s"]) >= METRICS_FROM_S]  # fmt: skip
    # no limit cycle: the turn command sits at its limit on < 5 % of the ticks
    assert sum(abs(x) >= 0.3 - 1e-9 for x in w) < 0.05 * len(w)


ROVER_CFG = "flight/ardurover_c3_turns"
#: the follower starts 5 m short of its slot, at rest: it is in the slot (|e_l| ≤ 1 m,
#: |e_η| ≤ 0.1 rad) for good from here (measured 6.6-6.7 s; the config's figures count from
#: its metrics_from_s, 20 s, the start of the first turn)
ROVER_ACQUISITION_S = 15.0


def _rover_tables() -> list[str]:
    table = '{firmware = "ardurover"}'
    return [f"vehicles.leader.ardupilot={table}", f"vehicles.follower.ardupilot={table}"]


def test_the_rover_flight_resolves_rover_parm_from_default_params(tmp_path, monkeypatch):
    """sim_vehicle.py takes plane.parm from Tools/autotest/models but rover.parm from its
    sibling default_params/: UAVFORM_ARDUPILOT_DEFAULTS (models/) finds both."""
    models, params = tmp_path / "models", tmp_path / "default_params"
    models.mkdir()
    params.mkdir()
    (models / "plane.parm").write_text("SIM_SPEEDUP 1\n")
    monkeypatch.setenv(ENV_DEFAULTS, str(models))
    v = config.load(config.resolve(ROVER_CFG), _rover_tables()).vehicle("follower")
    with pytest.raises(InvalidValueError) as err:
        resolve_defaults(v)
    assert err.value.field == ENV_DEFAULTS and "rover.parm" in err.value.allowed
    (params / "rover.parm").write_text("WP_SPEED 5\n")
    assert resolve_defaults(v).read_text() == "WP_SPEED 5\n"
    argv = ardupilot_argv(Path("/x/ardurover"), v, 2, 2, (-35.1, 149.2, 584.0), 4.0,
                          resolve_defaults(v))  # fmt: skip
    assert argv[:3] == ["/x/ardurover", "--model", "rover"]


def test_a_rover_waits_still_in_guided_until_t0_a_plane_flies_its_first_command():
    rover = config.load(config.resolve(ROVER_CFG), _rover_tables()).vehicle("leader")
    assert first_command(rover).speed_mps == 3.0  # its schedule at t = 0
    assert bring_up_command(rover) == HoldCommand(0.0, 0.0, 0.0)
    plane = config.load(CFG, _with_ardupilot()).vehicle("leader")
    assert bring_up_command(plane) == first_command(plane) and plane.initial.speed_mps > 0.0


@pytest.mark.ardupilot
@pytest.mark.slow
@pytest.mark.skipif(not HAVE_BUILD, reason=f"{ENV_BIN} / {ENV_DEFAULTS} not set (no build)")
def test_c3_follows_a_turning_rover_on_real_ardurover_sitl(tmp_path):
    """Both rovers real ArduRover SITL (rover.parm defaults), armed in parallel and held
    still in GUIDED until t = 0; the C3 follower starts 5 m short of its 10 m slot, at rest,
    and holds it through four 90° turns of the leader, its hold mapping from the real
    firmware's profile (configs/profiles/ardurover_real_sitl.toml, each channel's dead
    time).  Bounds from the runs in docs/flight.md (RMS e_l 0.048-0.050 m, max 0.19-0.21 m,
    RMS e_η 0.023 rad, max 0.084 rad; acquisition ≈ 6.5 s; one dead time for both channels
    0.068 / 0.31 / 0.030, the earlier hand mapping 0.046 / 0.18 / 0.022), on vehicle time
    (the run clock), ≈ 3× on the range, 1.5× on the bearing (its RMS is C3's own transient
    at the turns: 0.025 rad in lockstep); the failures they catch: the 0 ↔ 5 m/s speed
    limit cycle without the hold mapping's rate clip (RMS 1.5 m, max 2.8 m, e_η 0.040 rad),
    the turn chatter of a 0.5 s dead-time compensation with a 0.2 s turn lead (RMS 0.18 m,
    e_η 0.051 rad, turn command at its limit)."""
    out = tmp_path / "run"
    args = ["simulate", str(config.resolve(ROVER_CFG)), "--via", "mavlink", "--speedup", "4",
            "--out", str(out), "--quiet", "--no-plots"]  # fmt: skip
    for s in _rover_tables():
        args += ["--set", s]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete"  # never lost: a lost link or a dead SITL fails it
    f = summary["followers"]["follower"]
    assert f["metrics_from_s"] == 20.0
    assert f["rms_range_error_m"] <= 0.15 and f["max_abs_range_error_m"] <= 0.6
    assert f["rms_bearing_error_rad"] <= 0.035
    # both started where the config puts them (the leader was held still until t = 0)
    for st in summary["initial_states"].values():
        assert st["offset_from_config_m"] <= 0.5 and abs(st["speed_mps"]) <= 0.3
    with (out / "log.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["vehicle"] == "follower"]
    assert float(rows[-1]["t_s"]) == pytest.approx(150.0)
    after = [r for r in rows if float(r["t_s"]) >= ROVER_ACQUISITION_S]
    # acquired for good: in the slot at every tick after the acquisition time
    assert max(abs(float(r["range_error_m"])) for r in after) <= 0.6
    assert max(abs(float(r["bearing_error_rad"])) for r in after) <= 0.12
    # commands within the limits (0-5 m/s: rover.parm's WP_SPEED; 1 rad/s) and off them
    # once acquired (no 0 ↔ 5 m/s speed limit cycle, no turn chatter)
    v = [float(r["cmd_speed_mps"]) for r in rows]
    w = [float(r["cmd_turn_rate_rad_s"]) for r in rows]
    assert min(v) >= 0.0 and max(v) <= 5.0 and max(map(abs, w)) <= 1.0
    v_after = [float(r["cmd_speed_mps"]) for r in after]
    w_after = [float(r["cmd_turn_rate_rad_s"]) for r in after]
    assert sum(x <= 1e-9 or x >= 5.0 - 1e-9 for x in v_after) <= 0.01 * len(after)
    assert sum(abs(x) >= 1.0 - 1e-9 for x in w_after) <= 0.01 * len(after)


@pytest.mark.ardupilot
@pytest.mark.slow
@pytest.mark.skipif(not HAVE_BUILD, reason=f"{ENV_BIN} / {ENV_DEFAULTS} not set (no build)")
def test_c3_holds_a_side_slot_behind_a_turning_rover_on_real_ardurover_sitl(tmp_path):
    """The rover flight with the follower's slot out to the side (10 m at 5π/4): in the
    turns its speed must change by ω·l sin η = 1.06 m/s, the outer follower's command up
    to WP_SPEED's 5 m/s at each right turn's start.  Bounds from two hand-flown runs
    (docs/flight.md "Not done": RMS e_l 0.37-0.41 m, max 0.96-1.56 m, RMS e_η 0.052 rad;
    lockstep 0.37 m / 0.71 m / 0.055 rad — C3's own transient at the turns) with ≈ 2× room."""
    out = tmp_path / "run"
    side = "formation.follower.setpoint={ range_m = 10.0, bearing_rad = 3.9269908169872414 }"
    args = ["simulate", str(config.resolve(ROVER_CFG)), "--via", "mavlink", "--speedup", "4",
            "--out", str(out), "--quiet", "--no-plots", "--set", side]  # fmt: skip
    for s in _rover_tables():
        args += ["--set", s]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete"
    f = summary["followers"]["follower"]
    print("side slot", {k: f[k] for k in f if k.startswith(("rms_", "max_abs_"))})
    assert f["rms_range_error_m"] <= 0.8 and f["max_abs_range_error_m"] <= 3.0
    assert f["rms_bearing_error_rad"] <= 0.1
    assert f["max_abs_cmd_speed_mps"] <= 5.0 and f["max_abs_cmd_turn_rate_rad_s"] <= 1.0


@pytest.mark.ardupilot
@pytest.mark.slow
@pytest.mark.skipif(not HAVE_BUILD, reason=f"{ENV_BIN} / {ENV_DEFAULTS} not set (no build)")
def test_real_ardurover_sitl_is_identified(tmp_path, capsys):
    """``uavform identify`` on a real ArduRover SITL (rover.parm): armed and held still in
    GUIDED, then step-tested about 2.5 m/s (no altitude channel) on the vehicle's clock.
    Bounds about what it measured (docs/flight.md, "Identifying a rover"): speed τ 0.30 s
    after 0.58-0.59 s, gain 1.03-1.06 (the ATC_ACCEL_MAX slew and the speed PID's overshoot, fitted
    first order), turn τ 0.02 s after 0.11 s, gain 0.93-0.96 (the turn-rate PID's P part at once,
    its I part over ~8 s: the step reaches 0.135 of 0.15 rad/s at once, then creeps)."""
    out = tmp_path / "id"
    args = ["identify", str(config.resolve(ROVER_CFG)), "--vehicle", "follower", "--via",
            "mavlink", "--speedup", "4", "--hold-s", "10", "--out", str(out), "--quiet",
            "--set", _rover_tables()[1]]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    from uavform.profile import from_toml

    p = from_toml((out / "profile.toml").read_text())
    assert p.source == "ardupilot-sitl:ardurover" and p.altitude is None
    assert 0.3 <= p.speed.dead_time_s <= 0.9 and 0.5 <= p.speed.tau_s + p.speed.dead_time_s <= 1.3
    assert p.speed.gain == pytest.approx(1.0, abs=0.1)  # 1.03 (20 s holds), 1.06 (10 s)
    assert 0.03 <= p.turn_rate.dead_time_s <= 0.3 and p.turn_rate.tau_s <= 0.3
    assert 0.85 <= p.turn_rate.gain <= 1.05
    assert p.speed.rms_error_mps < 0.15 and p.turn_rate.rms_error_rad_s < 0.01
