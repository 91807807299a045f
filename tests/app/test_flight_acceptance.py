"""Issue 8's acceptance flights (configs/flight/arduplane_{c1,c2,c3}_turns.toml): a 100 m
slot at 5π/4 held through four 90° turns at 0.08 rad/s — RMS range error ≤ 3 m, max ≤ 10 m,
RMS bearing error ≤ 0.03 rad after acquisition, never lost, commands within limits and not
chattering between them — on the first-order model (lockstep) and on the ArduPlane-like
realistic SITL plant over MAVLink (stepped clock).  Measured figures: docs/flight.md."""

from __future__ import annotations

import csv
import json
import os

import pytest

from tests.app.test_via_mavlink import sitl_children
from uavform.app import config
from uavform.app.cli import main

CONFIGS = ["flight/arduplane_c1_turns", "flight/arduplane_c2_turns", "flight/arduplane_c3_turns"]


def _check(out, rms_l=3.0, max_l=10.0, rms_b=0.03):
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete"
    wing = summary["followers"]["wing"]
    assert wing["metrics_from_s"] == 20.0
    assert wing["rms_range_error_m"] <= rms_l
    assert wing["max_abs_range_error_m"] <= max_l
    assert wing["rms_bearing_error_rad"] <= rms_b
    assert not any(e.startswith("link_") for e in wing["events"])
    with (out / "log.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["vehicle"] == "wing" and float(r["t_s"]) > 20]
    v = [float(r["cmd_speed_mps"]) for r in rows]
    w = [float(r["cmd_turn_rate_rad_s"]) for r in rows]
    assert min(v) >= 10.0 and max(v) <= 30.0 and max(map(abs, w)) <= 0.3 + 1e-12
    # no limit cycle: the turn command sits at its limit on < 5 % of the ticks
    assert sum(abs(x) >= 0.3 - 1e-9 for x in w) < 0.05 * len(w)
    return wing


@pytest.mark.parametrize("name", CONFIGS)
def test_acceptance_on_the_first_order_model(tmp_path, name):
    out = tmp_path / "run"
    assert main(["simulate", str(config.resolve(name)), "--out", str(out), "--quiet",
                 "--no-plots"]) == 0  # fmt: skip
    _check(out, rms_l=1.5, max_l=3.0, rms_b=0.025)


@pytest.mark.mavlink
@pytest.mark.slow
@pytest.mark.parametrize("name", CONFIGS)
def test_acceptance_on_the_realistic_sitl_plant(tmp_path, capsys, name):
    """Both planes `uavform sitl` processes (the ArduPlane-like plant), stepped clock."""
    out = tmp_path / "run"
    rc = main(["simulate", str(config.resolve(name)), "--via", "mavlink", "--clock", "stepped",
               "--speedup", "20", "--out", str(out), "--quiet", "--no-plots"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err[-2000:]
    assert sitl_children(os.getpid()) == []
    _check(out)
