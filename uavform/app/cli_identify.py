"""``uavform identify CONFIG --vehicle ID [--out DIR] [--set KEY=VALUE ...] [--hold-s S]
[--quiet]``: step-test one vehicle of a scenario in lockstep (the first-order model or a
JSBSim aircraft), fit its holding-mode model (4.3) and write ``profile.toml``,
``steps.csv`` and ``identify.png`` (:mod:`uavform.app.identify`).  A unicycle (a rover) is
tested without altitude steps, about its initial speed or, from rest, the middle of its
forward speed range (:func:`trim_speed_mps`).

Over MAVLink (:mod:`uavform.app.identify_mavlink`): ``--via mavlink [--clock
stepped|realtime] [--speedup S] [--realistic|--ideal]`` spawns our SITL of the vehicle (as
``simulate --via mavlink`` would) and identifies it, on the stepped clock by default;
``--mavlink URL [--firmware arduplane|ardurover] [--trim current|initial] [--safe-mode MODE]`` (or
the vehicle's ``mavlink`` table) identifies an external autopilot already armed in GUIDED,
in real time, about its current speed and altitude.  A MAVLink test that stops (link
lost, GUIDED left, a command rejected: exit 1; Ctrl-C 130, SIGTERM 143) writes the samples
recorded so far (``steps.csv``) and why (``stopped.txt``), no profile; a lockstep test
that stops writes nothing.

Sine dwells: ``--sine-dwells [--dwell-amplitude-mps A] [--dwell-freqs-hz "0.1,0.3,0.5"]``
flies, after the steps, a sine speed command V_trim + A·sin(2πf(t − t₀)) about the trim at
each frequency (:class:`~uavform.step_plan.SineDwellPlan`; default A 0.2 m/s, the
frequencies :data:`~uavform.step_plan.DEFAULT_DWELL_FREQS_HZ`), puts the measured speed /
speed command per frequency in the profile's ``[[speed_response]]``, prints them beside
the identified model's G(j2πf) and writes ``frequency_response.csv`` and
``frequency_response.png`` (a Bode plot).  Without ``--sine-dwells`` nothing changes."""

from __future__ import annotations

import argparse
import math
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uavform.app.cli_support import EXIT_OK, Progress, parse_speedup
from uavform.app.identify import (
    IdentifyPlan,
    LockstepIdentifyClock,
    PlanSettings,
    Samples,
    identify_vehicle,
)
from uavform.app.outputs import OutputDir
from uavform.app.runner import make_vehicle
from uavform.app.signals import Terminated
from uavform.errors import InvalidValueError, LinkError, UavformError
from uavform.scenario import AirframeModel, MavlinkSpec, Scenario, VehicleSpec
from uavform.step_plan import DEFAULT_DWELL_AMPLITUDE_MPS, DEFAULT_DWELL_FREQS_HZ
from uavform.types import HoldCommand, VehicleKind

HOLD_S_RANGE = (5.0, 300.0)
TRIMS = ("current", "initial")
#: the options of a MAVLink test, and which of them only an external / a spawned one takes
_MAVLINK_OPTS = ("mavlink", "firmware", "sysid", "clock", "speedup", "ideal", "home",
                 "safe_mode", "trim")  # fmt: skip
_EXTERNAL_ONLY = ("firmware", "sysid", "safe_mode", "trim")
_SPAWNED_ONLY = ("ideal",)
#: the plan's fields the step and sine-dwell options set
_PLAN_NAMES = {
    "amplitude_mps": "--dwell-amplitude-mps",
    "freqs_hz": "--dwell-freqs-hz",
    "speed_step_mps": "--speed-step-mps",
    "margin": "--step-margin",
}


def _hold_s(text: str | None) -> float:
    lo, hi = HOLD_S_RANGE
    try:
        x = PlanSettings().hold_s if text is None else float(text)
    except ValueError:
        x = math.nan
    if not lo <= x <= hi:
        raise InvalidValueError("--hold-s", text, f"a number of seconds in [{lo:g}, {hi:g}]")
    return x


def _steps(args: argparse.Namespace) -> dict[str, Any]:
    """The PlanSettings fields of ``--speed-step-mps`` and ``--step-margin`` (checked with
    the plan, :class:`~uavform.step_plan.StepPlan`)."""
    out: dict[str, Any] = {}
    for opt, key, text, allowed in (
        ("--speed-step-mps", "speed_step_mps", args.speed_step_mps, "a speed step in m/s > 0"),
        ("--step-margin", "margin", args.step_margin, "a fraction within (0, 1)"),
    ):
        if text is None:
            continue
        try:
            out[key] = float(text)
        except ValueError:
            raise InvalidValueError(opt, text, allowed) from None
    return out


def _dwells(args: argparse.Namespace) -> dict[str, Any]:
    """The PlanSettings fields of ``--sine-dwells`` (none without it); their bounds are
    checked with the plan (:class:`~uavform.step_plan.SineDwellPlan`)."""
    amp, freqs = args.dwell_amplitude_mps, args.dwell_freqs_hz
    if not args.sine_dwells:
        for opt, v in (("--dwell-amplitude-mps", amp), ("--dwell-freqs-hz", freqs)):
            if v is not None:
                raise InvalidValueError(opt, v, "only with --sine-dwells")
        return {}
    out: dict[str, Any] = {"dwell_amplitude_mps": DEFAULT_DWELL_AMPLITUDE_MPS}
    if amp is not None:
        try:
            out["dwell_amplitude_mps"] = float(amp)
        except ValueError:
            raise InvalidValueError("--dwell-amplitude-mps", amp, "a speed in m/s") from None
    if freqs is not None:
        try:
            out["dwell_freqs_hz"] = tuple(float(x) for x in freqs.split(","))
        except ValueError:
            allowed = 'comma-separated frequencies in Hz, e.g. "0.1,0.3,0.5"'
            raise InvalidValueError("--dwell-freqs-hz", freqs, allowed) from None
    return out


def _opt(name: str, args: argparse.Namespace) -> str:
    if name == "ideal":
        return "--ideal" if args.ideal else "--realistic"
    return "--" + name.replace("_", "-")


def _given(args: argparse.Namespace, names: tuple[str, ...]) -> list[str]:
    return [_opt(n, args) for n in names if getattr(args, n, None) is not None]


def trim_speed_mps(spec: VehicleSpec, speed_mps: float | None = None) -> float:
    """The speed the step test flies about: ``speed_mps`` (default: the vehicle's initial
    speed), or for a ground vehicle at rest (or outside its speed range) the middle of its
    forward speed range (a rover that steers cannot turn at 0 m/s)."""
    lim = spec.limits
    v = spec.initial.speed_mps if speed_mps is None else speed_mps
    if spec.kind is VehicleKind.FIXED_WING or (
        lim.min_speed_mps < v < lim.max_speed_mps and v != 0.0
    ):
        return v
    return 0.5 * (max(lim.min_speed_mps, 0.0) + lim.max_speed_mps)


def _check_plan(
    trim: HoldCommand,
    spec: VehicleSpec,
    settings: PlanSettings,
    names: dict[str, str],
    dt_s: float,
) -> IdentifyPlan:
    """The plan about ``trim``; a bad one names the option or field (``names``) at fault."""
    names = {**_PLAN_NAMES, **names}
    try:  # the plan is checked before anything is created or flown
        return settings.identify_plan(trim, spec.limits, dt_s)
    except InvalidValueError as e:
        raise InvalidValueError(names.get(e.field, "--hold-s"), e.value, e.allowed) from None


def _cmd_identify(args: argparse.Namespace) -> int:
    from uavform.app import config

    hold_s = _hold_s(args.hold_s)
    steps, dwells = _steps(args), _dwells(args)
    via = args.via or ("mavlink" if args.mavlink is not None else "lockstep")
    if via == "lockstep":
        for opt in _given(args, _MAVLINK_OPTS):
            raise InvalidValueError(opt, "set", "only with --via mavlink or --mavlink URL")
    scenario = config.load(config.resolve(args.config), args.set or ())
    ids = [v.id for v in scenario.vehicles]
    if args.vehicle not in ids:
        allowed = "a vehicle of the scenario: " + ", ".join(ids)
        raise InvalidValueError("--vehicle", args.vehicle, allowed)
    spec = scenario.vehicle(args.vehicle)
    at = f"vehicles.{spec.id}.initial"
    trim = HoldCommand(trim_speed_mps(spec), 0.0, spec.initial.alt_m)
    settings = PlanSettings(hold_s=hold_s, altitude=spec.kind is VehicleKind.FIXED_WING,
                            **steps, **dwells)  # fmt: skip
    config_names = {"trim.speed_mps": f"{at}.speed_mps", "trim.alt_m": f"{at}.alt_m"}
    if via == "mavlink":
        return _identify_mavlink(args, scenario, spec, settings, trim, config_names)
    plan = _check_plan(trim, spec, settings, config_names, scenario.dt_s)
    jsbsim = spec.model is AirframeModel.JSBSIM
    source = f"jsbsim:{spec.jsbsim.aircraft}" if jsbsim else "model:holding"
    out = OutputDir(args.out if args.out is not None else _default_out(scenario, spec))
    progress = Progress(f"identify {spec.id}", enabled=not args.quiet)
    with out:
        vehicle = make_vehicle(spec, scenario.dt_s, scenario.substeps)
        t0 = time.perf_counter()
        result = identify_vehicle(
            vehicle, scenario.dt_s, trim, spec.limits, settings, LockstepIdentifyClock(vehicle),
            name=spec.id, source=source, progress=_segment_notes(progress, plan),
            note=progress.note, created_utc=_now_utc(),
        )  # fmt: skip
        progress.note(
            f"{result.plan.duration_s:.0f} s of flight in {time.perf_counter() - t0:.1f} s; "
            "writing profile.toml, steps.csv, identify.png"
        )
        _write_result(result, out, f"{scenario.name}: {spec.id} ({source})")
    return EXIT_OK


def _default_out(scenario: Scenario, spec: VehicleSpec, suffix: str = "") -> Path:
    return Path("runs") / f"{scenario.name}-identify-{spec.id}{suffix}"


def _now_utc() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _segment_notes(progress: Progress, plan: IdentifyPlan):
    n = len(plan.segments)

    def step(i: int, seg) -> None:
        progress.note(f"[{i + 1}/{n}] t = {seg.t_start_s:.1f} s: {seg.label}")

    return step


def _write_result(result: Any, out: OutputDir, title: str) -> Path:
    from uavform.app.identify_outputs import (
        describe,
        describe_response,
        write_plot,
        write_profile,
        write_response,
        write_response_plot,
        write_steps,
    )

    assert out.tmp is not None
    write_profile(result, out.tmp / "profile.toml")
    write_steps(result, out.tmp / "steps.csv")
    write_plot(result, out.tmp / "identify.png", title)
    if result.profile.speed_response:
        write_response(result, out.tmp / "frequency_response.csv")
        write_response_plot(result, out.tmp / "frequency_response.png", title)
    path = out.commit()
    print(describe(result))
    if result.profile.speed_response:
        print(describe_response(result))
    print(f"  written to {path}")
    return path


# ------------------------------------------------------------------------------------------
# over MAVLink


def _external(args: argparse.Namespace, spec: VehicleSpec) -> MavlinkSpec | None:
    """The external autopilot to identify (``--mavlink``, else the vehicle's ``mavlink``
    table), or None: our SITL is spawned."""
    if args.mavlink is None:
        if spec.mavlink is not None:
            for opt in _given(args, ("firmware", "sysid")):
                raise InvalidValueError(opt, "set", "only with --mavlink URL")
        external = spec.mavlink
    else:
        sysid = None
        if args.sysid is not None:
            try:
                sysid = int(args.sysid)
            except ValueError:
                raise InvalidValueError("--sysid", args.sysid, "an integer in [1, 255]") from None
        try:
            default = "arduplane" if spec.kind is VehicleKind.FIXED_WING else "ardurover"
            external = MavlinkSpec(args.mavlink, args.firmware or default, sysid)
        except InvalidValueError as e:
            names = {"url": "--mavlink", "firmware": "--firmware", "sysid": "--sysid"}
            raise InvalidValueError(names.get(e.field, "--mavlink"), e.value, e.allowed) from None
    if external is None:
        for opt in _given(args, _EXTERNAL_ONLY):
            raise InvalidValueError(opt, "set", "only with an external autopilot (--mavlink URL)")
        return None
    for opt in _given(args, _SPAWNED_ONLY):
        raise InvalidValueError(opt, "set", "only for our spawned SITL (not with --mavlink)")
    want = "arduplane" if spec.kind is VehicleKind.FIXED_WING else "ardurover"
    if external.firmware != want:
        where = "--firmware" if args.mavlink is not None else f"vehicles.{spec.id}.mavlink.firmware"
        raise InvalidValueError(
            where, external.firmware, f"{want} (vehicle {spec.id} is {spec.kind.value})"
        )
    return external


def _identify_mavlink(
    args: argparse.Namespace,
    scenario: Scenario,
    spec: VehicleSpec,
    settings: PlanSettings,
    trim: HoldCommand,
    config_names: dict[str, str],
) -> int:
    from uavform.app.identify_mavlink import MavlinkSession
    from uavform.app.mavlink_run import MavlinkRunOptions, effective_scenario, parse_home

    external = _external(args, spec)
    options = MavlinkRunOptions(
        speedup=parse_speedup(args.speedup),
        realistic=not args.ideal,
        home=parse_home(args.home),
        clock=args.clock or ("realtime" if external is not None or spec.ardupilot else "stepped"),
        safe_mode=args.safe_mode or "loiter",
    )
    by_current = external is not None and (args.trim or "current") == "current"
    eff, period_note = effective_scenario(scenario)
    dt = eff.dt_s
    if not by_current:
        _check_plan(trim, spec, settings, config_names, dt)
    progress = Progress(f"identify {spec.id}", enabled=not args.quiet)
    session = MavlinkSession(spec, dt, options, external, progress.note)  # checks, no I/O
    out = OutputDir(args.out if args.out is not None else _default_out(scenario, spec, "-mavlink"))
    if period_note:
        progress.note(period_note)
    rows: list[tuple[float, ...]] = []
    plan: IdentifyPlan | None = None
    with out:
        try:
            with session:
                state = session.open()
                names = config_names
                if by_current:  # about what it flies now (0.1 m/s, 1 m); a rover at rest
                    speed = trim_speed_mps(spec, round(state.speed_mps, 1))
                    trim = HoldCommand(speed, 0.0, float(round(state.alt_m)))
                    names = {"trim.speed_mps": "--trim", "trim.alt_m": "--trim"}
                plan = _check_plan(trim, spec, settings, names, dt)
                clock = session.engage(trim)
                progress.note(
                    f"{session.source}, {clock.name} clock, control period {dt:g} s, speed-up "
                    f"{options.speedup:g}; trim {trim.speed_mps:g} m/s at {trim.alt_m:g} m; "
                    f"{plan.duration_s:.0f} s of flight"
                )
                t0 = time.perf_counter()
                assert session.vehicle is not None
                result = identify_vehicle(
                    session.vehicle, dt, trim, spec.limits, settings, clock,
                    name=spec.id, source=session.source, created_utc=_now_utc(),
                    progress=_segment_notes(progress, plan), note=progress.note, rows=rows,
                )  # fmt: skip
                stats = clock.stats()
            progress.note(
                f"{result.plan.duration_s:.0f} s of flight (vehicle time) in "
                f"{time.perf_counter() - t0:.1f} s wall, {stats['ticks']} ticks, "
                f"{stats['missed_ticks']} missed; writing profile.toml, steps.csv, identify.png"
            )
        except (UavformError, KeyboardInterrupt) as e:
            if isinstance(e, InvalidValueError) or not rows or plan is None:
                raise
            _stopped(e, rows, plan, out, progress)
        _write_result(result, out, f"{scenario.name}: {spec.id} ({session.source})")
    return EXIT_OK


class _Partial:
    """What :func:`~uavform.app.identify_outputs.write_steps` reads of a result."""

    def __init__(self, rows: list[tuple[float, ...]], plan: IdentifyPlan) -> None:
        self.samples = Samples.of(rows)
        self.plan = plan


def _stopped(
    e: BaseException,
    rows: list[tuple[float, ...]],
    plan: IdentifyPlan,
    out: OutputDir,
    progress: Progress,
) -> None:
    """Write the samples of a test that stopped (steps.csv, stopped.txt) and raise on: a
    LinkError as one line that says where they are."""
    from uavform.app.identify_outputs import write_steps

    assert out.tmp is not None
    why = (
        "terminated" if isinstance(e, Terminated)
        else "interrupted" if isinstance(e, KeyboardInterrupt)
        else " ".join(str(e).split())
    )  # fmt: skip
    partial = _Partial(rows, plan)
    write_steps(partial, out.tmp / "steps.csv")  # type: ignore[arg-type]
    (out.tmp / "stopped.txt").write_text(f"{why}\n", encoding="utf-8")
    path = out.commit()
    t = float(partial.samples.t_s[-1])
    note = (
        f"the {len(rows)} samples recorded ({t:.1f} of {plan.duration_s:.0f} s) are in "
        f"{path / 'steps.csv'}; no profile"
    )
    if isinstance(e, LinkError):
        raise LinkError(f"{why}; {note}") from e
    progress.note(f"{why}: {note}")
    raise e


def add_identify_command(sub: argparse._SubParsersAction) -> None:
    i = sub.add_parser(
        "identify", help="step-test a vehicle, fit its holding-mode model, write its profile"
    )
    i.add_argument("config", help="scenario TOML file or bundled name")
    i.add_argument(
        "--vehicle", required=True, help="id of the vehicle to test (fixed_wing or unicycle)"
    )
    i.add_argument("--out", help="output directory (default runs/<scenario>-identify-<id>)")
    i.add_argument(
        "--set", action="append", metavar="KEY=VALUE",
        help="override a config field by dotted path (repeatable)",
    )  # fmt: skip
    i.add_argument(
        "--hold-s", default=None,
        help=f"seconds each step is held (default {PlanSettings().hold_s:g}, "
        f"{HOLD_S_RANGE[0]:g}-{HOLD_S_RANGE[1]:g})",
    )  # fmt: skip
    i.add_argument(
        "--speed-step-mps", default=None, metavar="S",
        help=f"the speed steps' size (default {PlanSettings().speed_step_mps:g} m/s; at most "
        "the margin of the room to the speed limits)",
    )  # fmt: skip
    i.add_argument(
        "--step-margin", default=None, metavar="M",
        help=f"the fraction of the room from the trim to each limit a step may use (default "
        f"{PlanSettings().margin:g}; a rover's 1 m/s at 0-5 m/s is too small to show "
        "ATC_ACCEL_MAX's slope: 0.8)",
    )  # fmt: skip
    i.add_argument("--quiet", action="store_true", help="no progress output")
    d = i.add_argument_group("sine dwells of the speed channel (its frequency response)")
    d.add_argument(
        "--sine-dwells", action="store_true",
        help="after the steps, a sine speed command about the trim at each frequency; the "
        "profile gets [[speed_response]], frequency_response.csv/.png are written",
    )  # fmt: skip
    d.add_argument(
        "--dwell-amplitude-mps", default=None, metavar="A",
        help=f"the sine's ±amplitude (default {DEFAULT_DWELL_AMPLITUDE_MPS:g} m/s; trim ± A "
        "within the plan's margin of the speed limits)",
    )  # fmt: skip
    d.add_argument(
        "--dwell-freqs-hz", default=None, metavar="F1,F2,...",
        help="the dwells' frequencies (default "
        + ",".join(f"{f:g}" for f in DEFAULT_DWELL_FREQS_HZ)
        + "; each below 1/(8·control period))",
    )  # fmt: skip
    i.add_argument(
        "--via", default=None, choices=("lockstep", "mavlink"),
        help="lockstep (default): in-process; mavlink: our SITL of the vehicle over MAVLink",
    )  # fmt: skip
    m = i.add_argument_group("over MAVLink (--via mavlink, or --mavlink URL)")
    m.add_argument(
        "--mavlink", default=None, metavar="URL",
        help="an external autopilot already armed in GUIDED (pymavlink URL, e.g. "
        "udpin:0.0.0.0:14550); identified in real time",
    )  # fmt: skip
    m.add_argument("--firmware", default=None, choices=("arduplane", "ardurover"),
                   help="with --mavlink: its firmware (default: arduplane for a fixed_wing "
                   "vehicle, ardurover for a unicycle)")  # fmt: skip
    m.add_argument("--sysid", default=None, help="with --mavlink: its system id (default: first)")
    m.add_argument(
        "--clock", default=None, choices=("stepped", "realtime"),
        help="stepped (default for our SITL): one control period of vehicle time per tick; "
        "realtime (default, and the only one, for --mavlink): paced by the vehicle's clock",
    )  # fmt: skip
    m.add_argument("--speedup", default=None, help="real-time factor of the vehicle (default 1)")
    plant = m.add_mutually_exclusive_group()
    plant.add_argument("--realistic", dest="ideal", action="store_false",
                       help="our SITL: ArduPlane-like plant (default)")  # fmt: skip
    plant.add_argument("--ideal", dest="ideal", action="store_true",
                       help="our SITL: the holding model (4.3) exactly")  # fmt: skip
    i.set_defaults(ideal=None)
    m.add_argument("--home", default=None, help="LAT,LON,ALT of the local frame's origin")
    m.add_argument(
        "--safe-mode", default=None, choices=("loiter", "rtl", "none"),
        help="with --mavlink: the mode a test that stops early leaves it in (default loiter)",
    )  # fmt: skip
    m.add_argument(
        "--trim", default=None, choices=TRIMS,
        help="with --mavlink: test about its current speed and altitude (default) or the "
        "config's initial ones",
    )  # fmt: skip
    i.set_defaults(func=_cmd_identify)


__all__ = ["add_identify_command"]
