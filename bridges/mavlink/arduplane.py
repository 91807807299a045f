"""ArduPlane GUIDED (custom mode 15) adapter, with a turn-rate hold built on the heading
controller.

Speed and altitude: ``MAV_CMD_GUIDED_CHANGE_SPEED`` (p1 = 0 airspeed, p2 = V_c, p3 = 0) and
``MAV_CMD_GUIDED_CHANGE_ALTITUDE`` (COMMAND_INT, frame GLOBAL_RELATIVE_ALT, z = h_c, p3 = 0 —
a non-zero p3 makes the firmware crawl), sent when they change, after GUIDED is confirmed
(entering GUIDED resets them) and refreshed every ``refresh_s``.

The speed ArduPlane holds is *airspeed* (EAS); V in (4.2)-(4.3) is the speed along the
path.  When the adapter's state speed is ground speed (``SpeedSource.GROUNDSPEED`` /
``SIGNED_GROUNDSPEED``, what ``uavform simulate --via mavlink`` uses) V_c is converted to
the airspeed that flies it, EAS_c = V_c · ρ̂, with ρ̂ = airspeed / ground speed measured
from VFR_HUD and low-passed over ``speed_ratio_tau_s`` of vehicle time (no wind: ρ̂ =
1/EAS2TAS, 1/1.07 on the realistic SITL), then clipped to the airspeed limits (the firmware
refuses others).  Without it the plane flies EAS2TAS × V_c: a 7 % speed gain error that the
dynamic extension's integrator does not see (it integrates V̇ open loop) and the dead-time
predictor turns into a steady formation offset (1-4.5 m for C1's k₁ = 2-8).  In wind ρ̂ also
holds the headwind component, so the ground-speed hold changes airspeed as the plane turns
through the wind (lagged by τ, within TECS's rate limits).  With the airspeed as state speed
(the default) V_c is sent as it is.

Turn rate — ArduPlane has no turn-rate input.  Its GUIDED heading controller computes a bank
demand φ_d = PID(ψ_target − ψ) and clips it to φ_max = atan(p3 / g), where p3 is the
lateral-acceleration limit of ``MAV_CMD_GUIDED_CHANGE_HEADING``.  The adapter streams, at
``stream_hz``,

    ψ_target = ψ + sgn(ω_c)·lead,      p3 = max(V_tas·|ω_c| / k, 0.05 m/s²)

with ``lead`` (1 rad) large enough that the PID output always saturates (GUIDED_P 5000 cd/rad
gives 50° of demand at 1 rad, more than the 45° roll limit), so the bank the plane flies is
exactly the clip: tan φ = V·|ω_c| / (k g), the coordinated-turn bank for ω_c.  A steady
coordinated turn then gives ψ̇ = k g tan φ / V = ω_c; ``turn_gain`` k is the airframe gain
(≈ 0.75 measured on ArduPlane SITL, 1 for an ideal coordinated turn) and V_tas = EAS ×
``eas2tas``.  The response from ω_c to ψ̇ is the roll loop's: a dead time plus a lightly
damped second-order mode, which a first-order hold ω̇ = (ω_c − ω)/τ_ω (4.3) approximates
(tests/bridges/test_mavlink_plane.py identifies dead time, τ and gain against the SITL).
ω_c = 0 sends ψ_target = ψ with the 0.05 m/s² floor: wings level, heading free (a turn-rate
hold, not a heading hold).  The target jumps by 2·lead when ω_c changes sign, but the bank
demand sgn(ω_c)·atan(V|ω_c|/(k g)) is continuous through ω_c = 0 (measured: |ω| ≤ 0.003
rad/s in straight flight with ω_c changing sign continually, docs/mavlink.md).  The
alternative — SET_ATTITUDE_TARGET roll streaming — gives the same bank demand (ArduPlane
takes roll alone when the type mask ignores the attitude and marks only the roll "rate"
field, GCS_MAVLink_Plane.cpp; pitch and throttle then stay with TECS), so it would change
nothing: measured on ArduPlane SITL, ``nav_roll`` is the clip to 0.02° at a constant ω_c
and follows a change of ω_c within one 25 Hz sample.

The path the formation sees (``PlaneTurnHold.path_frame``, on by default).  ArduPlane's
airframe does not turn coordinated: measured on ArduPlane SITL (plane.parm, 20 m/s), the
nose skids by β = χ − ψ of 0.2-0.4 rad per rad/s of turn rate (+0.03 rad at 0.1 rad/s) and swings by
±0.04 rad for a second after every change of bank (roll rate drives a lightly damped yaw
mode at ≈ 1 Hz, which also leaves a ±0.006 rad/s, 1 Hz yaw-rate oscillation at a constant
command), while the roll itself follows the demand smoothly (2nd order, 20 % overshoot,
roll steady to 0.05°).  The kinematics (4.2) that every controller linearises are those of
the velocity vector, and ATTITUDE's yaw and body rates carry the yaw mode on top: a
leader's ω̇ from them is ±0.05 rad/s² of noise, ×100 m of range in C1/C2's feed-forward.
So the adapter reports

    ψ  = χ, the course over the ground of GLOBAL_POSITION_INT's velocity (≥ 5 m/s), through
         a complementary filter with ω̂ (ψ̂ ← ψ̂ + ω̂ δt + (χ − ψ̂ − ω̂ δt)·δt/τ at each velocity
         sample, τ = ``heading_filter_tau_s``, 2 s; 0: χ itself), moved on by ω̂ to the
         state's time;
    ω̂  = k g tan φ / V_g + c, the coordinated-turn rate of the measured bank (V_g the
         ground speed), plus c: the mean of χ̇ − k g tan φ / V_g (φ interpolated to each
         velocity sample's time) low-passed over ``trim_tau_s`` while the roll has been
         still for 1.5 s (so a wrong k or wind leaves no steady error, and the path's own
         transient after a bank change does not enter it);
    ω̇  = the first-order filtered difference of ω̂ (``rate_filter_tau_s`` of the telemetry).

Measured through it at constant commands: ω̂ sd 0.0004 rad/s (ATTITUDE's ψ̇: 0.006), the
mean equal to the course rate's to 0.0005 rad/s.  The course itself carries the yaw mode
(it rings by ± 0.01 rad after a bank change: the mode's side force turns the path) and C3's
damping feeds the own heading back into the turn command (docs/flight.md): with the raw
course C3's turn command oscillated at 1.0-1.1 Hz by 0.09-0.10 rad/s (sd above a 2 s mean)
on real ArduPlane SITL; through the filter, 0.023-0.025.  The heading target the turn hold sends
is still built from ATTITUDE's yaw, the angle the firmware's heading controller compares it
with (from the course a straight leg would carry the skid offset into the bank demand).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import ClassVar

from bridges.mavlink import units
from bridges.mavlink.adapter import AdapterConfig, MavlinkAutopilot
from bridges.mavlink.telemetry import SpeedSource
from bridges.mavlink.vocabulary import (
    HEADING_TYPE_HEADING,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    SPEED_TYPE_AIRSPEED,
    PlaneMode,
)
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand, Saturation, VehicleState, wrap_pi

GRAVITY_MPS2 = 9.80665
MIN_LATERAL_ACCEL_MPS2 = 0.05  # the firmware's floor for p3


@dataclass(frozen=True, slots=True)
class PlaneTurnHold:
    """Settings of the turn-rate hold built on GUIDED_CHANGE_HEADING (module docstring)."""

    lead_rad: float = 1.0
    turn_gain: float = 1.0  # k: steady ψ̇ = k g tan φ / V
    eas2tas: float = 1.0
    min_alt_m: float = 10.0  # altitude targets are kept >= this (0 and -1 are refused)
    refresh_s: float = 1.0  # re-send speed/altitude targets this often
    speed_ratio_tau_s: float = 2.0  # low-pass of airspeed / ground speed (vehicle time)
    path_frame: bool = True  # report course and bank-based turn rate (module docstring)
    trim_tau_s: float = 2.0  # low-pass of the course rate's offset from the bank's
    course_min_speed_mps: float = 5.0  # below: the decoded heading and rate are kept
    #: the reported heading: ω̂ integrated, pulled to the course over this (0: the course
    #: itself); keeps the airframe's 1 Hz yaw mode out of the formation's heading feedback
    heading_filter_tau_s: float = 2.0

    def __post_init__(self) -> None:
        if not 0.2 <= self.lead_rad <= 2.5:
            raise InvalidValueError("lead_rad", self.lead_rad, "within [0.2, 2.5] rad")
        if not 0.1 <= self.turn_gain <= 2.0:
            raise InvalidValueError("turn_gain", self.turn_gain, "within [0.1, 2.0]")
        if not 0.5 <= self.eas2tas <= 3.0:
            raise InvalidValueError("eas2tas", self.eas2tas, "within [0.5, 3.0]")
        if not (math.isfinite(self.speed_ratio_tau_s) and self.speed_ratio_tau_s > 0.0):
            raise InvalidValueError(
                "speed_ratio_tau_s", self.speed_ratio_tau_s, "a finite number > 0 s"
            )
        for name in ("trim_tau_s", "course_min_speed_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidValueError(name, v, "a finite number > 0")
        tau = self.heading_filter_tau_s
        if not (math.isfinite(tau) and 0.0 <= tau <= 30.0):
            raise InvalidValueError("heading_filter_tau_s", tau, "within [0, 30] s (0: off)")

    def heading_target(self, heading_rad: float, speed_eas_mps: float, turn_rate_rad_s: float):
        """(ψ_target in [0, 360) deg, lateral-acceleration limit p3 m/s²) for ω_c."""
        sgn = 0.0 if abs(turn_rate_rad_s) < 1e-6 else math.copysign(1.0, turn_rate_rad_s)
        target = wrap_pi(heading_rad + sgn * self.lead_rad)
        v_tas = max(speed_eas_mps, 1.0) * self.eas2tas
        accel = max(v_tas * abs(turn_rate_rad_s) / self.turn_gain, MIN_LATERAL_ACCEL_MPS2)
        return units.heading_rad_to_deg_0_360(target), accel

    def bank_angle_rad(self, speed_eas_mps: float, turn_rate_rad_s: float) -> float:
        """The bank the heading controller is clipped to: φ = atan(V ω / (k g))."""
        v_tas = max(speed_eas_mps, 1.0) * self.eas2tas
        return math.atan(v_tas * turn_rate_rad_s / (self.turn_gain * GRAVITY_MPS2))


class PathEstimator:
    """Course, bank-based turn rate and its derivative from raw ATTITUDE and
    GLOBAL_POSITION_INT (module docstring); times are the messages' ``time_boot_ms``."""

    def __init__(self, turn: PlaneTurnHold, rate_filter_tau_s: float) -> None:
        self.turn = turn
        self.rate_tau_s = rate_filter_tau_s
        self.reset()

    #: the trim learns only when the roll has been still (|p| below this) for QUIET_S: the
    #: path's own transient after a bank change (the yaw mode) is not a gain error
    QUIET_ROLL_RATE_RAD_S = 0.05
    QUIET_S = 1.5

    def reset(self) -> None:
        self.roll: float | None = None
        self._rolls: tuple[tuple[float, float], ...] = ()  # the last two (t, φ)
        self.yaw: float | None = None  # ATTITUDE's yaw (the heading controller's angle)
        self.vel: tuple[float, float, float] | None = None  # (t, vn, ve)
        self.course: tuple[float, float, float] | None = None  # (t, χ, ω_b at t)
        self.path_heading: tuple[float, float] | None = None  # (t, ψ̂ at t)
        self.trim = 0.0  # c
        self._moving_at: float | None = None  # the last time the roll moved
        self._rate: tuple[float, float, float] | None = None  # (t, ω̂, ω̇)

    def ingest(self, msg) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            if math.isfinite(msg.roll) and math.isfinite(msg.yaw):
                t = msg.time_boot_ms * 1e-3
                self.roll, self.yaw = float(msg.roll), float(msg.yaw)
                self._rolls = (*self._rolls[-1:], (t, self.roll))
                if not abs(msg.rollspeed) < self.QUIET_ROLL_RATE_RAD_S:
                    self._moving_at = t
        elif kind == "GLOBAL_POSITION_INT":
            t = msg.time_boot_ms * 1e-3
            if self.vel is not None and t < self.vel[0] - 1.0:  # rebooted
                self.reset()
            self.vel = (t, msg.vx * 0.01, msg.vy * 0.01)
            self._new_course(t)

    def _ground_speed(self) -> float:
        return 0.0 if self.vel is None else math.hypot(self.vel[1], self.vel[2])

    def bank_rate(self, t: float | None = None) -> float | None:
        """k g tan φ / V_g, with φ the last roll or (``t``) the roll interpolated to t
        (None before a bank and a velocity above the threshold)."""
        vg = self._ground_speed()
        if self.roll is None or vg < self.turn.course_min_speed_mps:
            return None
        phi = self.roll
        if t is not None and len(self._rolls) == 2:
            (t0, r0), (t1, r1) = self._rolls
            if t1 > t0:  # a position sample between (or just after) two attitude samples
                a = min(max((t - t0) / (t1 - t0), 0.0), 1.5)
                phi = r0 + a * (r1 - r0)
        phi = min(max(phi, -1.4), 1.4)
        return self.turn.turn_gain * GRAVITY_MPS2 * math.tan(phi) / vg

    def _new_course(self, t: float) -> None:
        wb = self.bank_rate(t)
        if wb is None:
            self.course = self.path_heading = None
            return
        assert self.vel is not None
        chi = math.atan2(self.vel[2], self.vel[1])
        prev = self.course
        quiet = self._moving_at is None or t - self._moving_at >= self.QUIET_S
        if prev is not None and t > prev[0] and quiet:
            dt = t - prev[0]
            measured = wrap_pi(chi - prev[1]) / dt - 0.5 * (wb + prev[2])
            self.trim += (measured - self.trim) * min(1.0, dt / self.turn.trim_tau_s)
        if prev is None or t > prev[0]:
            self.course = (t, chi, wb)
            self.path_heading = self._filtered_heading(t, chi, wb, prev)

    def _filtered_heading(
        self, t: float, chi: float, wb: float, prev: tuple[float, float, float] | None
    ) -> tuple[float, float]:
        """ψ̂ at t: the last ψ̂ moved on by the mean ω̂ over the interval, then pulled
        toward the course by δt/τ (a complementary filter: the course below 1/τ, the
        bank's rate above it); the course itself when off, at the start, or after a gap."""
        tau = self.turn.heading_filter_tau_s
        last = self.path_heading
        if tau == 0.0 or prev is None or last is None or not 0.0 < t - last[0] <= 1.0:
            return (t, chi)
        dt = t - last[0]
        pred = last[1] + (0.5 * (wb + prev[2]) + self.trim) * dt
        return (t, wrap_pi(pred + wrap_pi(chi - pred) * min(1.0, dt / tau)))

    def refine(self, state: VehicleState, t: float | None) -> VehicleState:
        """``state`` with ψ = χ, ω = ω̂, ω̇ = d ω̂/dt; unchanged while slower than the
        threshold or before the first samples.  ``t``: the state's vehicle time."""
        wb = self.bank_rate()
        c = self.course
        if wb is None or c is None or t is None:
            self._rate = None
            return state
        w = wb + self.trim
        age = min(max(t - c[0], 0.0), 0.5)
        path = self.path_heading
        heading = wrap_pi((c[1] if path is None else path[1]) + w * age)
        r = self._rate
        acc = 0.0 if r is None else r[2]
        if r is not None and t > r[0]:
            dt = t - r[0]
            acc += dt / (self.rate_tau_s + dt) * ((w - r[1]) / dt - acc)
        if r is None or t > r[0]:
            self._rate = (t, w, acc)
        return replace(state, heading_rad=heading, turn_rate_rad_s=w, turn_accel_rad_s2=acc)


class ArduPlaneAutopilot(MavlinkAutopilot):
    """ArduPlane in GUIDED: speed, turn-rate and altitude holds (4.3)."""

    hold_mode = PlaneMode.GUIDED
    safe_modes: ClassVar[dict[str, int]] = {"loiter": PlaneMode.LOITER, "rtl": PlaneMode.RTL}
    takeoff_mode = PlaneMode.TAKEOFF
    firmware_name = "ArduPlane"

    def __init__(self, config: AdapterConfig, turn: PlaneTurnHold | None = None) -> None:
        # set before the base class starts the link's reader thread (it calls _on_message)
        self.turn = turn or PlaneTurnHold()
        self._ratio: float | None = None  # ρ̂ = airspeed / ground speed
        self._ratio_t: float | None = None
        self._ground_speed_state = config.telemetry.speed_source is not SpeedSource.AIRSPEED
        self.path = PathEstimator(self.turn, config.telemetry.rate_filter_tau_s)
        super().__init__(config)
        self._sent_speed: float | None = None
        self._sent_alt: float | None = None
        self._sent_at = 0.0
        self.last_heading_cmd: tuple[float, float] | None = None

    @property
    def airspeed_per_ground_speed(self) -> float | None:
        """ρ̂ (None until VFR_HUD has reported both speeds above 5 m/s)."""
        return self._ratio

    def airspeed_command(self, speed_mps: float) -> float:
        """The airspeed sent for the hold command's V_c (module docstring)."""
        lim = self.config.limits
        eas = speed_mps
        if self._ground_speed_state and self._ratio is not None:
            eas = speed_mps * self._ratio
        return min(max(eas, lim.min_speed_mps), lim.max_speed_mps)

    def _on_message(self, msg, local_s: float) -> None:
        super()._on_message(msg, local_s)
        if msg.get_type() == "VFR_HUD":
            self._update_ratio(msg.airspeed, msg.groundspeed)

    def _refine_state(self, msg, state: VehicleState) -> VehicleState:
        if not self.turn.path_frame:
            return state
        self.path.ingest(msg)
        t_ms = getattr(msg, "time_boot_ms", None)
        return self.path.refine(state, None if t_ms is None else t_ms * 1e-3)

    def _restart_refinement(self) -> None:
        self.path.reset()

    def _update_ratio(self, air_mps: float, ground_mps: float) -> None:
        """Low-pass ρ̂ = air / ground over ``speed_ratio_tau_s`` of vehicle time."""
        if not (math.isfinite(air_mps) and math.isfinite(ground_mps)):
            return
        if air_mps < 5.0 or ground_mps < 5.0:
            return
        r = min(max(air_mps / ground_mps, 0.5), 2.0)
        st = self._state
        t = st.t_s if st is not None else None
        if self._ratio is None or t is None or self._ratio_t is None:
            self._ratio, self._ratio_t = r, t
            return
        dt = max(t - self._ratio_t, 0.0)
        self._ratio += (r - self._ratio) * min(1.0, dt / self.turn.speed_ratio_tau_s)
        self._ratio_t = t

    def needs_airspeed(self) -> bool:
        return True

    def clamp(self, cmd: HoldCommand) -> tuple[HoldCommand, Saturation]:
        c, sat = self.config.limits.clamp(cmd)
        if c.alt_m < self.turn.min_alt_m:
            c = HoldCommand(c.speed_mps, c.turn_rate_rad_s, self.turn.min_alt_m)
        return c, sat

    # -- commands ----------------------------------------------------------------------
    def change_speed(self, speed_mps: float, wait: bool = True):
        return self.command_int(
            MAV_CMD_GUIDED_CHANGE_SPEED,
            MAV_FRAME_GLOBAL,
            SPEED_TYPE_AIRSPEED,
            speed_mps,
            0.0,
            wait=wait,
        )

    def change_altitude(self, alt_m: float, wait: bool = True):
        return self.command_int(
            MAV_CMD_GUIDED_CHANGE_ALTITUDE,
            MAV_FRAME_GLOBAL_RELATIVE_ALT,
            0.0,
            0.0,
            0.0,
            z=alt_m,
            wait=wait,
        )

    def change_heading(self, heading_deg: float, accel_mps2: float, wait: bool = True):
        return self.command_int(
            MAV_CMD_GUIDED_CHANGE_HEADING,
            MAV_FRAME_GLOBAL,
            HEADING_TYPE_HEADING,
            heading_deg,
            accel_mps2,
            wait=wait,
        )

    def _emit(self, cmd: HoldCommand, full: bool) -> None:
        # the refresh keeps GUIDED's 3 s target timeout, which runs on the vehicle's clock:
        # measured in vehicle time where known (a time that went back also refreshes)
        vt = self.decoder.vehicle_time_s
        now = vt if vt is not None else time.monotonic()
        refresh = full or not (0.0 <= now - self._sent_at < self.turn.refresh_s)
        eas = self.airspeed_command(cmd.speed_mps)
        if refresh or self._sent_speed is None or abs(eas - self._sent_speed) > 1e-3:
            self.change_speed(eas, wait=False)
            self._sent_speed = eas
        if refresh or self._sent_alt is None or abs(cmd.alt_m - self._sent_alt) > 1e-3:
            self.change_altitude(cmd.alt_m, wait=False)
            self._sent_alt = cmd.alt_m
        if refresh:
            self._sent_at = now
        self._emit_heading(cmd)

    def _emit_heading(self, cmd: HoldCommand) -> None:
        state = self._state
        if state is None:
            return
        yaw = self.path.yaw if self.turn.path_frame and self.path.yaw is not None else None
        hdg_deg, accel = self.turn.heading_target(
            state.heading_rad if yaw is None else yaw, state.speed_mps, cmd.turn_rate_rad_s
        )
        self.last_heading_cmd = (hdg_deg, accel)
        self.change_heading(hdg_deg, accel, wait=False)

    def _stream(self, cmd: HoldCommand, now_s: float) -> None:
        self._emit(cmd, full=False)

    def _takeoff(self, alt_m: float, timeout_s: float) -> None:
        """TAKEOFF mode (13) climbs to the vehicle's TKOFF_ALT: pass that as ``alt_m``."""
        self.set_mode(PlaneMode.TAKEOFF, timeout_s)
        self._wait_alt(0.9 * alt_m, timeout_s)
