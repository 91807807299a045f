"""Lockstep runs of the bundled scenarios: convergence, robustness to autopilot lags and
limits, integrator accuracy, singular geometry."""

import math

import pytest

from uavform.app import config
from uavform.app.runner import run

CH4 = {"C1": "ch4_c1_circle", "C2": "ch4_c2_turns", "C3": "ch4_c3_turns"}


def _tail_max(result, vid, frac=0.1):
    rows = [r for r in result.rows if r[1] == vid]
    tail = rows[int(len(rows) * (1 - frac)) :]
    return max(abs(r[14]) for r in tail), max(abs(r[15]) for r in tail)


@pytest.mark.parametrize("controller", sorted(CH4))
def test_thesis_scenarios_converge(controller):
    res = run(config.load(config.resolve(CH4[controller])))
    s = res.followers["wing"]
    assert s.controller == controller
    assert s.settle_time_s is not None  # |e_l| < 1 m and |e_η| < 0.01 rad to the end
    assert s.max_abs_cmd_speed_mps <= 35.0 and s.max_abs_cmd_turn_rate_rad_s <= 0.5
    assert s.min_range_m > 50.0
    final = [r for r in res.rows if r[1] == "wing"][-1]
    assert final[4] == pytest.approx(1000.0, abs=0.5)  # the 900 -> 1000 m climb happened


def _sweep_overrides(controller, case, tau_v, tau_w):
    cfg = (
        CH4[controller]
        if case == "own"
        else ("ch4_c1_circle" if case == "circle" else "ch4_c2_turns")
    )
    sets = [
        f"formation.wing.controller.type={controller}",
        f"vehicles.wing.autopilot.tau_speed_s={tau_v}",
        f"vehicles.wing.autopilot.tau_turn_s={tau_w}",
        f"vehicles.leader.autopilot.tau_speed_s={tau_v}",
        f"vehicles.leader.autopilot.tau_turn_s={tau_w}",
        "formation.wing.controller.settings={}",
    ]
    if controller == "C3":
        # what C3 needs against a slow turn channel (docs/hold_mapping.md): the arctan
        # boundary layer widened so that the local gain is β1/2.5 (same robust bound β1·π/2)
        sets.append("formation.wing.controller.settings.switching_width=2.5")
    return cfg, sets


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["C1", "C2", "C3"])
@pytest.mark.parametrize("case", ["circle", "turns"])
@pytest.mark.parametrize(
    ("tau_v", "tau_w"), [(0.5, 0.25), (0.5, 1.0), (2.0, 0.25), (2.0, 1.0), (1.0, 0.5)]
)
def test_converges_for_every_autopilot_lag_with_limits(controller, case, tau_v, tau_w):
    """Issue requirement: speed 12-35 m/s, |ω| ≤ 0.5 rad/s, τv ∈ [0.5, 2] s, τω ∈ [0.25, 1] s;
    the hold mapping assumes the nominal τ̂v = 1 s, τ̂ω = 0.5 s throughout."""
    cfg, sets = _sweep_overrides(controller, case, tau_v, tau_w)
    sc = config.load(config.resolve(cfg), sets)
    hold = sc.followers[0].controller.hold
    assert (hold.tau_speed_s, hold.tau_turn_s) == (1.0, 0.5)
    res = run(sc)
    s = res.followers["wing"]
    assert s.settle_time_s is not None, (s, _tail_max(res, "wing"))
    assert s.settle_time_s < sc.duration_s - 5.0
    assert s.max_abs_cmd_speed_mps <= 35.0 and s.max_abs_cmd_turn_rate_rad_s <= 0.5
    assert s.saturated_fraction > 0.0  # the limits were really exercised


def test_halving_the_integrator_step_does_not_change_results():
    a = run(config.load(config.resolve("ch4_c2_turns"), ["scenario.duration_s=60"]))
    b = run(
        config.load(
            config.resolve("ch4_c2_turns"),
            ["scenario.duration_s=60", "scenario.integrator_substeps=2"],
        )
    )
    for ra, rb in zip(a.rows, b.rows, strict=True):
        assert ra[2] == pytest.approx(rb[2], abs=1e-6) and ra[3] == pytest.approx(rb[3], abs=1e-6)
        assert ra[5] == pytest.approx(rb[5], abs=1e-9)


def test_deterministic():
    sc = config.load(config.resolve("ch4_c3_turns"), ["scenario.duration_s=20"])
    assert run(sc).rows == run(sc).rows


@pytest.mark.parametrize("controller", ["C1", "C2", "C3"])
def test_singular_geometry_no_nan_within_limits_and_reported(controller):
    """Start the follower on top of its leader (l = 0) and then let it fly through: the
    range guard acts, every command stays finite and within limits, the summary says so."""
    sets = [
        f"formation.wing.controller.type={controller}",
        "formation.wing.controller.settings={}",
        "vehicles.wing.initial.north_m=0.0",
        "vehicles.wing.initial.east_m=0.0",
        "scenario.duration_s=20",
    ]
    res = run(config.load(config.resolve("ch4_c1_circle"), sets))
    s = res.followers["wing"]
    assert s.events.get("range_guard", 0) >= 1
    for r in res.rows:
        assert all(math.isfinite(x) for x in r[2:11])
        if r[1] == "wing":
            assert 12.0 <= r[8] <= 35.0 and abs(r[9]) <= 0.5
            assert math.isfinite(r[16]) and math.isfinite(r[17])


def test_speed_singularity_on_unicycle():
    """A unicycle follower starting at rest (V_k = 0: g(·) singular) is guarded."""
    sets = ["vehicles.robot2.initial.speed_mps=0.0", "scenario.duration_s=10"]
    res = run(config.load(config.resolve("ch5_robust_backward"), sets))
    s = res.followers["robot2"]
    assert s.events.get("speed_guard", 0) >= 1
    assert all(math.isfinite(r[16]) and abs(r[8]) <= 40.0 for r in res.rows if r[1] == "robot2")


def test_ugv_backward_robust_controller():
    res = run(config.load(config.resolve("ch5_robust_backward")))
    s = res.followers["robot2"]
    assert s.settle_time_s is not None
    final = [r for r in res.rows if r[1] == "robot2"][-1]
    assert final[6] == pytest.approx(-17.5, abs=0.1)  # reversing with its leader


@pytest.mark.parametrize(
    "name", ["ch5_dmpc_chain5", "ch5_dmpc_triangle6", "ch5_mpc_track_stop_track"]
)
def test_chapter5_mpc_scenarios_reach_their_formations(name):
    sc = config.load(config.resolve(name))
    res = run(sc)
    assert set(res.followers) == {f.follower for f in sc.followers}
    for vid, s in res.followers.items():
        assert s.settle_time_s is not None, vid
        assert abs(s.final_range_error_m) < 0.05 and abs(s.final_bearing_error_rad) < 0.01
        v = sc.vehicle(vid)
        assert s.max_abs_cmd_speed_mps <= max(abs(v.limits.min_speed_mps), v.limits.max_speed_mps)
        assert s.max_abs_cmd_turn_rate_rad_s <= v.limits.max_turn_rate_rad_s + 1e-12
    summary = res.summary()
    if name == "ch5_dmpc_chain5":
        assert summary["formation_levels"] == {"1": 1, "2": 2, "3": 3, "4": 4, "5": 5}


@pytest.mark.parametrize("controller", ["C1", "C2", "C3"])
def test_dead_time_compensation(controller):
    """An autopilot with 0.4 s of dead time (ArduPlane measured 0.23-0.4 s): C3 with thesis
    gains loses the formation (its delay margin is ~0.16 s, bench/margins.py); evaluating
    the laws on the states predicted 0.4 s ahead (uavform.prediction) restores it."""
    sets = [
        f"formation.wing.controller.type={controller}",
        "formation.wing.controller.settings={}",
        "vehicles.wing.autopilot.dead_time_s=0.4",
    ]
    base = config.load(config.resolve("ch4_c2_turns"), sets)
    plain = run(base).followers["wing"]
    comp = run(
        config.load(
            config.resolve("ch4_c2_turns"),
            [*sets, "formation.wing.controller.hold.dead_time_s=0.4"],
        )
    ).followers["wing"]
    assert comp.settle_time_s is not None and comp.settle_time_s < 150.0
    if controller == "C3":
        assert plain.settle_time_s is None


def test_speed_rate_limited_autopilot_needs_a_stiffer_range_loop():
    """ArduPlane's TECS flies at most +1.2 / -0.8 m/s² (docs/mavlink.md): with the hold
    mapping told so, C1 with the thesis' K = diag(2, 2) loses the formation in the §4.4.2
    turns (each leader turn needs a ~7 m/s speed step at the 5π/4 slot), while
    K = diag(4, 2) — the gains found on the realistic plane over MAVLink — holds it."""
    sets = [
        "formation.wing.controller.type=C1",
        "formation.wing.controller.settings={}",
        "formation.wing.controller.hold.max_accel_mps2=1.2",
        "formation.wing.controller.hold.max_decel_mps2=0.8",
    ]
    thesis = run(config.load(config.resolve("ch4_c2_turns"), sets)).followers["wing"]
    assert thesis.settle_time_s is None and abs(thesis.final_range_error_m) > 20.0
    stiff = [*sets, "formation.wing.controller.settings.k1=4.0"]
    tuned = run(config.load(config.resolve("ch4_c2_turns"), stiff)).followers["wing"]
    assert tuned.settle_time_s is not None and tuned.settle_time_s < 180.0


@pytest.mark.parametrize(
    ("name", "follower"),
    [
        ("ch6_651_tracking", "kanayama"),
        ("ch6_651_tracking", "samson"),
        ("ch6_651_tracking", "fsc_mpc"),
        ("ch6_652_stabilization", "a2"),
        ("ch7_reconfiguration", "r2"),
    ],
)
def test_offset_controllers_take_a_range_bearing_setpoint(name, follower):
    """Controllers written for leader-frame offsets fly a {range_m, bearing_rad} set point
    as its equivalent offset (it crashed at t = 0 with AttributeError: forward_m)."""
    from uavform.types import LeaderFrameOffset

    base = [f"scenario.duration_s={4.0 if 'ch7' not in name else 8.0}"]
    sc = config.load(config.resolve(name), base)
    sp = next(f for f in sc.followers if f.follower == follower).setpoint
    off = LeaderFrameOffset(-3.0, 4.0) if sp.forward_m == sp.right_m == 0.0 else sp
    as_sp = off.to_setpoint()
    by_offset = run(
        config.load(
            config.resolve(name),
            [*base, f"formation.{follower}.setpoint={{forward_m = {off.forward_m!r}, "
                    f"right_m = {off.right_m!r}}}",
             f"formation.{follower}.setpoint_changes=[]"],
        )
    )  # fmt: skip
    by_range = run(
        config.load(
            config.resolve(name),
            [*base, f"formation.{follower}.setpoint={{range_m = {as_sp.range_m!r}, "
                    f"bearing_rad = {as_sp.bearing_rad!r}}}",
             f"formation.{follower}.setpoint_changes=[]"],
        )
    )  # fmt: skip
    a = [r for r in by_offset.rows if r[1] == follower]
    b = [r for r in by_range.rows if r[1] == follower]
    assert len(a) == len(b) > 10
    for ra, rb in zip(a, b, strict=True):  # the same flight up to the conversion's rounding
        assert ra[2] == pytest.approx(rb[2], abs=1e-6) and ra[3] == pytest.approx(rb[3], abs=1e-6)
