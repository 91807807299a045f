"""A hold mapping driven by a vehicle profile (`hold = { profile = "FILE" }`)."""

from __future__ import annotations

import pytest

from uavform.app import config
from uavform.profile import from_toml

CFG = config.resolve("jsbsim/j3cub_c2_turns")
PROFILE = config.CONFIG_ROOT / "profiles" / "j3cub.toml"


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
