"""ArduRover (GUIDED 15) and ArduCopter (GUIDED 4) adapters: velocity + yaw-rate setpoints.

``SET_POSITION_TARGET_LOCAL_NED`` with type_mask 1479 (ignore position, acceleration, yaw;
use velocity and yaw rate), resent at ``stream_hz`` (the firmware stops after 3 s without
one).  The frame is MAV_FRAME_BODY_NED (8): vx = V_c along the body x axis, vy = 0 — Rover
takes the speed from |v| with the sign of vx (reversing works) and the yaw rate as the turn
rate; Copter rotates body velocity by its yaw, so V_c points along the heading and ω_c turns
it (a unicycle).  Copter's altitude hold is a P loop on vz: vz = −clip((h_c − h)/τ_h,
−sink, climb).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

from bridges.mavlink.adapter import AdapterConfig, MavlinkAutopilot
from bridges.mavlink.vocabulary import (
    MAV_CMD_NAV_TAKEOFF,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_LOCAL_NED,
    TYPEMASK_VELOCITY_YAW_RATE,
    CopterMode,
    RoverMode,
)
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand

TYPE_MASK_VEL_YAWRATE = TYPEMASK_VELOCITY_YAW_RATE


@dataclass(frozen=True, slots=True)
class VelocitySetpoint:
    """How hold commands become velocity setpoints."""

    frame: int = MAV_FRAME_BODY_NED  # or MAV_FRAME_LOCAL_NED: v along the measured heading
    alt_time_constant_s: float = 2.0  # multicopter altitude P loop (ignored for rovers)

    def __post_init__(self) -> None:
        if self.frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
            raise InvalidValueError("frame", self.frame, "1 (LOCAL_NED) or 8 (BODY_NED)")
        if not self.alt_time_constant_s > 0.0:
            raise InvalidValueError("alt_time_constant_s", self.alt_time_constant_s, "> 0")


class VelocityYawRateAutopilot(MavlinkAutopilot):
    """Shared by Rover, Copter and PX4 rover/multicopter."""

    controls_altitude = False

    def __init__(self, config: AdapterConfig, setpoint: VelocitySetpoint | None = None) -> None:
        super().__init__(config)
        self.setpoint = setpoint or VelocitySetpoint()
        self.last_setpoint: tuple[float, float, float, float] | None = None

    def velocity_ned(self, cmd: HoldCommand) -> tuple[float, float, float]:
        """(vx, vy, vz) in the setpoint frame for ``cmd`` (z down)."""
        import math

        state = self._state
        vz = 0.0
        if self.controls_altitude and state is not None:
            lim = self.config.limits
            climb = (cmd.alt_m - state.alt_m) / self.setpoint.alt_time_constant_s
            vz = -min(max(climb, -lim.max_sink_rate_mps), lim.max_climb_rate_mps)
        if self.setpoint.frame == MAV_FRAME_BODY_NED:
            return cmd.speed_mps, 0.0, vz
        psi = state.heading_rad if state is not None else 0.0
        return cmd.speed_mps * math.cos(psi), cmd.speed_mps * math.sin(psi), vz

    def _emit(self, cmd: HoldCommand, full: bool) -> None:
        vx, vy, vz = self.velocity_ned(cmd)
        t_ms = int(time.monotonic() * 1000.0) & 0xFFFFFFFF
        self.last_setpoint = (vx, vy, vz, cmd.turn_rate_rad_s)
        self.link.send(
            self.link.mav.set_position_target_local_ned_encode(
                t_ms,
                self.link._tsys(),
                self.link.target_component,
                self.setpoint.frame,
                TYPE_MASK_VEL_YAWRATE,
                0.0,
                0.0,
                0.0,
                vx,
                vy,
                vz,
                0.0,
                0.0,
                0.0,
                0.0,
                cmd.turn_rate_rad_s,
            )
        )


class ArduRoverAutopilot(VelocityYawRateAutopilot):
    hold_mode = RoverMode.GUIDED
    safe_modes: ClassVar[dict[str, int]] = {"loiter": RoverMode.HOLD, "rtl": RoverMode.RTL}
    firmware_name = "ArduRover"

    def _check_vehicle(self, timeout_s: float) -> None:
        """ArduRover's GUIDED clips the speed of a velocity target to WP_SPEED
        (Rover/GCS_MAVLink_Rover.cpp: ``constrain_float(|v|, -speed_max, speed_max)`` with
        speed_max = WP_SPEED; rover.parm 5 m/s, default 2), without a word: limits above it
        would be commands the vehicle never flies.  Refused at bring-up, naming the limit;
        a vehicle that does not answer the read is not checked."""
        wp_speed = self.read_param("WP_SPEED", timeout_s)
        if wp_speed is None or wp_speed <= 0.0:
            return
        lim = self.config.limits
        for name, speed in (
            ("max_speed_mps", lim.max_speed_mps),
            ("min_speed_mps", -lim.min_speed_mps),
        ):
            if speed > wp_speed + 1e-6:
                raise InvalidValueError(
                    f"limits.{name}", speed if name == "max_speed_mps" else -speed,
                    f"within ±{wp_speed:g} m/s, the vehicle's WP_SPEED (ArduRover's GUIDED "
                    "clips a velocity target to it; raise WP_SPEED or lower the limit)",
                )  # fmt: skip

    def _takeoff(self, alt_m: float, timeout_s: float) -> None:
        return None  # a ground vehicle: armed is enough


class ArduCopterAutopilot(VelocityYawRateAutopilot):
    hold_mode = CopterMode.GUIDED
    safe_modes: ClassVar[dict[str, int]] = {"loiter": CopterMode.LOITER, "rtl": CopterMode.RTL}
    firmware_name = "ArduCopter"
    controls_altitude = True

    def __init__(self, config: AdapterConfig, setpoint: VelocitySetpoint | None = None) -> None:
        super().__init__(config, setpoint)
        self._taking_off = False

    def _emit(self, cmd: HoldCommand, full: bool) -> None:
        # a velocity target during the take-off would abandon it (ModeGuided::
        # set_vel_accel_NED_m switches the submode), so nothing is sent until it is done
        if not self._taking_off:
            super()._emit(cmd, full)

    def _arm_and_takeoff(self, takeoff_alt_m: float, timeout_s: float) -> None:
        """Copter takes off from GUIDED: mode, arm, MAV_CMD_NAV_TAKEOFF (param7 = metres
        above home), wait for 90 % of the altitude; setpoints are held back meanwhile."""
        deadline = time.monotonic() + timeout_s

        def left() -> float:
            return max(deadline - time.monotonic(), 0.1)

        self._taking_off = True
        try:
            self.set_mode(CopterMode.GUIDED, left())
            self.arm(left())
            self.command_long(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, takeoff_alt_m)
            self._wait_alt(0.9 * takeoff_alt_m, left())
        finally:
            self._taking_off = False
