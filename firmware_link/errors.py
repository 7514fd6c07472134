"""One exception tree for the wire (python-can style)."""


class LinkError(Exception):
    """Base of every error raised by ``firmware_link``."""


class LinkUrlError(LinkError, ValueError):
    """A link URL that does not fit its grammar."""


class BandwidthError(LinkError, ValueError):
    """A link configuration that cannot carry the tick rate."""


class LinkTimeoutError(LinkError, TimeoutError):
    """Nothing arrived within the timeout."""


class LinkClosedError(LinkError):
    """The other end closed the link (for a pty: the firmware exited)."""


class FramingError(LinkError, ValueError):
    """A frame that cannot be decoded (bad COBS, CRC or length)."""
