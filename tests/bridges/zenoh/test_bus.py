"""bridges.zenoh.bus over real Zenoh sessions on loopback (peer mode, scouting off): state
round trips, presence by liveliness, and every bad payload counted, never a crash."""

from __future__ import annotations

import msgspec
import pytest

from bridges.zenoh import FleetBus, ZenohSettings, free_tcp_port, open_session
from bridges.zenoh.payload import SCHEMA_VERSION, ClockMsg, StateMsg, encode, state_key
from uavform.errors import InvalidValueError, LinkError

pytestmark = pytest.mark.zenoh

WAIT_S = 10.0  # generous: a condition wait, returns as soon as the condition holds


@pytest.fixture
def pair():
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = open_session(ZenohSettings(listen=(ep,)))
    b = open_session(ZenohSettings(connect=(ep,)))
    yield a, b
    b.close()
    a.close()


def msg(vehicle="lead", seq=1, t_s=0.1, fleet="f", **kw) -> StateMsg:
    fields = dict(
        schema=SCHEMA_VERSION, fleet=fleet, vehicle=vehicle, seq=seq, tick=round(t_s * 10),
        t_s=t_s, north_m=1.0, east_m=2.0, alt_m=3.0, lat_deg=0.0, lon_deg=0.0,
        alt_amsl_m=3.0, heading_rad=0.5, speed_mps=17.5, turn_rate_rad_s=0.1,
        climb_rate_mps=0.0,
    )  # fmt: skip
    fields.update(kw)
    return StateMsg(**fields)


def sync(rx: FleetBus, tx: FleetBus, vehicle: str = "lead") -> None:
    """Publish until the receiver has one state (subscriptions propagate asynchronously)."""
    t = 0.0
    while not rx.wait(lambda: vehicle in rx.latest, 0.2):
        t += 0.01
        tx.publish_state(msg(vehicle, seq=0, t_s=-1000.0 + t))
        assert t < 5.0, "no state arrived"


def test_state_round_trip_between_two_sessions(pair):
    a, b = pair
    rx, tx = FleetBus(a, "f", ["lead", "wing"]), FleetBus(b, "f", ["lead", "wing"])
    rx.subscribe_states()
    sync(rx, tx)
    m = msg(seq=5, t_s=2.5, speed_rate_mps2=0.3, turn_accel_rad_s2=0.0)
    tx.publish_state(m)
    assert rx.wait(lambda: rx.latest["lead"][0].seq == 5, WAIT_S)
    assert rx.latest["lead"][0] == m
    assert rx.rejected == {}


def test_bad_payloads_are_rejected_and_counted_never_a_crash(pair):
    a, b = pair
    rx, tx = FleetBus(a, "f", ["lead", "wing"]), FleetBus(b, "f", ["lead", "wing"])
    rx.subscribe_states()
    sync(rx, tx)
    tx.publish_state(msg(seq=10, t_s=5.0))
    assert rx.wait(lambda: rx.latest["lead"][0].seq == 10, WAIT_S)
    key = state_key("f", "lead")
    bad = {
        "malformed": b"\x00garbage",
        "version": msgspec.msgpack.encode([SCHEMA_VERSION + 1, "f", "new"]),
        "fleet": encode(msg(fleet="g", seq=11, t_s=6.0)),
        "replay": encode(msg(seq=3, t_s=1.0)),  # older than the newest accepted
        "vehicle": encode(msg(vehicle="wing", seq=12, t_s=6.0)),  # on lead's key
        "nonfinite": msgspec.msgpack.encode(
            [SCHEMA_VERSION, "f", "lead", 13, 60, 6.0, float("nan"), *([0.0] * 9)]
        ),
    }
    for payload in bad.values():
        b.put(key, payload)
    b.put(state_key("f", "intruder"), encode(msg(vehicle="intruder", seq=1, t_s=9.0)))
    tx.publish_state(msg(seq=20, t_s=7.0))  # a good one after the bad ones still gets in
    assert rx.wait(
        lambda: (
            rx.latest["lead"][0].seq == 20
            and sum(rx.rejected.values()) == len(bad)
            and rx.ignored.get("intruder") == 1
        ),
        WAIT_S,
    ), (rx.rejected, rx.ignored)
    assert dict(rx.rejected) == dict.fromkeys(bad, 1)
    assert "intruder" not in rx.latest


def test_presence_by_liveliness_token(pair):
    a, b = pair
    watch = FleetBus(a, "f", ["lead", "wing"])
    watch.subscribe_presence()
    agent = FleetBus(b, "f", ["lead", "wing"])
    agent.declare_alive("wing")
    agent.declare_alive("stranger")  # not in the fleet: ignored
    assert watch.wait(lambda: watch.alive == {"wing"}, WAIT_S)
    assert watch.wait(lambda: watch.ignored.get("stranger") == 1, WAIT_S)
    agent.close()  # undeclares the token: the vehicle is gone
    assert watch.wait(lambda: watch.alive == set(), WAIT_S)
    assert [(v, up) for _, v, up in watch.presence_events] == [("wing", True), ("wing", False)]


def test_clock_messages_and_replayed_clock(pair):
    a, b = pair
    agent, monitor = FleetBus(a, "f", ["lead"]), FleetBus(b, "f", ["lead"])
    agent.subscribe_clock()
    n = 0
    while not agent.wait(lambda: agent.clock is not None, 0.2):
        monitor.publish_clock(ClockMsg(SCHEMA_VERSION, "f", 0, 1.0, 10.0, True, 0))
        n += 1
        assert n < 25
    monitor.publish_clock(ClockMsg(SCHEMA_VERSION, "f", 100, 1.0, 10.0, True, 4))
    assert agent.wait(lambda: agent.clock.tick == 4, WAIT_S)
    monitor.publish_clock(ClockMsg(SCHEMA_VERSION, "f", 50, 1.0, 10.0, True, 2))  # old seq
    monitor.publish_clock(ClockMsg(SCHEMA_VERSION, "f", 0, 0.0, 10.0, True, 0, stop=True))
    assert agent.wait(lambda: agent.clock.stop, WAIT_S)
    assert agent.rejected["replay"] >= 1


def test_settings_are_validated_naming_the_field():
    with pytest.raises(InvalidValueError, match=r"zenoh\.mode"):
        ZenohSettings(mode="mesh")
    with pytest.raises(InvalidValueError, match=r"zenoh\.connect\.0"):
        ZenohSettings(connect=("localhost:7447",))
    with pytest.raises(InvalidValueError, match=r"zenoh\.connect"):
        ZenohSettings(mode="client")
    with pytest.raises(InvalidValueError, match=r"zenoh\.config_file"):
        ZenohSettings(config_file="/nonexistent.json5")
    with pytest.raises(InvalidValueError, match=r"zenoh\.nope"):
        ZenohSettings.from_dict({"nope": 1})
    s = ZenohSettings.from_dict({"mode": "client", "connect": ["tcp/127.0.0.1:7447"]})
    assert s.connect == ("tcp/127.0.0.1:7447",)


def test_client_without_a_router_is_a_link_error():
    port = free_tcp_port()
    with pytest.raises(LinkError, match="client"):
        open_session(
            ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",), timeout_s=0.5)
        )


def test_link_fault_spec_parsing_and_errors():
    from bridges.zenoh.faults import LinkFault

    f = LinkFault.parse("drop=0.5,delay=0.2,from=60,to=90,cut=10-20;40-45,seed=7")
    assert (f.drop, f.delay_s, f.from_s, f.to_s, f.seed) == (0.5, 0.2, 60.0, 90.0, 7)
    assert f.cuts == ((10.0, 20.0), (40.0, 45.0))
    assert f.cut_at(15.0) and not f.cut_at(20.0) and f.active(60.0) and not f.active(90.0)
    for bad, field in (("drop=2", "drop"), ("delay=-1", "delay"), ("cut=5-1", "cut"),
                       ("loss=0.1", "--link-fault"), ("drop=x", "drop")):  # fmt: skip
        with pytest.raises(InvalidValueError, match=field):
            LinkFault.parse(bad)


def test_faults_drop_delay_and_cut_received_states(pair):
    """Faults apply by the states' fleet time: a seeded fraction dropped, delayed states
    visible only once fleet time reaches stamp + delay, nothing during a cut."""
    from bridges.zenoh.faults import LinkFault

    a, b = pair
    rx, tx = FleetBus(a, "f", ["lead"]), FleetBus(b, "f", ["lead"])
    rx.subscribe_states()
    sync(rx, tx)
    fault = LinkFault(drop=0.5, delay_s=0.3, from_s=0.0, to_s=10.0, cuts=((10.0, 12.0),))
    rx.inject("lead", fault)

    def send(k: int) -> None:
        """Publish state k and wait until it was received (states may be dropped under
        congestion by design: re-sent until seen; a duplicate is a counted replay)."""
        m = msg(seq=100 + k, t_s=k * 0.1, tick=k)
        for _ in range(20):
            tx.publish_state(m)
            if rx.wait(lambda: rx.seen_tick.get("lead", -1) >= k, 1.0):
                return
        raise AssertionError(f"state {k} never arrived")

    for k in range(100):  # t = 0 .. 9.9 s: dropped or delayed
        send(k)
    rng = fault.rng()  # the same seeded draws, independently
    kept = [k for k in range(100) if not rng.random() < 0.5]
    assert rx.faulted["dropped"] == 100 - len(kept) and rx.faulted["delayed"] == len(kept)
    # at fleet time 5.0 the newest visible is the newest kept one stamped <= 4.7
    newest = max(k for k in kept if k * 0.1 <= 4.7 + 1e-9)
    assert rx.visible("lead", 5.0)[0].t_s == pytest.approx(newest * 0.1)
    for k in range(100, 200):  # t = 10 .. 19.9 s: cut until 12, then immediate
        send(k)
    assert rx.faulted["cut"] == 20
    # after the window, states are immediate: at 19.95 the newest is the last one sent
    assert rx.visible("lead", 19.95)[0].t_s == pytest.approx(19.9)
    # and an old delayed one released late never replaces a newer one
    assert rx.visible("lead", 100.0)[0].t_s == pytest.approx(19.9)


def test_formation_messages_validated_on_receipt(pair):
    from bridges.zenoh.payload import FormationMsg, formation_key

    a, b = pair
    rx, tx = FleetBus(a, "f", ["lead", "wing"]), FleetBus(b, "f", ["lead", "wing"])
    rx.subscribe_formation()
    rx.subscribe_states()
    sync(rx, tx)  # the session pair is up (both subscriptions were declared before)
    b.put(
        formation_key("f"),
        encode(FormationMsg(SCHEMA_VERSION, "f", 1, 5.0, {"wing": (60.0, 0.5, 0.0)})),
    )  # ahead
    b.put(
        formation_key("f"),
        encode(FormationMsg(SCHEMA_VERSION, "f", 2, 5.0, {"ghost": (60.0, 3.5, 0.0)})),
    )
    tx.publish_formation(FormationMsg(SCHEMA_VERSION, "f", 3, 5.0, {"wing": (60.0, 3.5, 0.0)}))
    assert rx.wait(lambda: len(rx.formations) == 1 and sum(rx.rejected.values()) == 2, WAIT_S)
    assert rx.rejected == {"malformed": 1, "vehicle": 1}
    assert "bearing_rad" in rx.last_rejection or "setpoints" in rx.last_rejection
