"""States, commands, limits and set points shared by every layer.

Conventions (docs/architecture.md): local NED about a configured home, x north, y east;
heading ψ in radians from north, clockwise, wrapped to (-π, π]; ``alt_m`` positive up;
SI units, unit and frame in every name.  All types are frozen dataclasses validated on
construction: a bad value raises :class:`~uavform.errors.InvalidValueError` naming the field.
The per-step types also have a ``_trusted`` constructor without the checks, for the hot
paths inside the package that have just computed the values finite (issue 11: validation at
the edges — configuration, messages, users — not on every step).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import MISSING, dataclass, fields
from enum import Enum
from math import fmod, pi
from typing import Any, ClassVar

from uavform.errors import InvalidValueError

TWO_PI = 2.0 * math.pi


def fill_class(cls: type) -> type:
    """A twin of the frozen slots dataclass ``cls`` that takes ordinary attribute stores: a
    :func:`trusted_constructor` fills one and then makes it a ``cls`` (``obj.__class__ =
    cls``).  The twin is a subclass adding no slots, with ``object``'s ``__init__``,
    ``__setattr__`` and ``__delattr__`` back (so its stores are the slot descriptors' plain
    ones): Python then sees the two layouts are the same without comparing slot lists,
    which makes the ``__class__`` assignment cheaper than from an unrelated class with the
    same slots (issue 11)."""
    slots = tuple(getattr(cls, "__slots__", ()))
    if slots != tuple(f.name for f in fields(cls)):
        raise TypeError(f"{cls.__name__}: slots {slots} are not its fields (slots=True)")
    plain = {
        "__slots__": (),
        "__init__": object.__init__,
        "__setattr__": object.__setattr__,
        "__delattr__": object.__delattr__,
    }
    return type(f"_{cls.__name__}Fill", (cls,), plain)


def trusted_constructor(cls: type) -> Callable[..., Any]:
    """``cls(*values)`` for the frozen slots dataclass ``cls`` without its checks and without
    its ``__init__``'s ``object.__setattr__`` per field — for the per-step paths inside the
    package that have just computed the values valid (issue 11: validation at the edges).
    Generated for the class's fields, in order and with their defaults, as dataclasses
    generates ``__init__``: it fills a :func:`fill_class` twin and makes it a ``cls``, several
    times cheaper than the checked constructor.  Installed as ``cls._trusted``."""
    fs = fields(cls)
    ns: dict[str, Any] = {"_fill": fill_class(cls), "_cls": cls}
    first_default = len(fs)  # the trailing fields with plain defaults keep them
    while first_default and fs[first_default - 1].default is not MISSING:
        first_default -= 1
    names = [f.name for f in fs[:first_default]]
    for i, f in enumerate(fs[first_default:], first_default):
        ns[f"_default{i}"] = f.default
        names.append(f"{f.name}=_default{i}")
    stores = "".join(f"    o.{f.name} = {f.name}\n" for f in fs)
    src = (
        f"def _trusted({', '.join(names)}):\n    o = _fill()\n{stores}"
        "    o.__class__ = _cls\n    return o\n"
    )
    exec(src, ns)  # built from the class's own field names only
    fn = ns["_trusted"]
    fn.__qualname__ = f"{cls.__name__}._trusted"
    fn.__doc__ = f"{cls.__name__}(...) of values known valid, without the checks (hot paths)."
    return fn


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-π, π]."""
    a = fmod(angle_rad + pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - pi


def wrap_2pi(angle_rad: float) -> float:
    """Wrap an angle to [0, 2π)."""
    a = fmod(angle_rad, TWO_PI)
    if a < 0.0:
        a += TWO_PI
    return 0.0 if a >= TWO_PI else a


_FLOAT_FIELDS: dict[type, tuple[str, ...]] = {}


def require_finite(obj: object) -> None:
    """Raise InvalidValueError for the first number field of a dataclass that is NaN/inf
    (or not a number where a number is expected)."""
    cls = type(obj)
    names = _FLOAT_FIELDS.get(cls)
    if names is None:
        names = _FLOAT_FIELDS[cls] = tuple(
            f.name
            for f in fields(obj)  # type: ignore[arg-type]
            if f.type in ("float", float, "float | None")
        )
    for name in names:
        v = getattr(obj, name)
        if v is None and _optional(cls, name):
            continue
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise InvalidValueError(name, v, "a finite number")
        if not math.isfinite(v):
            raise InvalidValueError(name, v, "a finite number")


def _optional(cls: type, name: str) -> bool:
    return any(f.name == name and "None" in str(f.type) for f in fields(cls))  # type: ignore[arg-type]


def all_finite(*values: float) -> bool:
    """Fast path: True when every value is a finite number (a sum of finite floats is
    finite unless it overflows, and then the slow path decides)."""
    try:
        return math.isfinite(sum(values))
    except TypeError:
        return False


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """A WGS-84 position: latitude and longitude in degrees, altitude above mean sea level.
    The home of a local NED frame (bridges.mavlink.geodetic) and a SITL vehicle's position."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        require_finite(self)
        if not -90.0 <= self.lat_deg <= 90.0:
            raise InvalidValueError("lat_deg", self.lat_deg, "within [-90, 90] degrees")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise InvalidValueError("lon_deg", self.lon_deg, "within [-180, 180] degrees")


class VehicleKind(Enum):
    """What the lower layer is."""

    FIXED_WING = "fixed_wing"  # holding-mode autopilot, forward speed only (4.2)-(4.3)
    UNICYCLE = "unicycle"  # ground robot (2.1), forward and backward speed


@dataclass(frozen=True, slots=True)
class Pose:
    """Where a vehicle is and where it points, at time ``t_s`` — all that C3 may know of
    its leader (thesis §4.3.3)."""

    t_s: float
    north_m: float
    east_m: float
    alt_m: float
    heading_rad: float

    def __post_init__(self) -> None:
        if not all_finite(self.t_s, self.north_m, self.east_m, self.alt_m, self.heading_rad):
            require_finite(self)

    #: Pose(t_s, north_m, east_m, alt_m, heading_rad) unchecked (:func:`trusted_constructor`)
    _trusted: ClassVar[Callable[..., Pose]]


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Full planar-plus-altitude state of a vehicle under a holding-mode autopilot (4.2)-(4.3).

    ``north_m``, ``east_m``: the local tangent plane about the fleet's home; ``alt_m``:
    height above home (AMSL − home AMSL: what an altitude hold flies; not the tangent
    plane's up, which parts from it by the curvature drop d²/2R — bridges.mavlink.geodetic);
    ``speed_mps`` is the speed along the path (negative: a UGV reversing);
    ``speed_rate_mps2`` and ``turn_accel_rad_s2`` are V̇ and ω̇ (what C2 needs of its leader).
    """

    t_s: float
    north_m: float
    east_m: float
    alt_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_rad_s: float
    climb_rate_mps: float = 0.0
    speed_rate_mps2: float = 0.0
    turn_accel_rad_s2: float = 0.0

    def __post_init__(self) -> None:
        if not all_finite(
            self.t_s,
            self.north_m,
            self.east_m,
            self.alt_m,
            self.heading_rad,
            self.speed_mps,
            self.turn_rate_rad_s,
            self.climb_rate_mps,
            self.speed_rate_mps2,
            self.turn_accel_rad_s2,
        ):
            require_finite(self)

    #: VehicleState(...) unchecked, every field in order (:func:`trusted_constructor`)
    _trusted: ClassVar[Callable[..., VehicleState]]

    def pose(self) -> Pose:
        return Pose._trusted(self.t_s, self.north_m, self.east_m, self.alt_m, self.heading_rad)


@dataclass(frozen=True, slots=True)
class HoldCommand:
    """Speed, turn-rate and altitude hold commands to the autopilot (4.3): V_c, ω_c, h_c."""

    speed_mps: float
    turn_rate_rad_s: float
    alt_m: float

    def __post_init__(self) -> None:
        if not all_finite(self.speed_mps, self.turn_rate_rad_s, self.alt_m):
            require_finite(self)

    #: HoldCommand(speed_mps, turn_rate_rad_s, alt_m) unchecked (:func:`trusted_constructor`)
    _trusted: ClassVar[Callable[..., HoldCommand]]


Pose._trusted = staticmethod(trusted_constructor(Pose))
VehicleState._trusted = staticmethod(trusted_constructor(VehicleState))
HoldCommand._trusted = staticmethod(trusted_constructor(HoldCommand))


@dataclass(frozen=True, slots=True)
class Saturation:
    """Which channels of a command the vehicle (or mapping) clipped to its limits."""

    speed: bool = False
    turn_rate: bool = False
    alt_rate: bool = False

    @property
    def any(self) -> bool:
        return self.speed or self.turn_rate or self.alt_rate

    @staticmethod
    def of(speed: bool = False, turn_rate: bool = False, alt_rate: bool = False) -> Saturation:
        """A shared instance (Saturation values are immutable; avoids an allocation per step)."""
        return _SATURATIONS[(4 if speed else 0) + (2 if turn_rate else 0) + (1 if alt_rate else 0)]


#: the eight Saturation values, indexed 4·speed + 2·turn_rate + alt_rate
_SATURATIONS = tuple(
    Saturation(a, b, c) for a in (False, True) for b in (False, True) for c in (False, True)
)
NO_SATURATION = _SATURATIONS[0]


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """What the autopilot enforces: speed range, |turn rate|, climb and sink rates."""

    min_speed_mps: float = 12.0
    max_speed_mps: float = 35.0
    max_turn_rate_rad_s: float = 0.5
    max_climb_rate_mps: float = 5.0
    max_sink_rate_mps: float = 5.0

    def __post_init__(self) -> None:
        require_finite(self)
        if not self.max_speed_mps > self.min_speed_mps:
            raise InvalidValueError(
                "max_speed_mps", self.max_speed_mps, f"> min_speed_mps ({self.min_speed_mps})"
            )
        for name in ("max_turn_rate_rad_s", "max_climb_rate_mps", "max_sink_rate_mps"):
            if not getattr(self, name) > 0.0:
                raise InvalidValueError(name, getattr(self, name), "> 0")

    def clamp(self, cmd: HoldCommand) -> tuple[HoldCommand, Saturation]:
        """Clip a command to the limits; report which channels were clipped."""
        v, w = cmd.speed_mps, cmd.turn_rate_rad_s
        wmax = self.max_turn_rate_rad_s
        if self.min_speed_mps <= v <= self.max_speed_mps and -wmax <= w <= wmax:
            return cmd, NO_SATURATION
        vc = min(max(v, self.min_speed_mps), self.max_speed_mps)
        wc = min(max(w, -wmax), wmax)
        return HoldCommand._trusted(vc, wc, cmd.alt_m), Saturation.of(vc != v, wc != w)


@dataclass(frozen=True, slots=True)
class FormationSetpoint:
    """Desired formation F^d_jk = [l^d, η^d] (4.5) with its time derivatives, plus the
    altitude offset from the leader (the thesis flies a common altitude).

    l^d > 0; η^d ∈ [π/2, 3π/2] (the follower is abreast of or behind its leader).
    """

    range_m: float
    bearing_rad: float
    alt_offset_m: float = 0.0
    range_rate_mps: float = 0.0
    bearing_rate_rad_s: float = 0.0
    range_accel_mps2: float = 0.0
    bearing_accel_rad_s2: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self)
        if not self.range_m > 0.0:
            raise InvalidValueError("range_m", self.range_m, "> 0 (l^d of (4.5))")
        if not (math.pi / 2 - 1e-12 <= self.bearing_rad <= 1.5 * math.pi + 1e-12):
            raise InvalidValueError(
                "bearing_rad",
                self.bearing_rad,
                "within [π/2, 3π/2] = [1.5708, 4.7124]: the follower abeam of or behind "
                "its leader (4.5); for other offsets use {forward_m, right_m}",
            )

    #: FormationSetpoint(...) unchecked (:func:`trusted_constructor`)
    _trusted: ClassVar[Callable[..., FormationSetpoint]]

    def to_offset(self) -> LeaderFrameOffset:
        """(l, η) → (Δx, Δy) in the leader's frame: Δx = l cos η, Δy = l sin η."""
        return LeaderFrameOffset(
            self.range_m * math.cos(self.bearing_rad),
            self.range_m * math.sin(self.bearing_rad),
            self.alt_offset_m,
        )


FormationSetpoint._trusted = staticmethod(trusted_constructor(FormationSetpoint))


@dataclass(frozen=True, slots=True)
class LeaderFrameOffset:
    """Desired follower position in the leader's body frame (Chapters 5 and 7):
    ``forward_m`` along the leader's heading, ``right_m`` 90° clockwise from it (so a
    negative ``forward_m`` is behind).  The thesis writes this F^d = [Δx, Δy]."""

    forward_m: float
    right_m: float
    alt_offset_m: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self)

    def to_setpoint(self) -> FormationSetpoint:
        """(Δx, Δy) → (l, η) with η in [0, 2π); raises if the point is ahead of the leader
        (η outside [π/2, 3π/2]) or on it (l = 0)."""
        return FormationSetpoint(
            math.hypot(self.forward_m, self.right_m),
            wrap_2pi(math.atan2(self.right_m, self.forward_m)),
            self.alt_offset_m,
        )
