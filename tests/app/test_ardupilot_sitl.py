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
from uavform.app.cli import main
from uavform.errors import InvalidValueError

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
    with (out / "log.csv").open() as f:
        w = [float(r["cmd_turn_rate_rad_s"]) for r in csv.DictReader(f)
             if r["vehicle"] == "wing" and float(r["t_s"]) >= METRICS_FROM_S]  # fmt: skip
    # no limit cycle: the turn command sits at its limit on < 5 % of the ticks
    assert sum(abs(x) >= 0.3 - 1e-9 for x in w) < 0.05 * len(w)
