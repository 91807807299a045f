"""§6.5 reproduction: Tables 6.1/6.2, the reference schedule, main() and plots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavform.app import thesis_tables as tt


def test_reference_schedule_applies_perturbations_and_stops():
    ref = tt.reference_651()
    s = ref.state(9.5)
    assert (s.north_m, s.east_m, s.heading_rad) == pytest.approx((9.5, 0.0, 0.0))
    s = ref.state(10.0)  # the perturbation is in force at its sample
    assert (s.north_m, s.east_m, s.heading_rad) == pytest.approx((10.0, 0.0, math.pi / 2))
    s = ref.state(25.0)
    assert (s.north_m, s.east_m, s.heading_rad) == pytest.approx((15.0, 10.0, 0.0))
    c2 = tt.reference_653_case2()
    assert c2.state(17.0).speed_mps == 0.0 and c2.state(17.0).north_m == pytest.approx(15.0)
    s = c2.state(21.0)
    assert s.speed_mps == -1.0 and s.north_m < 15.0


def test_table_61_baselines_reproduced_and_fsc_mpc_close():
    rows = {r.controller: r for r in tt.table_6_1()}
    assert rows["Kanayama"].reproduced == pytest.approx(596.1606, abs=1e-3)
    assert rows["Samson"].reproduced == pytest.approx(621.0847, abs=1e-3)
    # FSC-MPC: 88.14 vs 87.50 published (docs/thesis_tables.md explains the gap)
    assert rows["FSC-MPC"].reproduced == pytest.approx(87.5021, rel=0.02)
    assert rows["FSC-MPC"].reproduced < rows["Kanayama"].reproduced / 5


def test_table_62_aicardi_all_three_starts_reproduced():
    pairs = tt.scenario_652()
    rows = tt.table_6_2(pairs)
    aic = [r for r in rows if r.controller == "Aicardi"]
    # start 1 lies on φ's branch cut: reproduced with α = φ − θ, θ continuous, φ unwrapped
    # (AlphaAngle.THESIS; the wrapped α gives 265.50 — docs/thesis_tables.md)
    assert aic[0].reproduced == pytest.approx(1772.7122, abs=1e-3)
    assert aic[1].reproduced == pytest.approx(586.2641, abs=1e-3)
    assert aic[2].reproduced == pytest.approx(69.7075, abs=1e-3)
    fsc = [r for r in rows if r.controller == "FSC-MPC"]
    for (a, f), row in zip(pairs, fsc, strict=True):
        assert np.linalg.norm(a.errors[-1]) < 1e-2  # Aicardi reaches the goal in 4 s
        assert np.all(np.abs(f.inputs[:, 0]) <= 4.0) and np.all(np.abs(f.inputs[:, 1]) <= 0.8)
        assert f.energy() < a.energy() / 10
        # the FSC-MPC in the polar state (6.8) reaches the goal within 10 s too, with the
        # published control energy to within 20 % (10.87 / 6.04 / 4.38 vs 10.50 / 6.15 / 3.70)
        assert np.linalg.norm(f.errors[-1]) < 1e-2
        assert row.reproduced == pytest.approx(row.published, rel=0.2)


def test_simvehicle_loop_matches_exact_unicycle():
    run = tt.closed_loop(
        "Kanayama",
        tt.KanayamaController(),
        0.1,
        tt.reference_651(),
        (0.0, 3.0, 0.0),
        3.0,
        tt.UNBOUNDED,
        tt.UNBOUNDED,
    )
    from uavform.controllers._mpc_model import unicycle_step

    x = tuple(run.robot[0])
    for k, (v, w) in enumerate(run.inputs):
        x = unicycle_step(*x, v, w, 0.1)
        assert np.allclose(x[:2], run.robot[k + 1, :2], atol=1e-9)


def test_case_653_functions_run():
    c1 = tt.case_653_1()
    assert [r.name for r in c1] == ["Samson", "FSC-MPC"]
    assert np.linalg.norm(c1[1].errors[-1]) < 1e-2  # parks where the reference stopped
    (c2,) = tt.case_653_2()
    assert np.linalg.norm(c2.errors[-1]) < 1e-3
    assert np.all(np.abs(c2.inputs[:, 0]) <= 5.0)


def test_main_prints_tables_and_writes_plots(tmp_path):
    lines: list[str] = []
    assert tt.main(["--out", str(tmp_path)], write=lines.append) == 0
    text = "\n".join(lines)
    assert "Table 6.1" in text and "596.1606" in text and "Table 6.2" in text
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(pngs) == 6
    assert all((tmp_path / p).stat().st_size > 1000 for p in pngs)
