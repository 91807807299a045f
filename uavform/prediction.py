"""Dead-time compensation: states predicted to the time the next command takes effect.

A real autopilot answers a hold command after a dead time d (≈ 0.23-0.4 s on ArduPlane,
ARCHITECTURE.md).  A controller designed for the delay-free model (4.2)-(4.3) then acts on
stale information; its delay margin is small (bench/margins.py).  The remedy is a predictor
(Smith's idea, in state form): the controller is evaluated at t + d, on

- the follower's own state propagated through the commands already sent but not yet acting
  (they are known: the agent sent them), with the assumed autopilot model — each channel's
  at its own dead time where the speed channel's is the longer (:func:`channel_terms`;
  the horizon is then the turn channel's, the speed's extra delay left to its lead), and
- the leader's state extrapolated by d on a constant-speed, constant-turn-rate arc
  (:func:`extrapolate`; C3 extrapolates its own pose-only leader estimate internally).

Pure functions; the agent keeps the queue of in-flight commands.
"""

from __future__ import annotations

from collections.abc import Sequence

from uavform.kinematics import arc_displacement
from uavform.models import HoldingParams, HoldingStep
from uavform.types import HoldCommand, VehicleState, wrap_pi


def extrapolate(state: VehicleState, horizon_s: float) -> VehicleState:
    """``state`` moved ``horizon_s`` ahead with speed and turn rate held (exact arc)."""
    if horizon_s <= 0.0:
        return state
    v, w = state.speed_mps, state.turn_rate_rad_s
    psi = state.heading_rad
    dn, de = arc_displacement(v, w, psi, horizon_s)
    # finite from a finite state (issue 11: no re-validation on the per-step path)
    return VehicleState._trusted(
        state.t_s + horizon_s,
        state.north_m + dn,
        state.east_m + de,
        state.alt_m + state.climb_rate_mps * horizon_s,
        wrap_pi(psi + w * horizon_s),
        v,
        w,
        state.climb_rate_mps,
        state.speed_rate_mps2,
        state.turn_accel_rad_s2,
    )


def predict_own(
    state: VehicleState, in_flight: Sequence[HoldCommand], dt_s: float, model: HoldingStep
) -> VehicleState:
    """The own state after the in-flight commands have acted, one per ``dt_s`` in order,
    through the assumed holding model ``model`` (a :class:`HoldingStep` over ``dt_s``;
    altitude not predicted)."""
    terms = [model.planar_terms(c.speed_mps, c.turn_rate_rad_s) for c in in_flight]
    return predict_own_terms(state, terms, dt_s, model)


def predict_own_terms(
    state: VehicleState, in_flight: Sequence[tuple[float, ...]], dt_s: float, model: HoldingStep
) -> VehicleState:
    """:func:`predict_own` of in-flight commands kept as their ``model.planar_terms`` (the
    agent's queue: each command's own products computed once, not once an update)."""
    n, e, psi, v, w = model.step_planar_terms(
        state.north_m,
        state.east_m,
        state.heading_rad,
        state.speed_mps,
        state.turn_rate_rad_s,
        in_flight,
    )
    return VehicleState._trusted(
        state.t_s + dt_s * len(in_flight),
        n,
        e,
        state.alt_m,
        psi,
        v,
        w,
        state.climb_rate_mps,
        state.speed_rate_mps2,
        state.turn_accel_rad_s2,
    )


def channel_terms(in_flight: Sequence[tuple[float, ...]], horizon: int) -> list[tuple[float, ...]]:
    """The ``horizon`` steps' terms when the speed channel's dead time is longer: the
    queue ``in_flight`` holds the last n ≥ ``horizon`` commands' ``HoldingStep.planar_terms``
    (oldest first, one per δT); at step k ahead the speed channel flies the command sent
    n − k periods ago, the turn channel the one sent ``horizon`` − k periods ago (its speed
    term is the first, V_c; the rest are ω_c's)."""
    n = len(in_flight)
    if not 0 <= horizon <= n:
        raise ValueError(f"horizon: got {horizon}; allowed: within [0, {n}]")
    off = n - horizon
    return [(in_flight[k][0], *in_flight[off + k][1:]) for k in range(horizon)]


def predictor_model(tau_speed_s: float, tau_turn_s: float, dt_s: float) -> HoldingStep:
    """The assumed planar autopilot model used for prediction (altitude not predicted)."""
    return HoldingStep(HoldingParams(tau_speed_s, tau_turn_s, 0.0, 0.0), dt_s)
