"""The message catalogue: ``catalogue.dbc`` loaded by cantools, plus fast codecs.

``catalogue.dbc`` is the orthosis's (2 joints), the output of
``firmware_link.devicecat.catalogue_dbc(2)``; :func:`catalogue_for_joints` gives the catalogue
of a device with any joint count of the same hardware class (docs/protocol.md, "Joint count").

cantools is the reference encoder. On the 1 kHz path the rig uses
:class:`MessageCodec`, compiled once from the same DBC signal layout and
tested against cantools (tests/test_catalogue.py); it works on raw
(unscaled) integers, and :meth:`MessageCodec.scale` gives the physical value.

Two signal attributes of the DBC say where an answer of the firmware goes in
the rig's per-tick record (rig/tickpath.py): ``TickField`` names the record
field a signal feeds (``"q_d[0]"``: element 0 of ``q_d``; ``"w"``: a
scalar field), ``TickDefault`` the field's value before the first message
(0 unless given).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import cantools
import cantools.database

from firmware_link.devicecat import DeviceSpec, as_spec, catalogue_dbc, check_joints

DBC_PATH = Path(__file__).with_name("catalogue.dbc")
PROTOCOL_VERSION = 2


@dataclass(frozen=True)
class SignalLayout:
    """Bit position of one little-endian signal."""

    name: str
    start: int
    length: int
    signed: bool
    is_float: bool
    scale: float
    offset: float
    unit: str = ""
    #: DBC attribute TickField: the rig's per-tick record field this signal feeds ("" none)
    tick_field: str = ""
    #: DBC attribute TickDefault: that field's value before the first message
    tick_default: float = 0.0

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


class MessageCodec:
    """Raw-integer encoder/decoder of one catalogue message.

    ``encode(*raw)`` takes the raw signal values in DBC order and returns the
    payload; ``decode(payload)`` returns them as a tuple. Float signals
    (IEEE-754 single) are passed as Python floats. Both functions are
    compiled from the signal layout when the catalogue loads (straight-line
    shifts and masks, the technique of ``collections.namedtuple``): the
    1 kHz path pays no per-signal loop.
    """

    __slots__ = ("decode", "encode", "frame_id", "index", "length", "name", "signals")

    def __init__(self, name: str, frame_id: int, length: int, signals: list[SignalLayout]) -> None:
        self.name = name
        self.frame_id = frame_id
        self.length = length
        self.signals = tuple(signals)
        self.index = {s.name: i for i, s in enumerate(signals)}
        self.encode: Callable[..., bytes] = _compile_encoder(name, length, self.signals)
        self.decode: Callable[[bytes], tuple[float, ...]] = _compile_decoder(self.signals)

    def scale(self, name: str, raw: float) -> float:
        """Physical value of signal ``name`` from its raw value."""
        s = self.signals[self.index[name]]
        return raw * s.scale + s.offset

    def raw(self, name: str, value: float) -> int:
        """Raw integer of signal ``name`` for a physical value (rounded, clamped)."""
        s = self.signals[self.index[name]]
        r = round((value - s.offset) / s.scale)
        if s.signed:
            lo, hi = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
        else:
            lo, hi = 0, s.mask
        return max(lo, min(hi, r))


def _f32_bits(v: float) -> int:
    return int(struct.unpack("<I", struct.pack("<f", v))[0])


def _bits_f32(v: int) -> float:
    return float(struct.unpack("<f", struct.pack("<I", v))[0])


def _compile_encoder(name: str, length: int, signals: tuple[SignalLayout, ...]) -> Callable[..., bytes]:
    args = [f"v{i}" for i in range(len(signals))]
    terms = []
    for i, s in enumerate(signals):
        value = f"_f32_bits(v{i})" if s.is_float else f"int(v{i})"
        terms.append(f"(({value} & {s.mask}) << {s.start})")
    src = (f"def encode({', '.join(args)}):\n"
           f"    return ({' | '.join(terms) or '0'}).to_bytes({length}, 'little')\n")
    ns: dict[str, Any] = {"_f32_bits": _f32_bits}
    exec(src, ns)
    fn: Callable[..., bytes] = ns["encode"]
    fn.__qualname__ = f"{name}.encode"  # a wrong arity says which message
    return fn


#: the names :func:`raw_expression` code needs in its namespace
CODEC_NAMESPACE: dict[str, Any] = {"_bits_f32": _bits_f32, "_from_bytes": int.from_bytes}


def raw_expression(s: SignalLayout, word: str = "a") -> str:
    """Python source of signal ``s``'s raw value from the payload read as one little-endian
    integer ``word`` (``word = _from_bytes(payload, 'little')``; namespace CODEC_NAMESPACE)."""
    field = f"(({word} >> {s.start}) & {s.mask})"
    if s.is_float:
        return f"_bits_f32({field})"
    if s.signed:
        half = 1 << (s.length - 1)
        return f"(({field} ^ {half}) - {half})"  # sign extension
    return field


def _compile_decoder(signals: tuple[SignalLayout, ...]) -> Callable[[bytes], tuple[float, ...]]:
    items = [raw_expression(s) for s in signals]
    src = ("def decode(payload):\n"
           "    a = _from_bytes(payload, 'little')\n"
           f"    return ({', '.join(items)}{',' if len(items) == 1 else ''})\n")
    ns: dict[str, Any] = dict(CODEC_NAMESPACE)
    exec(src, ns)
    fn: Callable[[bytes], tuple[float, ...]] = ns["decode"]
    return fn


class Catalogue:
    """Every message of the DBC, by name and by id; ``senders`` names each message's sender node
    (``RIG`` or ``FW``)."""

    def __init__(self, db: cantools.database.can.Database) -> None:
        self.db = db
        self.by_name: dict[str, MessageCodec] = {}
        self.by_id: dict[int, MessageCodec] = {}
        self.senders: dict[str, tuple[str, ...]] = {m.name: tuple(m.senders) for m in db.messages}
        for m in db.messages:
            layout = []
            for s in m.signals:
                if s.byte_order != "little_endian":
                    raise ValueError(f"{m.name}.{s.name}: only little-endian signals are supported")
                attrs = s.dbc.attributes if s.dbc is not None else {}
                field = attrs.get("TickField")
                default = attrs.get("TickDefault")
                layout.append(
                    SignalLayout(
                        s.name, s.start, s.length, s.is_signed, s.is_float, float(s.scale), float(s.offset),
                        s.unit or "", str(field.value) if field is not None else "",
                        float(default.value) if default is not None else 0.0,
                    )
                )
            codec = MessageCodec(m.name, m.frame_id, m.length, layout)
            self.by_name[m.name] = codec
            self.by_id[m.frame_id] = codec

    @property
    def n_joints(self) -> int:
        """Joints of the device this catalogue is for: SENSOR's potentiometer signals."""
        return sum(1 for s in self.by_name["SENSOR"].signals if s.name.startswith("adc_pot"))

    def __getitem__(self, name: str) -> MessageCodec:
        return self.by_name[name]

    @property
    def lengths(self) -> dict[int, int]:
        return {i: c.length for i, c in self.by_id.items()}

    def choices(self, message: str, signal: str) -> dict[str, int]:
        """Named values of a signal (DBC VAL_), name -> number."""
        sig = self.db.get_message_by_name(message).get_signal_by_name(signal)
        return {str(v): int(k) for k, v in (sig.choices or {}).items()}

    def encode_physical(self, message: str, values: dict[str, Any]) -> bytes:
        """Encode physical values through cantools (handshake path, not the hot path)."""
        return bytes(self.db.get_message_by_name(message).encode(values))

    def decode_physical(self, message_id: int, payload: bytes) -> dict[str, Any]:
        decoded = self.db.decode_message(message_id, payload, decode_choices=False)
        assert isinstance(decoded, dict)
        return dict(decoded)


@cache
def load_catalogue(path: Path = DBC_PATH) -> Catalogue:
    """Load (once) and check the catalogue."""
    return Catalogue(cantools.database.load_file(str(path), strict=True))  # type: ignore[arg-type]


@cache
def catalogue_for_joints(n_joints: int) -> Catalogue:
    """The catalogue (loaded once) of a device with ``n_joints`` joints of the orthosis's hardware
    class, generated by firmware_link.devicecat; 2 is :func:`load_catalogue`'s, catalogue.dbc.
    ValueError (one line, naming the limit) for a count the catalogue cannot carry."""
    n = check_joints(n_joints)
    if n == 2:
        return load_catalogue()
    return Catalogue(cantools.database.load_string(catalogue_dbc(n), database_format="dbc", strict=True))  # type: ignore[arg-type]


@cache
def catalogue_for(spec: DeviceSpec | int) -> Catalogue:
    """The catalogue (loaded once) of a device described by a
    :class:`firmware_link.devicecat.DeviceSpec` (an int: that many joints of the orthosis's class);
    a plain spec (all "pwm", no extras) is :func:`catalogue_for_joints`'s."""
    spec = as_spec(spec)
    if spec.plain:
        return catalogue_for_joints(spec.n_joints)
    return Catalogue(cantools.database.load_string(catalogue_dbc(spec), database_format="dbc", strict=True))  # type: ignore[arg-type]
