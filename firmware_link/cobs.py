"""Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999).

The encoded form contains no 0x00 byte, so 0x00 can delimit frames.
"""

from firmware_link.errors import FramingError


def cobs_encode(data: bytes) -> bytes:
    """Encode ``data``; the result has no zero byte and no delimiter."""
    out = bytearray()
    for block in data.split(b"\x00"):
        while len(block) >= 254:
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes:
    """Decode one COBS block (without its delimiter); raise FramingError on bad input."""
    out = bytearray()
    i = 0
    n = len(enc)
    while i < n:
        code = enc[i]
        if code == 0 or i + code > n:
            raise FramingError(f"bad COBS code {code} at offset {i} of {n}")
        out += enc[i + 1 : i + code]
        i += code
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)
