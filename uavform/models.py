"""Vehicle models as pure functions: the holding-mode autopilot model (4.2)-(4.3) and the
unicycle (2.1).

State vector ``x = (north_m, east_m, heading_rad, speed_mps, turn_rate_rad_s, alt_m,
climb_rate_mps)``, input ``u = (V_c, ω_c, h_c)``:

    ẋ = V cos ψ,  ẏ = V sin ψ,  ψ̇ = ω                                  (4.2)
    V̇ = (V_c - V)/τ_v,  ω̇ = (ω_c - ω)/τ_ω,  ḧ = -ḣ/τ_ha - (h - h_c)/τ_hb   (4.3)

(the extraction lost the dots of (4.3); the altitude channel is read as the second-order
response its text describes, with unit DC gain).  A time constant of 0 means the channel
follows its command instantly (the controllers' design model); for the altitude channel
τ_ha = τ_hb = 0 means h = h_c.  The unicycle is the same model with instantaneous
channels, signed speed and no altitude dynamics.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg

from uavform.errors import InvalidValueError
from uavform.types import TWO_PI, require_finite, wrap_pi

# Gauss-Legendre 3-point nodes and weights on [0, 1]
_GL_NODES = (0.5 - math.sqrt(15.0) / 10.0, 0.5, 0.5 + math.sqrt(15.0) / 10.0)
_GL_WEIGHTS = (5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0)

N, E, PSI, V, W, H, HDOT = range(7)


@dataclass(frozen=True, slots=True)
class HoldingParams:
    """Autopilot time constants τ_v, τ_ω, τ_ha, τ_hb of (4.3), seconds (0 = instant).

    Two non-idealities of real autopilots (ARCHITECTURE.md, measured on ArduPlane) can be
    added to the model for robustness studies: a transport ``dead_time_s`` on the speed and
    turn-rate commands and an airframe ``turn_rate_gain`` (steady ω = gain·ω_c; ArduPlane
    flies ≈ 0.75).  The thesis model has 0 and 1.
    """

    tau_speed_s: float = 1.0
    tau_turn_s: float = 0.5
    tau_alt_a_s: float = 1.0
    tau_alt_b_s: float = 4.0
    dead_time_s: float = 0.0
    turn_rate_gain: float = 1.0

    def __post_init__(self) -> None:
        require_finite(self)
        for name in ("tau_speed_s", "tau_turn_s", "tau_alt_a_s", "tau_alt_b_s", "dead_time_s"):
            if getattr(self, name) < 0.0:
                raise InvalidValueError(name, getattr(self, name), ">= 0 (0 = instant)")
        if not 0.0 < self.turn_rate_gain <= 2.0:
            raise InvalidValueError("turn_rate_gain", self.turn_rate_gain, "within (0, 2]")
        if (self.tau_alt_a_s == 0.0) != (self.tau_alt_b_s == 0.0):
            raise InvalidValueError(
                "tau_alt_a_s", self.tau_alt_a_s, "both altitude time constants > 0, or both 0"
            )


def holding_rhs(t: float, x: np.ndarray, u: np.ndarray, params: HoldingParams) -> np.ndarray:
    """ẋ = f(t, x, u, params) of (4.2)-(4.3) for channels with τ > 0.

    A channel with τ = 0 is algebraic (its state equals its command); its derivative is
    reported as 0 here — use :class:`HoldingStep` to advance such a model.
    """
    _ = t
    dx = np.zeros(7)
    dx[N] = x[V] * math.cos(x[PSI])
    dx[E] = x[V] * math.sin(x[PSI])
    dx[PSI] = x[W]
    if params.tau_speed_s > 0.0:
        dx[V] = (u[0] - x[V]) / params.tau_speed_s
    if params.tau_turn_s > 0.0:
        dx[W] = (u[1] - x[W]) / params.tau_turn_s
    dx[H] = x[HDOT]
    if params.tau_alt_b_s > 0.0:
        dx[HDOT] = -x[HDOT] / params.tau_alt_a_s - (x[H] - u[2]) / params.tau_alt_b_s
    return dx


def altitude_transition(
    params: HoldingParams, dt_s: float
) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """The first two rows of exp(A δT) for the altitude channel of (4.3) augmented with a
    command ramp, z = [h, ḣ, h_c, ḣ_c], ż = A z: [h, ḣ](t+δT) = rows · z(t), exact (None:
    no altitude lag, the altitude follows its command)."""
    if not params.tau_alt_b_s > 0.0:
        return None
    ta, tb = params.tau_alt_a_s, params.tau_alt_b_s
    A = np.array([[0, 1, 0, 0], [-1 / tb, -1 / ta, 1 / tb, 0], [0, 0, 0, 1], [0, 0, 0, 0]], float)
    rows = scipy.linalg.expm(A * dt_s)[:2].tolist()
    return tuple(rows[0]), tuple(rows[1])


class StepCoefficients(NamedTuple):
    """:class:`HoldingStep`'s constants: the quadrature nodes (w·h, s, a(s), b(s)), the lags
    (a, b, c) at s = δT, and the altitude transition's two rows (None: no altitude lag)."""

    nodes: tuple[tuple[float, float, float, float], ...]
    end: tuple[float, float, float]
    altitude: tuple[tuple[float, ...], tuple[float, ...]] | None


class HoldingStep:
    """Exact-in-the-linear-channels discrete step of (4.2)-(4.3) over ``dt_s``.

    With the commands held over the step, V(s), ω(s), ψ(s), h(s) have closed forms (the
    altitude command may ramp linearly: the autopilot's climb-rate governor); the position
    integral ∫ V [cos ψ, sin ψ] ds is evaluated by 3-point Gauss-Legendre on each of
    ``substeps`` sub-intervals (error O(h⁶)).  Pure: ``step`` returns a new tuple.
    """

    __slots__ = ("_alt", "_end", "_nodes", "dt_s", "params")

    def __init__(self, params: HoldingParams, dt_s: float, substeps: int = 1) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise InvalidValueError("dt_s", dt_s, "a finite number > 0")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise InvalidValueError("substeps", substeps, "an integer >= 1")
        self.params = params
        self.dt_s = dt_s
        tv, tw = params.tau_speed_s, params.tau_turn_s
        hs = dt_s / substeps

        def lags(s: float) -> tuple[float, float, float]:
            # V(s) = Vc + (V0 - Vc)·a;  ψ(s) = ψ0 + ωc·s + (ω0 - ωc)·b;  ω(s) = ωc + (ω0 - ωc)·c
            a = math.exp(-s / tv) if tv > 0.0 else 0.0
            b = tw * (1.0 - math.exp(-s / tw)) if tw > 0.0 else 0.0
            c = math.exp(-s / tw) if tw > 0.0 else 0.0
            return a, b, c

        # the quadrature nodes are the same every step: precompute (weight·h, s, a(s), b(s))
        nodes = []
        for k in range(substeps):
            for node, wgt in zip(_GL_NODES, _GL_WEIGHTS, strict=True):
                s = (k + node) * hs
                a, b, _ = lags(s)
                nodes.append((wgt * hs, s, a, b))
        self._nodes = tuple(nodes)
        self._end = lags(dt_s)
        self._alt = altitude_transition(params, dt_s)

    def coefficients(self) -> StepCoefficients:
        """The precomputed constants of :meth:`step` (the batch kernel steps with them)."""
        return StepCoefficients(self._nodes, self._end, self._alt)

    def step(
        self,
        x: tuple[float, ...],
        speed_cmd: float,
        turn_cmd: float,
        alt_cmd: float,
        alt_cmd_rate: float = 0.0,
    ) -> tuple[float, ...]:
        """Advance ``x`` by ``dt_s`` with V_c, ω_c held and h_c(s) = alt_cmd + alt_cmd_rate·s."""
        n, e, psi, v0, w0, h, hd = x
        cos, sin = math.cos, math.sin
        dv = v0 - speed_cmd
        dw = w0 - turn_cmd
        for wh, s, a, b in self._nodes:
            vs = wh * (speed_cmd + dv * a)
            ps = psi + turn_cmd * s + dw * b
            n += vs * cos(ps)
            e += vs * sin(ps)
        a, b, c = self._end
        v1 = speed_cmd + dv * a
        w1 = turn_cmd + dw * c
        psi1 = psi + turn_cmd * self.dt_s + dw * b
        if self._alt is not None:
            (a00, a01, a02, a03), (a10, a11, a12, a13) = self._alt
            h1 = a00 * h + a01 * hd + a02 * alt_cmd + a03 * alt_cmd_rate
            hd1 = a10 * h + a11 * hd + a12 * alt_cmd + a13 * alt_cmd_rate
        else:
            h1 = alt_cmd + alt_cmd_rate * self.dt_s
            hd1 = alt_cmd_rate
        psi1 = wrap_pi(psi1)
        return (n, e, psi1, v1, w1, h1, hd1)

    def step_planar(
        self,
        north_m: float,
        east_m: float,
        heading_rad: float,
        speed_mps: float,
        turn_rate_rad_s: float,
        commands: Iterable[Any],
    ) -> tuple[float, float, float, float, float]:
        """(north, east, ψ, V, ω) after :meth:`step` once per command of ``commands`` (each
        with ``speed_mps`` and ``turn_rate_rad_s``, held ``dt_s``): the planar channels of
        (4.2)-(4.3) only, :meth:`step`'s arithmetic in its order (bit-identical), without a
        state tuple per step — the dead-time predictor's loop (uavform.prediction)."""
        n, e, psi, v, w = north_m, east_m, heading_rad, speed_mps, turn_rate_rad_s
        cos, sin, wrap = math.cos, math.sin, wrap_pi
        a1, b1, c1 = self._end
        dt = self.dt_s
        nodes = self._nodes
        if len(nodes) == 3:  # one sub-interval (the predictor's): the nodes unrolled
            terms = self.planar_terms
            return self.step_planar_terms(
                n, e, psi, v, w, [terms(c.speed_mps, c.turn_rate_rad_s) for c in commands]
            )
        for cmd in commands:
            vc, wc = cmd.speed_mps, cmd.turn_rate_rad_s
            dv = v - vc
            dw = w - wc
            for wh, s, a, b in nodes:
                vs = wh * (vc + dv * a)
                ps = psi + wc * s + dw * b
                n += vs * cos(ps)
                e += vs * sin(ps)
            v = vc + dv * a1
            w = wc + dw * c1
            psi = wrap(psi + wc * dt + dw * b1)
        return n, e, psi, v, w

    def planar_terms(self, speed_mps: float, turn_rate_rad_s: float) -> tuple[float, ...]:
        """(V_c, ω_c, ω_c·δT, ω_c·s at each of the 3 nodes): the products of a step of
        :meth:`step_planar_terms` that depend on its command alone — computed once for a
        command that is stepped many times (the predictor steps each in-flight command once
        an update, d̂/δT updates in a row).  One sub-interval (3 nodes) only."""
        (_, s0, _, _), (_, s1, _, _), (_, s2, _, _) = self._nodes
        wc = turn_rate_rad_s
        return speed_mps, wc, wc * self.dt_s, wc * s0, wc * s1, wc * s2

    def step_planar_terms(
        self,
        north_m: float,
        east_m: float,
        heading_rad: float,
        speed_mps: float,
        turn_rate_rad_s: float,
        terms: Iterable[tuple[float, ...]],
    ) -> tuple[float, float, float, float, float]:
        """:meth:`step_planar` (one sub-interval) of commands given as their
        :meth:`planar_terms`: :meth:`step`'s arithmetic in its order, each product that
        depends on the command alone taken from its terms (the same product)."""
        n, e, psi, v, w = north_m, east_m, heading_rad, speed_mps, turn_rate_rad_s
        cos, sin = math.cos, math.sin
        a1, b1, c1 = self._end
        (h0, _, a0, b0), (h1, _, a_1, b_1), (h2, _, a2, b2) = self._nodes
        fmod, pi, two_pi = math.fmod, math.pi, TWO_PI
        for vc, wc, w_dt, w_s0, w_s1, w_s2 in terms:
            dv = v - vc
            dw = w - wc
            vs = h0 * (vc + dv * a0)
            ps = psi + w_s0 + dw * b0
            n += vs * cos(ps)
            e += vs * sin(ps)
            vs = h1 * (vc + dv * a_1)
            ps = psi + w_s1 + dw * b_1
            n += vs * cos(ps)
            e += vs * sin(ps)
            vs = h2 * (vc + dv * a2)
            ps = psi + w_s2 + dw * b2
            n += vs * cos(ps)
            e += vs * sin(ps)
            v = vc + dv * a1
            w = wc + dw * c1
            # wrap_pi, inlined (this loop runs d̂/δT times an update)
            psi = fmod(psi + w_dt + dw * b1 + pi, two_pi)
            if psi <= 0.0:
                psi += two_pi
            psi -= pi
        return n, e, psi, v, w
