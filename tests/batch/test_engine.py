"""The batch engine against the scalar reference runner: every tick's states, commands and
formation errors, and every summary figure, on the §4.4 scenarios with limits, dead time,
the predictor, rate clips, turn-rate gain errors and sub-stepping; runs in one batch are
independent; what the kernel does not cover is named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavform.app import config
from uavform.app.runner import run
from uavform.batch.engine import group_batches, run_batch
from uavform.batch.pack import NotBatchable, pack

#: the issue's bound (the two paths do the same arithmetic in the same order; on this
#: machine they agree to the bit)
REL = 1e-9
SHORT = ["scenario.duration_s=60"]
W = "formation.wing.controller"
REALISTIC = [  # a real autopilot's dead time and gain error, compensated and clipped
    "vehicles.wing.autopilot.dead_time_s=0.2",
    "vehicles.wing.autopilot.turn_rate_gain=0.8",
    f"{W}.hold.dead_time_s=0.2",
    f"{W}.hold.max_accel_mps2=1.5",
    f"{W}.hold.max_decel_mps2=1.0",
    f"{W}.period_s=0.05",
]


def _load(name, sets=()):
    return config.load(config.resolve(name), [*SHORT, *sets])


def _rows(result, vid):
    rows = [r for r in result.rows if r[1] == vid]
    cols = np.array([r[2:11] for r in rows], float)
    errs = np.array([r[14:16] if r[11] else (math.nan, math.nan) for r in rows], float)
    return cols, errs


def _assert_same(scenario, batch, run_index=0):
    ref = run(scenario)
    for v, vid in enumerate(batch.input.vehicle_ids):
        cols, errs = _rows(ref, vid)
        got = batch.trace[run_index, v]
        assert got.shape[0] == cols.shape[0]
        diff = np.abs(got[:, :9] - cols)
        diff[:, 3] = np.abs(np.angle(np.exp(1j * (got[:, 3] - cols[:, 3]))))  # heading
        scale = np.maximum(1.0, np.abs(cols).max(axis=0))
        assert (diff / scale).max() <= REL, vid
        if batch.input.follower_of[v] >= 0:
            assert np.abs(got[:, 9:11] - errs).max() <= REL * 100.0, vid
    for vid, s in ref.followers.items():
        b = batch.summary(run_index, vid)
        for key, value in b.items():
            want = getattr(s, key)
            if key == "events":
                assert value == want
            elif want is None or value is None:
                assert value == want, key
            else:
                assert value == pytest.approx(want, rel=REL, abs=1e-9), key


@pytest.mark.parametrize(
    ("name", "sets"),
    [
        ("thesis/ch4_c1_circle", []),
        ("thesis/ch4_c2_turns", []),
        ("thesis/ch4_c3_turns", []),
        ("thesis/ch4_c1_circle", REALISTIC),
        ("thesis/ch4_c2_turns", REALISTIC),
        ("thesis/ch4_c3_turns", REALISTIC),
        (
            "thesis/ch4_c2_turns",
            ["scenario.integrator_substeps=3", f"{W}.hold.speed_ref_bleed_s=2"],
        ),
        ("thesis/ch4_c3_turns", [f'{W}.settings.leader_terms="estimated"']),
        ("thesis/ch4_c3_turns", [f'{W}.settings.leader_terms="estimated"', *REALISTIC]),
        ("thesis/ch5_robust_backward", []),  # unicycles, C3 reversing
        # profile-driven hold mapping, reference governor, leader shaping (issue 8)
        ("flight/arduplane_c1_turns", []),
        ("flight/arduplane_c3_turns", []),
    ],
    ids=[
        *("c1", "c2", "c3", "c1-real", "c2-real", "c3-real", "c2-sub", "c3-est", "c3-est-real"),
        *("ugv", "fl-c1", "fl-c3"),
    ],
)
def test_batch_reproduces_the_scalar_runner(name, sets):
    s = _load(name, sets)
    _assert_same(s, run_batch([s], trace=True))


def test_a_chain_of_followers_and_saturated_commands():
    # five UAVs, C2 on every link: each follower's leader is itself a follower
    s = config.load(config.resolve("fleet/uav_chain5"), ["scenario.duration_s=40"])
    res = run_batch([s], trace=True)
    _assert_same(s, res)
    assert res.summary(0, "w1")["saturated_fraction"] > 0.0  # limits were exercised


def test_runs_in_one_batch_are_independent():
    taus = [0.3, 0.6, 0.9]
    scenarios = [
        _load("thesis/ch4_c3_turns", [f"vehicles.wing.autopilot.tau_turn_s={t}", *REALISTIC[:3]])
        for t in taus
    ]
    together = run_batch(scenarios, trace=True)
    for i, s in enumerate(scenarios):
        alone = run_batch([s], trace=True)
        np.testing.assert_array_equal(together.trace[i], alone.trace[0])
        np.testing.assert_array_equal(together.metrics[i], alone.metrics[0])
    # and they did differ
    assert len({together.summary(i, "wing")["control_energy"] for i in range(3)}) == 3
    _assert_same(scenarios[2], together, run_index=2)


def test_campaign_metrics_match_the_rows():
    s = _load("thesis/ch4_c2_turns", ["vehicles.wing.autopilot.tau_turn_s=0.7"])
    m = run_batch([s]).campaign_metrics(0)["wing"]
    ref = run(s)
    rows = [r for r in ref.rows if r[1] == "wing"]
    t = np.array([r[0] for r in rows])
    el = np.array([r[14] for r in rows])
    eb = np.array([r[15] for r in rows])
    late = t >= 30.0
    assert m["rms_range_error_m"] == pytest.approx(np.sqrt(np.mean(el[late] ** 2)), rel=1e-9)
    assert m["rms_bearing_error_rad"] == pytest.approx(np.sqrt(np.mean(eb[late] ** 2)), rel=1e-9)
    assert m["max_abs_range_error_m"] == pytest.approx(np.abs(el).max(), rel=1e-9)
    stride = max(1, len(rows) // 200)
    assert m["series_t_s"] == pytest.approx(t[::stride].tolist())
    assert m["series_abs_range_error_m"] == pytest.approx(np.abs(el[::stride]).tolist(), rel=1e-9)
    assert m["failed"] == (ref.followers["wing"].settle_time_s is None)


@pytest.mark.parametrize(
    ("name", "sets", "reason"),
    [
        ("jsbsim/j3cub_c2_turns", [], "vehicles.leader.model"),
        ("thesis/ch5_dmpc_chain5", [], "controller.type = 'DMPC'"),
        ("thesis/ch6_651_tracking", [], "set_heading_rad"),
        ("fleet/uav_vee3", [], "successor"),
        ("flight/ardurover_c3_turns", [], "hold.speed_dead_time_s"),
    ],
)
def test_what_the_kernel_does_not_cover_is_named(name, sets, reason):
    s = config.load(config.resolve(name), sets)
    with pytest.raises(NotBatchable, match=reason):
        pack([s])
    groups, scalar = group_batches([s])
    assert groups == [] and reason in scalar[0][1]


def test_batches_group_by_structure():
    a = _load("thesis/ch4_c2_turns")
    b = _load("thesis/ch4_c3_turns")  # the same vehicles, another controller
    c = _load("thesis/ch4_c2_turns", ["vehicles.wing.autopilot.tau_turn_s=0.9"])
    groups, scalar = group_batches([a, b, c])
    assert sorted(groups) == [[0, 2], [1]] and scalar == []
    with pytest.raises(NotBatchable, match="differs in structure"):
        pack([a, b])
