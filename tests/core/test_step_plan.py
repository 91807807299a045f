"""The sine-dwell plan of :mod:`uavform.step_plan` (``uavform identify --sine-dwells``):
inside the speed limits by construction, the sine's value at any sample time, whole
measured periods after the settle, back at trim at the end; bad amplitudes and
frequencies refused naming the field; the response of each window."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavform.errors import InvalidValueError
from uavform.identification import Channel
from uavform.step_plan import (
    DEFAULT_DWELL_FREQS_HZ,
    SineDwellPlan,
    dwell_responses,
    dwell_windows,
)
from uavform.types import HoldCommand, VehicleLimits

LIMITS = VehicleLimits(12.0, 35.0, 0.5, 5.0, 5.0)
TRIM = HoldCommand(20.0, 0.0, 900.0)
DT = 0.1


def test_dwells_stay_inside_the_limits_and_end_at_trim():
    """The default frequencies, increasing: each a dwell then a gap at trim; every command
    within trim ± A (inside the limits); the plan's last segment and anything after it is
    the trim command; the sine ends on a zero (no jump back to trim)."""
    plan = SineDwellPlan(TRIM, LIMITS, DT, 0.5)
    dwells = [s for s in plan.segments if s.dwell is not None]
    assert [s.dwell.freq_hz for s in dwells] == sorted(DEFAULT_DWELL_FREQS_HZ)
    assert all(s.channel is Channel.SPEED for s in dwells)
    assert [s.label for s in plan.segments[1::2]] == ["trim"] * len(dwells)
    assert plan.segments[-1].command == TRIM and plan.segments[-1].dwell is None
    t = np.arange(-1.0, plan.duration_s + 5.0, 0.01)
    cmds = [plan.command_at(x) for x in t]
    v = np.array([c.speed_mps for c in cmds])
    assert np.all(np.abs(v - 20.0) <= 0.5 + 1e-12) and np.max(v) > 20.49
    assert LIMITS.min_speed_mps < v.min() and v.max() < LIMITS.max_speed_mps
    assert all(c.turn_rate_rad_s == 0.0 and c.alt_m == 900.0 for c in cmds)
    assert plan.command_at(plan.duration_s) == TRIM and plan.command_at(-1.0) == TRIM
    for s in dwells:  # continuous at both ends of each dwell
        end = s.t_start_s + s.duration_s
        assert s.command_at(end).speed_mps == pytest.approx(20.0, abs=1e-9)
        assert s.command_at(s.t_start_s) == TRIM
    # segments abut
    for a, b in zip(plan.segments, plan.segments[1:], strict=False):
        assert b.t_start_s == pytest.approx(a.t_start_s + a.duration_s)


@pytest.mark.parametrize("t_rel", [0.0, 0.1, 0.37, 1.234, 7.77, 20.05])
def test_the_sine_at_the_sample_times(t_rel):
    plan = SineDwellPlan(TRIM, LIMITS, DT, 0.3, (0.45, 0.2))
    for s in (seg for seg in plan.segments if seg.dwell is not None):
        t = s.t_start_s + min(t_rel, s.duration_s - 1e-6)
        want = 20.0 + 0.3 * math.sin(2.0 * math.pi * s.dwell.freq_hz * (t - s.t_start_s))
        assert plan.command_at(t).speed_mps == pytest.approx(want, abs=1e-12)


def test_windows_settle_then_whole_periods():
    """Settle min(1/f, 5 s), then max(4, ⌈12 f⌉) whole periods; the dwell runs to the next
    zero of the sine after the window (half periods), then 4 s at trim."""
    plan = SineDwellPlan(TRIM, LIMITS, DT, 0.2, (0.06, 0.1, 0.5, 1.0))
    w = {x.segment.dwell.freq_hz: x for x in plan.windows()}
    for f, settle, cycles in ((0.06, 5.0, 4), (0.1, 5.0, 4), (0.5, 2.0, 6), (1.0, 1.0, 12)):
        x = w[f]
        assert x.t_from_s - x.segment.t_start_s == pytest.approx(settle)
        assert (x.t_to_s - x.t_from_s) * f == pytest.approx(cycles)
        end = x.segment.t_start_s + x.segment.duration_s
        assert x.t_to_s <= end + 1e-9 and (end - x.t_to_s) * f < 0.5
        assert (end - x.segment.t_start_s) * 2.0 * f == pytest.approx(
            round((end - x.segment.t_start_s) * 2.0 * f)
        )
    assert w[0.06].segment.duration_s == pytest.approx(75.0)  # 5 s + 4/0.06 → 9 half periods
    assert plan.duration_s == pytest.approx(75.0 + 45.0 + 14.0 + 13.0 + 4 * 4.0)
    assert dwell_windows(plan.segments) == plan.windows()


@pytest.mark.parametrize(
    ("kw", "field", "allowed"),
    [
        ({"amplitude_mps": 3.21}, "amplitude_mps", "within (0, 3.2] m/s (trim 20 m/s ± A within"),
        ({"amplitude_mps": 0.0}, "amplitude_mps", "within (0, 3.2] m/s"),
        ({"amplitude_mps": -0.2}, "amplitude_mps", "within (0, 3.2] m/s"),
        ({"amplitude_mps": math.nan}, "amplitude_mps", "a finite number"),
        ({"freqs_hz": (0.1, 1.25)}, "freqs_hz", "distinct frequencies within (0, 1.25) Hz"),
        ({"freqs_hz": (0.0, 0.3)}, "freqs_hz", "within (0, 1.25) Hz"),
        ({"freqs_hz": (-0.1,)}, "freqs_hz", "within (0, 1.25) Hz"),
        ({"freqs_hz": (0.3, 0.3)}, "freqs_hz", "distinct"),
        ({"freqs_hz": ()}, "freqs_hz", "distinct"),
        ({"freqs_hz": (math.inf,)}, "freqs_hz", "distinct"),
        ({"dt_s": 0.2, "freqs_hz": (0.7,)}, "freqs_hz", "within (0, 0.625) Hz"),
    ],
)
def test_bad_amplitude_and_frequencies_are_refused(kw, field, allowed):
    """Trim 20 m/s in 12-35 m/s, margin 0.4: A ≤ 0.4·8 = 3.2 m/s; f < 1/(8·dt)."""
    kw = {"dt_s": DT, **kw}
    with pytest.raises(InvalidValueError) as e:
        SineDwellPlan(TRIM, LIMITS, **kw)
    assert e.value.field == field and allowed in e.value.allowed


def test_responses_of_a_known_linear_system():
    """A first-order lag with a delay sampled as flown: gain and phase at each window as
    1/(τ jω + 1)·e^{−jωd}, in increasing frequency."""
    plan = SineDwellPlan(TRIM, LIMITS, 0.01, 0.2, (0.5, 0.1, 0.3))
    tau, d = 1.0, 0.2
    t = np.arange(0.0, plan.duration_s, 0.01)
    u = np.array([plan.command_at(x).speed_mps for x in t]) - 20.0
    y = np.zeros_like(u)  # exact discretisation of the lag on the held, delayed command
    n, q = round(d / 0.01), math.exp(-0.01 / tau)
    for k in range(1, t.size):
        y[k] = q * y[k - 1] + (1 - q) * (u[k - 1 - n] if k - 1 - n >= 0 else 0.0)
    pts = dwell_responses(plan.windows(), t, u + 20.0, y + 20.0)
    assert [p.freq_hz for p in pts] == [0.1, 0.3, 0.5]
    for p in pts:
        s = 2j * math.pi * p.freq_hz
        g = 1.0 / (tau * s + 1.0) * np.exp(-s * (d + 0.005))  # the hold: half a step
        assert p.gain == pytest.approx(abs(g), rel=0.01)
        assert p.phase_rad == pytest.approx(np.angle(g), abs=math.radians(1.0))
        assert p.coherence > 0.999 and p.input_amplitude == pytest.approx(0.2, rel=1e-3)
