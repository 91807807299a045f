"""Link supervision of a follower (beyond the thesis; Remark 4.3 leaves it open).

C2 (4.24) needs its leader's V̇ and ω̇, C3 (4.30) only its pose.  As the leader link
degrades, a follower should hand over from C2 to C3, and back once the link is good again;
when no leader state arrives at all it must fly a failsafe.  :func:`supervise` is that
decision, pure: from one :class:`LinkSample` per tick and its :class:`SupervisorMemory` it
returns the :class:`LinkMode` and the reason of a switch.

* The loss rate is an exponential moving average (time constant ``loss_window_s``) of
  "no new leader state this tick".
* PRIMARY → DEGRADED when the newest leader state is older than ``degrade_age_s``, the loss
  rate exceeds ``degrade_loss``, or the leader's V̇/ω̇ are unknown.
* DEGRADED → PRIMARY only after ``recover_hold_s`` with age < ``recover_age_s``, loss <
  ``recover_loss`` and rates present (hysteresis: the thresholds differ and must hold).
* any → LOST when the newest state is older than ``lost_timeout_s`` or the leader's
  liveliness token is gone; LOST → DEGRADED on the first fresh state (then PRIMARY by the
  rule above: a rejoin goes through C3 first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from uavform.errors import InvalidValueError


class LinkMode(Enum):
    PRIMARY = "primary"  # the configured controller (C2)
    DEGRADED = "degraded"  # the fallback controller (C3: pose only)
    LOST = "lost"  # the failsafe


class Failsafe(Enum):
    """What a follower flies while its leader is lost."""

    #: keep the last speed and altitude, turn rate 0 (hold the heading) — in the hold mode
    HOLD = "hold"


@dataclass(frozen=True, slots=True)
class SupervisorSettings:
    """Thresholds of :func:`supervise` (fleet seconds; fractions in [0, 1])."""

    degrade_age_s: float = 0.3
    degrade_loss: float = 0.3
    recover_age_s: float = 0.15
    recover_loss: float = 0.1
    recover_hold_s: float = 2.0
    lost_timeout_s: float = 2.0
    loss_window_s: float = 2.0
    failsafe: Failsafe = Failsafe.HOLD

    def __post_init__(self) -> None:
        for name in ("degrade_age_s", "recover_age_s", "recover_hold_s", "lost_timeout_s",
                     "loss_window_s"):  # fmt: skip
            x = getattr(self, name)
            if not (isinstance(x, int | float) and math.isfinite(x) and x > 0.0):
                raise InvalidValueError(name, x, "a number of seconds > 0")
        for name in ("degrade_loss", "recover_loss"):
            x = getattr(self, name)
            if not (isinstance(x, int | float) and 0.0 <= x <= 1.0):
                raise InvalidValueError(name, x, "a fraction in [0, 1]")
        if not self.recover_age_s <= self.degrade_age_s:
            raise InvalidValueError(
                "recover_age_s", self.recover_age_s, f"<= degrade_age_s ({self.degrade_age_s})"
            )
        if not self.recover_loss <= self.degrade_loss:
            raise InvalidValueError(
                "recover_loss", self.recover_loss, f"<= degrade_loss ({self.degrade_loss})"
            )
        if not self.degrade_age_s < self.lost_timeout_s:
            raise InvalidValueError(
                "lost_timeout_s", self.lost_timeout_s, f"> degrade_age_s ({self.degrade_age_s})"
            )
        if not isinstance(self.failsafe, Failsafe):
            raise InvalidValueError(
                "failsafe", self.failsafe, " or ".join(f.value for f in Failsafe)
            )


@dataclass(frozen=True, slots=True)
class LinkSample:
    """What the follower knows of its leader link at a tick."""

    #: fleet time since the newest leader state was stamped (inf: none yet)
    age_s: float
    #: a new leader state arrived since the previous tick
    fresh: bool
    #: the newest state carries V̇ and ω̇
    has_rates: bool = True
    #: the leader's liveliness token is present
    present: bool = True


@dataclass(frozen=True, slots=True)
class SupervisorMemory:
    mode: LinkMode = LinkMode.PRIMARY
    loss: float = 0.0
    #: fleet time since which the recovery conditions have held (None: they do not)
    good_since_s: float | None = None


def supervise(
    t_s: float,
    dt_s: float,
    sample: LinkSample,
    memory: SupervisorMemory,
    settings: SupervisorSettings,
) -> tuple[LinkMode, SupervisorMemory, str | None]:
    """The link mode at ``t_s`` (module docstring); returns (mode, memory, reason of the
    switch or None)."""
    a = 1.0 - math.exp(-dt_s / settings.loss_window_s)
    loss = memory.loss + a * ((0.0 if sample.fresh else 1.0) - memory.loss)
    mode, why = memory.mode, None
    good_since = memory.good_since_s
    s = settings
    if not sample.present or sample.age_s > s.lost_timeout_s:
        if mode is not LinkMode.LOST:
            why = (
                "leader's liveliness token gone"
                if not sample.present
                else f"no leader state for {sample.age_s:.2f} s (> {s.lost_timeout_s:g} s)"
            )
            mode = LinkMode.LOST
        good_since = None
    elif mode is LinkMode.LOST:
        if sample.fresh:
            mode, why, good_since = LinkMode.DEGRADED, "leader state again", None
    else:
        bad = (
            f"leader state {sample.age_s:.2f} s old (> {s.degrade_age_s:g} s)"
            if sample.age_s > s.degrade_age_s
            else f"leader state loss {loss:.0%} (> {s.degrade_loss:.0%})"
            if loss > s.degrade_loss
            else "leader's V̇, ω̇ unknown"
            if not sample.has_rates
            else None
        )
        if mode is LinkMode.PRIMARY:
            if bad is not None:
                mode, why, good_since = LinkMode.DEGRADED, bad, None
        else:  # DEGRADED: back to PRIMARY with hysteresis
            good = sample.age_s < s.recover_age_s and loss < s.recover_loss and sample.has_rates
            if not good:
                good_since = None
            elif good_since is None:
                good_since = t_s
            elif t_s - good_since >= s.recover_hold_s - 1e-9:
                mode, why, good_since = (
                    LinkMode.PRIMARY,
                    f"link good for {s.recover_hold_s:g} s (loss {loss:.0%})",
                    None,
                )
    return mode, SupervisorMemory(mode, loss, good_since), why


__all__ = [
    "Failsafe",
    "LinkMode",
    "LinkSample",
    "SupervisorMemory",
    "SupervisorSettings",
    "supervise",
]
