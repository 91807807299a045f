"""Faults injected on a received link, for trials and tests: drop a fraction of a vehicle's
states, delay them, cut the link for an interval — applied where the states are received
(:class:`~bridges.zenoh.bus.FleetBus`), by the states' fleet time, so a stepped fleet sees
the same faults on every run (the drops come from a seeded generator).

Spec (CLI ``--link-fault``, config): comma-separated ``key=value`` —
``drop=FRACTION``, ``delay=SECONDS``, ``from=T``, ``to=T`` (the window of drop and delay,
fleet seconds; default the whole run), ``cut=T1-T2`` (no state at all; repeatable as
``cut=10-20;40-45``), ``seed=N``.  Example: ``drop=0.5,delay=0.2,from=60,to=90``.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from uavform.errors import InvalidValueError


@dataclass(frozen=True)
class LinkFault:
    drop: float = 0.0
    delay_s: float = 0.0
    from_s: float = 0.0
    to_s: float = math.inf
    cuts: tuple[tuple[float, float], ...] = ()
    seed: int = 1

    def __post_init__(self) -> None:
        if not (0.0 <= self.drop <= 1.0):
            raise InvalidValueError("link-fault.drop", self.drop, "a fraction in [0, 1]")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 60.0):
            raise InvalidValueError("link-fault.delay", self.delay_s, "seconds in [0, 60]")
        if not (self.from_s <= self.to_s) or math.isnan(self.from_s):
            raise InvalidValueError("link-fault.from", self.from_s, f"<= to ({self.to_s})")
        for a, b in self.cuts:
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise InvalidValueError("link-fault.cut", f"{a}-{b}", "T1-T2 with T1 < T2")

    @classmethod
    def parse(cls, spec: str) -> LinkFault:
        """From the ``key=value,...`` spec of the module docstring."""
        kw: dict[str, object] = {}
        names = {"drop": "drop", "delay": "delay_s", "from": "from_s", "to": "to_s",
                 "seed": "seed"}  # fmt: skip
        for part in filter(None, (p.strip() for p in spec.split(","))):
            key, eq, value = part.partition("=")
            key = key.strip()
            if not eq or key not in (*names, "cut"):
                raise InvalidValueError(
                    "--link-fault", part, "drop=F, delay=S, from=T, to=T, cut=T1-T2, seed=N"
                )
            try:
                if key == "cut":
                    cuts = []
                    for rng in value.split(";"):
                        a, _, b = rng.partition("-")
                        cuts.append((float(a), float(b)))
                    kw["cuts"] = tuple(cuts)
                elif key == "seed":
                    kw["seed"] = int(value)
                else:
                    kw[names[key]] = float(value)
            except ValueError:
                raise InvalidValueError(f"--link-fault.{key}", value, "a number") from None
        return cls(**kw)  # type: ignore[arg-type]

    def rng(self) -> random.Random:
        return random.Random(self.seed)

    def cut_at(self, t_s: float) -> bool:
        return any(a <= t_s < b for a, b in self.cuts)

    def active(self, t_s: float) -> bool:
        """Whether drop and delay apply to a state stamped ``t_s``."""
        return self.from_s <= t_s < self.to_s


__all__ = ["LinkFault"]
