"""The ``uavform`` command line.

    uavform simulate CONFIG [--out DIR] [--set KEY=VALUE ...] [--no-plots] [--quiet]
    uavform simulate CONFIG --via mavlink [--speedup X] [--realistic|--ideal] [--home L,L,A]
                                          [--clock realtime|stepped]
    uavform simulate --list
    uavform sitl ...                 (MAVLink SITL vehicles; see ``uavform sitl --help``)
    uavform agent CONFIG --vehicle ID [--mavlink URL] [--zenoh-connect EP] [--clock ...]
    uavform fly CONFIG [--speedup X] [--clock realtime|stepped] [--out DIR]
    uavform report thesis-tables     (Tables 6.1 and 6.2 reproduced beside the published)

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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from uavform.app.outputs import OutputDir, write_all
from uavform.app.signals import Terminated, sigterm_as_interrupt
from uavform.errors import InvalidValueError, UavformError

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2


class Progress:
    """A progress line on a terminal (``\\r``-updated); sparse lines when not a tty."""

    def __init__(self, label: str, stream=None, enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self.last_quarter = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        if self.tty:
            n = int(fraction * 30)
            self.stream.write(
                f"\r{self.label} [{'#' * n}{'.' * (30 - n)}] {fraction * 100:5.1f}% "
                f"{time.perf_counter() - self.t0:6.2f} s"
            )
            if fraction >= 1.0:
                self.stream.write("\n")
            self.stream.flush()
        elif int(fraction * 4) > self.last_quarter:
            self.last_quarter = int(fraction * 4)
            self.stream.write(f"{self.label}: {fraction * 100:.0f}%\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        if self.enabled:
            self.stream.write(f"{self.label}: {text}\n")
            self.stream.flush()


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
    if args.via != "lockstep":
        return _simulate_via_mavlink(args)
    for opt, given in (
        ("--speedup", args.speedup is not None),
        ("--home", args.home is not None),
        ("--clock", args.clock is not None),
        ("--safe-mode", args.safe_mode is not None),
        ("--ideal" if args.ideal else "--realistic", args.ideal is not None),
    ):
        if given:
            raise InvalidValueError(opt, "set", "only with --via mavlink")
    from uavform.app.runner import run

    scenario = config.load(config.resolve(args.config), args.set or ())
    out = OutputDir(args.out if args.out is not None else Path("runs") / scenario.name)
    progress = Progress(f"simulate {scenario.name}", enabled=not args.quiet)
    t0 = time.perf_counter()
    result = _run_keeping_log(
        scenario, out, args, progress, lambda rows, rec: run(scenario, progress, rows, rec)
    )
    wall = time.perf_counter() - t0
    summary = write_all(result, out, plots=not args.no_plots, note=progress.note)
    ratio = scenario.duration_s / wall if wall > 0 else float("inf")
    progress.note(f"{result.steps} steps in {wall:.3f} s ({ratio:.0f}x real time)")
    print(json.dumps({"out": str(out.path), **summary}, indent=2))
    return EXIT_OK


def _run_keeping_log(
    scenario: Any,
    out: OutputDir,
    args: argparse.Namespace,
    progress: Progress,
    go: Callable[[list, Any], Any],
) -> Any:
    """``go(rows, record)``; if the run is cut short (a fault, Ctrl-C, SIGTERM), what it
    logged up to then is written to ``out`` with the reason as the summary's ``status``
    before the error goes on (exit 1, 130 or 143)."""
    from uavform.app.fleet import FleetRun
    from uavform.app.runner import RunResult

    rows: list = []
    record = FleetRun()
    try:
        return go(rows, record)
    except (KeyboardInterrupt, UavformError) as e:
        if isinstance(e, InvalidValueError) or not record.ticks_done:
            out.discard()
            raise
        status = (
            "terminated"
            if isinstance(e, Terminated)
            else "interrupted"
            if isinstance(e, KeyboardInterrupt)
            else f"failed: {e}"
        )
        partial = RunResult.from_fleet(scenario, rows, record, status)
        write_all(partial, out, plots=not args.no_plots)
        progress.note(
            f"{status}: the {record.ticks_done} of {record.ticks} ticks logged are in {out.path}"
        )
        raise
    except BaseException:
        out.discard()
        raise


def _simulate_via_mavlink(args: argparse.Namespace) -> int:
    """``simulate CONFIG --via mavlink``: run, write log.csv / summary.json / PNGs."""
    from uavform.app import config
    from uavform.app.mavlink_run import MavlinkRunOptions, parse_home, run_mavlink

    scenario = config.load(config.resolve(args.config), args.set or ())
    try:
        speedup = 1.0 if args.speedup is None else float(args.speedup)
    except ValueError:
        raise InvalidValueError("--speedup", args.speedup, "a number in (0, 100]") from None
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
    result = _run_keeping_log(
        scenario,
        out,
        args,
        progress,
        lambda rows, rec: run_mavlink(scenario, options, progress, progress.note, rows, rec),
    )
    wall = time.perf_counter() - t0
    summary = write_all(result, out, plots=not args.no_plots, note=progress.note)
    loop = result.extra["loop"]
    progress.note(
        f"{result.steps} ticks in {wall:.1f} s wall ({loop['clock']} clock, "
        f"{loop['missed_ticks']} missed, max late {loop['max_tick_late_s'] * 1e3:.1f} ms)"
    )
    print(json.dumps({"out": str(out.path), **summary}, indent=2))
    return EXIT_OK


def _speedup(text: str | None) -> float:
    try:
        return 1.0 if text is None else float(text)
    except ValueError:
        raise InvalidValueError("--speedup", text, "a number in (0, 100]") from None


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
        speedup=_speedup(args.speedup),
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
    result = _run_keeping_log(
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
    from uavform.app.fly import FlyOptions, fleet_name, fly_result, run_fly
    from uavform.app.mavlink_run import parse_home

    path = config.resolve(args.config)
    scenario = config.load(path, args.set or ())
    parse_home(args.home)  # checked here, passed on as given
    options = FlyOptions(
        speedup=_speedup(args.speedup),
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
        summary = write_all(result, out, plots=not args.no_plots, note=progress.note)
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
    s.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    s.add_argument("--quiet", action="store_true", help="no progress output")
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
