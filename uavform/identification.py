"""System identification of a holding-mode autopilot (4.3) from step responses (the
step-test plan that produces them: :mod:`uavform.step_plan`).  Pure computation: no files,
clocks or threads.

Per channel, (4.3) with the non-idealities of real autopilots (dead time d, gain k, rate
limits):

    V̇ = clip((k_v·V_c(t-d) - V)/τ_v, -a_down, a_up)
    ω̇ = (k_ω·ω_c(t-d) - ω)/τ_ω
    ḧ = -ḣ/τ_ha - (h - h_ref)/τ_hb,  h_ref slewing toward h_c(t-d) at ≤ climb/sink m/s

(the altitude reference governor of sim/vehicle.py).  The fits are least squares
(scipy.optimize.least_squares) of the model response, simulated exactly on each record's
own time grid (:mod:`uavform.step_response`: piecewise closed form; command as zero-order
hold; dead time a continuous shift of the command's switch times, so sub-sample).  Each
record must start settled at its first command (≥ 3 pre-step samples: the model starts in
steady state); a constant offset per record (trim bias: ground speed vs airspeed, a
barometric offset) is fitted by variable projection and not reported, so ``gain`` is the
incremental gain Δy/Δu.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from functools import partial

import numpy as np
from scipy.optimize import least_squares

from uavform.errors import InvalidValueError
from uavform.step_response import simulate_altitude, simulate_first_order
from uavform.types import require_finite

GRAVITY_MPS2 = 9.80665
MIN_SAMPLES = 10
MIN_PRE_STEP_SAMPLES = 3
MAX_DEAD_TIME_S = 5.0
# a rate limit is claimed only when the fit without it is clearly worse: its sum of squared
# residuals exceeds CLAIM_RATIO × that of the fit with it, plus (CLAIM_FLOOR × step)² per sample
CLAIM_RATIO = 1.25
CLAIM_FLOOR = 1e-3
_LOG_TAU = (math.log(1e-3), math.log(1e3))
_MAX_INV = 1e3  # bound on 1/rate; 0 = no limit
_MAX_NFEV = 150  # per start (converged fits take < 50)


class Channel(Enum):
    """The autopilot channel a step record exercises."""

    SPEED = "speed"
    TURN_RATE = "turn_rate"
    ALTITUDE = "altitude"


def _array(name: str, values: object, n: int | None = None, like: str = "t_s") -> np.ndarray:
    try:
        a = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise InvalidValueError(name, values, "a sequence of numbers") from None
    if a.ndim != 1:
        raise InvalidValueError(name, f"shape {a.shape}", "a one-dimensional sequence")
    if n is not None and a.size != n:
        raise InvalidValueError(name, f"{a.size} samples", f"as many samples as {like} ({n})")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise InvalidValueError(name, f"{a[bad[0]]} at index {bad[0]}", "finite numbers")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True, eq=False)
class StepRecord:
    """Samples of one step test: times, the command sent and the response of one channel
    (read-only float arrays).  ``speed_mps`` (a number or one per sample) is required for
    turn-rate records: the bank limit depends on it.  Start it settled, before the step."""

    channel: Channel
    t_s: np.ndarray
    command: np.ndarray
    response: np.ndarray
    speed_mps: np.ndarray | None = None
    label: str = ""

    def __post_init__(self) -> None:
        try:
            channel = Channel(self.channel)
        except ValueError:
            allowed = ", ".join(c.value for c in Channel)
            raise InvalidValueError("channel", self.channel, f"one of {allowed}") from None
        t = _array("t_s", self.t_s)
        if t.size < MIN_SAMPLES:
            raise InvalidValueError("t_s", f"{t.size} samples", f">= {MIN_SAMPLES} samples")
        back = np.flatnonzero(np.diff(t) <= 0.0)
        if back.size:
            i = back[0] + 1
            raise InvalidValueError("t_s", f"{t[i]} after {t[i - 1]} at index {i}", "increasing")
        speed = self.speed_mps
        if speed is None and channel is Channel.TURN_RATE:
            raise InvalidValueError(
                "speed_mps", None, "the vehicle speed during a turn_rate record (one or per sample)"
            )
        if speed is not None:
            if np.ndim(speed) == 0 and isinstance(speed, int | float | np.floating):
                speed = np.full(t.size, float(speed))
            speed = _array("speed_mps", speed, t.size)
        object.__setattr__(self, "channel", channel)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "command", _array("command", self.command, t.size))
        object.__setattr__(self, "response", _array("response", self.response, t.size))
        object.__setattr__(self, "speed_mps", speed)


def _validate(obj: object, positive=(), optional=(), nonneg=()) -> None:
    """require_finite, then > 0, None or > 0, >= 0 for the named fields; samples >= 1."""
    require_finite(obj)
    for name in (*positive, *optional, *nonneg):
        v = getattr(obj, name)
        if name in nonneg and not v >= 0.0:
            raise InvalidValueError(name, v, ">= 0")
        if name not in nonneg and not (v is None and name in optional) and not v > 0.0:
            raise InvalidValueError(
                name, v, "> 0, or None (no limit identified)" if name in optional else "> 0"
            )
    n = getattr(obj, "samples", 1)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InvalidValueError("samples", n, "an integer >= 1")


@dataclass(frozen=True, slots=True)
class FirstOrderFit:
    """ẏ = clip((k·u(t-d) - y)/τ, -rate_down, rate_up): a speed or turn-rate channel of (4.3).
    Rates and errors in the response's unit (rates per second: m/s² for speed); a rate of
    None: no limit identified."""

    tau_s: float
    dead_time_s: float
    gain: float
    rate_up: float | None
    rate_down: float | None
    rms_error: float
    max_error: float
    samples: int

    def __post_init__(self) -> None:
        _validate(
            self, ("tau_s",), ("rate_up", "rate_down"), ("dead_time_s", "rms_error", "max_error")
        )


@dataclass(frozen=True, slots=True)
class AltitudeFit:
    """ḧ = -ḣ/τ_ha - (h - h_ref)/τ_hb of (4.3), h_ref slewing to h_c(t-d) at ≤ climb/sink."""

    tau_a_s: float
    tau_b_s: float
    dead_time_s: float
    max_climb_rate_mps: float | None
    max_sink_rate_mps: float | None
    rms_error_m: float
    max_error_m: float
    samples: int

    def __post_init__(self) -> None:
        rates = ("max_climb_rate_mps", "max_sink_rate_mps")
        _validate(
            self, ("tau_a_s", "tau_b_s"), rates, ("dead_time_s", "rms_error_m", "max_error_m")
        )


@dataclass(frozen=True, slots=True)
class BankLimit:
    """The bank-limited turn rate ω_max(V) = g·tan(φ_max)/V of a coordinated turn."""

    bank_limit_rad: float
    rms_error_rad_s: float
    samples: int

    def __post_init__(self) -> None:
        _validate(self, nonneg=("rms_error_rad_s",))
        if not 0.0 < self.bank_limit_rad < math.pi / 2:
            raise InvalidValueError("bank_limit_rad", self.bank_limit_rad, "within (0, π/2)")

    def max_turn_rate_rad_s(self, speed_mps: float) -> float:
        """ω_max at ``speed_mps`` (> 0)."""
        if not speed_mps > 0.0 or not math.isfinite(speed_mps):
            raise InvalidValueError("speed_mps", speed_mps, "a finite number > 0")
        return GRAVITY_MPS2 * math.tan(self.bank_limit_rad) / speed_mps


# -- fitting -------------------------------------------------------------------------------
def _records(records: StepRecord | Sequence[StepRecord], channels: set[Channel]):
    recs = (records,) if isinstance(records, StepRecord) else tuple(records)
    if not recs:
        raise InvalidValueError("records", recs, "one or more StepRecord")
    stepped = 0
    for i, r in enumerate(recs):
        if not isinstance(r, StepRecord):
            raise InvalidValueError(f"records[{i}]", r, "a StepRecord")
        if r.channel is not recs[0].channel or r.channel not in channels:
            allowed = " or ".join(sorted(c.value for c in channels))
            raise InvalidValueError(f"records[{i}].channel", r.channel.value, f"all {allowed}")
        change = np.flatnonzero(np.diff(r.command) != 0.0)
        if change.size and change[0] + 1 < MIN_PRE_STEP_SAMPLES:
            raise InvalidValueError(
                f"records[{i}].command",
                f"first change at index {change[0] + 1}",
                f">= {MIN_PRE_STEP_SAMPLES} settled samples before the step",
            )
        stepped += bool(change.size)
    if not stepped:
        raise InvalidValueError("records", "no command change", "at least one step record")
    return recs


def _guess(rec: StepRecord) -> tuple[float, float, float, float] | None:
    """(10 % time, 10-63 % time, gain, |response step|) of a record's first step, or None."""
    t, u, y = rec.t_s, rec.command, rec.response
    change = np.flatnonzero(np.diff(u) != 0.0) + 1
    if not change.size:
        return None
    j = change[0]
    j2 = change[1] if change.size > 1 else t.size
    y_pre = float(np.median(y[max(0, j - 20) : j]))
    post = y[j:j2]
    y_post = float(np.median(post[-max(1, post.size // 5) :]))
    amp = y_post - y_pre
    if amp == 0.0:
        return None
    frac, tt = (post - y_pre) / amp, t[j:j2] - t[j]
    t10 = tt[np.argmax(frac > 0.1)]
    t63 = tt[np.argmax(frac > 0.63)] if np.any(frac > 0.63) else tt[-1]
    scale = max(t63 - t10, 1e-2)
    return t10, scale, amp / (u[j] - u[j - 1]), abs(amp)


def _guesses(recs: Sequence[StepRecord]) -> list[tuple[float, float, float, float]]:
    guesses = [g for g in map(_guess, recs) if g is not None]
    if not guesses:
        raise InvalidValueError("records", "no response to the steps", "a response that moves")
    return guesses


def _slopes(recs: Sequence[StepRecord], span_s: float) -> tuple[float, float]:
    """Largest rise and fall rates of the responses, over ≥ ``span_s`` (noise)."""
    up = down = 1e-9
    for r in recs:
        dt = float(np.median(np.diff(r.t_s)))
        w = min(max(3, round(span_s / dt)), r.t_s.size - 1)
        slope = (r.response[w:] - r.response[:-w]) / (r.t_s[w:] - r.t_s[:-w])
        up, down = max(up, float(slope.max())), max(down, float(-slope.min()))
    return up, down


def _projected(recs: Sequence[StepRecord], sims: Sequence[np.ndarray]) -> np.ndarray:
    """Residuals with each record's best constant offset removed (variable projection)."""
    parts = []
    for r, z in zip(recs, sims, strict=True):
        e = r.response - z
        parts.append(e - e.mean())
    return np.concatenate(parts)


def _inv(r: float) -> float:
    return math.inf if r <= 0.0 else 1.0 / r


def _with_free(residual: Callable, p: np.ndarray, free: list[int], x: np.ndarray):
    p[free] = x
    return residual(p)


def _solve(residual, starts, lb, ub, free) -> tuple[np.ndarray, float]:
    """Best (parameters, cost) of least squares over the ``free`` indices, from each start."""
    best: tuple[np.ndarray, float] | None = None
    for p0 in starts:
        p = np.clip(np.asarray(p0, float), lb, ub)
        res = least_squares(
            partial(_with_free, residual, p.copy(), free),
            p[free],
            bounds=(lb[free], ub[free]),
            max_nfev=_MAX_NFEV,
        )
        p[free] = res.x
        if best is None or res.cost < best[1]:
            best = (p, float(res.cost))
    assert best is not None
    return best


def _select(residual, starts, lb, ub, base_free, dirs, floor) -> np.ndarray:
    """Fit without and with the rate limits ``dirs``; keep the fewest limits whose fit is not
    clearly worse than the fit with all of them (CLAIM_RATIO, CLAIM_FLOOR)."""
    starts = [np.asarray(s, float) for s in starts]
    no_rates = [s.copy() for s in starts]
    for s in no_rates:
        s[3:] = 0.0
    best = _solve(residual, no_rates, lb, ub, base_free)
    if not dirs:
        return best[0]
    with_rates = best[0].copy()  # also from the linear fit, the limits at the observed rates
    with_rates[dirs] = starts[0][dirs]
    full = _solve(residual, [*starts, with_rates], lb, ub, base_free + dirs)
    good = full[1] * CLAIM_RATIO + floor
    if best[1] <= good:
        return best[0]
    best = full
    if len(dirs) == 2:  # is one limit enough?
        for drop, keep in ((3, 4), (4, 3)):
            p0 = full[0].copy()
            p0[drop] = 0.0
            one = _solve(residual, [p0], lb, ub, [*base_free, keep])
            if one[1] <= good and (best is full or one[1] < best[1]):
                best = one
    return best[0]


def _identify(recs, sim, guesses, starts, bounds12, dirs):
    """Fit p = [d, θ1, θ2, 1/rate_up, 1/rate_down] (1/rate = 0: no limit) over the records;
    returns p, (rate_up, rate_down) with None for no limit, RMS and max error, samples."""

    def residual(p: np.ndarray) -> np.ndarray:
        up, down = _inv(p[3]), _inv(p[4])
        return _projected(recs, [sim(r, p, up, down) for r in recs])

    spans = [r.t_s[-1] - r.t_s[np.argmax(np.diff(r.command) != 0)] for r in recs]
    lb = np.array([0.0, *bounds12[0], 0.0, 0.0])
    ub = np.array([min(MAX_DEAD_TIME_S, 0.5 * max(spans)), *bounds12[1], _MAX_INV, _MAX_INV])
    n = sum(r.t_s.size for r in recs)
    floor = (CLAIM_FLOOR * max(g[3] for g in guesses)) ** 2 * n / 2
    p = _select(residual, starts, lb, ub, [0, 1, 2], dirs, floor)
    e = residual(p)
    rates = tuple(None if x <= 0.0 else 1.0 / float(x) for x in p[3:])
    return p, rates, float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e))), n


def _directions(recs: Sequence[StepRecord], gain: float) -> list[int]:
    """Which rate limits the steps exercise: 3 (up), 4 (down), indices of p."""
    du = np.concatenate([np.diff(r.command) * gain for r in recs])
    return [i for i, hit in ((3, np.any(du > 0)), (4, np.any(du < 0))) if hit]


def fit_first_order(
    records: StepRecord | Sequence[StepRecord], *, rate_limits: bool | None = None
) -> FirstOrderFit:
    """Fit d ≥ 0, τ > 0, k (and the rate limits: by default for the speed channel only,
    each claimed only when the data show it) jointly over step records of one channel (4.3)."""
    recs = _records(records, {Channel.SPEED, Channel.TURN_RATE})
    guesses = _guesses(recs)
    t10, scale, k0, _ = np.median(guesses, axis=0)
    tau0 = scale / 0.895  # a first order crosses 10 % at 0.105 τ, 63 % at τ
    up, down = _slopes(recs, 0.25 * tau0)
    starts = [[d, math.log(tau0), k0, 1 / up, 1 / down] for d in (max(t10 - 0.105 * tau0, 0), 0)]
    use_rates = recs[0].channel is Channel.SPEED if rate_limits is None else rate_limits

    def sim(r, p, rate_up, rate_down):
        return simulate_first_order(
            r.t_s, r.command, p[0], math.exp(p[1]), p[2], rate_up, rate_down
        )

    dirs = _directions(recs, k0) if use_rates else []
    bounds = ((_LOG_TAU[0], -np.inf), (_LOG_TAU[1], np.inf))
    p, rates, rms, worst, n = _identify(recs, sim, guesses, starts, bounds, dirs)
    return FirstOrderFit(math.exp(p[1]), float(p[0]), float(p[2]), *rates, rms, worst, n)


def fit_altitude(records: StepRecord | Sequence[StepRecord]) -> AltitudeFit:
    """Fit τ_ha, τ_hb, d ≥ 0 and the climb/sink limits of the altitude channel of (4.3)
    (unit DC gain) jointly over altitude step records; limits claimed as in
    :func:`fit_first_order`."""
    recs = _records(records, {Channel.ALTITUDE})
    guesses = _guesses(recs)
    t10, scale, _, _ = np.median(guesses, axis=0)
    w0 = 1.62 / scale  # critically damped: 10 % at ω0·t = 0.53, 63 % at 2.15
    tau_b0 = 1.0 / (w0 * w0)
    up, down = _slopes(recs, 0.25 / w0)
    starts = [[max(t10 - 0.53 / w0, 0.0), math.log(math.sqrt(tau_b0) / (2 * zeta)),
               math.log(tau_b0), 1 / up, 1 / down] for zeta in (1.0, 0.6)]  # fmt: skip

    def sim(r, p, climb, sink):
        return simulate_altitude(
            r.t_s, r.command, p[0], math.exp(p[1]), math.exp(p[2]), climb, sink
        )

    (lo, hi), dirs = _LOG_TAU, _directions(recs, 1.0)
    p, rates, rms, worst, n = _identify(recs, sim, guesses, starts, ((lo, lo), (hi, 2 * hi)), dirs)
    return AltitudeFit(math.exp(p[1]), math.exp(p[2]), float(p[0]), *rates, rms, worst, n)


def turn_rate_limit(
    speeds_mps: Sequence[float], max_turn_rates_rad_s: Sequence[float]
) -> BankLimit:
    """Least-squares φ_max of ω_max(V) = g·tan(φ_max)/V from saturated turns: the steady
    |turn rate| a vehicle reached at each speed when commanded beyond its bank limit."""
    v = _array("speeds_mps", speeds_mps)
    w = np.abs(_array("max_turn_rates_rad_s", max_turn_rates_rad_s, v.size, "speeds_mps"))
    if v.size < 1 or not np.all(v > 0.0):
        raise InvalidValueError("speeds_mps", v.tolist(), "one or more speeds > 0")
    if not np.all(w > 0.0):
        raise InvalidValueError("max_turn_rates_rad_s", w.tolist(), "turn rates != 0")
    x = 1.0 / v
    c = float(np.dot(w, x) / np.dot(x, x))  # ω = c/V, c = g tan φ
    rms = float(np.sqrt(np.mean((w - c * x) ** 2)))
    return BankLimit(math.atan(c / GRAVITY_MPS2), rms, int(v.size))
