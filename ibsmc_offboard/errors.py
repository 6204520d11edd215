"""The project's one exception hierarchy.

Every error a user can cause subclasses a built-in and carries a message that is already
one clear line: the CLI prints ``str(err)`` and exits with the code it names.
"""

from __future__ import annotations


class IbsmcError(Exception):
    """Base of every error this project raises on purpose."""

    exit_code = 1


class ConfigError(IbsmcError, ValueError):
    """A config or mission file is unreadable, of the wrong type or holds a bad value.

    The message names the file, the line where known, and the key.
    """

    exit_code = 2

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None,
                 key: str | None = None) -> None:
        self.file = file
        self.line = line
        self.key = key
        where = ""
        if file is not None:
            where = file if line is None else f"{file}:{line}"
        parts = [p for p in (where, key) if p]
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class MissionError(ConfigError):
    """A mission file that must never reach a vehicle."""


class UsageError(IbsmcError, ValueError):
    """A bad command-line value (URL, option) that is not a file's fault."""

    exit_code = 2


class LinkError(IbsmcError, ConnectionError):
    """The MAVLink link could not be opened or was lost."""

    exit_code = 3


class LinkTimeout(LinkError, TimeoutError):
    """Nothing (or not the awaited message) arrived within the time allowed."""


class CommandRejected(IbsmcError, RuntimeError):
    """The vehicle answered a command with a MAV_RESULT other than ACCEPTED."""

    exit_code = 4

    def __init__(self, command: int, result: int, reason: str = "") -> None:
        self.command = command
        self.result = result
        self.reason = reason
        names = {1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                 5: "IN_PROGRESS", 6: "CANCELLED"}
        text = f"command {command} refused: {names.get(result, result)}"
        if reason:
            text += f" ({reason})"
        super().__init__(text)


class FlightAborted(IbsmcError, RuntimeError):
    """The flight ended early: pilot takeover, failsafe, stale telemetry, geofence."""

    exit_code = 5
