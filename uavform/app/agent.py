"""One follower's upper layer, shared by every way of running a fleet.

:class:`FollowerAgent` holds a follower's controller, its memory, the hold-command mapping
and the per-run statistics (:mod:`uavform.app.agent_stats`); the MPC plans that leaders
publish (§5.3 step 2(d)) travel on a :class:`~uavform.app.plans.PlanBoard`.  The lockstep
runner (:mod:`uavform.app.runner`) and the MAVLink runner (:mod:`uavform.app.mavlink_run`)
drive the same agents — the same controller code runs in every setting.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from uavform.app.agent_stats import (
    LOG_COLUMNS,
    SETTLE_BEARING_RAD,
    SETTLE_RANGE_M,
    FollowerStats,
    FollowerSummary,
    leader_row,
)
from uavform.app.plans import Plan, PlanBoard, schedule_plan, segment_at, setpoint_at
from uavform.controllers import registry
from uavform.controllers.base import ControllerStep, ExtendedInput, LeaderPlan
from uavform.governor import GovernorMemory, govern
from uavform.hold import HoldMapper
from uavform.kinematics import relative_polar
from uavform.prediction import channel_terms, extrapolate, predict_own_terms, predictor_model
from uavform.scenario import FollowerSpec, ScheduleSegment
from uavform.supervision import (
    LinkMode,
    LinkSample,
    SupervisorMemory,
    SupervisorSettings,
    supervise,
)
from uavform.types import (
    FormationSetpoint,
    HoldCommand,
    LeaderFrameOffset,
    Pose,
    VehicleLimits,
    VehicleState,
    wrap_pi,
)


class FollowerAgent:
    """A follower's controller, memory, hold mapping and statistics."""

    __slots__ = (
        "controller",
        "direct",
        "every",
        "fallback",
        "fallback_kinds",
        "fallback_memory",
        "gov_memory",
        "governor",
        "hold",
        "hold_memory",
        "in_flight",
        "kinds",
        "last",
        "leader",
        "leader_kind",
        "leader_schedule",
        "link_mode",
        "memory",
        "metrics_from_s",
        "n_horizon",
        "name",
        "period_s",
        "plan_dt_s",
        "predictor",
        "setpoint_kind",
        "spec",
        "stats",
        "successor",
        "successor_setpoint",
        "sup_memory",
        "sup_settings",
        "switches",
        "vid",
    )

    def __init__(
        self,
        spec: FollowerSpec,
        dt_s: float,
        limits: VehicleLimits,
        own: VehicleState,
        leader_schedule: tuple[ScheduleSegment, ...] = (),
        successor: FollowerSpec | None = None,
        metrics_from_s: float = 0.0,
    ) -> None:
        self.spec = spec
        self.metrics_from_s = metrics_from_s
        self.vid = spec.follower
        self.leader = spec.leader
        self.name = spec.controller.type
        self.period_s = spec.controller.period_s
        self.controller = registry.build(spec.controller.type, spec.controller.settings)
        self.memory = self.controller.reset()
        self.every = round(spec.controller.period_s / dt_s)
        self.hold = HoldMapper(limits, spec.controller.period_s, spec.controller.hold)
        self.hold_memory = self.hold.reset(own)
        self.leader_kind = getattr(self.controller, "leader_input", VehicleState)
        self.setpoint_kind = getattr(self.controller, "setpoint_input", None)
        self.kinds = (self.leader_kind, self.setpoint_kind)
        #: the law reads the leader's state and an (l, η) set point as they are (what
        #: :meth:`_law` would hand it): called directly
        self.direct = self.leader_kind is VehicleState and self.setpoint_kind in (
            None,
            FormationSetpoint,
        )
        #: the reference governor (uavform.governor), None when it is off
        gov = spec.controller.governor
        self.governor = gov if gov.enabled else None
        # link supervision (uavform.supervision): the fallback is stepped every update
        # (shadow), so its memory is warm when the link degrades
        fb = spec.fallback
        self.fallback = registry.build(fb.type, fb.settings) if fb is not None else None
        self.fallback_memory = self.fallback.reset() if self.fallback is not None else None
        self.fallback_kinds = (
            getattr(self.fallback, "leader_input", VehicleState),
            getattr(self.fallback, "setpoint_input", None),
        )
        self.sup_settings = spec.supervision or SupervisorSettings()
        #: a successor flies this (its lost root's schedule) instead of the failsafe
        self.leader_schedule = leader_schedule if spec.successor else ()
        #: a sibling of a successor: when the leader is lost it re-attaches to that successor
        #: (its own slot about the lost leader, re-expressed about the successor's)
        self.successor = (
            successor.follower if successor is not None and not spec.successor else None
        )
        self.successor_setpoint = (
            sibling_setpoint(spec.setpoint, successor.setpoint) if self.successor else None
        )
        self.sup_memory = SupervisorMemory()
        self.link_mode = LinkMode.PRIMARY
        #: (t_s, from mode, to mode, reason) of every switch
        self.switches: list[tuple[float, str, str, str]] = []
        # spacing of the plans this controller publishes and expects (its own δT)
        self.plan_dt_s = float(getattr(spec.controller.settings, "dt_s", spec.controller.period_s))
        self.last: tuple[HoldCommand, ControllerStep] | None = None
        # dead-time compensation: the commands sent within the assumed dead time
        hold = spec.controller.hold
        n_delay = round(hold.dead_time_s / spec.controller.period_s)
        #: the predicted horizon (periods); the queue is longer when the speed channel's
        #: dead time is (prediction.channel_terms)
        self.n_horizon = n_delay
        n_queue = max(n_delay, round(hold.speed_dead_time_s / spec.controller.period_s))
        # (before the first command, assume the vehicle holds what it is doing); kept as
        # the predictor's terms of each command (its own products, computed once)
        self.predictor = (
            predictor_model(hold.tau_speed_s, hold.tau_turn_s, spec.controller.period_s)
            if n_delay
            else None
        )
        self.in_flight: deque[tuple[float, ...]] | None = (
            deque(
                [self.predictor.planar_terms(own.speed_mps, own.turn_rate_rad_s)] * n_queue,
                maxlen=n_queue,
            )
            if self.predictor is not None
            else None
        )
        self.gov_memory: GovernorMemory | None = None
        self.stats = FollowerStats(metrics_from_s)

    def due(self, k: int) -> bool:
        """Whether the controller updates at tick ``k`` (its own period, ZOH in between)."""
        return self.last is None or k % self.every == 0

    def update(
        self,
        t: float,
        st: VehicleState,
        lst: VehicleState,
        sp: FormationSetpoint | LeaderFrameOffset,
        board: PlanBoard,
        link: LinkSample | None = None,
    ) -> tuple[HoldCommand, ControllerStep]:
        """One controller step and the hold mapping; returns (command, step).  ``link``:
        the leader link as the follower sees it (None: a perfect link, no supervision)."""
        if link is not None:
            self._supervise(t, link)
        in_flight, pred = self.in_flight, self.predictor
        st_ctrl, t_ctrl = st, t
        if in_flight is not None and pred is not None:  # the law where the command acts
            n = self.n_horizon
            terms = in_flight if len(in_flight) == n else channel_terms(in_flight, n)
            st_ctrl = predict_own_terms(st, terms, self.period_s, pred)
            t_ctrl = t + (st_ctrl.t_s - st.t_s)
            if self.leader_kind is not Pose:
                lst = extrapolate(lst, st_ctrl.t_s - lst.t_s)
        mode = self.link_mode
        if mode is LinkMode.LOST:
            return self._failsafe(t, st_ctrl)
        gov = self.governor
        if gov is not None and isinstance(sp, FormationSetpoint):
            rng, brg, _ = relative_polar(
                lst.north_m, lst.east_m, lst.heading_rad,
                st_ctrl.north_m, st_ctrl.east_m, st_ctrl.heading_rad,
            )  # fmt: skip
            sp, self.gov_memory = govern(rng, brg, sp, self.gov_memory, gov, self.period_s)
        if self.direct and type(sp) is FormationSetpoint:  # the law takes them as they are
            res = self.controller.step(t_ctrl, st_ctrl, lst, sp, self.memory)
        else:
            res = self._law(
                self.controller, self.memory, self.kinds, t, t_ctrl, st_ctrl, lst, sp, board
            )
        self.memory = res.memory
        if self.fallback is not None:
            fres = self._law(
                self.fallback, self.fallback_memory, self.fallback_kinds,
                t, t_ctrl, st_ctrl, lst, sp, board,
            )  # fmt: skip
            self.fallback_memory = fres.memory
            if mode is LinkMode.DEGRADED:
                res = fres
        if res.plan:
            start = res.info.get("plan_start_t_s", t + self.plan_dt_s)
            board.publish(self.vid, start, self.plan_dt_s, tuple(res.plan))
        cmd, self.hold_memory, sat = self.hold.map(
            res.output, st_ctrl, lst.alt_m + sp.alt_offset_m, self.hold_memory
        )
        return self._done(cmd, res, sat.speed or sat.turn_rate)

    def _law(
        self,
        controller: Any,
        memory: Any,
        kinds: tuple[Any, Any],
        t: float,
        t_ctrl: float,
        st_ctrl: VehicleState,
        lst: VehicleState,
        sp: FormationSetpoint | LeaderFrameOffset,
        board: PlanBoard,
    ) -> ControllerStep:
        kind, sp_kind = kinds
        if kind is Pose:
            lead_in: Any = lst.pose()
        elif kind is LeaderPlan:
            lp, pdt = board.plan_for(self.leader, t, self.plan_dt_s)
            lead_in = LeaderPlan(lst, lp, pdt)
        else:
            lead_in = lst
        if sp_kind is LeaderFrameOffset and isinstance(sp, FormationSetpoint):
            sp_in: Any = sp.to_offset()
        elif sp_kind is FormationSetpoint and isinstance(sp, LeaderFrameOffset):
            sp_in = sp.to_setpoint()
        else:
            sp_in = sp
        return controller.step(t_ctrl, st_ctrl, lead_in, sp_in, memory)

    def _supervise(self, t: float, link: LinkSample) -> None:
        before = self.link_mode
        mode, self.sup_memory, why = supervise(
            t, self.period_s, link, self.sup_memory, self.sup_settings
        )
        self.link_mode = mode  # DEGRADED without a fallback: the primary law goes on
        if why is None:
            return
        self.switches.append((t, before.value, mode.value, why))
        stats = self.stats
        stats.count(f"link_{mode.value}")
        if mode is LinkMode.LOST and self.leader_schedule:
            stats.count("successor")  # flies the lost root's schedule
        if (
            mode is LinkMode.LOST
            and self.successor is not None
            and self.successor_setpoint is not None
            and self.leader != self.successor
        ):
            # re-attach to the lost leader's successor: a new leader and slot from the next
            # update on (this one flies the failsafe), fresh memories (C3's tracker would
            # see the jump), the new link supervised afresh
            self.switches.append((t, "lost", "reattached", f"to successor {self.successor}"))
            stats.count("reattached")
            self.leader = self.successor
            self.memory = self.controller.reset()
            self.gov_memory = None
            if self.fallback is not None:
                self.fallback_memory = self.fallback.reset()
            self.sup_memory = SupervisorMemory()

    def _failsafe(self, t: float, st: VehicleState) -> tuple[HoldCommand, ControllerStep]:
        """Leader lost: keep the last speed and altitude, hold the heading (turn rate 0) —
        or, a successor, fly the lost root's schedule in its place."""
        last = self.last[0] if self.last is not None else None
        speed = last.speed_mps if last is not None else st.speed_mps
        alt = last.alt_m if last is not None else st.alt_m
        turn = 0.0
        seg = segment_at(self.leader_schedule, t) if self.leader_schedule else None
        if seg is not None:
            speed, turn = seg.speed_mps, seg.turn_rate_rad_s
            alt = seg.alt_m + self.spec.setpoint.alt_offset_m if seg.alt_m is not None else alt
        cmd, sat = self.hold.limits.clamp(HoldCommand(speed, turn, alt))
        info = {"failsafe": 1.0, "successor": float(seg is not None)}
        res = ControllerStep(ExtendedInput(0.0, 0.0), None, frozenset(), info)
        return self._done(cmd, res, sat.speed or sat.turn_rate)

    def _done(
        self, cmd: HoldCommand, res: ControllerStep, saturated: bool
    ) -> tuple[HoldCommand, ControllerStep]:
        in_flight, pred = self.in_flight, self.predictor
        if in_flight is not None and pred is not None:  # kept as the predictor's terms
            in_flight.append(pred.planar_terms(cmd.speed_mps, cmd.turn_rate_rad_s))
        self.last = last = (cmd, res)
        self.stats.update(res.events, saturated)
        return last

    def record(
        self,
        t: float,
        st: VehicleState,
        lst: VehicleState,
        sp: FormationSetpoint | LeaderFrameOffset,
        dt: float,
        saturated: bool,
    ) -> tuple[Any, ...]:
        """The log row of this tick (the command in force) and the statistics update."""
        cmd, res = self.last  # type: ignore[misc]
        rng, brg, _ = relative_polar(
            lst.north_m, lst.east_m, lst.heading_rad, st.north_m, st.east_m, st.heading_rad
        )  # (4.7)-(4.8)
        if isinstance(sp, FormationSetpoint):
            d_l, d_b = sp.range_m, sp.bearing_rad
        else:  # offsets: report the errors of the equivalent (l, η)
            d_l = math.hypot(sp.forward_m, sp.right_m)
            d_b = math.atan2(sp.right_m, sp.forward_m) if d_l > 0.0 else brg
        e_l = d_l - rng
        e_b = wrap_pi(d_b - brg)
        v, w = cmd.speed_mps, cmd.turn_rate_rad_s
        self.stats.add(t, rng, e_l, e_b, v, w, dt, st.speed_mps, st.turn_rate_rad_s)
        u1, u2 = res.output.as_tuple()
        events = "|".join(sorted(e.value for e in res.events)) if res.events else ""
        return (
            t, self.vid, st.north_m, st.east_m, st.alt_m, st.heading_rad, st.speed_mps,
            st.turn_rate_rad_s, v, w, cmd.alt_m, self.leader, rng, brg, e_l, e_b, u1, u2,
            int(saturated), events,
        )  # fmt: skip

    def summary(self) -> FollowerSummary:
        return self.stats.summary(self.leader, self.name)


def sibling_setpoint(
    own: FormationSetpoint | LeaderFrameOffset, successor: FormationSetpoint | LeaderFrameOffset
) -> FormationSetpoint | LeaderFrameOffset | None:
    """A follower's slot about its leader's successor: both slots as offsets in the lost
    leader's frame, their difference (the successor flies the leader's schedule, so its
    frame is the leader's, shifted); as (l, η) when that is a valid (4.5) set point, else
    as the offset (None if it is degenerate)."""
    a = own.to_offset() if isinstance(own, FormationSetpoint) else own
    b = successor.to_offset() if isinstance(successor, FormationSetpoint) else successor
    fwd, right = a.forward_m - b.forward_m, a.right_m - b.right_m
    if math.hypot(fwd, right) < 1e-6:
        return None
    off = LeaderFrameOffset(fwd, right, a.alt_offset_m - b.alt_offset_m)
    try:
        return off.to_setpoint()
    except ValueError:  # ahead of the successor: only offset-based controllers fly it
        return off


__all__ = [
    "LOG_COLUMNS",
    "SETTLE_BEARING_RAD",
    "SETTLE_RANGE_M",
    "FollowerAgent",
    "FollowerSummary",
    "Plan",
    "PlanBoard",
    "leader_row",
    "schedule_plan",
    "segment_at",
    "setpoint_at",
    "sibling_setpoint",
]
