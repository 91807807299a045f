"""FollowerAgent under link supervision (no processes): which law flies in each mode, the
failsafe command, and commands within limits across every switch."""

from __future__ import annotations

import dataclasses
import math

from uavform.app import config
from uavform.app.agent import FollowerAgent, PlanBoard
from uavform.controllers import registry
from uavform.supervision import LinkMode, LinkSample
from uavform.types import VehicleState


def setup():
    sc = config.load(config.resolve("fleet/c2_pair"), ['formation.wing.fallback={type="C3"}'])
    spec = sc.followers[0]
    wing = sc.vehicle("wing")
    i = wing.initial
    own = VehicleState(0.0, i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, 0.0)
    lead = VehicleState(0.0, 0.0, 0.0, 1000.0, math.pi, 17.5, 0.0)
    return sc, spec, wing, own, lead


def test_modes_choose_the_law_and_the_failsafe_holds_course():
    sc, spec, wing, own, lead = setup()
    agent = FollowerAgent(spec, sc.dt_s, wing.limits, own)
    board = PlanBoard({})
    good = LinkSample(0.05, True)
    cmd, res = agent.update(0.0, own, lead, spec.setpoint, board, good)
    assert agent.link_mode is LinkMode.PRIMARY
    # the primary's output is C2's, computed independently
    c2 = registry.build("C2", spec.controller.settings)
    expect = c2.step(0.0, own, lead, spec.setpoint, c2.reset())
    assert res.output == expect.output
    # degraded: the fallback C3 (pose only), whose memory was warmed in the shadow
    t = sc.dt_s
    cmd, res = agent.update(t, own, lead, spec.setpoint, board, LinkSample(0.5, True))
    assert agent.link_mode is LinkMode.DEGRADED
    c3 = registry.build("C3", spec.fallback.settings)
    m = c3.reset()
    m = c3.step(0.0, own, lead.pose(), spec.setpoint, m).memory
    expect = c3.step(t, own, lead.pose(), spec.setpoint, m)
    assert res.output == expect.output
    last = cmd
    # lost: hold the last speed and altitude, turn rate 0
    cmd, res = agent.update(2 * t, own, lead, spec.setpoint, board, LinkSample(3.0, False))
    assert agent.link_mode is LinkMode.LOST
    assert (cmd.speed_mps, cmd.turn_rate_rad_s, cmd.alt_m) == (last.speed_mps, 0.0, last.alt_m)
    assert [s[2] for s in agent.switches] == ["degraded", "lost"]
    assert agent.summary().events == {"link_degraded": 1, "link_lost": 1}


def test_no_link_means_no_supervision():
    sc, spec, wing, own, lead = setup()
    agent = FollowerAgent(spec, sc.dt_s, wing.limits, own)
    for k in range(50):
        agent.update(k * sc.dt_s, own, lead, spec.setpoint, PlanBoard({}), None)
    assert agent.link_mode is LinkMode.PRIMARY and agent.switches == []


def test_commands_stay_within_limits_through_random_switches():
    sc, spec, wing, own, lead = setup()
    agent = FollowerAgent(spec, sc.dt_s, wing.limits, own)
    lim = wing.limits
    samples = [LinkSample(0.05, True)] * 20 + [LinkSample(0.6, False)] * 50
    samples += [LinkSample(0.05, True)] * 100 + [LinkSample(5.0, False)] * 20
    samples += [LinkSample(0.05, True)] * 100
    st = own
    for k, smp in enumerate(samples):
        t = k * sc.dt_s
        lst = dataclasses.replace(lead, t_s=t, north_m=-17.5 * t)
        cmd, _ = agent.update(t, st, lst, spec.setpoint, PlanBoard({}), smp)
        assert lim.min_speed_mps <= cmd.speed_mps <= lim.max_speed_mps
        assert abs(cmd.turn_rate_rad_s) <= lim.max_turn_rate_rad_s
        assert all(map(math.isfinite, (cmd.speed_mps, cmd.turn_rate_rad_s, cmd.alt_m)))
        st = dataclasses.replace(st, t_s=t + sc.dt_s)
    assert {s[2] for s in agent.switches} == {"degraded", "lost", "primary"}
