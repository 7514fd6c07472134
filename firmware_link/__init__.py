"""The wire between the rig and the firmware: message catalogue, framing, links.

Everything that crosses the wire is defined once, in ``catalogue.dbc`` (the orthosis's 2 joints),
generated with the catalogue of any joint count by ``firmware_link.devicecat``.
"""

from firmware_link.catalogue import (
    Catalogue,
    MessageCodec,
    catalogue_for,
    catalogue_for_joints,
    load_catalogue,
)
from firmware_link.devicecat import DeviceSpec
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
    "DeviceSpec",
    "FrameDecoder",
    "FramingError",
    "Link",
    "LinkClosedError",
    "LinkError",
    "LinkStats",
    "LinkTimeoutError",
    "LinkUrlError",
    "MessageCodec",
    "catalogue_for",
    "catalogue_for_joints",
    "encode_frame",
    "load_catalogue",
    "open_link",
]
