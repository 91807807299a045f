"""The controller contract.

A controller is a class holding only its settings.  Anything it remembers between steps
(a differentiator, an MPC warm start) is an explicit, immutable *memory* value:

    memory = controller.reset()
    result = controller.step(t_s, own, leader, setpoint, memory)   # pure
    memory = result.memory

``step`` has no side effects, so a run can be replayed, a step can be evaluated twice
(e.g. by a supervisor choosing between C2 and C3) and the same object serves any number
of vehicles.  This refines the ``step(t_s, own, leader, setpoint) -> output`` form of the
shared architecture by making the memory explicit (python-control's ``updfcn`` style).

What a controller sees of its leader is fixed by ``leader_input``: C1 and C2 read a full
:class:`~uavform.types.VehicleState` (velocity and acceleration); C3 reads only a
:class:`~uavform.types.Pose` — it cannot see the leader's velocity even by accident.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, ClassVar, Protocol, runtime_checkable

from uavform.types import (
    Pose,
    VehicleState,
    all_finite,
    fill_class,
    require_finite,
    trusted_constructor,
)


class OutputKind(Enum):
    """What a controller's output vector means."""

    # u_k = [V̇_k, ω_k] of the dynamically extended system (4.12): C1, C2, C3
    EXTENDED = "extended"
    # [v, ω] velocities of the unicycle: the MPC family and the Ch. 6 baselines
    VELOCITY = "velocity"


@dataclass(frozen=True, slots=True)
class ExtendedInput:
    """u_k = [V̇_k, ω_k]: speed rate and turn rate, the input of (4.12)/(4.14)."""

    speed_rate_mps2: float
    turn_rate_rad_s: float
    kind: ClassVar[OutputKind] = OutputKind.EXTENDED

    def __post_init__(self) -> None:
        if not all_finite(self.speed_rate_mps2, self.turn_rate_rad_s):
            require_finite(self)

    #: ExtendedInput(speed_rate_mps2, turn_rate_rad_s) unchecked (trusted_constructor)
    _trusted: ClassVar[Callable[..., ExtendedInput]]

    def as_tuple(self) -> tuple[float, float]:
        return (self.speed_rate_mps2, self.turn_rate_rad_s)


@dataclass(frozen=True, slots=True)
class VelocityInput:
    """u = [v, ω]: speed and turn rate commands of a unicycle (2.1)."""

    speed_mps: float
    turn_rate_rad_s: float
    kind: ClassVar[OutputKind] = OutputKind.VELOCITY

    def __post_init__(self) -> None:
        if not all_finite(self.speed_mps, self.turn_rate_rad_s):
            require_finite(self)

    def as_tuple(self) -> tuple[float, float]:
        return (self.speed_mps, self.turn_rate_rad_s)


class Event(Enum):
    """Things a controller did that a user should know about (reported in summaries)."""

    RANGE_GUARD = "range_guard"  # l below l_min: l_min used in g(·) and S (singular at l = 0)
    SPEED_GUARD = "speed_guard"  # |V_k| below v_min: v_min used (g(·) singular at V_k = 0)
    NONFINITE_OUTPUT = "nonfinite_output"  # output replaced by a safe value
    SOLVER_FAILED = "solver_failed"  # MPC: no feasible/converged solution; fallback used
    CONTRACTION_RELAXED = "contraction_relaxed"  # FSC-MPC: constraint (6.15) infeasible
    TERMINAL_MODE = "terminal_mode"  # dual-mode MPC: terminal controller active


class StepInfo(Mapping[str, float]):
    """The diagnostics of one C1-C3 step as a read-only mapping: the class holds the names
    (:meth:`named`), an instance the step's values in that order, and no dict is built
    unless someone asks for one (``dict(info)``) — a step pays for a tuple and a small
    object instead of a dict (issue 11).  Reads, iterates, compares and prints as the dict
    of the same items would (equal to it, too)."""

    __slots__ = ("_values",)
    _names: ClassVar[tuple[str, ...]] = ()
    _index: ClassVar[dict[str, int]] = {}

    @staticmethod
    def named(*names: str) -> type[StepInfo]:
        """The StepInfo type of these names, one per tuple of names (an instance ``i``:
        ``i._values = (...)``, the values in the same order: what
        :func:`~uavform.controllers.feedback_linearization.finish` does)."""
        known = _STEP_INFO_TYPES.get(names)
        if known is not None:
            return known
        index = {n: i for i, n in enumerate(names)}
        if len(index) != len(names):
            raise ValueError(f"repeated names: {names}")
        ns = {"__slots__": (), "_names": names, "_index": index, "__module__": __name__}
        kind = _STEP_INFO_TYPES[names] = type(f"StepInfo[{', '.join(names)}]", (StepInfo,), ns)
        return kind

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its names and values (its type is rebuilt by :meth:`named`)."""
        return (_step_info, (self._names, self._values))

    def __getitem__(self, key: str) -> float:
        return self._values[self._index[key]]  # type: ignore[no-any-return]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, key: object) -> bool:
        return key in self._index

    def __eq__(self, other: object) -> bool:
        if isinstance(other, StepInfo) and other._names == self._names:
            return self._values == other._values  # type: ignore[no-any-return]
        return Mapping.__eq__(self, other)

    __hash__ = None  # type: ignore[assignment]  # as a dict's

    def __repr__(self) -> str:
        return repr(dict(zip(self._names, self._values, strict=True)))


_STEP_INFO_TYPES: dict[tuple[str, ...], type[StepInfo]] = {}


def _step_info(names: tuple[str, ...], values: tuple[float, ...]) -> StepInfo:
    """The StepInfo of ``names`` holding ``values`` (unpickling)."""
    info = StepInfo.named(*names)()
    info._values = values
    return info


@dataclass(frozen=True, slots=True)
class ControllerStep:
    """The result of one ``step``: output, next memory, events and free-form diagnostics
    (``info``: a dict, or for C1-C3 a :class:`StepInfo`)."""

    output: ExtendedInput | VelocityInput
    memory: Any = None
    events: frozenset[Event] = frozenset()
    info: Mapping[str, float] = field(default_factory=dict)
    #: predicted input sequence u(k+1..k+H) as (v, ω) pairs, published to followers
    #: (dual-mode MPC, §5.3 step 2(d)); empty for controllers that do not predict.
    plan: tuple[tuple[float, float], ...] = ()

    #: ControllerStep(output, memory, events, info, plan=()) unchecked (trusted_constructor):
    #: the per-step path of C1-C3
    _trusted: ClassVar[Callable[..., ControllerStep]]


ExtendedInput._trusted = staticmethod(trusted_constructor(ExtendedInput))
ControllerStep._trusted = staticmethod(trusted_constructor(ControllerStep))
# the twins finish() (feedback_linearization) fills inline: the one step path that builds
# both on every call of C1-C3
_ExtendedFill = fill_class(ExtendedInput)
_StepFill = fill_class(ControllerStep)


@dataclass(frozen=True, slots=True)
class LeaderPlan:
    """What a distributed MPC follower sees of its leader: the leader's state and the
    input sequence the leader plans to apply from ``state.t_s`` on, one pair per ``dt_s``
    (§5.3 step 2(d)).  A scripted leader publishes its schedule."""

    state: VehicleState
    inputs: tuple[tuple[float, float], ...]
    dt_s: float


class SettingsController:
    """Base of controllers that hold only settings: ``Controller(settings=None)`` (None =
    the defaults of ``settings_type``) and, unless overridden, ``reset() -> None`` (no
    memory)."""

    settings_type: ClassVar[type]

    def __init__(self, settings: Any = None) -> None:
        self.settings = self.settings_type() if settings is None else settings

    def reset(self) -> Any:
        return None


@runtime_checkable
class Controller(Protocol):
    """The common controller contract (see module docstring)."""

    #: ``VehicleState`` or ``Pose``: the type of the ``leader`` argument of ``step``.
    leader_input: ClassVar[type[VehicleState] | type[Pose]]
    #: what the output vector means.
    output_kind: ClassVar[OutputKind]
    # optional: ``setpoint_input`` (FormationSetpoint or LeaderFrameOffset) — the runner
    # converts the configured set point to it; absent = passed as configured.

    def reset(self) -> Any: ...

    def step(
        self,
        t_s: float,
        own: VehicleState,
        leader: Any,
        setpoint: Any,
        memory: Any,
    ) -> ControllerStep: ...
