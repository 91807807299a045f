"""``uavform simulate --via mavlink`` with ``model = "jsbsim"`` vehicles: each a SITL
plane flying a JSBSim aircraft (``--model=jsbsim:AIRCRAFT``).  Figures on vehicle time
(the stepped clock), never wall time."""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os

import pytest

from sim.sitl import cli as sitl_cli
from tests.app.test_via_mavlink import sitl_children, wing_rows
from uavform.app import config
from uavform.app.cli import main
from uavform.app.sitl_process import sitl_argv

pytestmark = pytest.mark.jsbsim

CONFIG = "jsbsim/j3cub_c2_turns"
HOME = (-35.363262, 149.165237, 584.0)


@pytest.mark.parametrize("ideal", [False, True])
def test_a_jsbsim_vehicle_spawns_the_jsbsim_sitl_plane(ideal):
    """--model=jsbsim:J3Cub, firmware arduplane, the vehicle's initial state and limits; no
    holding-model settings (time constants, --ideal, bank limit); a command line the SITL
    accepts (its arguments parse, the Cub trims at --initial)."""
    sc = config.load(config.resolve(CONFIG))
    for v in sc.vehicles:
        argv = sitl_argv(v, 14550, 1, HOME, 10.0, ideal)
        assert argv[1:3] == ["-m", "sim.sitl"]
        assert "--model=jsbsim:J3Cub" in argv and "--firmware=arduplane" in argv
        assert "--airborne" in argv and "--hold-initial" in argv
        i = v.initial
        init = next(a for a in argv if a.startswith("--initial="))
        vals = [float(x) for x in init.split("=", 1)[1].split(",")]
        assert vals[:5] == [i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps]
        assert not any(
            a.startswith(("--time-constants", "--ideal", "--roll-limit-deg")) for a in argv
        ), argv
        parser = argparse.ArgumentParser()
        sitl_cli.add_arguments(parser)
        opts = sitl_cli._parse(parser.parse_args(argv[3:]))  # trims the Cub there
        cfg = opts.configs[0]
        assert (cfg.model, cfg.aircraft) == ("jsbsim", "J3Cub")
        assert cfg.initial.speed_mps == i.speed_mps and cfg.limits == v.limits


def test_what_the_sitl_cannot_fly_is_refused_naming_the_field(tmp_path, capsys):
    """A [wind] (the SITL flies in still air) or the vehicle's own autopilot gains or
    limits would be dropped: exit 2 naming them (sitl_argv refuses them; a SITL spawned
    before, for another vehicle, is stopped)."""
    for override, field in (
        ("wind={east_mps=5.0}", "wind"),
        ("vehicles.wing.jsbsim.gains={bank_p_per_rad=3.0}", "vehicles.wing.jsbsim.gains"),
        ("vehicles.leader.jsbsim.limits={bank_limit_rad=0.4}", "vehicles.leader.jsbsim.limits"),
    ):
        out = tmp_path / "o"
        rc = main(["simulate", CONFIG, "--via", "mavlink", "--clock", "stepped", "--quiet",
                   "--out", str(out), "--set", override])  # fmt: skip
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and field in err[0], err
        assert sitl_children(os.getpid()) == []


@pytest.mark.mavlink
@pytest.mark.slow
def test_jsbsim_formation_over_mavlink_converges(tmp_path):
    """§4.4.2 on two J3Cubs (C2, the bundled config, 240 s): every Cub a SITL process over
    MAVLink, stepped clock at speed-up 12 (≈ 22 s wall), the default (realistic) adapter
    settings: for a JSBSim vehicle the adapter takes the coordinated-turn hold by itself
    (turn gain 1, what a JSBSim aircraft flies; not ArduPlane's 0.75).  Lockstep: final
    0.0002 m / 0.00006 rad, ≤ 0.8 m / 0.003 rad over the last 40 s.  Measured over MAVLink
    (3 runs): final −0.008 m / −0.00001 rad, ≤ 0.7-1.1 m / 0.003-0.004 rad over the last
    40 s; |e_l(MAVLink) − e_l(lockstep)| ≤ 19-22 m in the transients (run to run: the
    adapter's re-send phase and its airspeed / ground-speed filter carry the bring-up's
    history into the run, and the Cub's speed-limited transients amplify it; the end state
    does not depend on it)."""
    out = tmp_path / "c2"
    rc = main(
        ["simulate", CONFIG, "--via", "mavlink", "--clock", "stepped", "--speedup", "12",
         "--no-plots", "--quiet", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    assert sitl_children(os.getpid()) == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["via"] == "mavlink" and summary["loop"]["clock"] == "stepped"
    assert summary["loop"]["ticks"] == 4801 and summary["loop"]["missed_ticks"] == 0
    for link in summary["links"].values():
        assert link["bad_packets"] == 0, link
    # the stepped run starts at the scenario's states (the SITLs reset and re-trimmed)
    assert all(v["offset_from_config_m"] < 0.05 for v in summary["initial_states"].values())

    rows = wing_rows(out)
    assert len(rows) == 4801
    # vehicle time keeps up with the ticks (0.05 s on 0.01 s physics steps)
    with open(out / "log.csv", encoding="utf-8") as fh:
        leader = [r for r in csv.DictReader(fh) if r["vehicle"] == "leader"][:201]
    travelled = sum(
        math.hypot(float(b["north_m"]) - float(a["north_m"]),
                   float(b["east_m"]) - float(a["east_m"]))
        for a, b in itertools.pairwise(leader)
    )  # fmt: skip
    assert travelled == pytest.approx(25.0 * 10.0, rel=0.01)  # 10 s at 25 m/s
    last = rows[-1]
    e_l, e_b = float(last["range_error_m"]), float(last["bearing_error_rad"])
    tail = [r for r in rows if float(r["t_s"]) >= 200.0]
    tail_l = max(abs(float(r["range_error_m"])) for r in tail)
    tail_b = max(abs(float(r["bearing_error_rad"])) for r in tail)
    print(f"final e_l {e_l:.3f} m, e_eta {e_b:.5f} rad; last 40 s {tail_l:.2f} m {tail_b:.4f} rad")
    assert abs(e_l) < 0.3 and abs(e_b) < 0.003, (e_l, e_b)
    assert tail_l < 5.0 and tail_b < 0.05, (tail_l, tail_b)
