"""The JSBSim bench scripts still build and fly their scenarios (a smoke test: the
figures themselves are measured by running the scripts, never asserted)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from uavform.app.runner import run

BENCH = Path(__file__).resolve().parents[2] / "bench"
pytestmark = pytest.mark.jsbsim


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def test_bench_jsbsim_chain_flies():
    sc = _module("bench_jsbsim").scenario(3, 1.0)
    res = run(sc)
    assert {r[1] for r in res.rows} == {"leader", "w1", "w2"}
    assert len(res.rows) == 3 * (round(1.0 / sc.dt_s) + 1)


@pytest.mark.slow
def test_jsbsim_vs_first_order_writes_its_plot(tmp_path):
    profile = BENCH.parent / "configs" / "profiles" / "j3cub.toml"
    out = tmp_path / "cmp.png"
    cfg = tmp_path / "short.toml"
    text = (BENCH.parent / "configs" / "jsbsim" / "j3cub_c2_turns.toml").read_text()
    cfg.write_text(
        text.replace("duration_s = 240.0", "duration_s = 5.0").replace(
            '"../profiles/j3cub.toml"', f'"{profile}"'
        )
    )
    proc = subprocess.run(
        [sys.executable, str(BENCH / "jsbsim_vs_first_order.py"), str(cfg),
         "--profile", str(profile), "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "RMS" in proc.stdout and out.stat().st_size > 10_000
