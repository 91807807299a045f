"""No command field value can kill a SITL vehicle (issue 10, defect 1): every handler is
fuzzed with NaN, ±inf, huge and ordinary values, in and out of GUIDED; and over real UDP a
DO_SET_MODE with NaN is DENIED while every vehicle of the process keeps flying."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.sitl.config import Firmware, GeoPoint, SitlConfig
from sim.sitl.firmware import (
    ACCEPTED,
    DENIED,
    FAILED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    UNSUPPORTED,
    Command,
    make_emulator,
)
from sim.vehicle import InitialState

HOME = GeoPoint(47.0, 8.0, 400.0)
RESULTS = {ACCEPTED, DENIED, FAILED, UNSUPPORTED, mav.MAV_RESULT_TEMPORARILY_REJECTED}
COMMANDS = [
    mav.MAV_CMD_DO_SET_MODE,
    mav.MAV_CMD_COMPONENT_ARM_DISARM,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_NAV_LOITER_UNLIM,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_MISSION_START,
    mav.MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_HEADING,
]
value = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -1.0, 1.0, 2989.0]),
    st.floats(allow_nan=True, allow_infinity=True),
)


def emulator(firmware: Firmware, airborne: bool):
    model = "holding" if firmware is not Firmware.ARDUROVER else "unicycle"
    init = InitialState(0.0, 0.0, 100.0 if model == "holding" else 0.0, 0.0, 20.0 if
                        firmware is Firmware.ARDUPLANE else 0.0)  # fmt: skip
    return make_emulator(
        SitlConfig(
            model=model,
            firmware=firmware,
            home=HOME,
            port=0,
            start_airborne_guided=airborne,
            initial=init if airborne else None,
        )
    )


@pytest.mark.parametrize("firmware", list(Firmware))
@pytest.mark.parametrize("airborne", [False, True])
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    command=st.one_of(st.sampled_from(COMMANDS), st.integers(0, 65535)),
    frame=st.integers(0, 255),
    params=st.tuples(value, value, value, value, value, value, value),
)
def test_no_command_value_raises(firmware, airborne, command, frame, params):
    emu = emulator(firmware, airborne)
    result = emu.handle_command(Command(command, frame, *params))
    assert result in RESULTS
    emu.step(emu.cfg.physics_dt_s)  # and the vehicle still steps, with a finite state
    s = emu.vehicle_state()
    assert all(math.isfinite(x) for x in (s.north_m, s.east_m, s.alt_m, s.speed_mps))


@pytest.mark.parametrize(
    "command",
    [MAV_CMD_GUIDED_CHANGE_SPEED, MAV_CMD_GUIDED_CHANGE_ALTITUDE, MAV_CMD_GUIDED_CHANGE_HEADING],
)
def test_guided_change_with_nan_rate_is_denied(command):
    emu = emulator(Firmware.ARDUPLANE, True)
    good = {MAV_CMD_GUIDED_CHANGE_SPEED: (0.0, 20.0), MAV_CMD_GUIDED_CHANGE_HEADING: (1.0, 90.0)}
    p1, p2 = good.get(command, (0.0, 0.0))
    z = 120.0 if command == MAV_CMD_GUIDED_CHANGE_ALTITUDE else 0.0
    c = Command(command, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, p1, p2, math.nan, 0.0, 0.0, 0.0, z)
    assert emu.handle_command(c) == DENIED
    assert emu.handle_command(Command(command, c.frame, p1, p2, 0.0, 0.0, 0.0, 0.0, z)) == ACCEPTED


@pytest.mark.mavlink
def test_nan_set_mode_over_udp_is_denied_and_every_vehicle_lives():
    from sim.sitl import SitlServer

    cfgs = [
        SitlConfig(
            model="holding",
            firmware=Firmware.ARDUPLANE,
            home=HOME,
            port=0,
            sysid=1 + i,
            start_airborne_guided=True,
            initial=InitialState(0.0, 0.0, 100.0, 0.0, 20.0),
        )
        for i in range(3)
    ]
    with SitlServer(cfgs) as srv:
        conns = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{h.port}") for h in srv.vehicles]
        try:
            for c in conns:
                c.mav.heartbeat_send(6, 8, 0, 0, 0)
            first = conns[0]
            first.mav.command_long_send(1, 1, 176, 0, math.nan, 15, 0, 0, 0, 0, 0)
            ack = first.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
            assert ack is not None and ack.command == 176 and ack.result == DENIED
            first.mav.command_long_send(1, 1, 176, 0, 1, math.inf, 0, 0, 0, 0, 0)
            ack = first.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
            assert ack is not None and ack.result == DENIED
            assert srv.error is None
            for c, h in zip(conns, srv.vehicles, strict=True):  # all three still stream
                t0 = h.time_boot_ms
                m = c.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5.0)
                assert m is not None
                assert srv.wait_for(lambda h=h, t0=t0: h.time_boot_ms > t0 + 100, 5.0)
        finally:
            for c in conns:
                c.close()
