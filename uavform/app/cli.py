"""The ``uavform`` command line.

    uavform simulate CONFIG [--out DIR] [--set KEY=VALUE ...] [--no-plots] [--quiet]
                            [--workers N|auto]
    uavform simulate CONFIG --via mavlink [--speedup X] [--realistic|--ideal] [--home L,L,A]
                                          [--clock realtime|stepped]
    uavform simulate --list
    uavform sitl ...                 (MAVLink SITL vehicles; see ``uavform sitl --help``)
    uavform agent CONFIG --vehicle ID [--mavlink URL] [--zenoh-connect EP] [--clock ...]
    uavform fly CONFIG [--speedup X] [--clock realtime|stepped] [--out DIR]
    uavform router [--zenoh-listen EP]  (the distributed fleet: uavform.app.cli_fleet)
    uavform campaign CONFIG --runs N --vary KEY=DIST ...  (Monte-Carlo, uavform.app.campaign)
    uavform report thesis-tables     (Tables 6.1 and 6.2 reproduced beside the published)
    uavform identify CONFIG --vehicle ID [--out DIR] [--hold-s S]  (step test → profile.toml)
    uavform tune CONFIG [--follower ID] [--profile FILE] [--margin-factor F] [--out DIR]
                                     (margins against a profile, tuned gains; --tuned DIR)

Exit codes: 0 success, 1 runtime failure, 2 bad input (one line naming the field, the
value and what is allowed; no output directory is created).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from uavform.app.cli_campaign import add_campaign_command
from uavform.app.cli_fleet import add_fleet_commands
from uavform.app.cli_identify import add_identify_command
from uavform.app.cli_support import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    EXIT_RUNTIME,
    Progress,
    parse_speedup,
    parse_workers,
    run_keeping_log,
)
from uavform.app.cli_tune import add_tune_command, record_gains, tuned_overrides
from uavform.app.outputs import OutputDir, log_rows, write_all
from uavform.app.signals import Terminated, sigterm_as_interrupt
from uavform.errors import InvalidValueError, UavformError


def _cmd_simulate(args: argparse.Namespace) -> int:
    from uavform.app import config

    if args.list:
        for name, path in config.bundled().items():
            try:
                sc = config.load(path)
                desc = sc.description.splitlines()[0] if sc.description else ""
            except UavformError as e:
                desc = f"(invalid: {e})"
            print(f"{name:40s} {desc}")
        return EXIT_OK
    if not args.config:
        raise InvalidValueError("CONFIG", None, "a scenario file or bundled name (see --list)")
    tuned = tuned_overrides(args)  # --tuned: the tuned gains as --set overrides
    if args.via != "lockstep":
        if args.workers is not None:
            raise InvalidValueError("--workers", args.workers, "only with --via lockstep")
        return _simulate_via_mavlink(args, tuned)
    workers = parse_workers(args.workers)
    for opt, given in (
        ("--speedup", args.speedup is not None),
        ("--home", args.home is not None),
        ("--clock", args.clock is not None),
        ("--safe-mode", args.safe_mode is not None),
        ("--ideal" if args.ideal else "--realistic", args.ideal is not None),
    ):
        if given:
            raise InvalidValueError(opt, "set", "only with --via mavlink")
    from uavform.app.runner import resolve_workers, run

    scenario = config.load(config.resolve(args.config), args.set or ())
    out = OutputDir(args.out if args.out is not None else Path("runs") / scenario.name)
    progress = Progress(f"simulate {scenario.name}", enabled=not args.quiet)
    t0 = time.perf_counter()
    ticks = round(scenario.duration_s / scenario.dt_s) + 1
    processes = resolve_workers(workers, scenario)
    result = run_keeping_log(
        scenario, out, args, progress,
        lambda rows, rec: run(scenario, progress, rows, rec, workers=processes),
        log_rows(ticks, len(scenario.vehicles), scenario.dt_s, out),
    )  # fmt: skip
    wall = time.perf_counter() - t0
    summary = write_all(
        record_gains(result, tuned), out, plots=not args.no_plots, note=progress.note
    )
    ratio = scenario.duration_s / wall if wall > 0 else float("inf")
    by = f", the JSBSim aircraft stepped by {processes} processes" if processes > 1 else ""
    progress.note(f"{result.steps} steps in {wall:.3f} s ({ratio:.0f}x real time{by})")
    print(json.dumps({"out": str(out.path), **summary}, indent=2))
    return EXIT_OK


def _simulate_via_mavlink(args: argparse.Namespace, tuned: dict | None = None) -> int:
    """``simulate CONFIG --via mavlink``: run, write log.csv / summary.json / PNGs."""
    from uavform.app import config
    from uavform.app.mavlink_run import MavlinkRunOptions, parse_home, run_mavlink

    scenario = config.load(config.resolve(args.config), args.set or ())
    speedup = parse_speedup(args.speedup)
    options = MavlinkRunOptions(
        speedup=speedup,
        realistic=not args.ideal,
        home=parse_home(args.home),
        clock=args.clock or "realtime",
        safe_mode=args.safe_mode or "loiter",
    )
    out = OutputDir(args.out if args.out is not None else Path("runs") / f"{scenario.name}-mavlink")
    progress = Progress(f"simulate {scenario.name} via mavlink", enabled=not args.quiet)
    t0 = time.perf_counter()
    result = run_keeping_log(
        scenario,
        out,
        args,
        progress,
        lambda rows, rec: run_mavlink(scenario, options, progress, progress.note, rows, rec),
    )
    wall = time.perf_counter() - t0
    summary = write_all(
        record_gains(result, tuned), out, plots=not args.no_plots, note=progress.note
    )
    loop = result.extra["loop"]
    progress.note(
        f"{result.steps} ticks in {wall:.1f} s wall ({loop['clock']} clock, "
        f"{loop['missed_ticks']} missed, max late {loop['max_tick_late_s'] * 1e3:.1f} ms)"
    )
    print(json.dumps({"out": str(out.path), **summary}, indent=2))
    return EXIT_OK


def _cmd_sitl(args: argparse.Namespace) -> int:
    return args.sitl_run(args)


def _cmd_report(args: argparse.Namespace) -> int:
    mod = importlib.import_module("uavform.app.thesis_tables")
    if args.out is None:
        return int(mod.main([]) or 0)
    with OutputDir(args.out) as out:  # checked before the (minutes-long) computation
        assert out.tmp is not None
        rc = int(mod.main(["--out", str(out.tmp)]) or 0)
        out.commit()
    return rc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavform", description="Formation flight for UAV/UGV teams")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="run a scenario in lockstep and write logs and plots")
    s.add_argument("config", nargs="?", help="scenario TOML file or bundled name")
    s.add_argument("--out", help="output directory (default runs/<scenario name>)")
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config field by dotted path (repeatable), "
        "e.g. vehicles.wing.autopilot.tau_turn_s=0.8",
    )
    s.add_argument("--list", action="store_true", help="list the bundled scenarios")
    s.add_argument(
        "--tuned", metavar="DIR", help="fly the gains `uavform tune` wrote to DIR (its tune.json)"
    )
    s.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.add_argument(
        "--workers",
        default=None,
        metavar="N|auto",
        help="processes stepping the JSBSim aircraft in lockstep, this one included "
        "(default auto: one per CPU the load average leaves idle, at most one per "
        "aircraft; 1: all in this process; the same results either way, docs/jsbsim.md)",
    )
    s.add_argument(
        "--via",
        default="lockstep",
        choices=("lockstep", "mavlink"),
        help="lockstep: in-process; mavlink: each vehicle a SITL process over MAVLink",
    )
    m = s.add_argument_group("--via mavlink (docs/mavlink.md)")
    m.add_argument(
        "--speedup", default=None, help="real-time factor of the SITL vehicles and the agent loop"
    )
    plant = m.add_mutually_exclusive_group()
    plant.add_argument(
        "--realistic",
        dest="ideal",
        action="store_false",
        help="ArduPlane-like plant: dead time, lightly damped roll mode, TECS (default)",
    )
    plant.add_argument(
        "--ideal", dest="ideal", action="store_true", help="the holding model (4.3) exactly"
    )
    s.set_defaults(ideal=None)
    m.add_argument("--home", default=None, help="LAT,LON,ALT of the local frame's origin")
    m.add_argument(
        "--clock",
        default=None,
        choices=("realtime", "stepped"),
        help="realtime (default): ticks paced at δT/speed-up, late ticks skipped; stepped: "
        "spawned SITLs advance by δT per tick once the commands are sent (results "
        "independent of machine load)",
    )
    m.add_argument(
        "--safe-mode", default=None, choices=("loiter", "rtl", "none"),
        help="mode an external vehicle is left in when the run ends early (default loiter)",
    )  # fmt: skip
    s.set_defaults(func=_cmd_simulate)

    try:
        sitl_cli = importlib.import_module("sim.sitl.cli")
    except ImportError:
        sitl_cli = None
    if sitl_cli is not None:
        t = sub.add_parser("sitl", help="run simulated vehicles as MAVLink vehicles")
        sitl_cli.add_arguments(t)
        t.set_defaults(func=_cmd_sitl, sitl_run=sitl_cli.run)

    add_fleet_commands(sub)
    add_campaign_command(sub)
    add_identify_command(sub)
    add_tune_command(sub)

    r = sub.add_parser("report", help="reproduce thesis tables")
    r.add_argument("which", choices=("thesis-tables",))
    r.add_argument("--out", help="directory for plots and data")
    r.set_defaults(func=_cmd_report)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with sigterm_as_interrupt():
            return int(args.func(args))
    except InvalidValueError as e:
        print(f"uavform: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except UavformError as e:
        print(f"uavform: error: {e}", file=sys.stderr)
        return EXIT_RUNTIME
    except Terminated:
        print("uavform: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("uavform: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `uavform simulate --list | head`: the reader is gone
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
