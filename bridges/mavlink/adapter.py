"""MAVLink autopilot adapters implementing :class:`uavform.autopilot.HoldingAutopilot`.

One class per firmware family turns hold commands (4.3) into what that firmware accepts:
:class:`~bridges.mavlink.arduplane.ArduPlaneAutopilot` (GUIDED_CHANGE_* commands, turn-rate
hold built on the heading controller), :class:`~bridges.mavlink.ardurover.ArduRoverAutopilot`
and :class:`~bridges.mavlink.ardurover.ArduCopterAutopilot` (velocity + yaw-rate setpoints),
:class:`~bridges.mavlink.px4.Px4Autopilot` (offboard setpoints).  This base holds what they
share: the link, telemetry decoding, mode switching with ACK + HEARTBEAT confirmation,
message-rate requests, the setpoint stream and the bring-up sequence.

Receive side: the link's background reader thread (see :mod:`bridges.mavlink.link`); the
setpoint stream runs in that thread too, at ``stream_hz``, so targets keep flowing (and the
firmware's 3 s command timeout never lapses) even if the agent loop stalls briefly.
:meth:`send` never blocks on the network: it stores the command, emits it at once when the
vehicle is in its hold mode (else it is sent as soon as the hold mode is confirmed) and
raises :class:`CommandRejectedError` for a rejection of an earlier streamed command.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import ClassVar

from bridges.mavlink.clock import ClockSync
from bridges.mavlink.geodetic import GeoPoint, LocalFrame
from bridges.mavlink.link import (
    LinkConfig,
    MavlinkLink,
    PendingCommand,
    result_name,
)
from bridges.mavlink.telemetry import TelemetryConfig, TelemetryDecoder, VehicleStatus
from bridges.mavlink.vocabulary import (
    FAILED,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    TEMPORARILY_REJECTED,
)
from uavform.autopilot import AutopilotMode
from uavform.errors import CommandRejectedError, InvalidValueError, LinkError
from uavform.types import HoldCommand, Saturation, VehicleLimits, VehicleState

# message ids for SET_MESSAGE_INTERVAL
MSG_IDS = {
    "SYS_STATUS": 1,
    "GPS_RAW_INT": 24,
    "ATTITUDE": 30,
    "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33,
    "VFR_HUD": 74,
}


@dataclass(frozen=True, slots=True)
class AdapterConfig:
    """Settings shared by every adapter (per-firmware extras live in their own classes)."""

    link: LinkConfig
    home: GeoPoint
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    stream_hz: float = 10.0  # setpoint stream / plane turn-hold update rate
    command_timeout_s: float = 1.0
    command_retries: int = 2
    # requested telemetry rates (Hz); a DENIED rate is retried at half the rate
    message_rates_hz: tuple[tuple[str, float], ...] = (
        ("ATTITUDE", 25.0),
        ("GLOBAL_POSITION_INT", 25.0),
        ("VFR_HUD", 10.0),
        ("SYS_STATUS", 2.0),
        ("GPS_RAW_INT", 2.0),
    )

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stream_hz) and self.stream_hz >= 2.0):
            raise InvalidValueError(
                "stream_hz",
                self.stream_hz,
                ">= 2 Hz (PX4 offboard needs > 2 Hz; ArduPilot drops a guided target after 3 s)",
            )
        if not self.command_timeout_s > 0.0:
            raise InvalidValueError("command_timeout_s", self.command_timeout_s, "> 0")
        for name, hz in self.message_rates_hz:
            if name not in MSG_IDS:
                raise InvalidValueError("message_rates_hz", name, f"one of {sorted(MSG_IDS)}")
            if not hz > 0.0:
                raise InvalidValueError(f"message_rates_hz.{name}", hz, "> 0")


#: COMMAND_ACK results after which arming is retried (pre-arm checks not yet passed)
RETRYABLE_RESULTS = (TEMPORARILY_REJECTED, FAILED)


class MavlinkAutopilot:
    """Base of the firmware adapters (not used directly)."""

    #: custom mode numbers, set by subclasses
    hold_mode: int = -1
    takeoff_mode: int | None = None
    firmware_name = "generic"
    #: the modes a run may leave the vehicle in when it ends early ("loiter", "rtl")
    safe_modes: ClassVar[dict[str, int]] = {}

    def __init__(self, config: AdapterConfig) -> None:
        self.config = config
        self.frame = LocalFrame(config.home)
        self.clock = ClockSync()
        self.decoder = TelemetryDecoder(self.frame, config.telemetry, self.clock)
        self.link = MavlinkLink(config.link)
        self._lock = threading.Lock()
        self._cmd: HoldCommand | None = None
        self._state: VehicleState | None = None
        self._in_hold = False
        self._rejections: list[tuple[str, int]] = []
        self.granted_rates_hz: dict[str, float] = {}
        self.stream_count = 0
        self._streaming = True
        self._state_listeners: list = []
        #: PARAM_VALUEs heard (name -> value), filled by :meth:`read_param` and any others
        self.params: dict[str, float] = {}
        self.link.add_listener(self._on_message)
        self.link.on_async_rejection = self._note_async_rejection
        self.link.add_periodic(1.0 / config.stream_hz, self._on_tick)

    # -- HoldingAutopilot ------------------------------------------------------------
    def send(self, cmd: HoldCommand) -> Saturation:
        """Set the hold commands (clipped to ``config.limits``); non-blocking."""
        clipped, sat = self.clamp(cmd)
        with self._lock:
            self._cmd = clipped
            rejected, self._rejections = self._rejections, []
        if rejected:
            name, result = rejected[0]
            raise CommandRejectedError(
                f"{name} rejected by the {self.firmware_name} vehicle: {result_name(result)} "
                f"({result}); {len(rejected)} rejection(s) since the last send",
                name,
                result,
            )
        if self._in_hold and self.link.link_alive:
            self._emit(clipped, full=False)
        return sat

    def latest_state(self) -> VehicleState | None:
        return self._state

    @property
    def mode(self) -> AutopilotMode:
        if self.link.last_heartbeat_local_s is None:
            return AutopilotMode.INITIALIZING
        if not self.link.link_alive:
            return AutopilotMode.FAILSAFE
        st = self.status
        if not st.armed:
            return AutopilotMode.DISARMED if self.prearm_ready() else AutopilotMode.INITIALIZING
        if st.custom_mode == self.hold_mode:
            return AutopilotMode.HOLD
        if self.takeoff_mode is not None and st.custom_mode == self.takeoff_mode:
            return AutopilotMode.TAKEOFF
        return AutopilotMode.OTHER

    @property
    def link_alive(self) -> bool:
        return self.link.link_alive

    def add_state_listener(self, fn) -> None:
        """``fn(state)`` is called in the reader thread for every decoded state (for
        event-driven agents and recording; keep it short)."""
        self._state_listeners.append(fn)

    # -- firmware specifics (overridden) --------------------------------------------------
    def clamp(self, cmd: HoldCommand) -> tuple[HoldCommand, Saturation]:
        return self.config.limits.clamp(cmd)

    def _emit(self, cmd: HoldCommand, full: bool) -> None:
        """Send ``cmd`` now (``full``: everything, as after entering the hold mode)."""
        raise NotImplementedError

    def _stream(self, cmd: HoldCommand, now_s: float) -> None:
        """Periodic re-send while in the hold mode (default: the whole setpoint)."""
        self._emit(cmd, full=False)

    def _set_mode_params(self, custom_mode: int) -> tuple[float, ...]:
        return (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(custom_mode))

    def _takeoff(self, alt_m: float, timeout_s: float) -> None:
        raise NotImplementedError

    # -- connection ------------------------------------------------------------------
    @property
    def status(self) -> VehicleStatus:
        return self.decoder.status

    def connect(self, timeout_s: float = 10.0, request_rates: bool = True) -> None:
        """Start the reader, wait for the vehicle's HEARTBEAT, request telemetry rates."""
        self.link.start()
        self.link.wait_heartbeat(timeout_s)
        if request_rates:
            self.request_message_rates()

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> MavlinkAutopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def command_long(self, command: int, *params: float, wait: bool = True) -> PendingCommand:
        return self.link.command_long(
            command,
            *params,
            wait=wait,
            timeout_s=self.config.command_timeout_s,
            retries=self.config.command_retries,
        )

    def command_int(self, command: int, frame: int = 0, *args, wait: bool = True, **kw):
        return self.link.command_int(
            command,
            frame,
            *args,
            wait=wait,
            timeout_s=self.config.command_timeout_s,
            retries=self.config.command_retries,
            **kw,
        )

    def read_param(self, name: str, timeout_s: float = 2.0, attempts: int = 2) -> float | None:
        """The vehicle's parameter ``name`` (PARAM_REQUEST_READ, resent ``attempts`` times
        within ``timeout_s``), or None if it did not answer (no such parameter)."""
        self.params.pop(name, None)
        for _ in range(max(1, attempts)):
            self.link.send(
                self.link.mav.param_request_read_encode(
                    self.link._tsys(), self.link.target_component, name.encode(), -1
                )
            )
            if self.link.wait_until(lambda: name in self.params, timeout_s / max(1, attempts)):
                return self.params[name]
        return None

    def request_message_rates(self) -> dict[str, float]:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each configured stream; a DENIED rate (Plane caps
        at 25 Hz) is halved until accepted or below 1 Hz."""
        for name, hz in self.config.message_rates_hz:
            rate = hz
            while True:
                try:
                    self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[name], 1.0e6 / rate)
                    self.granted_rates_hz[name] = rate
                    break
                except CommandRejectedError:
                    rate /= 2.0
                    if rate < 1.0:
                        break
        return dict(self.granted_rates_hz)

    def set_mode(self, custom_mode: int, timeout_s: float = 5.0) -> None:
        """MAV_CMD_DO_SET_MODE, check the ACK, then wait for a HEARTBEAT showing the mode."""
        self.command_long(MAV_CMD_DO_SET_MODE, *self._set_mode_params(custom_mode))
        if not self.link.wait_until(lambda: self.status.custom_mode == custom_mode, timeout_s):
            raise LinkError(
                f"mode {custom_mode} ACCEPTED but no HEARTBEAT showed it within {timeout_s} s "
                f"(custom_mode {self.status.custom_mode})"
            )

    def enter_safe_mode(self, name: str, timeout_s: float = 5.0) -> None:
        """Stop streaming hold set points and switch to safe mode ``name`` (one of
        :attr:`safe_modes`: the vehicle then flies on its own when the run ends early)."""
        mode = self.safe_modes.get(name)
        if mode is None:
            raise InvalidValueError(
                "safe_mode", name, " or ".join(self.safe_modes) or "none (no safe mode known)"
            )
        self._in_hold = False
        self.set_mode(mode, timeout_s)

    def arm(self, timeout_s: float = 10.0) -> None:
        """Arm (retrying TEMPORARILY_REJECTED / FAILED until ``timeout_s``), wait for armed."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
                break
            except CommandRejectedError as e:
                # pre-arm checks still running: worth retrying; DENIED, UNSUPPORTED: not
                if e.result not in RETRYABLE_RESULTS or time.monotonic() >= deadline:
                    raise
                # wait for the next SYS_STATUS/HEARTBEAT before retrying
                n = self.status.heartbeats
                self.link.wait_until(lambda n=n: self.status.heartbeats > n, 2.0)
        if not self.link.wait_until(lambda: self.status.armed, timeout_s):
            raise LinkError(f"arm ACCEPTED but the vehicle reported armed within {timeout_s} s")

    def prearm_ready(self) -> bool:
        """Pre-arm checks passed (SYS_STATUS bit), GPS fix ≥ 3D, AHRS/EKF not unhealthy."""
        st = self.status
        if st.prearm_ok is False or st.ahrs_ok is False or st.ekf_ok is False:
            return False
        if st.gps_fix_type is None or st.gps_fix_type < 3:
            return False
        return st.prearm_ok is not False

    def wait_prearm(self, timeout_s: float) -> None:
        if not self.link.wait_until(self.prearm_ready, timeout_s):
            st = self.status
            raise LinkError(
                f"pre-arm not ready within {timeout_s} s: prearm_ok={st.prearm_ok}, "
                f"gps_fix={st.gps_fix_type}, ahrs_ok={st.ahrs_ok}, ekf_ok={st.ekf_ok}"
            )

    def wait_state(self, timeout_s: float) -> VehicleState:
        if not self.link.wait_until(lambda: self._state is not None, timeout_s):
            raise LinkError(f"no position/attitude telemetry within {timeout_s} s")
        assert self._state is not None
        return self._state

    def bring_up(
        self, cmd: HoldCommand | None = None, takeoff_alt_m: float = 50.0, timeout_s: float = 120.0
    ) -> None:
        """Reach the hold mode with ``cmd`` active: wait pre-arm, arm, take off, switch to
        GUIDED / offboard, re-send the targets after the mode is confirmed — or find the
        vehicle already in its hold mode (airborne) and just send the targets."""
        deadline = time.monotonic() + timeout_s

        def left() -> float:
            return max(deadline - time.monotonic(), 0.1)

        if self.link.last_heartbeat_local_s is None:
            self.connect(min(left(), 10.0))
        elif not self.granted_rates_hz and self.config.message_rates_hz:
            # the caller started the link and a HEARTBEAT came in before bring_up: the
            # telemetry rates were never asked for (the vehicle would stay at its defaults)
            self.request_message_rates()
        state = self.wait_state(left())
        self._check_vehicle(min(left(), 4.0))
        if cmd is None:
            cmd = HoldCommand(
                max(state.speed_mps, self.config.limits.min_speed_mps)
                if self.needs_airspeed()
                else 0.0,
                0.0,
                max(state.alt_m, takeoff_alt_m),
            )
        with self._lock:
            self._cmd = self.clamp(cmd)[0]
        if self.status.armed and self.status.custom_mode == self.hold_mode:
            self._enter_hold_confirmed()
            return
        if not self.status.armed:
            self.wait_prearm(left())
            self._arm_and_takeoff(takeoff_alt_m, left())
        self._switch_to_hold(left())

    def needs_airspeed(self) -> bool:
        return False

    def _check_vehicle(self, timeout_s: float) -> None:
        """Refuse a vehicle whose settings would silently change the commands (firmware
        specific, e.g. ArduRover's WP_SPEED; default: nothing to check)."""

    def _arm_and_takeoff(self, takeoff_alt_m: float, timeout_s: float) -> None:
        self.arm(timeout_s)
        self._takeoff(takeoff_alt_m, timeout_s)

    def _switch_to_hold(self, timeout_s: float) -> None:
        self.set_mode(self.hold_mode, timeout_s)
        self._enter_hold_confirmed()

    def _enter_hold_confirmed(self) -> None:
        self._in_hold = True
        cmd = self._cmd
        if cmd is not None:
            self._emit(cmd, full=True)

    def _wait_alt(self, alt_m: float, timeout_s: float) -> None:
        ok = self.link.wait_until(
            lambda: self._state is not None and self._state.alt_m >= alt_m, timeout_s
        )
        if not ok:
            alt = None if self._state is None else round(self._state.alt_m, 1)
            raise LinkError(f"take-off did not reach {alt_m} m within {timeout_s} s (alt {alt})")

    # -- reader-thread callbacks -----------------------------------------------------
    def _on_message(self, msg, local_s: float) -> None:
        if msg.get_type() == "PARAM_VALUE":
            pid = msg.param_id
            pid = pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)
            if math.isfinite(msg.param_value):
                self.params[pid.rstrip("\x00")] = float(msg.param_value)
            return
        if msg.get_type() == "HEARTBEAT":
            self.decoder.update(msg, local_s)
            in_hold = self.status.custom_mode == self.hold_mode and self.status.armed
            if in_hold and not self._in_hold and self._cmd is not None:
                # entered the hold mode (possibly by someone else): targets were reset
                self._in_hold = True
                self._emit(self._cmd, full=True)
            self._in_hold = in_hold
            return
        state = self.decoder.update(msg, local_s)
        if state is not None:
            state = self._refine_state(msg, state)
            self._state = state
            for fn in self._state_listeners:
                fn(state)

    def _refine_state(self, msg, state: VehicleState) -> VehicleState:
        """The decoded ``state`` as the formation sees it (firmware specific; default: as
        decoded).  Called in the reader thread for every decoded state, with its message."""
        return state

    def restart_estimates(self) -> None:
        """Forget what was estimated from the telemetry so far (the vehicle was reset to
        its initial state: nothing may be differenced or filtered across the jump) — the
        decoder's rates and a firmware adapter's own estimates (:meth:`_restart_refinement`)."""
        self.decoder.restart()
        self._restart_refinement()

    def _restart_refinement(self) -> None:
        """Reset the state :meth:`_refine_state` keeps (firmware specific; default: none)."""

    def _note_async_rejection(self, p: PendingCommand) -> None:
        with self._lock:
            self._rejections.append((p.name, p.result if p.result is not None else -1))

    def pause_stream(self) -> None:
        """Stop the periodic re-send of the set points: the caller sends every control
        period itself (a stepped SITL, whose commands must not depend on wall time)."""
        self._streaming = False

    def _on_tick(self, now_s: float) -> None:
        cmd = self._cmd
        if cmd is not None and self._in_hold and self._streaming and self.link.link_alive:
            self.stream_count += 1
            self._stream(cmd, now_s)
