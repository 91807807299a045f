"""``python -m sim.sitl`` / ``uavform sitl``: argument errors, status line, a real client."""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys

import pytest
from pymavlink import mavutil

from sim.sitl import cli, cli_values

# MAVLink 2 from the first packet: mavutil otherwise starts in v1 and, on the first v2 packet,
# swaps its MAVLink object — which drops a signing set-up done before that.
os.environ["MAVLINK20"] = "1"
mavutil.set_dialect("ardupilotmega")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(argv: list[str], capsys) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    rc = cli.run(parser.parse_args(argv))
    return rc, capsys.readouterr().err


BASE = ["--model", "holding", "--home", "47,8,400", "--port", "14550"]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (["--model", "boat"], "--model"),
        (["--firmware", "px5"], "--firmware"),
        (["--home", "47,8"], "--home"),
        (["--home", "95,8,400"], "--home"),
        (["--port", "0"], "--port"),
        (["--port", "x"], "--port"),
        (["--sysid", "300"], "--sysid"),
        (["--speedup", "-1"], "--speedup"),
        (["--speedup", "nan"], "--speedup"),
        (["--count", "0"], "--count"),
        (["--signing-key", "/nonexistent/key"], "--signing-key"),
        (["--model", "unicycle", "--firmware", "arduplane"], "--model"),
        (["--speed-resonance", "4.68"], "--speed-resonance"),
        (["--speed-resonance", "0,0.14"], "--speed-resonance"),
        (["--speed-resonance", "4.68,1.0"], "--speed-resonance"),
        (["--speed-resonance", "4.68,x"], "--speed-resonance"),
    ],
)
def test_bad_values_exit_2_with_one_line(change, field, capsys) -> None:
    argv = list(BASE)
    for i in range(0, len(change), 2):
        if change[i] in argv:
            argv[argv.index(change[i]) + 1] = change[i + 1]
        else:
            argv += change[i : i + 2]
    rc, err = _run(argv, capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "allowed" in lines[0]


def test_speed_resonance_reaches_the_plant_with_the_bank_limit() -> None:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args([*BASE, "--speed-resonance", "4.68,0.14", "--roll-limit-deg", "30"])
    plant = cli_values.parse_physical(args)[3]
    assert (plant.speed_resonance_freq_rad_s, plant.speed_resonance_damping) == (4.68, 0.14)
    assert plant.roll_limit_rad == pytest.approx(0.5235987755982988)
    assert cli_values.parse_physical(parser.parse_args(BASE))[3] is None  # the default plant: none


def test_short_signing_key_is_refused(tmp_path, capsys) -> None:
    key = tmp_path / "k"
    key.write_bytes(b"short")
    rc, err = _run([*BASE, "--signing-key", str(key)], capsys)
    assert rc == 2 and "32 bytes" in err


@pytest.mark.mavlink
def test_module_runs_serves_and_stops(tmp_path) -> None:
    port = _free_port()
    key = tmp_path / "key.hex"
    key.write_text(bytes(range(32)).hex())
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.sitl", "--model", "unicycle", "--home", "47,8,400",
         "--port", str(port), "--speedup", "5", "--duration", "20", "--signing-key", str(key),
         "--tlog", str(tmp_path / "r.tlog"), "--prearm-s", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        banner = proc.stdout.readline()
        assert "ardurover" in banner and str(port) in banner
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        c.setup_signing(bytes(range(32)), sign_outgoing=True)
        c.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.type == 10 and hb._signed
        status = proc.stdout.readline()
        assert "sysid 1" in status and "peers 1" in status
        c.close()
    finally:
        proc.terminate()
        rc = proc.wait(15)
    assert rc == 0
    assert (tmp_path / "r.tlog").stat().st_size > 0
