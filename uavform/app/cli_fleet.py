"""The ``uavform`` commands of a distributed fleet (docs/zenoh.md):

uavform agent CONFIG --vehicle ID [--mavlink URL] [--zenoh-connect EP] [--clock ...]
uavform fly CONFIG [--speedup X] [--clock realtime|stepped] [--out DIR] [faults ...]
uavform router [--zenoh-listen EP] [--zenoh-config FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from uavform.app.cli_support import EXIT_OK, Progress, parse_speedup, run_keeping_log
from uavform.app.outputs import OutputDir, write_all
from uavform.app.signals import Terminated
from uavform.errors import InvalidValueError, UavformError


def _seconds(option: str, text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not (x > 0.0 and x < float("inf")):
        raise InvalidValueError(option, text, "a number of seconds > 0")
    return x


def _fleet_time(option: str, text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not (x >= 0.0 and x < float("inf")):
        raise InvalidValueError(option, text, "a fleet time in seconds >= 0")
    return x


def _zenoh_settings(args: argparse.Namespace, table: dict[str, Any] | None = None) -> Any:
    """The session settings: the config's ``[zenoh]`` table (``fleet`` aside), overridden
    by the ``--zenoh-*`` options given."""
    from bridges.zenoh import ZenohSettings

    merged = {k: v for k, v in (table or {}).items() if k != "fleet"}
    if args.zenoh_mode is not None:
        merged["mode"] = args.zenoh_mode
    if args.zenoh_connect:
        merged["connect"] = list(args.zenoh_connect)
    if args.zenoh_listen:
        merged["listen"] = list(args.zenoh_listen)
    elif merged.get("mode") == "client" and "listen" not in merged:
        merged["listen"] = []  # a client only connects
    if args.zenoh_config:
        merged["config_file"] = args.zenoh_config
    return ZenohSettings.from_dict(merged)


def _add_zenoh_arguments(
    p: argparse.ArgumentParser, listen_default: str, mode: bool = True
) -> None:
    z = p.add_argument_group("Zenoh (docs/zenoh.md)")
    if mode:
        z.add_argument(
            "--zenoh-mode", default=None, choices=("peer", "client", "router"),
            help="default: the config's [zenoh] mode, else peer",
        )  # fmt: skip
    z.add_argument(
        "--zenoh-connect", action="append", metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable)",
    )  # fmt: skip
    z.add_argument(
        "--zenoh-listen", action="append", metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {listen_default})",
    )  # fmt: skip
    z.add_argument(
        "--zenoh-config", metavar="FILE",
        help="a Zenoh JSON5 configuration read first (access control, TLS)",
    )  # fmt: skip


def _cmd_agent(args: argparse.Namespace) -> int:
    """``agent CONFIG --vehicle ID``: one vehicle of a distributed fleet."""
    from bridges.zenoh.faults import LinkFault
    from uavform.app import config
    from uavform.app.fly import fleet_name, watch_stdin_then_terminate
    from uavform.app.mavlink_run import parse_home
    from uavform.app.zenoh_agent import AgentOptions, run_agent

    if args.control_stdin:
        watch_stdin_then_terminate()
    path = config.resolve(args.config)
    scenario = config.load(path, args.set or ())
    table = config.zenoh_table(path, args.set or ())
    try:
        epoch = None if args.epoch is None else float(args.epoch)
    except ValueError:
        raise InvalidValueError("--epoch", args.epoch, "UTC seconds") from None
    options = AgentOptions(
        vehicle=args.vehicle,
        fleet=args.fleet or table.get("fleet") or fleet_name(scenario),
        zenoh=_zenoh_settings(args, table),
        speedup=parse_speedup(args.speedup),
        realistic=not args.ideal,
        home=parse_home(args.home),
        clock=args.clock,
        mavlink_url=args.mavlink,
        epoch_unix_s=epoch,
        safe_mode=args.safe_mode,
        start_timeout_s=_seconds("--start-timeout", args.start_timeout),
        link_fault=LinkFault.parse(args.link_fault) if args.link_fault else None,
        kill_sitl_at_s=None
        if args.kill_sitl_at is None
        else _fleet_time("--kill-sitl-at", args.kill_sitl_at),
    )
    if options.vehicle not in {v.id for v in scenario.vehicles}:
        raise InvalidValueError(
            "--vehicle", options.vehicle, "one of " + ", ".join(v.id for v in scenario.vehicles)
        )
    out = OutputDir(
        args.out if args.out is not None else Path("runs") / f"{scenario.name}-{args.vehicle}"
    )
    progress = Progress(f"agent {args.vehicle}", enabled=not args.quiet)
    result = run_keeping_log(
        scenario, out, args, progress,
        lambda rows, rec: run_agent(scenario, options, progress, progress.note, rows, rec),
    )  # fmt: skip
    summary = write_all(result, out, plots=False, note=progress.note)
    if not args.quiet:
        print(json.dumps({"out": str(out.path), **summary}, indent=2))
    return EXIT_OK


def _fly_faults(args: argparse.Namespace) -> tuple[tuple[str, str, str], ...]:
    """(vehicle, agent option, value) of --link-fault VEHICLE:SPEC, --kill-agent
    VEHICLE@T, --kill-sitl VEHICLE@T."""
    from bridges.zenoh.faults import LinkFault

    out = []
    for spec in args.link_fault or ():
        vid, sep, rest = spec.partition(":")
        if not sep or not vid:
            raise InvalidValueError("--link-fault", spec, "VEHICLE:drop=F,delay=S,...")
        LinkFault.parse(rest)  # checked here
        out.append((vid, "--link-fault", rest))
    for opt, items in (("--kill-agent", args.kill_agent), ("--kill-sitl", args.kill_sitl)):
        for spec in items or ():
            vid, sep, t = spec.partition("@")
            if not sep or not vid:
                raise InvalidValueError(opt, spec, "VEHICLE@T (fleet seconds)")
            out.append((vid, opt, str(_fleet_time(opt, t))))
    return tuple(out)


def _formation_change(spec: str) -> tuple[float, dict[str, tuple[float, float, float]]]:
    """``T:VEHICLE=RANGE,BEARING[,ALT_OFFSET][;VEHICLE=...]`` (fleet s; m, rad, m)."""
    from uavform.types import FormationSetpoint

    allowed = "T:VEHICLE=RANGE_M,BEARING_RAD[,ALT_OFFSET_M][;VEHICLE=...]"
    t_text, sep, rest = spec.partition(":")
    if not sep:
        raise InvalidValueError("--formation-change", spec, allowed)
    t = _fleet_time("--formation-change", t_text)
    out: dict[str, tuple[float, float, float]] = {}
    for item in filter(None, rest.split(";")):
        vid, eq, nums = item.partition("=")
        try:
            xs = [float(x) for x in nums.split(",")]
        except ValueError:
            xs = []
        if not eq or len(xs) not in (2, 3):
            raise InvalidValueError("--formation-change", item, allowed)
        sp = FormationSetpoint(*xs)  # checked: η in [π/2, 3π/2], l > 0
        out[vid.strip()] = (sp.range_m, sp.bearing_rad, sp.alt_offset_m)
    if not out:
        raise InvalidValueError("--formation-change", spec, allowed)
    return t, out


def _cmd_fly(args: argparse.Namespace) -> int:
    """``fly CONFIG``: the fleet as one agent process per vehicle over Zenoh."""
    from uavform.app import config
    from uavform.app.cli_tune import record_gains, tuned_overrides
    from uavform.app.fly import FlyOptions, fleet_name, fly_result, run_fly
    from uavform.app.mavlink_run import parse_home

    tuned = tuned_overrides(args)  # --tuned: the tuned gains as --set overrides (agents too)
    path = config.resolve(args.config)
    scenario = config.load(path, args.set or ())
    parse_home(args.home)  # checked here, passed on as given
    options = FlyOptions(
        speedup=parse_speedup(args.speedup),
        clock=args.clock,
        realistic=not args.ideal,
        home=args.home,
        overrides=tuple(args.set or ()),
        router=args.zenoh_router,
        faults=_fly_faults(args),
        keep_going=args.keep_going,
        formation_changes=tuple(_formation_change(x) for x in args.formation_change or ()),
    )
    from uavform.app.zenoh_agent import check_agent_run

    check_agent_run(scenario, options.speedup)  # what every agent would refuse, refused here
    out = OutputDir(args.out if args.out is not None else Path("runs") / f"{scenario.name}-fly")
    progress = Progress(f"fly {scenario.name}", enabled=not args.quiet)
    rows: list = []
    state: dict[str, Any] = {}
    t0 = time.perf_counter()
    with out:
        assert out.tmp is not None
        try:
            result = run_fly(
                str(path), scenario, options, out.tmp, progress, progress.note, rows, state
            )
        except (KeyboardInterrupt, UavformError) as e:
            if isinstance(e, InvalidValueError) or not rows:
                raise
            status = (
                "terminated" if isinstance(e, Terminated)
                else "interrupted" if isinstance(e, KeyboardInterrupt) else f"failed: {e}"
            )  # fmt: skip
            partial = fly_result(
                scenario, rows, out.tmp, state, options, fleet_name(scenario), status
            )
            write_all(partial, out, plots=not args.no_plots)
            progress.note(f"{status}: the {len(rows)} rows logged are in {out.path}")
            raise
        summary = write_all(
            record_gains(result, tuned), out, plots=not args.no_plots, note=progress.note
        )
    progress.note(f"{result.steps} ticks in {time.perf_counter() - t0:.1f} s wall")
    print(json.dumps({"out": str(out.path), **summary}, indent=2))
    return EXIT_OK


def _cmd_router(args: argparse.Namespace) -> int:
    """``router``: a Zenoh router session until Ctrl-C / SIGTERM (fleets across machines:
    agents and monitors connect to it as clients)."""
    import threading

    from bridges.zenoh import ZenohSettings, open_session

    listen = tuple(args.zenoh_listen or ("tcp/0.0.0.0:7447",))
    settings = ZenohSettings(
        mode="router", listen=listen, connect=tuple(args.zenoh_connect or ()),
        config_file=args.zenoh_config,
    )  # fmt: skip
    session = open_session(settings)
    try:
        print(f"uavform router: listening on {', '.join(listen)}", flush=True)
        threading.Event().wait()  # until Ctrl-C or SIGTERM (KeyboardInterrupt)
    finally:
        session.close()
    return EXIT_OK


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by ``agent`` and ``fly``."""
    p.add_argument("--out", help="output directory")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--speedup", default=None, help="real-time factor (default 1)")
    p.add_argument("--clock", default="realtime", choices=("realtime", "stepped"),
                   help="realtime: ticks paced from the fleet's epoch; stepped: the monitor "
                   "releases each tick (spawned SITLs only)")  # fmt: skip
    plant = p.add_mutually_exclusive_group()
    plant.add_argument("--realistic", dest="ideal", action="store_false",
                       help="ArduPlane-like SITL plant (default)")  # fmt: skip
    plant.add_argument("--ideal", dest="ideal", action="store_true",
                       help="the holding model (4.3) exactly")  # fmt: skip
    p.set_defaults(ideal=False)
    p.add_argument("--home", default=None, help="LAT,LON,ALT of the local frame's origin")


def add_fleet_commands(sub: Any) -> None:
    """The ``agent``, ``fly`` and ``router`` sub-commands."""
    a = sub.add_parser("agent", help="one vehicle of a distributed fleet (MAVLink + Zenoh)")
    a.add_argument("config", help="scenario TOML file or bundled name")
    a.add_argument("--vehicle", required=True, help="the vehicle id this agent flies")
    a.add_argument("--fleet", help="fleet name on Zenoh (default: from the scenario's name)")
    a.add_argument("--mavlink", metavar="URL", help="the autopilot (default: spawn a SITL)")
    a.add_argument("--epoch", help="the fleet's epoch, UTC seconds (default: wait for the "
                   "fleet clock on Zenoh)")  # fmt: skip
    a.add_argument(
        "--link-fault", metavar="SPEC",
        help="faults on the leader link: drop=F,delay=S,from=T,to=T,cut=T1-T2,seed=N",
    )  # fmt: skip
    a.add_argument(
        "--kill-sitl-at", metavar="T",
        help="SIGKILL this agent's spawned SITL at fleet time T (fault injection)",
    )  # fmt: skip
    a.add_argument("--start-timeout", default="120",
                   help="seconds to wait for the fleet clock (default 120)")  # fmt: skip
    a.add_argument("--safe-mode", default="loiter", choices=("loiter", "rtl", "none"),
                   help="mode an external vehicle is left in when the run ends early")  # fmt: skip
    a.add_argument(
        "--control-stdin", action="store_true",
        help="end the run cleanly when stdin closes (a parent process went away)",
    )  # fmt: skip
    _add_run_arguments(a)
    _add_zenoh_arguments(a, "tcp/127.0.0.1:0")
    a.set_defaults(func=_cmd_agent, no_plots=True)

    f = sub.add_parser("fly", help="a fleet of agent processes over Zenoh on this machine")
    f.add_argument("config", help="scenario TOML file or bundled name")
    _add_run_arguments(f)
    f.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    f.add_argument("--tuned", metavar="DIR", help="fly the gains `uavform tune` wrote to DIR")
    fl = f.add_argument_group("faults to inject (docs/zenoh.md)")
    fl.add_argument(
        "--link-fault", action="append", metavar="VEHICLE:SPEC",
        help="faults on VEHICLE's leader link, e.g. wing:drop=0.5,delay=0.2,from=60,to=90",
    )  # fmt: skip
    fl.add_argument("--kill-agent", action="append", metavar="VEHICLE@T",
                    help="SIGKILL VEHICLE's agent at fleet time T")  # fmt: skip
    fl.add_argument("--kill-sitl", action="append", metavar="VEHICLE@T",
                    help="SIGKILL VEHICLE's SITL at fleet time T")  # fmt: skip
    f.add_argument(
        "--formation-change", action="append", metavar="T:VEHICLE=L,ETA[,DH]",
        help="new set points adopted at fleet time T, published on uavform/<fleet>/formation",
    )  # fmt: skip
    f.add_argument("--keep-going", action="store_true",
                   help="a dead agent does not end the fleet (the others fly on)")  # fmt: skip
    f.add_argument(
        "--zenoh-router", metavar="ENDPOINT",
        help="monitor and agents are clients of this router (`uavform router`) instead of "
        "peers on a loopback endpoint",
    )  # fmt: skip
    f.set_defaults(func=_cmd_fly)

    z = sub.add_parser("router", help="a Zenoh router for fleets across machines")
    _add_zenoh_arguments(z, "tcp/0.0.0.0:7447", mode=False)
    z.set_defaults(func=_cmd_router)


__all__ = ["add_fleet_commands"]
