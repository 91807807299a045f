"""Validated scenarios in, the batch kernel's plain arrays out (:mod:`uavform.batch.kernel`).

A batch is a list of :class:`~uavform.scenario.Scenario` objects of one *structure* —
the same vehicles in the same formation graph, the same controller types, control period
and length — whose numbers (time constants, dead times, gains, limits, initial states,
schedules, set points) may differ run by run.  :func:`structure_key` says which scenarios
can share a batch; :func:`check_batchable` says whether the kernel covers a scenario at all
(:class:`NotBatchable` names what it does not: those runs take the scalar runner).

Covered: holding-mode (4.2)-(4.3) vehicles (fixed-wing and unicycle; dead time, turn-rate
gain, any substeps), scripted roots with their schedules, C1/C2/C3 followers at any period
with the hold mapping, its rate clips, the dead-time predictor and the reference governor;
leader shaping.  Not covered (scalar
runner): JSBSim vehicles, MPC and other controllers, fallbacks and link supervision,
successors, set-point changes, leader-frame offsets, scripted re-orientations.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavform.batch import kernel as K
from uavform.controllers._formation import Switching
from uavform.controllers.robust import LeaderTerms
from uavform.errors import UavformError
from uavform.models import HoldingParams, HoldingStep, StepCoefficients
from uavform.prediction import predictor_model
from uavform.scenario import AirframeModel, Scenario
from uavform.types import FormationSetpoint, VehicleKind

#: controllers the kernel runs, and their code in it
CONTROLLER_CODES = {"C1": 1, "C2": 2, "C3": 3}
_SWITCHING_CODES = {Switching.SIGN: 0, Switching.ARCTAN: 1, Switching.SATURATION: 2}
_LEADER_TERMS_CODES = {LeaderTerms.NONE: 0.0, LeaderTerms.ESTIMATED: 1.0}


class NotBatchable(UavformError, ValueError):
    """A scenario uses something the batch kernel does not cover (``reason`` says what)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"not covered by the batch engine: {reason}")


def check_batchable(s: Scenario) -> None:
    """Raise :class:`NotBatchable` naming the first thing of ``s`` the kernel does not run."""
    followers = {f.follower for f in s.followers}
    for v in s.vehicles:
        if v.model is not AirframeModel.HOLDING:
            raise NotBatchable(f"vehicles.{v.id}.model = {v.model.value!r}")
        if v.id not in followers and any(g.set_heading_rad is not None for g in v.schedule):
            raise NotBatchable(f"vehicles.{v.id}.schedule set_heading_rad")
    for f in s.followers:
        at = f"formation.{f.follower}"
        if f.controller.type not in CONTROLLER_CODES:
            raise NotBatchable(f"{at}.controller.type = {f.controller.type!r}")
        if not isinstance(f.setpoint, FormationSetpoint):
            raise NotBatchable(f"{at}.setpoint as a leader-frame offset")
        if f.setpoint_changes:
            raise NotBatchable(f"{at}.setpoint_changes")
        if f.fallback is not None or f.supervision is not None:
            raise NotBatchable(f"{at}: link supervision / fallback")
        if f.successor:
            raise NotBatchable(f"{at}.successor")
        if f.controller.hold.speed_dead_time_s > 0.0:
            raise NotBatchable(f"{at}.controller.hold.speed_dead_time_s")


def structure_key(s: Scenario) -> tuple[Any, ...]:
    """What runs of one batch must share (everything else may differ run by run)."""
    return (
        s.dt_s,
        round(s.duration_s / s.dt_s),
        tuple((v.id, v.kind) for v in s.vehicles),
        s.graph.topological_order(),
        tuple((f.follower, f.leader, f.controller.type) for f in s.followers),
    )


@dataclass(frozen=True)
class BatchInput:
    """The kernel's arrays for a batch (see :func:`uavform.batch.kernel.run_batch`)."""

    vehicle_ids: tuple[str, ...]
    follower_ids: tuple[str, ...]
    dt_s: float
    n_steps: int
    order: np.ndarray
    lead_of: np.ndarray
    follower_of: np.ndarray
    x0: np.ndarray
    vpar: np.ndarray
    nodes: np.ndarray
    seg: np.ndarray
    fpar: np.ndarray
    pnodes: np.ndarray

    @property
    def runs(self) -> int:
        return int(self.x0.shape[0])


def pack(scenarios: Sequence[Scenario]) -> BatchInput:
    """The arrays of a batch of scenarios of one structure (:func:`structure_key`)."""
    if not scenarios:
        raise ValueError("pack: no scenarios")
    first = scenarios[0]
    key = structure_key(first)
    for s in scenarios:
        check_batchable(s)
        if structure_key(s) != key:
            raise NotBatchable(f"scenario {s.name!r} differs in structure from {first.name!r}")
    vids = tuple(v.id for v in first.vehicles)
    fids = tuple(f.follower for f in first.followers)
    index = {vid: i for i, vid in enumerate(vids)}
    n_runs, n_veh, n_fol = len(scenarios), len(vids), len(fids)
    follower_of = np.full(n_veh, -1, np.int64)
    lead_of = np.zeros(max(n_fol, 1), np.int64)
    for j, f in enumerate(first.followers):
        follower_of[index[f.follower]] = j
        lead_of[j] = index[f.leader]
    order = np.array([index[v] for v in first.graph.topological_order()], np.int64)
    n_q = max(3 * s.substeps for s in scenarios)
    n_seg = max(1, max(len(v.schedule) for s in scenarios for v in s.vehicles))
    x0 = np.zeros((n_runs, n_veh, 7))
    vpar = np.zeros((n_runs, n_veh, K.N_VP))
    nodes = np.zeros((n_runs, n_veh, n_q, 4))
    seg = np.full((n_runs, n_veh, n_seg, 4), np.nan)
    fpar = np.zeros((n_runs, max(n_fol, 1), K.N_FP))
    pnodes = np.zeros((n_runs, max(n_fol, 1), K.N_PNODES, 4))
    for r, s in enumerate(scenarios):
        for v, spec in enumerate(s.vehicles):
            _pack_vehicle(spec, s, x0[r, v], vpar[r, v], nodes[r, v], seg[r, v])
            if follower_of[v] < 0:
                shaping = spec.shaping.for_followers(
                    f.setpoint for f in s.followers if f.leader == spec.id
                )
                if shaping.enabled:
                    vpar[r, v, K.VP_SHAPED] = 1.0
                    vpar[r, v, K.VP_SHAPE_W] = shaping.max_turn_accel_rad_s2
                    vpar[r, v, K.VP_SHAPE_V] = shaping.max_speed_accel_mps2
        for j, f in enumerate(s.followers):
            _pack_follower(f, s, fpar[r, j], pnodes[r, j])
    return BatchInput(
        vids, fids, first.dt_s, round(first.duration_s / first.dt_s),
        order, lead_of, follower_of, x0, vpar, nodes, seg, fpar, pnodes,
    )  # fmt: skip


@functools.lru_cache(maxsize=4096)
def _coefficients(params: HoldingParams, dt_s: float, substeps: int) -> StepCoefficients:
    return HoldingStep(params, dt_s, substeps).coefficients()


@functools.lru_cache(maxsize=4096)
def _predictor_coefficients(tau_speed_s: float, tau_turn_s: float, dt_s: float) -> StepCoefficients:
    return predictor_model(tau_speed_s, tau_turn_s, dt_s).coefficients()


def _pack_vehicle(spec: Any, s: Scenario, x0: Any, p: Any, nodes: Any, seg: Any) -> None:
    i, lim, ap = spec.initial, spec.limits, spec.autopilot
    x0[:] = (i.north_m, i.east_m, i.heading_rad, i.speed_mps, i.turn_rate_rad_s, i.alt_m, 0.0)
    p[K.VP_VMIN], p[K.VP_VMAX], p[K.VP_WMAX] = (
        lim.min_speed_mps, lim.max_speed_mps, lim.max_turn_rate_rad_s,
    )  # fmt: skip
    p[K.VP_CLIMB], p[K.VP_SINK] = lim.max_climb_rate_mps, lim.max_sink_rate_mps
    p[K.VP_TAU_V], p[K.VP_TAU_W], p[K.VP_GAIN] = (
        ap.tau_speed_s, ap.tau_turn_s, ap.turn_rate_gain,
    )  # fmt: skip
    p[K.VP_DELAY] = round(ap.dead_time_s / s.dt_s)
    p[K.VP_UNICYCLE] = float(spec.kind is VehicleKind.UNICYCLE)
    # the exact step's coefficients, from the scalar stepper itself (one formula, one place)
    coeffs = _coefficients(ap, s.dt_s, s.substeps)
    p[K.VP_NQ] = len(coeffs.nodes)
    nodes[: len(coeffs.nodes)] = coeffs.nodes
    p[K.VP_END_A], p[K.VP_END_B], p[K.VP_END_C] = coeffs.end
    if coeffs.altitude is not None:
        p[K.VP_HAS_ALT] = 1.0
        p[K.VP_ALT : K.VP_ALT + 4] = coeffs.altitude[0]
        p[K.VP_ALT + 4 : K.VP_ALT + 8] = coeffs.altitude[1]
    p[K.VP_NSEG] = len(spec.schedule)
    for j, g in enumerate(spec.schedule):
        seg[j] = (g.t_s, g.speed_mps, g.turn_rate_rad_s, math.nan if g.alt_m is None else g.alt_m)


def _pack_follower(f: Any, s: Scenario, q: Any, pnodes: Any) -> None:
    c, st, hold = f.controller, f.controller.settings, f.controller.hold
    q[K.FP_TYPE] = CONTROLLER_CODES[c.type]
    q[K.FP_K1], q[K.FP_K2] = st.k1, st.k2
    if c.type == "C2":
        q[K.FP_LIN], q[K.FP_SWG] = st.linear_gain, st.switching_gain
    if c.type in ("C2", "C3"):
        q[K.FP_SWKIND] = _SWITCHING_CODES[st.switching]
        q[K.FP_SWWIDTH] = st.switching_width
    if c.type == "C3":
        q[K.FP_BETA1], q[K.FP_BETA2] = st.beta1, st.beta2
        q[K.FP_TRK_A], q[K.FP_TRK_B] = st.tracker.alpha, st.tracker.beta
        q[K.FP_C3_LEAD] = _LEADER_TERMS_CODES[st.leader_terms]
    q[K.FP_RGUARD], q[K.FP_SGUARD] = st.guards.range_guard_m, st.guards.speed_guard_mps
    q[K.FP_H_TAUV], q[K.FP_H_TAUW] = hold.tau_speed_s, hold.tau_turn_s
    q[K.FP_H_KV], q[K.FP_H_KW] = hold.speed_gain, hold.turn_rate_gain
    q[K.FP_H_FILT], q[K.FP_H_BLEED] = hold.turn_filter_s, hold.speed_ref_bleed_s
    q[K.FP_H_ACC], q[K.FP_H_DEC] = hold.max_accel_mps2, hold.max_decel_mps2
    q[K.FP_H_ACC_REF] = hold.accel_ref_mps
    q[K.FP_PERIOD] = c.period_s
    q[K.FP_EVERY] = round(c.period_s / s.dt_s)
    nd = round(hold.dead_time_s / c.period_s)
    q[K.FP_NDELAY] = nd
    sp = f.setpoint
    q[K.FP_SP : K.FP_SP + 7] = (
        sp.range_m, sp.bearing_rad, sp.alt_offset_m, sp.range_rate_mps,
        sp.bearing_rate_rad_s, sp.range_accel_mps2, sp.bearing_accel_rad_s2,
    )  # fmt: skip
    if nd:
        coeffs = _predictor_coefficients(hold.tau_speed_s, hold.tau_turn_s, c.period_s)
        pnodes[:] = coeffs.nodes
        q[K.FP_P_END_A], q[K.FP_P_END_B], q[K.FP_P_END_C] = coeffs.end
    q[K.FP_METRICS_FROM] = s.metrics_from_s
    gov = c.governor
    if gov.enabled:
        q[K.FP_GOV] = 1.0
        q[K.FP_GOV_LMAX], q[K.FP_GOV_BMAX] = gov.max_range_error_m, gov.max_bearing_error_rad
        q[K.FP_GOV_RR], q[K.FP_GOV_RA] = gov.range_rate_mps, gov.range_accel_mps2
        q[K.FP_GOV_BR], q[K.FP_GOV_BA] = gov.bearing_rate_rad_s, gov.bearing_accel_rad_s2
    q[K.FP_T_HALF] = 0.5 * s.duration_s


__all__ = ["CONTROLLER_CODES", "BatchInput", "NotBatchable", "check_batchable", "pack",
           "structure_key"]  # fmt: skip
