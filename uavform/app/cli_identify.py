"""``uavform identify CONFIG --vehicle ID [--out DIR] [--set KEY=VALUE ...] [--hold-s S]
[--quiet]``: step-test one vehicle of a scenario in lockstep (the first-order model or a
JSBSim aircraft), fit its holding-mode model (4.3) and write ``profile.toml``,
``steps.csv`` and ``identify.png`` (:mod:`uavform.app.identify`)."""

from __future__ import annotations

import argparse
import math
import time
from datetime import UTC, datetime
from pathlib import Path

from uavform.app.cli_support import EXIT_OK, Progress
from uavform.app.identify import (
    IdentifyPlan,
    LockstepIdentifyClock,
    PlanSettings,
    identify_vehicle,
)
from uavform.app.outputs import OutputDir
from uavform.app.runner import make_vehicle
from uavform.errors import InvalidValueError
from uavform.scenario import AirframeModel
from uavform.types import HoldCommand, VehicleKind

HOLD_S_RANGE = (5.0, 300.0)


def _hold_s(text: str | None) -> float:
    lo, hi = HOLD_S_RANGE
    try:
        x = PlanSettings().hold_s if text is None else float(text)
    except ValueError:
        x = math.nan
    if not lo <= x <= hi:
        raise InvalidValueError("--hold-s", text, f"a number of seconds in [{lo:g}, {hi:g}]")
    return x


def _cmd_identify(args: argparse.Namespace) -> int:
    from uavform.app import config
    from uavform.app.identify_outputs import describe, write_plot, write_profile, write_steps

    hold_s = _hold_s(args.hold_s)
    scenario = config.load(config.resolve(args.config), args.set or ())
    ids = [v.id for v in scenario.vehicles]
    if args.vehicle not in ids:
        allowed = "a vehicle of the scenario: " + ", ".join(ids)
        raise InvalidValueError("--vehicle", args.vehicle, allowed)
    spec = scenario.vehicle(args.vehicle)
    if spec.kind is not VehicleKind.FIXED_WING:
        raise InvalidValueError(
            "--vehicle", args.vehicle, "a fixed_wing vehicle (a unicycle has no altitude channel)"
        )
    at = f"vehicles.{spec.id}.initial"
    trim = HoldCommand(spec.initial.speed_mps, 0.0, spec.initial.alt_m)
    settings = PlanSettings(hold_s=hold_s)
    try:  # the plan is checked before anything is created or flown
        plan = IdentifyPlan(settings.step_plan(trim, spec.limits), settings.saturated_turn_s)
    except InvalidValueError as e:
        names = {"trim.speed_mps": f"{at}.speed_mps", "trim.alt_m": f"{at}.alt_m"}
        raise InvalidValueError(names.get(e.field, "--hold-s"), e.value, e.allowed) from None
    jsbsim = spec.model is AirframeModel.JSBSIM
    source = f"jsbsim:{spec.jsbsim.aircraft}" if jsbsim else "model:holding"
    default = Path("runs") / f"{scenario.name}-identify-{spec.id}"
    out = OutputDir(args.out if args.out is not None else default)
    progress = Progress(f"identify {spec.id}", enabled=not args.quiet)
    with out:
        vehicle = make_vehicle(spec, scenario.dt_s, scenario.substeps)
        n = len(plan.segments)

        def step(i: int, seg) -> None:
            progress.note(f"[{i + 1}/{n}] t = {seg.t_start_s:.1f} s: {seg.label}")

        t0 = time.perf_counter()
        result = identify_vehicle(
            vehicle, scenario.dt_s, trim, spec.limits, settings, LockstepIdentifyClock(vehicle),
            name=spec.id, source=source, progress=step,
            created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        )  # fmt: skip
        progress.note(
            f"{result.plan.duration_s:.0f} s of flight in {time.perf_counter() - t0:.1f} s; "
            "writing profile.toml, steps.csv, identify.png"
        )
        assert out.tmp is not None
        write_profile(result, out.tmp / "profile.toml")
        write_steps(result, out.tmp / "steps.csv")
        write_plot(result, out.tmp / "identify.png", f"{scenario.name}: {spec.id} ({source})")
        path = out.commit()
    print(describe(result))
    print(f"  written to {path}")
    return EXIT_OK


def add_identify_command(sub: argparse._SubParsersAction) -> None:
    i = sub.add_parser(
        "identify", help="step-test a vehicle, fit its holding-mode model, write its profile"
    )
    i.add_argument("config", help="scenario TOML file or bundled name")
    i.add_argument("--vehicle", required=True, help="id of the (fixed-wing) vehicle to test")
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
    i.add_argument("--quiet", action="store_true", help="no progress output")
    i.set_defaults(func=_cmd_identify)


__all__ = ["add_identify_command"]
