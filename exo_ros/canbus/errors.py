"""Exception tree and fault severity for the CAN layer.

Everything raised by ``exo_ros.canbus`` derives from :class:`CanbusError`, so a node can catch one
type at its boundary. Errors that are also "bad value" errors subclass :class:`ValueError` too, so
generic callers keep working.
"""

from __future__ import annotations

import enum

from exo_ros.errors import ExoError

__all__ = [
    "CanbusError",
    "CodecError",
    "MotorFault",
    "Severity",
    "UnknownModelError",
    "UnknownMotorIdError",
    "UnknownProtocolError",
]


class Severity(enum.IntEnum):
    """How bad a reported motor condition is; ordered, so ``max()`` gives the worst."""

    OK = 0
    WARNING = 1  # keep running, the driver derates (e.g. temperature)
    NONFATAL = 2  # stop pushing: the driver latches zero torque on every motor but keeps
    #               motor mode, so the motor is still read (e.g. under-voltage)
    FATAL = 3  # torque off, explicit recovery needed


class CanbusError(ExoError):
    """Base of every error raised by ``exo_ros.canbus``."""


class CodecError(CanbusError, ValueError):
    """A payload cannot be encoded or decoded (wrong length, NaN, out-of-width integer)."""


class UnknownProtocolError(CanbusError, ValueError):
    """A protocol name from the configuration is not registered or cannot be loaded."""


class UnknownModelError(CanbusError, ValueError):
    """A motor model name is not in the spec registry."""


class UnknownMotorIdError(CanbusError, ValueError):
    """A frame was requested for a motor id the protocol was not configured with."""


class MotorFault(CanbusError):  # noqa: N818 - the name is the project vocabulary
    """A motor reported a fault code; the code travels with the exception.

    Example:
        >>> raise MotorFault(2, 5, "encoder fault")
        Traceback (most recent call last):
        ...
        exo_ros.canbus.errors.MotorFault: motor 2 reported fault code 5 (encoder fault)
    """

    def __init__(self, motor_id: int, code: int, description: str | None = None) -> None:
        self.motor_id = motor_id
        self.code = code
        self.description = description
        text = f"motor {motor_id} reported fault code {code}"
        super().__init__(f"{text} ({description})" if description else text)

    def __reduce__(self) -> tuple[type[MotorFault], tuple[int, int, str | None]]:
        """Keep pickling working despite the custom constructor (multiprocessing, logging)."""
        return (type(self), (self.motor_id, self.code, self.description))
