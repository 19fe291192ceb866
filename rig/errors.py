"""The project's error tree: every error the rig raises on purpose derives from RigError.

Each subclass also inherits the builtin it resembles, so callers can catch either
(``except ValueError`` still catches a bad procedure file).
"""

from __future__ import annotations


class RigError(Exception):
    """Root of every error the rig software raises on purpose."""


class ConfigError(RigError, ValueError):
    """A rig configuration file is missing, malformed, or has a value out of range."""


class ProcedureError(RigError, ValueError):
    """A procedure or campaign file is invalid or would leave the rig's envelope."""


class UsageError(RigError, ValueError):
    """A command was asked for something it cannot do as given: an output directory another run holds,
    a path that is not a directory, conflicting options."""


class TransitionError(RigError, RuntimeError):
    """The supervisor was asked for a state change its transition table does not allow."""


class BackendError(RigError, RuntimeError):
    """A backend (simulator, CAN, serial) failed or could not be reached."""


class TransportError(BackendError, OSError):
    """The link to the hardware (port, bus) does not exist, disappeared, or went bus-off."""


class ProtocolError(BackendError, ValueError):
    """A frame or byte stream did not decode: bad checksum, counter, length or identifier."""


class LogError(RigError, OSError):
    """A test log could not be written or read."""


class LogFormatError(LogError, ValueError):
    """A file is not a rig log, is truncated, or is damaged."""


def field_error(cls: type[RigError], source: str, key: str, value: object, allowed: str) -> RigError:
    """Build the uniform message every input error uses: file, key path, value, allowed range."""
    return cls(f"{source}: {key} = {value!r}: {allowed}")


class OperatorInterrupt(KeyboardInterrupt):
    """Ctrl-C (SIGINT) from the operator, raised by the ``rig`` command's handler: told apart from a
    KeyboardInterrupt a user's procedure raises itself, which is that procedure's failure."""
