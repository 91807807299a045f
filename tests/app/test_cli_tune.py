"""``uavform tune``: the table, tune.json and margins.png, exit codes; ``simulate --tuned``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from uavform.app import config
from uavform.app.cli import main
from uavform.app.outputs import RUN_MARKER

REAL = str(config.CONFIG_ROOT / "profiles" / "arduplane_real_sitl.toml")


@pytest.fixture(scope="module")
def tuned_c1(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("tune") / "c1"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(
            ["tune", "flight/arduplane_c1_turns", "--profile", REAL, "--points", "3",
             "--out", str(out), "--quiet"]
        )  # fmt: skip
    assert rc == 0
    return out, buf.getvalue()


def test_tune_prints_the_table_and_writes_json_and_plot(tuned_c1) -> None:
    out, stdout = tuned_c1
    lines = stdout.splitlines()
    assert "follower wing (C1)" in lines[0] and "turn 0.278 s" in lines[0]
    hand = next(x for x in lines if x.startswith("hand "))
    tuned = next(x for x in lines if x.startswith("tuned "))
    assert "k1=1.000 k2=1.000" in hand  # the config's K = 1
    assert tuned.rstrip().endswith("yes")
    doc = json.loads((out / "tune.json").read_text())
    assert doc["follower"] == "wing" and doc["controller"] == "C1"
    assert doc["margin_factor"] == 2.0
    assert doc["dead_time_s"]["turn_rate"] == pytest.approx(0.2777, abs=1e-3)
    turn = doc["tuned"]["margins"][1]
    assert turn["channel"] == "turn_rate"
    assert turn["delay_margin_s"] >= 2.0 * turn["dead_time_s"]
    assert doc["tuned"]["violations"] == []
    assert doc["tuned"]["dead_time_factor"] >= 2.0
    # the loop with the predictor (uavform.tuning_predictor): a line per gain set, in the
    # plant's dead time; the config's gains tolerate 0-0.975 s around its 0.4 s
    assert any(x.startswith("  hand: with the predictor (d̂ 0.40 s)") for x in lines)
    assert any(x.startswith("  tuned: with the predictor") for x in lines)
    hand_p = doc["predictor"]["hand"]
    assert hand_p["predicted_s"] == pytest.approx(0.4)
    assert hand_p["low_s"] == 0.0 and 0.9 < hand_p["high_s"] < 1.1
    assert hand_p["at_identified"]["modulus"] < 1.0
    assert doc["tuned_gains"] == doc["tuned"]["gains"]
    assert set(doc["tuned_gains"]) == {"k1", "k2"}
    assert doc["tuned"]["decay_rate_per_s"] >= doc["hand"]["decay_rate_per_s"]
    assert (out / "margins.png").stat().st_size > 10_000
    assert (out / RUN_MARKER).is_file()


@pytest.mark.parametrize(
    ("argv", "field", "allowed"),
    [
        (["flight/arduplane_c1_turns", "--follower", "nobody"], "--follower", "wing"),
        (["thesis/ch5_dmpc_chain5", "--follower", "2"], "formation.2.controller.type", "C1 | C2"),
        (["thesis/ch4_c2_turns"], "--profile", "hold.profile"),
        (["flight/arduplane_c1_turns", "--margin-factor", "-1"], "--margin-factor", "> 0"),
        (["flight/arduplane_c1_turns", "--points", "1"], "--points", "[3, 25]"),
        (["flight/arduplane_c1_turns", "--predictor-margin", "0"], "--predictor-margin", "> 0"),
        (
            [
                "flight/arduplane_c1_turns",
                "--profile",
                REAL,
                "--predictor-margin",
                "1.0",
                "--points",
                "3",
            ],
            "predictor.margin_s",
            "the identified dead time ± 1 s",
        ),
        (["flight/arduplane_c1_turns", "--profile", "/nonexistent.toml"], "--profile", "readable"),
        (
            [
                "flight/arduplane_c1_turns",
                "--profile",
                REAL,
                "--margin-factor",
                "4",
                "--points",
                "3",
            ],
            "turn_rate.delay_margin_s",
            "4 × the identified dead time",
        ),
    ],
)
def test_bad_input_exits_2_naming_the_field(tmp_path, capsys, argv, field, allowed) -> None:
    out = tmp_path / "t"
    assert main(["tune", *argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"uavform: error: {field}: ")
    assert allowed in err[0]
    assert not out.exists()


def test_a_predictor_margin_keeps_the_loop_with_its_predictor_stable(tmp_path, capsys) -> None:
    """``--predictor-margin 0.1`` against the real-firmware profile (identified 0.278 s):
    the tuned gains keep the loop with the predictor stable over 0.178-0.378 s — without it
    the fastest gains (K 2.1) were stable for 0.225-0.575 s only (docs/tuning.md)."""
    out = tmp_path / "t"
    argv = ["tune", "flight/arduplane_c1_turns", "--profile", REAL, "--points", "5",
            "--predictor-margin", "0.1", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((out / "tune.json").read_text())
    assert doc["predictor_margin_s"] == 0.1
    tuned = doc["predictor"]["tuned"]
    assert tuned["low_s"] <= 0.278 - 0.1 and tuned["high_s"] >= 0.278 + 0.1
    assert doc["tuned"]["violations"] == []


def test_infeasible_prints_the_hand_gains_first(tmp_path, capsys) -> None:
    argv = ["tune", "flight/arduplane_c3_turns", "--profile", REAL, "--margin-factor", "4",
            "--points", "3", "--out", str(tmp_path / "t"), "--quiet"]  # fmt: skip
    assert main(argv) == 2
    captured = capsys.readouterr()
    hand = next(x for x in captured.out.splitlines() if x.startswith("hand "))
    assert "turn_rate.delay_margin_s" in hand
    assert "turn_rate.delay_margin_s" in captured.err


def test_a_measured_resonance_is_printed_and_closes_no_speed_loop(tmp_path, capsys) -> None:
    """Real ArduPlane SITL's profile with its sine dwells (14 points): tune fits their
    resonance (≈ 0.75 Hz, ζ ≈ 0.14) into the speed channel, and with it C1's loop is
    unstable for every gain of the grid (docs/tuning.md)."""
    real = str(config.CONFIG_ROOT / "profiles" / "arduplane_real_sitl_tecs.toml")
    argv = ["tune", "flight/arduplane_c1_turns", "--profile", real, "--points", "3",
            "--out", str(tmp_path / "t"), "--quiet"]  # fmt: skip
    assert main(argv) == 2
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "measured response's resonance" in x)
    w = float(line.split("resonance ")[1].split(" rad/s")[0])
    assert 2 * math.pi * 0.65 < w < 2 * math.pi * 0.85 and "14 points" in line
    assert "unstable" in next(x for x in out.splitlines() if x.startswith("hand "))


def _simulate(out: Path, *extra: str) -> dict:
    argv = ["simulate", "flight/arduplane_c1_turns", "--set", "scenario.duration_s=60",
            "--no-plots", "--quiet", "--out", str(out), *extra]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "summary.json").read_text())


def test_simulate_tuned_flies_and_records_the_gains(tuned_c1, tmp_path, capsys) -> None:
    tune_dir, _ = tuned_c1
    gains = json.loads((tune_dir / "tune.json").read_text())["tuned_gains"]
    assert gains != {"k1": 1.0, "k2": 1.0}
    tuned = _simulate(tmp_path / "tuned", "--tuned", str(tune_dir))
    hand = _simulate(tmp_path / "hand")
    capsys.readouterr()
    assert tuned["gains"] == "tuned"
    assert tuned["tuned_gains"] == {"wing": gains}
    assert tuned["tune_file"].endswith("tune.json")
    assert "gains" not in hand
    # the gains changed the flight
    key = "rms_range_error_m"
    assert tuned["followers"]["wing"][key] != hand["followers"]["wing"][key]


def test_tuned_gains_of_another_controller_are_refused(tuned_c1, tmp_path, capsys) -> None:
    tune_dir, _ = tuned_c1
    argv = ["simulate", "flight/arduplane_c2_turns", "--tuned", str(tune_dir), "--quiet",
            "--out", str(tmp_path / "s")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--tuned" in err and "wing flies C2 here" in err
    assert main(["simulate", "flight/arduplane_c1_turns", "--tuned", str(tmp_path)]) == 2
    assert "a `uavform tune` output directory" in capsys.readouterr().err
