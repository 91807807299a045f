"""``uavform sitl`` / ``python -m sim.sitl``: run SITL vehicles until interrupted."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass

from sim.sitl.config import Firmware, GeoPoint, SitlConfig
from sim.sitl.server import SitlServer
from uavform.errors import InvalidValueError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``sitl`` options (values are validated by :func:`run`, one line per error)."""
    parser.add_argument("--model", required=True, help="holding | unicycle")
    parser.add_argument(
        "--firmware", default=None, help="arduplane | ardurover (default: by model)"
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


@dataclass(frozen=True)
class _Opts:
    configs: list[SitlConfig]
    duration_s: float | None
    quiet: bool


def _num(name: str, text: str, allowed: str, *, integer: bool = False) -> float:
    try:
        v = int(text) if integer else float(text)
    except (TypeError, ValueError):
        raise InvalidValueError(name, text, allowed) from None
    if not math.isfinite(v):
        raise InvalidValueError(name, text, allowed)
    return v


def _parse(args: argparse.Namespace) -> _Opts:
    if args.model not in ("holding", "unicycle"):
        raise InvalidValueError("--model", args.model, "holding | unicycle")
    fw_text = args.firmware or ("arduplane" if args.model == "holding" else "ardurover")
    try:
        firmware = Firmware(fw_text)
    except ValueError:
        raise InvalidValueError("--firmware", fw_text, "arduplane | ardurover") from None
    if firmware is Firmware.ARDUPLANE and args.model == "unicycle":
        raise InvalidValueError("--model", args.model, "holding with --firmware arduplane")
    parts = str(args.home).split(",")
    home_allowed = "LAT,LON,ALT: lat in [-90, 90], lon in [-180, 180] degrees, alt in m"
    if len(parts) != 3:
        raise InvalidValueError("--home", args.home, home_allowed)
    try:
        lat, lon, alt = (_num("--home", p, home_allowed) for p in parts)
    except InvalidValueError:
        raise InvalidValueError("--home", args.home, home_allowed) from None
    try:
        home = GeoPoint(lat, lon, alt)
    except InvalidValueError:
        raise InvalidValueError("--home", args.home, home_allowed) from None
    count = int(_num("--count", args.count, "an integer in [1, 250]", integer=True))
    if not 1 <= count <= 250:
        raise InvalidValueError("--count", args.count, "an integer in [1, 250]")
    port = int(_num("--port", args.port, "an integer in [1, 65535]", integer=True))
    if not (port >= 1 and port + count - 1 <= 65535):
        raise InvalidValueError("--port", args.port, f"an integer in [1, {65536 - count}]")
    sysid = int(_num("--sysid", args.sysid, "an integer in [1, 255]", integer=True))
    if not (sysid >= 1 and sysid + count - 1 <= 255):
        raise InvalidValueError("--sysid", args.sysid, f"an integer in [1, {256 - count}]")
    speedup = _num("--speedup", args.speedup, "a number in (0, 1000]")
    if not 0.0 < speedup <= 1000.0:
        raise InvalidValueError("--speedup", args.speedup, "a number in (0, 1000]")
    prearm = _num("--prearm-s", args.prearm_s, "a number >= 0")
    if prearm < 0.0:
        raise InvalidValueError("--prearm-s", args.prearm_s, "a number >= 0")
    duration = None
    if args.duration is not None:
        duration = _num("--duration", args.duration, "a number of seconds > 0")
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
    configs = []
    for i in range(count):
        tlog = args.tlog
        if tlog is not None and count > 1:
            stem, dot, ext = tlog.rpartition(".")
            tlog = f"{stem}-{sysid + i}.{ext}" if dot else f"{tlog}-{sysid + i}"
        configs.append(
            SitlConfig(
                model=args.model,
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
            )
        )
    return _Opts(configs, duration, bool(args.quiet))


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


def run(args: argparse.Namespace) -> int:
    """Run the vehicles; 0 on a clean stop, 2 on bad arguments (one line on stderr)."""
    try:
        opts = _parse(args)
    except InvalidValueError as exc:
        print(f"uavform sitl: {exc}", file=sys.stderr)
        return 2
    server = SitlServer(opts.configs)
    try:
        server.start()
    except OSError as exc:
        print(
            f"uavform sitl: --port: got {opts.configs[0].port}; allowed: free UDP ports "
            f"({exc.strerror})",
            file=sys.stderr,
        )
        return 2
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    first = opts.configs[0]
    print(
        f"uavform sitl: {len(opts.configs)} {first.firmware.value} vehicle(s) "
        f"({first.model}) on udp 127.0.0.1:{server.vehicles[0].port}"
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
