"""FollowerAgent's dead-time predictor (no processes): one dead time, or one per channel."""

from __future__ import annotations

from uavform.app import config
from uavform.app.agent import FollowerAgent, PlanBoard
from uavform.types import VehicleState


def _agent(name: str, sets: list[str] | None = None) -> tuple[FollowerAgent, VehicleState]:
    sc = config.load(config.resolve(name), sets or [])
    spec = sc.followers[0]
    veh = sc.vehicle(spec.follower)
    i = veh.initial
    own = VehicleState(0.0, i.north_m, i.east_m, i.alt_m, i.heading_rad, i.speed_mps, 0.0)
    return FollowerAgent(spec, sc.dt_s, veh.limits, own), own


def test_per_channel_dead_times_queue_the_speed_channels_and_predict_the_turns():
    """The rover config (turn 0.105 s, speed 0.417 s at δT 0.1 s): one period predicted,
    four commands queued; each update's command joins the queue, the oldest leaves."""
    agent, own = _agent("flight/ardurover_c3_turns")
    assert agent.n_horizon == 1 and agent.in_flight is not None
    assert len(agent.in_flight) == agent.in_flight.maxlen == 4
    lead = VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0)
    sp = agent.spec.setpoint
    cmds = []
    for k in range(6):
        cmd, _ = agent.update(0.1 * k, own, lead, sp, PlanBoard({}))
        cmds.append(cmd)
    assert [q[0] for q in agent.in_flight] == [c.speed_mps for c in cmds[-4:]]
    # "longest": both channels over the speed channel's 0.417 s
    agent, _ = _agent(
        "flight/ardurover_c3_turns", ['formation.follower.controller.hold.dead_times="longest"']
    )
    assert agent.n_horizon == 4 and agent.in_flight is not None and len(agent.in_flight) == 4
