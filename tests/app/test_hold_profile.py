"""A hold mapping driven by a vehicle profile (`hold = { profile = "FILE" }`)."""

from __future__ import annotations

import pytest

from uavform.app import config
from uavform.profile import from_toml

CFG = config.resolve("jsbsim/j3cub_c2_turns")
PROFILE = config.CONFIG_ROOT / "profiles" / "j3cub.toml"
ROVER = config.resolve("flight/ardurover_c3_turns")
ROVER_PROFILE = config.CONFIG_ROOT / "profiles" / "ardurover_real_sitl.toml"


def test_the_profile_sets_lead_dead_time_and_rates():
    prof = from_toml(PROFILE.read_text(encoding="utf-8"))
    hold = config.load(CFG).follower("wing").controller.hold
    sp = prof.speed
    assert hold.dead_time_s == max(sp.dead_time_s, prof.turn_rate.dead_time_s)
    assert hold.tau_turn_s == prof.turn_rate.tau_s
    assert hold.max_accel_mps2 == sp.rate_up_mps2 and hold.max_decel_mps2 == sp.rate_down_mps2
    # the speed lead: τv plus the time a 1 m/s correction takes on the slower rate limit
    slower = min(sp.rate_up_mps2, sp.rate_down_mps2)
    assert hold.tau_speed_s == pytest.approx(sp.tau_s + config.LEAD_SPEED_STEP_MPS / slower)
    assert hold.speed_ref_bleed_s == 1.0  # a key beside the profile


def test_keys_beside_the_profile_override_it():
    sc = config.load(CFG, ["formation.wing.controller.hold.dead_time_s=0.3"])
    assert sc.follower("wing").controller.hold.dead_time_s == 0.3
    # a dead time given beside a per-channel profile is both channels'
    hold = config.load(ROVER, ["formation.follower.controller.hold.dead_time_s=0.5"])
    assert hold.follower("follower").controller.hold.speed_dead_time_s == 0.0


def test_per_channel_dead_times_from_the_profile():
    """``dead_times = "per_channel"`` (the rover config): the turn channel's dead time is
    the predicted horizon, the speed channel's (the longer) its in-flight commands' delay;
    the default, "longest", predicts both over the longer (J3Cub: 0.62 s, its speed's)."""
    prof = from_toml(ROVER_PROFILE.read_text(encoding="utf-8"))
    hold = config.load(ROVER).follower("follower").controller.hold
    assert hold.dead_time_s == prof.turn_rate.dead_time_s
    assert hold.speed_dead_time_s == prof.speed.dead_time_s > hold.dead_time_s
    longest = config.load(ROVER, ['formation.follower.controller.hold.dead_times="longest"'])
    h = longest.follower("follower").controller.hold
    assert (h.dead_time_s, h.speed_dead_time_s) == (prof.speed.dead_time_s, 0.0)
    with pytest.raises(config.ConfigError) as err:
        config.load(ROVER, ['formation.follower.controller.hold.dead_times="each"'])
    assert err.value.field == "formation.follower.controller.hold.dead_times"
    assert err.value.allowed == "longest | per_channel"


def test_a_missing_or_bad_profile_names_the_key(tmp_path):
    with pytest.raises(config.ConfigError) as err:
        config.load(CFG, ["formation.wing.controller.hold.profile=nowhere.toml"])
    assert err.value.field == "formation.wing.controller.hold.profile"
    assert "nowhere.toml" in err.value.allowed
    bad = tmp_path / "p.toml"
    bad.write_text('vehicle = "x"\n')
    with pytest.raises(config.ConfigError) as err:
        config.load(CFG, [f"formation.wing.controller.hold.profile={bad}"])
    assert err.value.field.startswith("formation.wing.controller.hold.profile:")


def test_profiles_are_not_listed_as_scenarios():
    assert not [n for n in config.bundled() if n.startswith("profiles")]
    assert "jsbsim/j3cub_c2_turns" in config.bundled()
