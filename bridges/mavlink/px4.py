"""PX4 offboard adapter (MAV_AUTOPILOT_PX4).

PX4 custom modes are ``main_mode << 16 | sub_mode << 24``; OFFBOARD is main mode 6, set with
MAV_CMD_DO_SET_MODE (p1 = 1 custom, p2 = main, p3 = sub).  PX4 refuses OFFBOARD unless it
has received setpoints for more than a second (≥ 2 Hz) and leaves it when they stop, so the
adapter starts streaming the hold setpoint *before* the switch (``prestream_s``) and keeps
streaming at ``stream_hz``.

* rover / multicopter: SET_POSITION_TARGET_LOCAL_NED velocity + yaw rate (type_mask 1479) in
  MAV_FRAME_LOCAL_NED, v along the measured heading (as for ArduCopter, see
  :mod:`bridges.mavlink.ardurover`).
* fixed wing (PX4 offboard takes only position or attitude targets there):
  SET_ATTITUDE_TARGET with the coordinated-turn bank φ = atan(V ω_c / (k g)), a pitch P loop
  on altitude and a throttle P loop on airspeed about a trim — a basic outer loop, since
  offboard attitude control bypasses PX4's TECS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import Enum

from bridges.mavlink.adapter import AdapterConfig
from bridges.mavlink.arduplane import GRAVITY_MPS2
from bridges.mavlink.ardurover import (
    MAV_CMD_NAV_TAKEOFF,
    MAV_FRAME_LOCAL_NED,
    VelocitySetpoint,
    VelocityYawRateAutopilot,
)
from bridges.mavlink.vocabulary import ATT_BODY_RATES_IGNORE
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand

PX4_MAIN_MODE_OFFBOARD = 6
PX4_OFFBOARD_CUSTOM_MODE = PX4_MAIN_MODE_OFFBOARD << 16
ATTITUDE_TARGET_IGNORE_BODY_RATES = ATT_BODY_RATES_IGNORE


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


class Px4Frame(Enum):
    ROVER = "rover"
    MULTICOPTER = "multicopter"
    FIXED_WING = "fixed_wing"


@dataclass(frozen=True, slots=True)
class Px4FixedWingLoops:
    turn_gain: float = 1.0
    pitch_per_m_rad: float = 0.02
    max_pitch_rad: float = math.radians(15.0)
    trim_throttle: float = 0.5
    throttle_per_mps: float = 0.05
    max_bank_rad: float = math.radians(45.0)

    def attitude(
        self, cmd: HoldCommand, speed_mps: float, alt_m: float
    ) -> tuple[float, float, float]:
        """(roll φ, pitch θ, thrust) for the hold command."""
        v = max(speed_mps, 1.0)
        roll = math.atan(v * cmd.turn_rate_rad_s / (self.turn_gain * GRAVITY_MPS2))
        roll = min(max(roll, -self.max_bank_rad), self.max_bank_rad)
        pitch = min(
            max(self.pitch_per_m_rad * (cmd.alt_m - alt_m), -self.max_pitch_rad), self.max_pitch_rad
        )
        thrust = min(
            max(self.trim_throttle + self.throttle_per_mps * (cmd.speed_mps - v), 0.0), 1.0
        )
        return roll, pitch, thrust


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """ZYX Euler angles → [w, x, y, z]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


class Px4Autopilot(VelocityYawRateAutopilot):
    """PX4 in OFFBOARD."""

    hold_mode = PX4_OFFBOARD_CUSTOM_MODE
    firmware_name = "PX4"

    def __init__(
        self,
        config: AdapterConfig,
        frame: Px4Frame = Px4Frame.MULTICOPTER,
        prestream_s: float = 1.5,
        fixed_wing: Px4FixedWingLoops | None = None,
    ) -> None:
        super().__init__(config, VelocitySetpoint(frame=MAV_FRAME_LOCAL_NED))
        if not prestream_s >= 1.0:
            raise InvalidValueError("prestream_s", prestream_s, ">= 1 s (PX4 offboard rule)")
        self.px4_frame = frame
        self.prestream_s = prestream_s
        self.fixed_wing = fixed_wing or Px4FixedWingLoops()
        self.controls_altitude = frame is not Px4Frame.ROVER
        self._prestreaming = False

    def needs_airspeed(self) -> bool:
        return self.px4_frame is Px4Frame.FIXED_WING

    def _set_mode_params(self, custom_mode: int) -> tuple[float, ...]:
        return (1.0, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF))

    def _emit(self, cmd: HoldCommand, full: bool) -> None:
        if self.px4_frame is not Px4Frame.FIXED_WING:
            super()._emit(cmd, full)
            return
        st = self._state
        speed = st.speed_mps if st is not None else cmd.speed_mps
        alt = st.alt_m if st is not None else cmd.alt_m
        roll, pitch, thrust = self.fixed_wing.attitude(cmd, speed, alt)
        t_ms = int(time.monotonic() * 1000.0) & 0xFFFFFFFF
        self.link.send(
            self.link.mav.set_attitude_target_encode(
                t_ms,
                self.link._tsys(),
                self.link.target_component,
                ATTITUDE_TARGET_IGNORE_BODY_RATES,
                euler_to_quaternion(roll, pitch, 0.0),
                0.0,
                0.0,
                0.0,
                thrust,
            )
        )

    def _on_tick(self, now_s: float) -> None:
        cmd = self._cmd
        if cmd is not None and self._prestreaming and not self._in_hold and self.link.link_alive:
            self.stream_count += 1
            self._emit(cmd, full=False)
            return
        super()._on_tick(now_s)

    def _arm_and_takeoff(self, takeoff_alt_m: float, timeout_s: float) -> None:
        """PX4: stream setpoints, switch to OFFBOARD, then arm (the climb comes from the
        altitude hold of the setpoint; fixed wing uses MAV_CMD_NAV_TAKEOFF first)."""
        if self.px4_frame is Px4Frame.FIXED_WING:
            self.arm(timeout_s)
            self.command_long(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, takeoff_alt_m)
            self._wait_alt(0.9 * takeoff_alt_m, timeout_s)
            return
        self._switch_to_hold(timeout_s)
        self.arm(timeout_s)

    def _switch_to_hold(self, timeout_s: float) -> None:
        if self._in_hold and self.status.custom_mode == self.hold_mode:
            return
        self._prestreaming = True
        n0, t0 = self.stream_count, time.monotonic()
        need = math.ceil(self.prestream_s * self.config.stream_hz * 0.9)
        self.link.wait_until(
            lambda: self.stream_count - n0 >= need and time.monotonic() - t0 >= self.prestream_s,
            self.prestream_s + 5.0,
        )
        try:
            self.set_mode(self.hold_mode, timeout_s)
        finally:
            self._prestreaming = False
        self._enter_hold_confirmed()

    def _takeoff(self, alt_m: float, timeout_s: float) -> None:
        return None
