"""Error types of the acquisition package (all user-facing: subclasses of ISTError)."""

from ..errors import ISTError


class AcquireError(ISTError):
    """A plan, an axis map or a capture folder is unusable; the message says where and why."""


class GantryError(ISTError):
    """The gantry controller failed: an error reply, an alarm, a timeout or a lost port."""


class GantryTimeout(GantryError):
    """The controller did not answer (or did not reach Idle) in time."""


class GantryDisconnected(GantryError):
    """The serial port went away (cable pulled, device reset, pty closed)."""


class GantryAlarm(GantryError):
    """The controller reported ALARM:N or entered the Alarm state."""


class TriggerError(ISTError):
    """The camera trigger failed, or no new image arrived in the incoming folder."""
