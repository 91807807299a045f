"""The vehicle- and controller-level tables of a scenario that need more than a generic
build: a JSBSim vehicle's settings (validated against the aircraft before any simulation
time) and a hold mapping driven by a vehicle profile."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from uavform.app.config_build import _convert, build
from uavform.errors import ConfigError, InvalidValueError
from uavform.hold import HoldMappingSettings
from uavform.profile import LEAD_SPEED_STEP_MPS
from uavform.scenario import InitialSpec, ScheduleSegment
from uavform.types import VehicleKind


def _jsbsim_settings(
    v: Mapping[str, Any],
    kind: VehicleKind,
    initial: InitialSpec,
    sched: tuple[ScheduleSegment, ...],
    wind: Any,
    index: int,
    path: str,
) -> Any:
    """The validated JSBSim settings of a ``model = "jsbsim"`` vehicle (checked here, before
    any simulation time is spent: aircraft, gains, limits, wind, the initial flight)."""
    from sim.jsbsim import JsbsimSettings, Wind

    if kind is not VehicleKind.FIXED_WING:
        raise ConfigError(f"{path}.model", "jsbsim", 'kind = "fixed_wing" (a JSBSim aircraft)')
    settings = build(JsbsimSettings, v.get("jsbsim", {}), f"{path}.jsbsim", exclude=("wind",))
    if wind is not None:
        w = build(Wind, wind, "wind")
        # each aircraft meets its own turbulence: the seed is offset by the vehicle's index
        w = dataclasses.replace(w, seed=(w.seed + index) % 2**31)
        settings = dataclasses.replace(settings, wind=w)
    defaults, _, air = settings.resolved()
    if initial.speed_mps < air.min_airspeed_mps:
        raise ConfigError(
            f"{path}.initial.speed_mps",
            initial.speed_mps,
            f">= the {settings.aircraft}'s lowest hold speed {air.min_airspeed_mps:g} m/s "
            f"(stall {defaults.stall_speed_mps:g} m/s; {path}.jsbsim.limits.min_airspeed_mps)",
        )
    if initial.alt_m < 30.0:
        raise ConfigError(f"{path}.initial.alt_m", initial.alt_m, ">= 30 m above home (air start)")
    for j, seg in enumerate(sched):
        if seg.set_heading_rad is not None:
            raise ConfigError(
                f"{path}.schedule.{j}.set_heading_rad",
                seg.set_heading_rad,
                "absent: a JSBSim aircraft cannot be re-oriented instantly",
            )
    return settings


#: how a profile's two dead times become the mapping's (``hold.dead_times``)
DEAD_TIMES = ("longest", "per_channel")


def _hold_settings(
    raw: Any, path: str, base_dir: Path | None, period_s: float
) -> HoldMappingSettings:
    """A controller's hold mapping; ``profile = "FILE"`` (a `uavform identify` profile,
    relative to the scenario's directory) supplies the lead time constants, the dead times
    to compensate (``dead_times``: :data:`DEAD_TIMES`) and the speed-rate limits — keys
    given beside it override the profile."""
    if not isinstance(raw, Mapping) or "profile" not in raw:
        return build(HoldMappingSettings, raw, path)
    from uavform.profile import from_toml

    rest = {k: v for k, v in raw.items() if k not in ("profile", "dead_times")}
    dead_times = raw.get("dead_times", "longest")
    if dead_times not in DEAD_TIMES:
        raise ConfigError(f"{path}.dead_times", dead_times, " | ".join(DEAD_TIMES))
    ppath = f"{path}.profile"
    name = _convert(str, raw["profile"], ppath)
    file = Path(name) if base_dir is None else base_dir / name
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(ppath, name, f"a readable profile file ({e.strerror}: {file})") from None
    try:
        prof = from_toml(text)
    except InvalidValueError as e:
        raise ConfigError(f"{ppath}:{e.field}", e.value, e.allowed) from None
    sp, tr = prof.speed, prof.turn_rate
    # a rate-limited speed channel answers a small correction ΔV in about ΔV / a on top of
    # its lag: the lead uses that equivalent lag for a correction of LEAD_SPEED_STEP_MPS
    tau_v = sp.tau_s + sp.rate_lag_s(LEAD_SPEED_STEP_MPS)
    # a dead time under half a control period is not compensated (nothing to predict).
    # "longest": both channels predicted over the longer dead time; "per_channel": where
    # the speed channel's is the longer, over the turn channel's, the speed channel's
    # in-flight commands taken at its own (HoldMappingSettings.speed_dead_time_s)
    dead = max(sp.dead_time_s, tr.dead_time_s)
    dead = dead if dead >= 0.5 * period_s else 0.0
    turn_dead = tr.dead_time_s if tr.dead_time_s >= 0.5 * period_s else 0.0
    per_channel = (
        dead_times == "per_channel"
        and 0.0 < turn_dead < sp.dead_time_s
        and round(turn_dead / period_s) < round(sp.dead_time_s / period_s)
    )
    base: dict[str, Any] = {
        "tau_speed_s": tau_v,
        "tau_turn_s": tr.tau_s,
        "dead_time_s": turn_dead if per_channel else dead,
        "speed_dead_time_s": sp.dead_time_s if per_channel else 0.0,
    }
    if "dead_time_s" in rest and "speed_dead_time_s" not in rest:
        base["speed_dead_time_s"] = 0.0  # a dead time given beside the profile: for both
    if sp.rate_up_mps2 is not None:
        base["max_accel_mps2"] = sp.rate_up_mps2
        if sp.rate_ref_mps is not None:  # TECS's up rate: ∝ 1/V about the profile's speed
            base["accel_ref_mps"] = sp.rate_ref_mps
    if sp.rate_down_mps2 is not None:
        base["max_decel_mps2"] = sp.rate_down_mps2
    return build(HoldMappingSettings, {**base, **rest}, path)
