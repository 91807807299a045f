"""``uavform campaign``: distributions, reproducibility from the seed (whatever the worker
count), metrics against an independent single run, bad input, interrupted campaigns."""

from __future__ import annotations

import csv
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uavform.app import config
from uavform.app.campaign import draw_runs, parse_vary, run_metrics
from uavform.app.cli import main
from uavform.app.runner import run
from uavform.errors import InvalidValueError

REPO = Path(__file__).resolve().parents[2]
BASE = ["--set", "scenario.duration_s=30", "--set", "scenario.control_period_s=0.05"]
VARY = ["--vary", "vehicles.wing.autopilot.tau_turn_s=uniform(0.25,1.0)",
        "--vary", "formation.wing.controller.hold.dead_time_s=grid(0,0.2,3)"]  # fmt: skip


def test_distributions_parse_and_draw():
    u = parse_vary("a.b=uniform(1, 2)")
    g = parse_vary("a.c=grid(0,1,3)")
    c = parse_vary("a.d=choice(C2, C3)")
    n = parse_vary("a.e=normal(0,0)")
    runs = draw_runs([u, g, c, n], 6, seed=5)
    assert all(1.0 <= r["a.b"] <= 2.0 for r in runs)
    assert [r["a.c"] for r in runs] == [0.0, 0.5, 1.0, 0.0, 0.5, 1.0]
    assert {r["a.d"] for r in runs} <= {"C2", "C3"}
    assert all(r["a.e"] == 0.0 for r in runs)
    # run i's values do not depend on how many runs are drawn
    assert draw_runs([u], 3, seed=5) == [{"a.b": r["a.b"]} for r in runs[:3]]
    assert draw_runs([u], 3, seed=6) != draw_runs([u], 3, seed=5)


@pytest.mark.parametrize(
    "text",
    ["nodist", "a=uniform(2,1)", "a=normal(0,-1)", "a=grid(0,1,0)", "a=choice()",
     "a=gauss(0,1)", "a=uniform(0,nan)", "=uniform(0,1)"],
)  # fmt: skip
def test_bad_vary_names_the_option(text):
    with pytest.raises(InvalidValueError, match="--vary"):
        parse_vary(text)


def test_metrics_match_an_independent_single_run():
    overrides = ["scenario.duration_s=30", "scenario.control_period_s=0.05"]
    values = {"vehicles.wing.autopilot.tau_turn_s": 0.6}
    path = str(config.resolve("thesis/ch4_c2_turns"))
    m = run_metrics(path, overrides, values)["wing"]
    res = run(config.load(path, [*overrides, "vehicles.wing.autopilot.tau_turn_s=0.6"]))
    rows = [r for r in res.rows if r[1] == "wing"]
    el = np.array([r[14] for r in rows])
    late = np.array([r[0] for r in rows]) >= 15.0
    assert m["rms_range_error_m"] == pytest.approx(float(np.sqrt(np.mean(el[late] ** 2))))
    assert m["max_abs_range_error_m"] == pytest.approx(float(np.max(np.abs(el))))
    assert m["final_range_error_m"] == res.followers["wing"].final_range_error_m
    assert m["failed"] == (res.followers["wing"].settle_time_s is None)


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "runs.csv", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_campaign_is_reproducible_whatever_the_workers(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for out, workers, seed in ((a, "1", "7"), (b, "2", "7"), (c, "2", "8")):
        rc = main(["campaign", "thesis/ch4_c2_turns", "--runs", "6", *VARY, *BASE,
                   "--seed", seed, "--workers", workers, "--out", str(out), "--quiet"])  # fmt: skip
        assert rc == 0
    assert (a / "runs.csv").read_text() == (b / "runs.csv").read_text()
    assert (a / "runs.csv").read_text() != (c / "runs.csv").read_text()
    rows = _rows(a)
    assert [int(r["run"]) for r in rows] == list(range(6))
    s = json.loads((a / "summary.json").read_text())
    assert s["status"] == "complete" and s["runs_done"] == 6 and 0.0 <= s["failure_rate"] <= 1.0
    p = s["followers"]["wing"]["rms_range_error_m"]
    xs = [float(r["rms_range_error_m"]) for r in rows]
    assert p["p5"] <= p["p50"] <= p["p95"] and p["p50"] == pytest.approx(float(np.median(xs)))
    for png in ("envelopes.png", "histograms.png", "failure_map.png"):
        assert (a / png).stat().st_size > 0


def test_bad_campaign_input_exit_2_naming_it(tmp_path, capsys):
    for args, field in (
        (["--runs", "0", *VARY], "--runs"),
        (["--runs", "3"], "--vary"),
        (["--runs", "3", "--vary", "vehicles.wing.nonesuch=uniform(0,1)"], "nonesuch"),
        (["--runs", "3", "--vary", "vehicles.wing.autopilot.tau_turn_s=uniform(-2,-1)"],
         "tau_turn_s"),
    ):  # fmt: skip
        out = tmp_path / "x"
        assert main(["campaign", "thesis/ch4_c2_turns", *args, "--out", str(out)]) == 2, args
        assert field in capsys.readouterr().err, args
        assert not out.exists()


def test_interrupted_campaign_keeps_the_finished_runs(tmp_path):
    out = tmp_path / "c"
    p = subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "campaign", "thesis/ch4_c2_turns",
         "--runs", "200", *VARY, "--set", "scenario.duration_s=60", "--workers", "1",
         "--out", str(out), "--no-plots"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert p.stderr is not None
        for line in p.stderr:  # progress: runs have finished
            m = re.search(r"campaign: (\d+)/200", line)
            if m and int(m.group(1)) >= 2:
                break
        else:
            raise AssertionError("no progress line")
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and 2 <= s["runs_done"] < 200
    assert len(_rows(out)) == s["runs_done"]
