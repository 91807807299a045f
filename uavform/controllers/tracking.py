"""Chapter 6 error models and the tracking / stabilization baselines.

Frame: the thesis' (x, y, θ) are (north_m, east_m, heading_rad) here; (6.1) holds as
printed in that frame (see :mod:`uavform.controllers._mpc_model`).

Pure functions (each checked against finite differences of the exact kinematics in
``tests/core/test_tracking.py``):

* :func:`tracking_error` (6.3), :func:`tracking_error_rate` (6.4), :func:`error_inputs`
  (6.5), :func:`error_model_rhs` (6.6), :func:`linearized_error_model` (6.7);
* :func:`polar_coordinates` (6.8), :func:`polar_rate` (6.9).

Baselines, all with the common controller contract (``leader_input = VehicleState``: the
"leader" is the reference robot, its pose and [v_r, ω_r] = [speed_mps, turn_rate_rad_s];
``setpoint`` is a :class:`~uavform.types.LeaderFrameOffset`, (0, 0) to track the
reference itself, otherwise the virtual reference robot (7.1) is tracked):

* :class:`KanayamaController` (6.21), :class:`SamsonController` (6.22) — tracking;
* :class:`AicardiController` (6.23) — stabilization to the reference's pose (its
  velocity is ignored: the thesis uses it only for a reference at rest).

The thesis runs the baselines without input limits (its Figs. 6.4 and 6.7-6.12 show
peaks of tens of rad/s); the bounds here default to ±∞ and, when finite, the output is
clipped to them.  Baselines keep no memory.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import Enum
from typing import ClassVar

import numpy as np

from uavform.controllers.base import ControllerStep, OutputKind, SettingsController, VelocityInput
from uavform.errors import InvalidValueError
from uavform.kinematics import sinc
from uavform.types import LeaderFrameOffset, VehicleState, wrap_pi

Pose3 = tuple[float, float, float]  # (north_m, east_m, heading_rad) = thesis (x, y, θ)


# ---------------------------------------------------------------------------------------
# Error models (6.3)-(6.7)


def tracking_error(reference: Pose3, robot: Pose3) -> Pose3:
    """z_e = [x_e, y_e, θ_e] of (6.3): z_r − z_c in the robot's frame, θ_e wrapped to (−π, π]."""
    xr, yr, tr = reference
    x, y, t = robot
    c, s = math.cos(t), math.sin(t)
    dx, dy = xr - x, yr - y
    return c * dx + s * dy, -s * dx + c * dy, wrap_pi(tr - t)


def tracking_error_rate(
    ze: Pose3, v_mps: float, w_rad_s: float, vr_mps: float, wr_rad_s: float
) -> Pose3:
    """ż_e of (6.4): ẋ_e = ω y_e − v + v_r cos θ_e, ẏ_e = −ω x_e + v_r sin θ_e, θ̇_e = ω_r − ω."""
    xe, ye, te = ze
    return (
        w_rad_s * ye - v_mps + vr_mps * math.cos(te),
        -w_rad_s * xe + vr_mps * math.sin(te),
        wr_rad_s - w_rad_s,
    )


def error_inputs(
    ze: Pose3, v_mps: float, w_rad_s: float, vr_mps: float, wr_rad_s: float
) -> tuple[float, float]:
    """u_e = [u_1, u_2] = [−v + v_r cos θ_e, ω_r − ω] of (6.5)."""
    return -v_mps + vr_mps * math.cos(ze[2]), wr_rad_s - w_rad_s


def error_model_rhs(
    ze: Pose3, w_rad_s: float, vr_mps: float, ue: tuple[float, float]
) -> np.ndarray:
    """ż_e in the form (6.6): [[0, ω, 0], [−ω, 0, 0], [0, 0, 0]] z_e + [0, v_r sin θ_e, 0]
    + [[1, 0], [0, 0], [0, 1]] u_e."""
    z = np.asarray(ze, dtype=float)
    a = np.array([[0.0, w_rad_s, 0.0], [-w_rad_s, 0.0, 0.0], [0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    return a @ z + np.array([0.0, vr_mps * math.sin(ze[2]), 0.0]) + b @ np.asarray(ue, float)


def linearized_error_model(vr_mps: float, wr_rad_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of (6.7), the linearization of (6.6) at z_e = 0, u_e = 0 (uncontrollable
    when v_r = ω_r = 0)."""
    a = np.array([[0.0, wr_rad_s, 0.0], [-wr_rad_s, 0.0, vr_mps], [0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    return a, b


# ---------------------------------------------------------------------------------------
# Polar coordinates (6.8)-(6.9)


def polar_coordinates(robot: Pose3) -> Pose3:
    """z_q = [l, φ, α] of (6.8) for a goal at the origin with heading 0:
    l = √(x² + y²), φ = atan2(−y, −x), α = φ − θ (wrapped to (−π, π]).

    At l = 0 the angle φ is undefined; atan2(−0, −0) conventions give φ = ±π or 0.  Here
    φ = 0 at l = 0 (then α = −θ), a defined value, never NaN."""
    x, y, t = robot
    dist = math.hypot(x, y)
    phi = math.atan2(-y, -x) if dist > 0.0 else 0.0
    return dist, phi, wrap_pi(phi - t)


def polar_rate(zq: Pose3, v_mps: float, w_rad_s: float, min_range_m: float = 1e-9) -> Pose3:
    """ż_q of (6.9): l̇ = −v cos α, φ̇ = v sin α / l, α̇ = −ω + v sin α / l.

    (6.9) is undefined at l = 0; l below ``min_range_m`` is replaced by ``min_range_m``."""
    dist, _, al = zq
    lg = max(dist, min_range_m)
    q = v_mps * math.sin(al) / lg
    return -v_mps * math.cos(al), q, -w_rad_s + q


def relative_pose(reference: Pose3, robot: Pose3) -> Pose3:
    """The robot's pose in the reference's frame (the goal moved to the origin, heading 0)."""
    xr, yr, tr = reference
    c, s = math.cos(tr), math.sin(tr)
    dx, dy = robot[0] - xr, robot[1] - yr
    return c * dx + s * dy, -s * dx + c * dy, wrap_pi(robot[2] - tr)


def virtual_reference(
    leader: VehicleState, offset: LeaderFrameOffset
) -> tuple[Pose3, float, float]:
    """The virtual reference robot (7.1) at ``offset`` of ``leader``: its pose (heading
    θ_r = θ_leader) and its [v_r, ω_r], v_r being the velocity of that point projected on
    θ_r (v − ω·right for a rigid offset; exact for a zero offset)."""
    c, s = math.cos(leader.heading_rad), math.sin(leader.heading_rad)
    f, r = offset.forward_m, offset.right_m
    pose = (leader.north_m + c * f - s * r, leader.east_m + s * f + c * r, leader.heading_rad)
    return pose, leader.speed_mps - leader.turn_rate_rad_s * r, leader.turn_rate_rad_s


# ---------------------------------------------------------------------------------------
# Baselines


@dataclass(frozen=True, slots=True)
class InputBounds:
    """Symmetric bounds |v| ≤ max_speed_mps, |ω| ≤ max_turn_rate_rad_s (∞: unbounded)."""

    max_speed_mps: float = math.inf
    max_turn_rate_rad_s: float = math.inf

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_turn_rate_rad_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0.0 and not math.isnan(v)):
                raise InvalidValueError(name, v, "> 0 (math.inf: unbounded)")

    def clip(self, v: float, w: float) -> tuple[float, float]:
        vm, wm = self.max_speed_mps, self.max_turn_rate_rad_s
        return min(max(v, -vm), vm), min(max(w, -wm), wm)


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
        raise InvalidValueError(name, value, "a finite number > 0")


def _output(v: float, w: float, bounds: InputBounds, info: dict[str, float]) -> ControllerStep:
    vc, wc = bounds.clip(v, w)
    info["saturated"] = float(vc != v or wc != w)
    return ControllerStep(VelocityInput(float(vc), float(wc)), None, frozenset(), info)


@dataclass(frozen=True, slots=True)
class KanayamaSettings:
    """Gains of (6.21) (thesis §6.5.1: K_x = 1, K_y = 4, K_θ = 4) and output bounds."""

    k_x: float = 1.0
    k_y: float = 4.0
    k_theta: float = 4.0
    bounds: InputBounds = InputBounds()

    def __post_init__(self) -> None:
        for name in ("k_x", "k_y", "k_theta"):
            _positive(name, getattr(self, name))


class _ErrorTracker(SettingsController):
    """A tracking law on the robot-frame error (6.3) to the (virtual) reference (7.1)."""

    leader_input: ClassVar[type[VehicleState]] = VehicleState
    setpoint_input: ClassVar[type] = LeaderFrameOffset  # (l, η) converted by the agent
    output_kind: ClassVar[OutputKind] = OutputKind.VELOCITY

    def law(self, xe: float, ye: float, te: float, vr: float, wr: float) -> tuple[float, float]:
        raise NotImplementedError

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: VehicleState,
        setpoint: LeaderFrameOffset,
        memory: None = None,
    ) -> ControllerStep:
        ref, vr, wr = virtual_reference(leader, setpoint)
        xe, ye, te = tracking_error(ref, (own.north_m, own.east_m, own.heading_rad))
        v, w = self.law(xe, ye, te, vr, wr)
        return _output(v, w, self.settings.bounds, {"x_e_m": xe, "y_e_m": ye, "theta_e_rad": te})


class KanayamaController(_ErrorTracker):
    """Kanayama's tracking law (6.21):
    v = v_r cos θ_e + K_x x_e,  ω = ω_r + v_r (K_y y_e + K_θ sin θ_e)."""

    settings_type = KanayamaSettings
    settings: KanayamaSettings

    def law(self, xe: float, ye: float, te: float, vr: float, wr: float) -> tuple[float, float]:
        g = self.settings
        return (
            vr * math.cos(te) + g.k_x * xe,
            wr + vr * (g.k_y * ye + g.k_theta * math.sin(te)),
        )


@dataclass(frozen=True, slots=True)
class SamsonSettings:
    """Gains of (6.22) (thesis §6.5.1: K_1 = 1, K_2 = 4, K_3 = 4) and output bounds."""

    k_1: float = 1.0
    k_2: float = 4.0
    k_3: float = 4.0
    bounds: InputBounds = InputBounds()

    def __post_init__(self) -> None:
        for name in ("k_1", "k_2", "k_3"):
            _positive(name, getattr(self, name))


class SamsonController(_ErrorTracker):
    """Samson's tracking law (6.22):
    v = v_r cos θ_e + K_1 x_e,  ω = ω_r + K_2 v_r (sin θ_e / θ_e) y_e + K_3 θ_e
    (sin θ_e / θ_e → 1 at θ_e = 0)."""

    settings_type = SamsonSettings
    settings: SamsonSettings

    def law(self, xe: float, ye: float, te: float, vr: float, wr: float) -> tuple[float, float]:
        g = self.settings
        return vr * math.cos(te) + g.k_1 * xe, wr + g.k_2 * vr * sinc(te) * ye + g.k_3 * te


class AlphaAngle(Enum):
    """How α = φ − θ of (6.8) is formed.

    ``WRAPPED`` (the default): α wrapped to (−π, π] — the law then turns the short way.
    ``THESIS``: α = φ − θ with θ the robot's *continuous* (unwrapped) heading and
    φ = atan2(−y, −x) as computed, not wrapped — what reproduces Table 6.2's start
    [1, 0, π/2] (on the branch cut: φ(0) = atan2(−0.0, −1) = −π, α(0) = −3π/2, Fig. 6.8).
    """

    WRAPPED = "wrapped"
    THESIS = "thesis"


@dataclass(frozen=True, slots=True)
class AicardiSettings:
    """Gains of (6.23) (thesis §6.5.2: K_1 = 3, K_2 = 6, K_3 = 1), output bounds and the
    angle convention (:class:`AlphaAngle`)."""

    k_1: float = 3.0
    k_2: float = 6.0
    k_3: float = 1.0
    bounds: InputBounds = InputBounds()
    alpha: AlphaAngle = AlphaAngle.WRAPPED

    def __post_init__(self) -> None:
        for name in ("k_1", "k_2", "k_3"):
            _positive(name, getattr(self, name))
        if not isinstance(self.alpha, AlphaAngle):
            raise InvalidValueError("alpha", self.alpha, " or ".join(a.value for a in AlphaAngle))


class AicardiController(SettingsController):
    """Aicardi's stabilization law (6.23) in the polar coordinates (6.8) of the robot
    relative to the goal pose (the reference robot's pose, its velocity ignored):

        v = K_1 l cos α,  ω = K_2 α + K_1 (cos α sin α / α)(α + K_3 φ).

    With V = ½(λ l² + α² + K_3 φ²) this gives V̇ = −λ K_1 l² cos² α − K_2 α² under (6.9).
    At l = 0, φ := 0 (:func:`polar_coordinates`); sin α / α → 1 at α = 0."""

    leader_input: ClassVar[type[VehicleState]] = VehicleState
    setpoint_input: ClassVar[type] = LeaderFrameOffset  # (l, η) converted by the agent
    output_kind: ClassVar[OutputKind] = OutputKind.VELOCITY

    settings_type = AicardiSettings
    settings: AicardiSettings

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: VehicleState,
        setpoint: LeaderFrameOffset,
        memory: float | None = None,
    ) -> ControllerStep:
        """``memory``: with :attr:`AlphaAngle.THESIS`, the continuous relative heading of
        the previous step (None at the start)."""
        g = self.settings
        ref, _, _ = virtual_reference(leader, setpoint)
        rel = relative_pose(ref, (own.north_m, own.east_m, own.heading_rad))
        dist, phi, al = polar_coordinates(rel)
        new_memory = None
        if g.alpha is AlphaAngle.THESIS:
            theta = rel[2] if memory is None else memory + wrap_pi(rel[2] - memory)
            al = phi - theta
            new_memory = theta
        v = g.k_1 * dist * math.cos(al)
        w = g.k_2 * al + g.k_1 * math.cos(al) * sinc(al) * (al + g.k_3 * phi)
        out = _output(v, w, g.bounds, {"l_m": dist, "phi_rad": phi, "alpha_rad": al})
        return dataclasses.replace(out, memory=new_memory) if new_memory is not None else out
