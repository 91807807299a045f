"""``uavform campaign CONFIG --runs N --vary KEY=DIST ... [--seed S] [--workers W]
[--chunk C] [--executor process|dask] [--scheduler ADDRESS] [--engine auto|scalar|batch]``
(:mod:`uavform.app.campaign`, :mod:`uavform.app.campaign_exec`)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from uavform.app.cli_support import EXIT_OK
from uavform.app.outputs import OutputDir
from uavform.app.signals import Terminated
from uavform.errors import InvalidValueError, UavformError

MAX_RUNS = 1_000_000


def _int(option: str, text: str, lo: int, hi: int) -> int:
    try:
        x = int(text)
    except ValueError:
        x = lo - 1
    if not lo <= x <= hi:
        raise InvalidValueError(option, text, f"an integer in [{lo}, {hi}]")
    return x


class _Eta:
    """``campaign: 12/100 runs, 3.4 s, ETA 25 s`` — \\r-updated on a terminal."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.last = -1.0

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        if not self.tty and done < total and el - self.last < 2.0:
            return
        self.last = el
        eta = el / done * (total - done) if done else float("nan")
        end = "\n" if done >= total or not self.tty else ""
        sys.stderr.write(f"\rcampaign: {done}/{total} runs, {el:.1f} s, ETA {eta:.0f} s{end}")
        sys.stderr.flush()


def _cmd_campaign(args: argparse.Namespace) -> int:
    from uavform.app import config
    from uavform.app.campaign import check_campaign, parse_vary, run_campaign, write_outputs
    from uavform.app.campaign_exec import EXECUTORS

    path = config.resolve(args.config)
    base = tuple(args.set or ())
    scenario = config.load(path, base)
    runs = _int("--runs", args.runs, 1, MAX_RUNS)
    seed = _int("--seed", args.seed, 0, 2**63 - 1)
    workers = _int("--workers", args.workers or str(os.cpu_count() or 1), 1, 256)
    chunk = None if args.chunk is None else _int("--chunk", args.chunk, 1, MAX_RUNS)
    if args.executor not in EXECUTORS:
        raise InvalidValueError("--executor", args.executor, " or ".join(EXECUTORS))
    if args.scheduler is not None:
        if args.executor != "dask":
            raise InvalidValueError("--scheduler", args.scheduler, "only with --executor dask")
        if args.workers is not None:
            raise InvalidValueError(
                "--workers", args.workers, "not with --scheduler (the cluster's workers run it)"
            )
    if not args.vary:
        raise InvalidValueError("--vary", None, "at least one KEY=DIST")
    varies = [parse_vary(v) for v in args.vary]

    def checking(done: int, total: int) -> None:
        if not args.quiet:
            sys.stderr.write(f"\rcampaign: checked the draws of {done}/{total} runs")
            sys.stderr.flush()

    check_campaign(str(path), base, varies, runs, seed, args.engine, checking)
    if runs >= 1000 and not args.quiet:
        sys.stderr.write(f"\rcampaign: checked the draws of {runs}/{runs} runs\n")
    out = OutputDir(
        args.out if args.out is not None else Path("runs") / f"{scenario.name}-campaign"
    )
    meta: dict[str, Any] = {
        "scenario": scenario.name,
        "config": str(path),
        "runs": runs,
        "seed": seed,
        "vary": [{"path": v.path, "distribution": v.kind, "args": list(v.args)} for v in varies],
        "set": list(base),
        "executor": args.executor,
        "engine": args.engine,
        **({"scheduler": args.scheduler} if args.scheduler is not None else {}),
    }
    done: list = []
    eta = _Eta(not args.quiet)
    with out:
        assert out.tmp is not None
        try:
            run_campaign(
                str(path), base, varies, runs, seed, workers, done, eta,
                chunk=chunk, executor=args.executor, scheduler=args.scheduler,
                engine=args.engine,
            )  # fmt: skip
        except (KeyboardInterrupt, UavformError) as e:
            if isinstance(e, InvalidValueError) or not done:
                raise
            status = (
                "terminated" if isinstance(e, Terminated)
                else "interrupted" if isinstance(e, KeyboardInterrupt) else f"failed: {e}"
            )  # fmt: skip
            done.sort(key=lambda x: x[0])
            write_outputs(out.tmp, done, varies, {**meta, "status": status}, not args.no_plots)
            out.commit()
            sys.stderr.write(f"\ncampaign: {status}: {len(done)} finished runs in {out.path}\n")
            raise
        summary = write_outputs(
            out.tmp, done, varies, {**meta, "status": "complete"}, not args.no_plots
        )
        out.commit()
    print(json.dumps({"out": str(out.path), **summary}, indent=2))
    return EXIT_OK


def add_campaign_command(sub: Any) -> None:
    c = sub.add_parser("campaign", help="Monte-Carlo campaign of a scenario (lockstep runs)")
    c.add_argument("config", help="scenario TOML file or bundled name")
    c.add_argument("--runs", required=True, help="number of runs")
    c.add_argument(
        "--vary", action="append", metavar="KEY=DIST",
        help="a field and its distribution: uniform(a,b), normal(mu,sigma), choice(x,...), "
        "grid(a,b,n); e.g. vehicles.wing.autopilot.tau_turn_s=uniform(0.25,1.0)",
    )  # fmt: skip
    c.add_argument("--seed", default="0", help="campaign seed (reproducible)")
    c.add_argument(
        "--workers", default=None,
        help="worker processes of the pool or the LocalCluster (default: CPU count)",
    )  # fmt: skip
    c.add_argument(
        "--chunk", default=None, metavar="N",
        help="runs per unit of work (default: about 4 chunks per worker, at most 8 runs)",
    )  # fmt: skip
    c.add_argument(
        "--executor", default="process", metavar="{process,dask}",
        help="process: a local process pool (default); dask: a Dask distributed cluster "
        "(a LocalCluster of --workers processes, or --scheduler)",
    )  # fmt: skip
    c.add_argument(
        "--scheduler", default=None, metavar="ADDRESS",
        help="with --executor dask: an existing cluster's scheduler, e.g. tcp://HOST:8786",
    )  # fmt: skip
    c.add_argument(
        "--engine", default="auto", metavar="{auto,scalar,batch}",
        help="auto: the batched kernel (uavform.batch) for the runs it covers, the scalar "
        "runner for the rest (default); scalar: the scalar runner only; batch: refuse runs "
        "the kernel does not cover",
    )  # fmt: skip
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="base overrides")
    c.add_argument("--out", help="output directory (default runs/<scenario>-campaign)")
    c.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    c.add_argument("--quiet", action="store_true", help="no progress output")
    c.set_defaults(func=_cmd_campaign)


__all__ = ["add_campaign_command"]
