"""A pure closed-loop run of a multi-robot formation of unicycles (5.1) under the dual-mode
MPC (or any controller of the contract), used by the tests and the benchmark of Chapter 5.

Lockstep and simultaneous, as in the thesis' distributed algorithm: at every call time
t = n·call_dt every follower reads its own state and its leader's state at t and the plan
its leader published at the *previous* MPC instant (step 2(d): transmitted over
[t_k-1, t_k), starting at t_k); a root leader publishes its own input schedule.  Then all
robots apply their inputs over [t, t + call_dt) with the exact ZOH unicycle step.  A
robot's ``VehicleState`` carries the input in force over the last interval as its
measured speed and turn rate.

This is the reference for ``uavform.app.runner``: it must pass followers a
``LeaderPlan(state=leader state at t, inputs=leader's last published plan re-based to t,
dt_s=δT)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from uavform.controllers._dmpc_model import formation_error, unicycle_step
from uavform.controllers.base import Event, LeaderPlan
from uavform.errors import InvalidValueError
from uavform.geometry import Edge, FormationGraph
from uavform.types import LeaderFrameOffset, VehicleState

Schedule = Callable[[float], tuple[float, float]]


@dataclass(frozen=True, slots=True)
class RobotStart:
    """Initial pose p(0) = [x, y, θ] and speed of a robot."""

    north_m: float
    east_m: float
    heading_rad: float
    speed_mps: float = 0.0
    turn_rate_rad_s: float = 0.0


@dataclass(frozen=True)
class ScenarioResult:
    """Trajectories: ``poses[id]`` (n+1, 3) at ``t_s``; ``inputs[id]`` (n, 2) applied over
    [t_s[i], t_s[i+1]); ``errors[id]`` (n+1, 3) the error (5.2) of each follower;
    ``terminal[id]`` (n,) whether TERMINAL_MODE was reported; ``infos``/``events`` per call."""

    ids: tuple[str, ...]
    t_s: np.ndarray
    poses: Mapping[str, np.ndarray]
    inputs: Mapping[str, np.ndarray]
    errors: Mapping[str, np.ndarray]
    terminal: Mapping[str, np.ndarray]
    infos: Mapping[str, list[dict[str, float]]]
    events: Mapping[str, list[frozenset[Event]]]


def run_formation(
    edges: Sequence[tuple[str, str, LeaderFrameOffset]],
    starts: Mapping[str, RobotStart],
    schedules: Mapping[str, Schedule],
    controllers: Mapping[str, object],
    duration_s: float,
    call_dt_s: float,
    plan_dt_s: float,
    horizon: int,
) -> ScenarioResult:
    """Run the formation closed loop for ``duration_s``.

    ``edges`` are (leader, follower, F^d) triples (Definition 5.2, validated as a
    :class:`FormationGraph`); every root needs a schedule u(t), every follower a
    controller whose ``leader_input`` is ``LeaderPlan`` or ``VehicleState``.
    """
    ids = tuple(starts)
    graph = FormationGraph(
        ids,
        tuple(
            Edge(a, b, LeaderFrameOffset(f.forward_m, f.right_m).to_setpoint()) for a, b, f in edges
        ),
    )
    offsets = {b: f for _, b, f in edges}
    for root in graph.roots:
        if root not in schedules:
            raise InvalidValueError(f"schedules.{root}", None, "an input schedule for each root")
    for fol in offsets:
        if fol not in controllers:
            raise InvalidValueError(f"controllers.{fol}", None, "a controller for each follower")
    n = round(duration_s / call_dt_s)
    order = graph.topological_order()
    pose = {i: (s.north_m, s.east_m, s.heading_rad) for i, s in starts.items()}
    vel = {i: (s.speed_mps, s.turn_rate_rad_s) for i, s in starts.items()}
    mem = {i: c.reset() for i, c in controllers.items()}  # type: ignore[attr-defined]
    published: dict[str, tuple[float, tuple[tuple[float, float], ...]]] = {}
    t_arr = np.arange(n + 1) * call_dt_s
    poses = {i: np.zeros((n + 1, 3)) for i in ids}
    inputs = {i: np.zeros((n, 2)) for i in ids}
    errors = {i: np.zeros((n + 1, 3)) for i in offsets}
    terminal = {i: np.zeros(n, dtype=bool) for i in offsets}
    infos: dict[str, list[dict[str, float]]] = {i: [] for i in offsets}
    events: dict[str, list[frozenset[Event]]] = {i: [] for i in offsets}

    def state(i: str, t: float) -> VehicleState:
        x, y, th = pose[i]
        return VehicleState(t, x, y, 0.0, th, vel[i][0], vel[i][1])

    def plan_from(i: str, t: float) -> tuple[tuple[float, float], ...]:
        if i in schedules:
            return tuple(schedules[i](t + m * plan_dt_s) for m in range(horizon))
        if i not in published:
            return ()
        start, plan = published[i]
        drop = max(0, math.floor((t - start) / plan_dt_s + 1e-9))
        return plan[drop:]

    for k in range(n + 1):
        t = k * call_dt_s
        for i in ids:
            poses[i][k] = pose[i]
        for fol, off in offsets.items():
            errors[fol][k] = formation_error(pose[graph.leader_of(fol)], pose[fol], off)  # type: ignore[index]
        if k == n:
            break
        cmds: dict[str, tuple[float, float]] = {}
        new_pub: dict[str, tuple[float, tuple[tuple[float, float], ...]]] = {}
        for i in order:
            if i in schedules:
                cmds[i] = schedules[i](t)
                continue
            lead = graph.leader_of(i)
            assert lead is not None
            ctrl = controllers[i]
            lstate = state(lead, t)
            leader_arg: object
            if getattr(ctrl, "leader_input", None) is LeaderPlan:
                leader_arg = LeaderPlan(lstate, plan_from(lead, t), plan_dt_s)
            else:
                leader_arg = lstate
            res = ctrl.step(t, state(i, t), leader_arg, offsets[i], mem[i])  # type: ignore[attr-defined]
            mem[i] = res.memory
            cmds[i] = res.output.as_tuple()
            terminal[i][k] = Event.TERMINAL_MODE in res.events
            infos[i].append(dict(res.info))
            events[i].append(res.events)
            if res.plan:
                start = res.info.get("plan_start_t_s", t + plan_dt_s)
                if i not in published or published[i][0] != start:
                    new_pub[i] = (start, tuple(res.plan))
        # transmission (step 2(d)) happens over the interval: visible from the next call
        published.update(new_pub)
        for i in ids:
            v, w = cmds[i]
            inputs[i][k] = (v, w)
            pose[i] = unicycle_step(pose[i], v, w, call_dt_s)
            vel[i] = (v, w)
    return ScenarioResult(ids, t_arr, poses, inputs, errors, terminal, infos, events)
