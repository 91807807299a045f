"""``uavform sitl`` / ``python -m sim.sitl``: run SITL vehicles until interrupted."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from sim.sitl.cli_values import num, parse_physical
from sim.sitl.config import (
    DEFAULT_JSBSIM_AIRCRAFT,
    JSBSIM_PHYSICS_DT_S,
    Firmware,
    GeoPoint,
    SitlConfig,
)
from sim.sitl.firmware import (
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    Command,
    PlaneEmulator,
)
from sim.sitl.server import SitlServer
from uavform.errors import InvalidValueError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``sitl`` options (values are validated by :func:`run`, one line per error)."""
    parser.add_argument(
        "--model",
        required=True,
        help="holding | unicycle | jsbsim[:AIRCRAFT] (a JSBSim aircraft under the JSBSim "
        "holding autopilot's inner loops, firmware arduplane; default aircraft J3Cub)",
    )
    parser.add_argument(
        "--firmware", default=None, help="arduplane | ardurover | arducopter (default: by model)"
    )
    parser.add_argument("--home", required=True, help="LAT,LON,ALT (degrees, degrees, m AMSL)")
    parser.add_argument("--port", required=True, help="UDP port on 127.0.0.1 (first vehicle)")
    parser.add_argument("--sysid", default="1", help="MAVLink system id (first vehicle)")
    parser.add_argument("--speedup", default="1", help="simulation speed-up factor (> 0)")
    parser.add_argument("--signing-key", default=None, help="file holding a 32-byte key")
    parser.add_argument("--tlog", default=None, help="telemetry log file (.tlog)")
    parser.add_argument("--count", default="1", help="number of vehicles (ports, sysids +1)")
    parser.add_argument(
        "--ideal", action="store_true", help="ideal holding model instead of ArduPlane-like"
    )
    parser.add_argument("--prearm-s", default="5", help="sim seconds until pre-arm checks pass")
    parser.add_argument("--airborne", action="store_true", help="start armed and flying in GUIDED")
    parser.add_argument("--duration", default=None, help="stop after this many seconds")
    parser.add_argument("--quiet", action="store_true", help="no status line")
    parser.add_argument(
        "--initial",
        default=None,
        help="N,E,ALT,HEADING,SPEED[,TURN]: initial state (m about home, m above home, rad, "
        "m/s, rad/s; the same for every vehicle of --count)",
    )
    parser.add_argument(
        "--limits",
        default=None,
        help="MINV,MAXV,MAXW[,CLIMB,SINK]: speed (plane: airspeed) limits m/s, |turn rate| "
        "rad/s, climb/sink m/s",
    )
    parser.add_argument(
        "--time-constants",
        default=None,
        help="TV,TW,THA,THB: autopilot time constants (4.3), s (the ideal model's speed and "
        "turn channels; the altitude channel of both models)",
    )
    parser.add_argument(
        "--roll-limit-deg", default=None, help="plane bank limit LIM_ROLL, degrees (default 45)"
    )
    parser.add_argument(
        "--speed-resonance",
        default=None,
        help="W,ZETA: the realistic plane's TECS pitch-loop resonance in the speed channel, "
        "rad/s and damping (real ArduPlane SITL: 4.68,0.14; default none; docs/flight.md)",
    )
    parser.add_argument(
        "--hold-initial",
        action="store_true",
        help="with --airborne: start holding the initial heading, speed and altitude (as if a "
        "GCS had sent GUIDED_CHANGE_HEADING/SPEED/ALTITUDE at t = 0) instead of loitering",
    )
    parser.add_argument(
        "--control-stdin",
        action="store_true",
        help="start the vehicles when a line 'start' arrives on stdin; stop on 'stop' or when "
        "stdin closes (the parent process went away); 'step DT SEQ' switches to the stepped "
        "clock (vehicle time advances only by the steps asked for)",
    )


@dataclass(frozen=True)
class _Opts:
    configs: list[SitlConfig]
    duration_s: float | None
    quiet: bool
    hold_initial: bool = False
    control_stdin: bool = False


def _check_tlog(path: str) -> None:
    """``--tlog`` names a file to write: not a directory, in an existing directory."""
    p = Path(path)
    if not path or p.is_dir():
        raise InvalidValueError("--tlog", path, "a file path (not a directory)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidValueError("--tlog", path, f"a file in an existing directory ({parent})")
    if not os.access(parent, os.W_OK):
        raise InvalidValueError("--tlog", path, f"a file in a writable directory ({parent})")


def _parse_model(text: str) -> tuple[str, str]:
    """(model, JSBSim aircraft) of ``--model``: holding, unicycle, jsbsim[:AIRCRAFT]."""
    name, colon, aircraft = str(text).partition(":")
    if name == "jsbsim":
        from sim.jsbsim.aircraft import CATALOG

        aircraft = aircraft if colon else DEFAULT_JSBSIM_AIRCRAFT
        if aircraft not in CATALOG:
            raise InvalidValueError(
                "--model", text, "jsbsim[:AIRCRAFT] with AIRCRAFT one of " + ", ".join(CATALOG)
            )
        return name, aircraft
    if colon or name not in ("holding", "unicycle"):
        raise InvalidValueError("--model", text, "holding | unicycle | jsbsim[:AIRCRAFT]")
    return name, DEFAULT_JSBSIM_AIRCRAFT


def _check_jsbsim_options(args: argparse.Namespace, firmware: Firmware) -> None:
    """What a JSBSim plane cannot take: another firmware, the holding model's settings."""
    if firmware is not Firmware.ARDUPLANE:
        raise InvalidValueError(
            "--firmware", firmware.value, "arduplane with --model jsbsim (or no --firmware)"
        )
    for opt, given in (
        ("--ideal", args.ideal),
        ("--roll-limit-deg", getattr(args, "roll_limit_deg", None) is not None),
        ("--speed-resonance", getattr(args, "speed_resonance", None) is not None),
        ("--time-constants", getattr(args, "time_constants", None) is not None),
    ):
        if given:
            raise InvalidValueError(
                opt, "set", "absent with --model jsbsim (the response is the aircraft's)"
            )


def _check_jsbsim_trim(cfg: SitlConfig, text: str) -> None:
    """Trim the aircraft at ``--initial`` once, before anything listens."""
    from sim.sitl.jsbsim_plant import check_start

    try:
        check_start(cfg)
    except InvalidValueError as exc:
        allowed = f"an initial state the {cfg.aircraft} can be trimmed at"
        raise InvalidValueError("--initial", text, f"{allowed} ({exc.allowed})") from None


def _parse(args: argparse.Namespace) -> _Opts:
    model, aircraft = _parse_model(args.model)
    fw_text = args.firmware or ("ardurover" if model == "unicycle" else "arduplane")
    try:
        firmware = Firmware(fw_text)
    except ValueError:
        raise InvalidValueError(
            "--firmware", fw_text, "arduplane | ardurover | arducopter"
        ) from None
    if firmware is Firmware.ARDUPLANE and model == "unicycle":
        raise InvalidValueError("--model", args.model, "holding with --firmware arduplane")
    if model == "jsbsim":
        _check_jsbsim_options(args, firmware)
    parts = str(args.home).split(",")
    home_allowed = "LAT,LON,ALT: lat in [-90, 90], lon in [-180, 180] degrees, alt in m"
    if len(parts) != 3:
        raise InvalidValueError("--home", args.home, home_allowed)
    try:
        lat, lon, alt = (num("--home", p, home_allowed) for p in parts)
    except InvalidValueError:
        raise InvalidValueError("--home", args.home, home_allowed) from None
    try:
        home = GeoPoint(lat, lon, alt)
    except InvalidValueError:
        raise InvalidValueError("--home", args.home, home_allowed) from None
    count = int(num("--count", args.count, "an integer in [1, 250]", integer=True))
    if not 1 <= count <= 250:
        raise InvalidValueError("--count", args.count, "an integer in [1, 250]")
    port = int(num("--port", args.port, "an integer in [1, 65535]", integer=True))
    if not (port >= 1 and port + count - 1 <= 65535):
        raise InvalidValueError("--port", args.port, f"an integer in [1, {65536 - count}]")
    sysid = int(num("--sysid", args.sysid, "an integer in [1, 255]", integer=True))
    if not (sysid >= 1 and sysid + count - 1 <= 255):
        raise InvalidValueError("--sysid", args.sysid, f"an integer in [1, {256 - count}]")
    speedup = num("--speedup", args.speedup, "a number in (0, 1000]")
    if not 0.0 < speedup <= 1000.0:
        raise InvalidValueError("--speedup", args.speedup, "a number in (0, 1000]")
    prearm = num("--prearm-s", args.prearm_s, "a number >= 0")
    if prearm < 0.0:
        raise InvalidValueError("--prearm-s", args.prearm_s, "a number >= 0")
    duration = None
    if args.duration is not None:
        duration = num("--duration", args.duration, "a number of seconds > 0")
        if duration <= 0.0:
            raise InvalidValueError("--duration", args.duration, "a number of seconds > 0")
    key = None
    if args.signing_key is not None:
        try:
            with open(args.signing_key, "rb") as f:
                key = f.read()
        except OSError as exc:
            raise InvalidValueError(
                "--signing-key", args.signing_key, f"a readable file ({exc.strerror})"
            ) from None
        text = key.strip()
        if len(text) == 64:
            with contextlib.suppress(ValueError):
                key = bytes.fromhex(text.decode("ascii", "replace"))
        if len(key) != 32:
            raise InvalidValueError(
                "--signing-key", args.signing_key, "a file of exactly 32 bytes (or 64 hex digits)"
            )
    initial, limits, params, plant = parse_physical(args)
    hold_initial = bool(getattr(args, "hold_initial", False))
    if hold_initial and firmware is not Firmware.ARDUPLANE:
        raise InvalidValueError("--hold-initial", "set", "only with --firmware arduplane")
    if hold_initial and not (args.airborne and initial is not None):
        raise InvalidValueError("--hold-initial", "set", "only with --airborne and --initial")
    if args.tlog is not None:
        _check_tlog(args.tlog)
    configs = []
    for i in range(count):
        tlog = args.tlog
        if tlog is not None and count > 1:
            stem, dot, ext = tlog.rpartition(".")
            tlog = f"{stem}-{sysid + i}.{ext}" if dot else f"{tlog}-{sysid + i}"
        try:  # cross-field checks (e.g. the initial speed within the airspeed limits)
            cfg = SitlConfig(
                model=model,
                aircraft=aircraft,
                firmware=firmware,
                home=home,
                port=port + i,
                sysid=sysid + i,
                realistic=not args.ideal,
                speedup=speedup,
                signing_key=key,
                tlog_path=tlog,
                prearm_s=prearm,
                start_airborne_guided=bool(args.airborne),
                initial=initial,
                limits=limits,
                params=params,
                plant=plant,
                **({"physics_dt_s": JSBSIM_PHYSICS_DT_S} if model == "jsbsim" else {}),
            )
        except InvalidValueError as exc:
            name = "--initial" if exc.field.startswith("initial") else f"--{exc.field}"
            raise InvalidValueError(name, exc.value, exc.allowed) from None
        configs.append(cfg)
    if model == "jsbsim" and args.airborne and initial is not None:
        _check_jsbsim_trim(configs[0], args.initial)
    return _Opts(
        configs,
        duration,
        bool(args.quiet),
        hold_initial,
        bool(getattr(args, "control_stdin", False)),
    )


def _status(server: SitlServer) -> str:
    hs = server.vehicles
    h = hs[0]
    st = h.state()
    s = h.stats
    mode = h.mode
    head = (
        f"sysid {h.sysid} port {h.port} t {st.t_s:7.1f}s {mode.name:<12} "
        f"{'ARMED' if h.armed else 'disarmed':<8} alt {st.alt_m:6.1f}m "
        f"V {st.speed_mps:5.1f}m/s hdg {math.degrees(st.heading_rad) % 360:5.1f} "
        f"peers {len(h.peers)} rx {s.rx_messages} tx {s.tx_messages} bad "
        f"{s.rx_bad_data + s.rx_bad_crc + s.rx_bad_signature + s.rx_unsigned_rejected}"
    )
    if len(hs) > 1:
        head += f" (+{len(hs) - 1} vehicles)"
    return head


def _wait_start_line(stop: threading.Event) -> bool:
    """--control-stdin: announce 'ready' on stdout, then True once a line 'start' arrives
    on stdin; False on EOF or 'stop'."""
    print("uavform sitl: ready", flush=True)
    for line in sys.stdin:
        word = line.strip().lower()
        if word == "start":
            return True
        if word == "stop":
            break
    stop.set()
    return False


def _watch_stdin(stop: threading.Event, server: SitlServer) -> None:
    """--control-stdin: stop on a line 'stop' or when stdin closes (the parent is gone);
    'step DT SEQ' advances the vehicles by DT vehicle seconds on the stepped clock
    (:meth:`SitlServer.step`; the barrier with SEQ answers over MAVLink); 'reset' puts them
    back to their initial state (:meth:`SitlServer.reset_vehicles`).  A malformed line is
    reported on stderr and ignored."""
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        word = words[0].lower()
        if word == "stop":
            break
        if word == "reset" and len(words) == 1:
            try:
                server.reset_vehicles()
            except NotImplementedError as e:
                print(f"uavform sitl: stdin: reset: {e}", file=sys.stderr, flush=True)
            continue
        if word == "step":
            try:
                if len(words) != 3:
                    raise ValueError
                dt, seq = float(words[1]), int(words[2])
                server.step(dt, seq)
            except (ValueError, InvalidValueError):
                print(
                    f"uavform sitl: stdin: got {line.strip()!r}; allowed: 'step DT SEQ' "
                    "(DT in [0, 60] s, SEQ an integer), 'reset', 'stop'",
                    file=sys.stderr,
                    flush=True,
                )
    stop.set()


def _hold_initial(server: SitlServer) -> None:
    """--hold-initial: give every airborne plane the targets a GCS would send right after
    GUIDED is confirmed (GUIDED_CHANGE_HEADING to the initial heading with a 2 m/s²
    lateral-acceleration limit, GUIDED_CHANGE_SPEED and _ALTITUDE to the initial values), through
    the emulator's own command handler, at t = 0 — so the plane flies straight at its initial
    state until its client takes over instead of loitering."""
    # private access within sim.sitl: the emulators exist only once the server started
    with server._lock:
        for v in server._vehicles:
            emu, init = v.emu, v.cfg.initial
            if not isinstance(emu, PlaneEmulator) or init is None:
                continue
            hdg_deg = math.degrees(init.heading_rad) % 360.0
            hdg_deg = 0.0 if hdg_deg >= 360.0 else hdg_deg
            # the airspeed it flies now (= the initial speed, but for a JSBSim aircraft,
            # trimmed at the initial *true* airspeed: its EAS), within the airspeed limits
            lim = emu.limits
            eas = min(max(emu.airspeed_mps(), lim.min_speed_mps), lim.max_speed_mps)
            for c in (
                Command(MAV_CMD_GUIDED_CHANGE_HEADING, 0, 1.0, hdg_deg, 2.0, 0.0, 0, 0, 0.0),
                Command(MAV_CMD_GUIDED_CHANGE_SPEED, 0, 0.0, eas, 0.0, 0.0, 0, 0, 0.0),
                Command(MAV_CMD_GUIDED_CHANGE_ALTITUDE, 3, 0.0, 0.0, 0.0, 0.0, 0, 0, init.alt_m),
            ):
                emu.handle_command(c)


def run(args: argparse.Namespace) -> int:
    """Run the vehicles; 0 on a clean stop, 2 on bad arguments (one line on stderr)."""
    try:
        opts = _parse(args)
    except InvalidValueError as exc:
        print(f"uavform sitl: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    if opts.control_stdin and not _wait_start_line(stop):
        return 0  # stdin closed (or 'stop') before 'start': nothing was started
    server = SitlServer(opts.configs)
    try:
        server.start()
    except InvalidValueError as exc:  # e.g. an aircraft that cannot be started there
        print(f"uavform sitl: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.filename is not None:  # the telemetry log, not a socket
            what = f"--tlog: got {exc.filename!r}; allowed: a writable file path"
        else:
            what = f"--port: got {opts.configs[0].port}; allowed: free UDP ports"
        print(f"uavform sitl: {what} ({exc.strerror})", file=sys.stderr)
        return 2
    if opts.hold_initial:
        _hold_initial(server)
    if opts.control_stdin:
        threading.Thread(
            target=_watch_stdin, args=(stop, server), name="stdin", daemon=True
        ).start()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    first = opts.configs[0]
    model = f"jsbsim:{first.aircraft}" if first.model == "jsbsim" else first.model
    print(
        f"uavform sitl: {len(opts.configs)} {first.firmware.value} vehicle(s) "
        f"({model}) on udp 127.0.0.1:{server.vehicles[0].port}"
        f"{'-' + str(server.vehicles[-1].port) if len(opts.configs) > 1 else ''}, "
        f"speedup {first.speedup:g}",
        flush=True,
    )
    tty = sys.stdout.isatty()
    t_end = None if opts.duration_s is None else time.monotonic() + opts.duration_s
    last_line = 0.0
    try:
        while not stop.is_set():
            timeout = 1.0 if t_end is None else max(0.0, min(1.0, t_end - time.monotonic()))
            if stop.wait(timeout) or (t_end is not None and time.monotonic() >= t_end):
                break
            if server.error is not None:
                print(f"uavform sitl: loop failed: {server.error!r}", file=sys.stderr)
                return 1
            if opts.quiet:
                continue
            now = time.monotonic()
            if tty:
                print("\r" + _status(server), end="", flush=True)
            elif now - last_line >= 5.0:
                print(_status(server), flush=True)
                last_line = now
    finally:
        server.stop()
        if tty and not opts.quiet:
            print()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sim.sitl", description="SITL vehicles that speak MAVLink"
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))
