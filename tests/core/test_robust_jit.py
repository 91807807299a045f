"""C3's compiled step (uavform.controllers._robust_jit) against the same source run by
CPython, to the bit, on every branch (no track yet, the second sample, stale samples, the
guards, a non-finite output, every switching kind, both leader terms); its compile cache keyed
by every file whose functions it compiles (numba checks a function's own file only)."""

from __future__ import annotations

import dataclasses
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from uavform.controllers import _robust_jit as J
from uavform.controllers._formation import (
    EVENTS,
    NONFINITE,
    RANGE_GUARDED,
    SPEED_GUARDED,
    Guards,
    Switching,
    measure,
    switching,
)
from uavform.controllers.base import Event
from uavform.controllers.robust import (
    LeaderTerms,
    LeaderTrack,
    LeaderTrackerSettings,
    RobustController,
    RobustSettings,
    robust_step,
)
from uavform.types import FormationSetpoint, Pose, VehicleState

RNG = np.random.default_rng(31)
PKG = Path(J.__file__).resolve().parent.parent
compiled = pytest.mark.skipif(J.robust_kernel is robust_step, reason="NUMBA_DISABLE_JIT")


def _bits(result) -> list[str]:
    track, u, flags, info = result
    return [float(x).hex() for x in (*track, *u, *info)] + [str(flags)]


def _args(kind: Switching, estimated: bool) -> tuple:
    u = RNG.uniform
    own_t = float(u(0.0, 100.0))
    own = (own_t, float(u(-500, 500)), float(u(-500, 500)), float(u(-4, 4)),
           float(RNG.choice([float(u(-35, 35)), float(u(-0.4, 0.4))])))  # fmt: skip
    near = RNG.random() < 0.1  # inside the range guard
    ln = own[1] + float(u(-1, 1)) if near else float(u(-500, 500))
    le = own[2] + float(u(-1, 1)) if near else float(u(-500, 500))
    t = own_t - float(RNG.choice([0.0, 0.05, -0.05, 0.3]))
    pose = (t, ln, le, float(u(-math.pi, math.pi)))
    samples = int(RNG.choice([0, 1, 2, 7, 500]))
    mt = t - float(RNG.choice([0.1, 0.0, -0.1, 1e-9]))
    track = (mt, ln + float(u(-3, 3)), le + float(u(-3, 3)), float(u(-math.pi, math.pi)),
             float(u(-30, 30)), float(u(-30, 30)), float(u(-0.5, 0.5)), samples)  # fmt: skip
    sp = tuple(float(x) for x in u([5.0, 1.6, -2.0, -0.1, -0.5, -0.01],
                                   [300.0, 4.7, 2.0, 0.1, 0.5, 0.01]))  # fmt: skip
    k1, k2 = float(u(0.3, 3.0)), float(RNG.choice([1.0, 0.7]))
    law = (float(u(0.1, 1.0)), float(RNG.choice([1.0, 0.2])), float(u(0.5, 5.0)), 0.5,
           2.0 * k1, 2.0 * k2, k1 * k1, k2 * k2, float(RNG.choice([1.0, 5.0])), 0.7,
           kind.code, float(RNG.choice([1.0, 2.5])), estimated)  # fmt: skip
    return (*own, *pose, *track, *sp, *law)


@compiled
@pytest.mark.parametrize("kind", list(Switching))
@pytest.mark.parametrize("estimated", [False, True])
def test_the_compiled_step_is_robust_step_in_cpython(kind, estimated):
    flags = set()
    for _ in range(3000):
        args = _args(kind, estimated)
        want = robust_step(*args)
        assert _bits(J.robust_kernel(*args)) == _bits(want)
        assert _bits(J.robust_dispatcher(*args)) == _bits(want)
        flags.add(want[2])
    assert {0, RANGE_GUARDED, SPEED_GUARDED} <= flags


@compiled
@pytest.mark.parametrize("error", [KeyError, AttributeError, TypeError])
def test_a_numba_without_get_overload_falls_back_to_the_dispatcher(monkeypatch, error):
    """``get_overload`` is not a documented numba API: if it fails, the step runs through the
    dispatcher (the same bits, test above) instead of failing the import."""
    d = J.robust_dispatcher

    def refuse(sig):  # type: ignore[no-untyped-def]
        raise error(sig)

    monkeypatch.setattr(d, "get_overload", refuse)
    assert J._overload(d) is d
    assert J._overload(robust_step) is robust_step  # not a dispatcher: NUMBA_DISABLE_JIT


def test_switching_is_each_kinds_s():
    for kind in Switching:
        for width in (0.5, 1.0, 2.5):
            s = kind.function(width)
            for x in [*(float(x) for x in RNG.uniform(-6, 6, 200)), 0.0, -0.0, 1e-300]:
                assert float(switching(kind.code, x, width)).hex() == float(s(x)).hex()


def test_events_of_the_guards_and_a_nonfinite_output():
    assert EVENTS[0] == frozenset() and EVENTS[RANGE_GUARDED | SPEED_GUARDED] == frozenset(
        {Event.RANGE_GUARD, Event.SPEED_GUARD}
    )
    assert all(EVENTS[f] is EVENTS[f] for f in range(8)) and len(set(EVENTS)) == 8
    ctrl = RobustController()
    sp = FormationSetpoint(100.0, 5 * math.pi / 4)
    pose = Pose(1.0, 0.0, 0.0, 1000.0, math.pi)
    cases = {
        (0.5, 0.2, 20.0): {Event.RANGE_GUARD},
        (150.0, 20.0, 0.1): {Event.SPEED_GUARD},
        (0.5, 0.2, -0.1): {Event.RANGE_GUARD, Event.SPEED_GUARD},
        (150.0, 20.0, 1e200): {Event.NONFINITE_OUTPUT},  # V_k² overflows
    }
    for (n, e, v), events in cases.items():
        own = VehicleState(1.0, n, e, 900.0, math.pi, v, 0.0)
        res = ctrl.step(1.0, own, pose, sp, None)
        assert res.events == frozenset(events)
        assert measure(own, pose, sp, Guards()).events == frozenset(events) - {
            Event.NONFINITE_OUTPUT
        }
        if Event.NONFINITE_OUTPUT in events:
            assert res.output.as_tuple() == (0.0, 0.0)
    assert NONFINITE == 4


def test_a_stale_sample_returns_the_memory_itself():
    ctrl = RobustController(RobustSettings(tracker=LeaderTrackerSettings(0.5, 0.1),
                                           leader_terms=LeaderTerms.ESTIMATED))  # fmt: skip
    own = VehicleState(1.2, 150.0, 20.0, 900.0, math.pi, 20.0, 0.0)
    sp = FormationSetpoint(100.0, 5 * math.pi / 4)
    memory = LeaderTrack(1.0, 0.0, 0.0, math.pi, -17.0, 0.0, 0.1, 4)
    for lag in (0.0, 0.1):  # the same sample again, an older one
        res = ctrl.step(1.2, own, Pose(1.0 - lag, 5.0, 1.0, 1000.0, 3.0), sp, memory)
        assert res.memory is memory
    fresh = ctrl.step(1.2, own, Pose(1.1, -1.7, 0.0, 1000.0, 3.15), sp, memory).memory
    assert type(fresh) is LeaderTrack and fresh.samples == 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        fresh.samples = 0  # type: ignore[misc]


def test_every_composed_function_comes_from_a_hashed_source():
    hashed = {(PKG / rel).resolve() for rel in J.SOURCES}
    for fn in (robust_step, *J.COMPOSED):
        assert Path(sys.modules[fn.__module__].__file__).resolve() in hashed, fn.__qualname__
    assert Path(J.__file__).resolve() in hashed


def test_a_change_to_any_source_moves_the_cache(tmp_path, monkeypatch):
    copy = tmp_path / "uavform"
    for rel in J.SOURCES:
        (copy / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(PKG / rel, copy / rel)
    monkeypatch.setattr(J, "_PKG", copy)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    before = J.cache_dir()
    assert Path(before).name == f"c3-{J.sources_hash()}" and Path(before).is_dir()
    seen = {before}
    for rel in J.SOURCES:
        f = copy / rel
        f.write_text(f.read_text() + "\n# edited\n")
        seen.add(J.cache_dir())
    assert len(seen) == len(J.SOURCES) + 1


def test_no_writable_directory_means_no_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(J, "_writable", lambda d: False)
    assert J.cache_dir() == ""
