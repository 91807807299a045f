"""The Chapter 6 and 7 thesis scenarios (configs/thesis/ch6_*.toml, ch7_*.toml) through the
lockstep runner: they load with the thesis' numbers, every input stays within the thesis'
bounds on every step, tracking errors converge, the §6.5 control energies agree with the
published values and with the independent reproduction in uavform.app.thesis_tables, the
§7.3.1 reconfiguration reaches each set of set points, and the formation levels are those
of §7.3.3 (docs/chapter7.md)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from uavform.app import config
from uavform.app import thesis_tables as tt
from uavform.app.runner import LOG_COLUMNS, RunResult, run
from uavform.controllers.fsc_mpc import FscMpcController
from uavform.controllers.tracking import (
    AicardiController,
    SamsonController,
    tracking_error,
)

COL = {name: i for i, name in enumerate(LOG_COLUMNS)}
T, VID, N, E, PSI = COL["t_s"], COL["vehicle"], COL["north_m"], COL["east_m"], COL["heading_rad"]
V, W, CV = COL["speed_mps"], COL["turn_rate_rad_s"], COL["cmd_speed_mps"]
CW = COL["cmd_turn_rate_rad_s"]
U1, U2, SAT = COL["u1"], COL["u2"], COL["saturated"]

# the thesis' input bounds per follower (|v| ≤, |ω| ≤); None: unbounded baseline
BOUNDS = {
    "ch6_651_tracking": {"kanayama": None, "samson": None, "fsc_mpc": (4.0, 0.8)},
    "ch6_652_stabilization": {
        **dict.fromkeys(("a1", "a2", "a3"), None),
        **dict.fromkeys(("f1", "f2", "f3"), (4.0, 0.8)),
    },
    "ch6_653_case1": {"samson": None, "fsc_mpc": (4.0, 0.8)},
    "ch6_653_case2": {"fsc_mpc": (5.0, 0.8)},
    "ch7_reconfiguration": dict.fromkeys(("r2", "r3"), (4.0, 0.5)),
    "ch7_obstacle3": dict.fromkeys(("r2", "r3"), (4.0, 0.5)),
    "ch7_obstacle5": dict.fromkeys(("r2", "r3", "r4", "r5"), (4.0, 0.5)),
}


@cache
def _run(name: str, *overrides: str) -> RunResult:
    return run(config.load(config.resolve(name), overrides))


def _rows(res: RunResult, vid: str) -> list[tuple]:
    return [r for r in res.rows if r[VID] == vid]


def _at(rows: list[tuple], t_s: float) -> tuple:
    (row,) = [r for r in rows if abs(r[T] - t_s) < 1e-9]
    return row


def _pose(row: tuple) -> tuple[float, float, float]:
    return row[N], row[E], row[PSI]


def _error_norm(res: RunResult, ref: str, robot: str, t_s: float) -> float:
    """‖z_e‖ (6.3) of ``robot`` tracking the reference robot ``ref`` at ``t_s``."""
    a, b = _at(_rows(res, ref), t_s), _at(_rows(res, robot), t_s)
    return math.hypot(*tracking_error(_pose(a), _pose(b)))


def _relative(res: RunResult, leader: str, follower: str, t_s: float) -> tuple[float, ...]:
    """(Δx, Δy, Δθ) of ``follower`` in ``leader``'s frame: Fig. 7.6's relative position."""
    a, b = _at(_rows(res, leader), t_s), _at(_rows(res, follower), t_s)
    c, s = math.cos(a[PSI]), math.sin(a[PSI])
    dn, de = b[N] - a[N], b[E] - a[E]
    return c * dn + s * de, -s * dn + c * de, math.remainder(b[PSI] - a[PSI], 2 * math.pi)


def _energy(res: RunResult, vid: str, period_s: float, until_s: float = math.inf) -> float:
    """Σ_k ‖u_k‖² over the controller's own samples t_k ≤ until_s (the published metric,
    without δT; docs/thesis_tables.md)."""
    rows = _rows(res, vid)[:-1]  # the sample at t = duration is not applied
    every = round(period_s / res.scenario.dt_s)
    return sum(
        r[CV] ** 2 + r[CW] ** 2
        for i, r in enumerate(rows)
        if i % every == 0 and r[T] <= until_s + 1e-9
    )


# ------------------------------------------------------------------------------------------
# every scenario


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_inputs_within_the_thesis_bounds_on_every_step(name):
    res = _run(name)
    assert set(res.followers) == set(BOUNDS[name])
    for vid, bounds in BOUNDS[name].items():
        rows = _rows(res, vid)
        assert len(rows) == res.steps + 1
        for r in rows:
            vals = (r[V], r[W], r[CV], r[CW], r[U1], r[U2])
            assert all(math.isfinite(x) for x in vals), (vid, r)
            # the controller itself respects the bounds: its output is the command, and the
            # vehicle never had to clip it
            assert (r[U1], r[U2]) == (r[CV], r[CW]), (vid, r)
            assert r[SAT] == 0, (vid, r)
            if bounds is not None:
                vmax, wmax = bounds
                assert abs(r[CV]) <= vmax + 1e-12 and abs(r[CW]) <= wmax + 1e-12, (vid, r)
                assert abs(r[V]) <= vmax + 1e-12 and abs(r[W]) <= wmax + 1e-12, (vid, r)
        s = res.followers[vid]
        if bounds is not None:
            assert (
                s.max_abs_cmd_speed_mps <= bounds[0] and s.max_abs_cmd_turn_rate_rad_s <= bounds[1]
            )


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_configs_carry_the_thesis_numbers(name):
    sc = config.load(config.resolve(name))
    assert all(v.kind.value == "unicycle" for v in sc.vehicles)
    assert all(v.autopilot.tau_speed_s == v.autopilot.tau_turn_s == 0.0 for v in sc.vehicles)
    for f in sc.followers:
        bounds = BOUNDS[name][f.follower]
        lim = sc.vehicle(f.follower).limits
        if bounds is None:
            assert lim.max_speed_mps >= 1e6 and lim.max_turn_rate_rad_s >= 1e6
            continue
        g = f.controller.settings
        assert f.controller.type == "FSC_MPC" and f.controller.period_s == g.dt_s == 0.5
        assert (g.min_speed_mps, g.max_speed_mps) == (-bounds[0], bounds[0])
        assert (g.min_turn_rate_rad_s, g.max_turn_rate_rad_s) == (-bounds[1], bounds[1])
        assert (lim.min_speed_mps, lim.max_speed_mps, lim.max_turn_rate_rad_s) == (
            -bounds[0],
            bounds[0],
            bounds[1],
        )
        expect = {
            "ch7_reconfiguration": (3, 0.999, (5, 5, 1), (1, 1, 1)),
            "ch7_obstacle3": (4, 0.999, (10, 5, 1), (1, 1, 0)),
            "ch7_obstacle5": (4, 0.999, (10, 5, 1), (1, 1, 0)),
        }.get(name, (6, 0.95, (5, 5, 1), (1, 1, 1)))
        assert g.horizon == expect[0] and g.rho == expect[1]
        assert np.array_equal(np.array(g.q), np.diag(expect[2]))
        assert np.array_equal(np.array(g.r), np.eye(2))
        assert np.array_equal(np.array(g.p), np.diag(expect[3]))


# ------------------------------------------------------------------------------------------
# §6.5.1 tracking


def test_651_tracking_errors_converge_after_each_perturbation():
    res = _run("ch6_651_tracking")
    for robot, tol in (("kanayama", 1e-4), ("samson", 1e-4), ("fsc_mpc", 1e-3)):
        # the perturbations at 10 s and 20 s turn the reference by π/2: ‖z_e‖ jumps to π/2
        assert _error_norm(res, "reference", robot, 10.0) == pytest.approx(math.pi / 2, abs=1e-3)
        for t in (9.5, 19.5, 29.5, 30.0):
            assert _error_norm(res, "reference", robot, t) < tol, (robot, t)


def test_651_control_energy_matches_table_61_and_the_independent_reproduction():
    res = _run("ch6_651_tracking")
    runs = {r.name: r for r in tt.scenario_651()}
    last = tt.TABLE_6_1_LAST_T_S
    e = {
        "Kanayama": _energy(res, "kanayama", 0.1, last),
        "Samson": _energy(res, "samson", 0.1, last),
        "FSC-MPC": _energy(res, "fsc_mpc", 0.5, last),
    }
    assert e["Kanayama"] == pytest.approx(596.1606, abs=1e-3)
    assert e["Samson"] == pytest.approx(621.0847, abs=1e-3)
    assert e["FSC-MPC"] == pytest.approx(87.5021, rel=0.02)
    for k, v in e.items():  # runner + config vs thesis_tables' own loop and reference
        rel = 1e-4 if k == "FSC-MPC" else 1e-9  # the SQP's tolerance
        assert v == pytest.approx(runs[k].thesis_energy(last), rel=rel), k
    # summary.json's control_energy is Σ‖u‖²·δT over the whole run (each robot's own δT):
    # 60.6 / 63.0 / 44.7 — with δT the gap to the baselines shrinks (docs/chapter7.md)
    s = res.followers
    assert s["fsc_mpc"].control_energy < s["kanayama"].control_energy < s["samson"].control_energy
    assert s["kanayama"].control_energy == pytest.approx(0.1 * _energy(res, "kanayama", 0.1) + 0.1)


# ------------------------------------------------------------------------------------------
# §6.5.2 stabilization


@pytest.mark.parametrize("i", [1, 2, 3])
def test_652_aicardi_reaches_the_goal_and_matches_table_62(i):
    res = _run("ch6_652_stabilization")
    assert _error_norm(res, "goal", f"a{i}", 4.0) < 1e-2
    start = tt.STARTS_652[i - 1]
    assert _pose(_rows(res, f"a{i}")[0]) == pytest.approx(start)
    mine = _energy(res, f"a{i}", 0.05, 4.0 - 0.05)  # the thesis' 4 s run: 80 samples
    ref = tt.closed_loop(
        "Aicardi",
        AicardiController(),
        0.05,
        tt.reference_at_rest(),
        start,
        4.0,
        tt.UNBOUNDED,
        tt.UNBOUNDED,
    )
    assert mine == pytest.approx(ref.energy(), rel=1e-9)
    if i > 1:  # start 1 lies on the branch cut of φ (docs/thesis_tables.md)
        assert mine == pytest.approx(tt.TABLE_6_2[i - 1]["Aicardi"], abs=1e-3)


@pytest.mark.parametrize("i", [1, 2, 3])
def test_652_fsc_mpc_reduces_the_error_with_far_less_energy(i):
    res = _run("ch6_652_stabilization")
    e0 = _error_norm(res, "goal", f"f{i}", 0.0)
    assert _error_norm(res, "goal", f"f{i}", 10.0) < 0.2 * e0
    mine = _energy(res, f"f{i}", 0.5)
    assert mine < _energy(res, f"a{i}", 0.05, 3.95) / 10
    s = tt.fsc_mpc_settings()
    ref = tt.closed_loop(
        "FSC-MPC",
        FscMpcController(s),
        s.dt_s,
        tt.reference_at_rest(),
        tt.STARTS_652[i - 1],
        10.0,
        4.0,
        0.8,
    )
    # runner + config vs thesis_tables (the SQP's tolerance shows near the goal)
    assert mine == pytest.approx(ref.energy(), rel=1e-4)


@pytest.mark.parametrize("i", [1, 2, 3])
def test_652_fsc_mpc_stabilizes_at_the_goal(i):
    res = _run("ch6_652_stabilization")
    assert _error_norm(res, "goal", f"f{i}", 10.0) < 1e-2


# ------------------------------------------------------------------------------------------
# §6.5.3 simultaneous tracking and stabilization


def test_653_case1_samson_stops_beside_the_goal():
    """The thesis: Samson's law "only stops the tracking robot to a neighbor position"."""
    res = _run("ch6_653_case1")
    assert _error_norm(res, "reference", "samson", 30.0) > 0.5
    assert _error_norm(res, "reference", "fsc_mpc", 30.0) < 0.1
    assert _energy(res, "fsc_mpc", 0.5) < _energy(res, "samson", 0.1) / 50
    ref = tt.closed_loop(
        "Samson",
        SamsonController(),
        0.1,
        tt.reference_653_case1(),
        (10.0, 10.0, math.pi / 2),
        30.0,
        tt.UNBOUNDED,
        tt.UNBOUNDED,
    )
    # the runner's reference reports its stop one 0.1 s sample late (docs/chapter7.md)
    assert _energy(res, "samson", 0.1) == pytest.approx(ref.energy(), rel=1e-3)


def test_653_case1_fsc_mpc_stabilizes_where_the_reference_stops():
    res = _run("ch6_653_case1")
    assert _error_norm(res, "reference", "fsc_mpc", 30.0) < 1e-2


def test_653_case2_fsc_mpc_stops_then_tracks_backwards():
    res = _run("ch6_653_case2")
    rows = _rows(res, "fsc_mpc")
    assert _error_norm(res, "reference", "fsc_mpc", 14.5) < 1e-3
    # "during t ∈ [15, 20] the FSC-MPC controller does stop the tracking robot"
    for r in rows:
        if 18.0 <= r[T] < 20.0:
            assert abs(r[CV]) < 0.01 and abs(r[CW]) < 0.01, r
    assert _error_norm(res, "reference", "fsc_mpc", 19.5) < 1e-3
    for t in (25.0, 30.0):  # tracking the reference backwards on its arc
        assert _error_norm(res, "reference", "fsc_mpc", t) < 1e-3
    assert _at(rows, 30.0)[CV] == pytest.approx(-1.0, abs=1e-3)
    assert _at(rows, 30.0)[CW] == pytest.approx(-0.1, abs=1e-3)


# ------------------------------------------------------------------------------------------
# Chapter 7


def _assert_at_setpoint(res, leader, follower, t_s, fwd, right, tol=0.02, heading_tol=0.02):
    """At the slot (Δx, Δy) of Figs. 7.6/7.8/7.11/7.13, and aligned with the leader."""
    dx, dy, dth = _relative(res, leader, follower, t_s)
    assert (dx, dy) == pytest.approx((fwd, right), abs=tol), (follower, t_s, dx, dy)
    if heading_tol is not None:
        assert abs(dth) < heading_tol, (follower, t_s, dth)


def test_731_reconfiguration_reaches_each_set_of_set_points():
    res = _run("ch7_reconfiguration")
    sc = res.scenario
    assert [f.setpoint_changes[0][0] for f in sc.followers] == [15.0, 15.0]
    assert [f.setpoint_changes[1][0] for f in sc.followers] == [30.0, 30.0]
    # (early, late) checks for the triangle, the line through the gate, the triangle again
    for early, late, f12, f23 in (
        (10.0, 14.5, 2.0, -4.0),
        (27.5, 29.5, 0.0, 0.0),
        (45.0, 50.0, 2.0, -4.0),
    ):
        for t, tol in ((early, 0.05), (late, 0.02)):
            _assert_at_setpoint(res, "r1", "r2", t, -5.0, f12, tol, tol)
            _assert_at_setpoint(res, "r2", "r3", t, -5.0, f23, tol, tol)
    # the set points really changed: mid-transition the followers are away from both
    assert abs(_relative(res, "r1", "r2", 16.0)[1] - 2.0) > 0.2
    # Figs. 7.5, 7.7: in formation the inputs converge to the leader's [1, 0]
    for vid in ("r2", "r3"):
        last = _rows(res, vid)[-1]
        assert (last[CV], last[CW]) == pytest.approx((1.0, 0.0), abs=1e-3)
    # "robot 3 requires more control energy than robot 2"
    assert res.followers["r3"].control_energy > res.followers["r2"].control_energy


def test_732_three_robots_keep_the_formation_through_the_manoeuvre():
    res = _run("ch7_obstacle3")
    leader = _rows(res, "r1")
    # the leader's scripted manoeuvre: stop at 15.5 s, back up on an arc, ..., forward at 50 s
    assert _at(leader, 18.0)[V] == 0.0 and _at(leader, 23.0)[V] == -1.0
    assert _at(leader, 23.0)[W] == -0.15 and _at(leader, 55.0)[V] == 1.0
    for t in (14.5, 60.0):
        _assert_at_setpoint(res, "r1", "r2", t, -5.0, 2.0)
        _assert_at_setpoint(res, "r2", "r3", t, -5.0, -4.0)
    assert res.followers["r3"].control_energy > res.followers["r2"].control_energy
    assert res.summary()["formation_levels"] == {"r1": 1, "r2": 2, "r3": 3}


def test_732_robot_2_reaches_its_slot_position_while_the_leader_is_stopped():
    res = _run("ch7_obstacle3")
    # leader at rest on [25.5, 30.5) and [35.5, 40): 2 s before it drives on (before the
    # move enters the H = 4 horizon) robot 2 is at its slot within 0.01 m
    for t in (28.5, 38.0):
        _assert_at_setpoint(res, "r1", "r2", t, -5.0, 2.0, tol=0.01, heading_tol=None)


def test_732_followers_settle_while_the_leader_is_stopped():
    """What the controller achieves while the leader rests: robot 2 at its slot's position
    within 0.01 m (measured 0.0015 m); its heading is *not* within the thesis' 0.02 rad —
    it settles in z_q (6.8) and then, seeing the leader's next manoeuvre in the plan
    H·δT = 2 s ahead, pre-turns for it (docs/chapter7.md): measured 0.031 / 0.108 rad at
    29.5 / 39.5 s, asserted within 0.15 rad."""
    res = _run("ch7_obstacle3")
    for t in (29.5, 39.5):  # leader at rest since 25.5 s / 35.5 s
        _assert_at_setpoint(res, "r1", "r2", t, -5.0, 2.0, tol=0.01, heading_tol=0.15)


def test_733_five_robots_levels_and_control_energy():
    res = _run("ch7_obstacle5")
    levels = res.summary()["formation_levels"]
    assert levels == {"r1": 1, "r2": 2, "r3": 3, "r4": 2, "r5": 4}  # Fig. 7.2
    e = {vid: s.control_energy for vid, s in res.followers.items()}
    # "robots 3 and 5 require more control energy than robots 2 and 4"
    assert min(e["r3"], e["r5"]) > max(e["r2"], e["r4"])
    # robots 1-3 are the §7.3.2 run: robots 4, 5 do not disturb them
    three = _run("ch7_obstacle3")
    for vid in ("r2", "r3"):
        assert e[vid] == pytest.approx(three.followers[vid].control_energy, rel=1e-12)


FIVE = (
    ("r1", "r2", -5.0, 2.0),
    ("r2", "r3", -5.0, -4.0),
    ("r3", "r5", -5.0, 2.0),
    ("r1", "r4", -5.0, -3.0),
)


def test_733_five_robots_reach_their_slots_once_the_leader_drives_on():
    # the leader drives on at [1, 0] from 50 s; robot 5 (level 4) follows robot 3's large
    # excursions and needs ~10 s beyond the thesis' 60 s to reach its slot (docs/chapter7.md)
    res = _run("ch7_obstacle5", "scenario.duration_s=90")
    for leader, follower, fwd, right in FIVE[:2] + FIVE[3:]:
        _assert_at_setpoint(res, leader, follower, 60.0, fwd, right)
    for t in (75.0, 90.0):
        for leader, follower, fwd, right in FIVE:
            _assert_at_setpoint(res, leader, follower, t, fwd, right, tol=0.01, heading_tol=0.01)
    # none of them ends up tracking backwards (θ_e = π is invariant under (6.15) with
    # P = diag(1, 1, 0)): all drive forward with the leader
    for vid in ("r2", "r3", "r4", "r5"):
        assert _rows(res, vid)[-1][CV] == pytest.approx(1.0, abs=1e-3)


def test_733_robot_5_aligns_with_its_leader():
    res = _run("ch7_obstacle5", "scenario.duration_s=90")
    _assert_at_setpoint(res, "r3", "r5", 90.0, -5.0, 2.0)
