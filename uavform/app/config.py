"""Scenario configuration: TOML → validated :class:`uavform.scenario.Scenario`.

Every table is checked against the dataclass it becomes: unknown keys, missing keys,
wrong types and out-of-range values raise :class:`~uavform.errors.ConfigError` whose
``field`` is the dotted path (``formation.wing.setpoint.bearing_rad``).  ``--set`` overrides
address the same paths; vehicles and formation entries are addressed by vehicle id
(``vehicles.wing.autopilot.tau_turn_s=0.8``) or by index (``formation.0.controller.type=C3``).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from uavform.app.config_build import _convert, _join, build
from uavform.app.config_vehicles import LEAD_SPEED_STEP_MPS as LEAD_SPEED_STEP_MPS  # re-export
from uavform.app.config_vehicles import _hold_settings, _jsbsim_settings
from uavform.controllers import registry
from uavform.errors import ConfigError, InvalidValueError
from uavform.governor import GovernorSettings
from uavform.models import HoldingParams
from uavform.scenario import (
    AirframeModel,
    ArdupilotSpec,
    ControllerSpec,
    FollowerSpec,
    InitialSpec,
    MavlinkSpec,
    Scenario,
    ScheduleSegment,
    VehicleSpec,
)
from uavform.shaping import ShapingSettings
from uavform.supervision import SupervisorSettings
from uavform.types import FormationSetpoint, LeaderFrameOffset, VehicleKind, VehicleLimits

#: the bundled scenarios: package data of ``uavform`` (in a checkout, uavform/configs is a
#: symlink to the top-level configs/; a wheel holds the files themselves)
CONFIG_ROOT = Path(str(importlib.resources.files("uavform") / "configs"))

# ------------------------------------------------------------------------------------------
# scenario schema

_SCENARIO_KEYS = {
    "name", "description", "duration_s", "control_period_s", "integrator_substeps", "metrics_from_s"
}  # fmt: skip
_VEHICLE_KEYS = {
    "id", "kind", "initial", "limits", "autopilot", "schedule", "mavlink", "model", "jsbsim",
    "shaping", "ardupilot",
}  # fmt: skip
#: firmwares that fly each vehicle kind (an external ``mavlink`` vehicle)
_KIND_FIRMWARES = {
    VehicleKind.FIXED_WING: ("arduplane", "px4"),
    VehicleKind.UNICYCLE: ("ardurover", "arducopter", "px4"),
}
_FOLLOWER_KEYS = {
    "leader", "follower", "setpoint", "controller", "setpoint_changes", "fallback", "supervision",
    "successor",
}  # fmt: skip
_CONTROLLER_KEYS = {"type", "period_s", "settings", "hold", "governor"}
_TOP_KEYS = {"scenario", "vehicles", "formation", "zenoh", "wind"}
#: a run's log beyond this many rows is refused (log.csv ≈ 250 bytes a row: 5 GB); rows
#: are streamed to disk past uavform.app.outputs.IN_MEMORY_ROWS, so memory stays bounded
MAX_LOG_ROWS = 20_000_000
MAX_SUBSTEPS = 1000


def _check_keys(data: Mapping[str, Any], allowed: set[str], path: str) -> None:
    if not isinstance(data, Mapping):
        raise ConfigError(path, data, "a table")
    for key in data:
        if key not in allowed:
            raise ConfigError(
                _join(path, key), "(unknown key)", "one of " + ", ".join(sorted(allowed))
            )


def _require(data: Mapping[str, Any], key: str, path: str, what: str) -> Any:
    if key not in data:
        raise ConfigError(_join(path, key), "(missing)", f"a required key: {what}")
    return data[key]


def _setpoint(data: Any, path: str) -> FormationSetpoint | LeaderFrameOffset:
    if isinstance(data, Mapping) and ("forward_m" in data or "right_m" in data):
        return build(LeaderFrameOffset, data, path)
    return build(FormationSetpoint, data, path)


def _vehicle_path(i: int, v: Mapping[str, Any]) -> str:
    return f"vehicles.{v['id']}" if isinstance(v.get("id"), str) else f"vehicles.{i}"


def scenario_from_dict(data: Mapping[str, Any], base_dir: Path | None = None) -> Scenario:
    """Validate a parsed TOML document and build the scenario (``base_dir``: where the
    file was, for the paths it names — profiles)."""
    _check_keys(data, _TOP_KEYS, "")
    sc = _require(data, "scenario", "", "a [scenario] table")
    _check_keys(sc, _SCENARIO_KEYS, "scenario")
    name = _convert(str, _require(sc, "name", "scenario", "a string"), "scenario.name")
    duration = _convert(
        float, _require(sc, "duration_s", "scenario", "a number"), "scenario.duration_s"
    )
    dt = _convert(
        float, _require(sc, "control_period_s", "scenario", "a number"), "scenario.control_period_s"
    )
    if not dt > 0.0:
        raise ConfigError("scenario.control_period_s", dt, "> 0")
    if not duration >= dt:
        raise ConfigError("scenario.duration_s", duration, f">= control_period_s ({dt})")
    substeps = _convert(int, sc.get("integrator_substeps", 1), "scenario.integrator_substeps")
    if not 1 <= substeps <= MAX_SUBSTEPS:
        raise ConfigError(
            "scenario.integrator_substeps", substeps, f"an integer in [1, {MAX_SUBSTEPS}]"
        )

    raw_vehicles = _require(data, "vehicles", "", "an array of [[vehicles]] tables")
    if not isinstance(raw_vehicles, list) or not raw_vehicles:
        raise ConfigError("vehicles", raw_vehicles, "a non-empty array of [[vehicles]] tables")
    vehicles = []
    for i, v in enumerate(raw_vehicles):
        if not isinstance(v, Mapping):
            raise ConfigError(f"vehicles.{i}", v, "a [[vehicles]] table")
        path = _vehicle_path(i, v)  # by id where it has one, like formation entries
        _check_keys(v, _VEHICLE_KEYS, path)
        vid = _convert(str, _require(v, "id", path, "a string"), f"{path}.id")
        kind = _convert(VehicleKind, _require(v, "kind", path, "a kind"), f"{path}.kind")
        initial = build(InitialSpec, _require(v, "initial", path, "a table"), f"{path}.initial")
        limits = build(VehicleLimits, v.get("limits", {}), f"{path}.limits")
        default_ap = (
            {}
            if kind is VehicleKind.FIXED_WING
            else dict.fromkeys(("tau_speed_s", "tau_turn_s", "tau_alt_a_s", "tau_alt_b_s"), 0.0)
        )
        autopilot = build(HoldingParams, v.get("autopilot", default_ap), f"{path}.autopilot")
        raw_sched = v.get("schedule", [])
        if not isinstance(raw_sched, list):
            raise ConfigError(f"{path}.schedule", raw_sched, "an array of tables")
        sched = tuple(
            build(ScheduleSegment, s, f"{path}.schedule.{j}") for j, s in enumerate(raw_sched)
        )
        for j, seg in enumerate(sched):
            if abs(seg.turn_rate_rad_s) > limits.max_turn_rate_rad_s + 1e-12:
                raise ConfigError(
                    f"{path}.schedule.{j}.turn_rate_rad_s",
                    seg.turn_rate_rad_s,
                    f"within the vehicle's limit ±{limits.max_turn_rate_rad_s:g} rad/s "
                    f"({path}.limits.max_turn_rate_rad_s)",
                )
            if not (limits.min_speed_mps - 1e-12 <= seg.speed_mps <= limits.max_speed_mps + 1e-12):
                raise ConfigError(
                    f"{path}.schedule.{j}.speed_mps",
                    seg.speed_mps,
                    f"within the vehicle's limits [{limits.min_speed_mps:g}, "
                    f"{limits.max_speed_mps:g}] m/s",
                )
        times = [s.t_s for s in sched]
        if times != sorted(times) or (times and times[0] > 0.0):
            raise ConfigError(
                f"{path}.schedule", times, "segments in increasing t_s, the first at t_s = 0"
            )
        if not (limits.min_speed_mps <= initial.speed_mps <= limits.max_speed_mps):
            raise ConfigError(
                f"{path}.initial.speed_mps",
                initial.speed_mps,
                f"within limits [{limits.min_speed_mps}, {limits.max_speed_mps}]",
            )
        link = None
        if "mavlink" in v:
            link = build(MavlinkSpec, v["mavlink"], f"{path}.mavlink")
            if link.firmware not in _KIND_FIRMWARES[kind]:
                raise ConfigError(
                    f"{path}.mavlink.firmware",
                    link.firmware,
                    f"for kind {kind.value!r}: " + " | ".join(_KIND_FIRMWARES[kind]),
                )
        model = _convert(AirframeModel, v.get("model", "holding"), f"{path}.model")
        jsb = None
        if model is AirframeModel.JSBSIM:
            jsb = _jsbsim_settings(v, kind, initial, sched, data.get("wind"), i, path)
        elif "jsbsim" in v:
            raise ConfigError(f"{path}.jsbsim", v["jsbsim"], 'only with model = "jsbsim"')
        shaping = build(ShapingSettings, v.get("shaping", {}), f"{path}.shaping")
        ardupilot = None
        if "ardupilot" in v:
            ardupilot = build(ArdupilotSpec, v["ardupilot"], f"{path}.ardupilot")
            want = "arduplane" if kind is VehicleKind.FIXED_WING else "ardurover"
            if ardupilot.firmware != want:
                raise ConfigError(
                    f"{path}.ardupilot.firmware",
                    ardupilot.firmware,
                    f"{want!r} for kind {kind.value!r}",
                )
            if link is not None or model is AirframeModel.JSBSIM:
                raise ConfigError(
                    f"{path}.ardupilot", v["ardupilot"],
                    "alone: a vehicle is an ArduPilot SITL, an external `mavlink` autopilot or a "
                    "JSBSim aircraft, not two",
                )  # fmt: skip
        vehicles.append(
            VehicleSpec(
                vid, kind, initial, limits, autopilot, sched, link, model, jsb, shaping, ardupilot
            )
        )
    if "wind" in data and not any(v.model is AirframeModel.JSBSIM for v in vehicles):
        raise ConfigError(
            "wind", data["wind"], 'a [wind] only where some vehicle has model = "jsbsim"'
        )
    ids = [v.id for v in vehicles]
    if len(set(ids)) != len(ids):
        raise ConfigError("vehicles.id", ids, "unique vehicle ids")
    rows = (math.floor(duration / dt + 1e-9) + 1) * len(vehicles)
    if rows > MAX_LOG_ROWS:
        raise ConfigError(
            "scenario.duration_s",
            duration,
            f"a run of at most {MAX_LOG_ROWS:,} log rows (ticks × vehicles; this one has "
            f"{rows:,.0f}): shorten duration_s or raise control_period_s",
        )

    raw_form = data.get("formation", [])
    if not isinstance(raw_form, list):
        raise ConfigError("formation", raw_form, "an array of [[formation]] tables")
    followers = []
    for i, f in enumerate(raw_form):
        path = (
            f"formation.{f['follower']}"
            if isinstance(f, Mapping) and isinstance(f.get("follower"), str)
            else f"formation.{i}"
        )
        _check_keys(f, _FOLLOWER_KEYS, path)
        leader = _convert(str, _require(f, "leader", path, "a vehicle id"), f"{path}.leader")
        follower = _convert(str, _require(f, "follower", path, "a vehicle id"), f"{path}.follower")
        for role, vid in (("leader", leader), ("follower", follower)):
            if vid not in ids:
                raise ConfigError(f"{path}.{role}", vid, f"one of the vehicle ids {ids}")
        sp = _setpoint(_require(f, "setpoint", path, "a table"), f"{path}.setpoint")
        changes = []
        raw_changes = f.get("setpoint_changes", [])
        if not isinstance(raw_changes, list):
            raise ConfigError(f"{path}.setpoint_changes", raw_changes, "an array of tables")
        for j, ch in enumerate(raw_changes):
            cpath = f"{path}.setpoint_changes.{j}"
            if not isinstance(ch, Mapping) or "t_s" not in ch:
                raise ConfigError(f"{cpath}.t_s", "(missing)", "a required key: a number")
            t = _convert(float, ch["t_s"], f"{cpath}.t_s")
            rest = {k: val for k, val in ch.items() if k != "t_s"}
            changes.append((t, _setpoint(rest, cpath)))
        c = _require(f, "controller", path, "a table")
        cpath = f"{path}.controller"
        _check_keys(c, _CONTROLLER_KEYS, cpath)
        ctype = _convert(str, _require(c, "type", cpath, "a controller name"), f"{cpath}.type")
        _, settings_cls = registry.lookup(ctype, f"{cpath}.type")
        settings = build(settings_cls, c.get("settings", {}), f"{cpath}.settings")
        period = _convert(float, c.get("period_s", dt), f"{cpath}.period_s")
        hold = _hold_settings(c.get("hold", {}), f"{cpath}.hold", base_dir, period)
        governor = build(GovernorSettings, c.get("governor", {}), f"{cpath}.governor")
        fallback = None
        if "fallback" in f:
            fb, fpath = f["fallback"], f"{path}.fallback"
            if not isinstance(fb, Mapping):
                raise ConfigError(fpath, fb, "a table {type, settings}")
            _check_keys(fb, {"type", "settings"}, fpath)
            ftype = _convert(str, _require(fb, "type", fpath, "a controller name"), f"{fpath}.type")
            _, fsettings_cls = registry.lookup(ftype, f"{fpath}.type")
            fsettings = build(fsettings_cls, fb.get("settings", {}), f"{fpath}.settings")
            fallback = ControllerSpec(ftype, fsettings, period, hold, governor)
        supervision = (
            build(SupervisorSettings, f["supervision"], f"{path}.supervision")
            if "supervision" in f
            else None
        )
        successor = _convert(bool, f.get("successor", False), f"{path}.successor")
        primary = ControllerSpec(ctype, settings, period, hold, governor)
        if governor.enabled and not isinstance(sp, FormationSetpoint):
            raise ConfigError(
                f"{cpath}.governor.max_range_error_m",
                governor.max_range_error_m,
                "0 with a {forward_m, right_m} set point (the governor moves (l, η))",
            )
        followers.append(
            FollowerSpec(
                leader, follower, sp, primary, tuple(changes), fallback, supervision, successor
            )
        )
    follower_ids = {f.follower for f in followers}
    for v in vehicles:
        sh = v.shaping
        if v.id in follower_ids and (sh.enabled or sh.follower_accel_mps2 > 0.0):
            raise ConfigError(
                f"vehicles.{v.id}.shaping", dataclasses.asdict(sh),
                "absent on a follower: only a scripted vehicle's schedule is shaped",
            )  # fmt: skip
    for f in followers:
        if f.successor and f.leader in follower_ids:
            raise ConfigError(
                f"formation.{f.follower}.successor",
                True,
                "only for a follower of a scripted (root) vehicle: it flies that schedule",
            )
    try:
        return Scenario(
            name,
            _convert(str, sc.get("description", ""), "scenario.description"),
            duration,
            dt,
            substeps,
            tuple(vehicles),
            tuple(followers),
            _convert(float, sc.get("metrics_from_s", 0.0), "scenario.metrics_from_s"),
        )
    except ConfigError:
        raise
    except InvalidValueError as e:
        raise ConfigError(e.field, e.value, e.allowed) from None


# ------------------------------------------------------------------------------------------
# files and overrides


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=VALUE`` → (["a", "b", "c"], value); VALUE is read as a TOML value
    (number, string, boolean, array, inline table), else as a bare string."""
    if "=" not in text:
        raise ConfigError("--set", text, "KEY=VALUE with a dotted KEY")
    key, _, raw = text.partition("=")
    parts = [p for p in key.strip().split(".")]
    if not key.strip() or any(not p for p in parts):
        raise ConfigError("--set", text, "KEY=VALUE with a dotted KEY")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return parts, value


def apply_override(data: dict[str, Any], parts: list[str], value: Any) -> None:
    """Set ``data[parts...] = value``; list items are addressed by index or by id/follower."""
    node: Any = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[: depth + 1])
        if isinstance(node, list):
            idx = _list_index(node, part, where)
            if last:
                node[idx] = value
                return
            node = node[idx]
        elif isinstance(node, dict):
            if last:
                node[part] = value
                return
            if part not in node:
                node[part] = {}
            node = node[part]
        else:
            raise ConfigError(where, node, "a table or array to set a key in")


def _list_index(node: list[Any], part: str, where: str) -> int:
    """An array item by id (vehicles) / follower (formation) first, else by index."""
    for i, item in enumerate(node):
        if isinstance(item, dict) and part in (item.get("id"), item.get("follower")):
            return i
    if part.isdigit():
        idx = int(part)
        if idx > len(node):
            raise ConfigError(where, part, f"an index up to {len(node)} (= append)")
        if idx == len(node):
            node.append({})
        return idx
    names = [item.get("id") or item.get("follower") for item in node if isinstance(item, dict)]
    raise ConfigError(where, part, f"an index or one of {names}")


def load_dict(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError("CONFIG", str(p), f"a readable TOML file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(
            "CONFIG", str(p), f"a UTF-8 TOML file (invalid byte at offset {e.start})"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("CONFIG", str(p), f"valid TOML ({e})") from None


def load(path: str | Path, overrides: Iterable[str] = ()) -> Scenario:
    """Read a TOML scenario, apply ``KEY=VALUE`` overrides, validate."""
    data = load_dict(path)
    for text in overrides:
        parts, value = parse_override(text)
        apply_override(data, parts, value)
    return scenario_from_dict(data, Path(path).parent)


def zenoh_table(path: str | Path, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """The scenario file's ``[zenoh]`` table (``{}`` if none): the fleet name (``fleet``)
    and the session settings of ``bridges.zenoh.ZenohSettings`` (validated there — the core
    Scenario knows nothing of transports)."""
    data = load_dict(path)
    for text in overrides:
        parts, value = parse_override(text)
        apply_override(data, parts, value)
    table = data.get("zenoh", {})
    if not isinstance(table, Mapping):
        raise ConfigError("zenoh", table, "a [zenoh] table")
    return dict(table)


def bundled() -> dict[str, Path]:
    """Bundled scenarios: name (path below configs/ without .toml) → path."""
    return {
        str(p.relative_to(CONFIG_ROOT).with_suffix("")): p
        for p in sorted(CONFIG_ROOT.rglob("*.toml"))
        if "profiles" not in p.relative_to(CONFIG_ROOT).parts  # vehicle profiles, not scenarios
    }


def resolve(name_or_path: str) -> Path:
    """A config path, or the name of a bundled scenario (``thesis/ch4_c2_turns``, or
    just ``ch4_c2_turns``)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    found = bundled()
    if name_or_path in found:
        return found[name_or_path]
    matches = [v for k, v in found.items() if k.split("/")[-1] == name_or_path]
    if len(matches) == 1:
        return matches[0]
    raise ConfigError(
        "CONFIG", name_or_path, "an existing TOML file or a bundled scenario (see --list)"
    )
