"""bridges.zenoh.payload: typed fleet messages — round trips, and every bad payload rejected
with its reason (no session needed)."""

from __future__ import annotations

import contextlib
import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridges.zenoh.payload import (
    SCHEMA_VERSION,
    ClockMsg,
    FormationMsg,
    LogMsg,
    PayloadError,
    Plan,
    StateMsg,
    check_name,
    decode,
    encode,
    state_key,
    vehicle_of_key,
)
from uavform.errors import InvalidValueError
from uavform.types import VehicleState


def state(**kw) -> StateMsg:
    base = dict(
        schema=SCHEMA_VERSION, fleet="f", vehicle="lead", seq=3, tick=7, t_s=0.7,
        north_m=12.5, east_m=-3.25, alt_m=100.0, lat_deg=-35.36, lon_deg=149.16,
        alt_amsl_m=684.0, heading_rad=0.3, speed_mps=17.5, turn_rate_rad_s=0.1,
        climb_rate_mps=-0.5, speed_rate_mps2=0.01, turn_accel_rad_s2=-0.02,
        plan=Plan(0.8, 0.1, ((17.5, 0.1), (17.0, 0.0))),
    )  # fmt: skip
    base.update(kw)
    return StateMsg(**base)


def test_state_round_trip_keeps_every_field():
    m = state()
    got = decode(encode(m), StateMsg, "f")
    assert got == m
    vs = got.vehicle_state()
    assert vs == VehicleState(0.7, 12.5, -3.25, 100.0, 0.3, 17.5, 0.1, -0.5, 0.01, -0.02)
    assert got.has_rates


def test_unknown_rates_are_none_on_the_wire_and_zero_in_the_state():
    m = state(speed_rate_mps2=None, turn_accel_rad_s2=None, plan=None)
    got = decode(encode(m), StateMsg, "f")
    assert got.speed_rate_mps2 is None and not got.has_rates
    assert got.vehicle_state().speed_rate_mps2 == 0.0


def test_payload_is_compact():
    # an array of numbers, no field names: a state with a 2-step plan fits a small datagram
    assert len(encode(state())) < 200


@pytest.mark.parametrize(
    "msg",
    [
        LogMsg(SCHEMA_VERSION, "f", "w", 1, 2, (0.1, "w", 3, "")),
        ClockMsg(SCHEMA_VERSION, "f", 0, 1.7e9, 10.0, True, 5),
        ClockMsg(SCHEMA_VERSION, "f", 9, 0.0, 1.0, False, 0, stop=True),
        FormationMsg(SCHEMA_VERSION, "f", 1, 30.0, {"w": (100.0, 3.9, 0.0)}),
    ],
)
def test_other_messages_round_trip(msg):
    assert decode(encode(msg), type(msg), "f") == msg


def test_foreign_fleet_rejected():
    with pytest.raises(PayloadError) as e:
        decode(encode(state()), StateMsg, "other")
    assert e.value.reason == "fleet" and "fleet" in str(e.value)


def test_wrong_version_rejected_even_with_another_layout():
    newer = msgspec.msgpack.encode([SCHEMA_VERSION + 1, "f", "lead", "a new layout"])
    with pytest.raises(PayloadError) as e:
        decode(newer, StateMsg, "f")
    assert e.value.reason == "version" and e.value.field == "schema"
    same_layout = encode(state(schema=SCHEMA_VERSION + 1))
    with pytest.raises(PayloadError) as e:
        decode(same_layout, StateMsg, "f")
    assert e.value.reason == "version"


@pytest.mark.parametrize(
    "data",
    [b"", b"\xc1", b"not msgpack", msgspec.msgpack.encode({"schema": 1}),
     msgspec.msgpack.encode([1, "f", "lead", "three", 7])],
)  # fmt: skip
def test_malformed_rejected(data):
    with pytest.raises(PayloadError) as e:
        decode(data, StateMsg, "f")
    assert e.value.reason == "malformed"


@pytest.mark.parametrize("field", ["t_s", "north_m", "heading_rad", "speed_rate_mps2"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_rejected_on_receipt_and_refused_on_send(field, bad):
    raw = list(msgspec.msgpack.decode(encode(state())))
    raw[list(StateMsg.__struct_fields__).index(field)] = bad
    with pytest.raises(PayloadError) as e:
        decode(msgspec.msgpack.encode(raw), StateMsg, "f")
    assert e.value.reason == "nonfinite" and e.value.field == field
    with pytest.raises(PayloadError):
        encode(state(**{field: bad}))


def test_nonfinite_inside_a_plan_rejected():
    with pytest.raises(PayloadError) as e:
        encode(state(plan=Plan(0.0, 0.1, ((1.0, math.nan),))))
    assert e.value.field == "plan.inputs.0.1"


def test_negative_sequence_rejected():
    with pytest.raises(PayloadError) as e:
        decode(encode(state(seq=-1)), StateMsg, "f")
    assert e.value.field == "seq"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_decode_or_raise_payload_error(data):
    with contextlib.suppress(PayloadError):
        decode(data, StateMsg, "f")


INT64 = st.integers(-(2**63), 2**63 - 1)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(), INT64, st.text(max_size=5), st.none()),
                max_size=20))  # fmt: skip
def test_any_msgpack_array_decodes_or_raises_payload_error(items):
    try:
        msg = decode(msgspec.msgpack.encode([SCHEMA_VERSION, "f", *items]), StateMsg, "f")
    except PayloadError:
        return
    assert all(math.isfinite(getattr(msg, f)) for f in ("t_s", "north_m", "east_m"))


@pytest.mark.parametrize("name", ["", "a/b", "a*", "$x", "x" * 65, "a b", "-lead"])
def test_bad_names_rejected_naming_the_field(name):
    with pytest.raises(InvalidValueError) as e:
        check_name("--fleet", name)
    assert e.value.field == "--fleet"


def test_keys_and_vehicle_of_key():
    assert state_key("f", "lead") == "uavform/f/lead/state"
    assert vehicle_of_key("uavform/f/lead/state") == "lead"
    assert vehicle_of_key("other/f/lead/state") is None
    assert vehicle_of_key("uavform/f") is None
