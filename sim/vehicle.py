"""In-process simulated vehicles: the holding-mode autopilot model (4.2)-(4.3) and the
unicycle, wrapped as a :class:`~uavform.autopilot.HoldingAutopilot` for lockstep runs."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from uavform.autopilot import AutopilotMode
from uavform.errors import InvalidValueError
from uavform.models import HoldingParams, HoldingStep
from uavform.types import (
    NO_SATURATION,
    HoldCommand,
    Saturation,
    VehicleKind,
    VehicleLimits,
    VehicleState,
    require_finite,
)


@dataclass(frozen=True, slots=True)
class InitialState:
    """Where a simulated vehicle starts."""

    north_m: float
    east_m: float
    alt_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_rad_s: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self)


class SimVehicle:
    """A holding-mode autopilot model (or unicycle) advanced in lockstep.

    The autopilot clips each command to ``limits`` (speed range, |turn rate|) and slews
    its altitude reference at no more than the climb/sink limits, as a real autopilot's
    altitude governor does; ``send`` reports which channels it clipped.
    """

    def __init__(
        self,
        kind: VehicleKind,
        initial: InitialState,
        limits: VehicleLimits,
        params: HoldingParams,
        dt_s: float,
        substeps: int = 1,
        t0_s: float = 0.0,
    ) -> None:
        self.kind = kind
        self.limits = limits
        self.params = params
        self._stepper = HoldingStep(params, dt_s, substeps)
        self.dt_s = dt_s
        if not limits.min_speed_mps <= initial.speed_mps <= limits.max_speed_mps:
            raise InvalidValueError(
                "initial.speed_mps",
                initial.speed_mps,
                f"within the vehicle's speed limits [{limits.min_speed_mps}, "
                f"{limits.max_speed_mps}]",
            )
        self._t0_s = t0_s
        self._k = 0
        self.t_s = t0_s
        self._x = (
            initial.north_m,
            initial.east_m,
            initial.heading_rad,
            initial.speed_mps,
            initial.turn_rate_rad_s,
            initial.alt_m,
            0.0,
        )
        self._cmd = HoldCommand(initial.speed_mps, initial.turn_rate_rad_s, initial.alt_m)
        # dead time: the speed/turn commands reach the dynamics this many periods late
        self._delay_steps = round(params.dead_time_s / dt_s)
        self._pipeline: deque[tuple[float, float]] = deque(
            [(initial.speed_mps, initial.turn_rate_rad_s / params.turn_rate_gain)]
            * self._delay_steps
        )
        self._alt_ref = initial.alt_m
        self._prev_v = initial.speed_mps
        self._prev_w = initial.turn_rate_rad_s
        self.last_saturation = NO_SATURATION
        self._alt_saturated = False
        self._state: VehicleState | None = None

    # -- HoldingAutopilot -----------------------------------------------------------
    @property
    def mode(self) -> AutopilotMode:
        return AutopilotMode.HOLD

    @property
    def link_alive(self) -> bool:
        return True

    def send(self, cmd: HoldCommand) -> Saturation:
        clipped, sat = self.limits.clamp(cmd)
        if self._alt_saturated:
            sat = Saturation.of(sat.speed, sat.turn_rate, True)
        if clipped is not self._cmd:  # the state's V̇, ω̇ follow the command in force
            self._cmd = clipped
            self._state = None
        self.last_saturation = sat
        return sat

    @property
    def command(self) -> HoldCommand:
        """The command in force (after clipping)."""
        return self._cmd

    def latest_state(self) -> VehicleState:
        if self._state is not None:
            return self._state
        n, e, psi, v, w, h, hd = self._x
        p = self.params
        # the input acting over the next period (the dead-time pipeline's head)
        v_in, w_in = (
            self._pipeline[0]
            if self._delay_steps
            else (
                self._cmd.speed_mps,
                self._cmd.turn_rate_rad_s,
            )
        )
        # V̇, ω̇ from (4.3); with an instantaneous channel, the last step's difference
        vdot = (v_in - v) / p.tau_speed_s if p.tau_speed_s > 0.0 else (v - self._prev_v) / self.dt_s
        if p.tau_turn_s > 0.0:
            wdot = (w_in * p.turn_rate_gain - w) / p.tau_turn_s
        else:
            wdot = (w - self._prev_w) / self.dt_s
        # the model's own finite values: no re-validation (uavform.types, ``_trusted``)
        self._state = VehicleState._trusted(self.t_s, n, e, h, psi, v, w, hd, vdot, wdot)
        return self._state

    def reference_state(self) -> VehicleState:
        """The state as a scripted reference publishes it: a channel without lag (τ = 0, no
        dead time) reports the input in force from now on, so a tracker sees the
        reference input [v_r(k), ω_r(k)] of this sample (Ch. 6), not the previous one."""
        st = self.latest_state()
        p = self.params
        if self._delay_steps or (p.tau_speed_s > 0.0 and p.tau_turn_s > 0.0):
            return st
        v = self._cmd.speed_mps if p.tau_speed_s == 0.0 else st.speed_mps
        w = (
            self._cmd.turn_rate_rad_s * p.turn_rate_gain
            if p.tau_turn_s == 0.0
            else st.turn_rate_rad_s
        )
        if v == st.speed_mps and w == st.turn_rate_rad_s:
            return st
        return VehicleState._trusted(
            st.t_s, st.north_m, st.east_m, st.alt_m, st.heading_rad, v, w,
            st.climb_rate_mps, st.speed_rate_mps2, st.turn_accel_rad_s2,
        )  # fmt: skip

    def set_heading(self, heading_rad: float) -> None:
        """Re-orient the vehicle instantly (scripted reference perturbations, §6.5.1)."""
        from uavform.types import wrap_pi

        x = list(self._x)
        x[2] = wrap_pi(heading_rad)
        self._x = tuple(x)
        self._state = None

    # -- lockstep -----------------------------------------------------------------
    def advance(self) -> None:
        """Advance one period ``dt_s`` with the command in force."""
        dt = self.dt_s
        cmd = self._cmd
        lim = self.limits
        if self.kind is VehicleKind.UNICYCLE:
            rate = 0.0  # a ground vehicle keeps its altitude
            self._alt_ref = self._x[5]
        else:
            want = (cmd.alt_m - self._alt_ref) / dt
            rate = min(max(want, -lim.max_sink_rate_mps), lim.max_climb_rate_mps)
            if (rate != want) != self._alt_saturated:
                self._alt_saturated = rate != want
                sat = self.last_saturation
                self.last_saturation = Saturation.of(sat.speed, sat.turn_rate, self._alt_saturated)
        self._prev_v, self._prev_w = self._x[3], self._x[4]
        v_in, w_in = cmd.speed_mps, cmd.turn_rate_rad_s
        if self._delay_steps:
            self._pipeline.append((v_in, w_in))
            v_in, w_in = self._pipeline.popleft()
        gain = self.params.turn_rate_gain
        if gain != 1.0:
            w_in *= gain
        self._x = self._stepper.step(self._x, v_in, w_in, self._alt_ref, rate)
        self._alt_ref += rate * dt
        self._k += 1
        self.t_s = self._t0_s + self._k * dt
        self._state = None
