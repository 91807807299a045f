"""The same formation on JSBSim aircraft and on their identified first-order model (4.3).

    .venv/bin/uavform identify jsbsim/j3cub_c2_turns --vehicle wing --out runs/id-wing
    .venv/bin/python bench/jsbsim_vs_first_order.py jsbsim/j3cub_c2_turns \\
        --profile runs/id-wing/profile.toml --out runs/jsbsim-vs-model.png

Every vehicle of the scenario flies once as its JSBSim aircraft and once as the first-order
model with the profile's time constants, dead time and turn gain (``holding_params()``;
the model has no rate limits, which is where it and the Cub part).  The plot overlays the
followers' range and bearing errors; the script prints the RMS of each after 100 s."""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
from pathlib import Path

from uavform.app import config
from uavform.app.runner import run
from uavform.profile import from_toml


def _errors(result, vid: str) -> tuple[list[float], list[float], list[float]]:
    rows = [r for r in result.rows if r[1] == vid]
    return [r[0] for r in rows], [r[14] for r in rows], [r[15] for r in rows]


def _rms(t: list[float], e: list[float], t0: float = 100.0) -> float:
    late = [x for ti, x in zip(t, e, strict=True) if ti > t0]
    return math.sqrt(sum(x * x for x in late) / len(late)) if late else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--profile", required=True, help="profile.toml from `uavform identify`")
    ap.add_argument("--out", default="jsbsim-vs-first-order.png")
    args = ap.parse_args()
    path = config.resolve(args.config)
    data = config.load_dict(path)
    profile = from_toml(Path(args.profile).read_text(encoding="utf-8"))
    model = copy.deepcopy(data)
    params = dataclasses.asdict(profile.holding_params())
    for v in model["vehicles"]:
        v.pop("model", None)
        v.pop("jsbsim", None)
        v["autopilot"] = params
    model.pop("wind", None)
    runs = {
        "JSBSim": run(config.scenario_from_dict(data, path.parent)),
        "first-order model (identified)": run(config.scenario_from_dict(model, path.parent)),
    }
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    followers = [f["follower"] for f in data.get("formation", [])]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for label, res in runs.items():
        for vid in followers:
            t, el, eb = _errors(res, vid)
            ax[0].plot(t, el, label=f"{vid}: {label}")
            ax[1].plot(t, eb, label=f"{vid}: {label}")
            print(f"{vid:8s} {label:32s} RMS after 100 s: e_l {_rms(t, el):6.2f} m, "
                  f"e_η {_rms(t, eb):.4f} rad")  # fmt: skip
    ax[0].set_ylabel("range error e_l [m]")
    ax[1].set_ylabel("bearing error e_η [rad]")
    ax[1].set_xlabel("t [s]")
    ax[0].set_ylim(-30, 30)
    ax[1].set_ylim(-0.3, 0.3)
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set_title(f"{data['scenario']['name']}: JSBSim vs the identified first-order model")
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
