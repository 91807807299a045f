"""The uavform exception hierarchy.

Every error a user can cause is a :class:`UavformError`; bad values are also ``ValueError``
so that generic callers can catch them, runtime faults are ``RuntimeError``.
"""

from __future__ import annotations


class UavformError(Exception):
    """Base of every error raised by uavform."""


class InvalidValueError(UavformError, ValueError):
    """A value is outside what is allowed.

    ``field`` names the offending field (a dotted path where known), ``value`` is what was
    given and ``allowed`` says what is accepted.  ``str(err)`` is one line.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field}: got {value!r}; allowed: {allowed}")

    def at(self, prefix: str) -> InvalidValueError:
        """The same error with ``prefix.`` in front of the field name."""
        return type(self)(
            f"{prefix}.{self.field}" if prefix else self.field, self.value, self.allowed
        )


class ConfigError(InvalidValueError):
    """A scenario configuration (file, CLI override) is invalid."""


class FormationGraphError(InvalidValueError):
    """A formation graph is not a forest of single-leader trees over known vehicles."""


class ControllerError(UavformError, RuntimeError):
    """A controller could not produce an output (never raised for singular geometry:
    controllers degrade gracefully there and report the event instead)."""


class LinkError(UavformError, RuntimeError):
    """A transport (MAVLink, Zenoh) failed or timed out."""


class CommandRejectedError(LinkError):
    """An autopilot refused a command (COMMAND_ACK not ACCEPTED): ``command`` is its
    MAV_CMD id (or name), ``result`` the MAV_RESULT."""

    def __init__(self, message: str, command: int | str | None = None, result: int | None = None):
        super().__init__(message)
        self.command = command
        self.result = result
