"""The reference governor and leader shaping inside a run (first-order model: fast)."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from uavform.app import config
from uavform.app.plans import PlanBoard
from uavform.app.runner import run

CFG = config.resolve("thesis/ch4_c2_turns")
SHORT = ["scenario.duration_s=60.0", "scenario.control_period_s=0.05"]


def _rows(sc, vid):
    return [r for r in run(sc).rows if r[1] == vid]


def test_a_shaped_leader_slews_its_turn_rate_at_a_over_d():
    sc = config.load(CFG, [*SHORT, "vehicles.leader.shaping.follower_accel_mps2=0.5"])
    leader = _rows(sc, "leader")
    w = [r[9] for r in leader]  # cmd_turn_rate_rad_s
    steps = [abs(b - a) for a, b in pairwise(w)]
    assert max(steps) == pytest.approx(0.5 / 70.71 * 0.05, rel=1e-3)
    assert max(w) == pytest.approx(0.1)  # it still reaches the scheduled turn rate
    unshaped = _rows(config.load(CFG, SHORT), "leader")
    assert max(abs(b[9] - a[9]) for a, b in pairwise(unshaped)) == 0.1


def test_governor_off_leaves_the_thesis_run_unchanged_and_on_bounds_the_demand():
    base = run(config.load(CFG, SHORT))
    off = run(config.load(CFG, [*SHORT, "formation.wing.controller.governor.max_range_error_m=0"]))
    assert base.rows == off.rows
    on = run(config.load(CFG, [*SHORT, "formation.wing.controller.governor.max_range_error_m=5"]))
    u1 = [abs(r[16]) for r in on.rows if r[1] == "wing"]
    u1_base = [abs(r[16]) for r in base.rows if r[1] == "wing"]
    assert max(u1) < 0.5 * max(u1_base)  # the speed-rate demand of the acquisition
    assert abs(on.followers["wing"].as_dict()["final_range_error_m"]) < 1.0


def test_shaping_on_a_follower_and_a_governor_on_offsets_are_refused():
    data = config.load_dict(CFG)
    data["vehicles"][1]["shaping"] = {"follower_accel_mps2": 0.5}
    with pytest.raises(config.ConfigError) as err:
        config.scenario_from_dict(data)
    assert err.value.field == "vehicles.wing.shaping"
    data = config.load_dict(CFG)
    data["formation"][0]["setpoint"] = {"forward_m": -70.0, "right_m": -70.0}
    data["formation"][0]["controller"]["governor"] = {"max_range_error_m": 10.0}
    with pytest.raises(config.ConfigError) as err:
        config.scenario_from_dict(data)
    assert err.value.field == "formation.wing.controller.governor.max_range_error_m"


def test_a_shaped_leader_publishes_the_commands_it_will_send(monkeypatch):
    """A scripted leader whose turns are shaped, with DMPC followers (they plan with its
    inputs, §5.3): the plan they see at each tick is the commands the leader then sends —
    its slewed turn rate, not the schedule's step (which they were given before)."""
    data = config.load_dict(config.resolve("fleet/ugv_triangle6"))
    data["scenario"]["duration_s"] = 8.0
    data["vehicles"][0]["shaping"] = {"max_turn_accel_rad_s2": 0.05}
    data["vehicles"][0]["schedule"] = [
        {"t_s": 0.0, "speed_mps": 20.0, "turn_rate_rad_s": 0.0},
        {"t_s": 3.0, "speed_mps": 20.0, "turn_rate_rad_s": 0.15},
        {"t_s": 6.0, "speed_mps": 20.0, "turn_rate_rad_s": 0.0},
    ]
    seen: dict[int, tuple] = {}
    original = PlanBoard.plan_for

    def spy(self, leader, t_s, dt_s):
        got = original(self, leader, t_s, dt_s)
        if leader == "1":
            seen.setdefault(round(t_s / 0.1), got)
        return got

    monkeypatch.setattr(PlanBoard, "plan_for", spy)
    sent = [(r[8], r[9]) for r in run(config.scenario_from_dict(data)).rows if r[1] == "1"]
    assert seen.keys() >= set(range(1, 81))
    for k, (inputs, spacing) in seen.items():
        if k == 0:  # nothing published yet: the schedule
            continue
        assert spacing == 0.1
        n = min(len(inputs), len(sent) - k)
        np.testing.assert_allclose(np.array(inputs[:n]), np.array(sent[k : k + n]), atol=1e-12)
    # before the turn the plan already shows the ramp: 0.005 rad/s more each period
    ramp = [w for _, w in seen[25][0][4:8]]  # ticks 29-32: the turn starts at 3.0 s
    assert ramp == pytest.approx([0.0, 0.005, 0.01, 0.015])
