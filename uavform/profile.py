"""A vehicle profile: the identified holding-mode autopilot model (4.3) of one vehicle,
as pure data and TOML text (no file I/O, no clock: ``created_utc`` is passed in).

    format_version = 1
    vehicle = "J3Cub"
    source = "jsbsim:J3Cub"
    created_utc = "2025-06-01T12:00:00Z"
    trim_speed_mps = 22.0          # optional, as are min_speed_mps and max_speed_mps

    [speed]                        # V̇ = clip((k·V_c(t-d) - V)/τ_v, -rate_down, rate_up)
    tau_s = 2.1
    dead_time_s = 0.1
    gain = 1.0
    rate_up_mps2 = 1.5             # omitted: no limit identified (likewise every limit)
    rate_down_mps2 = 2.0
    rms_error_mps = 0.05
    # mode_freq_rad_s, mode_damping, mode_zero_gain: a TECS-like channel (SpeedModel);
    # rate_ref_mps: rate_up_mps2 holds at that speed, ∝ 1/V about it (TECS)

    [turn_rate]                    # ω̇ = (k·ω_c(t-d) - ω)/τ_ω, |ω| ≤ g·tan(bank_limit)/V
    tau_s = 0.6
    dead_time_s = 0.2
    gain = 0.75
    rms_error_rad_s = 0.004
    bank_limit_rad = 0.61

    [altitude]                     # ḧ = -ḣ/τ_ha - (h - h_ref)/τ_hb, h_ref slewing to h_c(t-d)
    tau_a_s = 1.0
    tau_b_s = 4.0
    dead_time_s = 0.0
    max_climb_rate_mps = 3.0
    max_sink_rate_mps = 4.0
    rms_error_m = 0.3

    [[speed_response]]             # optional: sine dwells (uavform.frequency_response)
    freq_hz = 0.45                 # one table per frequency, increasing
    gain = 2.9                     # |V/V_c|
    phase_rad = -1.17              # ∠(V/V_c)
    coherence = 0.97
    input_amplitude = 0.2          # the dwell's ±m/s

Every value is validated on construction; a bad, unknown or missing key raises
:class:`~uavform.errors.InvalidValueError` naming the dotted key (``speed.tau_s``).

A ground vehicle (a unicycle) has no ``[altitude]`` table: its profile's ``altitude`` is
None, and on a rover ``bank_limit_rad`` is the lateral-acceleration limit in the same form
(|ω| ≤ a_max / V with a_max = g·tan(bank_limit), ArduRover's ``ATC_TURN_MAX_G``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import tomli_w

from uavform.errors import InvalidValueError
from uavform.frequency_response import ResponsePoint
from uavform.identification import GRAVITY_MPS2, AltitudeFit, BankLimit, FirstOrderFit
from uavform.identification_tecs import EnergyModeFit
from uavform.models import HoldingParams
from uavform.types import VehicleLimits, require_finite

FORMAT_VERSION = 1
_NO_LIMIT = "> 0, or omitted (None): no limit identified"


def _check(obj: object, nonneg: tuple[str, ...] = (), limits: tuple[str, ...] = ()) -> None:
    require_finite(obj)
    for name in nonneg:
        if not getattr(obj, name) >= 0.0:
            raise InvalidValueError(name, getattr(obj, name), ">= 0")
    for name in limits:
        v = getattr(obj, name)
        if v is not None and not v > 0.0:
            raise InvalidValueError(name, v, _NO_LIMIT)


#: the speed correction the rate-limited channel's equivalent lag is taken for
#: (:meth:`SpeedModel.rate_lag_s`)
LEAD_SPEED_STEP_MPS = 1.0


@dataclass(frozen=True, slots=True, kw_only=True)
class SpeedModel:
    """The speed channel of (4.3): τ_v (0 = instant), dead time, gain, acceleration limits;
    with the three ``mode_*`` (all or none) a TECS-like channel instead: the command slews
    at the rates, then passes (k s²/ω² + 1)/((τ_v s + 1)(s²/ω² + 2ζ s/ω + 1))
    (:mod:`uavform.identification_tecs`; dead time 0, gain 1)."""

    tau_s: float
    dead_time_s: float
    gain: float
    rate_up_mps2: float | None = None
    rate_down_mps2: float | None = None
    rms_error_mps: float
    mode_freq_rad_s: float | None = None  # ω
    mode_damping: float | None = None  # ζ
    mode_zero_gain: float | None = None  # k
    #: the speed ``rate_up_mps2`` holds at, scaling as 1/V about it (TECS's up rate,
    #: :mod:`uavform.tecs`); None: constant rates
    rate_ref_mps: float | None = None

    def __post_init__(self) -> None:
        _check(
            self,
            ("tau_s", "dead_time_s", "rms_error_mps"),
            ("rate_up_mps2", "rate_down_mps2", "rate_ref_mps"),
        )
        if not self.gain > 0.0:
            raise InvalidValueError("gain", self.gain, "> 0")
        mode = (self.mode_freq_rad_s, self.mode_damping, self.mode_zero_gain)
        if self.has_mode:
            if not self.mode_freq_rad_s > 0.0:
                raise InvalidValueError("mode_freq_rad_s", self.mode_freq_rad_s, "> 0")
            if not 0.0 < self.mode_damping < 1.0:
                raise InvalidValueError("mode_damping", self.mode_damping, "within (0, 1)")
            if not self.mode_zero_gain >= 0.0:
                raise InvalidValueError("mode_zero_gain", self.mode_zero_gain, ">= 0")
            if self.rate_up_mps2 is None or self.rate_down_mps2 is None:
                missing = "rate_up_mps2" if self.rate_up_mps2 is None else "rate_down_mps2"
                raise InvalidValueError(missing, None, "a rate with the mode_* keys")
        elif any(x is not None for x in mode):
            names = ("mode_freq_rad_s", "mode_damping", "mode_zero_gain")
            missing = next(n for n, x in zip(names, mode, strict=True) if x is None)
            raise InvalidValueError(missing, None, "all three mode_* keys, or none")

    @property
    def has_mode(self) -> bool:
        """Whether this is the TECS-like channel (all three ``mode_*`` given)."""
        return None not in (self.mode_freq_rad_s, self.mode_damping, self.mode_zero_gain)

    def rate_lag_s(self, step_mps: float = LEAD_SPEED_STEP_MPS) -> float:
        """The lag a correction of ``step_mps`` takes on top of τ_v on this rate-limited
        channel, ΔV / the slower rate (0 without rate limits): what the hold mapping's lead
        takes for it when a profile drives the mapping (τ̂_v = τ_v + this)."""
        rates = [r for r in (self.rate_up_mps2, self.rate_down_mps2) if r is not None]
        return step_mps / min(rates) if rates else 0.0

    @classmethod
    def from_mode_fit(cls, fit: EnergyModeFit) -> SpeedModel:
        return cls(
            tau_s=fit.tau_s, dead_time_s=0.0, gain=1.0, rate_up_mps2=fit.rate_up,
            rate_down_mps2=fit.rate_down, rms_error_mps=fit.rms_error,
            mode_freq_rad_s=fit.freq_rad_s, mode_damping=fit.damping,
            mode_zero_gain=fit.zero_gain, rate_ref_mps=fit.rate_ref_mps or None,
        )  # fmt: skip

    @classmethod
    def from_fit(cls, fit: FirstOrderFit) -> SpeedModel:
        return cls(
            tau_s=fit.tau_s, dead_time_s=fit.dead_time_s, gain=fit.gain,
            rate_up_mps2=fit.rate_up, rate_down_mps2=fit.rate_down, rms_error_mps=fit.rms_error,
        )  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class TurnRateModel:
    """The turn-rate channel of (4.3): τ_ω (0 = instant), dead time, gain k_ω (steady
    ω = k_ω·ω_c, within (0, 2] as HoldingParams allows) and the bank limit."""

    tau_s: float
    dead_time_s: float
    gain: float
    rms_error_rad_s: float
    bank_limit_rad: float | None = None

    def __post_init__(self) -> None:
        _check(self, ("tau_s", "dead_time_s", "rms_error_rad_s"))
        if not 0.0 < self.gain <= 2.0:
            raise InvalidValueError("gain", self.gain, "within (0, 2]")
        b = self.bank_limit_rad
        if b is not None and not 0.0 < b < math.pi / 2:
            raise InvalidValueError("bank_limit_rad", b, "within (0, π/2), or omitted (None)")

    @classmethod
    def from_fit(cls, fit: FirstOrderFit, bank: BankLimit | None = None) -> TurnRateModel:
        return cls(
            tau_s=fit.tau_s, dead_time_s=fit.dead_time_s, gain=fit.gain,
            rms_error_rad_s=fit.rms_error, bank_limit_rad=bank and bank.bank_limit_rad,
        )  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class AltitudeModel:
    """The altitude channel of (4.3): τ_ha, τ_hb (both 0: h = h_c), dead time, and the
    climb/sink limits at which the autopilot slews its altitude reference."""

    tau_a_s: float
    tau_b_s: float
    dead_time_s: float
    max_climb_rate_mps: float | None = None
    max_sink_rate_mps: float | None = None
    rms_error_m: float

    def __post_init__(self) -> None:
        limits = ("max_climb_rate_mps", "max_sink_rate_mps")
        _check(self, ("tau_a_s", "tau_b_s", "dead_time_s", "rms_error_m"), limits)
        if (self.tau_a_s == 0.0) != (self.tau_b_s == 0.0):
            raise InvalidValueError("tau_a_s", self.tau_a_s, "both time constants > 0, or both 0")

    @classmethod
    def from_fit(cls, fit: AltitudeFit) -> AltitudeModel:
        return cls(
            tau_a_s=fit.tau_a_s, tau_b_s=fit.tau_b_s, dead_time_s=fit.dead_time_s,
            max_climb_rate_mps=fit.max_climb_rate_mps, max_sink_rate_mps=fit.max_sink_rate_mps,
            rms_error_m=fit.rms_error_m,
        )  # fmt: skip


_TABLES: dict[str, type] = {
    "speed": SpeedModel,
    "turn_rate": TurnRateModel,
    "altitude": AltitudeModel,
}
#: tables a profile may omit: [altitude] (a ground vehicle)
_OPTIONAL_TABLES = ("altitude",)
_STRINGS = ("vehicle", "source", "created_utc")
_SPEEDS = ("trim_speed_mps", "min_speed_mps", "max_speed_mps")


@dataclass(frozen=True, slots=True)
class VehicleProfile:
    """What step tests identified of one vehicle (``source``: how it was reached, e.g.
    "jsbsim:J3Cub", "mavlink:udpin:0.0.0.0:14550"; ``created_utc``: ISO 8601 in UTC)."""

    vehicle: str
    source: str
    created_utc: str
    speed: SpeedModel
    turn_rate: TurnRateModel
    altitude: AltitudeModel | None  # None: a ground vehicle (no altitude channel)
    trim_speed_mps: float | None = None
    min_speed_mps: float | None = None
    max_speed_mps: float | None = None
    #: the speed channel's measured frequency response (sine dwells about the trim,
    #: :mod:`uavform.frequency_response`), by increasing frequency; () = not measured
    speed_response: tuple[ResponsePoint, ...] = ()

    def __post_init__(self) -> None:
        for name in _STRINGS:
            v = getattr(self, name)
            if not isinstance(v, str) or not v.strip():
                raise InvalidValueError(name, v, "a non-empty string")
        try:
            when = datetime.fromisoformat(self.created_utc)
        except ValueError:
            when = None
        if when is None or when.utcoffset() is None or when.utcoffset().total_seconds() != 0:
            allowed = 'an ISO 8601 time in UTC, e.g. "2025-06-01T12:00:00Z"'
            raise InvalidValueError("created_utc", self.created_utc, allowed)
        for name, cls in _TABLES.items():
            if name in _OPTIONAL_TABLES and getattr(self, name) is None:
                continue
            if not isinstance(getattr(self, name), cls):
                raise InvalidValueError(name, getattr(self, name), f"a {cls.__name__}")
        require_finite(self)
        pts = self.speed_response
        if not isinstance(pts, tuple) or not all(isinstance(p, ResponsePoint) for p in pts):
            raise InvalidValueError("speed_response", pts, "a tuple of ResponsePoints")
        freqs = [p.freq_hz for p in pts]
        if freqs != sorted(set(freqs)):
            raise InvalidValueError("speed_response", freqs, "distinct, increasing freq_hz")
        for name in _SPEEDS:  # min_speed_mps of a ground vehicle may be 0 or below (reversing)
            v = getattr(self, name)
            if v is not None and not (v > 0.0 or name == "min_speed_mps"):
                raise InvalidValueError(name, v, "> 0, or omitted (None)")
        lo, hi, trim = self.min_speed_mps, self.max_speed_mps, self.trim_speed_mps
        if lo is not None and hi is not None and not hi > lo:
            raise InvalidValueError("max_speed_mps", hi, f"> min_speed_mps ({lo})")
        if trim is not None and not max(lo or 0.0, 0.0) <= trim <= (hi or math.inf):
            allowed = f"within [min_speed_mps, max_speed_mps] = [{lo}, {hi}]"
            raise InvalidValueError("trim_speed_mps", trim, allowed)

    def holding_params(self) -> HoldingParams:
        """The model (4.3) for the simulator and controllers.  HoldingParams has one dead
        time for speed and turn rate: the larger of the two; the speed gain, the rate limits
        and the altitude dead time have no place in it (see :meth:`vehicle_limits`); a
        ground vehicle's altitude constants are HoldingParams' defaults (unused)."""
        s, w, a = self.speed, self.turn_rate, self.altitude
        alt = {} if a is None else {"tau_alt_a_s": a.tau_a_s, "tau_alt_b_s": a.tau_b_s}
        return HoldingParams(
            tau_speed_s=s.tau_s, tau_turn_s=w.tau_s,
            dead_time_s=max(s.dead_time_s, w.dead_time_s), turn_rate_gain=w.gain, **alt,
        )  # fmt: skip

    def max_turn_rate_rad_s(self, speed_mps: float) -> float:
        """The bank-limited turn rate g·tan(φ_max)/V at ``speed_mps`` (inf: no bank limit
        identified)."""
        if not speed_mps > 0.0 or not math.isfinite(speed_mps):
            raise InvalidValueError("speed_mps", speed_mps, "a finite number > 0")
        b = self.turn_rate.bank_limit_rad
        return math.inf if b is None else GRAVITY_MPS2 * math.tan(b) / speed_mps

    def vehicle_limits(self, base: VehicleLimits | None = None) -> VehicleLimits:
        """``base`` (default VehicleLimits()) with the speed range and climb/sink limits of
        the profile where it has them."""
        base = VehicleLimits() if base is None else base
        a = self.altitude
        known = {
            "min_speed_mps": self.min_speed_mps,
            "max_speed_mps": self.max_speed_mps,
            "max_climb_rate_mps": None if a is None else a.max_climb_rate_mps,
            "max_sink_rate_mps": None if a is None else a.max_sink_rate_mps,
        }
        return dataclasses.replace(base, **{k: v for k, v in known.items() if v is not None})


def to_dict(profile: VehicleProfile) -> dict[str, Any]:
    """The profile as the nested dict of its TOML form (None values omitted)."""
    out: dict[str, Any] = {"format_version": FORMAT_VERSION}
    for f in dataclasses.fields(profile):
        v = getattr(profile, f.name)
        if dataclasses.is_dataclass(v):
            v = {k: x for k, x in dataclasses.asdict(v).items() if x is not None}
        elif f.name == "speed_response":  # an array of tables; none: omitted
            v = [dataclasses.asdict(p) for p in v] or None
        if v is not None:
            out[f.name] = v
    return out


def to_toml(profile: VehicleProfile) -> str:
    """The profile as TOML text (module docstring)."""
    return tomli_w.dumps(to_dict(profile))


def _number(key: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InvalidValueError(key, v, "a number")
    return float(v)


def _keys(table: Mapping[str, Any], known: tuple[str, ...], prefix: str = "") -> None:
    for key in table:
        if key not in known:
            raise InvalidValueError(
                f"{prefix}{key}", table[key], f"a known key: {', '.join(known)}"
            )


def _table(name: str, cls: type, table: object) -> Any:
    if not isinstance(table, Mapping):
        raise InvalidValueError(name, table, f"a table [{name}]")
    fields = dataclasses.fields(cls)
    _keys(table, tuple(f.name for f in fields), f"{name}.")
    kw = {}
    for f in fields:
        key = f"{name}.{f.name}"
        if f.name in table:
            kw[f.name] = _number(key, table[f.name])
        elif f.default is dataclasses.MISSING:
            raise InvalidValueError(key, "missing", "a number (required key)")
    try:
        return cls(**kw)
    except InvalidValueError as err:
        raise err.at(name) from None


def from_dict(data: Mapping[str, Any]) -> VehicleProfile:
    """A profile from the nested dict of its TOML form; errors name the dotted key."""
    if not isinstance(data, Mapping):
        raise InvalidValueError("profile", data, "a table of keys")
    _keys(data, ("format_version", *_STRINGS, *_SPEEDS, *_TABLES, "speed_response"))
    version = data.get("format_version", FORMAT_VERSION)
    if isinstance(version, bool) or version != FORMAT_VERSION:
        raise InvalidValueError("format_version", version, f"{FORMAT_VERSION} (or omitted)")
    kw: dict[str, Any] = {}
    for key in _STRINGS:
        if key not in data:
            raise InvalidValueError(key, "missing", "a string (required key)")
        if not isinstance(data[key], str):
            raise InvalidValueError(key, data[key], "a string (in quotes)")
        kw[key] = data[key]
    for key, cls in _TABLES.items():
        if key not in data:
            if key in _OPTIONAL_TABLES:
                kw[key] = None
                continue
            raise InvalidValueError(key, "missing", f"a table [{key}] (required)")
        kw[key] = _table(key, cls, data[key])
    for key in _SPEEDS:
        if key in data:
            kw[key] = _number(key, data[key])
    if "speed_response" in data:
        pts = data["speed_response"]
        if not isinstance(pts, list):
            raise InvalidValueError("speed_response", pts, "an array of tables [[speed_response]]")
        kw["speed_response"] = tuple(
            _table(f"speed_response.{i}", ResponsePoint, p) for i, p in enumerate(pts)
        )
    return VehicleProfile(**kw)


def from_toml(text: str) -> VehicleProfile:
    """A profile from TOML text (:func:`to_toml`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InvalidValueError("toml", str(err), "valid TOML text") from None
    return from_dict(data)
