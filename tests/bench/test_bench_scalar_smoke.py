"""bench/bench_scalar.py still measures every piece of the scalar path (a smoke test: the
figures themselves are measured by running the script, never asserted)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench"


def test_bench_scalar_measures_each_piece(capsys):
    spec = importlib.util.spec_from_file_location("bench_scalar", BENCH / "bench_scalar.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    figures = {}
    for bench in (mod.bench_controllers, mod.bench_hold, mod.bench_agent, mod.bench_vehicle):
        figures.update(bench(2, 1))
    assert {"C1 step()", "C2 step()", "C3 step()", "hold map()"} <= set(figures)
    assert all(median > 0 and best > 0 for median, best in figures.values())
    steps, sim_s, wall, best = mod.bench_run(1)
    assert (steps, sim_s) == (20000, 200.0) and wall >= best > 0


def test_bench_scalar_compares_two_trees_interleaved(capsys):
    """--compare TREE: C1-C3 of another copy of the package (here: this one) in alternating
    processes, each tree's best and median per-round median."""
    spec = importlib.util.spec_from_file_location("bench_scalar", BENCH / "bench_scalar.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    mod.compare(str(BENCH.parent), 2, 2, 1)
    out = capsys.readouterr().out
    assert out.count("best median") == 6 and out.count("median of 2 medians") == 6
