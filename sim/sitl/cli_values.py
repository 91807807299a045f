"""``uavform sitl``'s argument values: numbers and tuples naming their option, and the
vehicles' physical settings (--initial, --limits, --time-constants, --roll-limit-deg,
--speed-resonance)."""

from __future__ import annotations

import argparse
import math

from sim.sitl.config import PlantParams
from sim.vehicle import InitialState
from uavform.errors import InvalidValueError
from uavform.models import HoldingParams
from uavform.types import VehicleLimits


def num(name: str, text: str, allowed: str, *, integer: bool = False) -> float:
    """``text`` as a finite number (an integer with ``integer``); else bad input naming
    option ``name`` and what is ``allowed``."""
    try:
        v = int(text) if integer else float(text)
    except (TypeError, ValueError):
        raise InvalidValueError(name, text, allowed) from None
    if not math.isfinite(v):
        raise InvalidValueError(name, text, allowed)
    return v


def tuple_of(
    name: str, text: str | None, n_min: int, n_max: int, allowed: str
) -> list[float] | None:
    """``text`` as ``n_min``-``n_max`` comma-separated numbers (None: not given)."""
    if text is None:
        return None
    parts = str(text).split(",")
    if not n_min <= len(parts) <= n_max:
        raise InvalidValueError(name, text, allowed)
    try:
        return [num(name, p, allowed) for p in parts]
    except InvalidValueError:
        raise InvalidValueError(name, text, allowed) from None


def _physical(name: str, text: str, allowed: str, cls: type, values: list[float]):
    try:
        return cls(*values)
    except InvalidValueError as exc:
        raise InvalidValueError(name, text, f"{allowed} ({exc.field}: {exc.allowed})") from None


def parse_physical(args: argparse.Namespace):
    """(initial, limits, params, plant) from --initial, --limits, --time-constants,
    --roll-limit-deg (None where not given)."""
    initial = limits = params = plant = None
    allowed = "N,E,ALT,HEADING,SPEED[,TURN] numbers (m, m, m, rad, m/s, rad/s)"
    vals = tuple_of("--initial", getattr(args, "initial", None), 5, 6, allowed)
    if vals is not None:
        initial = _physical("--initial", args.initial, allowed, InitialState, vals)
    allowed = "MINV,MAXV,MAXW[,CLIMB,SINK] numbers, MAXV > MINV, the others > 0"
    vals = tuple_of("--limits", getattr(args, "limits", None), 3, 5, allowed)
    if vals is not None:
        limits = _physical("--limits", args.limits, allowed, VehicleLimits, vals)
    allowed = "TV,TW,THA,THB seconds >= 0 (THA, THB both > 0 or both 0)"
    vals = tuple_of("--time-constants", getattr(args, "time_constants", None), 4, 4, allowed)
    if vals is not None:
        params = _physical("--time-constants", args.time_constants, allowed, HoldingParams, vals)
    kw: dict[str, float] = {}
    text = getattr(args, "roll_limit_deg", None)
    if text is not None:
        allowed = "a bank limit in (0, 80) degrees"
        deg = num("--roll-limit-deg", text, allowed)
        if not 0.0 < deg < 80.0:
            raise InvalidValueError("--roll-limit-deg", text, allowed)
        kw["roll_limit_rad"] = math.radians(deg)
    allowed = "W,ZETA: a frequency > 0 rad/s and a damping within (0, 1)"
    vals = tuple_of("--speed-resonance", getattr(args, "speed_resonance", None), 2, 2, allowed)
    if vals is not None:
        if not (vals[0] > 0.0 and 0.0 < vals[1] < 1.0):
            raise InvalidValueError("--speed-resonance", args.speed_resonance, allowed)
        kw |= dict(speed_resonance_freq_rad_s=vals[0], speed_resonance_damping=vals[1])
    if kw:
        plant = PlantParams(**kw)
    return initial, limits, params, plant
