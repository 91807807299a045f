"""What an agent reports: the log row's columns and a follower's per-run statistics.

:class:`FollowerStats` accumulates, tick by tick, the figures of a follower's
:class:`FollowerSummary` (summary.json).  Split from :mod:`uavform.app.agent`, which
re-exports these names.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from uavform.controllers.base import Event
from uavform.oscillation import band_oscillation
from uavform.types import HoldCommand, VehicleState

LOG_COLUMNS = (
    "t_s",
    "vehicle",
    "north_m",
    "east_m",
    "alt_m",
    "heading_rad",
    "speed_mps",
    "turn_rate_rad_s",
    "cmd_speed_mps",
    "cmd_turn_rate_rad_s",
    "cmd_alt_m",
    "leader",
    "range_m",
    "bearing_rad",
    "range_error_m",
    "bearing_error_rad",
    "u1",
    "u2",
    "saturated",
    "events",
)

#: a follower has settled while |range error| and |bearing error| stay below these
SETTLE_RANGE_M = 1.0
SETTLE_BEARING_RAD = 0.01


@dataclass
class FollowerSummary:
    """Per-follower results (summary.json)."""

    leader: str
    controller: str
    final_range_error_m: float
    final_bearing_error_rad: float
    settle_time_s: float | None
    max_abs_cmd_speed_mps: float
    max_abs_cmd_turn_rate_rad_s: float
    min_range_m: float
    control_energy: float
    saturated_fraction: float
    events: dict[str, int]
    #: formation errors from ``metrics_from_s`` (the scenario's acquisition time) on
    metrics_from_s: float = 0.0
    rms_range_error_m: float = math.nan
    rms_bearing_error_rad: float = math.nan
    max_abs_range_error_m: float = math.nan
    max_abs_bearing_error_rad: float = math.nan
    #: the measured speed's and turn rate's RMS in uavform.oscillation.OSCILLATION_BAND_HZ
    #: from ``metrics_from_s`` on, and each one's spectral peak (a limit cycle shows here)
    speed_oscillation_rms_mps: float = math.nan
    speed_oscillation_hz: float = math.nan
    turn_oscillation_rms_rad_s: float = math.nan
    turn_oscillation_hz: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class FollowerStats:
    """A follower's statistics so far: commands (:meth:`add`, one per logged tick), formation
    errors (RMS and max from ``metrics_from_s`` on), settling, saturation and events."""

    __slots__ = (
        "energy",
        "events",
        "final_bearing_error_rad",
        "final_range_error_m",
        "m_b2",
        "m_bmax",
        "m_l2",
        "m_lmax",
        "m_n",
        "max_v",
        "max_w",
        "metrics_from_s",
        "min_range",
        "n",
        "sat",
        "settled_from",
        "speeds",
        "step_s",
        "turn_rates",
    )

    def __init__(self, metrics_from_s: float = 0.0) -> None:
        self.metrics_from_s = metrics_from_s
        #: event name -> count (controller events and link supervision)
        self.events: dict[str, int] = {}
        self.energy = 0.0
        self.max_v = 0.0
        self.max_w = 0.0
        self.min_range = math.inf
        #: controller updates, and those whose command was saturated
        self.n = 0
        self.sat = 0
        self.settled_from: float | None = None
        self.final_range_error_m = math.nan
        self.final_bearing_error_rad = math.nan
        # errors from metrics_from_s on: Σe_l², Σe_η², n, max|e_l|, max|e_η|
        self.m_l2 = 0.0
        self.m_b2 = 0.0
        self.m_n = 0
        self.m_lmax = 0.0
        self.m_bmax = 0.0
        # the measured speed and turn rate from metrics_from_s on, every ``step_s``
        self.speeds = array("d")
        self.turn_rates = array("d")
        self.step_s = math.nan

    def count(self, name: str) -> None:
        self.events[name] = self.events.get(name, 0) + 1

    def update(self, events: Iterable[Event], saturated: bool) -> None:
        """One controller update: its events and whether its command was saturated."""
        for e in events:
            self.count(e.value)
        self.sat += saturated
        self.n += 1

    def add(
        self,
        t: float,
        range_m: float,
        e_l: float,
        e_b: float,
        v: float,
        w: float,
        dt: float,
        speed_mps: float = math.nan,
        turn_rate_rad_s: float = math.nan,
    ) -> None:
        """One logged tick: the range and its errors (l, e_l, e_η), the command (V_c, ω_c)
        in force over ``dt``, the measured speed and turn rate."""
        self.energy += (v * v + w * w) * dt
        if abs(v) > self.max_v:
            self.max_v = abs(v)
        if abs(w) > self.max_w:
            self.max_w = abs(w)
        if range_m < self.min_range:
            self.min_range = range_m
        ael, aeb = abs(e_l), abs(e_b)
        if t >= self.metrics_from_s - 1e-9:
            self.m_l2 += e_l * e_l
            self.m_b2 += e_b * e_b
            self.m_n += 1
            if ael > self.m_lmax:
                self.m_lmax = ael
            if aeb > self.m_bmax:
                self.m_bmax = aeb
            self.speeds.append(speed_mps)
            self.turn_rates.append(turn_rate_rad_s)
            self.step_s = dt
        if ael < SETTLE_RANGE_M and aeb < SETTLE_BEARING_RAD:
            if self.settled_from is None:
                self.settled_from = t
        else:
            self.settled_from = None
        self.final_range_error_m = e_l
        self.final_bearing_error_rad = e_b

    def summary(self, leader: str, controller: str) -> FollowerSummary:
        m_n = self.m_n
        sv, fv = self._oscillation(self.speeds)
        sw, fw = self._oscillation(self.turn_rates)
        return FollowerSummary(
            leader=leader,
            controller=controller,
            final_range_error_m=self.final_range_error_m,
            final_bearing_error_rad=self.final_bearing_error_rad,
            settle_time_s=self.settled_from,
            max_abs_cmd_speed_mps=self.max_v,
            max_abs_cmd_turn_rate_rad_s=self.max_w,
            min_range_m=self.min_range,
            control_energy=self.energy,
            saturated_fraction=self.sat / max(1, self.n),
            events=dict(sorted(self.events.items())),
            metrics_from_s=self.metrics_from_s,
            rms_range_error_m=math.sqrt(self.m_l2 / m_n) if m_n else math.nan,
            rms_bearing_error_rad=math.sqrt(self.m_b2 / m_n) if m_n else math.nan,
            max_abs_range_error_m=self.m_lmax if m_n else math.nan,
            max_abs_bearing_error_rad=self.m_bmax if m_n else math.nan,
            speed_oscillation_rms_mps=sv,
            speed_oscillation_hz=fv,
            turn_oscillation_rms_rad_s=sw,
            turn_oscillation_hz=fw,
        )

    def _oscillation(self, samples: array) -> tuple[float, float]:
        if not samples or not all(math.isfinite(x) for x in samples):
            return math.nan, math.nan
        return band_oscillation(samples, self.step_s)


def leader_row(
    t: float, vid: str, st: VehicleState, cmd: HoldCommand, saturated: bool
) -> tuple[Any, ...]:
    """The log row of a scripted (root) vehicle."""
    return (
        t, vid, st.north_m, st.east_m, st.alt_m, st.heading_rad, st.speed_mps,
        st.turn_rate_rad_s, cmd.speed_mps, cmd.turn_rate_rad_s, cmd.alt_m,
        "", "", "", "", "", "", "", int(saturated), "",
    )  # fmt: skip


__all__ = [
    "LOG_COLUMNS",
    "SETTLE_BEARING_RAD",
    "SETTLE_RANGE_M",
    "FollowerStats",
    "FollowerSummary",
    "leader_row",
]
