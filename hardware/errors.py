"""Exceptions of the hardware package: one root, messages that say what to do."""


class HardwareError(Exception):
    """Root of every error raised by ``hardware`` and by the drivers built on it."""


class DriverStateError(HardwareError):
    """A driver call was made in a lifecycle state that does not allow it."""


class InvalidCommandError(HardwareError, ValueError):
    """A command is malformed: wrong length, NaN or infinite values, wrong type."""


class DriverNotFoundError(HardwareError, KeyError):
    """No driver is registered under the requested name."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ConnectionLostError(HardwareError):
    """The device stopped answering (timeout, closed port, bus-off)."""


class KinematicsError(HardwareError):
    """Root of the U-HEx kinematics errors."""


class LinkageClosureError(KinematicsError, ValueError):
    """The linkage cannot be assembled (does not close) somewhere in the joint range,
    or is singular there: the dimensions are inconsistent."""


class KinematicsConfigError(KinematicsError, ValueError):
    """A kinematics config is malformed (unknown key, wrong type, bad value)."""


class DeviceFaultError(HardwareError):
    """The device reports a fault of its own (over-current, over-temperature, …)."""
