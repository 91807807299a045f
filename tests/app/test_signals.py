"""SIGTERM and SIGINT within ``sigterm_as_interrupt`` (uavform/app/signals.py): raised at
once, or kept while the fleet loop holds them and raised when it lets go."""

from __future__ import annotations

import os
import signal

import pytest

from uavform.app.signals import (
    Terminated,
    hold_interrupts,
    release_interrupts,
    sigterm_as_interrupt,
)


def _deliver(sig: signal.Signals) -> None:
    """Send ``sig`` to this process: the main thread runs its Python handler at the next
    bytecode, before this function returns."""
    os.kill(os.getpid(), sig)


@pytest.mark.parametrize(
    ("sig", "exc"), [(signal.SIGTERM, Terminated), (signal.SIGINT, KeyboardInterrupt)]
)
def test_an_interrupt_is_raised_at_once(sig, exc):
    with sigterm_as_interrupt(), pytest.raises(exc):
        _deliver(sig)
        pytest.fail("not raised")


@pytest.mark.parametrize(
    ("sig", "exc"), [(signal.SIGTERM, Terminated), (signal.SIGINT, KeyboardInterrupt)]
)
def test_a_held_interrupt_comes_at_release(sig, exc):
    reached = []
    with sigterm_as_interrupt():
        hold_interrupts()
        _deliver(sig)
        _deliver(signal.SIGTERM)  # a second one while held: the first is raised
        reached.append("after the signals")
        with pytest.raises(exc):
            release_interrupts()
        release_interrupts()  # nothing pending any more
    assert reached == ["after the signals"]


def test_handlers_are_restored_and_nothing_stays_held():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with sigterm_as_interrupt():
        hold_interrupts()
        _deliver(signal.SIGTERM)
    # left without a release: the next block starts clean
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    with sigterm_as_interrupt():
        release_interrupts()  # nothing kept from the block before


def test_an_ignored_sigint_stays_ignored():
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with sigterm_as_interrupt():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            _deliver(signal.SIGINT)  # ignored: nothing raised
    finally:
        signal.signal(signal.SIGINT, old)
