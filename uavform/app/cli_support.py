"""What the ``uavform`` commands share: the progress line, exit codes, writing what a run
logged when it is cut short, and option parsers."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any

from uavform.app.outputs import OutputDir, write_all
from uavform.app.signals import Terminated
from uavform.errors import InvalidValueError, UavformError

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2


class Progress:
    """A progress line on a terminal (``\\r``-updated); sparse lines when not a tty."""

    def __init__(self, label: str, stream=None, enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self.last_quarter = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        if self.tty:
            n = int(fraction * 30)
            self.stream.write(
                f"\r{self.label} [{'#' * n}{'.' * (30 - n)}] {fraction * 100:5.1f}% "
                f"{time.perf_counter() - self.t0:6.2f} s"
            )
            if fraction >= 1.0:
                self.stream.write("\n")
            self.stream.flush()
        elif int(fraction * 4) > self.last_quarter:
            self.last_quarter = int(fraction * 4)
            self.stream.write(f"{self.label}: {fraction * 100:.0f}%\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        if self.enabled:
            self.stream.write(f"{self.label}: {text}\n")
            self.stream.flush()


def run_keeping_log(
    scenario: Any,
    out: OutputDir,
    args: argparse.Namespace,
    progress: Progress,
    go: Callable[[list, Any], Any],
    rows: list | None = None,
) -> Any:
    """``go(rows, record)``; if the run is cut short (a fault, Ctrl-C, SIGTERM), what it
    logged up to then is written to ``out`` with the reason as the summary's ``status``
    before the error goes on (exit 1, 130 or 143).  ``rows``: where the rows go (a list, or
    a :class:`~uavform.app.outputs.LogStream` writing log.csv as they come)."""
    from uavform.app.fleet import FleetRun
    from uavform.app.runner import RunResult

    rows = [] if rows is None else rows
    record = FleetRun()
    try:
        return go(rows, record)
    except (KeyboardInterrupt, UavformError) as e:
        if isinstance(e, InvalidValueError) or not record.ticks_done:
            out.discard()
            raise
        status = (
            "terminated"
            if isinstance(e, Terminated)
            else "interrupted"
            if isinstance(e, KeyboardInterrupt)
            else f"failed: {e}"
        )
        partial = RunResult.from_fleet(scenario, rows, record, status)
        write_all(partial, out, plots=not args.no_plots)
        progress.note(
            f"{status}: the {record.ticks_done} of {record.ticks} ticks logged are in {out.path}"
        )
        raise
    except BaseException:
        out.discard()
        raise


def parse_workers(text: str | None) -> int | str:
    """``--workers``: a count >= 1 or ``auto`` (the default)."""
    if text is None or text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise InvalidValueError("--workers", text, "an integer >= 1 or auto")
    return n


def parse_speedup(text: str | None) -> float:
    try:
        return 1.0 if text is None else float(text)
    except ValueError:
        raise InvalidValueError("--speedup", text, "a number in (0, 100]") from None


__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_OK",
    "EXIT_RUNTIME",
    "Progress",
    "parse_speedup",
    "parse_workers",
    "run_keeping_log",
]
