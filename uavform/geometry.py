"""Leader-following formation geometry, thesis §4.2.2 (4.4)-(4.10), and formation graphs
(Definition 5.2, §5.2, §7.3.3).

Relative bearing η (4.8) is the direction from the leader to the follower measured from
the leader's heading, clockwise (NED): with ζ = atan2(y_j - y_k, x_j - x_k) the direction
follower → leader, η = π + ζ - ψ_j.  The follower sits at leader + l·[cos(ψ_j+η), sin(ψ_j+η)].
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from uavform.errors import FormationGraphError
from uavform.kinematics import formation_rates, relative_polar
from uavform.types import FormationSetpoint, LeaderFrameOffset, Pose, wrap_pi


@dataclass(frozen=True, slots=True)
class Relative:
    """Actual formation F_jk = [l, η] (4.6)-(4.8) and γ_jk = ψ_j + η_jk - ψ_k (4.9).

    ``bearing_rad`` is in [0, 2π); ``gamma_rad`` in (-π, π].
    """

    range_m: float
    bearing_rad: float
    gamma_rad: float


def relative(leader: Pose, follower: Pose) -> Relative:
    """F_jk of a follower k about its leader j, (4.7)-(4.8)."""
    lp, fp = leader, follower
    l, eta, gamma = relative_polar(
        lp.north_m, lp.east_m, lp.heading_rad, fp.north_m, fp.east_m, fp.heading_rad
    )
    return Relative(l, eta, gamma)


def formation_error(setpoint: FormationSetpoint, rel: Relative) -> tuple[float, float]:
    """e = F^d - F (4.10), the bearing component wrapped to (-π, π]."""
    return (setpoint.range_m - rel.range_m, wrap_pi(setpoint.bearing_rad - rel.bearing_rad))


def formation_rate(
    range_m: float,
    bearing_rad: float,
    gamma_rad: float,
    speed_mps: float,
    leader_speed_mps: float,
    leader_turn_rate_rad_s: float,
) -> tuple[float, float]:
    """Ḟ_jk = [l̇, η̇] of (4.9) (:func:`uavform.kinematics.formation_rates`)."""
    return formation_rates(
        range_m, bearing_rad, gamma_rad, speed_mps, leader_speed_mps, leader_turn_rate_rad_s
    )


def desired_position(leader: Pose, setpoint: FormationSetpoint) -> tuple[float, float]:
    """(north_m, east_m) where the follower should be: leader + l^d·[cos, sin](ψ_j + η^d)."""
    a = leader.heading_rad + setpoint.bearing_rad
    return (
        leader.north_m + setpoint.range_m * math.cos(a),
        leader.east_m + setpoint.range_m * math.sin(a),
    )


def offset_in_leader_frame(leader: Pose, follower: Pose) -> LeaderFrameOffset:
    """The follower's actual (Δx, Δy) in the leader's frame (forward, right)."""
    dn = follower.north_m - leader.north_m
    de = follower.east_m - leader.east_m
    c, s = math.cos(leader.heading_rad), math.sin(leader.heading_rad)
    return LeaderFrameOffset(c * dn + s * de, -s * dn + c * de, follower.alt_m - leader.alt_m)


# --------------------------------------------------------------------------------------
# Formation graph (Definition 5.2): a DAG in which every follower has exactly one leader.


@dataclass(frozen=True, slots=True)
class Edge:
    """Leader ``leader`` → follower ``follower`` with the desired formation between them."""

    leader: str
    follower: str
    setpoint: FormationSetpoint


@dataclass(frozen=True)
class FormationGraph:
    """A validated formation control graph.

    Validation (on construction): every id is a known vehicle, no self-loops, each follower
    has one leader, and the graph is acyclic (so it is a forest whose roots move on their
    own schedules).
    """

    vehicles: tuple[str, ...]
    edges: tuple[Edge, ...]

    def __post_init__(self) -> None:
        known = set(self.vehicles)
        if len(known) != len(self.vehicles):
            dup = sorted({v for v in self.vehicles if self.vehicles.count(v) > 1})
            raise FormationGraphError("vehicles", dup, "unique vehicle ids")
        leader_of: dict[str, str] = {}
        for i, e in enumerate(self.edges):
            for role in ("leader", "follower"):
                vid = getattr(e, role)
                if vid not in known:
                    raise FormationGraphError(
                        f"formation[{i}].{role}", vid, f"one of the vehicle ids {sorted(known)}"
                    )
            if e.leader == e.follower:
                raise FormationGraphError(
                    f"formation[{i}].follower", e.follower, "a vehicle other than its leader"
                )
            if e.follower in leader_of:
                raise FormationGraphError(
                    f"formation[{i}].follower",
                    e.follower,
                    f"a follower with one leader (already follows {leader_of[e.follower]!r})",
                )
            leader_of[e.follower] = e.leader
        for start in leader_of:
            seen = [start]
            v = start
            while v in leader_of:
                v = leader_of[v]
                if v in seen:
                    cycle = " -> ".join([*seen[seen.index(v) :], v])
                    raise FormationGraphError("formation", cycle, "an acyclic graph (Def. 5.2)")
                seen.append(v)

    @classmethod
    def from_edges(cls, vehicles: Iterable[str], edges: Iterable[Edge]) -> FormationGraph:
        return cls(tuple(vehicles), tuple(edges))

    def leader_of(self, follower: str) -> str | None:
        for e in self.edges:
            if e.follower == follower:
                return e.leader
        return None

    def edge_of(self, follower: str) -> Edge | None:
        for e in self.edges:
            if e.follower == follower:
                return e
        return None

    @property
    def roots(self) -> tuple[str, ...]:
        followers = {e.follower for e in self.edges}
        return tuple(v for v in self.vehicles if v not in followers)

    def levels(self) -> Mapping[str, int]:
        """Formation level numbers (§7.3.3): a root is level 1, a follower one more than
        its leader."""
        lead = {e.follower: e.leader for e in self.edges}
        out: dict[str, int] = {}

        def level(v: str) -> int:
            if v not in out:
                out[v] = 1 if v not in lead else level(lead[v]) + 1
            return out[v]

        for v in self.vehicles:
            level(v)
        return out

    def topological_order(self) -> tuple[str, ...]:
        """Vehicles sorted so every leader comes before its followers."""
        lv = self.levels()
        return tuple(sorted(self.vehicles, key=lambda v: (lv[v], self.vehicles.index(v))))
