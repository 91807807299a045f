"""Fit the SITL plane's TECS speed channel (sim/sitl/config.py PlantParams: rate limits, lag,
energy mode) to the speed steps of ``uavform identify`` runs (their ``steps.csv``) — how the
defaults were obtained from real ArduPlane SITL (docs/flight.md, "The emulated speed
channel").

    python -m sim.sitl.fit_speed_mode RUN/steps.csv [RUN2/steps.csv ...] [--png FIT.png]

Each change of the speed command with no altitude step and no max-rate turn within 18 s
after it is one window (3 s before to 18 s after).  The model, on ground speed: the command
slews at +up (at the plant's reference speed, ∝ 1/V: TECS's) / −down, then passes
(k s²/ω² + 1)/((τ s + 1)(s²/ω² + 2ζ s/ω + 1)); fitted over every window at once by
:func:`uavform.identification_tecs.fit_energy_mode` (what ``uavform identify`` fits on its
own speed steps).  Prints the parameters (the rates also as EAS at the plant's EAS2TAS)
and the RMS per file; ``--png`` plots measured against fitted.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from sim.sitl.config import PlantParams
from uavform.errors import InvalidValueError
from uavform.identification import Channel, StepRecord
from uavform.identification_tecs import EnergyModeFit, fit_energy_mode, offset_response

PRE_S, POST_S = 3.0, 18.0
NAMES = ("up_mps2", "down_mps2", "lag_s", "freq_rad_s", "damping", "zero_gain")


def windows(path: Path) -> list[StepRecord]:
    """The speed-step windows of one ``steps.csv`` as step records (``label``: the file)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    try:
        col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "segment"}
        t, v, c = col["t_s"], col["speed_mps"], col["cmd_speed_mps"]
        alt_c, w_c = col["cmd_alt_m"], col["cmd_turn_rate_rad_s"]
    except (IndexError, KeyError, ValueError) as e:
        raise InvalidValueError(
            str(path), type(e).__name__, "a steps.csv of uavform identify"
        ) from None
    out = []
    for i in np.flatnonzero(np.diff(c)) + 1:
        m = (t >= t[i] - PRE_S) & (t < t[i] + POST_S)
        if np.ptp(alt_c[m]) == 0.0 and np.ptp(w_c[m]) <= 0.2:
            out.append(StepRecord(Channel.SPEED, t[m], c[m], v[m], label=str(path)))
    return out


def params(f: EnergyModeFit) -> tuple[float, ...]:
    """The fit's parameters in NAMES order (simulate_energy_mode's)."""
    return (f.rate_up, f.rate_down, f.tau_s, f.freq_rad_s, f.damping, f.zero_gain)


def rate_ref_ground_mps() -> float:
    """The ground speed (no wind) of the plant's reference EAS for its rates: the up rate is
    fitted there, ∝ 1/V about it (PlantParams.speed_rate_ref_mps, uavform.tecs)."""
    plant = PlantParams()
    return plant.speed_rate_ref_mps * plant.eas2tas


def fit(recs: list[StepRecord]) -> tuple[tuple[float, ...], dict[str, float]]:
    """(parameters in NAMES order, RMS per source file): :func:`fit_energy_mode`."""
    if not recs:
        raise InvalidValueError("steps.csv", "no speed step", "a run with speed steps")
    ref = rate_ref_ground_mps()
    p = params(fit_energy_mode(recs, ref))
    rms = {}
    for src in dict.fromkeys(r.label for r in recs):
        e = np.concatenate(
            [offset_response(p, r, ref) - r.response for r in recs if r.label == src]
        )
        rms[src] = float(np.sqrt(np.mean(e * e)))
    return p, rms


def plot(p: tuple[float, ...], wins: list[StepRecord], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, len(wins), figsize=(3.2 * len(wins), 3.0), squeeze=False)
    for ax, w in zip(axs[0], wins, strict=True):
        ax.plot(w.t_s, w.command, color="0.6", lw=0.8, drawstyle="steps-post")
        ax.plot(w.t_s, w.response, lw=1.2, label="measured")
        ax.plot(w.t_s, offset_response(p, w, rate_ref_ground_mps()), "--", lw=1.2, label="fitted")
        ax.set_xlabel("t [s]", fontsize="small")
        ax.tick_params(labelsize="small")
        ax.grid(True)
    axs[0][0].set_ylabel("speed [m/s]")
    axs[0][0].legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.sitl.fit_speed_mode", description=__doc__)
    ap.add_argument("steps", nargs="+", type=Path, help="steps.csv of uavform identify runs")
    ap.add_argument("--png", type=Path, help="plot measured vs fitted here")
    args = ap.parse_args(argv)
    try:
        wins = [w for path in args.steps for w in windows(path)]
        p, rms = fit(wins)
    except (OSError, InvalidValueError) as e:
        print(f"fit_speed_mode: error: {e}", file=sys.stderr)
        return 2
    eas2tas = PlantParams().eas2tas
    print(f"{len(wins)} speed steps")
    for name, x in zip(NAMES, p, strict=True):
        print(f"  {name:12s} {x:.3f}")
    print(
        f"  as EAS at EAS2TAS {eas2tas:g}: up {p[0] / eas2tas:.3f} (at {rate_ref_ground_mps():g}"
        f" m/s of ground speed, ∝ 1/V), down {p[1] / eas2tas:.3f}"
    )
    for src, r in rms.items():
        print(f"  RMS {r:.3f} m/s  {src}")
    if args.png is not None:
        plot(p, wins, args.png)
        print(f"  plot: {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
