"""MAVLink 2 signing (key files; unsigned commands refused by a signing vehicle) and .tlog
recording read back by mavlogdump.py."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from bridges.mavlink import AdapterConfig, ArduPlaneAutopilot, GeoPoint, LinkConfig
from bridges.mavlink.signing import load_signing_key, parse_signing_key
from uavform.errors import ConfigError, LinkError
from uavform.types import HoldCommand, VehicleLimits

sitl = pytest.importorskip("sim.sitl")
pytestmark = pytest.mark.mavlink
HOME = GeoPoint(-35.363262, 149.165237, 584.0)
KEY = bytes(range(1, 33))


def server(key=None, tlog=None):
    from sim.vehicle import InitialState

    return sitl.SitlServer(
        [
            sitl.SitlConfig(
                model="holding",
                firmware=sitl.Firmware.ARDUPLANE,
                home=sitl.GeoPoint(HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m),
                port=0,
                limits=VehicleLimits(15.0, 30.0),
                initial=InitialState(0.0, 0.0, 100.0, 0.0, 20.0),
                start_airborne_guided=True,
                signing_key=key,
                tlog_path=tlog,
            )
        ]
    )


def adapter(port, **link):
    cfg = AdapterConfig(
        LinkConfig(f"udpout:127.0.0.1:{port}", **link),
        HOME,
        limits=VehicleLimits(15.0, 30.0),
        command_timeout_s=0.3,
        command_retries=1,
    )
    return ArduPlaneAutopilot(cfg)


def test_key_file_formats(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    assert load_signing_key(raw) == KEY == load_signing_key(hexf)
    with pytest.raises(ConfigError, match="32 raw bytes or 64 hexadecimal"):
        parse_signing_key(b"short")
    with pytest.raises(ConfigError, match="signing_key_file"):
        load_signing_key(tmp_path / "missing.key")


def test_unsigned_command_refused_signed_accepted(tmp_path):
    keyfile = tmp_path / "fleet.key"
    keyfile.write_bytes(KEY)
    with server(key=KEY) as srv:
        h = srv.vehicles[0]
        bare = adapter(h.port)
        try:
            bare.connect(5.0, request_rates=False)  # the vehicle's signed heartbeats parse
            with pytest.raises(LinkError, match="signing"):
                bare.change_speed(22.0)
            assert h.stats.rx_unsigned_rejected > 0
            assert h.stats.commands_accepted == 0
        finally:
            bare.close()
        signed = adapter(h.port, signing_key_file=str(keyfile))
        try:
            signed.bring_up(HoldCommand(22.0, 0.0, 100.0), timeout_s=10.0)
            signed.change_speed(22.0)
            assert h.stats.commands_accepted > 0
        finally:
            signed.close()


def test_tlog_read_back_by_mavlogdump(tmp_path):
    tlog = tmp_path / "session.tlog"
    with server() as srv:
        ap = adapter(srv.vehicles[0].port, tlog_path=str(tlog))
        try:
            ap.bring_up(HoldCommand(22.0, 0.05, 100.0), timeout_s=10.0)
            ap.send(HoldCommand(23.0, 0.05, 100.0))
            assert ap.link.wait_until(lambda: ap.link.rx_counts.get("ATTITUDE", 0) > 10, 5.0)
        finally:
            ap.close()
    assert ap.link.tlog.count > 20
    tool = Path(sys.executable).with_name("mavlogdump.py")
    out = subprocess.run(
        [
            sys.executable,
            str(tool),
            "--types",
            "HEARTBEAT,COMMAND_INT,COMMAND_ACK,ATTITUDE",
            str(tlog),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "MAVLINK20": "1"},
    )
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert "ATTITUDE" in text and "COMMAND_ACK" in text
    assert "MAV_CMD_GUIDED_CHANGE_SPEED" in text or "command : 43000" in text  # our side too
    assert "type : 6" in text or "MAV_TYPE_GCS" in text  # our GCS heartbeat was logged
