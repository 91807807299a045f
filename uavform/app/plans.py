"""Schedules and published plans: what a follower knows of where its leader is going.

A scripted vehicle flies a schedule of segments (:func:`segment_at`); a follower's set point
may change at run time (:func:`setpoint_at`, §7.3.1); the MPC leaders publish the input
sequences they plan (§5.3 step 2(d)) on a :class:`PlanBoard`, scripted leaders their
schedule sampled (:func:`schedule_plan`) — or, when their manoeuvres are shaped
(uavform.shaping), the commands they will send (:func:`uavform.shaping.shaped_plan`).
Split from :mod:`uavform.app.agent`, which re-exports these names.
"""

from __future__ import annotations

import math

from uavform.scenario import FollowerSpec, ScheduleSegment
from uavform.types import FormationSetpoint, LeaderFrameOffset

Plan = tuple[tuple[float, float], ...]
#: the inputs of a scripted vehicle's plan (its schedule sampled, or its shaped commands)
PLAN_LENGTH = 64


def segment_at(schedule: tuple[ScheduleSegment, ...], t_s: float) -> ScheduleSegment | None:
    """The schedule segment in force at ``t_s`` (None before the first)."""
    seg = None
    for s in schedule:
        if s.t_s <= t_s + 1e-9:
            seg = s
        else:
            break
    return seg


def setpoint_at(f: FollowerSpec, t_s: float) -> FormationSetpoint | LeaderFrameOffset:
    """The follower's set point in force at ``t_s`` (runtime changes, §7.3.1)."""
    sp = f.setpoint
    for t_change, new in f.setpoint_changes:
        if t_change <= t_s + 1e-9:
            sp = new
    return sp


def schedule_plan(schedule: tuple[ScheduleSegment, ...], t_s: float, dt_s: float, n: int) -> Plan:
    """A scripted leader's plan: its schedule sampled every ``dt_s`` from ``t_s``."""
    out = []
    for i in range(n):
        seg = segment_at(schedule, t_s + i * dt_s)
        out.append((seg.speed_mps, seg.turn_rate_rad_s) if seg else (0.0, 0.0))
    return tuple(out)


class PlanBoard:
    """Published plans: vehicle → (start t_s, spacing s, inputs).  A plan computed during a
    tick is transmitted over the interval: visible from the next tick (``commit``)."""

    def __init__(self, schedules: dict[str, tuple[ScheduleSegment, ...]]) -> None:
        self.schedules = schedules
        self.plans: dict[str, tuple[float, float, Plan]] = {}
        self.pending: dict[str, tuple[float, float, Plan]] = {}

    def publish(self, vid: str, start_t_s: float, dt_s: float, plan: Plan) -> None:
        if vid not in self.plans or self.plans[vid][0] != start_t_s:
            self.pending[vid] = (start_t_s, dt_s, plan)

    def commit(self) -> None:
        if self.pending:
            self.plans.update(self.pending)
            self.pending.clear()

    def plan_for(self, leader: str, t_s: float, dt_s: float) -> tuple[Plan, float]:
        """(inputs from ``t_s`` on, spacing) of a leader's plan as a follower sees it: the
        plan it published (an MPC's, or a shaped scripted vehicle's commands), else its
        schedule sampled."""
        if leader in self.plans:
            start, pdt, inputs = self.plans[leader]
            drop = max(0, math.floor((t_s - start) / pdt + 1e-9))
            return inputs[drop:], pdt
        if leader in self.schedules:
            return schedule_plan(self.schedules[leader], t_s, dt_s, PLAN_LENGTH), dt_s
        return (), dt_s


__all__ = ["PLAN_LENGTH", "Plan", "PlanBoard", "schedule_plan", "segment_at", "setpoint_at"]
