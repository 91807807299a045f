"""Typed Zenoh payloads of a fleet (schema :data:`SCHEMA_VERSION`), msgpack-encoded by msgspec.

Key expressions (:func:`state_key` and friends): ``uavform/<fleet>/<vehicle>/state`` — each
agent's vehicle state at its control rate; ``.../<vehicle>/log`` — the agent's log row of the
tick (for a fleet monitor); ``.../<vehicle>/alive`` — its liveliness token;
``uavform/<fleet>/clock`` — the start (and, on a stepped fleet, every tick) of the fleet
time base; ``uavform/<fleet>/formation`` — set points adopted at a stated time (§7.3.1).

Every message is a msgpack array whose first two items are the schema version and the fleet
name; a payload is decoded against its type (msgspec checks every field's type), then checked
for finite numbers, its version and its fleet (:func:`decode`).  What fails raises
:class:`PayloadError` naming the field and its reason — a receiver counts it and goes on.
Units: SI and radians; positions both local (NED about the fleet's home: ``north_m``,
``east_m``, ``alt_m`` above home) and geodetic (``lat_deg``, ``lon_deg``, ``alt_amsl_m``).
Times ``t_s`` are fleet time: seconds since the fleet's epoch (the clock message), in
vehicle time (a fleet at speed-up X runs X fleet seconds per wall second).
"""

from __future__ import annotations

import math
import re
from typing import Any, TypeVar

import msgspec

from uavform.errors import InvalidValueError
from uavform.types import VehicleState

#: bumped on any incompatible change of the messages below
SCHEMA_VERSION = 1
#: fleet and vehicle names usable as one key-expression chunk
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")


class PayloadError(InvalidValueError):
    """A received payload is not a valid message of this fleet; ``reason`` is one of
    ``malformed``, ``version``, ``fleet``, ``vehicle``, ``nonfinite``, ``replay``."""

    def __init__(self, reason: str, field: str, value: object, allowed: str) -> None:
        self.reason = reason
        super().__init__(field, value, allowed)


class _Msg(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    schema: int
    fleet: str


class Plan(msgspec.Struct, array_like=True, frozen=True):
    """An MPC's planned inputs (V, ω) every ``dt_s`` from ``start_t_s`` (§5.3 step 2(d))."""

    start_t_s: float
    dt_s: float
    inputs: tuple[tuple[float, float], ...]


class Command(msgspec.Struct, array_like=True, frozen=True):
    """The hold command in force (V_c, ω_c, h_c) and whether it was clipped."""

    speed_mps: float
    turn_rate_rad_s: float
    alt_m: float
    saturated: bool = False


class StateMsg(_Msg, frozen=True):
    """One vehicle's state at fleet time ``t_s`` (tick ``tick`` of period δT)."""

    vehicle: str
    seq: int
    tick: int
    t_s: float
    north_m: float
    east_m: float
    alt_m: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    heading_rad: float
    speed_mps: float
    turn_rate_rad_s: float
    climb_rate_mps: float
    #: V̇ and ω̇ when the sender knows them (what C2 needs of its leader), else None
    speed_rate_mps2: float | None = None
    turn_accel_rad_s2: float | None = None
    plan: Plan | None = None

    def vehicle_state(self) -> VehicleState:
        """The :class:`VehicleState` this message carries (unknown V̇, ω̇ as 0)."""
        return VehicleState(
            self.t_s,
            self.north_m,
            self.east_m,
            self.alt_m,
            self.heading_rad,
            self.speed_mps,
            self.turn_rate_rad_s,
            self.climb_rate_mps,
            self.speed_rate_mps2 or 0.0,
            self.turn_accel_rad_s2 or 0.0,
        )

    @property
    def has_rates(self) -> bool:
        return self.speed_rate_mps2 is not None and self.turn_accel_rad_s2 is not None


class LogMsg(_Msg, frozen=True):
    """An agent's log row of one tick (:data:`uavform.app.agent.LOG_COLUMNS`)."""

    vehicle: str
    seq: int
    tick: int
    row: tuple[float | int | str, ...]


class ClockMsg(_Msg, frozen=True):
    """The fleet's time base: fleet time 0 is ``epoch_unix_s`` (UTC seconds); a stepped
    fleet's monitor also releases each tick ``tick`` (agents run it once every vehicle has
    logged the one before); ``stop`` ends the run."""

    seq: int
    epoch_unix_s: float
    speedup: float
    stepped: bool
    tick: int
    stop: bool = False


class FormationMsg(_Msg, frozen=True):
    """New set points, adopted from fleet time ``effective_t_s`` (§7.3.1): per follower,
    (range_m, bearing_rad, alt_offset_m)."""

    seq: int
    effective_t_s: float
    setpoints: dict[str, tuple[float, float, float]]


M = TypeVar("M", bound=_Msg)

_ENCODER = msgspec.msgpack.Encoder()
_DECODERS: dict[type, msgspec.msgpack.Decoder] = {}
_HEADER = msgspec.msgpack.Decoder(tuple[Any, ...])


def encode(msg: _Msg) -> bytes:
    """msgpack bytes of ``msg`` (its numbers must be finite: checked here, not on receipt
    only)."""
    _check_finite(msg, "")
    return _ENCODER.encode(msg)


def _check_finite(obj: Any, path: str) -> None:
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise PayloadError("nonfinite", path or "value", obj, "a finite number")
    elif isinstance(obj, msgspec.Struct):
        for name in obj.__struct_fields__:
            _check_finite(getattr(obj, name), f"{path}.{name}" if path else name)
    elif isinstance(obj, tuple | list):
        for i, x in enumerate(obj):
            _check_finite(x, f"{path}.{i}")
    elif isinstance(obj, dict):
        for k, x in obj.items():
            _check_finite(x, f"{path}.{k}")


def decode(data: bytes, kind: type[M], fleet: str) -> M:
    """``data`` as a ``kind`` message of ``fleet`` (PayloadError naming what is wrong)."""
    dec = _DECODERS.get(kind)
    if dec is None:
        dec = _DECODERS[kind] = msgspec.msgpack.Decoder(kind)
    try:
        msg = dec.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        # a message of another schema may not even have this one's fields: say so
        try:
            head = _HEADER.decode(data)
        except msgspec.DecodeError:
            head = ()
        if head and isinstance(head[0], int) and head[0] != SCHEMA_VERSION:
            raise PayloadError(
                "version", "schema", head[0], f"{SCHEMA_VERSION} (this uavform's schema)"
            ) from None
        raise PayloadError("malformed", kind.__name__, _short(data), str(e)) from None
    if msg.schema != SCHEMA_VERSION:
        raise PayloadError("version", "schema", msg.schema, f"{SCHEMA_VERSION}")
    if msg.fleet != fleet:
        raise PayloadError("fleet", "fleet", msg.fleet, repr(fleet))
    _check_finite(msg, "")
    if getattr(msg, "seq", 0) < 0:
        raise PayloadError("malformed", "seq", msg.seq, "an integer >= 0")  # type: ignore[attr-defined]
    return msg


def _short(data: bytes) -> str:
    return data[:24].hex() + ("…" if len(data) > 24 else "")


def check_name(field: str, name: str) -> str:
    """A fleet or vehicle name usable in a key expression (InvalidValueError if not)."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise InvalidValueError(
            field, name, "1-64 characters of letters, digits, '_', '-', '.' (no '/', '*', '$')"
        )
    return name


def state_key(fleet: str, vehicle: str = "*") -> str:
    return f"uavform/{fleet}/{vehicle}/state"


def log_key(fleet: str, vehicle: str = "*") -> str:
    return f"uavform/{fleet}/{vehicle}/log"


def alive_key(fleet: str, vehicle: str = "*") -> str:
    return f"uavform/{fleet}/{vehicle}/alive"


def clock_key(fleet: str) -> str:
    return f"uavform/{fleet}/clock"


def formation_key(fleet: str) -> str:
    return f"uavform/{fleet}/formation"


def vehicle_of_key(key: str) -> str | None:
    """The vehicle chunk of ``uavform/<fleet>/<vehicle>/...`` (None if not that shape)."""
    parts = key.split("/")
    return parts[2] if len(parts) >= 4 and parts[0] == "uavform" else None


__all__ = [
    "SCHEMA_VERSION",
    "ClockMsg",
    "Command",
    "FormationMsg",
    "LogMsg",
    "PayloadError",
    "Plan",
    "StateMsg",
    "alive_key",
    "check_name",
    "clock_key",
    "decode",
    "encode",
    "formation_key",
    "log_key",
    "state_key",
    "vehicle_of_key",
]
