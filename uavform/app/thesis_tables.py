"""Reproduce thesis §6.5: Tables 6.1 and 6.2 (control energy), §6.5.3 cases 1 and 2, and
plots like Figs. 6.3-6.17.

Closed loops: one :class:`sim.vehicle.SimVehicle` of kind UNICYCLE (instant channels,
signed speed) per run, commanded at each controller's own sampling time δT (inputs held
over δT); the reference robot is integrated exactly (:class:`ScheduledReference`).  The
thesis' baselines are unbounded (peaks of tens of rad/s in its figures): their vehicle
limits are set to ±1e6.  See docs/thesis_tables.md for how each published number was
(or was not) reproduced.

``main()`` prints the reproduced values beside the published ones; with ``--out DIR`` it
also writes PNG plots.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.vehicle import InitialState, SimVehicle
from uavform.controllers._mpc_model import unicycle_step
from uavform.controllers.base import Event
from uavform.controllers.fsc_mpc import FscMpcController, FscMpcSettings, MpcState
from uavform.controllers.tracking import (
    AicardiController,
    AicardiSettings,
    AlphaAngle,
    KanayamaController,
    SamsonController,
    tracking_error,
)
from uavform.models import HoldingParams
from uavform.types import (
    HoldCommand,
    LeaderFrameOffset,
    VehicleKind,
    VehicleLimits,
    VehicleState,
    wrap_pi,
)

UNBOUNDED = 1e6  # the thesis runs its baselines without input limits
_ZERO = LeaderFrameOffset(0.0, 0.0)


# --------------------------------------------------------------------------------------
# Reference robot


@dataclass(frozen=True, slots=True)
class Segment:
    """From ``t_start_s`` on the reference applies [v, ω]; if ``set_heading_rad`` is given
    its orientation is set to that value at ``t_start_s`` (§6.5.1's perturbations)."""

    t_start_s: float
    speed_mps: float
    turn_rate_rad_s: float
    set_heading_rad: float | None = None


@dataclass(frozen=True, slots=True)
class ScheduledReference:
    """A virtual reference robot (6.2) driven by a piecewise-constant input schedule,
    integrated exactly (arcs)."""

    north_m: float
    east_m: float
    heading_rad: float
    segments: tuple[Segment, ...]

    def state(self, t_s: float) -> VehicleState:
        """The reference's state at ``t_s`` (a segment starting at t_s is already in force)."""
        x, y, th = self.north_m, self.east_m, self.heading_rad
        v = w = 0.0
        t = 0.0
        eps = 1e-9
        segs = self.segments
        for i, seg in enumerate(segs):
            if seg.t_start_s > t_s + eps:
                break
            end = segs[i + 1].t_start_s if i + 1 < len(segs) else math.inf
            if seg.t_start_s > t:
                x, y, th = unicycle_step(x, y, th, v, w, seg.t_start_s - t)
                t = seg.t_start_s
            if seg.set_heading_rad is not None:
                th = seg.set_heading_rad
            v, w = seg.speed_mps, seg.turn_rate_rad_s
            if end > t_s + eps:
                break
        if t_s > t:
            x, y, th = unicycle_step(x, y, th, v, w, t_s - t)
        return VehicleState(t_s, x, y, 0.0, wrap_pi(th), v, w)


def reference_651() -> ScheduledReference:
    """§6.5.1: from [0, 0, 0] with [1, 0]; orientation set to π/2 at 10 s and back to 0 at 20 s."""
    return ScheduledReference(
        0.0,
        0.0,
        0.0,
        (
            Segment(0.0, 1.0, 0.0),
            Segment(10.0, 1.0, 0.0, math.pi / 2),
            Segment(20.0, 1.0, 0.0, 0.0),
        ),
    )


def reference_at_rest() -> ScheduledReference:
    """§6.5.2: the goal [0, 0, 0]."""
    return ScheduledReference(0.0, 0.0, 0.0, (Segment(0.0, 0.0, 0.0),))


def reference_653_case1() -> ScheduledReference:
    """§6.5.3 case 1: from [0, 0, π/2] with [−1, 0.1], stops at 5 s."""
    return ScheduledReference(
        0.0, 0.0, math.pi / 2, (Segment(0.0, -1.0, 0.1), Segment(5.0, 0.0, 0.0))
    )


def reference_653_case2() -> ScheduledReference:
    """§6.5.3 case 2: from [0, 0, 0] with [1, 0], stops at 15 s, [−1, −0.1] from 20 s."""
    return ScheduledReference(
        0.0,
        0.0,
        0.0,
        (Segment(0.0, 1.0, 0.0), Segment(15.0, 0.0, 0.0), Segment(20.0, -1.0, -0.1)),
    )


# --------------------------------------------------------------------------------------
# Closed loop


@dataclass
class Run:
    """One closed-loop run sampled at the controller's δT."""

    name: str
    dt_s: float
    t_s: np.ndarray  # (N,) sample times
    robot: np.ndarray  # (N+1, 3) north, east, heading
    reference: np.ndarray  # (N+1, 3)
    inputs: np.ndarray  # (N, 2) applied v, ω
    errors: np.ndarray  # (N+1, 3) z_e (6.3)
    events: dict[str, int] = field(default_factory=dict)
    infos: list[dict[str, float]] = field(default_factory=list)

    def energy(self, samples: int | None = None, with_dt: bool = False) -> float:
        """Σ‖u_k‖² over the first ``samples`` samples (all if None), × δT if ``with_dt``."""
        u = self.inputs if samples is None else self.inputs[:samples]
        e = float(np.sum(u * u))
        return e * self.dt_s if with_dt else e

    def thesis_energy(self, last_t_s: float | None = None) -> float:
        """The published metric as reproduced: Σ_k ‖u_k‖² without δT over the samples
        t_k ≤ ``last_t_s`` (all samples if None; Table 6.1 matches with 29 s of a 30 s
        run — see docs/thesis_tables.md)."""
        if last_t_s is None:
            return self.energy()
        return self.energy(samples=math.floor(last_t_s / self.dt_s + 1e-9) + 1)


def closed_loop(
    name: str,
    controller: object,
    dt_s: float,
    reference: ScheduledReference,
    start: tuple[float, float, float],
    duration_s: float,
    max_speed_mps: float,
    max_turn_rate_rad_s: float,
    substeps: int = 8,
) -> Run:
    """Run ``controller`` on a unicycle SimVehicle against ``reference``."""
    limits = VehicleLimits(-max_speed_mps, max_speed_mps, max_turn_rate_rad_s)
    veh = SimVehicle(
        VehicleKind.UNICYCLE,
        InitialState(start[0], start[1], 0.0, start[2], 0.0),
        limits,
        HoldingParams(0.0, 0.0, 0.0, 0.0),
        dt_s,
        substeps=substeps,
    )
    n = round(duration_s / dt_s)
    memory = controller.reset()  # type: ignore[attr-defined]
    robot, refs, errs, inputs, times, infos = [], [], [], [], [], []
    events: dict[str, int] = {}
    for k in range(n):
        t = k * dt_s
        own = veh.latest_state()
        ref = reference.state(t)
        res = controller.step(t, own, ref, _ZERO, memory)  # type: ignore[attr-defined]
        memory = res.memory
        v, w = res.output.as_tuple()
        veh.send(HoldCommand(v, w, 0.0))
        pose = (own.north_m, own.east_m, own.heading_rad)
        rpose = (ref.north_m, ref.east_m, ref.heading_rad)
        robot.append(pose)
        refs.append(rpose)
        errs.append(tracking_error(rpose, pose))
        inputs.append((veh.command.speed_mps, veh.command.turn_rate_rad_s))
        times.append(t)
        infos.append(res.info)
        for ev in res.events:
            events[ev.value] = events.get(ev.value, 0) + 1
        veh.advance()
    own = veh.latest_state()
    ref = reference.state(n * dt_s)
    pose = (own.north_m, own.east_m, own.heading_rad)
    rpose = (ref.north_m, ref.east_m, ref.heading_rad)
    robot.append(pose)
    refs.append(rpose)
    errs.append(tracking_error(rpose, pose))
    return Run(
        name,
        dt_s,
        np.array(times),
        np.array(robot),
        np.array(refs),
        np.array(inputs),
        np.array(errs),
        events,
        infos,
    )


def fsc_mpc_settings(max_speed_mps: float = 4.0) -> FscMpcSettings:
    """§6.5.1's FSC-MPC data (H = 6, ρ = 0.95, Q = diag(5, 5, 1), R = I, P = I, δT = 0.5 s,
    |v| ≤ 4, |ω| ≤ 0.8); §6.5.3 case 2 uses |v| ≤ 5.  State: ``MpcState.AUTO`` — z_e (6.3)
    while the reference moves (all of §6.5.1), z_q (6.8) while it is at rest (§6.5.2, the
    stops of §6.5.3)."""
    return FscMpcSettings(
        min_speed_mps=-max_speed_mps, max_speed_mps=max_speed_mps, state=MpcState.AUTO
    )


def _fsc(reference: ScheduledReference, start, duration_s: float, vmax: float = 4.0) -> Run:
    s = fsc_mpc_settings(vmax)
    return closed_loop(
        "FSC-MPC", FscMpcController(s), s.dt_s, reference, start, duration_s, vmax, 0.8
    )


# --------------------------------------------------------------------------------------
# The scenarios


def scenario_651() -> list[Run]:
    """§6.5.1 trajectory tracking: Kanayama, Samson (δT = 0.1 s) and FSC-MPC (0.5 s), 30 s."""
    ref, start = reference_651(), (0.0, 3.0, 0.0)
    return [
        closed_loop("Kanayama", KanayamaController(), 0.1, ref, start, 30.0, UNBOUNDED, UNBOUNDED),
        closed_loop("Samson", SamsonController(), 0.1, ref, start, 30.0, UNBOUNDED, UNBOUNDED),
        _fsc(ref, start, 30.0),
    ]


STARTS_652 = ((1.0, 0.0, math.pi / 2), (-0.5, 0.867, math.pi / 2), (-0.5, -0.867, math.pi / 2))


def scenario_652() -> list[tuple[Run, Run]]:
    """§6.5.2 point stabilization from the three postures: Aicardi (δT = 0.05 s, 4 s) and
    FSC-MPC (10 s)."""
    ref = reference_at_rest()
    out = []
    for start in STARTS_652:
        # α as the thesis forms it (continuous θ, φ not wrapped): AlphaAngle.THESIS
        a = closed_loop("Aicardi", AicardiController(AicardiSettings(alpha=AlphaAngle.THESIS)),
                        0.05, ref, start, 4.0, UNBOUNDED, UNBOUNDED)  # fmt: skip
        out.append((a, _fsc(ref, start, 10.0)))
    return out


def case_653_1() -> list[Run]:
    """§6.5.3 case 1: reference backing up then stopping; robot at [10, 10, π/2];
    FSC-MPC and Samson, §6.5.1 settings, 30 s."""
    ref, start = reference_653_case1(), (10.0, 10.0, math.pi / 2)
    return [
        closed_loop("Samson", SamsonController(), 0.1, ref, start, 30.0, UNBOUNDED, UNBOUNDED),
        _fsc(ref, start, 30.0),
    ]


def case_653_2() -> list[Run]:
    """§6.5.3 case 2: reference forward, stop at 15 s, backwards from 20 s; robot at
    [0, 3, 0]; FSC-MPC with |v| ≤ 5, 30 s."""
    return [_fsc(reference_653_case2(), (0.0, 3.0, 0.0), 30.0, vmax=5.0)]


#: Table 6.1's sums stop at t = 29 s (291 samples at δT = 0.1 s reproduce both baselines
#: to all published digits; 300 samples give 605.16 / 630.08)
TABLE_6_1_LAST_T_S = 29.0
TABLE_6_1 = {"Kanayama": 596.1606, "Samson": 621.0847, "FSC-MPC": 87.5021}
TABLE_6_2 = (
    {"Aicardi": 1772.7122, "FSC-MPC": 10.4999},
    {"Aicardi": 586.2641, "FSC-MPC": 6.1507},
    {"Aicardi": 69.7075, "FSC-MPC": 3.7015},
)


@dataclass(frozen=True, slots=True)
class Row:
    label: str
    controller: str
    reproduced: float  # thesis_energy(): Σ‖u‖² without δT (Table 6.1: samples t ≤ 29 s)
    formula: float  # Σ‖u‖² δT over the whole run, the formula as printed
    published: float


def table_6_1(runs: Sequence[Run] | None = None) -> list[Row]:
    runs = scenario_651() if runs is None else runs
    return [
        Row(
            "tracking",
            r.name,
            r.thesis_energy(TABLE_6_1_LAST_T_S),
            r.energy(with_dt=True),
            TABLE_6_1[r.name],
        )
        for r in runs
    ]


def table_6_2(pairs: Sequence[tuple[Run, Run]] | None = None) -> list[Row]:
    pairs = scenario_652() if pairs is None else pairs
    rows = []
    for start, pub, pair in zip(STARTS_652, TABLE_6_2, pairs, strict=True):
        label = f"[{start[0]:g} {start[1]:g} π/2]"
        for r in pair:
            rows.append(Row(label, r.name, r.thesis_energy(), r.energy(with_dt=True), pub[r.name]))
    return rows


def format_rows(title: str, rows: Sequence[Row]) -> str:
    lines = [
        title,
        f"{'case':<22}{'controller':<10}{'reproduced':>12}{'published':>12}{'Σ‖u‖²δT':>12}",
    ]
    for r in rows:
        lines.append(
            f"{r.label:<22}{r.controller:<10}{r.reproduced:>12.4f}{r.published:>12.4f}"
            f"{r.formula:>12.4f}"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Plots


def plot_runs(runs: Sequence[Run], path: Path, title: str) -> None:
    """Trajectories (X = north, Y = east, as the thesis' X-Y axes), inputs and errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    ax = axes[0, 0]
    ax.plot(runs[0].reference[:, 0], runs[0].reference[:, 1], "k:", label="reference")
    for r in runs:
        ax.plot(r.robot[:, 0], r.robot[:, 1], label=r.name)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title(title)
    for r in runs:
        axes[0, 1].step(r.t_s, r.inputs[:, 0], where="post", label=f"{r.name} v")
        axes[1, 0].step(r.t_s, r.inputs[:, 1], where="post", label=f"{r.name} ω")
        n = len(r.t_s)
        e = r.errors[:n]
        axes[1, 1].plot(r.t_s, np.linalg.norm(e, axis=1), label=f"{r.name} ‖z_e‖")
    axes[0, 1].set_ylabel("v (m/s)")
    axes[1, 0].set_ylabel("ω (rad/s)")
    axes[1, 1].set_ylabel("‖z_e‖")
    for a in (axes[0, 1], axes[1, 0], axes[1, 1]):
        a.set_xlabel("t (s)")
        a.legend(fontsize=8)
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None, write: Callable[[str], None] = print) -> int:
    ap = argparse.ArgumentParser(prog="thesis_tables", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="directory for PNG plots")
    args = ap.parse_args(argv)
    r651 = scenario_651()
    r652 = scenario_652()
    write(format_rows("Table 6.1 — control energy, tracking (§6.5.1)", table_6_1(r651)))
    write("")
    write(format_rows("Table 6.2 — control energy, stabilization (§6.5.2)", table_6_2(r652)))
    write("")
    write(
        "reproduced: Σ‖u_k‖² without δT (Table 6.1: samples t_k ≤ 29 s; Table 6.2: all); "
        "see docs/thesis_tables.md"
    )
    for r in r651:
        if r.events:
            write(f"{r.name} §6.5.1 events: {r.events}")
    c1, c2 = case_653_1(), case_653_2()
    for label, runs in (("§6.5.3 case 1", c1), ("§6.5.3 case 2", c2)):
        for r in runs:
            write(
                f"{label} {r.name}: final ‖z_e‖ = {float(np.linalg.norm(r.errors[-1])):.4g}, "
                f"events {r.events or '{}'}"
            )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        plot_runs(r651, args.out / "ch6_651_tracking.png", "§6.5.1 tracking")
        for i, pair in enumerate(r652, start=1):
            plot_runs(pair, args.out / f"ch6_652_stabilization_{i}.png", f"§6.5.2 start {i}")
        plot_runs(c1, args.out / "ch6_653_case1.png", "§6.5.3 case 1")
        plot_runs(c2, args.out / "ch6_653_case2.png", "§6.5.3 case 2")
        write(f"plots written to {args.out}")
    return 0


__all__ = [
    "Event",
    "Row",
    "Run",
    "ScheduledReference",
    "Segment",
    "case_653_1",
    "case_653_2",
    "closed_loop",
    "main",
    "scenario_651",
    "scenario_652",
    "table_6_1",
    "table_6_2",
]

if __name__ == "__main__":
    raise SystemExit(main())
