"""Formations on JSBSim aircraft through ``uavform simulate`` (configs/jsbsim), and the
JSBSim-specific bad input: refused with exit 2 before any simulation time is spent."""

from __future__ import annotations

import csv
import json

import pytest

from uavform.app import config
from uavform.app.cli import main

pytestmark = pytest.mark.jsbsim

CFG = config.resolve("jsbsim/j3cub_c2_turns")


#: (config, final |e_l| m, final |e_η| rad, from t_s on: max |e_l| m, max |e_η| rad): bounds
#: set with margin over the measured (docs/jsbsim.md).  C1 and C2 from 120 s: their
#: acquisition (the follower climbs 100 m at full power and cannot accelerate meanwhile)
#: ends at 95-115 s depending on details — a 1 m change of the follower's start moves C2's
#: max |e_l| after 100 s between 0.8 and 24 m, on the autopilot before and after its inner
#: loops moved into JSBSim alike — whereas from 120 s on the runs agree (C1 0.6-2.9 m /
#: 0.010-0.041 rad, C2 0.8-1.4 m / 0.010-0.012 rad over starts ±1-2 m); C3 from 100 s
#: (3.1-3.7 m / 0.064-0.076 rad), final C1/C2 0.00 m / 0.0002 rad, C3 2.2 m / 0.046 rad
FORMATIONS = [
    ("jsbsim/j3cub_c1_turns", 0.5, 0.005, 120.0, 6.0, 0.06),
    ("jsbsim/j3cub_c2_turns", 0.5, 0.005, 120.0, 2.5, 0.025),
    ("jsbsim/j3cub_c3_turns", 4.0, 0.08, 100.0, 8.0, 0.12),
]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "fl", "fb", "t_s", "ml", "mb"), FORMATIONS, ids=[f[0] for f in FORMATIONS]
)
def test_formation_on_jsbsim(tmp_path, name, fl, fb, t_s, ml, mb):
    """§4.4's controllers on two J3Cubs (scaled turns, shaped leader, governor, dead-time
    compensation: docs/jsbsim.md): the follower acquires the slot, holds it through the
    turns after its acquisition and ends in it; its commands stay within its limits."""
    out = tmp_path / "run"
    cfg = str(config.resolve(name))
    assert main(["simulate", cfg, "--out", str(out), "--quiet", "--no-plots"]) == 0
    wing = json.loads((out / "summary.json").read_text())["followers"]["wing"]
    assert abs(wing["final_range_error_m"]) < fl
    assert abs(wing["final_bearing_error_rad"]) < fb
    with (out / "log.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["vehicle"] == "wing"]
    late = [r for r in rows if float(r["t_s"]) > t_s]
    assert max(abs(float(r["range_error_m"])) for r in late) < ml
    assert max(abs(float(r["bearing_error_rad"])) for r in late) < mb
    assert all(20.0 <= float(r["cmd_speed_mps"]) <= 35.0 for r in rows)
    assert all(abs(float(r["cmd_turn_rate_rad_s"])) <= 0.2 + 1e-12 for r in rows)


@pytest.mark.slow
def test_c2_formation_in_a_steady_crosswind(tmp_path):
    """A 5 m/s wind from the west (across the first leg): the ground-referenced holds fly
    the formation almost as in still air (docs/jsbsim.md has the measured figures)."""
    out = tmp_path / "run"
    args = ["--set", "wind.east_mps=5.0", "--out", str(out), "--quiet", "--no-plots"]
    assert main(["simulate", str(CFG), *args]) == 0
    with (out / "log.csv").open() as f:
        late = [r for r in csv.DictReader(f) if r["vehicle"] == "wing" and float(r["t_s"]) > 100]
    assert max(abs(float(r["range_error_m"])) for r in late) < 8.0
    assert max(abs(float(r["bearing_error_rad"])) for r in late) < 0.1


BAD = [
    ("unknown aircraft", ["--set", "vehicles.wing.jsbsim.aircraft=Spitfire"],
     "vehicles.wing.jsbsim.aircraft"),
    ("below stall", ["--set", "vehicles.wing.initial.speed_mps=15.0",
                     "--set", "vehicles.wing.limits.min_speed_mps=12.0"],
     "vehicles.wing.initial.speed_mps"),
    ("fdm rate", ["--set", "vehicles.wing.jsbsim.min_fdm_rate_hz=20.0"],
     "vehicles.wing.jsbsim.min_fdm_rate_hz"),
    ("bad gain", ["--set", "vehicles.wing.jsbsim.gains.bank_p_per_rad=-1.0"],
     "vehicles.wing.jsbsim.gains.bank_p_per_rad"),
    ("unknown gain", ["--set", "vehicles.wing.jsbsim.gains.bank_gain=1.0"],
     "vehicles.wing.jsbsim.gains.bank_gain"),
    ("bad model", ["--set", "vehicles.wing.model=xplane"], "vehicles.wing.model"),
    ("air start", ["--set", "vehicles.wing.initial.alt_m=5.0"], "vehicles.wing.initial.alt_m"),
    ("wind", ["--set", "wind.north_mps=50.0"], "wind"),
    ("turbulence", ["--set", "wind.turbulence=storm"], "wind.turbulence"),
]  # fmt: skip


@pytest.mark.parametrize(("what", "args", "field"), BAD, ids=[b[0] for b in BAD])
def test_bad_jsbsim_input_exit_2_before_any_output(tmp_path, capsys, what, args, field):
    out = tmp_path / "run"
    code = main(["simulate", str(CFG), "--out", str(out), "--quiet", *args])
    assert code == 2, what
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("uavform: error: ") and field in err, err
    assert not out.exists()


def test_untrimmable_aircraft_exit_2_names_the_speed(tmp_path, capsys):
    """A speed the airframe cannot be trimmed at (below its stall, the floor lowered by the
    user) fails at bring-up with the trim's message, before the run starts."""
    out = tmp_path / "run"
    args = ["--set", "vehicles.wing.initial.speed_mps=13.0",
            "--set", "vehicles.wing.limits.min_speed_mps=12.0",
            "--set", "vehicles.wing.jsbsim.limits.min_airspeed_mps=12.0"]  # fmt: skip
    code = main(["simulate", str(CFG), "--out", str(out), "--quiet", *args])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "vehicles.wing.initial.speed_mps" in err and "trimmed" in err, err


def test_wind_on_a_scenario_without_jsbsim_is_refused():
    data = config.load_dict(config.resolve("thesis/ch4_c2_turns"))
    data["wind"] = {"east_mps": 5.0}
    with pytest.raises(config.ConfigError) as err:
        config.scenario_from_dict(data)
    assert err.value.field == "wind"


def test_jsbsim_table_needs_the_jsbsim_model():
    data = config.load_dict(CFG)
    data["vehicles"][1]["model"] = "holding"
    with pytest.raises(config.ConfigError) as err:
        config.scenario_from_dict(data)
    assert err.value.field == "vehicles.wing.jsbsim"


def test_jsbsim_runs_write_the_airframe_log_and_plot(tmp_path, capsys):
    """airframe.csv (attitude, air data, surfaces per JSBSim vehicle per tick) and
    airframe.png beside the usual outputs; JSBSim's banner stays off stdout."""
    out = tmp_path / "run"
    args = ["--set", "scenario.duration_s=2.0", "--out", str(out), "--quiet"]
    assert main(["simulate", str(CFG), *args]) == 0
    assert "JSBSim" not in capsys.readouterr().out
    with (out / "airframe.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == [
        "t_s", "vehicle", "alt_m", "roll_rad", "pitch_rad", "airspeed_mps", "throttle",
        "aileron", "elevator", "rudder",
    ]  # fmt: skip
    assert {r["vehicle"] for r in rows} == {"leader", "wing"}
    assert len(rows) == 2 * (round(2.0 / 0.05) + 1)
    assert all(0.0 <= float(r["throttle"]) <= 1.0 for r in rows)
    assert (out / "airframe.png").stat().st_size > 10_000


def test_first_order_runs_have_no_airframe_log(tmp_path):
    out = tmp_path / "run"
    cfg = str(config.resolve("thesis/ch4_c2_turns"))
    args = ["--set", "scenario.duration_s=1.0", "--out", str(out), "--quiet", "--no-plots"]
    assert main(["simulate", cfg, *args]) == 0
    assert not (out / "airframe.csv").exists()
