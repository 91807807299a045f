"""The MAVLink vocabulary uavform speaks, in one place — every protocol number taken from
pymavlink (the ``ardupilotmega`` dialect and ``mavutil``'s ArduPilot mode mappings), never
typed by hand.  Used by the adapters (``bridges/mavlink``) and by the SITL that stands in for
the autopilots (``sim/sitl``): both sides of the link speak from the same table.

A leaf module: it imports only pymavlink (``sim`` may import it without depending on the
rest of ``bridges``; tests/test_layers.py allows exactly this)."""

from __future__ import annotations

from enum import IntEnum

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav


def _modes(name: str, mapping: dict[int, str], names: tuple[str, ...]) -> type[IntEnum]:
    """An IntEnum of the named ArduPilot custom modes, numbered by ``mavutil``'s table."""
    by_name = {n: num for num, n in mapping.items()}
    return IntEnum(name, {n: by_name[n] for n in names})  # type: ignore[return-value]


#: ArduPlane custom modes (HEARTBEAT.custom_mode) uavform uses
PlaneMode = _modes(
    "PlaneMode", mavutil.mode_mapping_apm,
    ("MANUAL", "AUTO", "RTL", "LOITER", "TAKEOFF", "GUIDED", "INITIALISING"),
)  # fmt: skip
#: ArduRover custom modes
RoverMode = _modes(
    "RoverMode", mavutil.mode_mapping_rover,
    ("MANUAL", "HOLD", "AUTO", "RTL", "GUIDED", "INITIALISING"),
)  # fmt: skip
#: ArduCopter custom modes (Copter has no INITIALISING: it reports STABILIZE meanwhile)
CopterMode = _modes(
    "CopterMode", mavutil.mode_mapping_acm,
    ("STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND"),
)  # fmt: skip

# ArduPlane's GUIDED rate-limited target commands (ardupilotmega.xml)
MAV_CMD_GUIDED_CHANGE_SPEED = mav.MAV_CMD_GUIDED_CHANGE_SPEED
MAV_CMD_GUIDED_CHANGE_ALTITUDE = mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE
MAV_CMD_GUIDED_CHANGE_HEADING = mav.MAV_CMD_GUIDED_CHANGE_HEADING
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the pre-arm checks: ArduPilot's
#: documented magic number (AP_Arming), which no dialect enumerates
ARM_FORCE_MAGIC = 21196

# commands, frames, flags the adapters and the SITL use
HEADING_TYPE_HEADING = mav.HEADING_TYPE_HEADING
MAV_AUTOPILOT_INVALID = mav.MAV_AUTOPILOT_INVALID
MAV_CMD_COMPONENT_ARM_DISARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_DO_SET_MODE = mav.MAV_CMD_DO_SET_MODE
MAV_CMD_NAV_TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF
MAV_CMD_SET_MESSAGE_INTERVAL = mav.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_FRAME_BODY_NED = mav.MAV_FRAME_BODY_NED
MAV_FRAME_GLOBAL = mav.MAV_FRAME_GLOBAL
MAV_FRAME_GLOBAL_RELATIVE_ALT = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
MAV_FRAME_LOCAL_NED = mav.MAV_FRAME_LOCAL_NED
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_SAFETY_ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
MAV_RESULT_ACCEPTED = mav.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS = mav.MAV_RESULT_IN_PROGRESS
MAV_SYS_STATUS_AHRS = mav.MAV_SYS_STATUS_AHRS
MAV_SYS_STATUS_PREARM_CHECK = mav.MAV_SYS_STATUS_PREARM_CHECK
MAV_TYPE_GCS = mav.MAV_TYPE_GCS
SPEED_TYPE_AIRSPEED = mav.SPEED_TYPE_AIRSPEED

# COMMAND_ACK results
ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
TYPEMASK_VELOCITY_IGNORE = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
TYPEMASK_ACCEL_IGNORE = (
    mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
TYPEMASK_POSITION_IGNORE = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
TYPEMASK_FORCE_SET = mav.POSITION_TARGET_TYPEMASK_FORCE_SET
TYPEMASK_YAW_IGNORE = mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
TYPEMASK_YAW_RATE_IGNORE = mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

# SET_ATTITUDE_TARGET type_mask bits
ATT_BODY_ROLL_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
ATT_BODY_PITCH_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
ATT_BODY_YAW_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
ATT_THROTTLE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
ATT_ATTITUDE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
ATT_BODY_RATES_IGNORE = (
    ATT_BODY_ROLL_RATE_IGNORE | ATT_BODY_PITCH_RATE_IGNORE | ATT_BODY_YAW_RATE_IGNORE
)
#: ArduRover GUIDED velocity + yaw-rate target: position, acceleration and yaw ignored
TYPEMASK_VELOCITY_YAW_RATE = TYPEMASK_POSITION_IGNORE | TYPEMASK_ACCEL_IGNORE | TYPEMASK_YAW_IGNORE
#: EKF_STATUS_REPORT flags a vehicle needs before arming (attitude, horizontal velocity and
#: absolute horizontal position)
EKF_REQUIRED_FLAGS = mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_POS_HORIZ_ABS


def result_name(result: int) -> str:
    """``MAV_RESULT_DENIED`` → ``"DENIED"`` (the dialect's name), else ``"MAV_RESULT n"``."""
    entry = mav.enums["MAV_RESULT"].get(result)
    if entry is None or entry.name.endswith("_ENUM_END"):
        return f"MAV_RESULT {result}"
    return entry.name.removeprefix("MAV_RESULT_")


__all__ = [
    "ACCEPTED",
    "ARM_FORCE_MAGIC",
    "ATT_ATTITUDE_IGNORE",
    "ATT_BODY_PITCH_RATE_IGNORE",
    "ATT_BODY_RATES_IGNORE",
    "ATT_BODY_ROLL_RATE_IGNORE",
    "ATT_BODY_YAW_RATE_IGNORE",
    "ATT_THROTTLE_IGNORE",
    "DENIED",
    "EKF_REQUIRED_FLAGS",
    "FAILED",
    "HEADING_TYPE_HEADING",
    "MAV_AUTOPILOT_INVALID",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_DO_SET_MODE",
    "MAV_CMD_GUIDED_CHANGE_ALTITUDE",
    "MAV_CMD_GUIDED_CHANGE_HEADING",
    "MAV_CMD_GUIDED_CHANGE_SPEED",
    "MAV_CMD_NAV_TAKEOFF",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
    "MAV_FRAME_BODY_NED",
    "MAV_FRAME_GLOBAL",
    "MAV_FRAME_GLOBAL_RELATIVE_ALT",
    "MAV_FRAME_LOCAL_NED",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_IN_PROGRESS",
    "MAV_SYS_STATUS_AHRS",
    "MAV_SYS_STATUS_PREARM_CHECK",
    "MAV_TYPE_GCS",
    "SPEED_TYPE_AIRSPEED",
    "TEMPORARILY_REJECTED",
    "TYPEMASK_ACCEL_IGNORE",
    "TYPEMASK_FORCE_SET",
    "TYPEMASK_POSITION_IGNORE",
    "TYPEMASK_VELOCITY_IGNORE",
    "TYPEMASK_VELOCITY_YAW_RATE",
    "TYPEMASK_YAW_IGNORE",
    "TYPEMASK_YAW_RATE_IGNORE",
    "UNSUPPORTED",
    "CopterMode",
    "PlaneMode",
    "RoverMode",
    "result_name",
]  # fmt: skip
