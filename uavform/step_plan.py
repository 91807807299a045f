"""The step-test plan of a holding-mode autopilot's identification (4.3): which hold
commands to fly, for how long, staying inside the vehicle's limits, and how to slice the
recorded response into :class:`~uavform.identification.StepRecord` per channel.  Pure.

Sine dwells (:class:`SineDwellPlan`, ``uavform identify --sine-dwells``): the speed
channel's frequency response about the trim, which a step test misses where a formation
loop closes (0.2-0.6 Hz).  For each frequency f (increasing), a segment commanding
V_c = V_trim + A·sin(2πf(t − t₀)) from its start t₀, evaluated at each sample time
(:meth:`PlanSegment.command_at`), then ``gap_s`` at trim.  The segment's first
min(1/f, ``settle_max_s``) settle (not used), the next max(``min_cycles``,
⌈``cycles_per_hz``·f⌉) whole periods are measured (:func:`dwell_windows`), and it runs on
to the next zero of the sine (so the command comes back to trim without a jump).  Safe by
construction: V_trim ± A within ``margin`` of the way to the speed limits, 0 < f <
1/(8·dt) (a quarter of the control period's Nyquist).  :func:`dwell_responses` gives
y/u per window (:func:`uavform.frequency_response.sine_gain` of the commands sent against
the measured speed)."""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from uavform.errors import InvalidValueError
from uavform.frequency_response import ResponsePoint, sine_gain
from uavform.identification import Channel, StepRecord, _array, _validate
from uavform.types import HoldCommand, VehicleLimits, require_finite

#: the default frequencies of ``uavform identify --sine-dwells`` [Hz]
DEFAULT_DWELL_FREQS_HZ = (
    0.06, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7, 0.85, 1.0,
)  # fmt: skip
#: the default ±amplitude of a dwell's speed command [m/s]
DEFAULT_DWELL_AMPLITUDE_MPS = 0.2


@dataclass(frozen=True, slots=True)
class SineDwell:
    """A sine about a segment's command: ``amplitude_mps``·sin(2π·``freq_hz``·(t − t₀)) on
    its speed, t₀ the segment's start; the first ``settle_s`` are not used, the next
    ``measure_s`` (whole periods) are the measured window."""

    freq_hz: float
    amplitude_mps: float
    settle_s: float
    measure_s: float

    def offset_mps(self, t_rel_s: float) -> float:
        """The speed command's offset from trim ``t_rel_s`` after the dwell's start."""
        return self.amplitude_mps * math.sin(2.0 * math.pi * self.freq_hz * t_rel_s)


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
    #: a sine dwell about ``command`` (None: ``command`` held as it is)
    dwell: SineDwell | None = None

    def command_at(self, t_s: float) -> HoldCommand:
        """The command at plan time ``t_s`` (the segment's own, or its dwell's sine)."""
        d, c = self.dwell, self.command
        if d is None:
            return c
        return HoldCommand(c.speed_mps + d.offset_mps(t_s - self.t_start_s), c.turn_rate_rad_s,
                           c.alt_m)  # fmt: skip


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


# -- sine dwells ---------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SineDwellPlan:
    """Sine dwells of the speed command about a straight-and-level ``trim`` (module
    docstring), one command per control period ``dt_s``; segments from t = 0 (an
    :class:`~uavform.app.identify.IdentifyPlan` flies them after its steps)."""

    trim: HoldCommand
    limits: VehicleLimits
    dt_s: float
    amplitude_mps: float = DEFAULT_DWELL_AMPLITUDE_MPS
    freqs_hz: tuple[float, ...] = DEFAULT_DWELL_FREQS_HZ
    margin: float = 0.4
    gap_s: float = 4.0
    settle_max_s: float = 5.0
    min_cycles: int = 4
    cycles_per_hz: float = 12.0
    segments: tuple[PlanSegment, ...] = field(init=False, repr=False, default=())

    def __post_init__(self) -> None:
        require_finite(self)
        _validate(self, ("dt_s", "gap_s", "settle_max_s", "cycles_per_hz"))
        lim, v0, m, a = self.limits, self.trim.speed_mps, self.margin, self.amplitude_mps
        if not 0.0 < m < 1.0:
            raise InvalidValueError("margin", m, "within (0, 1)")
        if isinstance(self.min_cycles, bool) or not (
            isinstance(self.min_cycles, int) and self.min_cycles >= 2
        ):
            raise InvalidValueError("min_cycles", self.min_cycles, "a whole number >= 2")
        if not lim.min_speed_mps < v0 < lim.max_speed_mps:
            allowed = f"within ({lim.min_speed_mps}, {lim.max_speed_mps})"
            raise InvalidValueError("trim.speed_mps", v0, allowed)
        if self.trim.turn_rate_rad_s != 0.0:
            raise InvalidValueError("trim.turn_rate_rad_s", self.trim.turn_rate_rad_s, "0")
        a_max = m * min(lim.max_speed_mps - v0, v0 - lim.min_speed_mps)
        if not 0.0 < a <= a_max:
            raise InvalidValueError(
                "amplitude_mps", a,
                f"within (0, {a_max:.6g}] m/s (trim {v0:g} m/s ± A within {m:g} of the way to "
                f"the speed limits {lim.min_speed_mps:g}-{lim.max_speed_mps:g} m/s)",
            )  # fmt: skip
        f_max = 1.0 / (8.0 * self.dt_s)
        freqs = self.freqs_hz
        allowed = (
            f"distinct frequencies within (0, {f_max:.6g}) Hz (a quarter of the Nyquist "
            f"frequency of the {self.dt_s:g} s control period)"
        )
        if (
            not isinstance(freqs, tuple)
            or not freqs
            or any(isinstance(f, bool) or not isinstance(f, int | float) for f in freqs)
            or not all(math.isfinite(f) and 0.0 < f < f_max for f in freqs)
            or len(set(freqs)) != len(freqs)
        ):
            raise InvalidValueError("freqs_hz", freqs, allowed)
        segs, t, trim = [], 0.0, self.trim
        for f in sorted(float(x) for x in freqs):
            period = 1.0 / f
            settle = min(period, self.settle_max_s)
            cycles = max(self.min_cycles, math.ceil(self.cycles_per_hz * f - 1e-9))
            measure = cycles * period
            # on to the next zero of the sine: back at trim without a jump
            half_periods = math.ceil(2.0 * f * (settle + measure) - 1e-9)
            duration = half_periods * 0.5 * period
            dwell = SineDwell(f, a, settle, measure)
            label = f"sine dwell {f:g} Hz ±{a:g} m/s"
            segs.append(PlanSegment(t, trim, Channel.SPEED, label, duration, dwell))
            t += duration
            segs.append(PlanSegment(t, trim, None, "trim", self.gap_s))
            t += self.gap_s
        object.__setattr__(self, "segments", tuple(segs))

    @property
    def duration_s(self) -> float:
        return self.segments[-1].t_start_s + self.segments[-1].duration_s

    def command_at(self, t_s: float) -> HoldCommand:
        """The command at ``t_s`` (trim before 0 and after the end)."""
        if t_s < 0.0 or t_s >= self.duration_s:
            return self.trim
        i = bisect.bisect_right([s.t_start_s for s in self.segments], t_s) - 1
        return self.segments[i].command_at(t_s)

    def windows(self) -> tuple[StepWindow, ...]:
        return dwell_windows(self.segments)


def dwell_windows(segments: Sequence[PlanSegment]) -> tuple[StepWindow, ...]:
    """The measured window of each sine-dwell segment (after its settle, whole periods)."""
    out = []
    for s in segments:
        if s.dwell is not None:
            t_from = s.t_start_s + s.dwell.settle_s
            out.append(StepWindow(s, t_from, t_from + s.dwell.measure_s))
    return tuple(out)


def dwell_responses(
    windows: Sequence[StepWindow], t_s, cmd_speed_mps, speed_mps
) -> tuple[ResponsePoint, ...]:
    """speed / speed command at each window's frequency
    (:func:`~uavform.frequency_response.sine_gain` over the samples in [t_from_s, t_to_s)),
    by increasing frequency."""
    t = _array("t_s", t_s)
    u = _array("cmd_speed_mps", cmd_speed_mps, t.size)
    y = _array("speed_mps", speed_mps, t.size)
    out = []
    for w in windows:
        assert w.segment.dwell is not None
        m = (t >= w.t_from_s) & (t < w.t_to_s)
        out.append(sine_gain(t[m], u[m], y[m], w.segment.dwell.freq_hz))
    return tuple(sorted(out, key=lambda p: p.freq_hz))
