"""The step-test plan of a holding-mode autopilot's identification (4.3): which hold
commands to fly, for how long, staying inside the vehicle's limits, and how to slice the
recorded response into :class:`~uavform.identification.StepRecord` per channel.  Pure."""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from uavform.errors import InvalidValueError
from uavform.identification import Channel, StepRecord, _array, _validate
from uavform.types import HoldCommand, VehicleLimits


# -- step-test plan ------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class PlanSegment:
    """Hold ``command`` over [t_start_s, t_start_s + duration_s); ``channel``: the channel
    under test (None: a trim or base hold)."""

    t_start_s: float
    command: HoldCommand
    channel: Channel | None
    label: str
    duration_s: float


@dataclass(frozen=True, slots=True)
class StepWindow:
    """Samples in [t_from_s, t_to_s) make the record of one step: ``pre_s`` of the hold
    before it, the step and the hold that returns from it."""

    segment: PlanSegment
    t_from_s: float
    t_to_s: float


@dataclass(frozen=True, slots=True)
class StepPlan:
    """A safe step-test sequence about a straight-and-level ``trim``: speed up and down,
    turn rate both ways at the trim speed and at a second speed, altitude up and down, each
    held ``hold_s`` (altitude steps also for the climb/sink at the limit), back to trim
    between steps and at the end.  A step uses at most ``margin`` of the distance from trim
    to a limit (speed range, |turn rate|, ``min_alt_m``).  ``altitude`` False (a ground
    vehicle): no altitude steps, and the trim's altitude is not checked."""

    trim: HoldCommand
    limits: VehicleLimits
    hold_s: float = 20.0
    speed_step_mps: float = 3.0
    turn_step_rad_s: float = 0.15
    alt_step_m: float = 20.0
    min_alt_m: float = 20.0
    margin: float = 0.4
    pre_s: float = 2.0
    altitude: bool = True
    segments: tuple[PlanSegment, ...] = field(init=False, repr=False, default=())

    def __post_init__(self) -> None:
        _validate(self, ("hold_s", "speed_step_mps", "turn_step_rad_s", "alt_step_m"))
        lim, v0, h0, m = self.limits, self.trim.speed_mps, self.trim.alt_m, self.margin
        if not 0.0 < m < 1.0:
            raise InvalidValueError("margin", m, "within (0, 1)")
        if not 0.0 <= self.pre_s <= self.hold_s:
            raise InvalidValueError("pre_s", self.pre_s, f"within [0, hold_s = {self.hold_s}]")
        if not lim.min_speed_mps < v0 < lim.max_speed_mps:
            allowed = f"within ({lim.min_speed_mps}, {lim.max_speed_mps})"
            raise InvalidValueError("trim.speed_mps", v0, allowed)
        if self.trim.turn_rate_rad_s != 0.0:
            raise InvalidValueError("trim.turn_rate_rad_s", self.trim.turn_rate_rad_s, "0")
        if self.altitude and not h0 > self.min_alt_m:
            raise InvalidValueError("trim.alt_m", h0, f"> min_alt_m ({self.min_alt_m})")
        up = min(self.speed_step_mps, m * (lim.max_speed_mps - v0))
        down = min(self.speed_step_mps, m * (v0 - lim.min_speed_mps))
        w = min(self.turn_step_rad_s, m * lim.max_turn_rate_rad_s)
        climb, sink = self.alt_step_m, min(self.alt_step_m, m * (h0 - self.min_alt_m))
        v1 = v0 + up if lim.max_speed_mps - v0 >= v0 - lim.min_speed_mps else v0 - down
        T, trim, straight = self.hold_s, (self.trim, None, "trim"), HoldCommand(v1, 0.0, h0)
        t_up, t_down = lim.max_climb_rate_mps, lim.max_sink_rate_mps
        S, W, A = Channel.SPEED, Channel.TURN_RATE, Channel.ALTITUDE
        plan = [
            (trim, T),
            ((HoldCommand(v0 + up, 0.0, h0), S, "speed up"), T), (trim, T),
            ((HoldCommand(v0 - down, 0.0, h0), S, "speed down"), T), (trim, T),
            ((HoldCommand(v0, w, h0), W, f"turn right at {v0:g} m/s"), T), (trim, T),
            ((HoldCommand(v0, -w, h0), W, f"turn left at {v0:g} m/s"), T), (trim, T),
            ((straight, None, f"straight at {v1:g} m/s"), T),
            ((HoldCommand(v1, w, h0), W, f"turn right at {v1:g} m/s"), T),
            ((straight, None, f"straight at {v1:g} m/s"), T),
            ((HoldCommand(v1, -w, h0), W, f"turn left at {v1:g} m/s"), T), (trim, T),
        ]  # fmt: skip
        if self.altitude:
            plan += [
                ((HoldCommand(v0, 0.0, h0 + climb), A, "climb"), T + climb / t_up),
                (trim, T + climb / t_down),
                ((HoldCommand(v0, 0.0, h0 - sink), A, "descend"), T + sink / t_down),
                (trim, T + sink / t_up),
            ]
        segs, t = [], 0.0
        for (cmd, channel, label), duration in plan:
            segs.append(PlanSegment(t, cmd, channel, label, duration))
            t += duration
        object.__setattr__(self, "segments", tuple(segs))

    @property
    def duration_s(self) -> float:
        return self.segments[-1].t_start_s + self.segments[-1].duration_s

    def command_at(self, t_s: float) -> HoldCommand:
        """The command in force at ``t_s`` (the first before 0, trim after the end)."""
        if t_s >= self.duration_s:
            return self.trim
        i = bisect.bisect_right([s.t_start_s for s in self.segments], t_s) - 1
        return self.segments[max(i, 0)].command

    def windows(self) -> tuple[StepWindow, ...]:
        """One window per step under test (each step is followed by a base hold)."""
        segs, pre = self.segments, self.pre_s
        return tuple(
            StepWindow(s, s.t_start_s - pre, segs[i + 1].t_start_s + segs[i + 1].duration_s)
            for i, s in enumerate(segs)
            if s.channel is not None
        )

    def records(self, t_s, speed_mps, turn_rate_rad_s, alt_m, commands=None):
        """Slice a run of the plan into one :class:`StepRecord` per window.  ``commands``:
        the (V_c, ω_c, h_c) sent at each sample (N×3, or HoldCommands); None: the plan's."""
        t = _array("t_s", t_s)
        named = (("speed_mps", speed_mps), ("turn_rate_rad_s", turn_rate_rad_s), ("alt_m", alt_m))
        resp = [_array(name, v, t.size) for name, v in named]
        cmds = [self.command_at(x) for x in t] if commands is None else list(commands)
        if cmds and isinstance(cmds[0], HoldCommand):
            cmds = [(c.speed_mps, c.turn_rate_rad_s, c.alt_m) for c in cmds]
        cmd = np.asarray(cmds, float)
        if cmd.shape != (t.size, 3):
            raise InvalidValueError("commands", f"shape {cmd.shape}", f"({t.size}, 3)")
        out = []
        for w in self.windows():
            m = (t >= w.t_from_s) & (t < w.t_to_s)
            ch = w.segment.channel
            col = (Channel.SPEED, Channel.TURN_RATE, Channel.ALTITUDE).index(ch)
            speed = resp[0][m] if ch is Channel.TURN_RATE else None
            out.append(StepRecord(ch, t[m], cmd[m, col], resp[col][m], speed, w.segment.label))
        return tuple(out)
