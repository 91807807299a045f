"""``uavform simulate --via mavlink``: every vehicle a SITL process over real MAVLink on
loopback, the same agents as lockstep; external vehicles; clean shutdown."""

from __future__ import annotations

import csv
import dataclasses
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
from uavform.app.fleet import FleetRun
from uavform.app.mavlink_run import (
    MIN_CONTROL_PERIOD_S,
    MavlinkRunOptions,
    effective_scenario,
    extrapolate,
    run_mavlink,
)
from uavform.app.runner import run
from uavform.errors import InvalidValueError, UavformError
from uavform.types import VehicleState

REPO = Path(__file__).resolve().parents[2]
C2_SHORT = [
    "scenario.duration_s=40",
    "scenario.control_period_s=0.1",
]


# ------------------------------------------------------------------------------------------
# helpers


def sitl_children(parent: int) -> list[int]:
    """pids of the ``sim.sitl`` processes whose parent is ``parent`` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and b"sim.sitl" in cmd:
            out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wing_rows(out: Path) -> list[dict[str, str]]:
    with open(out / "log.csv", encoding="utf-8") as fh:
        return [r for r in csv.DictReader(fh) if r["vehicle"] == "wing"]


# ------------------------------------------------------------------------------------------
# pure parts


def _rk4_pose(st: VehicleState, tau: float, n: int = 4000) -> list[float]:
    """(north, east, heading) of (4.2) with V̇, ω̇ constant after ``tau``, by RK4."""
    x = [st.north_m, st.east_m, st.heading_rad]
    h = tau / n

    def f(t, x):
        v = st.speed_mps + st.speed_rate_mps2 * t
        w = st.turn_rate_rad_s + st.turn_accel_rad_s2 * t
        return [v * math.cos(x[2]), v * math.sin(x[2]), w]

    for i in range(n):
        t = i * h
        k1 = f(t, x)
        k2 = f(t + h / 2, [a + h / 2 * b for a, b in zip(x, k1, strict=True)])
        k3 = f(t + h / 2, [a + h / 2 * b for a, b in zip(x, k2, strict=True)])
        k4 = f(t + h, [a + h * b for a, b in zip(x, k3, strict=True)])
        x = [
            a + h / 6 * (b + 2 * c + 2 * d + e)
            for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)
        ]
    return x


def test_extrapolate_follows_the_kinematics():
    """The arc at the mean turn rate against (4.2) integrated finely: heading exact, the
    position error third order in the age (V·ω̇·τ³/12)."""
    st = VehicleState(0.0, 10.0, -5.0, 100.0, 2.9, 20.0, 0.3, 1.5, 0.8, -0.2)
    errs = []
    for tau in (0.4, 0.1):
        x = _rk4_pose(st, tau)
        e = extrapolate(st, tau, 7.0)
        errs.append(math.hypot(e.north_m - x[0], e.east_m - x[1]))
        assert math.isclose(e.heading_rad, x[2], abs_tol=1e-12)
        assert math.isclose(e.speed_mps, 20.0 + 0.8 * tau)
        assert math.isclose(e.alt_m, 100.0 + 1.5 * tau)
        assert e.t_s == 7.0
    bound = 20.0 * 0.2 * 0.4**3 / 12.0
    assert 0.5 * bound < errs[0] < 1.5 * bound, errs
    assert 40.0 < errs[0] / errs[1] < 90.0  # ≈ 4³
    # constant V, ω: exact arc
    st0 = dataclasses.replace(st, speed_rate_mps2=0.0, turn_accel_rad_s2=0.0)
    e0 = extrapolate(st0, math.pi / 0.3, 0.0)  # half a circle of radius V/ω
    r = 20.0 / 0.3
    assert math.isclose(e0.north_m - st.north_m, 2 * r * -math.sin(2.9), abs_tol=1e-9)
    assert math.isclose(e0.east_m - st.east_m, 2 * r * math.cos(2.9), abs_tol=1e-9)


def test_control_period_below_mavlink_rate_is_raised():
    sc = config.load(config.resolve("ch4_c2_turns"))  # δT = 0.01 s
    eff, note = effective_scenario(sc)
    assert sc.dt_s == 0.01 and eff.dt_s == MIN_CONTROL_PERIOD_S and "raised" in note
    assert eff.followers[0].controller.period_s == pytest.approx(MIN_CONTROL_PERIOD_S)
    same, none = effective_scenario(config.load(config.resolve("ch4_c2_turns"), C2_SHORT))
    assert none is None and same.dt_s == 0.1


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ('{url = "udpout:127.0.0.1:14550", firmware = "arduplane", bogus = 1}', "mavlink.bogus"),
        ('{url = "udpout:127.0.0.1:14550", firmware = "ardurover"}', "mavlink.firmware"),
        ('{url = "udpout:127.0.0.1:14550", firmware = "betaflight"}', "mavlink.firmware"),
        ('{url = "http://x", firmware = "arduplane"}', "mavlink.url"),
        ('{firmware = "arduplane"}', "mavlink.url"),
        ('{url = "udpin:0.0.0.0:14550", firmware = "arduplane", sysid = 300}', "mavlink.sysid"),
    ],
)
def test_bad_mavlink_table_exits_2_naming_the_field(table, field, tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(
        ["simulate", "ch4_c2_turns", "--via", "mavlink", "--out", str(out),
         "--set", f"vehicles.wing.mavlink={table}"]
    )  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert f"vehicles.wing.{field}" in err[0] and "allowed" in err[0]
    assert not out.exists()


def test_lockstep_ignores_the_mavlink_table():
    sc = config.load(
        config.resolve("ch4_c2_turns"),
        [*C2_SHORT, 'vehicles.wing.mavlink={url = "udpin:0.0.0.0:14550", firmware = "arduplane"}'],
    )
    assert sc.vehicle("wing").mavlink.firmware == "arduplane"
    base = run(config.load(config.resolve("ch4_c2_turns"), C2_SHORT))
    assert run(sc).rows == base.rows


def test_bad_options_exit_2(tmp_path, capsys):
    out = tmp_path / "o"
    for argv, name in (
        (["--via", "mavlink", "--speedup", "0"], "--speedup"),
        (["--via", "mavlink", "--speedup", "x"], "--speedup"),
        (["--via", "mavlink", "--home", "1,2"], "--home"),
        (["--speedup", "5"], "--speedup"),  # lockstep
    ):
        rc = main(["simulate", "ch4_c2_turns", "--out", str(out), *argv])
        assert rc == 2 and name in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(InvalidValueError, match="--speedup"):  # 0.05 s / 100 < 4 ms
        run_mavlink(config.load(config.resolve("ch4_c2_turns")), MavlinkRunOptions(speedup=100.0))


# ------------------------------------------------------------------------------------------
# real MAVLink


def _run_c2(out: Path, clock: str) -> dict:
    rc = main(
        ["simulate", "ch4_c2_turns", "--via", "mavlink", "--ideal", "--speedup", "10",
         "--clock", clock, "--out", str(out), *[a for s in C2_SHORT for a in ("--set", s)]]
    )  # fmt: skip
    assert rc == 0
    assert sitl_children(os.getpid()) == []  # every SITL stopped and reaped
    for name in ("log.csv", "summary.json", "trajectories.png", "errors.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["via"] == "mavlink" and summary["speedup"] == 10.0
    assert summary["control_period_s"] == 0.1 and summary["plant"] == "ideal"
    assert summary["loop"]["clock"] == clock
    links = summary["links"]
    assert links["leader"]["sysid"] != links["wing"]["sysid"]
    return summary


@pytest.mark.mavlink
def test_c2_over_mavlink_converges_like_lockstep(tmp_path, capsys):
    """§4.4.2 shortened to 40 s, δT = 0.1 s, ideal plant, speed-up 10, on the stepped
    clock: every figure below is vehicle time, whatever the machine's load."""
    out = tmp_path / "c2"
    summary = _run_c2(out, "stepped")
    assert summary["loop"]["missed_ticks"] == 0 and summary["loop"]["ticks"] == 401
    for link in summary["links"].values():
        # telemetry per vehicle second: GLOBAL_POSITION_INT and LOCAL_POSITION_NED at 25 Hz
        assert link["bad_packets"] == 0 and link["state_rate_hz"] > 45, link
        assert link["max_state_age_s"] <= 0.04 + 1e-9, link  # one telemetry period

    rows = wing_rows(out)
    assert len(rows) == 401
    tail = [r for r in rows if float(r["t_s"]) >= 15.0]
    e_l = max(abs(float(r["range_error_m"])) for r in tail)
    e_b = max(abs(float(r["bearing_error_rad"])) for r in tail)
    # measured: ≤ 1.5 m, ≤ 0.014 rad, at the onset of the leader's turn at 30 s; lockstep with
    # the same δT: 1.06 m, 0.0067 rad at the same instant.  Over MAVLink C2's feed-forward of
    # the leader's V̇, ω̇ comes from filtered differences of 25 Hz telemetry
    # (bridges.mavlink.telemetry); between transients ≈ 0.05 m, 0.001 rad
    assert e_l < 3.0 and e_b < 0.03, (e_l, e_b)
    last = rows[-1]
    assert abs(float(last["range_error_m"])) < 0.5
    assert abs(float(last["bearing_error_rad"])) < 0.005

    # lockstep from the states the MAVLink vehicles really had at t = 0
    init = summary["initial_states"]
    sets = [
        f"vehicles.{vid}.initial.{k}={v[k]!r}"
        for vid, v in init.items()
        for k in ("north_m", "east_m", "heading_rad", "speed_mps")
    ]
    ls = run(config.load(config.resolve("ch4_c2_turns"), [*C2_SHORT, *sets]))
    ls_rows = {round(r[0], 6): r for r in ls.rows if r[1] == "wing"}
    d_l = [abs(float(r["range_error_m"]) - ls_rows[round(float(r["t_s"]), 6)][14]) for r in rows]
    # the transient (50 m initial range error) agrees to within a few metres
    assert max(d_l) < 5.0, max(d_l)
    print("max |e_l(mavlink) - e_l(lockstep)|", max(d_l), "tail", e_l, e_b)


@pytest.mark.mavlink
@pytest.mark.realtime
def test_c2_over_mavlink_in_real_time(tmp_path):
    """The same run on the real-time clock: ticks paced at δT / 10, states dead-reckoned
    over their wall-clock age.  Its figures depend on the machine keeping up (a quiet
    machine: 0-4 missed ticks of 401, start within 15 m of the config, within 5 m of
    lockstep); deselected by default, run with ``pytest -m realtime``."""
    out = tmp_path / "c2rt"
    summary = _run_c2(out, "realtime")
    assert summary["loop"]["missed_ticks"] <= 10  # of 401
    for link in summary["links"].values():
        assert link["bad_packets"] == 0 and link["state_rate_hz"] > 20, link
    assert all(v["offset_from_config_m"] < 15.0 for v in summary["initial_states"].values())
    rows = wing_rows(out)
    assert len(rows) == 401 - summary["loop"]["missed_ticks"]
    assert abs(float(rows[-1]["range_error_m"])) < 0.5
    assert abs(float(rows[-1]["bearing_error_rad"])) < 0.005


@pytest.mark.mavlink
def test_external_vehicle_is_brought_up_from_the_ground(tmp_path):
    """The follower is an external ArduPlane SITL (disarmed on the ground, pre-arm delay):
    the run arms it, takes off, switches to GUIDED and starts from where it really is."""
    sitl = pytest.importorskip("sim.sitl")
    from uavform.app.mavlink_run import DEFAULT_HOME

    cfg = sitl.SitlConfig(
        model="holding",
        firmware=sitl.Firmware.ARDUPLANE,
        home=sitl.GeoPoint(*DEFAULT_HOME),
        port=0,
        # 4× (not 10×): an external vehicle runs on the real-time clock, whose 25 ms ticks a
        # loaded CI machine still keeps (at 10 ms it missed half of them once: 18.9 m off)
        speedup=4.0,
        prearm_s=3.0,
        realistic=False,
    )
    with sitl.SitlServer([cfg]) as srv:
        h = srv.vehicles[0]
        assert not h.armed and not h.flying
        out = tmp_path / "ext"
        rc = main(
            ["simulate", "ch4_c1_circle", "--via", "mavlink", "--ideal", "--speedup", "4",
             "--out", str(out), "--no-plots", "--quiet",
             "--set", "scenario.duration_s=40", "--set", "scenario.control_period_s=0.1",
             "--set", "vehicles.leader.initial.alt_m=100.0",
             # where the follower's take-off (north from home) leaves it, heading north
             "--set", "vehicles.leader.initial.north_m=350.0",
             "--set", "vehicles.leader.initial.heading_rad=0.0",
             "--set", "vehicles.leader.schedule.0.alt_m=100.0",
             "--set", f'vehicles.wing.mavlink={{url = "udpout:127.0.0.1:{h.port}", '
                      'firmware = "arduplane", takeoff_alt_m = 50.0}']
        )  # fmt: skip
        assert rc == 0
        assert h.armed and h.flying and h.mode == sitl.PlaneMode.GUIDED
    summary = json.loads((out / "summary.json").read_text())
    wing = summary["links"]["wing"]
    assert not wing["spawned"] and wing["bring_up_s"] > 0.5
    rows = wing_rows(out)
    first = rows[0]
    # its initial position is the actual one (after take-off), not the config's (100, 200)
    assert summary["initial_states"]["wing"]["offset_from_config_m"] > 50.0
    assert float(first["alt_m"]) > 40.0
    assert abs(float(first["range_error_m"])) > 20.0  # it really had to join the formation
    assert abs(float(rows[-1]["range_error_m"])) < 1.0  # measured ≈ 0.1 m
    assert abs(float(rows[-1]["bearing_error_rad"])) < 0.01
    assert sitl_children(os.getpid()) == []


@pytest.mark.mavlink
def test_a_dying_sitl_is_an_error_naming_the_vehicle():
    sc = config.load(config.resolve("ch4_c2_turns"), ["scenario.duration_s=30", *C2_SHORT[1:]])
    killed = []

    def progress(fraction: float) -> None:
        if fraction >= 0.1 and not killed:
            for pid in sitl_children(os.getpid()):
                if b"--sysid=2" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)

    rows: list = []
    record = FleetRun()
    with pytest.raises(UavformError, match="vehicle wing") as exc:
        run_mavlink(
            sc, MavlinkRunOptions(speedup=10.0, realistic=False), progress, None, rows, record
        )
    assert killed and ("exited" in str(exc.value) or "heartbeat" in str(exc.value))
    assert sitl_children(os.getpid()) == []
    # the caller still has what was logged up to the fault
    # (real time: a loaded machine may skip ticks, so count rows, not tick indices)
    assert record.ticks_done >= 30 and len(rows) >= 60 and len(rows) % 2 == 0
    assert rows[-1][0] == pytest.approx((record.ticks_done - 1) * sc.dt_s)
    assert set(record.agents) == {"wing"}


@pytest.mark.mavlink
def test_a_dying_sitl_leaves_the_log_up_to_the_fault(tmp_path, capsys, monkeypatch):
    """Through the CLI: exit 1 naming the vehicle, log.csv and summary.json written up to the
    fault (status "failed: ...")."""
    import uavform.app.cli as cli

    killed = []

    class KillingProgress(cli.Progress):
        def __call__(self, fraction: float) -> None:
            if fraction >= 0.1 and not killed:
                for pid in sitl_children(os.getpid()):
                    if b"--sysid=2" in Path(f"/proc/{pid}/cmdline").read_bytes():
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)

    monkeypatch.setattr(cli, "Progress", KillingProgress)
    out = tmp_path / "o"
    rc = main(
        ["simulate", "ch4_c2_turns", "--via", "mavlink", "--ideal", "--speedup", "10",
         "--clock", "stepped", "--no-plots", "--out", str(out),
         "--set", "scenario.duration_s=30", "--set", "scenario.control_period_s=0.1"]
    )  # fmt: skip
    assert killed and rc == 1
    assert "vehicle wing" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("failed: vehicle wing"), summary["status"]
    assert 30 <= summary["steps"] < 300
    assert len(wing_rows(out)) == summary["steps"] + 1
    assert sitl_children(os.getpid()) == []


@pytest.mark.mavlink
def test_interrupt_stops_every_sitl(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "simulate", "ch4_c2_turns", "--via", "mavlink",
         "--ideal", "--speedup", "5", "--no-plots", "--out", str(tmp_path / "o"),
         "--set", "scenario.control_period_s=0.1"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # wait for the agent loop to run
            if line.rstrip().endswith("0%"):
                break
        children = sitl_children(proc.pid)
        assert len(children) == 2
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 130
    assert not any(alive(pid) for pid in children)
    # what was logged up to the interrupt is written, and says so
    out = tmp_path / "o"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    rows = wing_rows(out)
    assert rows and len(rows) < 2001  # the run was cut short
    assert summary["steps"] == round(float(rows[-1]["t_s"]) / 0.1)
    assert [p.name for p in tmp_path.iterdir()] == ["o"]  # no staging directory left


RB_SHORT = ["scenario.duration_s=30", "scenario.control_period_s=0.1"]


@pytest.mark.mavlink
def test_c3_unicycles_reversing_over_mavlink_like_lockstep(tmp_path):
    """§5.5.2 (C3 follower, leader reversing at -17.5 m/s) on two ArduRover SITLs, shortened
    to 30 s at δT = 0.1 s, speed-up 10: the rover path of the run end to end, on the stepped
    clock (vehicle-time figures: it failed under load on the real-time clock, 4 missed ticks
    and a 7.7 m departure from lockstep with both cores busy)."""
    out = tmp_path / "rb"
    rc = main(
        ["simulate", "ch5_robust_backward", "--via", "mavlink", "--speedup", "10",
         "--clock", "stepped", "--out", str(out), *[a for s in RB_SHORT for a in ("--set", s)]]
    )  # fmt: skip
    assert rc == 0
    assert sitl_children(os.getpid()) == []
    summary = json.loads((out / "summary.json").read_text())
    links = summary["links"]
    assert {v["firmware"] for v in links.values()} == {"ArduRover"}
    for link in links.values():
        assert link["bad_packets"] == 0 and link["state_rate_hz"] > 45, link
    assert summary["loop"]["missed_ticks"] == 0 and summary["loop"]["ticks"] == 301
    # the rovers start armed in GUIDED with the initial speed target; the run connected well
    # within the 3 s (vehicle time) target timeout, so both still reverse at t = 0
    init = summary["initial_states"]
    for v in init.values():
        assert v["speed_mps"] == pytest.approx(-17.5, abs=0.05), v
        assert v["offset_from_config_m"] < 17.5 * 3.0 * 0.5  # < half the timeout's travel
    with open(out / "log.csv", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(fh) if r["vehicle"] == "robot2"]
    assert len(rows) == 301
    assert all(float(r["speed_mps"]) < 0.0 for r in rows)  # the follower reverses throughout
    last = rows[-1]
    assert abs(float(last["range_error_m"])) < 1.0
    assert abs(float(last["bearing_error_rad"])) < 0.02
    # lockstep from the states the MAVLink vehicles really had at t = 0
    sets = [
        f"vehicles.{vid}.initial.{k}={v[k]!r}"
        for vid, v in init.items()
        for k in ("north_m", "east_m", "heading_rad", "speed_mps")
    ]
    ls = run(config.load(config.resolve("ch5_robust_backward"), [*RB_SHORT, *sets]))
    ls_rows = {round(r[0], 6): r for r in ls.rows if r[1] == "robot2"}
    d_l = [abs(float(r["range_error_m"]) - ls_rows[round(float(r["t_s"]), 6)][14]) for r in rows]
    d_b = [
        abs(float(r["bearing_error_rad"]) - ls_rows[round(float(r["t_s"]), 6)][15]) for r in rows
    ]
    # measured 1.0-2.9 m / 0.005-0.046 rad over 7 runs, the largest where the follower swings
    # round onto its slot at 16-19 s (|ω| saturated at 1 rad/s); elsewhere ≤ 0.1 m / 0.001 rad
    assert max(d_l) < 5.0 and max(d_b) < 0.1, (max(d_l), max(d_b))
    worst = max(range(len(rows)), key=lambda i: d_b[i])
    print("C3 rovers: max |Δe_l|", max(d_l), "max |Δe_η|", max(d_b), "at", rows[worst]["t_s"])


@pytest.mark.mavlink
def test_external_vehicle_left_in_loiter_when_the_run_is_cut_short():
    """Issue 10 defect 6: an external follower was left armed in GUIDED with its last set
    points when the run aborted; now it is switched to the safe mode (LOITER)."""
    sitl = pytest.importorskip("sim.sitl")
    from uavform.app.mavlink_run import DEFAULT_HOME

    cfg = sitl.SitlConfig(
        model="holding", firmware=sitl.Firmware.ARDUPLANE, home=sitl.GeoPoint(*DEFAULT_HOME),
        port=0, speedup=10.0, prearm_s=0.0, realistic=False, start_airborne_guided=True,
        initial=sitl.InitialState(150.0, 20.0, 900.0, math.pi, 20.0),
    )  # fmt: skip
    with sitl.SitlServer([cfg]) as srv:
        h = srv.vehicles[0]
        sc = config.load(
            config.resolve("ch4_c2_turns"),
            ["scenario.duration_s=30", "scenario.control_period_s=0.1",
             f'vehicles.wing.mavlink={{url = "udpout:127.0.0.1:{h.port}", '
             'firmware = "arduplane"}'],
        )  # fmt: skip

        def progress(fraction: float) -> None:
            if fraction >= 0.1:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            run_mavlink(sc, MavlinkRunOptions(speedup=10.0, realistic=False), progress)
        assert srv.wait_for(lambda: h.mode == sitl.PlaneMode.LOITER, 10.0), h.mode
        assert h.armed and h.flying  # flying on by itself, not disarmed mid-air


def test_heartbeat_timeout_is_vehicle_time_with_a_wall_floor():
    from uavform.app.mavlink_run import heartbeat_timeout_s

    assert heartbeat_timeout_s(1.0) == 3.0  # 3 missed 1 Hz heartbeats
    assert heartbeat_timeout_s(0.5) == 6.0
    assert heartbeat_timeout_s(10.0) == 1.0  # 10 s of vehicle time, not 30
    assert heartbeat_timeout_s(3.0) == 1.0


@pytest.mark.mavlink
def test_a_stopped_sitl_child_shuts_down_cleanly():
    """A SIGSTOPped child (Ctrl-Z, a debugger) is continued and exits on 'stop' instead of
    being waited for and then killed (was: 8 s more and a SIGTERM)."""
    from uavform.app.sitl_process import SitlProcess, free_udp_port, sitl_argv

    sc = config.load(config.resolve("ch4_c2_turns"))
    p = SitlProcess("wing", sitl_argv(sc.vehicle("wing"), free_udp_port(), 2,
                                      (-35.36, 149.16, 584.0), 1.0, True))  # fmt: skip
    import time as _time

    p.read_line("uavform sitl: ready", _time.monotonic() + 30.0)
    p.proc.send_signal(signal.SIGSTOP)
    assert p.stop() == 0  # a clean exit, not -SIGTERM / -SIGKILL
