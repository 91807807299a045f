"""``uavform tune CONFIG [--follower ID] [--profile FILE] [--margin-factor F]
[--predictor-margin S] [--points N] [--out DIR] [--set KEY=VALUE ...] [--quiet]``: the
delay margins and peak demands of a follower's C1/C2/C3 loop linearised about its slot
against a vehicle profile, and the fastest gains K that keep delay margin >= F × the
identified dead time and the demands within the limits (:mod:`uavform.tuning`,
docs/tuning.md) — with ``--predictor-margin S`` also the loop with its dead-time predictor
stable for a real dead time within the identified ± S (:mod:`uavform.tuning_predictor`,
reported for both gain sets either way).  Prints a table, writes
``tune.json`` and ``margins.png`` (the loops' Bode plots) to ``--out``.

``simulate``/``fly`` ``--tuned DIR|tune.json`` fly those gains (:func:`tuned_overrides`):
the tuned K applied to the follower's controller as ``--set`` overrides; summary.json
records ``"gains": "tuned"`` with the values.

Bad input (exit 2, nothing written): an unknown follower, a controller without gains to
tune (MPC, trackers), no profile, a margin factor <= 0, no gains meeting the constraints
(the constraint named; the hand gains' table is printed first)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

from uavform.app.cli_support import EXIT_OK, Progress
from uavform.app.outputs import OutputDir, _json_safe
from uavform.errors import InvalidValueError
from uavform.scenario import Scenario
from uavform.types import FormationSetpoint

TUNE_FILE = "tune.json"
POINTS_RANGE = (3, 25)


def _float_arg(option: str, text: str, allowed: str, lo: float = 0.0) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and x > lo):
        raise InvalidValueError(option, text, allowed)
    return x


def _points(text: str) -> int:
    lo, hi = POINTS_RANGE
    try:
        n = int(text)
    except ValueError:
        n = -1
    if not lo <= n <= hi:
        raise InvalidValueError("--points", text, f"an integer in [{lo}, {hi}]")
    return n


def _follower_id(scenario: Scenario, given: str | None) -> str:
    ids = [f.follower for f in scenario.followers]
    if given is None:
        if len(ids) != 1:
            allowed = "a follower of the scenario: " + (", ".join(ids) or "(none)")
            raise InvalidValueError("--follower", None, allowed)
        return ids[0]
    if given not in ids:
        raise InvalidValueError(
            "--follower", given, "a follower of the scenario: " + ", ".join(ids)
        )
    return given


def _profile_path(args: argparse.Namespace, config_path: Path, follower: str) -> tuple[Path, str]:
    """The profile file (``--profile``, else the follower's ``hold.profile``) and the option
    or field that named it."""
    from uavform.app import config

    if args.profile is not None:
        return Path(args.profile), "--profile"
    data = config.load_dict(config_path)
    for text in args.set or ():
        config.apply_override(data, *config.parse_override(text))
    field = f"formation.{follower}.controller.hold.profile"
    for f in data.get("formation", []):
        if isinstance(f, dict) and f.get("follower") == follower:
            hold = f.get("controller", {}).get("hold", {})
            if isinstance(hold, dict) and isinstance(hold.get("profile"), str):
                return Path(os.path.normpath(config_path.parent / hold["profile"])), field
    raise InvalidValueError(
        "--profile", None, f"a vehicle profile file (`uavform identify`), or {field} in the config"
    )


def _read_profile(path: Path, option: str) -> Any:
    from uavform.profile import from_toml

    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InvalidValueError(
            option, str(path), f"a readable profile file ({e.strerror})"
        ) from None
    try:
        return from_toml(text)
    except InvalidValueError as e:
        raise InvalidValueError(f"{option}:{e.field}", e.value, e.allowed) from None


def _root(scenario: Scenario, vid: str) -> str:
    seen = {vid}
    while (f := scenario.follower(vid)) is not None and f.leader not in seen:
        vid = f.leader
        seen.add(vid)
    return vid


def build_problem(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The :class:`~uavform.tuning.TuneProblem` of the command line, and what it was built
    from (for tune.json)."""
    from uavform import tuning
    from uavform.app import config
    from uavform.speed_channel import speed_resonance

    factor = _float_arg("--margin-factor", args.margin_factor, "a number > 0, e.g. 2.0")
    given = getattr(args, "predictor_margin", None)
    pmargin = (
        0.0
        if given is None
        else _float_arg("--predictor-margin", given, "a number of seconds > 0, e.g. 0.1")
    )
    path = config.resolve(args.config)
    scenario = config.load(path, args.set or ())
    fid = _follower_id(scenario, args.follower)
    spec = scenario.follower(fid)
    assert spec is not None
    ctl = spec.controller
    if ctl.type not in tuning.TUNABLE:
        raise InvalidValueError(
            f"formation.{fid}.controller.type", ctl.type,
            " | ".join(tuning.TUNABLE) + " (controllers with gains K to tune; "
            f"{ctl.type} has none)",
        )  # fmt: skip
    sw = getattr(ctl.settings, "switching", None)
    if sw is not None and sw.value == "sign":
        raise InvalidValueError(
            f"formation.{fid}.controller.settings.switching", "sign",
            "arctan | saturation (sgn has no linear part to tune about)",
        )  # fmt: skip
    ppath, pfield = _profile_path(args, path, fid)
    prof = _read_profile(ppath, pfield)
    sp = spec.setpoint
    if not isinstance(sp, FormationSetpoint):
        sp = sp.to_setpoint()
    leader = scenario.vehicle(spec.leader)
    root = scenario.vehicle(_root(scenario, fid))
    turn = max((abs(s.turn_rate_rad_s) for s in root.schedule), default=0.0)
    siblings = [f.setpoint for f in scenario.followers if f.leader == root.id]
    accel = root.shaping.for_followers(siblings).max_turn_accel_rad_s2
    problem = tuning.TuneProblem(
        controller=ctl.type,
        settings=ctl.settings,
        setpoint=sp,
        leader_speed_mps=leader.initial.speed_mps,
        leader_turn_rate_rad_s=turn,
        leader_turn_accel_rad_s2=accel,
        profile=prof,
        hold=ctl.hold,
        limits=scenario.vehicle(fid).limits,
        control_period_s=ctl.period_s,
        margin_factor=factor,
        predictor_margin_s=pmargin,
    )
    about = {
        "config": str(path),
        "scenario": scenario.name,
        "follower": fid,
        "leader": spec.leader,
        "controller": ctl.type,
        "profile": str(ppath),
        "profile_vehicle": prof.vehicle,
        "dead_time_s": dict(zip(tuning.CHANNELS, problem.dead_times_s, strict=True)),
        "speed_resonance": None
        if (res := speed_resonance(prof.speed, prof.speed_response)) is None
        else dataclasses.asdict(res),
        "speed_response_points": len(prof.speed_response),
        "margin_factor": factor,
        "predictor_margin_s": pmargin,
        "leader_speed_mps": problem.leader_speed_mps,
        "leader_turn_rate_rad_s": turn,
        "leader_turn_accel_rad_s2": accel,
        "hold": dataclasses.asdict(ctl.hold),
        "settings": _settings_dict(ctl.settings),
    }
    return problem, about


def _settings_dict(settings: Any) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(settings):
        v = getattr(settings, f.name)
        out[f.name] = v.value if hasattr(v, "value") else v
    return {k: v for k, v in out.items() if not dataclasses.is_dataclass(v)}


def _fmt_s(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.2f}"


def table(rows: list[tuple[str, Any]]) -> str:
    """The analyses as a text table, one row each: K, the design decay rate, per channel the
    delay margin against what the factor needs and the phase margin with the identified dead
    time, the factor both dead times at once tolerate, the equilibrium's range offset, the
    peak demands against the limits, and the constraints broken."""
    head = (
        f"{'gains':6s} {'K':17s} {'decay':>6s}  {'speed DM/need [s]':>17s} {'PM':>5s}  "
        f"{'turn DM/need [s]':>16s} {'PM':>5s} {'f×d':>5s} {'e_eq [m]':>8s}  "
        f"{'ΔV peak/room':>13s} {'ω peak/limit':>13s} {'V̇ peak/limit':>13s}  ok"
    )
    lines = [head]
    for name, a in rows:
        k = " ".join(f"{n}={v:.3f}" for n, v in a.gains.items())
        ms = []
        for m in a.margins:
            ms.append(f"{_fmt_s(m.delay_margin_s):>6s} / {m.required_s:5.2f}")
            ms.append("-" if math.isnan(m.phase_margin_deg) else f"{m.phase_margin_deg:4.0f}°")
        d = a.demands
        vlim = "-" if d.speed_rate_limit_mps2 is None else f"{d.speed_rate_limit_mps2:.2f}"
        peaks = (
            f"{d.speed_change_mps:5.1f} / {d.speed_room_mps:5.1f} "
            f"{d.turn_rate_rad_s:5.3f} / {d.turn_rate_limit_rad_s:5.3f} "
            f"{d.speed_rate_mps2:5.2f} / {vlim:>5s}"
            if a.stable
            else f"{'unstable':^41s}"
        )
        bad = a.violations()
        lines.append(
            f"{name:6s} {k:17s} {a.decay_rate_per_s:5.2f}/s  {ms[0]:>17s} {ms[1]:>5s}  "
            f"{ms[2]:>16s} {ms[3]:>5s} {_fmt_s(a.dead_time_factor):>5s} "
            f"{a.equilibrium_error[0]:8.2f}  {peaks}  " + ("yes" if not bad else ", ".join(bad))
        )
    return "\n".join(lines)


def _analysis_dict(a: Any) -> dict[str, Any]:
    out = dataclasses.asdict(a)
    out["violations"] = list(a.violations())
    out["margin_ratio"] = a.margin_ratio
    return out


def _plot(problem: Any, result: Any, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from uavform import tuning

    w = np.logspace(-2, 1.5, 600)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, ch in enumerate(tuning.CHANNELS):
        for name, a, style in (("hand", result.hand, "--"), ("tuned", result.tuned, "-")):
            d = a.margins[col].dead_time_s
            loop = tuning.open_loop(tuning.with_gains(problem, a.gains), ch)
            resp = np.array([complex(loop(1j * x)) for x in w]) * np.exp(-1j * w * d)
            label = f"{name} {a.gains} DM {_fmt_s(a.margins[col].delay_margin_s)} s"
            axes[0, col].loglog(w, np.abs(resp), style, label=label)
            axes[1, col].semilogx(w, np.degrees(np.unwrap(np.angle(resp))), style)
        axes[0, col].axhline(1.0, color="grey", lw=0.8)
        axes[1, col].axhline(-180.0, color="grey", lw=0.8)
        axes[0, col].set_title(f"{ch}: L(jω) e^(-jωd) broken at its dead time")
        axes[0, col].legend(fontsize=7)
        axes[1, col].set_xlabel("ω [rad/s]")
    axes[0, 0].set_ylabel("|L|")
    axes[1, 0].set_ylabel("arg L [deg]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _cmd_tune(args: argparse.Namespace) -> int:
    from uavform import tuning

    points = _points(args.points)
    problem, about = build_problem(args)
    out = OutputDir(
        args.out if args.out is not None else Path("runs") / f"{about['scenario']}-tune"
    )
    with out:
        progress = Progress(f"tune {about['follower']}", enabled=not args.quiet)
        progress.note(f"{about['controller']} against {about['profile']}: {points}² gains")
        print(
            f"{about['scenario']}: follower {about['follower']} ({about['controller']}), "
            f"profile {about['profile']} ({about['profile_vehicle']}); delay margin >= "
            f"{about['margin_factor']:g} × dead time "
            f"(speed {about['dead_time_s']['speed']:.3f} s, "
            f"turn {about['dead_time_s']['turn_rate']:.3f} s)"
        )
        if (res := about["speed_resonance"]) is not None:
            print(
                f"  speed channel: the model times the measured response's resonance "
                f"{res['freq_rad_s']:.2f} rad/s ({res['freq_rad_s'] / (2 * math.pi):.2f} Hz), "
                f"ζ {res['damping']:.3f}, delay {res['delay_s']:.3f} s "
                f"({about['speed_response_points']} points, log RMS {res['rms']:.2f})"
            )
        try:
            result = tuning.tune(problem, points)
        except tuning.InfeasibleGainsError:
            print(table([("hand", tuning.analyse(problem))]))
            _print_predictor({"hand": predictor_margin_of(problem)})
            raise
        print(table([("hand", result.hand), ("tuned", result.tuned)]))
        predictor = {
            "hand": predictor_margin_of(problem),
            "tuned": predictor_margin_of(tuning.with_gains(problem, result.tuned.gains)),
        }
        _print_predictor(predictor)
        assert out.tmp is not None
        doc = {
            **about,
            "evaluated": result.evaluated,
            "hand": _analysis_dict(result.hand),
            "tuned": _analysis_dict(result.tuned),
            "tuned_gains": result.tuned.gains,
            "predictor": {
                k: None if m is None else dataclasses.asdict(m) for k, m in predictor.items()
            },
        }
        (out.tmp / TUNE_FILE).write_text(json.dumps(_json_safe(doc), indent=2) + "\n")
        _plot(problem, result, out.tmp / "margins.png", f"{about['scenario']}: {about['profile']}")
        path = out.commit()
    print(f"  written to {path} (fly them: --tuned {path})")
    return EXIT_OK


def predictor_margin_of(problem: Any) -> Any:
    """The loop with its dead-time predictor (uavform.tuning_predictor) against the plant's
    dead time; None where the mapping predicts nothing or per channel."""
    from uavform import tuning_predictor

    hold = problem.hold
    if hold.dead_time_s < 0.5 * problem.control_period_s or hold.speed_dead_time_s > 0.0:
        return None
    return tuning_predictor.predictor_margin(problem)


#: above this the frequency a loop mode names is past what step-fitted channels describe
FIT_FREQ_HZ = 2.0


def _mode(m: Any) -> str:
    beyond = " (beyond what step-fitted channels describe: check it in a run)"
    return f"|z| {m.modulus:.3f} a period, {m.freq_hz:.2f} Hz" + (
        beyond if not m.stable and m.freq_hz >= FIT_FREQ_HZ else ""
    )


def _print_predictor(margins: dict[str, Any]) -> None:
    """One line per gain set: where the loop with the predictor is stable (module
    uavform.tuning_predictor), in the plant's dead time (the longer channel's)."""
    for name, m in margins.items():
        if m is None:
            print(f"  {name}: with the predictor: not analysed (no dead time, or one per channel)")
            continue
        head = (
            f"  {name}: with the predictor (d̂ {m.predicted_s:.2f} s), at the identified "
            f"dead time {max(m.identified_s):.3f} s: {_mode(m.at_identified)}"
        )
        if m.low_s is None:
            print(f"{head} — unstable: a run would oscillate there, bounded by the clips")
            continue
        edges = [f"stable for a plant dead time of {m.low_s:.3f}-{m.high_s:.3f} s"]
        if m.below is not None:
            edges.append(f"under {m.low_s:.3f} s it oscillates at {m.below.freq_hz:.2f} Hz")
        if m.above is not None:
            edges.append(f"past {m.high_s:.3f} s at {m.above.freq_hz:.2f} Hz")
        print(f"{head}; " + ", ".join(edges))


def tuned_overrides(args: argparse.Namespace) -> dict[str, Any] | None:
    """``--tuned DIR|tune.json``: the tuned gains appended to ``args.set`` (as overrides of
    the follower's controller settings) and the record summary.json keeps of them; None
    without ``--tuned``."""
    given = getattr(args, "tuned", None)
    if given is None:
        return None
    from uavform.app import config

    p = Path(given)
    p = p / TUNE_FILE if p.is_dir() else p
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        follower, controller = doc["follower"], doc["controller"]
        gains = {str(k): float(v) for k, v in doc["tuned_gains"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InvalidValueError(
            "--tuned", given, f"a `uavform tune` output directory or its {TUNE_FILE} ({e})"
        ) from None
    scenario = config.load(config.resolve(args.config), args.set or ())
    spec = scenario.follower(follower)
    if spec is None or spec.controller.type != controller:
        here = "none" if spec is None else spec.controller.type
        raise InvalidValueError(
            "--tuned", given,
            f"gains tuned for this config's follower and controller ({follower} flies {here} "
            f"here; {p} holds {controller} gains)",
        )  # fmt: skip
    args.set = [
        *(args.set or ()),
        *(f"formation.{follower}.controller.settings.{k}={v!r}" for k, v in gains.items()),
    ]
    return {"gains": "tuned", "tuned_gains": {follower: gains}, "tune_file": str(p)}


def record_gains(result: Any, record: dict[str, Any] | None) -> Any:
    """``result`` whose summary also carries ``record`` (:func:`tuned_overrides`)."""
    if record is not None:
        base = result.summary
        result.summary = lambda: {**base(), **record}
    return result


def add_tune_command(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser(
        "tune", help="delay margins and peak demands against a vehicle profile; tuned gains"
    )
    t.add_argument("config", help="scenario TOML file or bundled name")
    t.add_argument("--follower", help="the follower to tune (default: the only one)")
    t.add_argument("--profile", help="vehicle profile TOML (default: the follower's hold.profile)")
    t.add_argument(
        "--margin-factor", default="2.0",
        help="keep each channel's delay margin >= this × its identified dead time (default 2)",
    )  # fmt: skip
    t.add_argument(
        "--predictor-margin", default=None, metavar="S",
        help="also keep the loop with its dead-time predictor stable for a real dead time "
        "within the identified ± S seconds (default: reported, not required)",
    )  # fmt: skip
    t.add_argument(
        "--points", default="11",
        help=f"gain grid points per gain (default 11, {POINTS_RANGE[0]}-{POINTS_RANGE[1]})",
    )  # fmt: skip
    t.add_argument("--out", help="output directory (default runs/<scenario>-tune)")
    t.add_argument(
        "--set", action="append", metavar="KEY=VALUE",
        help="override a config field by dotted path (repeatable)",
    )  # fmt: skip
    t.add_argument("--quiet", action="store_true", help="no progress output")
    t.set_defaults(func=_cmd_tune)


__all__ = ["add_tune_command", "record_gains", "table", "tuned_overrides"]
