"""Lockstep simulation runner: N simulated vehicles, scripted roots, controlled followers.

Each control period δT: read every vehicle's state at t_k; command the scripted vehicles
from their schedules; step the followers' controllers in leader-before-follower order
(each at its own period, zero-order hold in between) and map their outputs to hold
commands; log; advance every vehicle by δT (exact-in-the-linear-channels integration,
:class:`uavform.models.HoldingStep`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sim.vehicle import InitialState, SimVehicle
from uavform.controllers import registry
from uavform.controllers.base import ControllerStep, Event, LeaderPlan
from uavform.hold import HoldMapper
from uavform.scenario import FollowerSpec, Scenario, ScheduleSegment
from uavform.types import (
    FormationSetpoint,
    HoldCommand,
    LeaderFrameOffset,
    Pose,
    VehicleState,
    wrap_pi,
)

LOG_COLUMNS = (
    "t_s",
    "vehicle",
    "north_m",
    "east_m",
    "alt_m",
    "heading_rad",
    "speed_mps",
    "turn_rate_rad_s",
    "cmd_speed_mps",
    "cmd_turn_rate_rad_s",
    "cmd_alt_m",
    "leader",
    "range_m",
    "bearing_rad",
    "range_error_m",
    "bearing_error_rad",
    "u1",
    "u2",
    "saturated",
    "events",
)

SETTLE_RANGE_M = 1.0
SETTLE_BEARING_RAD = 0.01


@dataclass
class FollowerSummary:
    leader: str
    controller: str
    final_range_error_m: float
    final_bearing_error_rad: float
    settle_time_s: float | None
    max_abs_cmd_speed_mps: float
    max_abs_cmd_turn_rate_rad_s: float
    min_range_m: float
    control_energy: float
    saturated_fraction: float
    events: dict[str, int]

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class RunResult:
    scenario: Scenario
    rows: list[tuple[Any, ...]]
    followers: dict[str, FollowerSummary]
    steps: int

    def summary(self) -> dict[str, Any]:
        controllers = sorted({f.controller for f in self.followers.values()})
        return {
            "scenario": self.scenario.name,
            "controller": controllers[0] if len(controllers) == 1 else controllers,
            "duration_s": self.scenario.duration_s,
            "control_period_s": self.scenario.dt_s,
            "formation_levels": dict(self.scenario.graph.levels()),
            "followers": {k: v.as_dict() for k, v in self.followers.items()},
        }


def _segment_at(schedule: tuple[ScheduleSegment, ...], t_s: float) -> ScheduleSegment | None:
    seg = None
    for s in schedule:
        if s.t_s <= t_s + 1e-9:
            seg = s
        else:
            break
    return seg


def _setpoint_at(f: FollowerSpec, t_s: float) -> FormationSetpoint | LeaderFrameOffset:
    sp = f.setpoint
    for t_change, new in f.setpoint_changes:
        if t_change <= t_s + 1e-9:
            sp = new
    return sp


class _Follower:
    """Per-follower run state."""

    __slots__ = (
        "alt_offset",
        "controller",
        "every",
        "hold",
        "hold_memory",
        "last",
        "leader",
        "leader_kind",
        "memory",
        "name",
        "plan_dt_s",
        "setpoint_kind",
        "spec",
        "stats",
    )

    def __init__(self, spec: FollowerSpec, dt_s: float, vehicle: SimVehicle) -> None:
        self.spec = spec
        self.leader = spec.leader
        self.name = spec.controller.type
        self.controller = registry.build(spec.controller.type, spec.controller.settings)
        self.memory = self.controller.reset()
        self.every = round(spec.controller.period_s / dt_s)
        self.hold = HoldMapper(vehicle.limits, spec.controller.period_s, spec.controller.hold)
        self.hold_memory = self.hold.reset(vehicle.latest_state())
        self.leader_kind = getattr(self.controller, "leader_input", VehicleState)
        self.setpoint_kind = getattr(self.controller, "setpoint_input", None)
        # spacing of the plans this controller publishes and expects (its own δT)
        self.plan_dt_s = float(getattr(spec.controller.settings, "dt_s", spec.controller.period_s))
        self.last: tuple[HoldCommand, ControllerStep] | None = None
        self.stats: dict[str, Any] = {
            "events": {},
            "energy": 0.0,
            "max_v": 0.0,
            "max_w": 0.0,
            "min_range": math.inf,
            "sat": 0,
            "n": 0,
            "settled_from": None,
        }


def _schedule_plan(
    schedule: tuple[ScheduleSegment, ...], t_s: float, dt_s: float, n: int
) -> tuple[tuple[float, float], ...]:
    out = []
    for i in range(n):
        seg = _segment_at(schedule, t_s + i * dt_s)
        out.append((seg.speed_mps, seg.turn_rate_rad_s) if seg else (0.0, 0.0))
    return tuple(out)


def run(scenario: Scenario, progress: Callable[[float], None] | None = None) -> RunResult:
    """Run a scenario to its end; returns the log rows and per-follower summaries."""
    dt = scenario.dt_s
    vehicles: dict[str, SimVehicle] = {}
    for v in scenario.vehicles:
        i = v.initial
        vehicles[v.id] = SimVehicle(
            v.kind,
            InitialState(
                i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, i.turn_rate_rad_s
            ),
            v.limits,
            v.autopilot,
            dt,
            scenario.substeps,
        )
    followers = {f.follower: _Follower(f, dt, vehicles[f.follower]) for f in scenario.followers}
    scripted = {v.id: v.schedule for v in scenario.vehicles if v.id not in followers}
    order = [
        (vid, vehicles[vid], followers.get(vid), scripted.get(vid, ()))
        for vid in scenario.graph.topological_order()
    ]
    next_segment = dict.fromkeys(scripted, 0)
    # published plans (§5.3 step 2(d)): vehicle → (start t_s, spacing s, inputs); a plan
    # computed during a tick is transmitted over the interval, visible from the next tick
    plans: dict[str, tuple[float, float, tuple[tuple[float, float], ...]]] = {}
    pending: dict[str, tuple[float, float, tuple[tuple[float, float], ...]]] = {}
    n_steps = round(scenario.duration_s / dt)
    rows: list[tuple[Any, ...]] = []
    append = rows.append
    report_every = max(1, n_steps // 200)
    all_vehicles = list(vehicles.values())
    for k in range(n_steps + 1):
        t = k * dt
        for vid, veh, fol, schedule in order:
            if fol is None:
                j = next_segment[vid]
                while j < len(schedule) and schedule[j].t_s <= t + 1e-9:
                    seg = schedule[j]
                    if seg.set_heading_rad is not None:
                        veh.set_heading(seg.set_heading_rad)
                    alt = seg.alt_m if seg.alt_m is not None else veh.command.alt_m
                    veh.send(HoldCommand(seg.speed_mps, seg.turn_rate_rad_s, alt))
                    j += 1
                next_segment[vid] = j
                st = veh.latest_state()
                cmd = veh.command
                append(
                    (
                        t,
                        vid,
                        st.north_m,
                        st.east_m,
                        st.alt_m,
                        st.heading_rad,
                        st.speed_mps,
                        st.turn_rate_rad_s,
                        cmd.speed_mps,
                        cmd.turn_rate_rad_s,
                        cmd.alt_m,
                        "",
                        "",
                        "",
                        "",
                        "",
                        "",
                        "",
                        int(veh.last_saturation.any),
                        "",
                    )
                )
                continue
            st = veh.latest_state()
            lst = vehicles[fol.leader].latest_state()
            sp = _setpoint_at(fol.spec, t) if fol.spec.setpoint_changes else fol.spec.setpoint
            if fol.last is None or k % fol.every == 0:
                _control(fol, t, st, lst, sp, plans, pending, scripted, vid)
            cmd, res = fol.last
            veh.send(cmd)
            _log_follower(append, t, vid, st, lst, sp, cmd, res, fol, dt, veh)
        if pending:
            plans.update(pending)
            pending.clear()
        if k < n_steps:
            for veh in all_vehicles:
                veh.advance()
        if progress is not None and k % report_every == 0:
            progress(k / n_steps if n_steps else 1.0)
    if progress is not None:
        progress(1.0)
    summaries = {}
    final = {r[1]: r for r in rows[-len(vehicles) :]}
    for vid, fol in followers.items():
        s = fol.stats
        r = final[vid]
        summaries[vid] = FollowerSummary(
            leader=fol.leader,
            controller=fol.name,
            final_range_error_m=r[14],
            final_bearing_error_rad=r[15],
            settle_time_s=s["settled_from"],
            max_abs_cmd_speed_mps=s["max_v"],
            max_abs_cmd_turn_rate_rad_s=s["max_w"],
            min_range_m=s["min_range"],
            control_energy=s["energy"],
            saturated_fraction=s["sat"] / max(1, s["n"]),
            events=dict(sorted(s["events"].items())),
        )
    return RunResult(scenario, rows, summaries, n_steps)


def _control(
    fol: _Follower,
    t: float,
    st: VehicleState,
    lst: VehicleState,
    sp: FormationSetpoint | LeaderFrameOffset,
    plans: dict[str, tuple[float, float, tuple[tuple[float, float], ...]]],
    pending: dict[str, tuple[float, float, tuple[tuple[float, float], ...]]],
    scripted: dict[str, tuple[ScheduleSegment, ...]],
    vid: str,
) -> None:
    """One controller update of a follower (at its own period) and the hold mapping."""
    kind = fol.leader_kind
    if kind is Pose:
        lead_in: Any = lst.pose()
    elif kind is LeaderPlan:
        if fol.leader in scripted:
            pdt = fol.plan_dt_s
            lp = _schedule_plan(scripted[fol.leader], t, pdt, 64)
        elif fol.leader in plans:
            start, pdt, inputs = plans[fol.leader]
            drop = max(0, math.floor((t - start) / pdt + 1e-9))
            lp = inputs[drop:]
        else:
            pdt, lp = fol.plan_dt_s, ()
        lead_in = LeaderPlan(lst, lp, pdt)
    else:
        lead_in = lst
    if fol.setpoint_kind is LeaderFrameOffset and isinstance(sp, FormationSetpoint):
        sp_in: Any = sp.to_offset()
    elif fol.setpoint_kind is FormationSetpoint and isinstance(sp, LeaderFrameOffset):
        sp_in = sp.to_setpoint()
    else:
        sp_in = sp
    res = fol.controller.step(t, st, lead_in, sp_in, fol.memory)
    fol.memory = res.memory
    if res.plan:
        start = res.info.get("plan_start_t_s", t + fol.plan_dt_s)
        if vid not in plans or plans[vid][0] != start:
            pending[vid] = (start, fol.plan_dt_s, tuple(res.plan))
    cmd, fol.hold_memory, sat = fol.hold.map(
        res.output, st, lst.alt_m + sp.alt_offset_m, fol.hold_memory
    )
    fol.last = (cmd, res)
    stats = fol.stats
    if res.events:
        ev = stats["events"]
        for e in res.events:
            ev[e.value] = ev.get(e.value, 0) + 1
    stats["sat"] += sat.speed or sat.turn_rate
    stats["n"] += 1


def _log_follower(
    append: Callable[[tuple[Any, ...]], None],
    t: float,
    vid: str,
    st: VehicleState,
    lst: VehicleState,
    sp: FormationSetpoint | LeaderFrameOffset,
    cmd: HoldCommand,
    res: ControllerStep,
    fol: _Follower,
    dt: float,
    veh: SimVehicle,
) -> None:
    dn = lst.north_m - st.north_m
    de = lst.east_m - st.east_m
    rng = math.hypot(dn, de)
    brg = (math.pi + math.atan2(de, dn) - lst.heading_rad) % (2.0 * math.pi)
    if isinstance(sp, FormationSetpoint):
        d_l, d_b = sp.range_m, sp.bearing_rad
    else:  # offsets: report the errors of the equivalent (l, η)
        d_l = math.hypot(sp.forward_m, sp.right_m)
        d_b = math.atan2(sp.right_m, sp.forward_m) if d_l > 0.0 else brg
    e_l = d_l - rng
    e_b = wrap_pi(d_b - brg)
    s = fol.stats
    v, w = cmd.speed_mps, cmd.turn_rate_rad_s
    s["energy"] += (v * v + w * w) * dt
    if abs(v) > s["max_v"]:
        s["max_v"] = abs(v)
    if abs(w) > s["max_w"]:
        s["max_w"] = abs(w)
    if rng < s["min_range"]:
        s["min_range"] = rng
    if abs(e_l) < SETTLE_RANGE_M and abs(e_b) < SETTLE_BEARING_RAD:
        if s["settled_from"] is None:
            s["settled_from"] = t
    else:
        s["settled_from"] = None
    u1, u2 = res.output.as_tuple()
    events = "|".join(sorted(e.value for e in res.events)) if res.events else ""
    append(
        (
            t,
            vid,
            st.north_m,
            st.east_m,
            st.alt_m,
            st.heading_rad,
            st.speed_mps,
            st.turn_rate_rad_s,
            v,
            w,
            cmd.alt_m,
            fol.leader,
            rng,
            brg,
            e_l,
            e_b,
            u1,
            u2,
            int(veh.last_saturation.any),
            events,
        )
    )


__all__ = ["LOG_COLUMNS", "Event", "RunResult", "run"]
