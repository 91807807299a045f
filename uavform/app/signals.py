"""SIGTERM ends a run like Ctrl-C: the same clean shutdown (children stopped, what was
logged written), told apart by the exit code (143 instead of 130)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM (a KeyboardInterrupt, so every clean-up path
    for Ctrl-C runs)."""


class _Held:
    """The interrupt kept while :func:`hold_interrupts` is in force (module state: one
    main thread)."""

    held = False
    pending: KeyboardInterrupt | None = None


_HELD = _Held()


def hold_interrupts() -> None:
    """Until :func:`release_interrupts`, SIGINT and SIGTERM (within
    :func:`sigterm_as_interrupt`) are kept instead of raised: the fleet loop holds them
    while it logs a tick, so a run cut short has logged whole ticks and counted them."""
    _HELD.held = True


def release_interrupts() -> None:
    """End :func:`hold_interrupts`; raise the interrupt that came meanwhile (the first)."""
    _HELD.held = False
    exc, _HELD.pending = _HELD.pending, None
    if exc is not None:
        raise exc


def _interrupt(exc: KeyboardInterrupt) -> None:
    if not _HELD.held:
        raise exc
    if _HELD.pending is None:
        _HELD.pending = exc


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` and SIGINT KeyboardInterrupt
    in the main thread — at once, or at :func:`release_interrupts` while they are held
    (elsewhere a no-op: signals reach only the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: Any) -> None:
        _interrupt(Terminated())

    def on_int(signum: int, frame: Any) -> None:
        _interrupt(KeyboardInterrupt())

    old_term = signal.signal(signal.SIGTERM, on_term)
    old_int = signal.getsignal(signal.SIGINT)
    if old_int is signal.default_int_handler:  # (an ignored SIGINT stays ignored)
        signal.signal(signal.SIGINT, on_int)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old_term)
        if old_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, old_int)
        _HELD.held, _HELD.pending = False, None


__all__ = ["Terminated", "hold_interrupts", "release_interrupts", "sigterm_as_interrupt"]
