"""Mapping a vehicle's clock (``time_boot_ms``) to the local monotonic clock.

Each sample pairs a vehicle time t_v (from the message) with the local receive time t_l.
Transport delay is never negative, so t_l − t_v ≥ offset and the *minimum* of t_l − t_v over
a recent window estimates the offset (plus the smallest transport delay, ~0.1 ms on loopback).
A window (default 10 s) lets the estimate follow slow drift; a backwards jump of the vehicle
clock (a reboot) restarts the estimator.  A SITL running faster than real time has a clock
*rate* ≠ 1: then stamp states with vehicle time (``TimeBase.VEHICLE``) instead.
"""

from __future__ import annotations

import threading
from collections import deque
from enum import Enum


class TimeBase(Enum):
    """Which clock stamps decoded states."""

    LOCAL = "local"  # local time.monotonic() via the offset estimate (default)
    VEHICLE = "vehicle"  # the vehicle's own time since boot, seconds


class ClockSync:
    """Windowed minimum-delay estimate of offset = t_local − t_vehicle (seconds)."""

    def __init__(self, window_s: float = 10.0, reboot_jump_s: float = 1.0) -> None:
        self.window_s = window_s
        self.reboot_jump_s = reboot_jump_s
        # monotone deque of (t_local, t_local - t_vehicle): its head is the window minimum
        self._min: deque[tuple[float, float]] = deque()
        self._last_vehicle_s: float | None = None
        self._lock = threading.Lock()
        self.reboots = 0

    def add(self, vehicle_s: float, local_s: float) -> None:
        """Record one (vehicle time, local receive time) pair."""
        with self._lock:
            if (
                self._last_vehicle_s is not None
                and vehicle_s < self._last_vehicle_s - self.reboot_jump_s
            ):
                self._min.clear()
                self.reboots += 1
            self._last_vehicle_s = vehicle_s
            off = local_s - vehicle_s
            while self._min and self._min[-1][1] >= off:
                self._min.pop()
            self._min.append((local_s, off))
            while self._min and self._min[0][0] < local_s - self.window_s:
                self._min.popleft()

    @property
    def offset_s(self) -> float | None:
        """Current estimate of t_local − t_vehicle (None before the first sample)."""
        with self._lock:
            return self._min[0][1] if self._min else None

    def to_local(self, vehicle_s: float) -> float | None:
        off = self.offset_s
        return None if off is None else vehicle_s + off

    def to_vehicle(self, local_s: float) -> float | None:
        off = self.offset_s
        return None if off is None else local_s - off
