"""Controller names used by configs → (controller class, settings class).

Modules are imported on first use, so a controller family's dependencies load only when
a scenario asks for it.
"""

from __future__ import annotations

import importlib
from typing import Any

from uavform.errors import ConfigError

#: name → (module, controller class, settings class, one-line description)
_REGISTRY: dict[str, tuple[str, str, str, str]] = {
    "C1": (
        "uavform.controllers.feedback_linearization",
        "FeedbackLinearizationController",
        "FeedbackLinearizationSettings",
        "feedback linearization (4.15)",
    ),
    "C2": (
        "uavform.controllers.sliding_mode",
        "SlidingModeController",
        "SlidingModeSettings",
        "sliding mode (4.24); needs leader velocity and acceleration",
    ),
    "C3": (
        "uavform.controllers.robust",
        "RobustController",
        "RobustSettings",
        "robust (4.30)/(5.11); needs only the leader's pose",
    ),
    "SBC": (
        "uavform.controllers.sbc",
        "SBCController",
        "SBCSettings",
        "separation-bearing controller (5.9)-(5.10); needs leader velocity, forward only",
    ),
    "DMPC": (
        "uavform.controllers.dual_mode_mpc",
        "DualModeMPC",
        "DualModeSettings",
        "dual-mode MPC (§5.3) with SBC or robust terminal controller",
    ),
    "KANAYAMA": (
        "uavform.controllers.tracking",
        "KanayamaController",
        "KanayamaSettings",
        "Kanayama tracking controller (6.21)",
    ),
    "SAMSON": (
        "uavform.controllers.tracking",
        "SamsonController",
        "SamsonSettings",
        "Samson tracking controller (6.22)",
    ),
    "AICARDI": (
        "uavform.controllers.tracking",
        "AicardiController",
        "AicardiSettings",
        "Aicardi point stabilization in polar coordinates (6.23)",
    ),
    "FSC_MPC": (
        "uavform.controllers.fsc_mpc",
        "FscMpcController",
        "FscMpcSettings",
        "first-state contractive MPC (6.15); tracking, stabilization, formations (7.1)",
    ),
}


def register(name: str, module: str, cls: str, settings_cls: str, description: str) -> None:
    _REGISTRY[name] = (module, cls, settings_cls, description)


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def describe(name: str) -> str:
    return _REGISTRY[name][3]


def lookup(name: str, field: str = "controller.type") -> tuple[type, type]:
    """(controller class, settings class) for a registry name."""
    if name not in _REGISTRY:
        raise ConfigError(field, name, f"one of {sorted(_REGISTRY)}")
    module, cls, settings_cls, _ = _REGISTRY[name]
    mod = importlib.import_module(module)
    return getattr(mod, cls), getattr(mod, settings_cls)


def build(name: str, settings: Any) -> Any:
    cls, _ = lookup(name)
    return cls(settings)
