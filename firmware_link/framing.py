"""Serial framing: ``COBS(id || payload || CRC-16) 0x00`` (docs/protocol.md).

The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over id || payload,
sent low byte first; ``binascii.crc_hqx`` computes it in C.
"""

from __future__ import annotations

from binascii import crc_hqx
from collections.abc import Mapping

from firmware_link.cobs import cobs_decode, cobs_encode
from firmware_link.errors import FramingError

#: the payload limit of a catalogue whose messages are at most 16 bytes (the orthosis's, and any
#: device up to 4 joints); a device with more joints has longer messages and the decoder takes
#: the next limit, PAYLOAD_LIMITS[-1] (firmware_link/devicecat.py, docs/protocol.md "Joint count")
MAX_PAYLOAD = 16
PAYLOAD_LIMITS = (16, 32)
#: id of the marker that ``FrameDecoder.feed`` puts where it dropped a bad frame
BAD_FRAME = -1


def encoded_limit(max_payload: int) -> int:
    """id + payload + CRC + COBS code bytes + delimiter, for payloads up to ``max_payload``."""
    return 1 + max_payload + 2 + 2 + 1


def payload_limit(longest: int) -> int:
    """The framing's payload limit for a catalogue whose longest message is ``longest`` bytes."""
    for limit in PAYLOAD_LIMITS:
        if longest <= limit:
            return limit
    raise ValueError(f"a message of {longest} bytes exceeds the framing's limit of {PAYLOAD_LIMITS[-1]}")


MAX_ENCODED = encoded_limit(MAX_PAYLOAD)


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return crc_hqx(data, 0xFFFF)


def encode_frame(msg_id: int, payload: bytes) -> bytes:
    """One framed message, delimiter included."""
    if not 0 <= msg_id <= 0xFF:
        raise ValueError(f"message id {msg_id:#x} does not fit the serial id byte (0..0xff)")
    if len(payload) > PAYLOAD_LIMITS[-1]:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {PAYLOAD_LIMITS[-1]}")
    raw = bytes((msg_id,)) + payload
    return cobs_encode(raw + crc_hqx(raw, 0xFFFF).to_bytes(2, "little")) + b"\x00"


def decode_frame(block: bytes) -> tuple[int, bytes]:
    """Decode one block between delimiters into (id, payload)."""
    raw = cobs_decode(block)
    if len(raw) < 3:
        raise FramingError(f"frame of {len(raw)} bytes is shorter than id + CRC")
    if crc_hqx(raw[:-2], 0xFFFF) != int.from_bytes(raw[-2:], "little"):
        raise FramingError("CRC mismatch")
    return raw[0], raw[1:-2]


class FrameDecoder:
    """Stream decoder: feed bytes, get messages; garbage is counted and skipped.

    Parameters
    ----------
    lengths
        Expected payload length per message id (from the catalogue). A frame
        with an unknown id or a wrong length is counted and dropped. The longest
        sets the overlong-run limit ``max_encoded``: ``MAX_ENCODED`` for
        messages up to ``MAX_PAYLOAD`` bytes (:func:`payload_limit`).
    """

    __slots__ = (
        "_buf",
        "_lengths",
        "_skip",
        "cobs_errors",
        "crc_errors",
        "frames",
        "length_errors",
        "length_errors_by_id",
        "max_encoded",
        "overflows",
        "unknown_ids",
    )

    def __init__(self, lengths: Mapping[int, int]) -> None:
        self._lengths = dict(lengths)
        self.max_encoded = encoded_limit(payload_limit(max(self._lengths.values(), default=0)))
        self._buf = b""
        #: inside an overlong run (already counted): drop bytes up to the next delimiter
        self._skip = False
        self.frames = 0
        self.crc_errors = 0
        self.cobs_errors = 0
        self.length_errors = 0
        #: wrong-length frames per message id, so that a report can name the message
        self.length_errors_by_id: dict[int, int] = {}
        self.unknown_ids = 0
        self.overflows = 0

    @property
    def bad_frames(self) -> int:
        """Every frame that was dropped, whatever the reason."""
        return (
            self.crc_errors + self.cobs_errors + self.length_errors + self.unknown_ids + self.overflows
        )

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Consume ``data``; return the complete messages in stream order.

        Each frame that had to be dropped leaves a ``(BAD_FRAME, b"")``
        marker in its place, so that a consumer can count bad frames at
        their position in the stream (deterministically), not when they
        happened to be read.

        The result depends only on the bytes, not on how they are split into
        calls (docs/protocol.md, noise): every non-empty run between two 0x00
        is one frame, good or bad; a run longer than ``max_encoded`` is one bad
        frame, counted when its byte ``max_encoded + 1`` arrives, and the bytes
        up to the next 0x00 belong to it.
        """
        if self._skip:
            end = data.find(0)
            if end < 0:
                return []
            data = data[end + 1 :]
            self._skip = False
        parts = (self._buf + data if self._buf else data).split(b"\x00")
        tail = parts.pop()
        out: list[tuple[int, bytes]] = []
        bad = (BAD_FRAME, b"")
        lengths = self._lengths
        max_encoded = self.max_encoded
        for block in parts:
            if not block:
                continue
            n = len(block)
            if n > max_encoded:
                self.overflows += 1
                out.append(bad)
                continue
            # cobs_decode for a block shorter than 254 bytes without a zero (what split leaves):
            # the frame is the block after its first code byte, each later code byte a zero
            raw = bytearray(block)
            i = block[0]
            while i < n:
                raw[i] = 0
                i += block[i]
            if i > n:  # a code byte points past the block
                self.cobs_errors += 1
                out.append(bad)
                continue
            if n < 4 or crc_hqx(raw[1:-2], 0xFFFF) != raw[-2] | (raw[-1] << 8):
                self.crc_errors += 1
                out.append(bad)
                continue
            msg_id = raw[1]
            want = lengths.get(msg_id)
            if want is None:
                self.unknown_ids += 1
                out.append(bad)
                continue
            if n - 4 != want:
                self.length_errors += 1
                self.length_errors_by_id[msg_id] = self.length_errors_by_id.get(msg_id, 0) + 1
                out.append(bad)
                continue
            self.frames += 1
            out.append((msg_id, bytes(raw[2:-2])))
        if len(tail) > max_encoded:
            # no delimiter in sight: one bad frame, the rest of the run is skipped
            self.overflows += 1
            out.append(bad)
            self._skip = True
            tail = b""
        self._buf = tail
        return out
