"""Formation and tracking controllers.

Every controller follows one contract (:class:`uavform.controllers.base.Controller`):
``reset() -> memory`` and a pure ``step(t_s, own, leader, setpoint, memory) -> ControllerStep``.
"""
