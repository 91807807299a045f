"""Run a batch and read its results back in the scalar runner's terms.

:func:`run_batch` packs scenarios of one structure (:mod:`uavform.batch.pack`), runs the
compiled kernel and returns a :class:`BatchResult`; :meth:`BatchResult.summary` gives a
follower's :class:`~uavform.app.agent.FollowerSummary` figures and
:meth:`BatchResult.campaign_metrics` the per-run metrics of ``uavform campaign``.
:func:`group_batches` splits a list of scenarios into batches the kernel can run (and the
ones it cannot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from uavform.batch import SERIES_POINTS
from uavform.batch import kernel as K
from uavform.batch.pack import BatchInput, NotBatchable, check_batchable, pack, structure_key
from uavform.scenario import Scenario


@dataclass(frozen=True)
class BatchResult:
    """The kernel's outputs: ``metrics[r, f, M_*]``, ``series[r, f, p]`` (|e_l| at
    ``series_t_s``) and, when asked for, ``trace[r, v, k, :]`` (the log row's columns)."""

    input: BatchInput
    metrics: np.ndarray
    series: np.ndarray
    series_t_s: np.ndarray
    trace: np.ndarray | None

    def summary(self, run: int, follower: str) -> dict[str, Any]:
        """The figures of the scalar runner's ``FollowerSummary`` (events as counts)."""
        m = self.metrics[run, self.input.follower_ids.index(follower)]
        n = m[K.M_N]
        settled = m[K.M_SETTLED_FROM]
        events = {
            name: int(m[i])
            for name, i in (
                ("nonfinite_output", K.M_EV_NONFINITE),
                ("range_guard", K.M_EV_RANGE),
                ("speed_guard", K.M_EV_SPEED),
            )
            if m[i]
        }
        return {
            "final_range_error_m": float(m[K.M_FINAL_EL]),
            "final_bearing_error_rad": float(m[K.M_FINAL_EB]),
            "settle_time_s": None if math.isnan(settled) else float(settled),
            "max_abs_cmd_speed_mps": float(m[K.M_MAX_V]),
            "max_abs_cmd_turn_rate_rad_s": float(m[K.M_MAX_W]),
            "min_range_m": float(m[K.M_MIN_RANGE]),
            "control_energy": float(m[K.M_ENERGY]),
            "saturated_fraction": float(m[K.M_SAT] / max(1.0, m[K.M_UPDATES])),
            "events": events,
            "rms_range_error_m": math.sqrt(m[K.M_L2] / n) if n else math.nan,
            "rms_bearing_error_rad": math.sqrt(m[K.M_B2] / n) if n else math.nan,
            "max_abs_range_error_m": float(m[K.M_LMAX]) if n else math.nan,
            "max_abs_bearing_error_rad": float(m[K.M_BMAX]) if n else math.nan,
        }

    def campaign_metrics(self, run: int) -> dict[str, dict[str, Any]]:
        """Run ``run``'s metrics per follower, as ``uavform campaign`` records them (RMS
        over the second half of the run, maxima over all of it)."""
        out = {}
        for f, vid in enumerate(self.input.follower_ids):
            m = self.metrics[run, f]
            s = self.summary(run, vid)
            nh = m[K.M_H_N]
            out[vid] = {
                "final_range_error_m": s["final_range_error_m"],
                "final_bearing_error_rad": s["final_bearing_error_rad"],
                "max_abs_range_error_m": float(m[K.M_ALL_LMAX]),
                "max_abs_bearing_error_rad": float(m[K.M_ALL_BMAX]),
                "rms_range_error_m": math.sqrt(m[K.M_H_L2] / nh) if nh else math.nan,
                "rms_bearing_error_rad": math.sqrt(m[K.M_H_B2] / nh) if nh else math.nan,
                "settle_time_s": s["settle_time_s"],
                "saturated_fraction": s["saturated_fraction"],
                "min_range_m": s["min_range_m"],
                "failed": s["settle_time_s"] is None,
                "series_t_s": self.series_t_s.tolist(),
                "series_abs_range_error_m": self.series[run, f].tolist(),
            }
        return out


def run_batch(scenarios: Sequence[Scenario], trace: bool = False) -> BatchResult:
    """Run scenarios of one structure together (``trace``: keep every tick's state)."""
    inp = pack(scenarios)
    return run_packed(inp, trace)


def run_packed(inp: BatchInput, trace: bool = False) -> BatchResult:
    """Run packed arrays through the kernel."""
    rows = inp.n_steps + 1
    stride = max(1, rows // SERIES_POINTS)
    n_fol = inp.fpar.shape[1]
    metrics = np.zeros((inp.runs, n_fol, K.N_M))
    series = np.zeros((inp.runs, n_fol, (rows - 1) // stride + 1))
    tr = np.zeros((inp.runs, len(inp.vehicle_ids), rows if trace else 0, K.N_TRACE))
    K.run_batch(
        inp.dt_s, inp.n_steps, inp.order, inp.lead_of, inp.follower_of, inp.x0, inp.vpar,
        inp.nodes, inp.seg, inp.fpar, inp.pnodes, metrics, series, stride, tr,
    )  # fmt: skip
    t = np.arange(0, rows, stride) * inp.dt_s
    return BatchResult(inp, metrics, series, t, tr if trace else None)


def warm_up(scenario: Scenario) -> bool:
    """Compile (or load from the cache) the kernel by running one tick of ``scenario``, so
    that worker processes forked afterwards have it ready; False if the kernel does not
    cover ``scenario`` (nothing done)."""
    try:
        inp = pack([scenario])
    except NotBatchable:
        return False
    run_packed(replace(inp, n_steps=1))
    return True


def group_batches(
    scenarios: Sequence[Scenario],
) -> tuple[list[list[int]], list[tuple[int, str]]]:
    """Indices of ``scenarios`` grouped into batches of one structure, and the (index,
    reason) of those the kernel does not cover."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    scalar: list[tuple[int, str]] = []
    for i, s in enumerate(scenarios):
        try:
            check_batchable(s)
        except NotBatchable as e:
            scalar.append((i, e.reason))
            continue
        groups.setdefault(structure_key(s), []).append(i)
    return list(groups.values()), scalar


__all__ = ["SERIES_POINTS", "BatchResult", "group_batches", "run_batch", "run_packed", "warm_up"]
