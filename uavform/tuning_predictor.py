"""The loop with its dead-time predictor, in discrete time: the margin of the code that flies
to a wrong dead time (issue 8 item 3; docs/tuning.md "The predictor in the loop").  Pure.

:mod:`uavform.tuning` leaves the predictor out (its margins are the plain loop's).  The
agent is a sampled system, so here the whole loop is written at its control period δT, as
the agent runs it:

- the plant of :func:`uavform.tuning.loop_blocks` (the relative kinematics (4.9), the
  profile's speed and turn channels) discretised exactly under a zero-order hold, each
  channel's input delayed by its dead time D = (n + φ)·δT: x⁺ = Φx + Γ₀u[k−n] + Γ₁u[k−n−1],
  Γ₀ = ∫₀^{(1−φ)δT} e^{Aσ}dσ·b, Γ₁ = e^{A(1−φ)δT} ∫₀^{φδT} e^{Aσ}dσ·b;
- the agent's update linearised about the slot by central differences of its own code
  (:func:`uavform.prediction.predict_own_terms` over the n̂ = d̂/δT commands in flight, the
  leader extrapolated, the controller's ``step``): the law's (V̇_k, ω_k) and the predicted
  (V, ω) from the measured (l, η, γ, V, ω) and the queue;
- the hold mapping's own recursion (:class:`uavform.hold.HoldMapper`: the integrator with
  its bleed, the lead τ̂_v, the filtered ω̇_d and the lead τ̂_ω), its clips left out.

The closed loop is a matrix T; the loop is stable while its spectral radius is below 1, and
the eigenvalue that leaves the unit circle names the frequency of the oscillation a run then
flies (checked against lockstep runs: tests/core/test_tuning_predictor.py).  Not modelled: the
clips and limits (a linearly unstable loop settles into a bounded cycle), C3's α-β tracker
(outside the follower's loop: it filters the leader), the reference governor, a speed channel
predicted over a longer dead time than the turn channel (``hold.speed_dead_time_s``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from uavform.controllers import registry
from uavform.controllers.robust import LeaderTrack
from uavform.errors import InvalidValueError
from uavform.prediction import extrapolate, predict_own_terms, predictor_model
from uavform.state_space_blocks import assemble
from uavform.tuning import TuneProblem, _core_blocks, equilibrium
from uavform.types import Pose, VehicleState

#: the plant dead times a margin scan tries, in steps of this fraction of δT
SCAN_STEP = 0.25


@dataclass(frozen=True, slots=True)
class LoopMode:
    """The closed loop's dominant eigenvalue: its modulus (per control period; ≥ 1:
    unstable) and the frequency of its oscillation (Hz; 0 for a real eigenvalue)."""

    modulus: float
    freq_hz: float

    @property
    def stable(self) -> bool:
        return self.modulus < 1.0


@dataclass(frozen=True, slots=True)
class PredictorMargin:
    """The loop with the predictor (its horizon ``predicted_s`` = n̂·δT) against the plant's
    true dead time (both channels): stable from ``low_s`` to ``high_s`` (None: unstable
    at the identified dead time, or at every scanned one), the mode at the identified dead
    times, and the modes just outside the interval (what a run there oscillates at)."""

    predicted_s: float
    identified_s: tuple[float, float]
    at_identified: LoopMode
    low_s: float | None
    high_s: float | None
    below: LoopMode | None
    above: LoopMode | None


def zoh_delay(
    a: np.ndarray, b: np.ndarray, dt_s: float, delay_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(Φ, Γ₀, Γ₁, n) of ẋ = Ax + b·u(t − D) under a zero-order hold of period ``dt_s``,
    D = ``delay_s`` = (n + φ)δT: x[k+1] = Φx[k] + Γ₀u[k−n] + Γ₁u[k−n−1] (module docstring)."""
    if not (math.isfinite(delay_s) and delay_s >= 0.0):
        raise InvalidValueError("delay_s", delay_s, "a finite number >= 0")
    steps = delay_s / dt_s
    n = math.floor(steps + 1e-9)
    phi = max(0.0, steps - n)
    nx = a.shape[0]

    def flow(tau: float) -> tuple[np.ndarray, np.ndarray]:
        m = np.zeros((nx + 1, nx + 1))
        m[:nx, :nx] = a * tau
        m[:nx, nx] = b * tau
        e = expm(m)
        return e[:nx, :nx], e[:nx, nx]

    big_phi, _ = flow(dt_s)
    e0, g0 = flow((1.0 - phi) * dt_s)
    g1 = e0 @ flow(phi * dt_s)[1]
    return big_phi, g0, g1, n


@functools.lru_cache(maxsize=8)
def _plant(problem: TuneProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the plant from (V_c, ω_c) as they reach it to (l, η, γ, V, ω), the
    leader flying straight (assembled once per problem: a scan asks at every dead time)."""
    keep = [b for b in _core_blocks(problem) if b.outputs in (("l", "eta", "gam"), ("V",), ("w",))]
    sys = assemble(keep, ("Vc_d", "wc_d", "wj"), ("l", "eta", "gam", "V", "w"))
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    if np.any(np.abs(d[:, :2]) > 1e-12):  # the channels are strictly proper
        raise InvalidValueError("profile", problem.profile.vehicle, "strictly proper channels")
    return a, b[:, :2], c


def agent_jacobian(problem: TuneProblem, n_hat: int) -> np.ndarray:
    """∂(V̇_k, ω_k, V̂, ω̂)/∂(l, η, γ, V, ω, queue V_c oldest first, queue ω_c): the agent's
    update about the slot (its own code: predictor, leader extrapolation, controller)."""
    ctrl = registry.build(problem.controller, problem.settings)
    x0 = equilibrium(problem)
    vj, dt = problem.leader_speed_mps, problem.control_period_s
    hold = problem.hold
    pred = predictor_model(hold.tau_speed_s, hold.tau_turn_s, dt)
    leader = VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, vj, 0.0)

    def update(z: np.ndarray) -> np.ndarray:
        l, eta, gam, v, w = z[:5]
        own = VehicleState(0.0, l * math.cos(eta), l * math.sin(eta), 0.0, eta - gam, v, w)
        if n_hat:
            queue = zip(z[5 : 5 + n_hat], z[5 + n_hat :], strict=True)
            own = predict_own_terms(own, [pred.planar_terms(a, b) for a, b in queue], dt, pred)
        if problem.controller == "C3":  # its tracker converged: it extrapolates the pose
            track = LeaderTrack(0.0, 0.0, 0.0, 0.0, vj, 0.0, 0.0, 3)
            res = ctrl.step(own.t_s, own, Pose(0.0, 0.0, 0.0, 0.0, 0.0), problem.setpoint, track)
        else:
            res = ctrl.step(own.t_s, own, extrapolate(leader, own.t_s), problem.setpoint)
        out = res.output
        return np.array(
            [out.speed_rate_mps2, out.turn_rate_rad_s, own.speed_mps, own.turn_rate_rad_s]
        )

    z0 = np.array([*x0, 0.0, *([vj] * n_hat), *([0.0] * n_hat)])
    h = np.array([1e-4 * x0[0], 1e-6, 1e-6, 1e-5, 1e-7, *([1e-5] * n_hat), *([1e-7] * n_hat)])
    eye = np.eye(len(z0))
    return np.column_stack(
        [
            (update(z0 + h[i] * eye[i]) - update(z0 - h[i] * eye[i])) / (2 * h[i])
            for i in range(len(z0))
        ]
    )


def predicted_steps(problem: TuneProblem) -> int:
    """n̂: the commands in flight the agent predicts over (its hold mapping's dead time)."""
    hold = problem.hold
    if hold.speed_dead_time_s > 0.0:
        raise InvalidValueError(
            "hold.speed_dead_time_s", hold.speed_dead_time_s,
            "0 (the discrete loop takes one predicted dead time for both channels)",
        )  # fmt: skip
    return round(hold.dead_time_s / problem.control_period_s)


def closed_loop_matrix(
    problem: TuneProblem,
    plant_dead_times_s: tuple[float, float],
    jacobian: np.ndarray | None = None,
) -> np.ndarray:
    """T of x[k+1] = T x[k]: the plant (its channels delayed by ``plant_dead_times_s``,
    speed and turn) under the agent and its mapping (module docstring).  ``jacobian``: an
    :func:`agent_jacobian` already computed for this problem."""
    hold, dt = problem.hold, problem.control_period_s
    n_hat = predicted_steps(problem)
    a, b, c = _plant(problem)
    nx = a.shape[0]
    chans = [zoh_delay(a, b[:, i], dt, plant_dead_times_s[i]) for i in range(2)]
    depth = max(n_hat, chans[0][3] + 1, chans[1][3] + 1, 1)
    jac = agent_jacobian(problem, n_hat) if jacobian is None else jacobian
    # the state: x | V_c sent 1..depth periods ago | ω_c likewise | V_ref, ω_d, ω̇_d
    n = nx + 2 * depth + 3
    hist = (nx, nx + depth)
    mem = nx + 2 * depth
    eye = np.eye(n)
    seen = np.zeros((5 + 2 * n_hat, n))
    seen[:5, :nx] = c
    for i in range(n_hat):  # the queue oldest first: sent n̂ … 1 periods ago
        seen[5 + i, hist[0] + n_hat - 1 - i] = 1.0
        seen[5 + n_hat + i, hist[1] + n_hat - 1 - i] = 1.0
    acc, w_cmd, v_hat, w_hat = jac @ seen
    # HoldMapper.map, its clips left out
    tb = hold.speed_ref_bleed_s
    bleed = min(1.0, dt / tb) if tb > 0.0 else 0.0
    ref = eye[mem] + acc * dt
    ref = ref + (v_hat - ref) * bleed
    v_c = ref + hold.tau_speed_s * acc + hold.speed_gain * (ref - v_hat)
    filt = min(1.0, dt / hold.turn_filter_s) if hold.turn_filter_s > 0.0 else 1.0
    w_dot = eye[mem + 2] + filt * ((w_cmd - eye[mem + 1]) / dt - eye[mem + 2])
    w_c = w_cmd + hold.tau_turn_s * w_dot + hold.turn_rate_gain * (w_cmd - w_hat)
    sent = (v_c, w_c)
    t = np.zeros((n, n))
    for ch in range(2):
        t[hist[ch]] = sent[ch]
        for i in range(1, depth):
            t[hist[ch] + i] = eye[hist[ch] + i - 1]
    t[mem], t[mem + 1], t[mem + 2] = ref, w_cmd, w_dot

    def command(ch: int, periods_ago: int) -> np.ndarray:
        return sent[ch] if periods_ago == 0 else eye[hist[ch] + periods_ago - 1]

    tx = np.zeros((nx, n))
    tx[:, :nx] = chans[0][0]
    for ch, (_, g0, g1, steps) in enumerate(chans):
        tx += np.outer(g0, command(ch, steps)) + np.outer(g1, command(ch, steps + 1))
    t[:nx] = tx
    return t


def dominant_mode(t: np.ndarray, dt_s: float) -> LoopMode:
    """The eigenvalue of ``t`` of the largest modulus, its frequency at period ``dt_s``."""
    ev = np.linalg.eigvals(t)
    z = ev[int(np.argmax(np.abs(ev)))]
    return LoopMode(float(abs(z)), float(abs(np.angle(z)) / (2.0 * math.pi * dt_s)))


def predictor_margin(problem: TuneProblem, upper_factor: float = 3.0) -> PredictorMargin:
    """The plant dead times (both channels, from 0 to ``upper_factor`` × the predicted one,
    in steps of :data:`SCAN_STEP` δT) about the identified ones at which the loop stays
    stable, and the modes at either edge."""
    dt = problem.control_period_s
    n_hat = predicted_steps(problem)
    jac = agent_jacobian(problem, n_hat)
    ident = problem.dead_times_s

    def mode(d: float) -> LoopMode:
        return dominant_mode(closed_loop_matrix(problem, _shifted(ident, d), jac), dt)

    at = dominant_mode(closed_loop_matrix(problem, ident, jac), dt)
    top = max(ident)
    grid = np.arange(0.0, max(upper_factor * n_hat * dt, top) + 1e-9, SCAN_STEP * dt)
    modes = {round(float(d), 9): mode(float(d)) for d in grid}
    keys = sorted(modes)
    start = min(keys, key=lambda d: abs(d - top))
    if not at.stable or not modes[start].stable:
        return PredictorMargin(n_hat * dt, ident, at, None, None, None, None)
    i = keys.index(start)
    lo = i
    while lo > 0 and modes[keys[lo - 1]].stable:
        lo -= 1
    hi = i
    while hi < len(keys) - 1 and modes[keys[hi + 1]].stable:
        hi += 1
    below = modes[keys[lo - 1]] if lo > 0 else None
    above = modes[keys[hi + 1]] if hi < len(keys) - 1 else None
    return PredictorMargin(n_hat * dt, ident, at, keys[lo], keys[hi], below, above)


def stable_over(problem: TuneProblem, margin_s: float) -> bool:
    """Whether the loop with the predictor is stable for every plant dead time (both
    channels shifted together) within the identified ± ``margin_s``, tried every
    :data:`SCAN_STEP` δT and at both ends."""
    dt = problem.control_period_s
    jac = agent_jacobian(problem, predicted_steps(problem))
    ident = problem.dead_times_s
    top = max(ident)
    lo, hi = max(0.0, top - margin_s), top + margin_s
    points = [*np.arange(lo, hi, SCAN_STEP * dt), hi]
    return all(
        dominant_mode(closed_loop_matrix(problem, _shifted(ident, float(d)), jac), dt).stable
        for d in points
    )


def _shifted(identified: tuple[float, float], longest_s: float) -> tuple[float, float]:
    """Both channels' dead times moved together so that the longer one is ``longest_s``."""
    shift = longest_s - max(identified)
    return max(0.0, identified[0] + shift), max(0.0, identified[1] + shift)


__all__ = [
    "SCAN_STEP",
    "LoopMode",
    "PredictorMargin",
    "agent_jacobian",
    "closed_loop_matrix",
    "dominant_mode",
    "predicted_steps",
    "predictor_margin",
    "stable_over",
    "zoh_delay",
]
