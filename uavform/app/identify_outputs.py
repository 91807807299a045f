"""The outputs of ``uavform identify``: ``profile.toml``, ``steps.csv`` (every recorded
sample) and ``identify.png`` (per channel and step: measured vs the fitted model); with
sine dwells (``--sine-dwells``) also ``frequency_response.csv`` (a row per dwell: its
window, the measured speed / speed command, the identified model's G(j2πf) beside it) and
``frequency_response.png`` (a Bode plot of both), and :func:`describe_response` prints the
table."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from uavform.app.identify import SAMPLE_COLUMNS, IdentifyResult, model_response
from uavform.frequency_response import resonance_response, speed_model_response
from uavform.identification import GRAVITY_MPS2, Channel
from uavform.profile import VehicleProfile, to_toml
from uavform.speed_channel import speed_resonance

#: columns of frequency_response.csv
RESPONSE_COLUMNS = (
    "freq_hz", "gain", "phase_rad", "phase_deg", "coherence", "input_amplitude_mps",
    "model_gain", "model_phase_deg", "t_from_s", "t_to_s", "samples",
)  # fmt: skip
_UNITS = {Channel.SPEED: "m/s", Channel.TURN_RATE: "rad/s", Channel.ALTITUDE: "m"}


def write_profile(result: IdentifyResult, path: Path) -> None:
    path.write_text(to_toml(result.profile), encoding="utf-8")


def write_steps(result: IdentifyResult, path: Path) -> None:
    """One row per control period: SAMPLE_COLUMNS, ``segment`` the plan segment's label."""
    s, labels = result.samples, [seg.label for seg in result.plan.segments]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(SAMPLE_COLUMNS)
        for i in range(s.t_s.size):
            w.writerow((
                repr(float(s.t_s[i])), repr(float(s.speed_mps[i])),
                repr(float(s.turn_rate_rad_s[i])), repr(float(s.alt_m[i])),
                *(repr(float(x)) for x in s.commands[i]), labels[s.segment[i]],
            ))  # fmt: skip


def write_plot(result: IdentifyResult, path: Path, title: str) -> None:
    """identify.png: a row per channel, a panel per step (measured, fitted model, command);
    the bank limit's panel (steady max-rate turns vs g·tan φ/V) where there is room."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [[r for r in result.records if r.channel is c] for c in Channel]
    if result.profile.altitude is None:  # a ground vehicle: no altitude row
        rows = rows[:2]
    ncol = max(len(r) for r in rows) + 1
    fig, axs = plt.subplots(len(rows), ncol, figsize=(3.2 * ncol, 2.9 * len(rows)), squeeze=False)
    profile = result.profile
    for i, recs in enumerate(rows):
        for j in range(ncol):
            ax = axs[i][j]
            if j >= len(recs):
                ax.set_visible(False)
                continue
            r = recs[j]
            t = r.t_s - r.t_s[0]
            ax.plot(t, r.command, color="0.6", lw=0.8, drawstyle="steps-post", label="command")
            ax.plot(t, r.response, lw=1.2, label="measured")
            ax.plot(t, model_response(profile, r), "--", lw=1.2, label="fitted model")
            ax.set_title(r.label, fontsize="small")
            ax.set_xlabel("t − window start [s]", fontsize="small")
            ax.tick_params(labelsize="small")
            ax.grid(True)
            if j == 0:
                ax.set_ylabel(f"{r.channel.value} [{_UNITS[r.channel]}]")
                ax.legend(fontsize="x-small")
    _bank_panel(result, axs[0][ncol - 1], profile)
    fig.suptitle(f"{title}: step responses, measured vs the identified model", fontsize="medium")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _bank_panel(result: IdentifyResult, ax, profile: VehicleProfile) -> None:
    turns = result.saturated_turns
    if not turns:
        return
    ax.set_visible(True)
    v = np.array([s.speed_mps for s in turns])
    w = np.array([s.turn_rate_rad_s for s in turns])
    ax.plot(v, w, "o", label="steady max-rate turns")
    ax.plot(v, [profile.turn_rate.gain * abs(s.command_rad_s) for s in turns], "x", label="k_ω·ω_c")
    b = profile.turn_rate.bank_limit_rad
    if b is not None:
        vv = np.linspace(v.min() * 0.9, v.max() * 1.1, 50)
        a_max = GRAVITY_MPS2 * math.tan(b)
        label = f"φ_max {math.degrees(b):.1f}°" if profile.altitude is not None else (
            f"a_max {a_max:.2f} m/s²"
        )  # fmt: skip
        ax.plot(vv, a_max / vv, "--", label=label)
    name = "bank limit" if profile.altitude is not None else "lateral-acceleration limit"
    ax.set_title(name if b is not None else f"{name}: not reached", fontsize="small")
    ax.ticklabel_format(axis="y", useOffset=False)
    ax.set_xlabel("speed [m/s]", fontsize="small")
    ax.set_ylabel("|turn rate| [rad/s]", fontsize="small")
    ax.tick_params(labelsize="small")
    ax.grid(True)
    ax.legend(fontsize="x-small")


def _limit(x: float | None, unit: str) -> str:
    return "none" if x is None else f"{x:.3g} {unit}"


def _mode(result: IdentifyResult) -> str:
    """The TECS-like speed channel's line, when the profile has it."""
    s, f = result.profile.speed, result.speed
    if not s.has_mode:
        return ""
    return (
        f"\n             TECS-like: energy mode ω {s.mode_freq_rad_s:.3f} rad/s, ζ "
        f"{s.mode_damping:.3f}, k {s.mode_zero_gain:.3f} (a first-order fit: τ {f.tau_s:.2f} s, "
        f"RMS {f.rms_error:.3g} m/s)"
    )


def describe(result: IdentifyResult) -> str:
    """The profile's numbers with the fit RMS, a line per channel."""
    p = result.profile
    s, w, a = p.speed, p.turn_rate, p.altitude
    b = w.bank_limit_rad
    bank = (
        "not reached" if b is None
        else f"{math.degrees(b):.1f}°" if a is not None
        else f"{math.degrees(b):.1f}° (lateral accel ≤ {GRAVITY_MPS2 * math.tan(b):.2f} m/s²)"
    )  # fmt: skip
    return "\n".join((
        f"profile of {p.vehicle} ({p.source}, trim {p.trim_speed_mps:g} m/s)",
        f"  speed      τ {s.tau_s:.3f} s, dead time {s.dead_time_s:.3f} s, gain {s.gain:.3f}, "
        f"accel {_limit(s.rate_up_mps2, 'm/s²')}, decel {_limit(s.rate_down_mps2, 'm/s²')}; "
        f"RMS {s.rms_error_mps:.3g} m/s" + _mode(result),
        f"  turn rate  τ {w.tau_s:.3f} s, dead time {w.dead_time_s:.3f} s, gain {w.gain:.3f}, "
        f"bank limit {bank}; RMS {w.rms_error_rad_s:.3g} rad/s",
        "  altitude   none (a ground vehicle)" if a is None else
        f"  altitude   τa {a.tau_a_s:.3f} s, τb {a.tau_b_s:.3f} s, dead time "
        f"{a.dead_time_s:.3f} s, climb {_limit(a.max_climb_rate_mps, 'm/s')}, sink "
        f"{_limit(a.max_sink_rate_mps, 'm/s')}; RMS {a.rms_error_m:.3g} m",
    ))  # fmt: skip


def _model_at(result: IdentifyResult, freq_hz: float) -> complex:
    return complex(speed_model_response(result.profile.speed, freq_hz))


def _response_rows(result: IdentifyResult) -> list[tuple]:
    """A row per dwell (RESPONSE_COLUMNS), by increasing frequency."""
    s = result.samples
    rows = []
    for w, pt in zip(result.plan.dwell_windows(), result.profile.speed_response, strict=True):
        g = _model_at(result, pt.freq_hz)
        n = int(np.count_nonzero((s.t_s >= w.t_from_s) & (s.t_s < w.t_to_s)))
        rows.append((
            pt.freq_hz, pt.gain, pt.phase_rad, math.degrees(pt.phase_rad), pt.coherence,
            pt.input_amplitude, abs(g), math.degrees(math.atan2(g.imag, g.real)),
            w.t_from_s, w.t_to_s, n,
        ))  # fmt: skip
    return rows


def write_response(result: IdentifyResult, path: Path) -> None:
    """frequency_response.csv: RESPONSE_COLUMNS, a row per dwell."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(RESPONSE_COLUMNS)
        for row in _response_rows(result):
            w.writerow([repr(float(x)) if isinstance(x, float) else x for x in row])


def describe_response(result: IdentifyResult) -> str:
    """The measured points beside the identified speed model's G(j2πf), a line each."""
    a = result.profile.speed_response[0].input_amplitude if result.profile.speed_response else 0
    lines = [
        f"  speed frequency response (sine dwells, ±{a:.3g} m/s command): measured | model",
        "      f [Hz]    gain  phase [°]  coherence |    gain  phase [°]",
    ]
    for r in _response_rows(result):
        lines.append(
            f"    {r[0]:8.3g}  {r[1]:6.3f}  {r[3]:9.1f}  {r[4]:9.3f} |  {r[6]:6.3f}  {r[7]:9.1f}"
        )
    return "\n".join(lines)


def _ticks_125(lo: float, hi: float) -> tuple[list[float], list[str]]:
    """Log-axis ticks at 1, 2, 5 × 10ⁿ within [lo, hi], labelled plainly."""
    decades = 10.0 ** np.arange(np.floor(np.log10(lo)), np.ceil(np.log10(hi)) + 1)
    ticks = [float(x) for x in np.outer(decades, (1.0, 2.0, 5.0)).ravel() if lo <= x <= hi]
    return ticks, [f"{x:g}" for x in ticks]


def write_response_plot(result: IdentifyResult, path: Path, title: str) -> None:
    """frequency_response.png: gain and phase against frequency, the measured points, the
    identified speed model's curve and (≥ 3 points) that model times the resonance fitted to
    the points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    pts = result.profile.speed_response
    f = np.array([p.freq_hz for p in pts])
    ff = np.geomspace(f.min() / 1.5, f.max() * 1.5, 400)
    g = speed_model_response(result.profile.speed, ff)
    fig, (ax_g, ax_p) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
    ax_g.loglog(ff, np.abs(g), "--", color="C0", label="identified speed model")
    ax_g.loglog(f, [p.gain for p in pts], "o", color="C1", label="measured (sine dwells)")
    ax_g.set_ylabel("gain |V / V_c|")
    ax_p.semilogx(ff, np.degrees(np.angle(g)), "--", color="C0", label="identified speed model")
    fit = speed_resonance(result.profile.speed, pts)  # what uavform tune closes its loop through
    if fit is not None:
        gr = g * resonance_response(ff, fit.freq_rad_s, fit.damping, fit.delay_s)
        label = (
            f"× fitted resonance {fit.freq_rad_s / (2.0 * math.pi):.2f} Hz, ζ {fit.damping:.2f}, "
            f"{1e3 * fit.delay_s:.0f} ms"
        )
        ax_g.loglog(ff, np.abs(gr), ":", color="C2", label=label)
        ax_p.semilogx(ff, np.degrees(np.angle(gr)), ":", color="C2", label=label)
    ax_p.semilogx(f, [math.degrees(p.phase_rad) for p in pts], "o", color="C1", label="measured")
    ax_p.set_ylabel("phase ∠(V / V_c) [°]")
    ax_p.set_xlabel("frequency [Hz]")
    measured = [p.gain for p in pts if p.gain > 0.0]
    if measured:  # a zero of the model (TECS's near 0.08 Hz) would squash the points
        ax_g.set_ylim(bottom=min(measured) / 4.0)
    ax_p.set_xticks(*_ticks_125(ff[0], ff[-1]))  # the dwells are the points
    ax_p.xaxis.set_minor_formatter(NullFormatter())
    ax_g.set_yticks(*_ticks_125(*ax_g.get_ylim()))
    ax_g.yaxis.set_minor_formatter(NullFormatter())
    for ax in (ax_g, ax_p):
        ax.grid(True, which="both")
        ax.legend(fontsize="small")
    fig.suptitle(f"{title}: speed channel frequency response", fontsize="medium")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


__all__ = [
    "RESPONSE_COLUMNS",
    "describe",
    "describe_response",
    "write_plot",
    "write_profile",
    "write_response",
    "write_response_plot",
    "write_steps",
]
