"""Checks shared by the adapter tests."""

import time

from uavform.autopilot import AutopilotMode

HEARTBEAT_TIMEOUT_S = 1.5


def assert_link_loss_detected(srv, make_adapter) -> None:
    """Start the SITL, connect ``make_adapter(port)`` (built with ``HEARTBEAT_TIMEOUT_S``),
    stop the SITL: the adapter must report the loss within its timeout (+0.2 s) and enter
    FAILSAFE."""
    srv.start()
    ap = make_adapter(srv.vehicles[0].port)
    try:
        ap.connect(5.0)
        assert ap.link_alive
        srv.stop()
        t = time.monotonic()
        assert ap.link.link_lost.wait(3.0)
        assert time.monotonic() - t <= HEARTBEAT_TIMEOUT_S + 0.2
        assert not ap.link_alive and ap.mode is AutopilotMode.FAILSAFE
    finally:
        ap.close()
        srv.stop()
