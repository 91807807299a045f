"""``uavform fly`` and ``uavform agent``: a distributed fleet — one agent process per
vehicle, each with its own SITL child over MAVLink, leader state on real Zenoh sessions —
compared with the in-process runs; clean ends on Ctrl-C and on a dead agent."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from uavform.app import config
from uavform.app.cli import main
from uavform.app.runner import run

pytestmark = [pytest.mark.zenoh, pytest.mark.mavlink, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]


def descendants(root: int) -> list[int]:
    """Every process below ``root`` (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def fly(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "fly", *args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def read_until(stream, text: str) -> list[str]:
    """Lines of ``stream`` up to the first containing ``text`` (AssertionError at EOF)."""
    lines = []
    for line in stream:
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"{text!r} never came; got:\n{''.join(lines)}")


def test_c2_pair_on_a_stepped_fleet_converges_like_lockstep(tmp_path):
    out = tmp_path / "fly"
    rc = main(["fly", "thesis/ch4_c2_turns", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["via"] == "zenoh"
    assert s["steps"] == 4000  # 200 s at the MAVLink period 0.05 s
    with open(out / "log.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 4001
    assert [r["vehicle"] for r in rows[:4]] == ["leader", "wing", "leader", "wing"]
    # the reference: the same scenario in lockstep, on the holding model
    ref = run(config.load(config.resolve("thesis/ch4_c2_turns"))).followers["wing"]
    w = s["followers"]["wing"]
    assert abs(w["final_range_error_m"]) < 0.05 and abs(ref.final_range_error_m) < 0.05
    assert abs(w["final_bearing_error_rad"]) < 1e-3
    assert abs(w["min_range_m"] - ref.min_range_m) < 1.0
    assert w["control_energy"] == pytest.approx(ref.control_energy, rel=0.05)
    for vid, a in s["agents"].items():
        assert a["exit_code"] == 0 and a["status"] == "complete", vid
        assert a["loop"]["missed_ticks"] == 0 and a["loop"]["ticks"] == 4001
        assert a["zenoh"]["rejected"] == {}
    wing = s["agents"]["wing"]
    assert wing["zenoh"]["received"]["state"] == 4001  # one leader state per tick
    assert wing["loop"]["leader_state_age_s"]["max"] == 0.0  # stepped: the tick's own
    assert s["monitor_zenoh"]["received"]["log"] == 2 * 4001
    for vid in ("leader", "wing"):  # each agent's own outputs
        own = json.loads((out / "agents" / vid / "summary.json").read_text())
        assert own["agent"] == vid and own["status"] == "complete"


def _kill_tree_check(proc: subprocess.Popen, before: list[int]) -> None:
    assert before, "no agent processes were seen"
    for pid in before:
        assert gone(pid), f"pid {pid} outlived uavform fly"


def test_ctrl_c_ends_the_fleet_cleanly_with_what_was_logged(tmp_path):
    out = tmp_path / "fly"
    p = fly("thesis/ch4_c2_turns", "--clock", "stepped", "--speedup", "5", "--ideal",
            "--out", str(out), "--no-plots")  # fmt: skip
    try:
        read_until(p.stderr, "25%")
        tree = descendants(p.pid)
        assert len(tree) >= 4  # 2 agents + 2 SITLs
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    _kill_tree_check(p, tree)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted"
    with open(out / "log.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 2 * 1000  # at least 25 % of 4001 ticks of both vehicles
    assert {r["vehicle"] for r in rows} == {"leader", "wing"}


def test_a_killed_agent_ends_the_fleet_naming_the_vehicle(tmp_path):
    out = tmp_path / "fly"
    p = fly("thesis/ch4_c2_turns", "--clock", "stepped", "--speedup", "5", "--ideal",
            "--out", str(out), "--no-plots")  # fmt: skip
    try:
        read_until(p.stderr, "25%")
        tree = descendants(p.pid)
        leader_agent = next(
            pid for pid in tree
            if b"--vehicle=leader" in Path(f"/proc/{pid}/cmdline").read_bytes()
            and b"sim.sitl" not in Path(f"/proc/{pid}/cmdline").read_bytes()
        )  # fmt: skip
        os.kill(leader_agent, signal.SIGKILL)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1
    assert "vehicle leader: agent process exited with code -9" in err
    _kill_tree_check(p, tree)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"].startswith("failed: vehicle leader")
    assert s["agents"]["wing"]["status"] in ("terminated", "interrupted")


def test_agent_bad_input_exit_2_naming_the_option(capsys):
    assert main(["agent", "thesis/ch4_c2_turns", "--vehicle", "nobody"]) == 2
    assert "--vehicle" in capsys.readouterr().err
    assert main(["agent", "thesis/ch4_c2_turns", "--vehicle", "wing", "--zenoh-connect",
                 "localhost"]) == 2  # fmt: skip
    assert "zenoh.connect.0" in capsys.readouterr().err
    assert main(["fly", "thesis/ch4_c2_turns", "--speedup", "0"]) == 2
    assert "--speedup" in capsys.readouterr().err


def test_agent_without_a_fleet_clock_gives_up_cleanly(tmp_path, capsys):
    rc = main(["agent", "thesis/ch4_c2_turns", "--vehicle", "leader", "--ideal",
               "--start-timeout", "2", "--out", str(tmp_path / "a"), "--quiet"])  # fmt: skip
    assert rc == 1
    assert "no fleet clock" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()  # nothing was logged: no output directory


def test_fleet_as_clients_of_uavform_router(tmp_path):
    from bridges.zenoh import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "router", "--zenoh-listen", ep],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        read_until(router.stdout, "uavform router: listening on " + ep)
        out = tmp_path / "fly"
        rc = main(["fly", "thesis/ch4_c3_turns", "--clock", "stepped", "--speedup", "10",
                   "--ideal", "--zenoh-router", ep, "--set", "scenario.duration_s=20",
                   "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
        assert rc == 0
        s = json.loads((out / "summary.json").read_text())
        assert s["status"] == "complete" and s["steps"] == 400
        assert s["agents"]["wing"]["zenoh"]["received"]["state"] == 401
        router.send_signal(signal.SIGTERM)
        router.wait(timeout=20)
        assert router.returncode == 143
    finally:
        if router.poll() is None:
            router.kill()


def test_five_uav_chain_holds_its_shape(tmp_path):
    """Each follower is its own follower's leader: four Zenoh hops from leader to w4."""
    out = tmp_path / "fly"
    rc = main(["fly", "fleet/uav_chain5", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete"
    assert set(s["followers"]) == {"w1", "w2", "w3", "w4"}
    with open(out / "log.csv", encoding="utf-8") as fh:
        late = [r for r in csv.DictReader(fh) if float(r["t_s"]) >= 150.0]
    for vid, f in s["followers"].items():
        # w1, w2 settle as in lockstep; w3, w4 (3 and 4 hops down) keep an oscillation on the
        # SITL plane's GUIDED heading loop — the in-process MAVLink run shows the same.
        # Measured over the last 50 s (9 runs, 2026-12-17): w3 RMS 0.4-0.6 m / 0.008-0.009
        # rad, max ≤ 2.2 m / 0.031 rad; w4 RMS 3.6-4.0 m / 0.069-0.077 rad, but its max
        # depends on the oscillation's phase: 6.2-11.0 m / 0.17-0.33 rad.  So w4 is bounded
        # by its RMS (1/10 of the 60 m slot) and its max by a quarter of the slot: held, not lost
        if vid in ("w1", "w2"):
            assert abs(f["final_range_error_m"]) < 0.05, vid
            assert abs(f["final_bearing_error_rad"]) < 0.005, vid
        else:
            mine = [r for r in late if r["vehicle"] == vid]
            el = [float(r["range_error_m"]) for r in mine]
            eb = [float(r["bearing_error_rad"]) for r in mine]
            rms_m, rms_rad = (math.sqrt(sum(x * x for x in e) / len(e)) for e in (el, eb))
            if vid == "w3":
                assert max(map(abs, el)) < 6.0 and max(map(abs, eb)) < 0.1, vid
            else:
                assert rms_m < 6.0 and rms_rad < 0.12, vid
                assert max(map(abs, el)) < 15.0 and max(map(abs, eb)) < 0.5, vid
        assert f["min_range_m"] > 40.0, vid
        assert s["agents"][vid]["zenoh"]["received"]["state"] == 4001, vid


def _wing_rows(out: Path) -> list[dict[str, str]]:
    with open(out / "log.csv", encoding="utf-8") as fh:
        return [r for r in csv.DictReader(fh) if r["vehicle"] == "wing"]


def test_degraded_link_hands_over_to_c3_and_back_and_a_cut_to_the_failsafe(tmp_path):
    """50 % drop + 200 ms delay on the leader link from 60 to 90 s (the leader turns at
    60-75 s), then a 6 s cut at 150 s: C3 takes over and C2 returns when the link heals;
    the cut leads to the failsafe after lost_timeout_s and a rejoin through C3."""
    out = tmp_path / "fly"
    rc = main(["fly", "fleet/c2_pair", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--set", 'formation.wing.fallback={type="C3"}',
               "--link-fault", "wing:drop=0.5,delay=0.2,from=60,to=90,cut=150-156",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    wing = s["followers"]["wing"]
    assert wing["events"] == {"link_degraded": 3, "link_primary": 2, "link_lost": 1}
    sw = json.loads((out / "agents" / "wing" / "summary.json").read_text())["supervision"]
    seq = [(round(x["t_s"], 2), x["to"]) for x in sw["wing"]]
    assert [m for _, m in seq] == ["degraded", "primary", "degraded", "lost", "degraded",
                                   "primary"]  # fmt: skip
    t = dict(enumerate(t for t, _ in seq))
    assert 60.0 <= t[0] < 61.0  # within a second of the fault
    assert 90.0 <= t[1] < 100.0  # back to C2 once the link is good for 2 s
    assert t[3] == pytest.approx(152.0, abs=0.1)  # lost 2 s into the cut
    assert t[4] == pytest.approx(156.0, abs=0.1)  # rejoined when states came back
    faulted = s["agents"]["wing"]["zenoh"]["faulted"]
    assert faulted["cut"] == 120 and 0.4 < faulted["dropped"] / 600 < 0.6
    rows = _wing_rows(out)
    window = [r for r in rows if 60.0 <= float(r["t_s"]) <= 95.0]
    # measured: 4.1 m / 0.054 rad with C3 taking over (C2 on the dead-reckoned states
    # alone: 3.8 m / 0.046 rad; no fault: 1.1 m / 0.010 rad over the same turn)
    assert max(abs(float(r["range_error_m"])) for r in window) < 6.0
    assert max(abs(float(r["bearing_error_rad"])) for r in window) < 0.08
    lost = [r for r in rows if 152.1 <= float(r["t_s"]) < 155.95]
    assert lost and all(float(r["cmd_turn_rate_rad_s"]) == 0.0 for r in lost)  # heading held
    assert len({r["cmd_speed_mps"] for r in lost}) == 1  # the last speed kept
    for r in rows:  # never NaN or out of limits, through every switch
        v, w = float(r["cmd_speed_mps"]), float(r["cmd_turn_rate_rad_s"])
        assert 12.0 <= v <= 35.0 and abs(w) <= 0.5
    assert abs(wing["final_range_error_m"]) < 0.05 and abs(wing["final_bearing_error_rad"]) < 1e-3


def test_leader_agent_killed_follower_flies_its_failsafe(tmp_path):
    out = tmp_path / "fly"
    rc = main(["fly", "fleet/c2_pair", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--set", "scenario.duration_s=40", "--kill-agent", "leader@20", "--keep-going",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and "leader" in s["lost_agents"]
    sw = json.loads((out / "agents" / "wing" / "summary.json").read_text())["supervision"]
    lost = [x for x in sw["wing"] if x["to"] == "lost"]
    assert len(lost) == 1
    # the liveliness token goes with the process: lost well within lost_timeout_s (2 s)
    assert 20.0 <= lost[0]["t_s"] <= 22.0
    rows = _wing_rows(out)
    assert float(rows[-1]["t_s"]) == pytest.approx(40.0)  # the follower flew on to the end
    after = [r for r in rows if float(r["t_s"]) > lost[0]["t_s"]]
    assert after and all(float(r["cmd_turn_rate_rad_s"]) == 0.0 for r in after)
    assert all(12.0 <= float(r["cmd_speed_mps"]) <= 35.0 for r in after)


def test_formation_change_over_zenoh_is_adopted_at_its_stated_time(tmp_path):
    """§7.3.1 runtime reconfiguration: new (l, η) published on uavform/<fleet>/formation
    before the start, adopted by the follower at fleet time 100 s."""
    out = tmp_path / "fly"
    rc = main(["fly", "fleet/c2_pair", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--set", "scenario.duration_s=160", "--formation-change", "100:wing=60,3.5",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    rows = _wing_rows(out)
    before = next(r for r in rows if float(r["t_s"]) == pytest.approx(99.95))
    at = next(r for r in rows if float(r["t_s"]) == pytest.approx(100.0))
    # the errors are against the set point in force: 100 m / 5π/4 before, 60 m / 3.5 from 100 s
    assert float(before["range_m"]) + float(before["range_error_m"]) == pytest.approx(100.0)
    assert float(at["range_m"]) + float(at["range_error_m"]) == pytest.approx(60.0)
    last = rows[-1]
    assert float(last["range_m"]) == pytest.approx(60.0, abs=0.1)
    assert float(last["bearing_rad"]) == pytest.approx(3.5, abs=0.005)
    s = json.loads((out / "summary.json").read_text())
    assert s["agents"]["wing"]["zenoh"]["received"]["formation"] == 1


def test_bad_formation_change_and_fault_options_exit_2(capsys):
    for args, field in (
        (["--formation-change", "100:wing=60,0.5"], "bearing_rad"),
        (["--formation-change", "100:leader=60,3.5"], "--formation-change"),
        (["--formation-change", "x"], "--formation-change"),
        (["--link-fault", "wing:drop=3"], "drop"),
        (["--link-fault", "ghost:drop=0.1"], "--link-fault"),
        (["--kill-agent", "leader"], "--kill-agent"),
    ):
        assert main(["fly", "fleet/c2_pair", "--quiet", *args]) == 2, args
        assert field in capsys.readouterr().err, args


def test_successor_flies_the_lost_leaders_schedule(tmp_path):
    """The leader's agent is killed at 20 s; the wing, configured as its successor, flies
    the leader's schedule in its place (the 0.1 rad/s turn at 30-45 s) instead of holding."""
    out = tmp_path / "fly"
    rc = main(["fly", "fleet/c2_pair", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--set", "scenario.duration_s=50", "--set", "formation.wing.successor=true",
               "--kill-agent", "leader@20", "--keep-going",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["followers"]["wing"]["events"]["successor"] == 1
    rows = _wing_rows(out)
    turn = [r for r in rows if 30.0 <= float(r["t_s"]) < 45.0]
    after = [r for r in rows if float(r["t_s"]) >= 45.0]
    assert all(float(r["cmd_turn_rate_rad_s"]) == pytest.approx(0.1) for r in turn)
    assert all(float(r["cmd_speed_mps"]) == pytest.approx(17.5) for r in turn + after)
    assert all(float(r["cmd_turn_rate_rad_s"]) == 0.0 for r in after)


def test_successor_only_for_a_root_leaders_follower(capsys):
    assert main(["simulate", "fleet/uav_chain5", "--set", "formation.w2.successor=true",
                 "--quiet"]) == 2  # fmt: skip
    assert "formation.w2.successor" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["fleet/ugv_reconfiguration3", "fleet/ugv_triangle6"])
def test_ugv_fleets_fly_like_lockstep(tmp_path, name):
    """§7.3.1 (FSC-MPC chain r1→r2→r3, set points changed at 15 and 30 s) and the six-UGV
    triangle of the dual-mode MPC (its plans carried in the Zenoh states): every follower
    ends within 5 cm / 0.01 rad of where lockstep puts it (measured: < 1 cm)."""
    out = tmp_path / "fly"
    rc = main(["fly", name, "--clock", "stepped", "--speedup", "10", "--ideal",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    ref = run(config.load(config.resolve(name))).followers
    assert set(s["followers"]) == set(ref)
    for vid, f in s["followers"].items():
        assert abs(f["final_range_error_m"] - ref[vid].final_range_error_m) < 0.05, vid
        assert abs(f["final_bearing_error_rad"] - ref[vid].final_bearing_error_rad) < 0.01, vid


SHAPED_TURN = [
    "vehicles.1.shaping={ max_turn_accel_rad_s2 = 0.05 }",
    "vehicles.1.schedule=[{ t_s = 0.0, speed_mps = 20.0, turn_rate_rad_s = 0.0 }, "
    "{ t_s = 3.0, speed_mps = 20.0, turn_rate_rad_s = 0.15 }, "
    "{ t_s = 9.0, speed_mps = 20.0, turn_rate_rad_s = 0.0 }]",
]


def test_a_shaped_leaders_plan_reaches_its_dmpc_followers_over_zenoh(tmp_path):
    """The six-UGV triangle with its scripted leader turning, shaped (0.15 rad/s reached at
    0.05 rad/s²): its agent publishes the commands it will send in its Zenoh states, and
    the DMPC followers' commands through the turn (2.5-10 s) are lockstep's to an RMS
    measured at 0.003-0.004 rad/s — where the schedule's steps would have put them 0.024-
    0.037 rad/s off (lockstep with the schedule as the plan, before the plan was shaped)."""
    out = tmp_path / "fly"
    sets = [a for s in SHAPED_TURN for a in ("--set", s)]
    rc = main(["fly", "fleet/ugv_triangle6", "--clock", "stepped", "--speedup", "10",
               "--ideal", "--out", str(out), "--no-plots", "--quiet", *sets])  # fmt: skip
    assert rc == 0
    ref = run(config.load(config.resolve("fleet/ugv_triangle6"), SHAPED_TURN)).rows
    with open(out / "log.csv", encoding="utf-8") as fh:
        flown = list(csv.DictReader(fh))
    for vid in ("2", "3"):
        want = {round(r[0], 3): r[9] for r in ref if r[1] == vid and 2.5 <= r[0] <= 10.0}
        got = {
            round(float(r["t_s"]), 3): float(r["cmd_turn_rate_rad_s"])
            for r in flown
            if r["vehicle"] == vid and round(float(r["t_s"]), 3) in want
        }
        assert got.keys() == want.keys()
        rms = math.sqrt(sum((got[t] - w) ** 2 for t, w in want.items()) / len(want))
        assert rms < 0.012, (vid, rms)


def test_c3_pair_distributed_equals_the_in_process_mavlink_run(tmp_path):
    """§4.4.3 (C3, leader pose only): the fleet of agent processes over Zenoh flies what one
    process flies over MAVLink on the same stepped SITLs — the transport adds nothing
    (measured over 200 s on a quiet machine: both end at −1.1054371 m / 0.0140260 rad;
    lockstep on the holding model 0.17 m / 0.0034 rad: the gap is C3 differencing the
    SITL's telemetry)."""
    from uavform.app.mavlink_run import MavlinkRunOptions, run_mavlink

    sets = ["scenario.duration_s=60"]
    out = tmp_path / "fly"
    rc = main(["fly", "fleet/c3_pair", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--set", sets[0], "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    fly = json.loads((out / "summary.json").read_text())["followers"]["wing"]
    sc = config.load(config.resolve("fleet/c3_pair"), sets)
    mav = run_mavlink(
        sc, MavlinkRunOptions(speedup=10.0, realistic=False, clock="stepped")
    ).followers["wing"]
    # identical to 1e-6 on a quiet machine; with both cores busy the two stepped runs have
    # been seen to part by millimetres (5.7 mm in the minimum range): a wall-clock
    # dependence left in the stepped MAVLink path, not in the transport (docs/zenoh.md)
    assert fly["final_range_error_m"] == pytest.approx(mav.final_range_error_m, abs=0.05)
    assert fly["final_bearing_error_rad"] == pytest.approx(mav.final_bearing_error_rad, abs=5e-4)
    assert fly["min_range_m"] == pytest.approx(mav.min_range_m, abs=0.05)


def test_a_sibling_reattaches_to_the_successor(tmp_path):
    """A V of three: the leader's agent killed at 60 s; "left" (its successor) flies the
    leader's schedule, "right" re-attaches to "left" in its own slot re-expressed about it
    (60 m at 3π/4 and 60 m at 5π/4 about the leader → 84.85 m at π/2 about "left")."""
    out = tmp_path / "fly"
    rc = main(["fly", "fleet/uav_vee3", "--clock", "stepped", "--speedup", "10", "--ideal",
               "--kill-agent", "leader@60", "--keep-going",
               "--out", str(out), "--no-plots", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["followers"]["left"]["events"] == {"link_lost": 1, "successor": 1}
    assert s["followers"]["right"]["events"] == {"link_lost": 1, "reattached": 1}
    sw = json.loads((out / "agents" / "right" / "summary.json").read_text())["supervision"]
    assert [x["to"] for x in sw["right"]] == ["lost", "reattached"]
    assert 60.0 <= sw["right"][1]["t_s"] <= 61.0
    with open(out / "log.csv", encoding="utf-8") as fh:
        right = [r for r in csv.DictReader(fh) if r["vehicle"] == "right"]
    last = right[-1]
    assert last["leader"] == "left"
    assert float(last["range_m"]) == pytest.approx(60.0 * math.sqrt(2.0), abs=0.1)
    assert float(last["bearing_rad"]) == pytest.approx(math.pi / 2, abs=0.005)


def test_monitor_keeps_the_rows_of_ticks_a_realtime_agent_skipped(tmp_path):
    """A real-time agent may skip a tick: the monitor still logs every row it got, in tick
    then fleet order, and the run's steps are the last tick logged (not the last complete)."""
    from bridges.zenoh.payload import SCHEMA_VERSION, LogMsg
    from uavform.app.agent import LOG_COLUMNS
    from uavform.app.fly import FlyOptions, Monitor, fly_result

    sc = config.load(config.resolve("fleet/c2_pair"))
    rows: list = []
    mon = Monitor(sc, sc.dt_s, rows)
    blank = ("",) * (len(LOG_COLUMNS) - 2)
    for vid, ticks in (("wing", (0, 1, 3)), ("leader", (0, 1, 2, 3))):
        for k in ticks:
            mon.on_log(LogMsg(SCHEMA_VERSION, "f", vid, k, k, (k * sc.dt_s, vid, *blank)))
    assert mon.complete_ticks == 2 and len(rows) == 4  # ticks 0 and 1, both vehicles
    mon.flush()
    assert [(r[1], round(r[0] / sc.dt_s)) for r in rows[4:]] == [
        ("leader", 2), ("leader", 3), ("wing", 3)]  # fmt: skip
    res = fly_result(sc, rows, tmp_path, {"monitor": mon}, FlyOptions(), "f", "complete")
    assert res.steps == 3
