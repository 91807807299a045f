"""JSBSim aircraft stepped by worker processes (sim/jsbsim/workers.py, the runner's
``workers``): the same results to the bit as in-process, and every way a run can end —
complete, a worker killed, an error in a worker, a crash — ends it cleanly, with the log up
to then and no worker process left.  (Speed is measured by bench/bench_jsbsim.py, never
asserted.)"""

from __future__ import annotations

import multiprocessing
import os
import signal

import pytest

from bench.bench_jsbsim import chain_data
from sim.jsbsim import JsbsimVehicle, TrimError, worker_process
from sim.jsbsim import workers as workers_module
from sim.jsbsim.workers import WorkerError, partition
from uavform.app import config
from uavform.app.fleet import FleetRun
from uavform.app.runner import lockstep_vehicles, resolve_workers, run
from uavform.errors import InvalidValueError
from uavform.types import HoldCommand

pytestmark = pytest.mark.jsbsim

CFG = config.resolve("jsbsim/j3cub_c2_turns")


def chain(n: int, duration_s: float = 3.0, speeds=None, **wind: object):
    """The C2 chain of bench/bench_jsbsim.py: a scripted JSBSim leader and n - 1 JSBSim
    followers, each behind the previous one (``speeds``: initial speeds by id)."""
    data = chain_data(n, duration_s)
    if wind:
        data["wind"] = dict(data.get("wind", {}), **wind)
    for v in data["vehicles"]:
        if speeds and v["id"] in speeds:  # below the J3Cub's stall: the trim fails
            v["initial"]["speed_mps"] = speeds[v["id"]]
            v["limits"] = dict(v["limits"], min_speed_mps=12.0)
            jsb = v.setdefault("jsbsim", {})
            jsb["limits"] = dict(jsb.get("limits", {}), min_airspeed_mps=12.0)
    return config.scenario_from_dict(data, CFG.parent)


def same(a, b) -> bool:
    """Rows equal to the bit (repr: a float's shortest round trip, NaN equal to NaN)."""
    return repr(a) == repr(b)


def no_children_left() -> bool:
    return not multiprocessing.active_children()


@pytest.fixture(scope="module")
def reference():
    """In-process runs (workers=1) the worker runs are compared with."""
    return {n: run(chain(n), workers=1) for n in (3, 5)}


def test_partition_shares_the_aircraft_in_order():
    assert partition(10, 2) == [range(0, 5), range(5, 10)]
    assert partition(3, 2) == [range(0, 2), range(2, 3)]
    assert partition(7, 3) == [range(0, 3), range(3, 5), range(5, 7)]
    assert partition(2, 5) == [range(0, 1), range(1, 2)]  # at most one process an aircraft
    assert partition(1, 1) == [range(0, 1)]
    with pytest.raises(InvalidValueError, match="processes"):
        partition(3, 0)


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("workers", [2, 3])
def test_workers_fly_the_same_bits_as_in_process(reference, n, workers):
    res = run(chain(n), workers=workers)
    ref = reference[n]
    assert res.status == "complete" and res.steps == ref.steps
    assert len(res.rows) == len(ref.rows) and same(res.rows, ref.rows)
    assert len(res.airframe) == len(ref.airframe) and same(res.airframe, ref.airframe)
    assert {k: v.as_dict() for k, v in res.followers.items()} == {
        k: v.as_dict() for k, v in ref.followers.items()
    }
    assert no_children_left()


@pytest.mark.parametrize("spin_s", [0.0, 1e-6])
def test_sides_that_sleep_on_their_eventfds_fly_the_same(reference, monkeypatch, spin_s):
    """Without polling (a CPU that may reorder stores) or with almost none, every wait
    ends asleep on the eventfd: the same bits, no wake-up lost."""
    monkeypatch.setattr(worker_process, "SPIN_S", spin_s)  # the forked worker inherits it
    res = run(chain(3), workers=2)
    assert same(res.rows, reference[3].rows) and same(res.airframe, reference[3].airframe)
    assert no_children_left()


def test_turbulence_is_each_aircraft_s_own_in_a_worker_too():
    """Each FDM draws its own gusts (its own seed): stepped in another process they are the
    same."""
    sc = chain(4, 2.0, turbulence="light", seed=7)
    ref = run(sc, workers=1)
    res = run(sc, workers=2)
    assert same(res.rows, ref.rows) and same(res.airframe, ref.airframe)


@pytest.mark.parametrize(
    ("cpus", "load", "idle"),
    [(2, 0.2, 2), (2, 0.3, 1), (2, 0.6, 1), (2, 1.0, 1), (2, 7.0, 1), (4, 1.2, 3), (4, 0.0, 4)],
)
def test_auto_takes_the_cpus_the_load_leaves_idle(monkeypatch, cpus, load, idle):
    monkeypatch.setattr(workers_module, "usable_cpus", lambda: cpus)
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    assert workers_module.idle_cpus() == idle
    sc = chain(3)
    assert resolve_workers("auto", sc) == min(idle, 3)


def test_workers_auto_and_bad_values():
    sc3, sc1 = chain(3), chain(1)
    assert resolve_workers(1, sc3) == 1
    assert resolve_workers(2, sc3) == 2
    assert resolve_workers(9, sc3) == 3  # at most one process an aircraft
    assert resolve_workers(4, sc1) == 1
    assert resolve_workers("auto", sc1) == 1
    assert 1 <= resolve_workers("auto", sc3) <= min(3, len(os.sched_getaffinity(0)))
    first_order = config.load(config.resolve("thesis/ch4_c2_turns"))  # no JSBSim aircraft
    assert resolve_workers("auto", first_order) == 1
    for bad in (0, -2, "two", 1.5, True, None):
        with pytest.raises(InvalidValueError, match=r"^workers: .*an integer >= 1 or 'auto'"):
            resolve_workers(bad, sc3)


def test_a_killed_worker_ends_the_run_with_the_log_up_to_then(reference):
    """SIGKILL to a worker mid-run: WorkerError at the next tick, the rows logged until
    then are the in-process run's, and no worker outlives the run."""
    sc = chain(5)
    rows, record, killed = [], FleetRun(), []

    def progress(fraction: float) -> None:
        if fraction >= 0.3 and not killed:
            victim = multiprocessing.active_children()[0]
            killed.append(victim.pid)
            os.kill(victim.pid, signal.SIGKILL)

    with pytest.raises(WorkerError, match="killed by signal 9"):
        run(sc, progress, rows, record, workers=3)
    assert killed and no_children_left()
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)
    ref = reference[5]
    assert 0 < record.ticks_done < round(sc.duration_s / sc.dt_s) + 1
    # (the tick it was found dead in had logged the vehicles before the worker's)
    assert record.ticks_done * 5 <= len(rows) < (record.ticks_done + 1) * 5
    assert same(rows, ref.rows[: len(rows)])
    assert len(record.airframe) == record.ticks_done * 5
    assert same(record.airframe, ref.airframe[: len(record.airframe)])


def test_an_error_in_the_parent_ends_the_workers():
    """However the run is left (here: an exception from the progress callback, as Ctrl-C
    would raise it), the workers are ended and reaped."""
    seen = []

    def progress(fraction: float) -> None:
        if fraction > 0.2:
            seen.extend(p.pid for p in multiprocessing.active_children())
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(chain(3), progress, workers=2)
    assert len(seen) == 1 and no_children_left()


@pytest.mark.parametrize("who", ["w1", "w2"])
def test_a_crash_ends_the_run_as_in_process(monkeypatch, who):
    """An aircraft that hits the ground (here made to, at t = 1 s) ends the run with the
    in-process error at the same tick, whichever process steps it (with 2 processes for 3
    aircraft w1 is a worker's, w2 this process's)."""
    init, end_period = JsbsimVehicle.__init__, JsbsimVehicle.end_period
    north = 70.7 * int(who[1:])

    def tagged(self, initial, *args, **kwargs):
        init(self, initial, *args, **kwargs)
        self.doomed = initial.north_m == north

    def crash(self):
        end_period(self)
        if self.doomed and self.t_s >= 1.0:
            self._crashed = True

    monkeypatch.setattr(JsbsimVehicle, "__init__", tagged)  # forked workers inherit them
    monkeypatch.setattr(JsbsimVehicle, "end_period", crash)
    sc = chain(3)
    outcomes = []
    for workers in (1, 2):
        rows, record = [], FleetRun()
        with pytest.raises(InvalidValueError) as err:
            run(sc, None, rows, record, workers=workers)
        outcomes.append((str(err.value), record.ticks_done, repr(rows), repr(record.airframe)))
        assert no_children_left()
    assert "an aircraft that has not hit the ground" in outcomes[0][0]
    assert outcomes[0][1] == 21  # the tick at t = 1 s logged, its end raised
    assert outcomes[0] == outcomes[1]


def test_an_error_in_a_worker_is_reported_and_ends_it(monkeypatch):
    """A worker whose aircraft raises mid-run sends the error and ends; the run raises
    WorkerError naming it (an InvalidValueError would be raised as itself)."""
    run_period, here = JsbsimVehicle.run_period, os.getpid()

    def failing(self):
        if self.t_s >= 1.0 and os.getpid() != here:  # in the worker only
            raise RuntimeError("the FDM gave up")
        run_period(self)

    monkeypatch.setattr(JsbsimVehicle, "run_period", failing)
    rows, record = [], FleetRun()
    with pytest.raises(WorkerError, match=r"failed: RuntimeError: the FDM gave up"):
        run(chain(3), None, rows, record, workers=2)
    assert record.ticks_done == 21 and no_children_left()


@pytest.mark.parametrize(
    ("slow", "first"), [({"w2", "w3"}, "w2"), ({"w1"}, "w1"), ({"w1", "w3"}, "w1")]
)
def test_construction_errors_are_the_in_process_ones(slow, first):
    """A worker's aircraft that cannot be trimmed raises what the in-process path raises
    (TrimError); of several, the first in scenario order, whichever process builds it."""
    bad = chain(4, speeds=dict.fromkeys(slow, 13.0))
    messages = []
    for processes in (1, 2, 4):
        with pytest.raises(InvalidValueError) as err, lockstep_vehicles(bad, processes):
            pass
        messages.append((type(err.value), str(err.value)))
        assert no_children_left()
    assert messages[0][0] is TrimError and "trimmed" in messages[0][1]
    assert messages[0][1].startswith(f"vehicles.{first}.initial.speed_mps")
    assert messages == [messages[0]] * 3


def test_one_command_a_tick_to_a_remote_aircraft():
    with lockstep_vehicles(chain(2), 2) as (vehicles, workers):
        (worker,) = workers
        leader = vehicles["leader"]
        assert leader.worker is worker
        cmd = HoldCommand(25.0, 0.0, 900.0)
        leader.send(cmd)  # the worker's only aircraft: posted at once
        assert worker.posted
        with pytest.raises(WorkerError, match="a second command in one tick"):
            leader.send(cmd)
        worker.collect()
        assert not worker.posted and leader.latest_state().t_s == pytest.approx(0.05)
    assert no_children_left()
