"""``uavform fly CONFIG``: a distributed fleet on one machine — one ``uavform agent`` process
per vehicle (each with its own SITL child, or its vehicle's MAVLink URL), meeting on Zenoh,
and a monitor (this process) that

* listens on a loopback Zenoh endpoint the agents connect to (peers; they find each other
  by gossip; multicast scouting off);
* waits for every agent's liveliness token, then publishes the fleet clock (its epoch;
  on a stepped fleet it releases tick k+1 once every vehicle has logged tick k);
* subscribes to every vehicle's log rows and writes the same ``log.csv``, ``summary.json``
  and plots as ``simulate`` (each agent also writes its own outputs under ``agents/<id>/``);
* ends cleanly on Ctrl-C, SIGTERM or a dead child: publishes ``stop``, closes the agents'
  stdin (an agent — and its SITL — never outlives the monitor), reaps them, and writes what
  was logged up to then.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bridges.zenoh import (
    ClockMsg,
    FleetBus,
    FormationMsg,
    LogMsg,
    ZenohSettings,
    free_tcp_port,
    open_session,
)
from bridges.zenoh.payload import SCHEMA_VERSION, check_name
from uavform.app.agent import LOG_COLUMNS, FollowerSummary
from uavform.app.mavlink_run import CLOCKS, MavlinkRunResult, effective_scenario
from uavform.app.sitl_process import ChildProcess
from uavform.errors import InvalidValueError, LinkError
from uavform.scenario import Scenario

#: wall seconds between re-sends of the current clock message while a tick is awaited
CLOCK_RESEND_S = 1.0
#: wall seconds a complete run's agents have to write their outputs and exit
AGENT_FINISH_S = 30.0


@dataclass(frozen=True)
class FlyOptions:
    speedup: float = 1.0
    clock: str = "realtime"
    realistic: bool = True
    home: str | None = None
    #: the agents' start-up (SITL, bring-up, Zenoh) — wall seconds
    startup_timeout_s: float = 120.0
    #: a stepped tick not logged by every vehicle within this (wall s) ends the run
    tick_timeout_s: float = 30.0
    fleet: str | None = None
    overrides: tuple[str, ...] = ()
    #: a Zenoh router endpoint: monitor and agents are its clients (default: peers)
    router: str | None = None
    #: (vehicle, option, value): --link-fault / --kill-sitl go to that vehicle's agent,
    #: --kill-agent is done by the monitor
    faults: tuple[tuple[str, str, str], ...] = ()
    #: a dead agent does not end the fleet
    keep_going: bool = False
    #: (effective fleet time, {follower: (range_m, bearing_rad, alt_offset_m)}) published
    #: on uavform/<fleet>/formation before the start (runtime reconfiguration, §7.3.1)
    formation_changes: tuple[tuple[float, dict[str, tuple[float, float, float]]], ...] = ()
    extra_agent_args: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise InvalidValueError("--clock", self.clock, " or ".join(CLOCKS))
        if self.fleet is not None:
            check_name("--fleet", self.fleet)
        if self.router is not None:
            ZenohSettings(mode="client", connect=(self.router,))  # checks the endpoint


def fleet_name(scenario: Scenario) -> str:
    """A key-expression-safe fleet name from the scenario's name."""
    name = "".join(c if c.isalnum() or c in "_-." else "-" for c in scenario.name)
    return check_name("fleet", name.strip("-.")[:64] or "fleet")


class AgentProcess(ChildProcess):
    """One ``uavform agent`` child (its own session: a terminal's Ctrl-C reaches only the
    monitor, which stops the agents; an agent stops when its stdin closes)."""

    what = "agent process"

    def __init__(self, vid: str, argv: list[str], out_dir: Path) -> None:
        super().__init__(vid, argv, stdout=subprocess.DEVNULL)
        self.out_dir = out_dir

    def stop(self, timeout_s: float, finish_s: float = 0.0) -> int | None:
        """Give it ``finish_s`` to end by itself (a complete run: writing its outputs), then
        close its stdin (it ends its run cleanly), then SIGTERM, then SIGKILL; reap."""
        if finish_s > 0.0:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(finish_s)
        return self._reap(timeout_s, 5.0)


class Monitor:
    """The rows every agent logs, gathered per tick, written in the fleet's order."""

    def __init__(self, scenario: Scenario, dt_s: float, rows: list[tuple[Any, ...]]) -> None:
        self.order = scenario.graph.topological_order()
        #: the vehicles whose rows complete a tick (a dead agent's are no longer awaited)
        self.expected = set(self.order)
        self.dt_s = dt_s
        self.rows = rows
        self.pending: dict[int, dict[str, tuple[Any, ...]]] = {}
        self.complete_ticks = 0  # ticks 0..complete_ticks-1 are all in ``rows``
        self.latest_tick: dict[str, int] = {}
        self._lock = threading.Lock()

    def on_log(self, msg: LogMsg) -> None:  # Zenoh threads
        if len(msg.row) != len(LOG_COLUMNS):
            raise InvalidValueError("log.row", len(msg.row), f"{len(LOG_COLUMNS)} columns")
        with self._lock:
            self._add(msg)

    def _add(self, msg: LogMsg) -> None:
        got = self.pending.setdefault(msg.tick, {})
        got[msg.vehicle] = tuple(msg.row)
        self.latest_tick[msg.vehicle] = msg.tick
        self._complete()

    def _complete(self) -> None:
        while self.expected <= self.pending.get(self.complete_ticks, {}).keys():
            done = self.pending.pop(self.complete_ticks, {})
            self.rows.extend(done[v] for v in self.order if v in done)
            self.complete_ticks += 1

    def lose(self, vid: str) -> None:
        """``vid``'s agent is gone: ticks complete without it from now on."""
        with self._lock:
            self.expected.discard(vid)
            self._complete()

    def fleet_time_s(self) -> float:
        """The fleet time every awaited vehicle has logged up to."""
        with self._lock:
            return max(0, self.complete_ticks - 1) * self.dt_s

    def flush(self) -> None:
        """The incomplete ticks' rows too (a vehicle that missed ticks, or a cut run)."""
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        for k in sorted(self.pending):
            got = self.pending[k]
            self.rows.extend(got[v] for v in self.order if v in got)
        self.pending.clear()


def agent_argv(
    config: str, vid: str, fleet: str, endpoint: str, out_dir: Path, options: FlyOptions
) -> list[str]:
    argv = [
        sys.executable, "-m", "uavform.app.cli", "agent", config, f"--vehicle={vid}",
        f"--fleet={fleet}", f"--zenoh-connect={endpoint}", f"--speedup={options.speedup!r}",
        f"--clock={options.clock}", f"--out={out_dir}", "--control-stdin", "--quiet",
        "--ideal" if not options.realistic else "--realistic",
    ]  # fmt: skip
    # the fly's own network, whatever the config's [zenoh] table says for real flights
    if options.router is not None:
        argv.append("--zenoh-mode=client")
    else:
        argv += ["--zenoh-mode=peer", "--zenoh-listen=tcp/127.0.0.1:0"]
    if options.home is not None:
        argv.append(f"--home={options.home}")
    for s in options.overrides:
        argv.append(f"--set={s}")
    for v, opt, value in options.faults:
        if v == vid and opt == "--link-fault":
            argv.append(f"--link-fault={value}")
        elif v == vid and opt == "--kill-sitl":
            argv.append(f"--kill-sitl-at={value}")
    argv.extend(options.extra_agent_args)
    return argv


def run_fly(
    config: str,
    scenario: Scenario,
    options: FlyOptions,
    work_dir: Path,
    progress: Callable[[float], None] | None = None,
    note: Callable[[str], None] | None = None,
    rows: list[tuple[Any, ...]] | None = None,
    state: dict[str, Any] | None = None,
) -> MavlinkRunResult:
    """Fly ``scenario`` as a distributed fleet (module docstring).  The agents write their
    outputs under ``work_dir/agents/<id>``.  ``rows`` and ``state`` (ticks logged, agents'
    exit codes) are kept up to date, so a caller has them if the run is cut short."""
    say = note or (lambda _text: None)
    rows = [] if rows is None else rows
    state = {} if state is None else state
    scenario, _ = effective_scenario(scenario)
    dt = scenario.dt_s
    n_steps = round(scenario.duration_s / dt)
    fleet = options.fleet or fleet_name(scenario)
    ids = [v.id for v in scenario.vehicles]
    for vid, opt, _ in options.faults:
        if vid not in ids:
            raise InvalidValueError(opt, vid, "a vehicle of the fleet: " + ", ".join(ids))
    followers = {f.follower for f in scenario.followers}
    for _, sps in options.formation_changes:
        for vid in sps:
            if vid not in followers:
                raise InvalidValueError(
                    "--formation-change", vid, "a follower: " + ", ".join(sorted(followers))
                )
    if options.router is not None:
        endpoint = options.router
        settings = ZenohSettings(mode="client", connect=(endpoint,), listen=())
    else:
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        settings = ZenohSettings(listen=(endpoint,))
    monitor = Monitor(scenario, dt, rows)
    state.update(monitor=monitor, ticks=n_steps + 1)
    agents: dict[str, AgentProcess] = {}
    session = bus = None
    stopped_by = "complete"
    t_start = time.monotonic()
    try:
        session = open_session(settings)
        bus = FleetBus(session, fleet, ids)
        bus.subscribe_presence()
        bus.subscribe_logs(monitor.on_log)
        (work_dir / "agents").mkdir(parents=True, exist_ok=True)
        for vid in ids:
            out_dir = work_dir / "agents" / vid
            agents[vid] = AgentProcess(
                vid, agent_argv(config, vid, fleet, endpoint, out_dir, options), out_dir
            )
        say(f"fleet {fleet!r}: {len(ids)} agent(s) started, Zenoh at {endpoint}")

        kills = {v: float(t) for v, opt, t in options.faults if opt == "--kill-agent"}
        lost: dict[str, str] = state.setdefault("lost_agents", {})

        def check_children() -> None:
            t_fleet = monitor.fleet_time_s()
            for vid, t_kill in list(kills.items()):
                if t_fleet >= t_kill - 1e-9:  # the injected fault
                    agents[vid].proc.kill()
                    agents[vid].proc.wait()
                    del kills[vid]
                    say(f"{vid}: agent killed at fleet time {t_fleet:.2f} s (--kill-agent)")
            for vid, a in agents.items():
                if vid in lost or (why := a.died()) is None:
                    continue
                if not options.keep_going:
                    raise LinkError(f"vehicle {vid}: {why}")
                lost[vid] = why
                monitor.lose(vid)
                say(f"{vid}: {why}; the fleet goes on (--keep-going)")

        deadline = time.monotonic() + options.startup_timeout_s
        while not bus.wait(lambda: bus.alive >= set(ids), 0.5):
            check_children()
            if time.monotonic() > deadline:
                missing = sorted(set(ids) - bus.alive)
                raise LinkError(
                    f"agents {', '.join(missing)} not alive on Zenoh within "
                    f"{options.startup_timeout_s:g} s"
                )
        for i, (t_eff, sps) in enumerate(options.formation_changes):
            bus.publish_formation(FormationMsg(SCHEMA_VERSION, fleet, i, t_eff, sps))
        stepped = options.clock == "stepped"
        # real time: the epoch a little ahead, so every agent sees the clock before tick 0
        epoch = time.time() + (0.0 if stepped else 0.5)
        seq = 0
        bus.publish_clock(ClockMsg(SCHEMA_VERSION, fleet, seq, epoch, options.speedup, stepped, 0))
        say(f"all {len(ids)} agents alive after {time.monotonic() - t_start:.1f} s; "
            f"{options.clock} fleet clock started")  # fmt: skip
        report_every = max(1, n_steps // 100)
        if stepped:
            for k in range(n_steps + 1):
                t_wait = time.monotonic()
                check_children()
                while not bus.wait(lambda k=k: monitor.complete_ticks > k, CLOCK_RESEND_S):
                    check_children()
                    if time.monotonic() - t_wait > options.tick_timeout_s:
                        late = [v for v in ids if monitor.latest_tick.get(v, -1) < k]
                        raise LinkError(
                            f"tick {k} not logged by {', '.join(late)} within "
                            f"{options.tick_timeout_s:g} s"
                        )
                    bus.publish_clock(  # a late joiner may have missed it
                        ClockMsg(SCHEMA_VERSION, fleet, seq, epoch, options.speedup, True, k)
                    )
                if k < n_steps:
                    seq += 1
                    bus.publish_clock(
                        ClockMsg(SCHEMA_VERSION, fleet, seq, epoch, options.speedup, True, k + 1)
                    )
                if progress is not None and k % report_every == 0:
                    progress(k / max(1, n_steps))
        else:
            while not bus.wait(lambda: monitor.complete_ticks > n_steps, 0.5):
                if all(a.proc.poll() is not None for a in agents.values()):
                    break  # every agent ended (complete, or each for its own reason)
                check_children()
                if progress is not None:
                    progress(min(monitor.latest_tick.values(), default=0) / max(1, n_steps))
        if progress is not None:
            progress(1.0)
    except KeyboardInterrupt as e:
        stopped_by = "terminated" if type(e).__name__ == "Terminated" else "interrupted"
        raise
    except Exception as e:
        stopped_by = f"failed: {e}"
        raise
    finally:
        if bus is not None and stopped_by != "complete":
            with contextlib.suppress(Exception):
                bus.publish_clock(
                    ClockMsg(SCHEMA_VERSION, fleet, 1 << 40, 0.0, options.speedup,
                             options.clock == "stepped", 0, stop=True)
                )  # fmt: skip
        exits = {}
        for vid, a in agents.items():
            exits[vid] = a.stop(5.0, AGENT_FINISH_S if stopped_by == "complete" else 0.0)
        state["exit_codes"] = exits
        state["stderr"] = {vid: a.stderr_tail() for vid, a in agents.items()}
        for a in agents.values():
            a.close()
        state["zenoh"] = bus.stats() if bus is not None else {}
        if bus is not None:
            state["presence"] = [
                {"t_s": round(t - t_start, 3), "vehicle": v, "alive": up}
                for t, v, up in bus.presence_events
            ]
            bus.close()
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
        monitor.flush()
    lost = state.get("lost_agents", {})
    failed = {v: rc for v, rc in exits.items() if rc != 0 and v not in lost}
    if failed:
        tails = "; ".join(f"{v}: {state['stderr'][v] or rc}" for v, rc in failed.items())
        raise LinkError(f"agents ended with errors: {tails}")
    return fly_result(scenario, rows, work_dir, state, options, fleet, "complete")


def fly_result(
    scenario: Scenario,
    rows: list[tuple[Any, ...]],
    work_dir: Path,
    state: dict[str, Any],
    options: FlyOptions,
    fleet: str,
    status: str,
) -> MavlinkRunResult:
    """The fleet's result from the monitor's rows and each agent's own summary."""
    followers: dict[str, FollowerSummary] = {}
    agents: dict[str, Any] = {}
    for f in scenario.followers:
        path = work_dir / "agents" / f.follower / "summary.json"
        try:
            s = json.loads(path.read_text())
            followers[f.follower] = FollowerSummary(**s["followers"][f.follower])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # that agent did not finish: its rows are in the log
    for v in scenario.vehicles:
        path = work_dir / "agents" / v.id / "summary.json"
        with contextlib.suppress(OSError, ValueError):
            s = json.loads(path.read_text())
            agents[v.id] = {
                "status": s.get("status"),
                "loop": s.get("loop"),
                "zenoh": s.get("zenoh"),
                "cpu_s": s.get("cpu_s"),
                "exit_code": state.get("exit_codes", {}).get(v.id),
            }
    monitor = state.get("monitor")
    # the last tick any vehicle logged (a real-time agent may skip ticks: then some ticks
    # are not complete, but the run went on to this one)
    steps = max(monitor.latest_tick.values(), default=0) if monitor else 0
    extra = {
        "via": "zenoh",
        "fleet": fleet,
        "clock": options.clock,
        "speedup": options.speedup,
        "plant": "realistic" if options.realistic else "ideal",
        "agents": agents,
        "monitor_zenoh": state.get("zenoh", {}),
        "presence": state.get("presence", []),
        "lost_agents": state.get("lost_agents", {}),
    }
    return MavlinkRunResult(scenario, rows, followers, steps, status, extra=extra)


def watch_stdin_then_terminate() -> None:
    """``--control-stdin``: SIGTERM this process when its stdin closes (its parent went
    away or asked it to stop) — the run then ends as on SIGTERM, cleanly."""

    fd = sys.stdin.fileno()

    def watch() -> None:  # the raw descriptor: no buffered reader to lock at shutdown
        with contextlib.suppress(OSError):
            while os.read(fd, 4096):
                pass
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="stdin-watch", daemon=True).start()


__all__: Sequence[str] = [
    "AgentProcess",
    "FlyOptions",
    "Monitor",
    "agent_argv",
    "fleet_name",
    "fly_result",
    "run_fly",
    "watch_stdin_then_terminate",
]
