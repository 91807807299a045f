"""``uavform simulate --workers``: JSBSim aircraft stepped by worker processes, as the user
runs them — the same log to the bit, bad values refused (exit 2), and Ctrl-C, SIGTERM or a
dead worker end the run cleanly: the log written up to then, no worker process left."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from uavform.app import config
from uavform.app.cli import main

pytestmark = pytest.mark.jsbsim

CFG = str(config.resolve("jsbsim/j3cub_c2_turns"))  # two JSBSim aircraft: a leader, a wing
LONG = ["--set", "scenario.duration_s=20000", "--no-plots"]


def children_of(pid: int) -> list[int]:
    """The live child processes of ``pid`` (Linux /proc)."""
    kids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.append(int(entry))
    return kids


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] == "Z"


def start(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "simulate", CFG, "--out", str(out), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip


def under_way(proc: subprocess.Popen) -> list[int]:
    """Wait for the run's first progress line (its workers are built by then); their pids."""
    assert proc.stderr is not None
    for line in proc.stderr:
        if line.rstrip().endswith(": 0%"):
            break
    else:
        pytest.fail(f"no progress line; exit {proc.wait(60)}")
    return children_of(proc.pid)


def finish(proc: subprocess.Popen) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


def check_log(out: Path) -> dict:
    """summary.json and log.csv agree: every tick up to the last complete one, both
    vehicles, every column."""
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "log.csv", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header, rows = rows[0], rows[1:]
    assert all(len(r) == len(header) for r in rows)
    wing = [r for r in rows if r[1] == "wing"]
    assert len(wing) == summary["steps"] + 1 >= 1
    with open(out / "airframe.csv", encoding="utf-8") as fh:
        airframe = list(csv.reader(fh))[1:]
    assert len(airframe) == 2 * (summary["steps"] + 1)
    return summary


@pytest.mark.parametrize(
    ("how", "code", "status"),
    [
        ("INT", 130, "interrupted"),  # to the parent only
        ("INT-group", 130, "interrupted"),  # Ctrl-C in a terminal: the whole process group
        ("TERM", 143, "terminated"),
    ],
)
def test_signals_end_the_run_and_its_workers(tmp_path, how, code, status):
    out = tmp_path / "o"
    proc = start(out, "--workers", "2", *LONG)
    workers = under_way(proc)
    assert len(workers) == 1  # the leader's worker (this process flies the wing)
    sig = signal.SIGTERM if how == "TERM" else signal.SIGINT
    if how.endswith("group"):
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    rc, err = finish(proc)
    assert rc == code, err
    assert all(gone(pid) for pid in workers)
    assert check_log(out)["status"] == status


def test_a_killed_worker_fails_the_run_with_its_log(tmp_path):
    out = tmp_path / "o"
    proc = start(out, "--workers", "2", *LONG)
    (worker,) = under_way(proc)
    os.kill(worker, signal.SIGKILL)
    rc, err = finish(proc)
    assert rc == 1, err
    assert "killed by signal 9" in err
    summary = check_log(out)
    assert summary["status"].startswith("failed: JSBSim worker process")
    assert gone(worker)


def test_workers_write_the_in_process_log(tmp_path):
    logs = []
    for workers in ("1", "2"):
        out = tmp_path / workers
        args = ["--set", "scenario.duration_s=5", "--workers", workers]
        assert main(["simulate", CFG, "--out", str(out), "--quiet", "--no-plots", *args]) == 0
        logs.append(((out / "log.csv").read_bytes(), (out / "airframe.csv").read_bytes()))
    assert logs[0] == logs[1]


@pytest.mark.parametrize("bad", ["0", "-1", "two", "1.5", ""])
def test_bad_workers_exit_2_naming_the_option(tmp_path, capsys, bad):
    out = tmp_path / "o"
    assert main(["simulate", CFG, "--out", str(out), "--quiet", "--workers", bad]) == 2
    err = capsys.readouterr().err
    assert "--workers" in err and "an integer >= 1 or auto" in err, err
    assert not out.exists()


def test_workers_only_in_lockstep(tmp_path, capsys):
    args = ["--via", "mavlink", "--workers", "2", "--out", str(tmp_path / "o"), "--quiet"]
    assert main(["simulate", CFG, *args]) == 2
    assert "--workers" in capsys.readouterr().err
