"""Run outputs: ``log.csv``, ``summary.json`` and PNG plots (thesis Figs. 4.4-4.13 style)."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavform.app.runner import AIRFRAME_COLUMNS, LOG_COLUMNS, RunResult
from uavform.errors import InvalidValueError

#: written into every run's output directory: only a directory holding it (or an empty one)
#: is ever replaced by a new run's output
RUN_MARKER = ".uavform-run"


class OutputDir:
    """A run's output directory, checked and staged *before* the run: ``out`` must be new, an
    empty directory or a previous uavform run's output (it holds :data:`RUN_MARKER`); the
    new output is written into a temporary directory beside it, which :meth:`commit` puts in
    its place (the previous output is kept until the new one is complete) and
    :meth:`discard` removes — no partial or hidden directory is left behind, and no user
    file is ever deleted.  Bad paths raise :class:`InvalidValueError` naming ``option``."""

    def __init__(self, out: str | os.PathLike[str], option: str = "--out") -> None:
        if str(out).strip() == "":
            raise InvalidValueError(option, str(out), "a directory path")
        path = Path(os.path.abspath(out))
        self.option = option
        self.path = path
        if path.exists() or path.is_symlink():
            if not path.is_dir():
                raise InvalidValueError(
                    option, str(path), "a directory path (this is an existing file)"
                )
            if not (path / RUN_MARKER).is_file() and any(path.iterdir()):
                raise InvalidValueError(
                    option,
                    str(path),
                    "a new or empty directory, or a previous uavform run's output (one that "
                    f"holds {RUN_MARKER}); this one holds other files",
                )
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        except OSError as e:
            raise InvalidValueError(
                option, str(path), f"a path in a writable directory ({e.strerror or e})"
            ) from None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary dir
        self.tmp: Path | None = tmp

    def commit(self) -> Path:
        """Put the staged output in place of ``path`` (a previous run's output is replaced)."""
        tmp = self.tmp
        if tmp is None:
            raise RuntimeError("OutputDir already committed or discarded")
        (tmp / RUN_MARKER).write_text("uavform run output; replaced by the next run\n")
        old = None
        if self.path.exists():
            old = self.path.parent / f"{tmp.name}.old"
            self.path.rename(old)
        tmp.rename(self.path)
        self.tmp = None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.path

    def discard(self) -> None:
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def __enter__(self) -> OutputDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.discard()


#: a run with more log rows than this streams them to log.csv as they are produced (memory
#: bounded whatever the duration), keeping a thinned copy for the plots
IN_MEMORY_ROWS = 200_000
#: the plots of a streamed run show at most this many ticks per vehicle
PLOT_TICKS = 20_000


class LogStream(list):  # type: ignore[type-arg]
    """``log.csv`` written row by row as the run goes; the list itself keeps the rows of
    every ``keep_every``-th tick (what the plots draw).  Used as the fleet loop's sink."""

    def __init__(self, path: Path, dt_s: float, keep_every: int) -> None:
        super().__init__()
        self.path = path
        self._fh = open(path, "w", newline="", encoding="utf-8", buffering=1 << 20)  # noqa: SIM115
        self._w = csv.writer(self._fh)
        self._w.writerow(LOG_COLUMNS)
        self.dt_s = dt_s
        self.keep_every = keep_every
        self.written = 0

    def append(self, row: tuple[Any, ...]) -> None:  # type: ignore[override]
        self._w.writerow(row)
        self.written += 1
        if round(row[0] / self.dt_s) % self.keep_every == 0:
            super().append(row)

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def log_rows(ticks: int, vehicles: int, dt_s: float, out: OutputDir) -> list[Any]:
    """Where a run's rows go: a list, or — beyond :data:`IN_MEMORY_ROWS` — a
    :class:`LogStream` into ``out``'s staged ``log.csv``."""
    if ticks * vehicles <= IN_MEMORY_ROWS or out.tmp is None:
        return []
    return LogStream(out.tmp / "log.csv", dt_s, max(1, math.ceil(ticks / PLOT_TICKS)))


def write_log(result: RunResult, path: Path) -> None:
    """One row per vehicle per control step (floats as Python's shortest round-trip repr;
    every logged value is finite — states and commands are validated on construction)."""
    with open(path, "w", newline="", encoding="utf-8", buffering=1 << 20) as fh:
        w = csv.writer(fh)
        w.writerow(LOG_COLUMNS)
        w.writerows(result.rows)


def write_airframe(result: RunResult, path: Path) -> None:
    """airframe.csv: the JSBSim vehicles' attitude, air data and surfaces, tick by tick."""
    with open(path, "w", newline="", encoding="utf-8", buffering=1 << 20) as fh:
        w = csv.writer(fh)
        w.writerow(AIRFRAME_COLUMNS)
        w.writerows(result.airframe)


def write_airframe_plot(result: RunResult, out: Path) -> Path:
    """airframe.png: per JSBSim vehicle, altitude, roll and pitch, airspeed and throttle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_vehicle: dict[str, list[tuple[Any, ...]]] = {}
    for r in result.airframe:
        by_vehicle.setdefault(r[1], []).append(r)
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for vid, rows in by_vehicle.items():
        t = [r[0] for r in rows]
        ax[0].plot(t, [r[2] for r in rows], label=vid)
        ax[1].plot(t, [math.degrees(r[3]) for r in rows], label=f"{vid} roll")
        ax[1].plot(t, [math.degrees(r[4]) for r in rows], "--", label=f"{vid} pitch")
        ax[2].plot(t, [r[5] for r in rows], label=f"{vid} airspeed")
    ax2 = ax[2].twinx()
    for vid, rows in by_vehicle.items():
        ax2.plot([r[0] for r in rows], [r[6] for r in rows], ":", label=f"{vid} throttle")
    ax[0].set_ylabel("altitude above home [m]")
    ax[1].set_ylabel("attitude [deg]")
    ax[2].set_ylabel("airspeed [m/s]")
    ax2.set_ylabel("throttle")
    ax[2].set_xlabel("t [s]")
    for a in (*ax, ax2):
        a.legend(fontsize=7, loc="best")
    ax[0].set_title(f"{result.scenario.name}: JSBSim airframes")
    return _save(fig, out / "airframe.png", plt)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def write_summary(result: RunResult, path: Path) -> dict[str, Any]:
    summary = _json_safe(result.summary())
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def write_plots(result: RunResult, out: Path) -> list[Path]:
    """trajectories.png, commands.png, errors.png, relative.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_vehicle: dict[str, list[tuple[Any, ...]]] = {}
    for r in result.rows:
        by_vehicle.setdefault(r[1], []).append(r)
    followers = result.followers
    paths = []
    title = result.scenario.name

    def col(rows: list[tuple[Any, ...]], i: int) -> list[float]:
        return [r[i] for r in rows]

    fig, ax = plt.subplots(figsize=(7, 6))
    for vid, rows in by_vehicle.items():
        style = "-" if vid in followers else "--"
        ax.plot(col(rows, 3), col(rows, 2), style, label=vid)
        ax.plot(rows[0][3], rows[0][2], "o", color=ax.lines[-1].get_color())
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True)
    ax.legend()
    ax.set_title(f"{title}: trajectories (o = start)")
    paths.append(_save(fig, out / "trajectories.png", plt))

    fig, axs = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for vid, rows in by_vehicle.items():
        t = col(rows, 0)
        axs[0].plot(t, col(rows, 8), label=f"{vid} cmd")
        axs[0].plot(t, col(rows, 6), ":", label=f"{vid} actual")
        axs[1].plot(t, col(rows, 9), label=f"{vid} cmd")
        axs[1].plot(t, col(rows, 7), ":", label=f"{vid} actual")
        axs[2].plot(t, col(rows, 10), label=f"{vid} cmd")
        axs[2].plot(t, col(rows, 4), ":", label=f"{vid} actual")
    axs[0].set_ylabel("speed [m/s]")
    axs[1].set_ylabel("turn rate [rad/s]")
    axs[2].set_ylabel("altitude [m]")
    axs[2].set_xlabel("t [s]")
    for a in axs:
        a.grid(True)
        a.legend(fontsize="small", ncol=2)
    axs[0].set_title(f"{title}: hold commands and responses")
    paths.append(_save(fig, out / "commands.png", plt))

    if followers:
        fig, axs = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        for vid in followers:
            rows = by_vehicle[vid]
            t = col(rows, 0)
            axs[0].plot(t, col(rows, 14), label=vid)
            axs[1].plot(t, col(rows, 15), label=vid)
            axs[2].plot(t, col(rows, 16), label=f"{vid} u1")
            axs[2].plot(t, col(rows, 17), label=f"{vid} u2")
        axs[0].set_ylabel("range error [m]")
        axs[1].set_ylabel("bearing error [rad]")
        axs[2].set_ylabel("controller output u")
        axs[2].set_yscale("symlog", linthresh=1.0)
        axs[2].set_xlabel("t [s]")
        for a in axs:
            a.grid(True)
            a.legend(fontsize="small")
        axs[0].set_title(f"{title}: formation errors e = F^d - F and raw controller output")
        paths.append(_save(fig, out / "errors.png", plt))

        fig, ax = plt.subplots(figsize=(7, 6))
        for vid in followers:
            rows = by_vehicle[vid]
            rel_f = [r[12] * math.cos(r[13]) for r in rows]
            rel_r = [r[12] * math.sin(r[13]) for r in rows]
            ax.plot(rel_r, rel_f, label=vid)
            ax.plot(rel_r[0], rel_f[0], "o", color=ax.lines[-1].get_color())
        ax.plot(0, 0, "k^", label="leader")
        ax.set_xlabel("right of leader [m]")
        ax.set_ylabel("ahead of leader [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True)
        ax.legend()
        ax.set_title(f"{title}: position relative to the leader")
        paths.append(_save(fig, out / "relative.png", plt))
    return paths


def _save(fig: Any, path: Path, plt: Any) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_all(
    result: RunResult,
    out: Path | OutputDir,
    plots: bool = True,
    note: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Write every output into ``out`` (a path, or a directory staged before the run)
    atomically; returns the summary."""
    staged = out if isinstance(out, OutputDir) else OutputDir(out)
    with staged:
        tmp = staged.tmp
        if tmp is None:
            raise RuntimeError("OutputDir already committed or discarded")
        if isinstance(result.rows, LogStream):
            result.rows.close()  # log.csv is written already
        else:
            write_log(result, tmp / "log.csv")
        summary = write_summary(result, tmp / "summary.json")
        if result.airframe:
            write_airframe(result, tmp / "airframe.csv")
        if plots and result.rows:
            if note:
                note("plotting")
            write_plots(result, tmp)
            if result.airframe:
                write_airframe_plot(result, tmp)
        staged.commit()
    return summary
