"""A real GCS (MAVProxy) on a SITL vehicle: it sees mode and position and switches to GUIDED."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time

import pytest

from sim.sitl import Firmware, GeoPoint, PlaneMode, SitlConfig, SitlServer

pytestmark = [pytest.mark.mavlink, pytest.mark.mavproxy]

MAVPROXY = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")


class Lines:
    """MAVProxy's output, line by line, read by a thread; wait for a line with timeouts."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(proc,), daemon=True).start()

    def _pump(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.q.put(line)

    def wait(self, pred, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.q.get(timeout=left)
            except queue.Empty:
                break
            self.seen.append(line)
            if pred(line):
                return line
        raise AssertionError("MAVProxy never printed it; output:\n" + "".join(self.seen[-40:]))


@pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy not installed")
def test_mavproxy_sees_mode_and_position_and_switches_to_guided(tmp_path) -> None:
    cfg = SitlConfig(
        model="holding", firmware=Firmware.ARDUPLANE, home=GeoPoint(47.25, 8.5, 430.0), port=0,
        speedup=5.0, prearm_s=2.0,
    )  # fmt: skip
    with SitlServer([cfg]) as srv:
        h = srv.vehicle(1)
        proc = subprocess.Popen(
            [sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{h.port}", "--nodtr",
             "--default-modules=mode,cmdlong,param", f"--logfile={tmp_path / 'mp.tlog'}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=tmp_path, env={**os.environ, "HOME": str(tmp_path)},
        )  # fmt: skip
        try:
            out = Lines(proc)
            out.wait(lambda s: "online system 1" in s, 30.0)
            out.wait(lambda s: "MANUAL>" in s or "Mode MANUAL" in s, 20.0)
            assert proc.stdin is not None
            proc.stdin.write("mode GUIDED\n")
            proc.stdin.flush()
            out.wait(lambda s: "GUIDED>" in s or "Mode GUIDED" in s, 20.0)
            assert srv.wait_for(lambda: h.mode == PlaneMode.GUIDED, 10.0)
            proc.stdin.write("status GLOBAL_POSITION_INT\n")
            proc.stdin.flush()
            line = out.wait(lambda s: "GLOBAL_POSITION_INT {" in s, 20.0)
            assert "lat : 472500000" in line and "lon : 85000000" in line
            assert "alt : 430000" in line
        finally:
            proc.kill()
            proc.wait(10)
