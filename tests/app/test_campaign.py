"""``uavform campaign``: distributions, reproducibility from the seed (whatever the worker
count, the chunking or the executor: process pool, Dask LocalCluster, existing Dask cluster),
metrics against an independent single run, Parquet beside CSV, bad input, interrupted
campaigns, no worker process left behind."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import psutil
import pyarrow.parquet as pq
import pytest

from uavform.app import campaign_exec, config
from uavform.app.campaign import (
    METRICS,
    Vary,
    draw_runs,
    parse_vary,
    run_chunk,
    run_metrics,
    write_parquet,
)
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
         "--engine", "scalar", "--out", str(out), "--no-plots"],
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
    assert pq.read_table(out / "runs.parquet").num_rows == s["runs_done"]


def _campaign(out: Path, *args: str) -> None:
    rc = main(["campaign", "thesis/ch4_c2_turns", "--runs", "6", *VARY, *BASE, "--seed", "3",
               "--out", str(out), "--quiet", "--no-plots", *args])  # fmt: skip
    assert rc == 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """6 runs in the process pool: 1 worker, default chunks (2 runs)."""
    out = tmp_path_factory.mktemp("campaign") / "ref"
    _campaign(out, "--workers", "1")
    return out


def _same_table(a: Path, b: Path) -> None:
    assert (a / "runs.csv").read_bytes() == (b / "runs.csv").read_bytes()
    ta, tb = pq.read_table(a / "runs.parquet"), pq.read_table(b / "runs.parquet")
    assert ta.schema.equals(tb.schema) and ta.to_pylist() == tb.to_pylist()


def test_chunking_does_not_change_the_results(reference, tmp_path):
    for chunk in ("1", "3"):
        _campaign(tmp_path / chunk, "--workers", "2", "--chunk", chunk)
        _same_table(reference, tmp_path / chunk)


def test_parquet_holds_the_csv_rows_typed(reference):
    rows = _rows(reference)
    table = pq.read_table(reference / "runs.parquet")
    types = {f.name: str(f.type) for f in table.schema}
    assert types["run"] == "int64" and types["follower"] == "string"
    assert types["failed"] == "bool" and types["settle_time_s"] == "double"
    assert types["vehicles.wing.autopilot.tau_turn_s"] == "double"
    assert list(types) == list(rows[0])
    for r, t in zip(rows, table.to_pylist(), strict=True):
        assert t["run"] == int(r["run"]) and t["follower"] == r["follower"]
        assert t["failed"] == (r["failed"] == "True")
        for k in list(r)[2:-1]:
            assert t[k] == (float(r[k]) if r[k] else None), k  # exact: repr round-trips
    meta = json.loads(table.schema.metadata[b"uavform.campaign"])
    assert meta["seed"] == 3 and meta["status"] == "complete"


def test_parquet_nulls_and_strings(tmp_path):
    """An unsettled run: settle_time null; a choice of non-numbers: a string column."""
    varies = [Vary("a.kind", "choice", ("C2", 1.0)), Vary("a.x", "uniform", (0.0, 1.0))]

    def row(run, kind, x, settle):
        ms = {k: 1.5 for k in METRICS} | {"settle_time_s": settle, "failed": settle is None}
        return [run, "wing", kind, x, *(ms[k] for k in METRICS)]

    rows = [row(0, "C2", 0.25, None), row(1, 1.0, 0.5, 12.0)]
    write_parquet(tmp_path / "r.parquet", rows, varies, {"seed": 1})
    t = pq.read_table(tmp_path / "r.parquet").to_pylist()
    assert [x["a.kind"] for x in t] == ["C2", "1.0"]
    assert [x["settle_time_s"] for x in t] == [None, 12.0]
    assert [x["failed"] for x in t] == [True, False]
    write_parquet(tmp_path / "e.parquet", [], varies, {})  # a campaign cut before any run
    assert pq.read_table(tmp_path / "e.parquet").num_rows == 0


def _children() -> dict[int, psutil.Process]:
    """This process' children, but multiprocessing's resource tracker (one per process,
    ends with it)."""
    out = {}
    for c in psutil.Process().children(recursive=True):
        try:
            if "resource_tracker" not in " ".join(c.cmdline()):
                out[c.pid] = c
        except psutil.NoSuchProcess:
            pass
    return out


def test_dask_local_cluster_gives_the_process_results_and_leaves_no_worker(reference, tmp_path):
    before = _children()
    _campaign(tmp_path / "d", "--executor", "dask", "--workers", "2")
    _same_table(reference, tmp_path / "d")
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert s["executor"] == "dask" and s["runs_done"] == 6
    left = [c for pid, c in _children().items() if pid not in before]
    _, alive = psutil.wait_procs(left, timeout=10)  # the cluster is closed: they are exiting
    assert not alive, [c.cmdline() for c in alive]


def test_dask_existing_cluster_gives_the_same_results_and_stays_up(reference, tmp_path):
    from distributed import Client, LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
    ) as cluster:  # fmt: skip
        _campaign(tmp_path / "s", "--executor", "dask", "--scheduler", cluster.scheduler_address)
        _same_table(reference, tmp_path / "s")
        with Client(cluster, set_as_default=False) as client:  # the command only closed its own
            assert len(client.nthreads()) == 2


def test_shipped_config_runs_where_the_files_are_not(tmp_path):
    """A remote worker without the config (and the profile it names by a relative path)
    runs the chunk from the shipped copy, with the same results."""
    (tmp_path / "a").mkdir()
    (tmp_path / "prof").mkdir()
    cfg = tmp_path / "a" / "cfg.toml"
    shutil.copy(config.resolve("thesis/ch4_c2_turns"), cfg)
    shutil.copy(REPO / "configs" / "profiles" / "j3cub.toml", tmp_path / "prof" / "p.toml")
    base = ["scenario.duration_s=30", "scenario.control_period_s=0.05",
            'formation.wing.controller.hold.profile="../prof/p.toml"']  # fmt: skip
    items = [(4, {"vehicles.wing.autopilot.tau_turn_s": 0.7})]
    files = campaign_exec.shipment(str(cfg), base, [items])
    assert set(files) == {"", "../prof/p.toml"}
    here = run_chunk(str(cfg), base, items)
    elsewhere = tmp_path / "gone" / "cfg.toml"  # not there: the worker writes its own copy
    assert campaign_exec.run_shipped_chunk(str(elsewhere), files, base, items) == here
    assert campaign_exec.run_shipped_chunk(str(cfg), files, base, items) == here


def test_bad_executor_options_exit_2_naming_them(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(campaign_exec, "SCHEDULER_CONNECT_TIMEOUT_S", 0.5)
    nobody = "tcp://127.0.0.1:1"  # nothing listens there
    for args, field in (
        (["--executor", "dask", "--scheduler", nobody], "--scheduler"),
        (["--scheduler", nobody], "--scheduler"),
        (["--executor", "process", "--scheduler", nobody], "--scheduler"),
        (["--executor", "dask", "--scheduler", "nonsense"], "--scheduler"),
        (["--executor", "dask", "--scheduler", nobody, "--workers", "2"], "--workers"),
        (["--executor", "threads"], "--executor"),
        (["--chunk", "0"], "--chunk"),
    ):
        out = tmp_path / "x"
        rc = main(["campaign", "thesis/ch4_c2_turns", "--runs", "3", *VARY, *BASE, *args,
                   "--out", str(out), "--quiet"])  # fmt: skip
        assert rc == 2, args
        err = capsys.readouterr().err
        assert field in err and "Traceback" not in err, args
        assert not out.exists()


def _tagged(tag: str) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter():
        try:
            if p.environ().get("UAVFORM_TEST_TAG") == tag:
                out.append(p)
        except psutil.Error:
            pass
    return out


@pytest.mark.slow
def test_terminated_dask_campaign_keeps_the_finished_runs_and_no_process(tmp_path):
    """SIGTERM to the command: finished runs written, and nothing it started (scheduler,
    nannies, worker processes) outlives it — every process carrying its environment tag."""
    out, tag = tmp_path / "c", uuid.uuid4().hex
    p = subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "campaign", "thesis/ch4_c2_turns",
         "--runs", "200", *VARY, "--set", "scenario.duration_s=60", "--workers", "2",
         "--executor", "dask", "--chunk", "2", "--engine", "scalar", "--out", str(out),
         "--no-plots"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "UAVFORM_TEST_TAG": tag},
    )  # fmt: skip
    try:
        assert p.stderr is not None
        for line in p.stderr:
            m = re.search(r"campaign: (\d+)/200", line)
            if m and int(m.group(1)) >= 2:
                break
        else:
            raise AssertionError("no progress line")
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "terminated" and 2 <= s["runs_done"] < 200
    assert len(_rows(out)) == s["runs_done"] == pq.read_table(out / "runs.parquet").num_rows
    deadline = time.monotonic() + 10.0  # orphans, if any, are reparented: find them by tag
    while (left := _tagged(tag)) and time.monotonic() < deadline:
        psutil.wait_procs(left, timeout=0.5)
    assert not left, [c.cmdline() for c in left]


def test_batch_engine_gives_the_scalar_runners_metrics(reference, tmp_path):
    """The default engine ran the reference through the batch kernel; the scalar runner
    gives the same table (the kernel reproduces it to the bit on this machine)."""
    _campaign(tmp_path / "s", "--workers", "1", "--engine", "scalar")
    ref = json.loads((reference / "summary.json").read_text())
    scalar = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert ref["runs_by_engine"] == {"batch": 6} and scalar["runs_by_engine"] == {"scalar": 6}
    a, b = _rows(reference), _rows(tmp_path / "s")
    assert [r["run"] for r in a] == [r["run"] for r in b]
    for ra, rb in zip(a, b, strict=True):
        for key, value in ra.items():
            if value in ("", "True", "False") or (not value[:1].isdigit() and value[:1] != "-"):
                assert value == rb[key], key
            else:
                assert float(value) == pytest.approx(float(rb[key]), rel=1e-9, abs=1e-12), key


def test_runs_the_kernel_does_not_cover_take_the_scalar_runner(tmp_path, capsys):
    # a successor (supervised leader loss) is not in the kernel
    args = ["campaign", "fleet/uav_vee3", "--runs", "2", "--set", "scenario.duration_s=10",
            "--vary", "vehicles.right.autopilot.tau_turn_s=uniform(0.4,0.6)", "--quiet",
            "--no-plots", "--workers", "1"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["runs_by_engine"] == {"scalar": 2}
    capsys.readouterr()
    assert main([*args, "--engine", "batch", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "--engine" in err and "successor" in err and not (tmp_path / "b").exists()


def test_a_draw_outside_a_fields_range_is_bad_input_naming_the_run(tmp_path, capsys):
    # a dead time below half the 0.05 s period is refused by the config: uniform(0, 0.5)
    # reaches there — found before any run, naming the field, the run and what it drew
    out = tmp_path / "x"
    rc = main(["campaign", "thesis/ch4_c2_turns", "--runs", "40", *BASE, "--out", str(out),
               "--vary", "formation.wing.controller.hold.dead_time_s=uniform(0,0.5)"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "formation.wing.controller.hold.dead_time_s" in err and "run " in err
    assert "half the controller period" in err and not out.exists()


def test_an_unknown_engine_is_refused_by_the_api_too():
    from uavform.app.campaign import run_chunk

    path = str(config.resolve("thesis/ch4_c2_turns"))
    with pytest.raises(InvalidValueError, match="--engine"):
        run_chunk(path, ["scenario.duration_s=2"], [(0, {})], engine="bogus")
