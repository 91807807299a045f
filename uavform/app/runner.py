"""Lockstep simulation runner: N simulated vehicles, scripted roots, controlled followers.

Each control period δT: command the scripted vehicles from their schedules; step the
followers' agents in leader-before-follower order (each controller at its own period,
zero-order hold in between; a follower sees its leader's state after the leader's command
of this tick); log; advance every vehicle by δT (exact-in-the-linear-channels integration,
:class:`uavform.models.HoldingStep`).  Deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sim.vehicle import InitialState, SimVehicle
from uavform.app.agent import (
    LOG_COLUMNS,
    FollowerAgent,
    FollowerSummary,
    PlanBoard,
    leader_row,
    setpoint_at,
)
from uavform.scenario import Scenario, VehicleSpec
from uavform.types import HoldCommand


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


def make_vehicle(v: VehicleSpec, dt_s: float, substeps: int) -> SimVehicle:
    i = v.initial
    return SimVehicle(
        v.kind,
        InitialState(i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, i.turn_rate_rad_s),
        v.limits,
        v.autopilot,
        dt_s,
        substeps,
    )


def run(scenario: Scenario, progress: Callable[[float], None] | None = None) -> RunResult:
    """Run a scenario to its end; returns the log rows and per-follower summaries."""
    dt = scenario.dt_s
    vehicles = {v.id: make_vehicle(v, dt, scenario.substeps) for v in scenario.vehicles}
    agents = {
        f.follower: FollowerAgent(
            f, dt, vehicles[f.follower].limits, vehicles[f.follower].latest_state()
        )
        for f in scenario.followers
    }
    scripted = {v.id: v.schedule for v in scenario.vehicles if v.id not in agents}
    board = PlanBoard(scripted)
    order = [
        (vid, vehicles[vid], agents.get(vid), scripted.get(vid, ()))
        for vid in scenario.graph.topological_order()
    ]
    next_segment = dict.fromkeys(scripted, 0)
    n_steps = round(scenario.duration_s / dt)
    rows: list[tuple[Any, ...]] = []
    append = rows.append
    report_every = max(1, n_steps // 200)
    all_vehicles = list(vehicles.values())
    for k in range(n_steps + 1):
        t = k * dt
        for vid, veh, agent, schedule in order:
            if agent is None:
                j = next_segment[vid]
                while j < len(schedule) and schedule[j].t_s <= t + 1e-9:
                    seg = schedule[j]
                    if seg.set_heading_rad is not None:
                        veh.set_heading(seg.set_heading_rad)
                    alt = seg.alt_m if seg.alt_m is not None else veh.command.alt_m
                    veh.send(HoldCommand(seg.speed_mps, seg.turn_rate_rad_s, alt))
                    j += 1
                next_segment[vid] = j
                append(leader_row(t, vid, veh.latest_state(), veh.command, veh.last_saturation.any))
                continue
            st = veh.latest_state()
            lveh = vehicles[agent.leader]
            lst = lveh.reference_state() if agent.leader in scripted else lveh.latest_state()
            spec = agent.spec
            sp = setpoint_at(spec, t) if spec.setpoint_changes else spec.setpoint
            if agent.due(k):
                cmd, _ = agent.update(t, st, lst, sp, board)
            else:
                cmd = agent.last[0]  # type: ignore[index]
            veh.send(cmd)
            append(agent.record(t, st, lst, sp, dt, veh.last_saturation.any))
        board.commit()
        if k < n_steps:
            for veh in all_vehicles:
                veh.advance()
        if progress is not None and k % report_every == 0:
            progress(k / n_steps if n_steps else 1.0)
    if progress is not None:
        progress(1.0)
    return RunResult(scenario, rows, {vid: a.summary() for vid, a in agents.items()}, n_steps)


__all__ = ["LOG_COLUMNS", "RunResult", "make_vehicle", "run"]
