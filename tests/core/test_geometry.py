import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from uavform.errors import FormationGraphError
from uavform.geometry import (
    Edge,
    FormationGraph,
    desired_position,
    formation_error,
    offset_in_leader_frame,
    relative,
)
from uavform.types import FormationSetpoint, Pose

SP = FormationSetpoint(100.0, 5 * math.pi / 4)


@given(
    st.floats(-1e3, 1e3),
    st.floats(-1e3, 1e3),
    st.floats(-math.pi, math.pi),
    st.floats(1.0, 500.0),
    st.floats(math.pi / 2, 1.5 * math.pi),
    st.floats(-math.pi, math.pi),
)
def test_follower_at_desired_position_has_zero_error(n, e, psi, l, eta, psik):
    leader = Pose(0.0, n, e, 0.0, psi)
    sp = FormationSetpoint(l, eta)
    fn, fe = desired_position(leader, sp)
    rel = relative(leader, Pose(0.0, fn, fe, 0.0, psik))
    e1, e2 = formation_error(sp, rel)
    assert abs(e1) < 1e-6 * l
    assert abs(e2) < 1e-7
    # γ = ψ_j + η - ψ_k (4.9)
    assert math.cos(rel.gamma_rad) == pytest.approx(math.cos(psi + eta - psik), abs=1e-7)
    # the leader-frame offset agrees with (l cos η, l sin η)
    off = offset_in_leader_frame(leader, Pose(0.0, fn, fe, 0.0, psik))
    assert off.forward_m == pytest.approx(l * math.cos(eta), abs=1e-6)
    assert off.right_m == pytest.approx(l * math.sin(eta), abs=1e-6)


def test_bearing_definition_matches_thesis_4_8():
    # leader heading north at the origin, follower 100 m south-west: behind-left
    leader = Pose(0.0, 0.0, 0.0, 0.0, 0.0)
    f = Pose(0.0, -100 / math.sqrt(2), -100 / math.sqrt(2), 0.0, 0.0)
    rel = relative(leader, f)
    zeta = math.atan2(leader.east_m - f.east_m, leader.north_m - f.north_m)
    assert rel.bearing_rad == pytest.approx((math.pi + zeta - leader.heading_rad) % (2 * math.pi))
    assert rel.bearing_rad == pytest.approx(5 * math.pi / 4)
    assert rel.range_m == pytest.approx(100.0)


def test_bearing_error_wraps_across_seam():
    rel = relative(Pose(0, 0, 0, 0, 0), Pose(0, -10, 1e-9, 0, 0))
    sp = FormationSetpoint(10.0, math.pi)
    _, e2 = formation_error(sp, rel)
    assert abs(e2) < 1e-6


def _edge(a, b):
    return Edge(a, b, SP)


def test_graph_levels_roots_order():
    g = FormationGraph(
        ("1", "2", "3", "4", "5"),
        (_edge("1", "2"), _edge("2", "3"), _edge("1", "4"), _edge("3", "5")),
    )
    assert g.levels() == {"1": 1, "2": 2, "3": 3, "4": 2, "5": 4}
    assert g.roots == ("1",)
    order = g.topological_order()
    for e in g.edges:
        assert order.index(e.leader) < order.index(e.follower)
    assert g.leader_of("5") == "3" and g.leader_of("1") is None


@pytest.mark.parametrize(
    ("vehicles", "edges", "field"),
    [
        (("a", "b"), (("a", "c"),), "formation[0].follower"),
        (("a", "b"), (("x", "b"),), "formation[0].leader"),
        (("a", "b"), (("a", "a"),), "formation[0].follower"),
        (("a", "b", "c"), (("a", "c"), ("b", "c")), "formation[1].follower"),
        (("a", "b", "c"), (("a", "b"), ("b", "c"), ("c", "a")), "formation"),
        (("a", "a"), (), "vehicles"),
    ],
)
def test_graph_validation(vehicles, edges, field):
    with pytest.raises(FormationGraphError) as err:
        FormationGraph(vehicles, tuple(_edge(*e) for e in edges))
    assert err.value.field == field
