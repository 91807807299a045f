"""``uavform campaign CONFIG --runs N --vary KEY=DIST ...``: Monte-Carlo campaigns (§8.2).

Each ``--vary`` names a config field by its ``--set`` path and a distribution:
``uniform(a,b)``, ``normal(mu,sigma)``, ``choice(x,y,...)``, ``grid(a,b,n)`` (n values from a
to b, run i taking value i mod n).  Run i draws its values from its own generator
(``numpy.random.SeedSequence(seed).spawn``), so a campaign is reproducible from its seed and
independent of how many workers run it and in which chunk.  The runs are lockstep scenario
runs (:func:`uavform.app.runner.run`, the scalar reference path) in chunks
(:func:`run_chunk`, the unit of work) on a process pool or a Dask cluster
(:mod:`uavform.app.campaign_exec`).

Per run and follower it records the final, maximum and RMS (second half of the run) range
and bearing errors, the settle time, the saturated fraction and the minimum range; a run
*fails* when a follower has not settled.  Outputs: ``runs.csv`` and ``runs.parquet`` (the
same table, typed), ``summary.json`` (percentiles, failure rate), and plots (error envelopes
over time with percentile bands, histograms, the failure map over the two parameters most
correlated with the RMS range error).  A campaign cut short keeps the finished runs.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uavform.batch import SERIES_POINTS as ENVELOPE_POINTS
from uavform.errors import InvalidValueError
from uavform.scenario import Scenario

DISTRIBUTIONS = "uniform(a,b), normal(mu,sigma), choice(x,y,...), grid(a,b,n)"
#: how runs are computed (run_chunk): the batch kernel where it covers a run, always the
#: scalar runner, or the batch kernel only
ENGINES = ("auto", "scalar", "batch")
_DIST_RE = re.compile(r"^\s*(uniform|normal|choice|grid)\s*\((.*)\)\s*$")


@dataclass(frozen=True)
class Vary:
    """One varied field: its ``--set`` path and its distribution."""

    path: str
    kind: str
    args: tuple[Any, ...]

    def draw(self, rng: np.random.Generator, run: int) -> Any:
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            return float(rng.normal(self.args[0], self.args[1]))
        if self.kind == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        a, b, n = self.args  # grid
        return float(np.linspace(a, b, int(n))[run % int(n)])


def _number(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(text)
    return x


def parse_vary(text: str) -> Vary:
    """``KEY=DIST`` (module docstring); InvalidValueError naming ``--vary`` otherwise."""
    path, eq, dist = text.partition("=")
    path = path.strip()
    m = _DIST_RE.match(dist)
    if not eq or not path or m is None:
        raise InvalidValueError("--vary", text, f"KEY=DIST with DIST one of {DISTRIBUTIONS}")
    kind, body = m.group(1), m.group(2)
    parts = [p.strip() for p in body.split(",") if p.strip()]
    try:
        if kind == "choice":
            if not parts:
                raise ValueError
            args: tuple[Any, ...] = tuple(_choice_value(p) for p in parts)
        elif kind == "grid":
            if len(parts) != 3:
                raise ValueError
            a, b, n = _number(parts[0]), _number(parts[1]), _number(parts[2])
            if n < 1 or n != int(n):
                raise ValueError
            args = (a, b, int(n))
        else:
            if len(parts) != 2:
                raise ValueError
            args = (_number(parts[0]), _number(parts[1]))
            if kind == "uniform" and not args[0] <= args[1]:
                raise ValueError
            if kind == "normal" and not args[1] >= 0.0:
                raise ValueError
    except ValueError:
        allowed = {
            "uniform": "uniform(a,b) with finite a <= b",
            "normal": "normal(mu,sigma) with finite mu and sigma >= 0",
            "choice": "choice(x,y,...) with at least one value",
            "grid": "grid(a,b,n) with finite a, b and an integer n >= 1",
        }[kind]
        raise InvalidValueError(f"--vary {path}", dist.strip(), allowed) from None
    return Vary(path, kind, args)


def _choice_value(text: str) -> Any:
    try:
        return _number(text)
    except ValueError:
        return text.strip("'\"")


def draw_runs(varies: Sequence[Vary], runs: int, seed: int) -> list[dict[str, Any]]:
    """Every run's values: run i from its own child generator of ``seed``."""
    children = np.random.SeedSequence(seed).spawn(runs)
    out = []
    for i, child in enumerate(children):
        rng = np.random.default_rng(child)
        out.append({v.path: v.draw(rng, i) for v in varies})
    return out


def _override(path: str, value: Any) -> str:
    return f"{path}={value!r}" if isinstance(value, float | int) else f'{path}="{value}"'


def run_metrics(config_path: str, base: Sequence[str], values: Mapping[str, Any]) -> dict[str, Any]:
    """One run on the scalar runner: its per-follower metrics and error time series."""
    return scalar_metrics(_load_run(config_path, base, values))


def _load_run(config_path: str, base: Sequence[str], values: Mapping[str, Any]) -> Scenario:
    from uavform.app import config

    return config.load(config_path, [*base, *(_override(k, v) for k, v in values.items())])


def scalar_metrics(scenario: Scenario) -> dict[str, Any]:
    """A scenario's per-follower metrics and error time series, on the scalar runner."""
    from uavform.app.runner import run

    result = run(scenario)
    out: dict[str, Any] = {}
    t_half = 0.5 * scenario.duration_s
    for vid, summary in result.followers.items():
        rows = [r for r in result.rows if r[1] == vid]
        t = np.array([r[0] for r in rows])
        el = np.array([r[14] for r in rows], float)
        eb = np.array([r[15] for r in rows], float)
        late = t >= t_half
        stride = max(1, len(rows) // ENVELOPE_POINTS)
        out[vid] = {
            "final_range_error_m": summary.final_range_error_m,
            "final_bearing_error_rad": summary.final_bearing_error_rad,
            "max_abs_range_error_m": float(np.max(np.abs(el))),
            "max_abs_bearing_error_rad": float(np.max(np.abs(eb))),
            "rms_range_error_m": float(np.sqrt(np.mean(el[late] ** 2))),
            "rms_bearing_error_rad": float(np.sqrt(np.mean(eb[late] ** 2))),
            "settle_time_s": summary.settle_time_s,
            "saturated_fraction": summary.saturated_fraction,
            "min_range_m": summary.min_range_m,
            "failed": summary.settle_time_s is None,
            "series_t_s": t[::stride].tolist(),
            "series_abs_range_error_m": np.abs(el[::stride]).tolist(),
            "engine": "scalar",
        }
    return out


def run_chunk(
    config_path: str,
    base: Sequence[str],
    items: Sequence[tuple[int, dict[str, Any]]],
    engine: str = "auto",
) -> list[tuple[int, dict[str, Any], dict[str, Any]]]:
    """A chunk of runs (what an executor is given): (run, values, metrics) for each
    (run, values) of ``items``.  ``engine``: ``auto`` runs what the batch kernel covers
    through it (uavform.batch, one batch per structure) and the rest on the scalar runner;
    ``scalar`` runs everything on the scalar runner; ``batch`` refuses what the kernel does
    not cover (:class:`~uavform.batch.pack.NotBatchable`)."""
    _check_engine(engine)
    scenarios = [_load_run(config_path, base, values) for _, values in items]
    metrics: dict[int, dict[str, Any]] = {}
    rest: list[int] = list(range(len(items)))
    if engine != "scalar" and (engine == "batch" or _batch_engine_available()):
        from uavform.batch.engine import group_batches, run_batch
        from uavform.batch.pack import NotBatchable

        groups, scalar = group_batches(scenarios)
        if engine == "batch" and scalar:
            raise NotBatchable(f"run {items[scalar[0][0]][0]}: {scalar[0][1]}")
        for group in groups:
            result = run_batch([scenarios[j] for j in group])
            for k, j in enumerate(group):
                metrics[j] = result.campaign_metrics(k)
                for m in metrics[j].values():
                    m["engine"] = "batch"
        rest = [j for j, _ in scalar]
    for j in rest:
        metrics[j] = scalar_metrics(scenarios[j])
    return [(i, values, metrics[j]) for j, (i, values) in enumerate(items)]


def _batch_engine_available() -> bool:
    """Whether the compiled kernel imports here (``auto`` falls back to the scalar runner
    on a worker without numba; ``batch`` then fails with the ImportError)."""
    try:
        import uavform.batch.kernel  # noqa: F401
    except ImportError:
        return False
    return True


def _check_engine(engine: str) -> None:
    if engine not in ENGINES:
        raise InvalidValueError("--engine", engine, " | ".join(ENGINES))


def first_batchable(
    config_path: str, base: Sequence[str], items: Sequence[tuple[int, dict[str, Any]]],
    tries: int = 32,
) -> Scenario | None:  # fmt: skip
    """The first of the first ``tries`` runs that the batch kernel covers (None: none)."""
    from uavform.batch.pack import NotBatchable, check_batchable

    for _, values in items[:tries]:
        scenario = _load_run(config_path, base, values)
        try:
            check_batchable(scenario)
        except NotBatchable:
            continue
        return scenario
    return None


def check_campaign(
    config_path: str,
    base: Sequence[str],
    varies: Sequence[Vary],
    runs: int = 1,
    seed: int = 0,
    engine: str = "auto",
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """Before any run starts: every run's drawn values make a valid scenario (a ConfigError
    naming the field, the run and its value otherwise — a distribution that reaches past
    what a field allows is bad input), and with ``engine = "batch"`` the kernel covers it.
    About 1 ms per run; ``progress(checked, runs)`` every 1,000 runs."""
    from uavform.errors import ConfigError

    _check_engine(engine)
    for i, values in enumerate(draw_runs(varies, runs, seed)):
        if progress is not None and i and i % 1000 == 0:
            progress(i, runs)
        try:
            scenario = _load_run(config_path, base, values)
        except ConfigError as e:
            drawn = ", ".join(f"{k}={v!r}" for k, v in values.items())
            raise ConfigError(
                f"{e.field} (run {i} of the campaign drew {drawn})", e.value, e.allowed
            ) from None
        if engine == "batch":
            from uavform.batch.pack import NotBatchable, check_batchable

            try:
                check_batchable(scenario)
            except NotBatchable as e:
                raise InvalidValueError(
                    "--engine", engine, f"auto or scalar for this scenario ({e})"
                ) from None


def run_campaign(
    config_path: str,
    base: Sequence[str],
    varies: Sequence[Vary],
    runs: int,
    seed: int,
    workers: int,
    done: list[tuple[int, dict[str, Any], dict[str, Any]]],
    progress: Callable[[int, int], None] | None = None,
    *,
    chunk: int | None = None,
    executor: str = "process",
    scheduler: str | None = None,
    engine: str = "auto",
) -> list[tuple[int, dict[str, Any], dict[str, Any]]]:
    """Run the campaign in chunks of ``chunk`` runs (None: several per worker) on
    ``executor`` (``process``, or ``dask``: a LocalCluster of ``workers``, or the cluster at
    ``scheduler``), each run on ``engine`` (:func:`run_chunk`); ``done`` receives (run,
    values, metrics) as chunks finish (a caller keeps them if the campaign is cut short),
    ``progress`` (runs done, runs).  Sorted by run on return."""
    from uavform.app.campaign_exec import execute

    def on_done(results: list[tuple[int, dict[str, Any], dict[str, Any]]]) -> None:
        done.extend(results)
        if progress is not None:
            progress(len(done), runs)

    _check_engine(engine)
    items = list(enumerate(draw_runs(varies, runs, seed)))
    if engine != "scalar" and scheduler is None:
        # compile the kernel here, once: forked pool workers inherit it, a LocalCluster's
        # find it in numba's cache (a fresh install would otherwise compile it in every
        # worker at once); a remote cluster's workers compile their own
        scenario = first_batchable(config_path, base, items)
        if scenario is not None:
            from uavform.batch.engine import warm_up

            warm_up(scenario)
    execute(executor, config_path, base, items, chunk, workers, scheduler, on_done, engine)
    done.sort(key=lambda x: x[0])
    return done


METRICS = (
    "final_range_error_m", "final_bearing_error_rad", "max_abs_range_error_m",
    "max_abs_bearing_error_rad", "rms_range_error_m", "rms_bearing_error_rad",
    "settle_time_s", "saturated_fraction", "min_range_m", "failed",
)  # fmt: skip


def write_outputs(
    out: Path,
    done: Sequence[tuple[int, dict[str, Any], dict[str, Any]]],
    varies: Sequence[Vary],
    meta: dict[str, Any],
    plots: bool,
) -> dict[str, Any]:
    """runs.csv, runs.parquet, summary.json and the plots into ``out`` (a staged
    directory)."""
    import csv
    import json

    paths = [v.path for v in varies]
    rows = [
        [i, vid, *(values[p] for p in paths), *(m[k] for k in METRICS)]
        for i, values, metrics in done
        for vid, m in metrics.items()
    ]
    with open(out / "runs.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "follower", *paths, *METRICS])
        w.writerows(rows)
    write_parquet(out / "runs.parquet", rows, varies, meta)
    summary = summarize(done, meta)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if plots and done:
        plot_campaign(out, done, varies)
    return summary


def write_parquet(
    path: Path, rows: Sequence[Sequence[Any]], varies: Sequence[Vary], meta: Mapping[str, Any]
) -> None:
    """The rows of runs.csv, typed: run int64, follower string, a varied value float64 (a
    ``choice`` with a non-number: string), the metrics float64 (settle time null when not
    settled), ``failed`` bool; the campaign's meta data as JSON in the file's metadata."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    def vary_type(v: Vary) -> Any:
        numeric = v.kind != "choice" or all(isinstance(a, float) for a in v.args)
        return pa.float64() if numeric else pa.string()

    types = [pa.int64(), pa.string(), *(vary_type(v) for v in varies)]
    types += [pa.bool_() if k == "failed" else pa.float64() for k in METRICS]
    names = ["run", "follower", *(v.path for v in varies), *METRICS]
    columns = [list(c) for c in zip(*rows, strict=True)] if rows else [[] for _ in names]
    arrays = [
        pa.array([x if x is None or t != pa.string() else str(x) for x in c], type=t)
        for c, t in zip(columns, types, strict=True)
    ]
    table = pa.Table.from_arrays(arrays, names=names)
    table = table.replace_schema_metadata({"uavform.campaign": json.dumps(meta)})
    pq.write_table(table, path)


def summarize(
    done: Sequence[tuple[int, dict[str, Any], dict[str, Any]]], meta: dict[str, Any]
) -> dict[str, Any]:
    followers: dict[str, Any] = {}
    vids = sorted({vid for _, _, m in done for vid in m})
    for vid in vids:
        ms = [m[vid] for _, _, m in done if vid in m]
        stats: dict[str, Any] = {"failure_rate": sum(m["failed"] for m in ms) / len(ms)}
        for k in METRICS:
            if k == "failed":
                continue
            xs = np.array([m[k] for m in ms if m[k] is not None], float)
            stats[k] = (
                {f"p{p}": float(np.percentile(xs, p)) for p in (5, 50, 95)} | {"n": len(xs)}
                if len(xs)
                else None
            )
        followers[vid] = stats
    failed_runs = sum(any(m[v]["failed"] for v in m) for _, _, m in done)
    # which engine ran each run (its followers' metrics all say the same)
    engines = Counter(next(iter(m.values())).get("engine", "scalar") for _, _, m in done if m)
    return {
        **meta,
        "runs_done": len(done),
        "runs_by_engine": dict(sorted(engines.items())),
        "failure_rate": failed_runs / len(done) if done else None,
        "followers": followers,
    }


def plot_campaign(
    out: Path, done: Sequence[tuple[int, dict[str, Any], dict[str, Any]]], varies: Sequence[Vary]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vids = sorted({vid for _, _, m in done for vid in m})
    # error envelopes: percentile bands of |range error| over time
    fig, ax = plt.subplots(figsize=(8, 4))
    for vid in vids:
        series = [m[vid] for _, _, m in done if vid in m]
        n = min(len(s["series_t_s"]) for s in series)
        t = np.array(series[0]["series_t_s"][:n])
        e = np.array([s["series_abs_range_error_m"][:n] for s in series])
        p5, p50, p95 = np.percentile(e, [5, 50, 95], axis=0)
        ax.fill_between(t, p5, p95, alpha=0.3, label=f"{vid} p5-p95")
        ax.plot(t, p50, label=f"{vid} median")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|range error| [m]")
    ax.legend()
    ax.set_title(f"error envelopes over {len(done)} runs")
    fig.tight_layout()
    fig.savefig(out / "envelopes.png", dpi=90)
    plt.close(fig)
    # histograms
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.5))
    for ax, k in zip(axs, ("rms_range_error_m", "max_abs_range_error_m", "settle_time_s"),
                     strict=True):  # fmt: skip
        for vid in vids:
            xs = [m[vid][k] for _, _, m in done if vid in m and m[vid][k] is not None]
            if xs:
                ax.hist(xs, bins=20, alpha=0.6, label=vid)
        ax.set_xlabel(k)
    axs[0].legend()
    fig.tight_layout()
    fig.savefig(out / "histograms.png", dpi=90)
    plt.close(fig)
    # failure map over the two parameters most correlated with the RMS range error
    numeric = [v.path for v in varies if v.kind != "choice"]
    if len(numeric) >= 1:
        rms = np.array([max(m[v]["rms_range_error_m"] for v in m) for _, _, m in done])
        failed = np.array([any(m[v]["failed"] for v in m) for _, _, m in done])

        def corr(path: str) -> float:
            x = np.array([vals[path] for _, vals, _ in done], float)
            if np.std(x) == 0.0 or np.std(rms) == 0.0:
                return 0.0
            return abs(float(np.corrcoef(x, rms)[0, 1]))

        top = sorted(numeric, key=corr, reverse=True)[:2]
        x = np.array([vals[top[0]] for _, vals, _ in done], float)
        y = np.array([vals[top[1]] for _, vals, _ in done], float) if len(top) > 1 else rms
        fig, ax = plt.subplots(figsize=(6, 5))
        ax.scatter(x[~failed], y[~failed], c="tab:green", s=14, label="settled")
        ax.scatter(x[failed], y[failed], c="tab:red", marker="x", s=20, label="failed")
        ax.set_xlabel(top[0])
        ax.set_ylabel(top[1] if len(top) > 1 else "max RMS range error [m]")
        ax.legend()
        ax.set_title("failure map")
        fig.tight_layout()
        fig.savefig(out / "failure_map.png", dpi=90)
        plt.close(fig)


__all__ = [
    "DISTRIBUTIONS",
    "Vary",
    "check_campaign",
    "draw_runs",
    "parse_vary",
    "run_campaign",
    "run_chunk",
    "run_metrics",
    "summarize",
    "write_outputs",
    "write_parquet",
]
