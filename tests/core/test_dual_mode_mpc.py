"""Dual-mode MPC (§5.3) and the Chapter 5 scenarios (§5.5.1-5.5.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.optimize

import uavform.controllers.dual_mode_mpc as dmpc
from tests.fixtures.dmpc_reference import RobotStart, ScenarioResult, run_formation
from uavform.controllers._dmpc_model import (
    CostModel,
    InputBox,
    formation_error,
    rollout,
    terminal_norm,
    unicycle_step,
)
from uavform.controllers._dmpc_solver import solve_lm
from uavform.controllers.base import Controller, Event, LeaderPlan, OutputKind
from uavform.controllers.dual_mode_mpc import (
    DualModeMPC,
    DualModeSettings,
    SolveStatus,
    TerminalKind,
    diag,
    leader_inputs_for,
)
from uavform.controllers.robust import RobustController, RobustSettings
from uavform.errors import InvalidValueError
from uavform.geometry import offset_in_leader_frame, relative
from uavform.types import FormationSetpoint, LeaderFrameOffset, Pose, VehicleState, wrap_pi

Off = LeaderFrameOffset


# ---------------------------------------------------------------- model and solver


@pytest.mark.parametrize("w", [0.0, 1e-7, 0.3, -1.2])
def test_unicycle_step_is_exact(w: float) -> None:
    p0, v, dt = (3.0, -2.0, 0.7), 12.0, 0.5
    sol = scipy.integrate.solve_ivp(
        lambda t, x: [v * math.cos(x[2]), v * math.sin(x[2]), w],
        (0.0, dt),
        list(p0),
        rtol=1e-12,
        atol=1e-12,
    )
    exact = sol.y[:, -1]
    got = unicycle_step(p0, v, w, dt)
    assert got[0] == pytest.approx(exact[0], abs=1e-8)
    assert got[1] == pytest.approx(exact[1], abs=1e-8)
    assert got[2] == pytest.approx(wrap_pi(exact[2]), abs=1e-10)


def test_formation_error_matches_geometry() -> None:
    """(5.2) against the lead's leader-frame offset and (l, η) relations."""
    lead, fol = (10.0, -5.0, 2.5), (-3.0, 7.0, -1.0)
    off = Off(-20.0, 10.0)
    e = formation_error(lead, fol, off)
    actual = offset_in_leader_frame(Pose(0, *lead[:2], 0, lead[2]), Pose(0, *fol[:2], 0, fol[2]))
    assert e[0] == pytest.approx(off.forward_m - actual.forward_m)
    assert e[1] == pytest.approx(off.right_m - actual.right_m)
    assert e[2] == pytest.approx(wrap_pi(lead[2] - fol[2]))
    rel = relative(Pose(0, *lead[:2], 0, lead[2]), Pose(0, *fol[:2], 0, fol[2]))
    assert actual.forward_m == pytest.approx(rel.range_m * math.cos(rel.bearing_rad))
    assert actual.right_m == pytest.approx(rel.range_m * math.sin(rel.bearing_rad))


def _model(seed: int, q=None, r=None) -> tuple[CostModel, list[float]]:
    rng = np.random.default_rng(seed)
    h, dt = 6, 0.5
    ui = tuple((20.0, float(rng.uniform(-0.2, 0.2))) for _ in range(h))
    lp = tuple(rollout((0.0, 0.0, math.pi), ui, dt))
    q = q or ((1.0, 0.2, 0.0), (0.2, 2.0, 0.1), (0.0, 0.1, 30.0))
    r = r or ((0.3, 0.05), (0.05, 20.0))
    fol = (float(rng.uniform(20, 80)), float(rng.uniform(-20, 20)), float(rng.uniform(2.5, 3.8)))
    m = CostModel(fol, lp, ui, Off(-20.0, 5.0), dt, q, r, 3.0, 10.0, 100.0)
    u = [
        float(rng.uniform(15, 50)) if i % 2 == 0 else float(rng.uniform(-0.3, 0.3))
        for i in range(2 * h)
    ]
    return m, u


@pytest.mark.parametrize("seed", range(5))
def test_gradient_and_jacobian_by_finite_differences(seed: int) -> None:
    m, u = _model(seed)
    j, g = m.value_and_grad(u)
    res, jac = m.residuals(u)
    res, jac = np.array(res), np.array(jac)
    assert res @ res == pytest.approx(j, rel=1e-12)
    np.testing.assert_allclose(2 * jac.T @ res, g, rtol=1e-9, atol=1e-6)
    h = 1e-6
    for k in range(len(u)):
        up, um = list(u), list(u)
        up[k] += h
        um[k] -= h
        fd = (m.value_and_grad(up)[0] - m.value_and_grad(um)[0]) / (2 * h)
        assert g[k] == pytest.approx(fd, rel=1e-6, abs=1e-4)
        fdj = (np.array(m.residuals(up)[0]) - np.array(m.residuals(um)[0])) / (2 * h)
        np.testing.assert_allclose(jac[:, k], fdj, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("seed", range(4))
def test_lm_reaches_the_lbfgsb_optimum(seed: int) -> None:
    """The projected LM against scipy's L-BFGS-B (an independent solver) on (5.6)."""
    m, _ = _model(seed)
    box = InputBox(15.0, 50.0, 0.3)
    u0 = [20.0, 0.0] * m.horizon
    ours = solve_lm(m, u0, box, 300, 1e-10)
    quick = solve_lm(m, u0, box, 30, 1e-6)  # the defaults of DualModeSettings
    bounds = [(15.0, 50.0), (-0.3, 0.3)] * m.horizon
    best = min(
        (
            scipy.optimize.minimize(
                lambda u: m.value_and_grad(u.tolist()),
                np.array(start),
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": 2000, "ftol": 1e-15, "gtol": 1e-10},
            )
            for start in (u0, list(ours.u))
        ),
        key=lambda r: r.fun,
    )
    assert ours.converged and ours.finite
    assert ours.cost <= best.fun * (1 + 1e-8) + 1e-9
    assert quick.cost <= best.fun * (1 + 1e-5)
    assert all(box.contains(ours.u[2 * i], ours.u[2 * i + 1]) for i in range(m.horizon))


def test_leader_inputs_resampled_and_extended() -> None:
    st = VehicleState(10.0, 0, 0, 0, 0, 7.0, 0.1)
    plan = LeaderPlan(st, ((1.0, 0.0), (2.0, 0.0), (3.0, 0.1)), 0.5)
    assert leader_inputs_for(plan, 10.0, 0.5, 5) == [(1, 0), (2, 0), (3, 0.1), (3, 0.1), (3, 0.1)]
    fine = LeaderPlan(st, tuple((float(i), 0.0) for i in range(20)), 0.1)
    assert [u[0] for u in leader_inputs_for(fine, 10.0, 0.5, 3)] == [2.0, 7.0, 12.0]
    empty = LeaderPlan(st, (), 0.5)
    assert leader_inputs_for(empty, 10.0, 0.5, 2) == [(7.0, 0.1), (7.0, 0.1)]


# ---------------------------------------------------------------- settings


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"q": diag(1.0, 1.0, 0.0)}, "q"),
        ({"q": ((1.0, 0.5, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))}, "q"),
        ({"q": diag(1.0, 1.0)}, "q"),
        ({"r": diag(1.0, -1.0)}, "r"),
        ({"r": diag(math.nan, 1.0)}, "r"),
        ({"terminal_radius_m": 0.0}, "terminal_radius_m"),
        ({"heading_scale_m": -1.0}, "heading_scale_m"),
        ({"exit_radius_factor": 0.5}, "exit_radius_factor"),
        ({"terminal_dt_s": 0.3}, "terminal_dt_s"),
        ({"terminal_dt_s": 1.0}, "terminal_dt_s"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"bounds": (15, 50, 0.3)}, "bounds"),
        ({"terminal": "sbc"}, "terminal"),
    ],
)
def test_bad_settings_name_field(kwargs: dict, field: str) -> None:
    with pytest.raises(InvalidValueError) as err:
        DualModeSettings(**kwargs)
    assert err.value.field == field


def test_contract_and_defaults() -> None:
    c = DualModeMPC()
    assert isinstance(c, Controller)
    assert c.leader_input is LeaderPlan and c.output_kind is OutputKind.VELOCITY
    with pytest.raises(InvalidValueError) as err:
        c.step(
            0.0,
            VehicleState(0, 0, 0, 0, 0, 20, 0),
            VehicleState(0, 0, 0, 0, 0, 20, 0),
            Off(-20, 0),
            c.reset(),
        )
    assert err.value.field == "leader"


# ---------------------------------------------------------------- single steps


def _vs(t: float, p, v: float = 20.0, w: float = 0.0) -> VehicleState:
    return VehicleState(t, p[0], p[1], 0.0, p[2], v, w)


def test_far_start_solves_and_publishes_plan() -> None:
    st = DualModeSettings()
    c = DualModeMPC(st)
    lead = _vs(0.0, (0.0, 0.0, math.pi))
    plan = LeaderPlan(lead, ((20.0, 0.0),) * 6, 0.5)
    res = c.step(0.0, _vs(0.0, (100.0, -10.0, math.pi)), plan, Off(-20, 0), c.reset())
    assert Event.TERMINAL_MODE not in res.events
    assert res.info["status"] in (SolveStatus.OK.code, SolveStatus.TERMINAL_UNREACHED.code)
    assert len(res.plan) == st.horizon
    assert all(st.bounds.contains(v, w) for v, w in res.plan)
    assert res.info["plan_start_t_s"] == pytest.approx(0.5)
    # a FormationSetpoint [l, η] is the same set point
    res2 = c.step(
        0.0, _vs(0.0, (100.0, -10.0, math.pi)), plan, FormationSetpoint(20, math.pi), c.reset()
    )
    assert res2.output.as_tuple() == pytest.approx(res.output.as_tuple(), abs=1e-9)


def test_mpc_input_held_between_instants_terminal_runs_every_call() -> None:
    c = DualModeMPC(DualModeSettings(terminal_dt_s=0.1))
    mem = c.reset()
    lead, fol = (0.0, 0.0, math.pi), (100.0, -10.0, math.pi)
    outs, terms = [], []
    for i in range(5):
        t = 0.1 * i
        plan = LeaderPlan(_vs(t, lead), ((20.0, 0.0),) * 6, 0.5)
        res = c.step(t, _vs(t, fol), plan, Off(-20, 0), mem)
        mem = res.memory
        outs.append(res.output.as_tuple())
        terms.append(Event.TERMINAL_MODE in res.events)
        lead = unicycle_step(lead, 20.0, 0.0, 0.1)
        fol = unicycle_step(fol, *res.output.as_tuple(), 0.1)
    assert not any(terms) and all(o == outs[0] for o in outs)  # ZOH, step 2(a)
    # at the desired place: terminal mode, reported, and re-evaluated at each call
    mem = c.reset()
    lead, fol = (0.0, 0.0, math.pi), (20.5, 0.3, math.pi + 0.02)
    seen = []
    for i in range(5):
        t = 0.1 * i
        plan = LeaderPlan(_vs(t, lead), ((20.0, 0.0),) * 6, 0.5)
        res = c.step(t, _vs(t, fol), plan, Off(-20, 0), mem)
        mem = res.memory
        assert Event.TERMINAL_MODE in res.events
        seen.append(res.output.as_tuple())
        lead = unicycle_step(lead, 20.0, 0.0, 0.1)
        fol = unicycle_step(fol, *res.output.as_tuple(), 0.1)
    assert len(set(seen)) > 1


def test_solver_failure_applies_shifted_warm_start(monkeypatch: pytest.MonkeyPatch) -> None:
    c = DualModeMPC(DualModeSettings(terminal_dt_s=None))
    lead = _vs(0.0, (0.0, 0.0, math.pi))
    plan = LeaderPlan(lead, ((20.0, 0.1),) * 6, 0.5)
    first = c.step(0.0, _vs(0.0, (100.0, -10.0, math.pi)), plan, Off(-20, 0), c.reset())

    def broken(*_a, **_k):
        raise ArithmeticError("boom")

    monkeypatch.setattr(dmpc, "solve_lm", broken)
    lead1 = _vs(0.5, (-10.0, 0.0, math.pi))
    res = c.step(
        0.5,
        _vs(0.5, (80.0, -10.0, math.pi)),
        LeaderPlan(lead1, plan.inputs, 0.5),
        Off(-20, 0),
        first.memory,
    )
    assert Event.SOLVER_FAILED in res.events
    assert res.info["status"] == SolveStatus.FAILED.code
    assert res.output.as_tuple() == pytest.approx(first.plan[0])  # u_j(k+1; k) of step 2(c)
    assert c.settings.bounds.contains(*res.output.as_tuple())


@pytest.mark.parametrize("kind", [TerminalKind.SBC, TerminalKind.ROBUST, TerminalKind.NONE])
def test_no_nan_near_zero_range(kind: TerminalKind) -> None:
    """Follower on top of its leader (l → 0), and on the desired point."""
    st = DualModeSettings(terminal=kind, bounds=InputBox(-20.0, 40.0, 0.3))
    c = DualModeMPC(st)
    lead = _vs(0.0, (0.0, 0.0, 0.0))
    plan = LeaderPlan(lead, ((20.0, 0.0),) * 6, 0.5)
    for fol in [(0.0, 0.0, 0.0), (1e-9, -1e-9, 0.1), (-20.0, 0.0, 0.0)]:
        mem = c.reset()
        for i in range(3):
            res = c.step(0.1 * i, _vs(0.1 * i, fol), plan, Off(-20, 0), mem)
            mem = res.memory
            v, w = res.output.as_tuple()
            assert math.isfinite(v) and math.isfinite(w) and st.bounds.contains(v, w)
            assert all(math.isfinite(x) for x in res.info.values())


# ---------------------------------------------------------------- scenarios


def _check_inputs_in_u(res: ScenarioResult, followers: str, box: InputBox) -> None:
    for i in followers:
        u = res.inputs[i]
        assert np.all(u[:, 0] >= box.min_speed_mps - 1e-9) and np.all(
            u[:, 0] <= box.max_speed_mps + 1e-9
        )
        assert np.all(np.abs(u[:, 1]) <= box.max_turn_rate_rad_s + 1e-9)


def _entry_and_stay(res: ScenarioResult, i: str) -> float:
    """Time of the first TERMINAL_MODE report; asserts it is never left afterwards."""
    term = res.terminal[i]
    assert term.any(), f"follower {i} never entered X_f"
    first = int(np.argmax(term))
    assert term[first:].all(), f"follower {i} left terminal mode"
    return float(res.t_s[first])


def _chain_schedule(t: float) -> tuple[float, float]:
    k = math.floor(t / 0.5 + 1e-9)
    return (20.0, 0.2) if 11 <= k <= 70 else (20.0, 0.0)


CHAIN_STARTS = {
    "1": RobotStart(0.0, 0.0, math.pi, 20.0),
    "2": RobotStart(50.0, 10.0, math.pi, 20.0),
    "3": RobotStart(100.0, -10.0, math.pi, 20.0),
    "4": RobotStart(150.0, 10.0, math.pi, 20.0),
    "5": RobotStart(200.0, -10.0, math.pi, 20.0),
}
CHAIN_EDGES = [
    ("1", "2", Off(-20, 0)),
    ("2", "3", Off(-20, 0)),
    ("3", "4", Off(-20, 0)),
    ("4", "5", Off(-20, 0)),
]


@pytest.mark.parametrize("kind", [TerminalKind.ROBUST, TerminalKind.SBC])
def test_chain_of_five(kind: TerminalKind) -> None:
    """§5.5.3: 50 s, δT 0.5 s, H 6, U = {15 ≤ v ≤ 50, |ω| ≤ 0.3}; terminal controller at
    10 Hz.  Every follower enters X_f in finite time and stays; inputs in U; the chain
    converges once the leader stops turning (k > 70)."""
    st = DualModeSettings(terminal=kind)
    ctrls = {i: DualModeMPC(st) for i in "2345"}
    res = run_formation(CHAIN_EDGES, CHAIN_STARTS, {"1": _chain_schedule}, ctrls, 50.0, 0.1, 0.5, 6)
    _check_inputs_in_u(res, "2345", st.bounds)
    for i in "2345":
        t_in = _entry_and_stay(res, i)
        assert t_in < 10.0
        e = res.errors[i][-1]
        assert math.hypot(e[0], e[1]) < 0.05 and abs(e[2]) < 0.01
        assert res.inputs[i][-1] == pytest.approx((20.0, 0.0), abs=0.05)  # the leader's input
        statuses = {inf["status"] for inf in res.infos[i]}
        assert SolveStatus.FAILED.code not in statuses
        assert SolveStatus.OK.code in statuses
    # robot 1 started 30 m off: it was far outside X_f first (MPC did the approach)
    assert terminal_norm(res.errors["2"][0], st.heading_scale_m) > 5 * st.terminal_radius_m


def test_triangle_of_six() -> None:
    """§5.5.4, 15 s, U = {15 ≤ v ≤ 40, |ω| ≤ 0.2}.  Edge set as the thesis lists it
    ((1,2), (1,3), (2,4), (2,5), (3,6)); its set points F^d_35, F^d_26 are read as F^d_25,
    F^d_36 (both [-20, -10]: the values are the same; this reading puts robots 5 and 6
    next to their slots, the other would cross them).  SBC terminal controller (the
    thesis names none for this run; see the report for the robust law here)."""
    edges = [
        ("1", "2", Off(-20, 20)),
        ("1", "3", Off(-20, -10)),
        ("2", "4", Off(-20, 10)),
        ("2", "5", Off(-20, -10)),
        ("3", "6", Off(-20, -10)),
    ]
    starts = {
        "1": RobotStart(0.0, 0.0, math.pi, 20.0),
        "2": RobotStart(50.0, 0.0, math.pi, 20.0),
        "3": RobotStart(70.0, 5.0, math.pi, 20.0),
        "4": RobotStart(100.0, -30.0, math.pi, 20.0),
        "5": RobotStart(100.0, 0.0, math.pi, 20.0),
        "6": RobotStart(100.0, 20.0, math.pi, 20.0),
    }
    st = DualModeSettings(bounds=InputBox(15.0, 40.0, 0.2), terminal=TerminalKind.SBC)
    ctrls = {i: DualModeMPC(st) for i in "23456"}
    res = run_formation(edges, starts, {"1": lambda t: (20.0, 0.0)}, ctrls, 15.0, 0.1, 0.5, 6)
    _check_inputs_in_u(res, "23456", st.bounds)
    for i in "23456":
        assert _entry_and_stay(res, i) < 6.0
        e = res.errors[i][-1]
        assert math.hypot(e[0], e[1]) < 0.05 and abs(e[2]) < 0.01
    # the shape: positions in robot 1's frame
    p1 = res.poses["1"][-1]
    want = {"2": (-20, 20), "3": (-20, -10), "4": (-40, 30), "5": (-40, 10), "6": (-40, -20)}
    for i, (fx, fy) in want.items():
        p = res.poses[i][-1]
        off = offset_in_leader_frame(Pose(0, p1[0], p1[1], 0, p1[2]), Pose(0, p[0], p[1], 0, p[2]))
        assert (off.forward_m, off.right_m) == pytest.approx((fx, fy), abs=0.2)


def test_tracking_stabilizing_tracking_conventional_mpc() -> None:
    """§5.5.1, F^d_12 = [-20, -10], conventional MPC (no terminal mode).  Leader schedule
    (not given): [5, 0] on [0, 10) s, stopped on [10, 20) s, [-5, 0] on [20, 30) s;
    U = {|v| ≤ 10, |ω| ≤ 0.5}; the follower starts 15 m behind and 10 m left of its slot,
    turned by 0.5 rad."""

    def sched(t: float) -> tuple[float, float]:
        return (5.0, 0.0) if t < 10.0 else ((0.0, 0.0) if t < 20.0 else (-5.0, 0.0))

    box = InputBox(-10.0, 10.0, 0.5)
    st = DualModeSettings(
        terminal=TerminalKind.NONE, bounds=box, terminal_dt_s=None, q=diag(1, 1, 10), r=diag(1, 10)
    )
    res = run_formation(
        [("1", "2", Off(-20, -10))],
        {"1": RobotStart(0.0, 0.0, 0.0, 5.0), "2": RobotStart(-35.0, -20.0, 0.5, 0.0)},
        {"1": sched},
        {"2": DualModeMPC(st)},
        30.0,
        0.5,
        0.5,
        6,
    )
    _check_inputs_in_u(res, "2", box)
    assert not res.terminal["2"].any()
    e = res.errors["2"]
    assert np.linalg.norm(e[0]) > 15.0
    for t_end in (10.0, 20.0, 30.0):  # tracking, stabilised (stopped), tracking backwards
        k = round(t_end / 0.5)
        assert np.linalg.norm(e[k]) < 0.05
    u = res.inputs["2"]
    assert np.all(np.abs(u[22:40, 0]) < 1e-3)  # at rest while the leader stands
    assert np.all(u[45:, 0] == pytest.approx(-5.0, abs=0.05))  # reversing with the leader


def test_leader_moving_backward_robust_controller() -> None:
    """§5.5.2 with the robust controller (5.11) = C3 (4.30): F^d = [100, 5π/4]; leader from
    (0, 0) at v = -17.5; follower from (150, 200), moving backward.  Headings not given:
    both 0.  C3's output V̇ is integrated over the 0.05 s step, U = {|v| ≤ 50, |ω| ≤ 1}."""
    sp = FormationSetpoint(100.0, 5 * math.pi / 4)
    c = RobustController(RobustSettings())
    box = InputBox(-50.0, 50.0, 1.0)
    lead, fol, v, dt = (0.0, 0.0, 0.0), (150.0, 200.0, 0.0), -17.5, 0.05
    mem = c.reset()
    for n in range(int(40.0 / dt)):
        t = n * dt
        res = c.step(t, _vs(t, fol, v), Pose(t, lead[0], lead[1], 0.0, lead[2]), sp, mem)
        mem = res.memory
        vdot, w = res.output.as_tuple()
        v, w, _ = box.clip(v + vdot * dt, w)
        lead = unicycle_step(lead, -17.5, 0.0, dt)
        fol = unicycle_step(fol, v, w, dt)
    rel = relative(Pose(0, lead[0], lead[1], 0, lead[2]), Pose(0, fol[0], fol[1], 0, fol[2]))
    assert rel.range_m == pytest.approx(100.0, abs=0.5)
    assert rel.bearing_rad == pytest.approx(5 * math.pi / 4, abs=0.01)
    assert v == pytest.approx(-17.5, abs=0.05)  # following backwards, not turned around
    assert abs(wrap_pi(lead[2] - fol[2])) < 0.01
