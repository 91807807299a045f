"""The loop with its dead-time predictor in discrete time (uavform/tuning_predictor.py):
the delayed zero-order hold against an integration of the delayed system, and the loop's
verdicts against lockstep runs of the code that flies."""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from uavform import tuning_predictor as tp
from uavform.app import cli_tune, config
from uavform.app.runner import run
from uavform.errors import InvalidValueError

DT = 0.1
A = np.array([[0.0, 1.0], [-4.0, -0.6]])
B = np.array([0.0, 4.0])

#: the first-order plant of the acceptance configs' vehicle tables (4.3), as a profile
FIRST_ORDER = """format_version = 1
vehicle = "first-order model"
source = "config"
created_utc = "2026-12-18T00:00:00Z"
min_speed_mps = 10.0
max_speed_mps = 30.0

[speed]
tau_s = 0.47
dead_time_s = 0.4
gain = 1.0
rms_error_mps = 0.0

[turn_rate]
tau_s = 0.1
dead_time_s = 0.4
gain = 1.0
rms_error_rad_s = 0.0
"""


@pytest.mark.parametrize("delay_s", [0.0, 0.1, 0.23, 0.37, 0.5])
def test_the_delayed_hold_against_an_integration(delay_s: float) -> None:
    """x[k+1] = Φx + Γ₀u[k−n] + Γ₁u[k−n−1] against ẋ = Ax + b·u(t − D) integrated with the
    held inputs switching at their delayed instants (solve_ivp, tight tolerances)."""
    rng = np.random.default_rng(3)
    u = rng.normal(size=40)
    phi, g0, g1, n = tp.zoh_delay(A, B, DT, delay_s)

    def held(t: float) -> float:
        k = math.floor((t - delay_s) / DT + 1e-12)
        return float(u[k]) if 0 <= k < len(u) else 0.0

    x = np.zeros(2)
    xs = [x]
    for k in range(30):
        x = phi @ x + g0 * (u[k - n] if k - n >= 0 else 0.0)
        x = x + g1 * (u[k - n - 1] if k - n - 1 >= 0 else 0.0)
        xs.append(x)
    x_ref = np.zeros(2)
    for k in range(30):  # piecewise: integrate each period, split at the input's switch
        cuts = sorted({k * DT, (k + 1) * DT, *(j * DT + delay_s for j in range(-1, 41))})
        cuts = [c for c in cuts if k * DT <= c <= (k + 1) * DT]
        for t0, t1 in itertools.pairwise(cuts):
            uu = held(0.5 * (t0 + t1))
            sol = solve_ivp(lambda t, y, uu=uu: A @ y + B * uu, (t0, t1), x_ref,
                            rtol=1e-11, atol=1e-13)  # fmt: skip
            x_ref = sol.y[:, -1]
        np.testing.assert_allclose(xs[k + 1], x_ref, atol=1e-8)


def test_an_integer_delay_is_the_hold_shifted() -> None:
    """D = 3δT: Γ₁ = 0 and (Φ, Γ₀) are scipy's zero-order-hold discretisation."""
    phi, g0, g1, n = tp.zoh_delay(A, B, DT, 0.3)
    ad, bd, *_ = signal.cont2discrete((A, B[:, None], np.eye(2), np.zeros((2, 1))), DT, "zoh")
    assert n == 3
    np.testing.assert_allclose(phi, ad, atol=1e-12)
    np.testing.assert_allclose(g0, bd[:, 0], atol=1e-12)
    np.testing.assert_allclose(g1, 0.0, atol=1e-12)
    with pytest.raises(InvalidValueError) as err:
        tp.zoh_delay(A, B, DT, -0.1)
    assert err.value.field == "delay_s"


def _problem(tmp_path, controller: str, sets=()):
    prof = tmp_path / "first_order.toml"
    prof.write_text(FIRST_ORDER)
    ns = argparse.Namespace(
        config=f"flight/arduplane_{controller}_turns", follower=None, profile=str(prof),
        margin_factor="2", set=list(sets),
    )  # fmt: skip
    return cli_tune.build_problem(ns)[0]


def _lockstep(controller: str, dead_time_s: float) -> dict:
    sc = config.load(
        config.resolve(f"flight/arduplane_{controller}_turns"),
        [f"vehicles.wing.autopilot.dead_time_s={dead_time_s}"],
    )
    return run(sc).followers["wing"].as_dict()


def test_c1s_margin_is_where_its_lockstep_flight_breaks(tmp_path) -> None:
    """C1's acceptance config, its predictor compensating 0.4 s, on the first-order plant:
    the discrete loop is stable for a plant dead time of 0-0.95 s; lockstep holds the slot
    at 0.9 s (RMS e_l 0.24 m) and loses it at 1.0 s (3.2 m, the turn command 54 % at its
    limits), oscillating near the frequency the loop names (0.19 Hz)."""
    m = tp.predictor_margin(_problem(tmp_path, "c1"))
    assert m.predicted_s == pytest.approx(0.4) and m.low_s == 0.0
    assert 0.9 <= m.high_s < 1.0
    assert m.at_identified.stable and m.above is not None and not m.above.stable
    inside, outside = _lockstep("c1", 0.9), _lockstep("c1", 1.0)
    assert inside["rms_range_error_m"] < 0.5
    assert outside["rms_range_error_m"] > 2.0
    assert outside["turn_oscillation_hz"] == pytest.approx(m.above.freq_hz, abs=0.3)


def test_c3s_cycles_are_at_the_frequencies_the_loop_names(tmp_path) -> None:
    """C3's acceptance config on the first-order plant: the discrete loop is just unstable
    at the matched 0.4 s (|z| 1.003, 0.80 Hz) and more so at 0.1 s (1.97 Hz); the lockstep
    flights oscillate there — speed at 0.80 Hz, a turn chatter at 1.96 Hz — bounded by the
    clips, while their errors meet the targets."""
    prob = _problem(tmp_path, "c3")
    jac = tp.agent_jacobian(prob, tp.predicted_steps(prob))
    for d, which in ((0.4, "speed_oscillation_hz"), (0.1, "turn_oscillation_hz")):
        mode = tp.dominant_mode(tp.closed_loop_matrix(prob, (d, d), jac), DT)
        assert not mode.stable
        flown = _lockstep("c3", d)
        assert flown[which] == pytest.approx(mode.freq_hz, abs=0.05), (d, mode)
        assert flown["rms_range_error_m"] < 1.0
    assert tp.predictor_margin(prob).low_s is None  # unstable at the identified dead time


def test_no_predictor_per_channel(tmp_path) -> None:
    prob = _problem(tmp_path, "c1")
    per_channel = dataclasses.replace(
        prob, hold=dataclasses.replace(prob.hold, speed_dead_time_s=0.5)
    )
    with pytest.raises(InvalidValueError) as err:
        tp.predicted_steps(per_channel)
    assert err.value.field == "hold.speed_dead_time_s"


def test_stable_over_agrees_with_the_scan(tmp_path) -> None:
    """``stable_over`` (tune's ``--predictor-margin`` check) against the scan of
    ``predictor_margin``: C1 (stable 0-0.95 s about 0.4 s) keeps ± 0.4 s, not ± 0.6 s; C3
    (unstable at its identified dead time) keeps none."""
    c1 = _problem(tmp_path, "c1")
    assert tp.stable_over(c1, 0.4) and not tp.stable_over(c1, 0.6)
    assert not tp.stable_over(_problem(tmp_path, "c3"), 0.05)
