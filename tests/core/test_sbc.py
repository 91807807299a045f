"""SBC (5.9)-(5.10): closed loop = design error dynamics, failure with a reversing leader,
clipping, validation, l → 0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavform.controllers._dmpc_model import InputBox, unicycle_step
from uavform.controllers.base import Controller, OutputKind, VelocityInput
from uavform.controllers.sbc import (
    SBCController,
    SBCSettings,
    controlled_point,
    range_bearing,
    sbc_law,
)
from uavform.errors import InvalidValueError
from uavform.types import FormationSetpoint, LeaderFrameOffset, VehicleState, wrap_pi

WIDE = InputBox(-200.0, 200.0, 50.0)


def _state(t: float, p: tuple[float, float, float], v: float = 0.0, w: float = 0.0) -> VehicleState:
    return VehicleState(t, p[0], p[1], 0.0, p[2], v, w)


def _outputs(leader, follower, d):
    return range_bearing(leader[:2], leader[2], controlled_point(*follower, d))


def test_contract() -> None:
    c = SBCController()
    assert isinstance(c, Controller)
    assert c.leader_input is VehicleState
    assert c.output_kind is OutputKind.VELOCITY


@pytest.mark.parametrize("seed", range(20))
def test_instantaneous_rates_equal_design(seed: int) -> None:
    """At random states, l̇ and η̇ of the controlled point under the SBC command (exact
    kinematics, central differences over ±h) equal k1(l^d - l), k2(η^d - η)."""
    rng = np.random.default_rng(seed)
    k1, k2, d = rng.uniform(0.3, 3.0), rng.uniform(0.3, 3.0), rng.uniform(0.2, 5.0)
    leader = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-math.pi, math.pi))
    follower = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-math.pi, math.pi))
    vi, wi = rng.uniform(-20, 20), rng.uniform(-0.5, 0.5)
    sp = FormationSetpoint(rng.uniform(5, 40), rng.uniform(math.pi / 2, 1.5 * math.pi))
    terms = sbc_law(leader, vi, wi, follower, sp.range_m, sp.bearing_rad, k1, k2, d)
    h = 1e-5
    lp, ep = _outputs(
        unicycle_step(leader, vi, wi, h),
        unicycle_step(follower, terms.speed_mps, terms.turn_rate_rad_s, h),
        d,
    )
    lm, em = _outputs(
        unicycle_step(leader, vi, wi, -h),
        unicycle_step(follower, terms.speed_mps, terms.turn_rate_rad_s, -h),
        d,
    )
    l0, e0 = _outputs(leader, follower, d)
    ldot = (lp - lm) / (2 * h)
    etadot = wrap_pi(ep - em) / (2 * h)
    assert ldot == pytest.approx(k1 * (sp.range_m - l0), abs=1e-4 * (1 + abs(ldot)))
    assert etadot == pytest.approx(k2 * wrap_pi(sp.bearing_rad - e0), abs=1e-4 * (1 + abs(etadot)))


def test_closed_loop_run_follows_design_dynamics() -> None:
    """Along a closed-loop run (leader turning, 1 ms steps), finite differences of l, η
    match l̇ = k1(l^d - l), η̇ = k2(η^d - η), and the errors decay as exp(-k t)."""
    k1, k2, d = 0.8, 1.5, 2.0
    ctrl = SBCController(SBCSettings(k1, k2, d, WIDE))
    sp = LeaderFrameOffset(-20.0, 5.0).to_setpoint()
    lead, fol = (0.0, 0.0, 0.0), (-30.0, -10.0, 0.2)
    dt, n = 1e-3, 4000
    ls, es = [], []
    for i in range(n):
        t = i * dt
        res = ctrl.step(t, _state(t, fol), _state(t, lead, 20.0, 0.1), sp)
        assert res.info["clipped"] == 0.0
        rng_m, eta = _outputs(lead, fol, d)
        ls.append(rng_m)
        es.append(eta)
        v, w = res.output.as_tuple()
        lead = unicycle_step(lead, 20.0, 0.1, dt)
        fol = unicycle_step(fol, v, w, dt)
    la, ea = np.array(ls), np.unwrap(np.array(es))
    ldot = np.gradient(la, dt)[2:-2]
    edot = np.gradient(ea, dt)[2:-2]
    ld_design = k1 * (sp.range_m - la[2:-2])
    ed_design = k2 * (sp.bearing_rad - ea[2:-2])
    # ZOH over dt makes the sampled loop differ from the continuous design by O(dt·v/d)
    assert np.max(np.abs(ldot - ld_design)) < 0.02 * np.max(np.abs(ld_design))
    assert np.max(np.abs(edot - ed_design)) < 0.02 * np.max(np.abs(ed_design))
    t_end = (n - 1) * dt
    assert abs(sp.range_m - la[-1]) == pytest.approx(
        abs(sp.range_m - la[0]) * math.exp(-k1 * t_end), rel=0.02
    )


def _pair_run(leader_speed: float, follower_heading: float, steps: int = 2000):
    ctrl = SBCController(SBCSettings(1.0, 1.0, 5.0, InputBox(-50.0, 50.0, 1.0)))
    sp = FormationSetpoint(100.0, 5 * math.pi / 4)
    lead, fol = (0.0, 0.0, 0.0), (150.0, 200.0, follower_heading)
    dt = 0.05
    for i in range(steps):
        t = i * dt
        res = ctrl.step(t, _state(t, fol), _state(t, lead, leader_speed, 0.0), sp)
        v, w = res.output.as_tuple()
        lead = unicycle_step(lead, leader_speed, 0.0, dt)
        fol = unicycle_step(fol, v, w, dt)
    return lead, fol, v


def test_sbc_fails_when_leader_reverses() -> None:
    """Remark 5.1 / §5.5.2: with v_i > 0 the follower's heading converges to the leader's;
    with v_i = -17.5 (the leader moving backward) the internal heading dynamics (5.20) are
    unstable at θ_i - θ_j = 0: the follower turns around and drives forward (v > 0),
    although started aligned and moving backward — not the backward formation."""
    lead, fol, v = _pair_run(17.5, 0.0)
    assert abs(wrap_pi(lead[2] - fol[2])) < 1e-3 and v > 0
    lead, fol, v = _pair_run(-17.5, 0.05)
    assert abs(abs(wrap_pi(lead[2] - fol[2])) - math.pi) < 1e-3
    assert v == pytest.approx(17.5, abs=1e-3)  # forward, opposite to the leader


def test_output_clipped_to_bounds() -> None:
    box = InputBox(15.0, 50.0, 0.3)
    ctrl = SBCController(SBCSettings(2.0, 2.0, 1.0, box))
    res = ctrl.step(
        0.0,
        _state(0.0, (300.0, -200.0, 2.0)),
        _state(0.0, (0.0, 0.0, 0.0), 20.0, 0.0),
        FormationSetpoint(20.0, math.pi),
    )
    assert isinstance(res.output, VelocityInput)
    assert box.contains(*res.output.as_tuple())
    assert res.info["clipped"] == 1.0


def test_no_nan_at_zero_range() -> None:
    """Controlled point exactly on the leader (l = 0): finite output in U."""
    box = InputBox(-10.0, 10.0, 1.0)
    ctrl = SBCController(SBCSettings(1.0, 1.0, 2.0, box))
    fol = (-2.0, 0.0, 0.0)  # P = fol + 2·[1, 0] = leader
    res = ctrl.step(
        0.0, _state(0.0, fol), _state(0.0, (0.0, 0.0, 0.0), 5.0), FormationSetpoint(10, math.pi)
    )
    v, w = res.output.as_tuple()
    assert math.isfinite(v) and math.isfinite(w) and box.contains(v, w)
    assert res.info["e1"] == pytest.approx(10.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"k1": 0.0}, "k1"),
        ({"k2": -1.0}, "k2"),
        ({"offset_m": 0.0}, "offset_m"),
        ({"k1": math.nan}, "k1"),
    ],
)
def test_bad_settings_name_field(kwargs: dict, field: str) -> None:
    with pytest.raises(InvalidValueError) as err:
        SBCSettings(**kwargs)
    assert err.value.field == field


def test_bad_bounds_name_field() -> None:
    with pytest.raises(InvalidValueError) as err:
        InputBox(15.0, 15.0, 0.3)
    assert err.value.field == "max_speed_mps"
    with pytest.raises(InvalidValueError) as err:
        InputBox(15.0, 50.0, 0.0)
    assert err.value.field == "max_turn_rate_rad_s"
