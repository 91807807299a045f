"""Vehicle profiles: validation, TOML round trip, mapping to HoldingParams."""

from __future__ import annotations

import copy
import dataclasses
import math
import textwrap

import pytest

from uavform.errors import InvalidValueError
from uavform.identification import GRAVITY_MPS2, AltitudeFit, BankLimit, FirstOrderFit
from uavform.models import HoldingParams, HoldingStep
from uavform.profile import (
    AltitudeModel,
    SpeedModel,
    TurnRateModel,
    VehicleProfile,
    from_dict,
    from_toml,
    to_dict,
    to_toml,
)
from uavform.types import VehicleLimits

FULL = VehicleProfile(
    vehicle="J3Cub",
    source="jsbsim:J3Cub",
    created_utc="2025-06-01T12:00:00Z",
    speed=SpeedModel(
        tau_s=2.1, dead_time_s=0.1, gain=1.01, rate_up_mps2=1.5, rate_down_mps2=2.0,
        rms_error_mps=0.05, rate_ref_mps=22.0,
    ),
    turn_rate=TurnRateModel(
        tau_s=0.6, dead_time_s=0.25, gain=0.75, rms_error_rad_s=0.004, bank_limit_rad=0.61
    ),
    altitude=AltitudeModel(
        tau_a_s=1.0, tau_b_s=4.0, dead_time_s=0.05, max_climb_rate_mps=3.0,
        max_sink_rate_mps=4.0, rms_error_m=0.3,
    ),
    trim_speed_mps=22.0,
    min_speed_mps=15.0,
    max_speed_mps=30.0,
)  # fmt: skip
MINIMAL = VehicleProfile(
    "ArduPlane",
    "mavlink:udpin:0.0.0.0:14550",
    "2025-06-01T12:00:00+00:00",
    SpeedModel(tau_s=1.0, dead_time_s=0.0, gain=1.0, rms_error_mps=0.1),
    TurnRateModel(tau_s=0.5, dead_time_s=0.3, gain=1.0, rms_error_rad_s=0.01),
    AltitudeModel(tau_a_s=1.0, tau_b_s=4.0, dead_time_s=0.0, rms_error_m=0.5),
)

# every key of the full profile, with a value it must refuse
BAD = {
    "vehicle": "",
    "source": 3,
    "created_utc": "2025-06-01T12:00:00",  # no time zone
    "trim_speed_mps": 40.0,  # above max_speed_mps
    "min_speed_mps": math.inf,  # a ground vehicle's may be 0 or below, never infinite
    "max_speed_mps": 10.0,  # below min_speed_mps
    "speed.tau_s": -0.1,
    "speed.dead_time_s": "slow",
    "speed.gain": 0.0,
    "speed.rate_up_mps2": 0.0,
    "speed.rate_down_mps2": -2.0,
    "speed.rms_error_mps": -0.01,
    "speed.rate_ref_mps": 0.0,
    "turn_rate.tau_s": math.nan,
    "turn_rate.dead_time_s": -0.2,
    "turn_rate.gain": 2.5,  # HoldingParams allows (0, 2]
    "turn_rate.rms_error_rad_s": True,
    "turn_rate.bank_limit_rad": 1.6,
    "altitude.tau_a_s": 0.0,  # with tau_b_s > 0
    "altitude.tau_b_s": -4.0,
    "altitude.dead_time_s": math.inf,
    "altitude.max_climb_rate_mps": 0.0,
    "altitude.max_sink_rate_mps": -1.0,
    "altitude.rms_error_m": "0.3",
}


def set_key(data: dict, dotted: str, value: object) -> dict:
    out = copy.deepcopy(data)
    *tables, key = dotted.split(".")
    node = out
    for t in tables:
        node = node[t]
    if value is KeyError:
        del node[key]
    else:
        node[key] = value
    return out


@pytest.mark.parametrize("profile", [FULL, MINIMAL], ids=["full", "minimal"])
def test_toml_round_trip(profile):
    text = to_toml(profile)
    assert from_toml(text) == profile
    assert text.startswith("format_version = 1\n")
    assert "[speed]" in text and "[turn_rate]" in text and "[altitude]" in text


def test_absent_limits_are_omitted_not_written_as_inf():
    text = to_toml(MINIMAL)
    for key in ("rate_up_mps2", "rate_down_mps2", "bank_limit_rad", "max_climb_rate_mps",
                "trim_speed_mps", "min_speed_mps", "inf", "nan"):  # fmt: skip
        assert key not in text
    assert from_toml(text).speed.rate_up_mps2 is None


def test_the_docstring_example_parses():
    import uavform.profile as module

    doc = module.__doc__
    example = textwrap.dedent(doc[doc.index("    format_version") : doc.index("Every value")])
    p = from_toml(example)
    assert p.vehicle == "J3Cub" and p.turn_rate.gain == 0.75 and p.speed.rate_up_mps2 == 1.5


def test_every_key_is_covered_by_the_bad_values():
    keys = set()
    for key, value in to_dict(FULL).items():
        keys |= {f"{key}.{k}" for k in value} if isinstance(value, dict) else {key}
    assert keys - {"format_version"} == set(BAD)


@pytest.mark.parametrize("key", sorted(BAD))
def test_bad_value_names_the_dotted_key(key):
    with pytest.raises(InvalidValueError) as err:
        from_dict(set_key(to_dict(FULL), key, BAD[key]))
    assert err.value.field == key
    assert err.value.allowed  # says what is allowed


@pytest.mark.parametrize(
    "key",
    ["vehicle", "source", "created_utc", "speed", "turn_rate",
     "speed.tau_s", "speed.dead_time_s", "speed.gain", "speed.rms_error_mps",
     "turn_rate.tau_s", "turn_rate.gain", "turn_rate.rms_error_rad_s",
     "altitude.tau_a_s", "altitude.tau_b_s", "altitude.dead_time_s", "altitude.rms_error_m"],
)  # fmt: skip
def test_missing_required_key_names_it(key):
    with pytest.raises(InvalidValueError) as err:
        from_dict(set_key(to_dict(FULL), key, KeyError))
    assert err.value.field == key
    assert "missing" in str(err.value)


@pytest.mark.parametrize(
    "key",
    ["format_version", "trim_speed_mps", "min_speed_mps", "max_speed_mps",
     "speed.rate_up_mps2", "speed.rate_down_mps2", "speed.rate_ref_mps",
     "turn_rate.bank_limit_rad",
     "altitude.max_climb_rate_mps", "altitude.max_sink_rate_mps"],
)  # fmt: skip
def test_optional_keys_may_be_omitted(key):
    p = from_dict(set_key(to_dict(FULL), key, KeyError))
    name = key.split(".")[-1]
    if name != "format_version":
        owner = getattr(p, key.split(".")[0]) if "." in key else p
        assert getattr(owner, name) is None


@pytest.mark.parametrize("key", ["colour", "speed.tau", "altitude.max_climb_rate"])
def test_unknown_key_names_it(key):
    with pytest.raises(InvalidValueError) as err:
        from_dict(set_key(to_dict(FULL), key, 1.0))
    assert err.value.field == key
    assert "known key" in err.value.allowed


def test_bad_toml_structure_and_text():
    cases = [
        (to_toml(FULL).replace("[speed]", "speed = 3\n[speed_table]"), "speed_table"),
        ("vehicle = \n", "toml"),
        (to_toml(FULL).replace("format_version = 1", "format_version = 2"), "format_version"),
        (to_toml(FULL).replace("[turn_rate]", "turn_rate = 1\n[x]"), "x"),
    ]
    for text, field in cases:
        with pytest.raises(InvalidValueError) as err:
            from_toml(text)
        assert err.value.field == field
    data = set_key(to_dict(FULL), "turn_rate", 1.0)
    with pytest.raises(InvalidValueError) as err:
        from_dict(data)
    assert err.value.field == "turn_rate"


def test_created_utc_must_be_utc():
    for ok in ("2025-06-01T12:00:00Z", "2025-06-01T12:00:00.123456+00:00"):
        assert from_dict(set_key(to_dict(FULL), "created_utc", ok)).created_utc == ok
    for bad in ("2025-06-01T14:00:00+02:00", "yesterday", "2025-13-01T00:00:00Z"):
        with pytest.raises(InvalidValueError) as err:
            from_dict(set_key(to_dict(FULL), "created_utc", bad))
        assert err.value.field == "created_utc"


def test_integers_are_numbers_and_bools_are_not():
    p = from_dict(set_key(to_dict(FULL), "speed.gain", 1))
    assert p.speed.gain == 1.0 and isinstance(p.speed.gain, float)
    with pytest.raises(InvalidValueError, match=r"speed\.gain"):
        from_dict(set_key(to_dict(FULL), "speed.gain", True))


def test_holding_params_mapping():
    hp = FULL.holding_params()
    assert hp == HoldingParams(
        tau_speed_s=2.1, tau_turn_s=0.6, tau_alt_a_s=1.0, tau_alt_b_s=4.0,
        dead_time_s=0.25, turn_rate_gain=0.75,
    )  # fmt: skip
    # the larger dead time wins whichever channel has it
    p = VehicleProfile(
        FULL.vehicle, FULL.source, FULL.created_utc,
        SpeedModel(tau_s=2.1, dead_time_s=0.4, gain=1.0, rms_error_mps=0.0),
        FULL.turn_rate, FULL.altitude,
    )  # fmt: skip
    assert p.holding_params().dead_time_s == 0.4
    HoldingStep(hp, 0.1).step((0, 0, 0, 20, 0, 100, 0), 22.0, 0.1, 110.0)  # usable as is


def test_turn_rate_limit_and_vehicle_limits():
    assert FULL.max_turn_rate_rad_s(20.0) == pytest.approx(GRAVITY_MPS2 * math.tan(0.61) / 20.0)
    assert FULL.max_turn_rate_rad_s(40.0) == pytest.approx(FULL.max_turn_rate_rad_s(20.0) / 2)
    assert MINIMAL.max_turn_rate_rad_s(20.0) == math.inf
    with pytest.raises(InvalidValueError, match="speed_mps"):
        FULL.max_turn_rate_rad_s(0.0)
    lim = FULL.vehicle_limits(VehicleLimits(10.0, 40.0, 0.4, 6.0, 6.0))
    assert lim == VehicleLimits(15.0, 30.0, 0.4, 3.0, 4.0)
    assert MINIMAL.vehicle_limits() == VehicleLimits()


def test_models_from_fits():
    speed = FirstOrderFit(2.0, 0.1, 0.98, 1.2, None, 0.04, 0.2, 900)
    turn = FirstOrderFit(0.55, 0.22, 0.76, None, None, 0.003, 0.01, 1800)
    alt = AltitudeFit(1.1, 3.9, 0.0, 2.5, None, 0.2, 0.8, 1200)
    bank = BankLimit(0.52, 0.001, 4)
    s = SpeedModel.from_fit(speed)
    assert (s.tau_s, s.dead_time_s, s.gain, s.rate_up_mps2, s.rate_down_mps2, s.rms_error_mps) == (
        2.0, 0.1, 0.98, 1.2, None, 0.04,
    )  # fmt: skip
    w = TurnRateModel.from_fit(turn, bank)
    assert (w.tau_s, w.dead_time_s, w.gain, w.rms_error_rad_s, w.bank_limit_rad) == (
        0.55, 0.22, 0.76, 0.003, 0.52,
    )  # fmt: skip
    assert TurnRateModel.from_fit(turn).bank_limit_rad is None
    a = AltitudeModel.from_fit(alt)
    assert (a.tau_a_s, a.tau_b_s, a.max_climb_rate_mps, a.max_sink_rate_mps, a.rms_error_m) == (
        1.1, 3.9, 2.5, None, 0.2,
    )  # fmt: skip
    with pytest.raises(InvalidValueError) as err:  # a gain HoldingParams would refuse
        TurnRateModel.from_fit(FirstOrderFit(0.5, 0.2, 2.4, None, None, 0.0, 0.0, 10))
    assert err.value.field == "gain"


def test_direct_construction_is_validated():
    with pytest.raises(InvalidValueError) as err:
        VehicleProfile("x", "y", "2025-06-01T12:00:00Z", FULL.turn_rate, FULL.turn_rate,
                       FULL.altitude)  # fmt: skip
    assert err.value.field == "speed"
    with pytest.raises(InvalidValueError) as err:
        SpeedModel(tau_s=1.0, dead_time_s=0.0, gain=1.0, rate_up_mps2=math.inf, rms_error_mps=0)
    assert err.value.field == "rate_up_mps2"


# a ground vehicle (a rover): no altitude channel, a speed range from standstill or reverse
GROUND = VehicleProfile(
    "rover",
    "ardupilot-sitl:ardurover",
    "2025-06-01T12:00:00Z",
    SpeedModel(tau_s=0.3, dead_time_s=0.59, gain=1.03, rms_error_mps=0.07),
    TurnRateModel(tau_s=0.02, dead_time_s=0.11, gain=0.96, rms_error_rad_s=0.004),
    None,
    trim_speed_mps=2.5,
    min_speed_mps=0.0,
    max_speed_mps=5.0,
)


def test_a_ground_vehicle_profile_has_no_altitude_table():
    text = to_toml(GROUND)
    assert "[altitude]" not in text and "min_speed_mps = 0.0" in text
    assert from_toml(text) == GROUND
    assert from_dict(set_key(to_dict(FULL), "altitude", KeyError)).altitude is None
    reversing = from_dict(set_key(to_dict(GROUND), "min_speed_mps", -2.0))
    assert reversing.min_speed_mps == -2.0
    # its model: the altitude constants are HoldingParams' own (unused on the ground)
    hp, default = GROUND.holding_params(), HoldingParams()
    assert (hp.tau_alt_a_s, hp.tau_alt_b_s) == (default.tau_alt_a_s, default.tau_alt_b_s)
    assert (hp.tau_speed_s, hp.tau_turn_s, hp.dead_time_s) == (0.3, 0.02, 0.59)
    base = VehicleLimits(min_speed_mps=1.0, max_speed_mps=9.0, max_climb_rate_mps=2.5)
    lim = GROUND.vehicle_limits(base)
    assert (lim.min_speed_mps, lim.max_speed_mps, lim.max_climb_rate_mps) == (0.0, 5.0, 2.5)
    with pytest.raises(InvalidValueError) as err:  # a trim below standstill
        from_dict(set_key(to_dict(reversing), "trim_speed_mps", -1.0))
    assert err.value.field == "trim_speed_mps"
    with pytest.raises(InvalidValueError) as err:  # a table that is there must be one
        from_dict(set_key(to_dict(GROUND), "altitude", 3.0))
    assert err.value.field == "altitude"


TECS = dataclasses.replace(
    FULL,
    speed=SpeedModel(
        tau_s=0.21, dead_time_s=0.0, gain=1.0, rate_up_mps2=1.37, rate_down_mps2=0.82,
        rms_error_mps=0.25, mode_freq_rad_s=0.76, mode_damping=0.5, mode_zero_gain=2.2,
    ),
)  # fmt: skip


def test_a_tecs_like_speed_channel_round_trips_and_is_checked():
    text = to_toml(TECS)
    assert "mode_freq_rad_s = 0.76" in text and from_toml(text) == TECS
    assert TECS.speed.has_mode and not FULL.speed.has_mode
    assert TECS.holding_params().tau_speed_s == 0.21  # the lag; the mode is the mapping's
    for key, bad in (("mode_freq_rad_s", 0.0), ("mode_damping", 1.0), ("mode_zero_gain", -1.0),
                     ("mode_damping", "x")):  # fmt: skip
        with pytest.raises(InvalidValueError) as err:
            from_dict(set_key(to_dict(TECS), f"speed.{key}", bad))
        assert err.value.field == f"speed.{key}"
    for key in ("mode_freq_rad_s", "mode_damping", "mode_zero_gain"):  # all three or none
        with pytest.raises(InvalidValueError) as err:
            from_dict(set_key(to_dict(TECS), f"speed.{key}", KeyError))
        assert err.value.field == f"speed.{key}" and "all three" in err.value.allowed
    with pytest.raises(InvalidValueError) as err:  # the mode needs its rates
        from_dict(set_key(to_dict(TECS), "speed.rate_down_mps2", KeyError))
    assert err.value.field == "speed.rate_down_mps2"
