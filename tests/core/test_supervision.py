"""uavform.supervision: the C2 ↔ C3 ↔ failsafe decision on link quality, with hysteresis."""

from __future__ import annotations

import math

import pytest

from uavform.errors import InvalidValueError
from uavform.supervision import (
    LinkMode,
    LinkSample,
    SupervisorMemory,
    SupervisorSettings,
    supervise,
)

DT = 0.05
S = SupervisorSettings()
GOOD = LinkSample(age_s=0.05, fresh=True)


def run(samples, settings=S, memory=None):
    """Modes and switch reasons over ``samples`` (one per tick from t = 0)."""
    mem = memory or SupervisorMemory()
    out = []
    for k, smp in enumerate(samples):
        mode, mem, why = supervise(k * DT, DT, smp, mem, settings)
        out.append((k * DT, mode, why))
    return out, mem


def test_good_link_stays_primary_and_loss_is_an_ewma():
    out, mem = run([GOOD] * 100)
    assert all(m is LinkMode.PRIMARY and w is None for _, m, w in out)
    assert mem.loss == 0.0
    # every other state missing: the EWMA of the miss indicator, computed independently
    a = 1.0 - math.exp(-DT / S.loss_window_s)
    expect = 0.0
    samples = [LinkSample(0.05, fresh=(k % 2 == 0)) for k in range(7)]
    for smp in samples:
        expect += a * ((0.0 if smp.fresh else 1.0) - expect)
    _, mem = run(samples, SupervisorSettings(degrade_loss=1.0, recover_loss=0.5))
    assert mem.loss == pytest.approx(expect, rel=1e-12)


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        (LinkSample(0.35, fresh=True), "old"),
        (LinkSample(0.05, fresh=True, has_rates=False), "unknown"),
    ],
)
def test_degrades_on_age_or_missing_rates(bad, reason):
    out, _ = run([GOOD] * 5 + [bad])
    assert out[-1][1] is LinkMode.DEGRADED and reason in out[-1][2]


def test_degrades_on_loss_rate():
    # half the ticks without a new state: the EWMA crosses 30 % after a few seconds
    out, _ = run([LinkSample(0.05, fresh=k % 2 == 0) for k in range(400)])
    switched = [(t, w) for t, m, w in out if w]
    assert switched and "loss" in switched[0][1]
    a = 1.0 - math.exp(-DT / S.loss_window_s)
    # first tick at which the EWMA of the alternating sequence exceeds 0.3
    e, k_cross = 0.0, None
    for k in range(400):
        e += a * ((0.0 if k % 2 == 0 else 1.0) - e)
        if e > S.degrade_loss:
            k_cross = k
            break
    assert switched[0][0] == pytest.approx(k_cross * DT)


def test_recovery_needs_the_good_link_for_recover_hold_s():
    bad = LinkSample(0.5, fresh=True)
    samples = [GOOD] * 10 + [bad] * 10 + [GOOD] * 100
    out, _ = run(samples)
    modes = [m for _, m, _ in out]
    assert modes[10] is LinkMode.DEGRADED
    back = next(i for i in range(20, len(out)) if modes[i] is LinkMode.PRIMARY)
    # good again from tick 20 on; PRIMARY once recover_hold_s has elapsed since
    assert back * DT - 20 * DT == pytest.approx(S.recover_hold_s)
    # a glitch within the hold restarts it
    samples = [GOOD] * 10 + [bad] * 10 + [GOOD] * 20 + [LinkSample(0.2, True)] + [GOOD] * 100
    out, _ = run(samples)
    back2 = next(i for i in range(20, len(out)) if out[i][1] is LinkMode.PRIMARY)
    assert back2 == 41 + round(S.recover_hold_s / DT)


def test_hysteresis_between_the_thresholds():
    """An age between recover_age_s and degrade_age_s changes nothing either way."""
    mid = LinkSample(0.2, fresh=True)
    out, _ = run([GOOD] * 5 + [mid] * 50)
    assert all(m is LinkMode.PRIMARY for _, m, _ in out)
    out, _ = run([LinkSample(0.5, True)] + [mid] * 200)
    assert all(m is LinkMode.DEGRADED for _, m, _ in out)


def test_lost_on_timeout_or_liveliness_and_rejoin_through_degraded():
    stale = [LinkSample(0.05 + DT * i, fresh=False) for i in range(60)]
    out, _ = run([GOOD] * 5 + stale + [GOOD] * 300)
    modes = [m for _, m, _ in out]
    lost = modes.index(LinkMode.LOST)
    assert stale[lost - 5].age_s > S.lost_timeout_s >= stale[lost - 6].age_s
    rejoin = 5 + len(stale)
    assert modes[rejoin] is LinkMode.DEGRADED and "again" in out[rejoin][2]
    # back to PRIMARY once the loss EWMA (≈ 1 − e^(−3) after 3 s without states) has decayed
    # below recover_loss and stayed there for recover_hold_s
    back = modes.index(LinkMode.PRIMARY, rejoin)
    a = 1.0 - math.exp(-DT / S.loss_window_s)
    e = 0.0
    for k in range(len(out)):
        fresh = not (5 <= k < rejoin)
        e += a * ((0.0 if fresh else 1.0) - e)
        if k > rejoin and e < S.recover_loss:
            break
    assert back == k + round(S.recover_hold_s / DT)
    out, _ = run([GOOD, LinkSample(0.05, True, present=False)])
    assert out[1][1] is LinkMode.LOST and "liveliness" in out[1][2]


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"degrade_age_s": 0.0}, "degrade_age_s"),
        ({"recover_age_s": 0.5}, "recover_age_s"),
        ({"degrade_loss": 1.5}, "degrade_loss"),
        ({"recover_loss": 0.5}, "recover_loss"),
        ({"lost_timeout_s": 0.2}, "lost_timeout_s"),
        ({"loss_window_s": math.inf}, "loss_window_s"),
        ({"failsafe": "loiter"}, "failsafe"),
    ],
)
def test_settings_validated(kw, field):
    with pytest.raises(InvalidValueError, match=field):
        SupervisorSettings(**kw)
