"""Identification of a holding-mode vehicle (4.3): fly a step-test plan on any
:class:`~uavform.autopilot.HoldingAutopilot`, record its response, fit every channel and
build a :class:`~uavform.profile.VehicleProfile`.

The plan is :class:`~uavform.step_plan.StepPlan` (inside the vehicle's limits by
construction) followed by two short turns at the maximum turn-rate command, at the plan's
two speeds: where the steady turn rate falls short of the fitted k_ω·ω_c the turn is bank
limited and φ_max is fitted from it (else the profile has no bank limit).  With
``PlanSettings.dwell_amplitude_mps`` set (``uavform identify --sine-dwells``) the
:class:`~uavform.step_plan.SineDwellPlan` of the speed channel is flown after those, and
the speed command sent against the measured speed at each dwell's frequency
(:func:`~uavform.step_plan.dwell_responses`) is the profile's ``speed_response``.  The test is
paced by an injectable :class:`IdentifyClock` (lockstep here; over MAVLink the stepped-SITL
and vehicle-time clocks of :mod:`uavform.app.identify_mavlink`).  Whatever ends the test —
its end, an exception, Ctrl-C — the vehicle is sent its trim command again; a vehicle
leaving HOLD or losing its link ends it with :class:`~uavform.errors.LinkError`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from uavform.autopilot import AutopilotMode, HoldingAutopilot
from uavform.errors import InvalidValueError, LinkError, UavformError
from uavform.identification import (
    AltitudeFit,
    BankLimit,
    Channel,
    FirstOrderFit,
    StepRecord,
    fit_altitude,
    fit_first_order,
    turn_rate_limit,
)
from uavform.identification_tecs import EnergyModeFit, fit_energy_mode, offset_response
from uavform.profile import AltitudeModel, SpeedModel, TurnRateModel, VehicleProfile
from uavform.step_plan import (
    DEFAULT_DWELL_FREQS_HZ,
    PlanSegment,
    SineDwellPlan,
    StepPlan,
    StepWindow,
    dwell_responses,
    dwell_windows,
)
from uavform.step_response import simulate_altitude, simulate_first_order
from uavform.types import HoldCommand, VehicleLimits, VehicleState

#: the speed channel is TECS-like (uavform.identification_tecs) when that model's fit RMS
#: is below the first-order fit's by MODE_CLAIM_RATIO (the first-order fit's above
#: MODE_CLAIM_FLOOR_MPS) and its zeros make the energy exchange's fast rise and dip
#: (k ≥ MODE_MIN_ZERO_GAIN; k ≤ 1 is a plain low-pass, e.g. a lag ahead of a dead time).
#: Real ArduPlane SITL: 0.45 / 0.25 = 1.8, k 2.2; a first-order vehicle: ≤ 1
MODE_CLAIM_RATIO = 1.5
MODE_CLAIM_FLOOR_MPS = 0.05
MODE_MIN_ZERO_GAIN = 1.5
#: a max-rate turn is bank limited when its steady |ω| is below this fraction of k_ω·|ω_c|
BANK_LIMITED_BELOW = 0.9
#: the steady turn rate of a max-rate turn: the mean over this last fraction of the turn
STEADY_FRACTION = 0.5
_TINY_S = 1e-6  # stands in for a time constant of 0 (an instant channel) in the simulators
#: columns of the recorded samples (steps.csv)
SAMPLE_COLUMNS = (
    "t_s", "speed_mps", "turn_rate_rad_s", "alt_m",
    "cmd_speed_mps", "cmd_turn_rate_rad_s", "cmd_alt_m", "segment",
)  # fmt: skip


class IdentifyError(UavformError, RuntimeError):
    """The step test could not be flown as planned (the vehicle never settled on trim)."""


class IdentifyClock(Protocol):
    """Paces a step test: ``tick()`` is called after each command is sent and returns when
    the vehicle is at its next control instant (lockstep: advance it; real time: wait)."""

    def tick(self) -> None: ...


class LockstepIdentifyClock:
    """The lockstep clock: each tick advances the in-process vehicle by one period."""

    def __init__(self, vehicle: object) -> None:
        self.vehicle = vehicle

    def tick(self) -> None:
        self.vehicle.advance()  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class PlanSettings:
    """The step sizes of :class:`StepPlan` and the max-rate turns after it
    (``saturated_turn_s`` each; 0: none, the profile then has no bank limit)."""

    hold_s: float = 20.0
    speed_step_mps: float = 3.0
    turn_step_rad_s: float = 0.15
    alt_step_m: float = 20.0
    min_alt_m: float = 20.0
    margin: float = 0.4
    pre_s: float = 2.0
    saturated_turn_s: float = 10.0
    altitude: bool = True  # False: a ground vehicle, no altitude steps (StepPlan)
    #: the plan starts (t = 0) at the first sample within these of the trim command (a
    #: real aircraft handed over mid-climb, a rover at rest), flying trim until then, for
    #: at most ``settle_timeout_s`` of vehicle time
    settle_alt_m: float = 2.0
    settle_speed_mps: float = 1.0
    settle_turn_rate_rad_s: float = 0.05
    settle_timeout_s: float = 180.0
    #: sine dwells of the speed command after the steps (:class:`SineDwellPlan`): their
    #: ±amplitude (None: no dwells) and frequencies
    dwell_amplitude_mps: float | None = None
    dwell_freqs_hz: tuple[float, ...] = DEFAULT_DWELL_FREQS_HZ

    def __post_init__(self) -> None:
        s = self.saturated_turn_s
        if not (math.isfinite(s) and s >= 0.0):
            raise InvalidValueError("saturated_turn_s", s, ">= 0 (0: no max-rate turns)")
        for name in ("settle_alt_m", "settle_speed_mps", "settle_turn_rate_rad_s",
                     "settle_timeout_s"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidValueError(name, v, "a finite number > 0")

    def settled(self, state: VehicleState, trim: HoldCommand) -> bool:
        """Whether ``state`` is within the settle tolerances of ``trim`` (the altitude only
        where the plan has altitude steps)."""
        return (
            abs(state.speed_mps - trim.speed_mps) <= self.settle_speed_mps
            and abs(state.turn_rate_rad_s - trim.turn_rate_rad_s) <= self.settle_turn_rate_rad_s
            and (not self.altitude or abs(state.alt_m - trim.alt_m) <= self.settle_alt_m)
        )

    def step_plan(self, trim: HoldCommand, limits: VehicleLimits) -> StepPlan:
        return StepPlan(
            trim, limits, self.hold_s, self.speed_step_mps, self.turn_step_rad_s,
            self.alt_step_m, self.min_alt_m, self.margin, self.pre_s, self.altitude,
        )  # fmt: skip

    def dwell_plan(
        self, trim: HoldCommand, limits: VehicleLimits, dt_s: float
    ) -> SineDwellPlan | None:
        """The sine dwells about ``trim`` at control period ``dt_s`` (None: none)."""
        if self.dwell_amplitude_mps is None:
            return None
        return SineDwellPlan(
            trim, limits, dt_s, self.dwell_amplitude_mps, self.dwell_freqs_hz, self.margin
        )

    def identify_plan(self, trim: HoldCommand, limits: VehicleLimits, dt_s: float) -> IdentifyPlan:
        """The whole plan: the steps, the max-rate turns, the sine dwells if any."""
        return IdentifyPlan(
            self.step_plan(trim, limits), self.saturated_turn_s,
            self.dwell_plan(trim, limits, dt_s),
        )  # fmt: skip


@dataclass(frozen=True, slots=True)
class IdentifyPlan:
    """A :class:`StepPlan` and the max-rate turns flown after it: right at the trim speed,
    then (after a straight hold at the plan's second speed) left at that speed, then trim;
    then ``dwells`` (None: none), each dwell followed by trim."""

    steps: StepPlan
    saturated_turn_s: float
    dwells: SineDwellPlan | None = None
    segments: tuple[PlanSegment, ...] = field(init=False, repr=False, default=())

    def __post_init__(self) -> None:
        p, segs = self.steps, list(self.steps.segments)
        if self.saturated_turn_s > 0.0:
            v0, h0, w = p.trim.speed_mps, p.trim.alt_m, p.limits.max_turn_rate_rad_s
            v1 = next(s.command.speed_mps for s in segs if s.label.startswith("straight at"))
            t, extra = (
                p.duration_s,
                [
                    (
                        HoldCommand(v0, w, h0),
                        f"max turn right at {v0:g} m/s",
                        self.saturated_turn_s,
                    ),
                    (HoldCommand(v1, 0.0, h0), f"straight at {v1:g} m/s", p.hold_s),
                    (
                        HoldCommand(v1, -w, h0),
                        f"max turn left at {v1:g} m/s",
                        self.saturated_turn_s,
                    ),
                    (p.trim, "trim", p.hold_s),
                ],
            )
            for cmd, label, duration in extra:
                segs.append(PlanSegment(t, cmd, None, label, duration))
                t += duration
        if self.dwells is not None:
            if self.dwells.trim != p.trim or self.dwells.limits != p.limits:
                raise InvalidValueError("dwells", "another trim or limits", "the steps' own")
            t = segs[-1].t_start_s + segs[-1].duration_s
            for s in self.dwells.segments:
                segs.append(dataclasses.replace(s, t_start_s=t + s.t_start_s))
        for s in segs:  # safe by construction: nothing the limits would clip
            a = 0.0 if s.dwell is None else s.dwell.amplitude_mps
            for dv in {0.0, a, -a}:
                c = s.command
                c = HoldCommand(c.speed_mps + dv, c.turn_rate_rad_s, c.alt_m)
                if p.limits.clamp(c)[1].any:
                    allowed = "commands within the vehicle's limits"
                    raise InvalidValueError("plan", s.label, allowed)
        object.__setattr__(self, "segments", tuple(segs))

    @property
    def duration_s(self) -> float:
        return self.segments[-1].t_start_s + self.segments[-1].duration_s

    def segment_at(self, t_s: float) -> int:
        """Index of the segment in force at ``t_s`` (the last one after the end)."""
        i = 0
        while i + 1 < len(self.segments) and self.segments[i + 1].t_start_s <= t_s:
            i += 1
        return i

    def max_rate_turns(self) -> tuple[PlanSegment, ...]:
        return tuple(s for s in self.segments if s.label.startswith("max turn"))

    def dwell_windows(self) -> tuple[StepWindow, ...]:
        """The measured window of each sine dwell, by increasing frequency (() if none)."""
        return dwell_windows(self.segments)


@dataclass(frozen=True, slots=True, eq=False)
class Samples:
    """What was recorded, one row per control period (read-only arrays; ``segment``: the
    plan segment's index)."""

    t_s: np.ndarray
    speed_mps: np.ndarray
    turn_rate_rad_s: np.ndarray
    alt_m: np.ndarray
    commands: np.ndarray  # N×3: V_c, ω_c, h_c as sent
    segment: np.ndarray

    @classmethod
    def of(cls, rows: list[tuple[float, ...]]) -> Samples:
        a = np.array(rows, float).reshape(-1, 8)
        cols = [a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4:7], a[:, 7].astype(int)]
        for c in cols:
            c.setflags(write=False)
        return cls(*cols)


@dataclass(frozen=True, slots=True)
class SaturatedTurn:
    """A max-rate turn: the command, the mean speed and |turn rate| over its steady part,
    and whether it was bank limited (steady |ω| < BANK_LIMITED_BELOW·k_ω·|ω_c|)."""

    label: str
    command_rad_s: float
    speed_mps: float
    turn_rate_rad_s: float
    bank_limited: bool


@dataclass(frozen=True, slots=True, eq=False)
class IdentifyResult:
    """The profile, the fits it was built from, the step records and every sample."""

    profile: VehicleProfile
    speed: FirstOrderFit
    #: the TECS-like fit of the speed channel; the profile's when claimed (MODE_CLAIM_RATIO)
    speed_mode: EnergyModeFit | None
    turn_rate: FirstOrderFit
    altitude: AltitudeFit | None  # None: a ground vehicle (no altitude steps)
    bank: BankLimit | None
    saturated_turns: tuple[SaturatedTurn, ...]
    records: tuple[StepRecord, ...]
    samples: Samples
    plan: IdentifyPlan


def _restore(vehicle: HoldingAutopilot, trim: HoldCommand) -> str | None:
    """Send the trim command; None if it went out, else why not."""
    try:
        vehicle.send(trim)
    except Exception as e:  # the test is ending anyway: report it, don't mask the cause
        return f"{type(e).__name__}: {e}"
    return None


def _fly(
    vehicle: HoldingAutopilot,
    plan: IdentifyPlan,
    settings: PlanSettings,
    clock: IdentifyClock,
    progress: Callable[[int, PlanSegment], None] | None,
    rows: list[tuple[float, ...]] | None = None,
    note: Callable[[str], None] | None = None,
) -> list[tuple[float, ...]]:
    """Fly trim until the vehicle has settled on it (:meth:`PlanSettings.settled`: t = 0),
    then ``plan``; one row per period from t = 0 (SAMPLE_COLUMNS, segment index), appended
    to ``rows`` as they are recorded (a new list if None)."""
    rows = [] if rows is None else rows
    trim = plan.steps.trim
    t0: float | None = None
    first: float | None = None
    seg = -1
    while True:
        if not vehicle.link_alive:
            raise LinkError("the vehicle's link died")
        if vehicle.mode is not AutopilotMode.HOLD:
            raise LinkError(f"the vehicle left HOLD (mode {vehicle.mode.value})")
        st = vehicle.latest_state()
        if st is None:
            raise LinkError("the vehicle reports no state")
        if t0 is None:
            first = st.t_s if first is None else first
            if not settings.settled(st, trim):
                if note is not None and st.t_s == first:
                    note(
                        f"settling on trim first ({st.speed_mps:.1f} m/s, {st.alt_m:.0f} m, "
                        f"{st.turn_rate_rad_s:.2f} rad/s now)"
                    )
                if st.t_s - first > settings.settle_timeout_s:
                    raise IdentifyError(
                        f"the vehicle did not settle on its trim command ({trim.speed_mps:g} "
                        f"m/s, {trim.alt_m:g} m) within {settings.settle_timeout_s:g} s: "
                        f"{st.speed_mps:.1f} m/s, {st.alt_m:.1f} m, {st.turn_rate_rad_s:.3f} "
                        "rad/s"
                    )
                vehicle.send(trim)
                clock.tick()
                continue
            t0 = st.t_s
            if note is not None and t0 > first:
                note(f"settled on trim after {t0 - first:.1f} s")
        t = st.t_s - t0
        if t >= plan.duration_s:
            return rows
        i = plan.segment_at(t)
        if i != seg and progress is not None:
            progress(i, plan.segments[i])
        seg, cmd = i, plan.segments[i].command_at(t)
        if not rows or t > rows[-1][0]:  # a repeated state (no new report) is not a sample
            rows.append((t, st.speed_mps, st.turn_rate_rad_s, st.alt_m, cmd.speed_mps,
                         cmd.turn_rate_rad_s, cmd.alt_m, i))  # fmt: skip
        vehicle.send(cmd)
        clock.tick()


def _saturated_turns(plan: IdentifyPlan, s: Samples, gain: float) -> tuple[SaturatedTurn, ...]:
    out = []
    for seg in plan.max_rate_turns():
        start = seg.t_start_s + (1.0 - STEADY_FRACTION) * seg.duration_s
        m = (s.t_s >= start) & (s.t_s < seg.t_start_s + seg.duration_s)
        if not np.any(m):
            continue
        w_c = seg.command.turn_rate_rad_s
        w = float(np.mean(s.turn_rate_rad_s[m])) * math.copysign(1.0, w_c)
        limited = w < BANK_LIMITED_BELOW * gain * abs(w_c)
        out.append(SaturatedTurn(seg.label, w_c, float(np.mean(s.speed_mps[m])), w, limited))
    return tuple(out)


def identify_vehicle(
    vehicle: HoldingAutopilot,
    dt_s: float,
    trim: HoldCommand,
    limits: VehicleLimits,
    plan_settings: PlanSettings,
    clock: IdentifyClock,
    *,
    name: str,
    source: str,
    created_utc: str,
    progress: Callable[[int, PlanSegment], None] | None = None,
    rows: list[tuple[float, ...]] | None = None,
    note: Callable[[str], None] | None = None,
) -> IdentifyResult:
    """Step-test ``vehicle`` about ``trim`` (straight and level) within ``limits`` (a
    ground vehicle: ``plan_settings.altitude`` False, no altitude channel), one
    command per control period ``dt_s`` paced by ``clock``; fit (4.3) and the bank limit.
    ``progress(i, segment)`` is called as each plan segment begins, ``note(text)`` while
    the vehicle settles on trim before the plan.  The vehicle is sent
    ``trim`` at the end and on any exception (KeyboardInterrupt included).  ``rows``: a
    list the samples are appended to as they are recorded (SAMPLE_COLUMNS, the segment's
    index last) — what a caller keeps of a test that stops (:meth:`Samples.of` them)."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise InvalidValueError("dt_s", dt_s, "a control period > 0")
    plan = plan_settings.identify_plan(trim, limits, dt_s)
    if plan.steps.pre_s < 3 * dt_s:
        raise InvalidValueError("pre_s", plan.steps.pre_s, f">= 3 control periods ({3 * dt_s} s)")
    try:
        rows = _fly(vehicle, plan, plan_settings, clock, progress, rows, note)
    except LinkError as e:
        why = _restore(vehicle, trim)
        done = "the trim command was sent again" if why is None else f"trim not restored: {why}"
        raise LinkError(f"step test stopped: {e}; {done}") from e
    except BaseException:
        _restore(vehicle, trim)
        raise
    why = _restore(vehicle, trim)
    if why is not None:
        raise LinkError(f"step test done but the trim command could not be sent: {why}")
    samples = Samples.of(rows)
    records = plan.steps.records(
        samples.t_s, samples.speed_mps, samples.turn_rate_rad_s, samples.alt_m, samples.commands
    )
    by = {c: [r for r in records if r.channel is c] for c in Channel}
    speed = fit_first_order(by[Channel.SPEED], rate_limits=True)
    # TECS's up rate is a power (0.5·STĖ_max / TAS): fitted at the trim speed, ∝ 1/V about it
    ref = max(trim.speed_mps, 0.0)
    mode = (
        fit_energy_mode(by[Channel.SPEED], ref) if speed.rms_error > MODE_CLAIM_FLOOR_MPS else None
    )
    tecs = (
        mode is not None
        and mode.rms_error * MODE_CLAIM_RATIO < speed.rms_error
        and mode.zero_gain >= MODE_MIN_ZERO_GAIN
    )
    turn = fit_first_order(by[Channel.TURN_RATE], rate_limits=False)
    alt = fit_altitude(by[Channel.ALTITUDE]) if plan.steps.altitude else None
    sat = _saturated_turns(plan, samples, turn.gain)
    limited = [s for s in sat if s.bank_limited]
    bank = (
        turn_rate_limit([s.speed_mps for s in limited], [s.turn_rate_rad_s for s in limited])
        if limited
        else None
    )
    profile = VehicleProfile(
        vehicle=name,
        source=source,
        created_utc=created_utc,
        speed=SpeedModel.from_mode_fit(mode) if tecs else SpeedModel.from_fit(speed),
        turn_rate=TurnRateModel.from_fit(turn, bank),
        altitude=None if alt is None else AltitudeModel.from_fit(alt),
        trim_speed_mps=trim.speed_mps,
        min_speed_mps=limits.min_speed_mps,
        max_speed_mps=limits.max_speed_mps,
        speed_response=dwell_responses(
            plan.dwell_windows(), samples.t_s, samples.commands[:, 0], samples.speed_mps
        ),
    )
    return IdentifyResult(profile, speed, mode, turn, alt, bank, sat, records, samples, plan)


def model_response(profile: VehicleProfile, record: StepRecord) -> np.ndarray:
    """The profile's model response to ``record``'s command on its time grid, plus the
    record's best constant offset (the trim bias the fits leave out, as they do)."""
    inf = math.inf
    if record.channel is Channel.ALTITUDE:
        a = profile.altitude
        assert a is not None, "an altitude record needs a profile with an altitude channel"
        tau_a, tau_b = max(a.tau_a_s, _TINY_S), max(a.tau_b_s, _TINY_S)
        z = simulate_altitude(
            record.t_s, record.command, a.dead_time_s, tau_a, tau_b,
            a.max_climb_rate_mps or inf, a.max_sink_rate_mps or inf,
        )  # fmt: skip
    elif record.channel is Channel.SPEED and profile.speed.has_mode:
        s = profile.speed  # anchored at its trim before the step, as fitted
        return offset_response(
            (s.rate_up_mps2, s.rate_down_mps2, s.tau_s, s.mode_freq_rad_s, s.mode_damping,
             s.mode_zero_gain), record, s.rate_ref_mps or 0.0,
        )  # fmt: skip
    else:
        s, w = profile.speed, profile.turn_rate
        m = s if record.channel is Channel.SPEED else w
        up, down = (s.rate_up_mps2, s.rate_down_mps2) if m is s else (None, None)
        tau = max(m.tau_s, _TINY_S)
        z = simulate_first_order(
            record.t_s, record.command, m.dead_time_s, tau, m.gain, up or inf, down or inf
        )
    return z + float(np.mean(record.response - z))


def rms_error(profile: VehicleProfile, records: list[StepRecord] | tuple[StepRecord, ...]):
    """RMS of measured − :func:`model_response` over ``records`` (one channel or several)."""
    e = np.concatenate([r.response - model_response(profile, r) for r in records])
    return float(np.sqrt(np.mean(e * e)))


__all__ = [
    "SAMPLE_COLUMNS",
    "IdentifyClock",
    "IdentifyError",
    "IdentifyPlan",
    "IdentifyResult",
    "LockstepIdentifyClock",
    "PlanSettings",
    "Samples",
    "SaturatedTurn",
    "identify_vehicle",
    "model_response",
    "rms_error",
]
