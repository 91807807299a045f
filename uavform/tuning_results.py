"""What ``uavform tune`` finds (:mod:`uavform.tuning`): one channel's margins, the peak
demands of a leader turn, the analysis of one set of gains with the constraints it breaks,
the search's result, and the error naming a constraint no gains meet (:func:`infeasible`).
Plain frozen values."""

from __future__ import annotations

import math
from dataclasses import dataclass

from uavform.errors import InvalidValueError

CHANNELS = ("speed", "turn_rate")
#: the gain grid of the search: K = diag(k1, k2) on a geometric grid over this range
GAIN_RANGE = (0.2, 4.0)


class InfeasibleGainsError(InvalidValueError):
    """No gains of the search meet the margin and limit constraints; ``field`` names the
    constraint (e.g. ``turn_rate.delay_margin_s``), ``value`` the best the search reached."""


@dataclass(frozen=True, slots=True)
class ChannelMargin:
    """One channel's margins: ``delay_margin_s`` the largest autopilot dead time of this
    channel at which the loop stays stable (0: unstable without any; inf: no crossover),
    ``required_s`` what the margin factor asks of it, ``phase_margin_deg`` with the
    identified dead time (nan: unstable at d = 0), at the crossover ``crossover_rad_s``."""

    channel: str
    dead_time_s: float
    required_s: float
    delay_margin_s: float
    phase_margin_deg: float
    crossover_rad_s: float

    @property
    def ok(self) -> bool:
        return self.delay_margin_s > 0.0 and self.delay_margin_s >= self.required_s


@dataclass(frozen=True, slots=True)
class Demands:
    """Peak commands of the linear loop in the leader's turn (either direction) and their
    limits: ``steady_speed_change_mps`` = ω_j·d_lateral, ``speed_change_mps`` the peak
    |ΔV_c| with the transient, against ``speed_room_mps`` (the nearer of V_max − V_0 and
    V_0 − V_min); the peak |ω_c| against ``turn_rate_limit_rad_s``; the peak |V̇_k| demand
    against ``speed_rate_limit_mps2`` (None: no rate limit identified)."""

    steady_speed_change_mps: float
    speed_change_mps: float
    speed_room_mps: float
    turn_rate_rad_s: float
    turn_rate_limit_rad_s: float
    speed_rate_mps2: float
    speed_rate_limit_mps2: float | None


@dataclass(frozen=True, slots=True)
class Analysis:
    """The linearised loop of one set of gains: ``stable`` with the identified dead times,
    the margins per channel (loop at a time), ``dead_time_factor`` the largest factor on
    both channels' dead times at once the loop tolerates (:func:`dead_time_factor_margin`;
    kept >= ``margin_factor``), the demands, the design decay rate of the error dynamics
    (the slowest pole of (4.16) / (4.27) / (4.31) with ideal channels: what "fast" means
    here) and the equilibrium's offset from the slot (e1, e2) = (m, rad)."""

    controller: str
    gains: dict[str, float]
    stable: bool
    margins: tuple[ChannelMargin, ChannelMargin]
    dead_time_factor: float
    margin_factor: float
    demands: Demands
    decay_rate_per_s: float
    equilibrium_error: tuple[float, float]
    #: constraints checked beside the linear loop that it breaks (``predictor.margin_s``)
    extra: tuple[str, ...] = ()

    def violations(self) -> tuple[str, ...]:
        """The constraints this analysis breaks, by name (an unstable loop: no demands)."""
        out = [] if self.stable else ["stable"]
        out += self.extra
        out += [f"{m.channel}.delay_margin_s" for m in self.margins if not m.ok]
        if self.dead_time_factor < self.margin_factor:
            out.append("dead_time_factor")
        d = self.demands
        if not self.stable:
            return tuple(out)
        if d.speed_change_mps > d.speed_room_mps:
            out.append("demands.speed_change_mps")
        if d.turn_rate_rad_s > d.turn_rate_limit_rad_s:
            out.append("demands.turn_rate_rad_s")
        if d.speed_rate_limit_mps2 is not None and d.speed_rate_mps2 > d.speed_rate_limit_mps2:
            out.append("demands.speed_rate_mps2")
        return tuple(out)

    @property
    def feasible(self) -> bool:
        return not self.violations()

    @property
    def margin_ratio(self) -> float:
        """min over channels of delay margin / required (inf where nothing is required)."""
        return min(
            (m.delay_margin_s / m.required_s if m.required_s > 0.0 else math.inf)
            for m in self.margins
        )


@dataclass(frozen=True, slots=True)
class TuneResult:
    """The hand gains' analysis, the tuned gains' and how many candidates were evaluated."""

    hand: Analysis
    tuned: Analysis
    evaluated: int


def infeasible(
    tried: list[Analysis], margin_factor: float, predictor_margin_s: float = 0.0
) -> InfeasibleGainsError:
    """The error naming a constraint no candidate met, else the one the nearest candidate
    (fewest violations, then largest margin ratio) breaks."""
    names = [v for a in tried for v in a.violations()]
    for name in dict.fromkeys(names):
        if all(name in a.violations() for a in tried):
            return _describe(name, tried, margin_factor, predictor_margin_s)
    nearest = min(tried, key=lambda a: (len(a.violations()), -a.margin_ratio))
    return _describe(nearest.violations()[0], [nearest], margin_factor, predictor_margin_s)


def _describe(
    name: str, tried: list[Analysis], margin_factor: float, predictor_margin_s: float
) -> InfeasibleGainsError:
    f = margin_factor
    where = f"for every K in [{GAIN_RANGE[0]:g}, {GAIN_RANGE[1]:g}]²"
    if name == "stable":
        return InfeasibleGainsError(name, False, f"a stable loop {where}")
    if name == "predictor.margin_s":
        m = predictor_margin_s
        return InfeasibleGainsError(
            name, m,
            f"a margin some K in [{GAIN_RANGE[0]:g}, {GAIN_RANGE[1]:g}]² meeting every other "
            f"constraint keeps (the loop with its predictor stable for the identified dead "
            f"time ± {m:g} s); none does",
        )  # fmt: skip
    if name == "dead_time_factor":
        best = max(a.dead_time_factor for a in tried)
        allowed = f">= {f:g} (both channels' dead times × {f:g} at once) {where}"
        return InfeasibleGainsError(name, round(best, 3), allowed)
    if name.endswith(".delay_margin_s"):
        ch = CHANNELS.index(name.split(".")[0])
        best = max(a.margins[ch].delay_margin_s for a in tried)
        d = tried[0].margins[ch].dead_time_s
        allowed = f">= {f * d:.3f} s ({f:g} × the identified dead time {d:.3f} s) {where}"
        return InfeasibleGainsError(name, round(best, 3), allowed)
    field = name.split(".")[1]
    best = min(getattr(a.demands, field) for a in tried)
    limit = {
        "speed_change_mps": tried[0].demands.speed_room_mps,
        "turn_rate_rad_s": tried[0].demands.turn_rate_limit_rad_s,
        "speed_rate_mps2": tried[0].demands.speed_rate_limit_mps2,
    }[field]
    return InfeasibleGainsError(name, round(best, 3), f"<= {limit:.3f} (the limit) {where}")
