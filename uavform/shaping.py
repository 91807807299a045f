"""Formation-feasible leader manoeuvres: a scripted leader's hold commands slewed so that
its followers can fly them.

A leader turn-rate step of ω asks a follower at lateral offset d for an instant speed
change ΔV = ω·d (the slot on the outside of a turn moves faster); a follower whose speed
changes at no more than a m/s² can only follow a turn rate that changes at no more than
a / d rad/s².  So the leader's commanded turn rate slews toward its schedule at
``max_turn_accel_rad_s2`` and its speed at ``max_speed_accel_mps2`` (0: a step, as the
thesis' scenarios fly).  ``for_followers`` derives the turn-rate slew from the widest slot
of the leader's followers; :func:`shaped_plan` is what the leader will send next, which it
publishes for followers that plan with its inputs (the MPC family, §5.3).  Pure.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from uavform.errors import InvalidValueError
from uavform.types import FormationSetpoint, HoldCommand, LeaderFrameOffset, require_finite


@dataclass(frozen=True, slots=True)
class ShapingSettings:
    """Slew limits on a scripted vehicle's commands (0 = unshaped)."""

    max_turn_accel_rad_s2: float = 0.0
    max_speed_accel_mps2: float = 0.0
    #: derive the turn slew from the followers: a / d_max with a this speed rate (m/s²)
    follower_accel_mps2: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self)
        for name in ("max_turn_accel_rad_s2", "max_speed_accel_mps2", "follower_accel_mps2"):
            if getattr(self, name) < 0.0:
                raise InvalidValueError(name, getattr(self, name), ">= 0 (0: off)")

    @property
    def enabled(self) -> bool:
        return self.max_turn_accel_rad_s2 > 0.0 or self.max_speed_accel_mps2 > 0.0

    def for_followers(
        self, setpoints: Iterable[FormationSetpoint | LeaderFrameOffset]
    ) -> ShapingSettings:
        """These settings with the turn slew a / d_max of the widest slot among
        ``setpoints`` (the leader's direct followers) when ``follower_accel_mps2`` is set;
        the tighter of that and an explicit ``max_turn_accel_rad_s2``."""
        if self.follower_accel_mps2 <= 0.0:
            return self
        d_max = max((abs(lateral_offset_m(sp)) for sp in setpoints), default=0.0)
        if d_max <= 0.0:
            return self
        derived = self.follower_accel_mps2 / d_max
        turn = min(derived, self.max_turn_accel_rad_s2) if self.max_turn_accel_rad_s2 else derived
        return ShapingSettings(turn, self.max_speed_accel_mps2, self.follower_accel_mps2)


def lateral_offset_m(sp: FormationSetpoint | LeaderFrameOffset) -> float:
    """The slot's offset across the leader's track: l·sin η^d (4.5), or ``right_m``."""
    if isinstance(sp, LeaderFrameOffset):
        return sp.right_m
    return sp.range_m * math.sin(sp.bearing_rad)


def _toward(x: float, target: float, step: float) -> float:
    if step <= 0.0:
        return target
    return x + min(max(target - x, -step), step)


def shape(
    previous: HoldCommand, target: HoldCommand, settings: ShapingSettings, dt_s: float
) -> HoldCommand:
    """The command of this period: ``previous`` slewed toward ``target`` within the limits
    (the altitude is not shaped: the autopilot's climb/sink governor slews it)."""
    w = _toward(
        previous.turn_rate_rad_s, target.turn_rate_rad_s, settings.max_turn_accel_rad_s2 * dt_s
    )
    v = _toward(previous.speed_mps, target.speed_mps, settings.max_speed_accel_mps2 * dt_s)
    return HoldCommand(v, w, target.alt_m)


def shaped_plan(
    current: HoldCommand,
    targets: Sequence[tuple[float, float]],
    settings: ShapingSettings,
    dt_s: float,
) -> tuple[tuple[float, float], ...]:
    """The (V, ω) a shaped vehicle sends from this period on: ``current`` (this period's
    command), then each of ``targets`` (its schedule's (V, ω) at the following periods)
    reached through :func:`shape` from the one before — the commands it will send, exactly,
    while its schedule holds."""
    out = [(current.speed_mps, current.turn_rate_rad_s)]
    cmd = current
    for v, w in targets:
        cmd = shape(cmd, HoldCommand(v, w, cmd.alt_m), settings, dt_s)
        out.append((cmd.speed_mps, cmd.turn_rate_rad_s))
    return tuple(out)
