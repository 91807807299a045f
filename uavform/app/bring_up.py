"""Bringing MAVLink vehicles to their hold mode before a run's t = 0: spawned SITLs
(already airborne, told to hold) and external / ArduPilot SITL vehicles (from the ground:
pre-arm, arm, take-off, GUIDED — in parallel, one thread each)."""

from __future__ import annotations

import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from uavform.app.agent import segment_at
from uavform.app.ardupilot_sitl import ArdupilotProcess
from uavform.app.mavlink_clocks import LinkedVehicle
from uavform.errors import LinkError, UavformError
from uavform.scenario import VehicleSpec
from uavform.types import HoldCommand, VehicleKind


def bring_up_spawned(lvs: list[LinkedVehicle], deadline: float) -> None:
    """Connect to the spawned vehicles (airborne in GUIDED) in parallel: they fly from the
    moment they start, so the time to the first tick is the initial-state error."""
    errors: dict[str, BaseException] = {}

    def one(lv: LinkedVehicle) -> None:
        lv.adapter.add_state_listener(lv.on_state)
        try:
            # ask for a HEARTBEAT now (MAV_CMD_REQUEST_MESSAGE) instead of waiting up to a
            # vehicle second for the scheduled one
            lv.adapter.link.start()
            lv.adapter.link.command_long(mav.MAV_CMD_REQUEST_MESSAGE, 0.0, wait=False)
            lv.adapter.bring_up(
                first_command(lv.spec), timeout_s=max(1.0, deadline - time.monotonic())
            )
        except BaseException as e:  # reported below, naming the vehicle
            errors[lv.spec.id] = e

    threads = [threading.Thread(target=one, args=(lv,), daemon=True) for lv in lvs]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for lv in lvs:
        e = errors.get(lv.spec.id)
        if e is not None:
            why = lv.process.died() if lv.process is not None else None
            raise LinkError(f"vehicle {lv.spec.id}: {why or e}") from e


def bring_up_external(
    bring: list[tuple[LinkedVehicle, str, float]],
    timeout_s: float,
    processes: list[ArdupilotProcess] = (),  # type: ignore[assignment]
) -> None:
    """Bring every external / ArduPilot vehicle to its hold mode at once (a thread each;
    a real ArduPlane takes tens of seconds to take off): returns when all are up, raises
    the first failure (naming the vehicle; a dead SITL process says why)."""
    errors: dict[str, BaseException] = {}

    def up(lv: LinkedVehicle, url: str, takeoff_alt_m: float) -> None:
        lv.adapter.add_state_listener(lv.on_state)
        t_up = time.monotonic()
        try:
            lv.adapter.bring_up(
                bring_up_command(lv.spec), takeoff_alt_m=takeoff_alt_m, timeout_s=timeout_s
            )
            lv.extra["bring_up_s"] = round(time.monotonic() - t_up, 3)
        except BaseException as e:
            errors[lv.spec.id] = e

    threads = [
        threading.Thread(target=up, args=b, name=f"bring-up {b[0].spec.id}", daemon=True)
        for b in bring
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for lv, url, _ in bring:
        e = errors.get(lv.spec.id)
        if e is None:
            continue
        why = next((d for p in processes if p.vid == lv.spec.id and (d := p.died())), None)
        if isinstance(e, UavformError) or why:
            raise LinkError(f"vehicle {lv.spec.id} ({url}): bring-up failed: {why or e}") from e
        raise e


def bring_up_command(v: VehicleSpec) -> HoldCommand:
    """The hold command a vehicle brought up from the ground is given until the run's
    t = 0: a plane its first command (it must fly); a ground vehicle stands still (speed 0
    within its limits) — else the first one in GUIDED drives off on its schedule while the
    others still arm, and the run starts from wherever it got to (a real ArduRover leader
    was 7.6 m down its track at t = 0, 1 s ahead of its follower)."""
    cmd = first_command(v)
    if v.kind is VehicleKind.FIXED_WING:
        return cmd
    lim = v.limits
    return HoldCommand(min(max(0.0, lim.min_speed_mps), lim.max_speed_mps), 0.0, cmd.alt_m)


def first_command(v: VehicleSpec) -> HoldCommand:
    lim = v.limits
    seg = segment_at(v.schedule, 0.0)
    i = v.initial
    if seg is not None:
        alt = seg.alt_m if seg.alt_m is not None else i.alt_m
        speed, turn = seg.speed_mps, seg.turn_rate_rad_s
    else:
        alt, speed, turn = i.alt_m, i.speed_mps, i.turn_rate_rad_s
    speed = min(max(speed, lim.min_speed_mps), lim.max_speed_mps)
    return HoldCommand(speed, turn, alt)
