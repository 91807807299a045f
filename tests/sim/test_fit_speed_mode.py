"""sim/sitl/fit_speed_mode: the TECS speed-channel fit recovers the plant it is fitted to."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from sim.sitl.config import PlantParams
from sim.sitl.fit_speed_mode import NAMES, main, windows
from sim.sitl.plant import PlaneAirframe, PlaneDemand
from uavform.app.identify import SAMPLE_COLUMNS
from uavform.models import HoldingParams
from uavform.types import VehicleLimits

DT, SAMPLE = 0.02, 5  # the airframe's step; a row every 0.1 s, as identify records


def write_steps(path, plant: PlantParams) -> None:
    """20 → 23 → 20 → 17 → 20 m/s of ground speed, 20 s each, a turn step in between (not
    a window: the turn's command changes inside it), as ``uavform identify`` writes them."""
    af = PlaneAirframe(plant, HoldingParams(), VehicleLimits(10.0, 30.0), DT, realistic=True)
    s = af.initial(0.0, 0.0, 100.0, 0.0, 20.0 / plant.eas2tas)
    plan = [(20.0, 0.0), (23.0, 0.0), (20.0, 0.0), (17.0, 0.0), (20.0, 0.0), (20.0, 0.2)]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(SAMPLE_COLUMNS)
        k = 0
        for v_c, roll in plan:
            for _ in range(round(20.0 / DT)):
                if k % SAMPLE == 0:
                    gs = af.ground_speed_mps(s)
                    w.writerow((k * DT, gs, s.turn_rate_rad_s, s.alt_m, v_c, roll, 100.0, "x"))
                s = af.step(s, PlaneDemand(roll, v_c / plant.eas2tas, 100.0))
                k += 1


def test_the_fit_recovers_the_plant(tmp_path, capsys):
    plant = PlantParams()
    steps = tmp_path / "steps.csv"
    write_steps(steps, plant)
    assert len(windows(steps)) == 4  # the four speed changes; not the turn
    png = tmp_path / "fit.png"
    assert main([str(steps), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    got = {line.split()[0]: float(line.split()[1]) for line in out.splitlines()[1:7]}
    assert list(got) == list(NAMES)
    want = {
        "up_mps2": plant.speed_rate_up_mps2 * plant.eas2tas,  # on ground speed
        "down_mps2": plant.speed_rate_down_mps2 * plant.eas2tas,
        "lag_s": plant.speed_lag_s,
        "freq_rad_s": plant.speed_mode_freq_rad_s,
        "damping": plant.speed_mode_damping,
        "zero_gain": plant.speed_mode_zero_gain,
    }
    # the lag is the one the 0.1 s rows hardly see (0.42 s fitted for 0.30): to 0.15 s
    assert got.pop("lag_s") == pytest.approx(want.pop("lag_s"), abs=0.15)
    for name, x in want.items():  # measured: 0.0 %, 0.0 %, 2.0 %, 1.2 %, 4.1 %
        assert got[name] == pytest.approx(x, rel=0.05), name
    rms = float(out.split("RMS ")[1].split()[0])
    assert rms < 0.02
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_input_exits_2_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "steps.csv"
    bad.write_text("t_s,speed_mps\n0.0,20.0\n")
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fit_speed_mode: error: ") and str(bad) in err
    flat = tmp_path / "flat.csv"
    with open(flat, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(SAMPLE_COLUMNS)
        for t in np.arange(0.0, 10.0, 0.1):
            w.writerow((t, 20.0, 0.0, 100.0, 20.0, 0.0, 100.0, "trim"))
    assert main([str(flat)]) == 2
    assert "no speed step" in capsys.readouterr().err
