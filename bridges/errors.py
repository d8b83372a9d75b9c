"""The root of idhil's exceptions, and the one exception family of the bridges: every bridge
failure names the URL or device and says what went wrong.

The root lives here because bridges/ is the one package of ours that every other may import
but ilc (which imports only numpy/scipy: its MetricError is turned into a CampaignError where a
campaign computes the metric). A `UserError` is bad input: the command line prints its message
as one line and exits with status 2.
"""

from __future__ import annotations


class IdhilError(Exception):
    """Base of every exception idhil raises on purpose."""


class UserError(IdhilError):
    """Bad input (a file, a config value, an option, a campaign folder): its message is the
    one line `idhil` prints before exiting with status 2."""


class BridgeError(IdhilError):
    """Base of every error raised by `bridges`. `where` is the URL or device name."""

    def __init__(self, where: str, problem: str) -> None:
        super().__init__(f"{where}: {problem}")
        self.where = where
        self.problem = problem


class UrlError(BridgeError):
    """A URL that names no known transport or has a malformed part."""


class ConnectError(BridgeError):
    """A link could not be opened (refused, unreachable, no such device)."""


class LinkTimeout(BridgeError):
    """A read or an exchange did not complete within its timeout."""


class LinkDown(BridgeError):
    """The link closed or failed while in use."""


class FrameError(BridgeError):
    """A frame or line that does not decode: garbled, truncated, wrong length, checksum or
    counter."""


class DeviceRefused(BridgeError):
    """The device answered, but refused the command (AK error status, SCPI error, CAN
    status flag)."""


class LimitError(BridgeError):
    """A set point a driver will not send (not a finite number), or a device limit that was
    configured inconsistently."""


class DriverFaulted(BridgeError):
    """The driver latched a fault and went to its safe state; it sends nothing until reset."""


class BridgeConfigError(BridgeError):
    """A driver or codec configured inconsistently (a code in the wrong group, limits that
    exclude zero, ...)."""


class ProtectionTrip(BridgeError):
    """A reading outside the device's protection limits (e.g. cycler voltage beyond its
    0-60 V range): the driver treats it as a fault."""
