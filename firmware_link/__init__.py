"""The wire between the rig and the firmware: message catalogue, framing, links.

Everything that crosses the wire is defined once, in ``catalogue.dbc``.
"""

from firmware_link.catalogue import Catalogue, MessageCodec, load_catalogue
from firmware_link.errors import (
    BandwidthError,
    FramingError,
    LinkClosedError,
    LinkError,
    LinkTimeoutError,
    LinkUrlError,
)
from firmware_link.framing import FrameDecoder, encode_frame
from firmware_link.links import Link, LinkStats, open_link

__all__ = [
    "BandwidthError",
    "Catalogue",
    "FrameDecoder",
    "FramingError",
    "Link",
    "LinkClosedError",
    "LinkError",
    "LinkStats",
    "LinkTimeoutError",
    "LinkUrlError",
    "MessageCodec",
    "encode_frame",
    "load_catalogue",
    "open_link",
]
