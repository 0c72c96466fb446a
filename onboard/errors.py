"""Typed exceptions shared by the whole stack.

Every error a user can cause (bad configuration, bad command-line input, a mission that
cannot be flown) derives from :class:`RingRotorError` so that command-line entry points
can turn it into a one-line message and exit code 2.
"""


class RingRotorError(Exception):
    """Base class of all errors raised on purpose by this project."""


class ConfigError(RingRotorError, ValueError):
    """A configuration file or value is invalid. The message names the field."""


class ModelError(RingRotorError, ValueError):
    """A vehicle-model query is outside the model's domain (e.g. size out of range)."""


class LinkError(RingRotorError):
    """A transport link failed (serial, MAVLink, Zenoh)."""


class LinkTimeout(LinkError, TimeoutError):
    """A blocking call on a link did not complete within its timeout."""


class ProtocolError(LinkError):
    """Bytes on a link could not be decoded, or a peer answered with an error."""


class SolverError(RingRotorError):
    """The NMPC solver failed or returned non-finite values."""


class MissionRejected(RingRotorError):
    """A mission failed validation; ``reasons`` lists every problem found."""

    def __init__(self, reasons: list[str]):
        self.reasons = list(reasons)
        super().__init__("; ".join(self.reasons))
