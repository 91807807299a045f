"""The ``uavform simulate`` command: outputs, overrides and bad input."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from uavform.app import config
from uavform.app.cli import main
from uavform.app.runner import LOG_COLUMNS

CFG = config.resolve("ch4_c1_circle")
SHORT = ["--set", "scenario.duration_s=5.0", "--set", "scenario.control_period_s=0.05"]
REQUIRED_LOG = (
    "t_s", "vehicle", "north_m", "east_m", "alt_m", "heading_rad", "speed_mps",
    "turn_rate_rad_s", "cmd_speed_mps", "cmd_turn_rate_rad_s", "cmd_alt_m", "leader",
    "range_m", "bearing_rad", "range_error_m", "bearing_error_rad", "u1", "u2",
)  # fmt: skip
REQUIRED_SUMMARY = (
    "leader", "final_range_error_m", "final_bearing_error_rad", "settle_time_s",
    "max_abs_cmd_speed_mps", "max_abs_cmd_turn_rate_rad_s", "min_range_m", "control_energy",
)  # fmt: skip


def test_simulate_writes_log_summary_and_plots(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", str(CFG), "--out", str(out), "--quiet", *SHORT]) == 0
    with open(out / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert set(REQUIRED_LOG) <= set(rows[0]) and list(rows[0]) == list(LOG_COLUMNS)
    n_steps = round(5.0 / 0.05) + 1
    assert len(rows) == 2 * n_steps  # one row per vehicle per control step
    wing = [r for r in rows if r["vehicle"] == "wing"]
    assert all(r["leader"] == "leader" for r in wing)
    assert all(r["u1"] != "" and r["range_m"] != "" for r in wing)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "ch4_c1_circle" and summary["controller"] == "C1"
    assert summary["duration_s"] == 5.0
    assert set(REQUIRED_SUMMARY) <= set(summary["followers"]["wing"])
    # control energy is Σ‖u‖²·dt over the hold commands actually sent
    energy = sum(
        (float(r["cmd_speed_mps"]) ** 2 + float(r["cmd_turn_rate_rad_s"]) ** 2) * 0.05 for r in wing
    )
    assert summary["followers"]["wing"]["control_energy"] == pytest.approx(energy, rel=1e-9)
    for png in ("trajectories", "commands", "errors", "relative"):
        data = (out / f"{png}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    printed = json.loads(capsys.readouterr().out)
    assert printed["out"] == str(out)


def test_set_overrides_any_field(tmp_path):
    out = tmp_path / "run"
    args = [
        "simulate",
        str(CFG),
        "--out",
        str(out),
        "--quiet",
        "--no-plots",
        *SHORT,
        "--set",
        "formation.wing.controller.type=C3",
        "--set",
        "vehicles.wing.initial.speed_mps=25",
    ]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "C3"
    with open(out / "log.csv") as fh:
        first_wing = next(r for r in csv.DictReader(fh) if r["vehicle"] == "wing")
    assert float(first_wing["speed_mps"]) == 25.0


def test_list_shows_bundled(capsys):
    assert main(["simulate", "--list"]) == 0
    text = capsys.readouterr().out
    for name in (
        "thesis/ch4_c1_circle",
        "thesis/ch4_c2_turns",
        "thesis/ch4_c3_turns",
        "thesis/ch5_robust_backward",
    ):
        assert name in text


def test_failed_run_keeps_previous_output(tmp_path, monkeypatch):
    out = tmp_path / "run"
    assert main(["simulate", str(CFG), "--out", str(out), "--quiet", "--no-plots", *SHORT]) == 0
    before = (out / "summary.json").read_bytes()
    import uavform.app.outputs as outputs

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(outputs, "write_summary", boom)
    with pytest.raises(RuntimeError):
        main(["simulate", str(CFG), "--out", str(out), "--quiet", "--no-plots", *SHORT])
    assert (out / "summary.json").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary left


BASE = CFG.read_text()

BAD = [
    # (description, toml text transform or --set list, field expected in the message)
    ("unknown key", ["--set", "vehicles.wing.initial.colour=3"], "vehicles.wing.initial.colour"),
    ("unknown top key", ["--set", "extra=1"], "extra"),
    (
        "bearing out of range",
        ["--set", "formation.wing.setpoint.bearing_rad=1.0"],
        "formation.wing.setpoint.bearing_rad",
    ),
    (
        "range zero",
        ["--set", "formation.wing.setpoint.range_m=0"],
        "formation.wing.setpoint.range_m",
    ),
    (
        "range negative",
        ["--set", "formation.wing.setpoint.range_m=-5"],
        "formation.wing.setpoint.range_m",
    ),
    (
        "tau negative",
        ["--set", "vehicles.wing.autopilot.tau_turn_s=-0.1"],
        "vehicles.wing.autopilot.tau_turn_s",
    ),
    ("nan", ["--set", "vehicles.leader.initial.north_m=nan"], "vehicles.leader.initial.north_m"),
    (
        "inf",
        ["--set", "formation.wing.controller.settings.k1=inf"],
        "formation.wing.controller.settings.k1",
    ),
    (
        "gain zero",
        ["--set", "formation.wing.controller.settings.k2=0"],
        "formation.wing.controller.settings.k2",
    ),
    ("wrong type", ["--set", 'scenario.duration_s="long"'], "scenario.duration_s"),
    (
        "unknown controller",
        ["--set", "formation.wing.controller.type=C9"],
        "formation.wing.controller.type",
    ),
    ("unknown leader", ["--set", "formation.wing.leader=ghost"], "formation.wing.leader"),
    (
        "cycle",
        [
            "--set",
            "vehicles.leader.schedule=[]",
            "--set",
            'formation.1={leader = "wing", follower = "leader", controller = {type = "C1"}, '
            "setpoint = {range_m = 50.0, bearing_rad = 3.14}}",
        ],
        "an acyclic graph",
    ),
    ("index beyond the end", ["--set", "formation.5.leader=wing"], "formation.5"),
    ("bad override syntax", ["--set", "no_equals_sign"], "--set"),
    ("bad kind", ["--set", "vehicles.wing.kind=helicopter"], "vehicles.wing.kind"),
    (
        "speed outside limits",
        ["--set", "vehicles.wing.initial.speed_mps=50"],
        "vehicles.wing.initial.speed_mps",
    ),
    (
        "schedule turn beyond the limit",  # was clipped to 0.5 rad/s without a word
        ["--set", "vehicles.leader.schedule.0.turn_rate_rad_s=10"],
        "vehicles.leader.schedule.0.turn_rate_rad_s",
    ),
    (
        "schedule speed beyond the limits",
        ["--set", "vehicles.leader.schedule.0.speed_mps=80"],
        "vehicles.leader.schedule.0.speed_mps",
    ),
    ("unknown vehicle key named by id", ["--set", "vehicles.1.colour=red"], "vehicles.wing.colour"),
    (  # was: sat at 0 % while memory grew ~15 MB/s
        "absurd duration",
        ["--set", "scenario.duration_s=1e12"],
        "at most 20,000,000 log rows",
    ),
    ("absurd substeps", ["--set", "scenario.integrator_substeps=1000000000"], "substeps"),
    (
        "absurd dead time",
        ["--set", "formation.wing.controller.hold.dead_time_s=1e6"],
        "formation.wing.controller.hold.dead_time_s",
    ),
    (
        "unknown C3 leader terms",
        ["--set", 'formation.wing.controller={type = "C3", settings = {leader_terms = "sped"}}'],
        "formation.wing.controller.settings.leader_terms",
    ),
    (
        "set point ahead of the leader",
        ["--set", "formation.wing.setpoint.bearing_rad=0"],
        "abeam of or behind",
    ),
]


@pytest.mark.parametrize(("what", "args", "field"), BAD, ids=[b[0] for b in BAD])
def test_bad_input_exit_2_one_line_no_output(tmp_path, capsys, what, args, field):
    out = tmp_path / "run"
    code = main(["simulate", str(CFG), "--out", str(out), "--quiet", *args])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("uavform: error: ") and field in err and "allowed" in err
    assert "(missing)" not in err or what == "missing"
    assert not out.exists() and list(tmp_path.iterdir()) == []


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "cfg.toml"
    p.write_text(text)
    return p


def test_missing_key(tmp_path, capsys):
    text = BASE.replace(
        "initial = { north_m = 100.0, east_m = 200.0, alt_m = 1000.0, "
        "heading_rad = 3.141592653589793, speed_mps = 20.0 }\n",
        "",
    )
    assert text != BASE
    code = main(["simulate", str(_write(tmp_path, text)), "--out", str(tmp_path / "o"), "--quiet"])
    assert code == 2
    assert "vehicles.wing.initial" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_follower_with_two_leaders(tmp_path, capsys):
    third = (
        BASE.replace('id = "wing"', 'id = "wing"', 1)
        + """
[[vehicles]]
id = "other"
kind = "fixed_wing"
initial = { north_m = 300.0, east_m = 0.0, alt_m = 1000.0, heading_rad = 0.0, speed_mps = 20.0 }

[[formation]]
leader = "other"
follower = "wing"
setpoint = { range_m = 100.0, bearing_rad = 3.14 }
controller = { type = "C1" }
"""
    )
    code = main(["simulate", str(_write(tmp_path, third)), "--out", str(tmp_path / "o"), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "wing" in err and "one leader" in err


def test_invalid_toml_and_missing_file(tmp_path, capsys):
    assert main(["simulate", str(_write(tmp_path, "[scenario\n")), "--quiet"]) == 2
    assert "valid TOML" in capsys.readouterr().err
    assert main(["simulate", str(tmp_path / "nope.toml"), "--quiet"]) == 2
    assert "CONFIG" in capsys.readouterr().err


def test_real_process_exit_code(tmp_path):
    out = tmp_path / "o"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "uavform.app.cli",
            "simulate",
            str(CFG),
            "--out",
            str(out),
            "--set",
            "formation.wing.setpoint.range_m=-1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "formation.wing.setpoint.range_m: got -1" in proc.stderr
    assert not out.exists()


# ------------------------------------------------------------------------------------------
# --out: checked before the run, never deletes what is not a previous run's output


def test_out_with_user_files_is_refused_and_kept(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    cfg = out / "fleet.toml"
    cfg.write_text(CFG.read_text())
    rc = main(["simulate", str(cfg), "--out", str(out), "--quiet", *SHORT])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--out" in err[0] and "other files" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["fleet.toml", "notes.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]  # no staging left


def test_out_replaces_a_previous_run_and_an_empty_directory(tmp_path):
    out = tmp_path / "run"
    out.mkdir()  # empty: accepted
    assert main(["simulate", str(CFG), "--out", str(out), "--quiet", "--no-plots", *SHORT]) == 0
    assert (out / ".uavform-run").is_file()
    assert main(["simulate", str(CFG), "--out", str(out), "--quiet", "--no-plots", *SHORT]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


@pytest.mark.parametrize(
    ("make", "allowed"),
    [
        (lambda d: (d / "f").write_text("x") and d / "f", "existing file"),
        (lambda d: (d / "f").write_text("x") and d / "f" / "below", "writable"),
        (lambda d: Path("/proc/uavform-out"), "writable"),
        (lambda d: "", "a directory path"),
    ],
)
def test_bad_out_is_refused_before_the_run(tmp_path, capsys, make, allowed, monkeypatch):
    import uavform.app.runner as runner

    def never(*a, **k):
        raise AssertionError("the run started")

    monkeypatch.setattr(runner, "run", never)
    out = make(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = main(["simulate", str(CFG), "--out", str(out), "--quiet", *SHORT])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--out" in err[0] and allowed in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_out_dot_is_the_working_directory(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "keep.txt").write_text("x")
    rc = main(["simulate", str(CFG), "--out", ".", "--quiet", *SHORT])
    assert rc == 2 and "other files" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]  # no hidden temp dir


def test_report_out_is_checked_first(tmp_path, capsys, monkeypatch):
    import uavform.app.thesis_tables as tables

    monkeypatch.setattr(tables, "main", lambda *a, **k: pytest.fail("the report started"))
    (tmp_path / "f").write_text("x")
    assert main(["report", "thesis-tables", "--out", str(tmp_path / "f")]) == 2
    assert "--out" in capsys.readouterr().err


def test_invalid_utf8_config_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(CFG.read_bytes() + b"\n# \xff\xfe\n")
    assert main(["simulate", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "UTF-8" in err[0] and "CONFIG" in err[0]


def test_lockstep_options_of_mavlink_runs_are_refused(capsys):
    for opt in (["--ideal"], ["--realistic"], ["--clock", "stepped"]):
        assert main(["simulate", str(CFG), "--quiet", *opt]) == 2
        assert opt[0] in capsys.readouterr().err


@pytest.mark.parametrize(
    ("sig", "code", "status"), [("INT", 130, "interrupted"), ("TERM", 143, "terminated")]
)
def test_signal_writes_what_was_logged(tmp_path, sig, code, status):
    """SIGINT / SIGTERM in a lockstep run: exit 130 / 143, log.csv and summary.json up to the
    signal, no hidden staging directory."""
    import signal as _signal

    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "simulate", str(CFG), "--out", str(out),
         "--no-plots", "--set", "scenario.duration_s=90000",
         "--set", "scenario.control_period_s=0.1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # the run is under way once progress is reported
            if line.rstrip().endswith("0%"):
                break
        proc.send_signal(getattr(_signal, f"SIG{sig}"))
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == code
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == status and 0 <= summary["steps"] < 10_000_000
    with open(out / "log.csv", encoding="utf-8") as fh:
        n = sum(1 for r in csv.DictReader(fh) if r["vehicle"] == "wing")
    assert n == summary["steps"] + 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_sitl_tlog_errors_name_tlog(tmp_path):
    for bad, why in ((str(tmp_path), "not a directory"),
                     (str(tmp_path / "no" / "x.tlog"), "existing directory")):  # fmt: skip
        p = subprocess.run(
            [sys.executable, "-m", "uavform.app.cli", "sitl", "--model", "holding",
             "--home=-35.363,149.165,584", "--port", "14999", "--tlog", bad],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert p.returncode == 2
        assert p.stderr.startswith("uavform sitl: --tlog:") and why in p.stderr, p.stderr
