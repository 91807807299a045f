"""Checks shared by the adapter tests."""

import time

from uavform.autopilot import AutopilotMode

HEARTBEAT_TIMEOUT_S = 1.5
#: how late the loss may be reported on a loaded machine (the reader thread polls every
#: 20 ms; a busy machine can hold it off far longer, so the bound is load-tolerant)
LOSS_SLACK_S = 1.5


def assert_link_loss_detected(srv, make_adapter) -> None:
    """Start the SITL, connect ``make_adapter(port)`` (built with ``HEARTBEAT_TIMEOUT_S``),
    stop the SITL: the adapter must report the loss no earlier than its timeout after the
    last heartbeat, within a load-tolerant slack after it, and enter FAILSAFE."""
    srv.start()
    ap = make_adapter(srv.vehicles[0].port)
    try:
        ap.connect(5.0)
        assert ap.link_alive
        srv.stop()
        t = time.monotonic()
        assert ap.link.link_lost.wait(HEARTBEAT_TIMEOUT_S + LOSS_SLACK_S + 5.0)
        lost_after_s = time.monotonic() - ap.link.last_heartbeat_local_s
        assert lost_after_s >= HEARTBEAT_TIMEOUT_S - 0.05  # never judged early
        assert time.monotonic() - t <= HEARTBEAT_TIMEOUT_S + LOSS_SLACK_S
        assert not ap.link_alive and ap.mode is AutopilotMode.FAILSAFE
    finally:
        ap.close()
        srv.stop()
