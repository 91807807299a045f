"""Gains from the vehicle profile: delay margins and peak demands of C1-C3, linearised about
the slot, and a search for the fastest gains that keep them (issue 8 item 3).  Pure.

The loop (docs/tuning.md).  The relative kinematics (4.9) in (l, η, γ) with the own speed V
and turn rate ω as inputs, l̇ = V cos γ − V_j cos η, η̇ = (V_j sin η − V sin γ)/l − ω_j,
γ̇ = ω_j + η̇ − ω, are linearised about straight flight at the controller's equilibrium
(the slot for C1 and C2; C3's is offset by the leader terms Ω of (4.31) it cannot cancel).
The controller is the Jacobian of its own ``step`` there — C1's ë = −Kė − e (4.16), C2's
ṙ = −φ(r), r = ė + Ke (4.22)/(4.27), φ's linear part c + a/w, C3's −2Kė − K²e − β s(e)
(4.30) with its uncancelled V_k² term — so the linearisation is of the code that flies.
In series, per channel: the sample-and-hold (half a control period of delay), the hold
mapping (uavform/hold.py: the dynamic extension's integrator with its bleed, the leads
τ̂_v, τ̂_ω with the ω̇_d filter, the inner gains k_v, k_ω) and the profile's autopilot:
dead time d, gain k, lag 1/(τ s + 1) of (4.3) — or, for a TECS-like speed channel, its
(k s²/ω² + 1)/((τ s + 1)(s²/ω² + 2ζ s/ω + 1)) (small signals: the rates are constraints),
times the resonance and delay its measured frequency response adds (the profile's
``speed_response``, `uavform identify --sine-dwells`).

Delay margin of a channel: the loop is broken at that channel's autopilot dead time (the
other channel closed, its dead time a Padé approximant); with L(s) the loop transfer seen
by the delay at d = 0 the characteristic equation is 1 + L(s) e^{−ds} = 0, so the largest
dead time the loop tolerates is min over the gain crossovers ω_c of PM(ω_c)/ω_c (exact for
the linear loop; ``control.stability_margins`` gives the crossovers); the dead-time factor:
the largest factor on both channels' dead times at once (bisection on the closed loop's
eigenvalues).  Demands: the
linear response to the leader's turn-rate step (slewed as its ``shaping`` does) — the
steady ΔV = ω_j·d_lateral plus the range channel's transient, the turn-rate command and
the speed-rate demand — against the speed range, turn-rate limit and TECS rates.

Not modelled: saturation (the limits are constraints instead), the reference governor
(inactive near the slot), the dead-time predictor (``hold.dead_time_s``: the margin is the
plain loop's, what the loop must tolerate when the prediction is off or wrong; the loop with
it: :mod:`uavform.tuning_predictor`), C3's α-β
tracker (taken as converged: the leader's rates known).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from uavform.controllers import registry
from uavform.controllers._formation import Switching
from uavform.controllers.robust import LeaderTrack
from uavform.errors import InvalidValueError
from uavform.hold import HoldMappingSettings
from uavform.kinematics import formation_rates
from uavform.profile import VehicleProfile
from uavform.speed_channel import speed_channel
from uavform.state_space_blocks import (
    NO_DELAY_S,
    Block,
    assemble,
    block,
    delay,
    lag,
)
from uavform.tuning_results import (
    CHANNELS,
    GAIN_RANGE,
    Analysis,
    ChannelMargin,
    Demands,
    InfeasibleGainsError,
    TuneResult,
    infeasible,
)
from uavform.types import FormationSetpoint, Pose, VehicleLimits, VehicleState

#: the controllers with gains to tune
TUNABLE = ("C1", "C2", "C3")


@dataclass(frozen=True, slots=True)
class TuneProblem:
    """One follower's loop: its controller (a registry name and its settings), the slot, the
    leader's nominal speed and the manoeuvre it flies (a turn-rate step of
    ``leader_turn_rate_rad_s``, slewed at ``leader_turn_accel_rad_s2``; 0: a step), the hold
    mapping, the vehicle profile (the plant), the vehicle's limits, the control period and
    the margin to keep: delay margin >= ``margin_factor`` × the identified dead time."""

    controller: str
    settings: Any
    setpoint: FormationSetpoint
    leader_speed_mps: float
    leader_turn_rate_rad_s: float
    leader_turn_accel_rad_s2: float
    profile: VehicleProfile
    hold: HoldMappingSettings
    limits: VehicleLimits
    control_period_s: float
    margin_factor: float = 2.0
    #: > 0: the gains must also keep the loop with its dead-time predictor stable for a
    #: plant dead time within the identified ± this (uavform.tuning_predictor); 0 = off
    predictor_margin_s: float = 0.0

    def __post_init__(self) -> None:
        if self.controller not in TUNABLE:
            raise InvalidValueError("controller", self.controller, " | ".join(TUNABLE))
        _, settings_cls = registry.lookup(self.controller, "controller")
        if not isinstance(self.settings, settings_cls):
            raise InvalidValueError("settings", self.settings, f"a {settings_cls.__name__}")
        for name, cls in (
            ("setpoint", FormationSetpoint),
            ("profile", VehicleProfile),
            ("hold", HoldMappingSettings),
            ("limits", VehicleLimits),
        ):
            if not isinstance(getattr(self, name), cls):
                raise InvalidValueError(name, getattr(self, name), f"a {cls.__name__}")
        if getattr(self.settings, "switching", None) is Switching.SIGN:
            raise InvalidValueError(
                "settings.switching", "sign", "arctan | saturation (sgn has no linear part)"
            )
        for name in ("leader_speed_mps", "control_period_s", "margin_factor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidValueError(name, v, "a finite number > 0")
        for name in ("leader_turn_rate_rad_s", "leader_turn_accel_rad_s2", "predictor_margin_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InvalidValueError(name, v, "a finite number >= 0")

    @property
    def dead_times_s(self) -> tuple[float, float]:
        """The identified dead times (speed, turn rate)."""
        return self.profile.speed.dead_time_s, self.profile.turn_rate.dead_time_s


# ------------------------------------------------------------------------------------------
# the controller and the kinematics about the slot


def gains_of(problem: TuneProblem) -> dict[str, float]:
    """The gains the search varies: K = diag(k1, k2) of (4.15)/(4.22)/(4.30).  C2's φ and
    C3's β1, w are kept: they are the robustness choice of (4.27)/(4.33), not a speed."""
    return {"k1": problem.settings.k1, "k2": problem.settings.k2}


def with_gains(problem: TuneProblem, gains: dict[str, float]) -> TuneProblem:
    return dataclasses.replace(problem, settings=dataclasses.replace(problem.settings, **gains))


def _controller_output(
    problem: TuneProblem, ctrl: Any, x: Sequence[float], wj: float, wjdot: float
) -> np.ndarray:
    """u = [V̇_k, ω_k] of the controller with the follower at (l, η, γ, V) = ``x`` about a
    leader at the origin heading north at V_j, turning at ω_j (ω̇_j)."""
    l, eta, gam, v = x
    vj = problem.leader_speed_mps
    leader = VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, vj, wj, 0.0, 0.0, wjdot)
    own = VehicleState(0.0, l * math.cos(eta), l * math.sin(eta), 0.0, eta - gam, v, 0.0)
    if problem.controller == "C3":  # its tracker converged on the leader's true rates
        track = LeaderTrack(0.0, 0.0, 0.0, 0.0, vj, 0.0, wj, 3)
        res = ctrl.step(0.0, own, Pose(0.0, 0.0, 0.0, 0.0, 0.0), problem.setpoint, track)
    else:
        res = ctrl.step(0.0, own, leader, problem.setpoint)
    return np.array([res.output.speed_rate_mps2, res.output.turn_rate_rad_s])


def _jacobian(f: Any, x0: np.ndarray, h: np.ndarray) -> np.ndarray:
    cols = [
        (f(x0 + h[i] * e) - f(x0 - h[i] * e)) / (2 * h[i]) for i, e in enumerate(np.eye(len(x0)))
    ]
    return np.column_stack(cols)


def equilibrium(problem: TuneProblem) -> np.ndarray:
    """(l, η, γ, V) of straight flight where the controller asks for nothing: V = V_j,
    γ = η, and (l, η) by Newton from the slot (the slot itself for C1 and C2)."""
    ctrl = registry.build(problem.controller, problem.settings)
    vj = problem.leader_speed_mps
    z = np.array([problem.setpoint.range_m, problem.setpoint.bearing_rad])

    def u(z: np.ndarray) -> np.ndarray:
        return _controller_output(problem, ctrl, (z[0], z[1], z[1], vj), 0.0, 0.0)

    for _ in range(20):
        r = u(z)
        if np.max(np.abs(r)) < 1e-10:
            break
        jac = _jacobian(u, z, np.array([1e-4 * z[0], 1e-6]))
        z = z - np.linalg.solve(jac, r)
    else:
        raise InvalidValueError(
            "setpoint", problem.setpoint,
            f"a slot near which {problem.controller} has an equilibrium in straight flight",
        )  # fmt: skip
    return np.array([z[0], z[1], z[1], vj])


def loop_blocks(
    problem: TuneProblem,
    open_channels: Sequence[str] = (),
    dead_times_s: tuple[float, float] | None = None,
) -> list[Block]:
    """The blocks of the linearised loop (module docstring); ``open_channels``: their dead
    times left out (each one's input ``Vc``/``wc`` and output ``Vc_d``/``wc_d`` free), the
    others' Padé approximants of ``dead_times_s`` (default the profile's)."""
    delays = dict(zip(CHANNELS, dead_times_s or problem.dead_times_s, strict=True))
    blocks = list(_core_blocks(problem))
    for ch, (u, y) in zip(CHANNELS, (("Vc", "Vc_d"), ("wc", "wc_d")), strict=True):
        if ch not in open_channels:
            blocks.append(delay(delays[ch], u, y))
    return blocks


@functools.lru_cache(maxsize=8)
def _core_blocks(problem: TuneProblem) -> tuple[Block, ...]:
    """The loop without the autopilot dead times (:func:`loop_blocks`)."""
    ctrl = registry.build(problem.controller, problem.settings)
    x0 = equilibrium(problem)
    vj = problem.leader_speed_mps
    prof, hold, dt = problem.profile, problem.hold, problem.control_period_s

    def kin(z: np.ndarray) -> np.ndarray:  # z = (l, η, γ, V, ω, ω_j)
        ldot, etadot = formation_rates(z[0], z[1], z[2], z[3], vj, z[5])
        return np.array([ldot, etadot, z[5] + etadot - z[4]])

    zk = np.array([*x0, 0.0, 0.0])
    jk = _jacobian(kin, zk, np.array([1e-4 * x0[0], 1e-6, 1e-6, 1e-4, 1e-6, 1e-6]))

    def law(z: np.ndarray) -> np.ndarray:  # z = (l, η, γ, V, ω_j, ω̇_j)
        return _controller_output(problem, ctrl, z[:4], z[4], z[5])

    zc = np.array([*x0, 0.0, 0.0])
    jc = _jacobian(law, zc, np.array([1e-4 * x0[0], 1e-6, 1e-6, 1e-4, 1e-6, 1e-6]))
    tb = hold.speed_ref_bleed_s
    bleed = 1.0 / tb if tb > 0.0 else 0.0
    kv, kw = hold.speed_gain, hold.turn_rate_gain
    tf_ = max(hold.turn_filter_s, 0.5 * dt)  # the ω̇_d filter (a raw difference: δT/2)
    tw_hat = hold.tau_turn_s
    return (
        block(
            jk[:, :3], jk[:, 3:], np.eye(3), np.zeros((3, 3)), ["V", "w", "wj"], ["l", "eta", "gam"]
        ),
        block([], [], [], jc, ["l", "eta", "gam", "V", "wj", "wjdot"], ["a_cmd", "w_cmd"]),
        delay(0.5 * dt, "a_cmd", "a_h"),  # sample and hold
        delay(0.5 * dt, "w_cmd", "w_h"),
        # V̇_ref = a + (V − V_ref)/T_b;  V_c = (1 + k_v) V_ref + τ̂_v a − k_v V
        block(
            [-bleed], [[1.0, bleed]], [1.0 + kv], [[hold.tau_speed_s, -kv]], ["a_h", "V"], ["Vc"]
        ),
        # ω̇_d = s/(T_f s + 1) ω_d;  ω_c = ω_d + τ̂_ω ω̇_d + k_ω (ω_d − ω)
        block(
            [-1 / tf_],
            [[1 / tf_, 0.0]],
            [-tw_hat / tf_],
            [[1 + tw_hat / tf_ + kw, -kw]],
            ["w_h", "w"],
            ["wc"],
        ),
        speed_channel(prof.speed, prof.speed_response),
        lag(prof.turn_rate.tau_s, prof.turn_rate.gain, "wc_d", "w"),
    )


def closed_loop(problem: TuneProblem, outputs: Sequence[str] = ("Vc", "wc", "a_cmd")) -> Any:
    """The linearised closed loop with the identified dead times (Padé), from the leader's
    (ω_j, ω̇_j) to ``outputs``."""
    return assemble(loop_blocks(problem), ("wj", "wjdot"), outputs)


def open_loop(problem: TuneProblem, channel: str) -> Any:
    """L(s): the loop seen by ``channel``'s dead time at d = 0 (its output ``Vc_d``/``wc_d``
    in, its input ``Vc``/``wc`` out, negated: the loop closes as 1 + L e^{−ds} = 0)."""
    u, y = {"speed": ("Vc", "Vc_d"), "turn_rate": ("wc", "wc_d")}[channel]
    g = assemble(loop_blocks(problem, (channel,)), (y, "wj", "wjdot"), (u,))
    return -control.ss(g.A, g.B[:, :1], g.C, g.D[:, :1])


def _stable(sys: Any) -> bool:
    poles = np.linalg.eigvals(sys.A) if sys.A.size else np.array([])
    return bool(np.all(poles.real < -1e-9))


def channel_margin(problem: TuneProblem, channel: str) -> ChannelMargin:
    """The delay margin of ``channel`` (module docstring) and the phase margin with the
    identified dead time."""
    d = dict(zip(CHANNELS, problem.dead_times_s, strict=True))[channel]
    required = problem.margin_factor * d
    loop = open_loop(problem, channel)
    # python-control finds the crossovers from the loop's polynomials: of a high order
    # (a measured resonance, Padé delays) they overflow far from the crossovers — the
    # non-finite ones are dropped below, and stability is checked on the state space
    with np.errstate(over="ignore", invalid="ignore"):
        _, pm, _, _, wgc, _ = control.stability_margins(loop, returnall=True)
    pm, wgc = np.atleast_1d(pm).astype(float), np.atleast_1d(wgc).astype(float)
    keep = np.isfinite(pm) & np.isfinite(wgc) & (wgc > 0)
    pm, wgc = pm[keep], wgc[keep]
    if not len(wgc):  # |L| never 1: no dead time destabilises it (or none can help)
        dm = math.inf if _stable(control.feedback(loop, 1)) else 0.0
        return ChannelMargin(channel, d, required, dm, math.inf, math.nan)
    margins = np.mod(np.radians(pm), 2 * math.pi) / wgc
    pm_d = np.degrees(np.mod(np.radians(pm) - wgc * d + math.pi, 2 * math.pi) - math.pi)
    i = int(np.argmin(margins))
    if not _stable(control.feedback(loop, 1)):  # unstable at d = 0: no margin to speak of
        return ChannelMargin(channel, d, required, 0.0, math.nan, float(wgc[i]))
    return ChannelMargin(
        channel, d, required, float(margins[i]), float(np.min(pm_d)), float(wgc[i])
    )


def dead_time_factor_margin(problem: TuneProblem, upper: float = 8.0) -> float:
    """The largest f at which the loop with f × the identified dead times in both channels
    at once stays stable (a root search: bisection on the closed loop's eigenvalues, the
    dead times Padé approximants); inf: stable at ``upper`` ×, or no dead time at all."""
    d = problem.dead_times_s

    def stable(f: float) -> bool:
        blocks = loop_blocks(problem, (), (f * d[0], f * d[1]))
        return _stable(assemble(blocks, ("wj", "wjdot"), ("Vc",)))

    if max(d) < NO_DELAY_S:
        return math.inf if stable(1.0) else 0.0
    if not stable(0.0):
        return 0.0
    if stable(upper):
        return math.inf
    lo, hi = 0.0, upper
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def demands(problem: TuneProblem) -> Demands:
    """Peak commands of the closed loop in the leader's turn (module docstring)."""
    prof, lim = problem.profile, problem.limits
    w_step = problem.leader_turn_rate_rad_s
    accel = problem.leader_turn_accel_rad_s2
    if accel <= 0.0:  # a step: within one control period
        accel = w_step / problem.control_period_s if w_step > 0.0 else 1.0
    ramp_s = w_step / accel
    t = np.arange(0.0, ramp_s + 60.0, 0.05)
    wjdot = np.where(t < ramp_s, accel, 0.0)
    wj = np.minimum(t * accel, w_step)
    resp = control.forced_response(closed_loop(problem), t, np.vstack([wj, wjdot]))
    dv, w, a = (np.max(np.abs(y)) for y in resp.outputs)
    v0 = problem.leader_speed_mps
    vmin = max(lim.min_speed_mps, prof.min_speed_mps or -math.inf)
    vmax = min(lim.max_speed_mps, prof.max_speed_mps or math.inf)
    wmax = min(lim.max_turn_rate_rad_s, prof.max_turn_rate_rad_s(v0 + dv))
    rates = [r for r in (prof.speed.rate_up_mps2, prof.speed.rate_down_mps2) if r is not None]
    lateral = problem.setpoint.range_m * abs(math.sin(problem.setpoint.bearing_rad))
    return Demands(
        steady_speed_change_mps=w_step * lateral,
        speed_change_mps=float(dv),
        speed_room_mps=min(vmax - v0, v0 - vmin),
        turn_rate_rad_s=float(w),
        turn_rate_limit_rad_s=wmax,
        speed_rate_mps2=float(a),
        speed_rate_limit_mps2=min(rates) if rates else None,
    )


def design_decay_rate(problem: TuneProblem) -> float:
    """The slowest pole of the error dynamics with ideal channels, per channel
    s² + k s + 1 (C1, 4.16), (s + k)(s + c + a/w) (C2, 4.27), s² + 2k s + k² + β/w (C3, 4.31)."""
    st = problem.settings
    rates = []
    for k, beta in ((st.k1, getattr(st, "beta1", 0.0)), (st.k2, getattr(st, "beta2", 0.0))):
        if problem.controller == "C1":
            poly = [1.0, k, 1.0]
        elif problem.controller == "C2":
            p = st.linear_gain + st.switching_gain / st.switching_width
            poly = np.polymul([1.0, k], [1.0, p])
        else:
            poly = [1.0, 2 * k, k * k + beta / st.switching_width]
        rates.append(float(np.min(-np.roots(poly).real)))
    return min(rates)


def analyse(problem: TuneProblem) -> Analysis:
    """The margins and demands of the problem's gains."""
    x0 = equilibrium(problem)
    sp = problem.setpoint
    eq = (float(sp.range_m - x0[0]), float(sp.bearing_rad - x0[1]))
    stable = _stable(closed_loop(problem))
    inf = math.inf
    return Analysis(
        controller=problem.controller,
        gains=gains_of(problem),
        stable=stable,
        margins=(channel_margin(problem, "speed"), channel_margin(problem, "turn_rate")),
        dead_time_factor=dead_time_factor_margin(problem),
        margin_factor=problem.margin_factor,
        demands=demands(problem) if stable else Demands(inf, inf, 0.0, inf, 0.0, inf, None),
        decay_rate_per_s=design_decay_rate(problem),
        equilibrium_error=eq,
    )


def _rank(a: Analysis) -> tuple[float, float]:
    """Fastest first; among equally fast, the largest margin ratio."""
    return (round(a.decay_rate_per_s, 9), a.margin_ratio)


def tune(problem: TuneProblem, points: int = 11) -> TuneResult:
    """The fastest gains on a ``points`` × ``points`` geometric grid of K over GAIN_RANGE
    (then refined about the best) that meet every constraint of :meth:`Analysis.violations`;
    :class:`InfeasibleGainsError` naming the constraint if none does."""
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise InvalidValueError("points", points, "an integer >= 2")
    hand = _with_predictor(problem, analyse(problem))
    grid = np.geomspace(*GAIN_RANGE, points)
    seen: dict[tuple[float, float], Analysis] = {}

    def evaluate(k1: float, k2: float) -> Analysis:
        key = (round(float(k1), 6), round(float(k2), 6))
        if key not in seen:
            p = with_gains(problem, {"k1": key[0], "k2": key[1]})
            seen[key] = _with_predictor(p, analyse(p))
        return seen[key]

    for k1 in grid:
        for k2 in grid:
            evaluate(k1, k2)
    ok = [a for a in [*seen.values(), hand] if a.feasible]
    if ok:  # refine about the best: a 5 × 5 grid across its neighbours
        best = max(ok, key=_rank)
        step = (GAIN_RANGE[1] / GAIN_RANGE[0]) ** (1.0 / (points - 1))
        k1, k2 = best.gains["k1"], best.gains["k2"]
        for f1 in np.geomspace(1 / step, step, 5):
            for f2 in np.geomspace(1 / step, step, 5):
                evaluate(k1 * f1, k2 * f2)
        ok = [a for a in [*seen.values(), hand] if a.feasible]
    if not ok:
        raise infeasible([*seen.values(), hand], problem.margin_factor, problem.predictor_margin_s)
    return TuneResult(hand, max(ok, key=_rank), len(seen) + 1)


def _with_predictor(problem: TuneProblem, a: Analysis) -> Analysis:
    """``a`` with ``predictor.margin_s`` among its violations when the problem asks for a
    predictor margin and the loop with the predictor does not keep it (checked only where
    everything else is met: it is the costliest check)."""
    if problem.predictor_margin_s <= 0.0 or not a.feasible:
        return a
    from uavform import tuning_predictor  # it builds on this module

    if tuning_predictor.stable_over(problem, problem.predictor_margin_s):
        return a
    return dataclasses.replace(a, extra=("predictor.margin_s",))


__all__ = [
    "CHANNELS",
    "GAIN_RANGE",
    "TUNABLE",
    "Analysis",
    "ChannelMargin",
    "Demands",
    "InfeasibleGainsError",
    "TuneProblem",
    "TuneResult",
    "analyse",
    "channel_margin",
    "closed_loop",
    "dead_time_factor_margin",
    "demands",
    "equilibrium",
    "loop_blocks",
    "open_loop",
    "tune",
    "with_gains",
]
