"""The catalogue's messages on CAN, through python-can.

URL grammar:

``can``
    SLCAN (Lawicel) on a pty pair made by the rig, for the native firmware
    (this kernel has no SocketCAN); python-can's ``slcan`` interface opens one
    end, the firmware (``--protocol slcan``) gets the other.
``can://slcan/DEVICE?bitrate=1000000``
    a USB-CAN adapter speaking SLCAN.
``can://socketcan/IFACE``, ``can://virtual/CHANNEL``
    SocketCAN on a Linux bench; python-can's in-process virtual bus.

Every message is a classic data frame with the DBC's id and length. Inside
the rig a frame travels as its Lawicel text line (``tIIIL<hex>\\r``), so that
the link-level faults of rig/faults.py (corrupt, duplicate, delay, …) act on
CAN as they do on serial; a line that no longer parses is discarded, as a
CRC error would be on a bus. Bus load is counted from each frame's bit length
with worst-case stuffing.
"""

from __future__ import annotations

import contextlib
import os
import re
from binascii import unhexlify
from typing import Any
from urllib.parse import parse_qsl, urlsplit

from firmware_link.catalogue import Catalogue, load_catalogue
from firmware_link.errors import BandwidthError, LinkClosedError, LinkError, LinkUrlError
from firmware_link.links import MAX_UTILISATION, UPLINK_MESSAGES, Link, LinkStats, Message, PtyEnd

DEFAULT_BITRATE = 1_000_000
#: more bytes than any Lawicel line holds (t + 3 + 1 + 16 + CR = 22) by far, with no CR: babble
MAX_LINE_BYTES = 4096


def frame_bits(dlc: int) -> int:
    """Bits of a classic CAN frame with an 11-bit id and ``dlc`` data bytes, worst-case
    stuffing: 34 + 8 dlc stuffable bits (SOF to CRC), one stuff bit per 4 after the
    first, plus CRC delimiter, ACK, EOF and the 3-bit intermission."""
    stuffable = 34 + 8 * dlc
    return stuffable + (stuffable - 1) // 4 + 13


#: frame_bits by payload length, for the 1 kHz path (classic 0-8, a Lawicel digit up to 9, FD up to 64)
FRAME_BITS = tuple(frame_bits(n) for n in range(65))


#: classic CAN's data field (bytes); CAN FD (up to 64) is not implemented
CLASSIC_MAX_DLC = 8


def check_classic_can(catalogue: Catalogue) -> None:
    """Refuse a catalogue with a message longer than a classic CAN frame carries (a device with
    more joints than the orthosis: docs/protocol.md, "Joint count"), in one line naming it."""
    long = [(c.name, c.length) for c in catalogue.by_id.values() if c.length > CLASSIC_MAX_DLC]
    if long:
        which = ", ".join(f"{name} ({n} bytes)" for name, n in long)
        raise LinkError(f"classic CAN carries at most {CLASSIC_MAX_DLC} data bytes and the catalogue's "
                        f"{which} do not fit (CAN FD is not supported): use a serial link for "
                        f"{catalogue.n_joints} joints")


def check_can_budget(bitrate: int, tick_rate_hz: int, control_period_ticks: int, catalogue: Catalogue,
                     telemetry_level: int = 0) -> dict[str, float]:
    """Bus load of one SENSOR per tick and the uplink per control step; refused above 90 %."""
    down = frame_bits(catalogue["SENSOR"].length) * tick_rate_hz
    uplink = UPLINK_MESSAGES[telemetry_level]
    up = sum(frame_bits(catalogue[n].length) for n in uplink) * tick_rate_hz / control_period_ticks
    load = (down + up) / bitrate
    if load > MAX_UTILISATION:
        raise BandwidthError(
            f"CAN at {bitrate} bit/s cannot carry {tick_rate_hz} Hz: SENSOR ({frame_bits(8)} bits with "
            f"worst-case stuffing) every tick and {' + '.join(uplink)} every {control_period_ticks} tick(s) "
            f"make {down + up:.0f} bit/s, {100 * load:.0f} % of the bus (limit "
            f"{100 * MAX_UTILISATION:.0f} %); use a longer control period or telemetry level 0")
    return {"bus_load": load, "bits_per_s": down + up}


def slcan_line(msg_id: int, payload: bytes) -> bytes:
    return f"t{msg_id:03X}{len(payload):d}{payload.hex().upper()}\r".encode()


#: an adapter's acknowledgment of a command (an empty line) or of a sent frame (z, Z)
ACKS = (b"", b"z", b"Z")


def parse_lines(blob: bytes, skip: tuple[bytes, ...] = (b"",)) -> tuple[list[Message], int]:
    """Lawicel data-frame lines -> (messages, lines that did not parse); lines in ``skip`` are
    neither (ACKS, for what an adapter sends back)."""
    out: list[Message] = []
    bad = 0
    for line in blob.split(b"\r"):
        if line in skip:
            continue
        try:
            text = line.decode("ascii")
            if text[0] != "t":
                raise ValueError
            dlc = int(text[4])
            if len(text) != 5 + 2 * dlc:
                raise ValueError
            out.append((int(text[1:4], 16), bytes.fromhex(text[5:])))
        except (ValueError, IndexError, UnicodeDecodeError):
            bad += 1
    return out, bad


#: a run of canonical Lawicel data-frame lines, as slcan_line writes them: t, 3 upper-case hex
#: digits of id, the length digit 0-8 and exactly that many upper-case hex bytes, CR
_CANONICAL = re.compile(
    b"(?:t[0-9A-F]{3}(?:" + b"|".join(b"%d(?:[0-9A-F]{%d})" % (n, 2 * n) for n in range(9)) + b")\r)+")


def _parse(blob: bytes, skip: tuple[bytes, ...]) -> tuple[list[Message], int, bool]:
    """parse_lines, and whether ``blob`` was canonical lines only (then it is what slcan_line
    writes for its messages, byte for byte). Canonical blobs, the 1 kHz case, skip the
    per-line checks; anything else goes through parse_lines' rules."""
    if b"" in skip and _CANONICAL.fullmatch(blob) is not None:
        return [(int(line[1:4], 16), unhexlify(line[5:])) for line in blob[:-1].split(b"\r")], 0, True
    out, bad = parse_lines(blob, skip)
    return out, bad, False


def parse_slcan(blob: bytes, skip: tuple[bytes, ...] = (b"",)) -> tuple[list[Message], int]:
    """parse_lines with a fast path for canonical lines (the same result: tests/test_can.py)."""
    out, bad, _ = _parse(blob, skip)
    return out, bad


#: the channel name in the candump log
LOG_CHANNEL = "can0"
#: logged sends and receives held before they are formatted and written together: at one send
#: and one receive a tick, 64 ticks, some 256 lines (10 KB; the text file's own buffer is 8 KiB)
LOG_BATCH = 128
#: "IDX#" of the candump log by id, for every id a Lawicel line can carry
_LOG_IDS = tuple(f"{i:03X}#" for i in range(0x1000))


class CanStats(LinkStats):
    __slots__ = ("bitrate", "bits", "discarded", "sim_seconds")

    def __init__(self, bitrate: int) -> None:
        super().__init__(None)
        self.bitrate = bitrate
        self.bits = 0
        self.discarded = 0
        #: simulated time the traffic took (set by the rig after a run) -> bus load
        self.sim_seconds = 0.0

    @property
    def bad_frames(self) -> int:
        return self.discarded

    def as_dict(self) -> dict[str, Any]:
        d = super().as_dict()
        d.update(bits=self.bits, discarded=self.discarded, bad_frames=self.discarded, bitrate=self.bitrate,
                 bus_load=(self.bits / (self.sim_seconds * self.bitrate) if self.sim_seconds else None))
        return d


class CanLink(Link):
    """A python-can bus carrying the catalogue."""

    def __init__(self, bus: Any, url: str, bitrate: int, catalogue: Catalogue | None = None) -> None:
        super().__init__(catalogue)
        check_classic_can(self.catalogue)
        self.bus = bus
        self.url = url
        self.bitrate = bitrate
        self._stats = CanStats(bitrate)
        self._lengths = self.catalogue.lengths
        #: simulated time (s) stamped on logged frames; the loop sets it every tick
        self.now = 0.0
        self._log: Any = None
        #: the newest line encode() made and its message: the 1 kHz SENSOR, unparsed
        self._encoded: tuple[bytes, list[Message]] = (b"", [])

    def start_log(self, path: str) -> None:
        """Log every frame, both ways, in candump -L format (python-can's CanutilsLogWriter),
        stamped with simulated time: python-can's readers and cantools' decoders read it."""
        import can

        self._log = can.io.CanutilsLogWriter(path, channel=LOG_CHANNEL)
        self._log_pending: list[tuple[float, bool, list[Message]]] = []

    def _log_frames(self, frames: list[Message], rx: bool) -> None:
        """Log these frames at ``now``; held, and written LOG_BATCH calls at a time."""
        pending = self._log_pending
        pending.append((self.now, rx, frames))
        if len(pending) >= LOG_BATCH:
            self._flush_log()

    def _flush_log(self) -> None:
        """Write the held frames: the lines CanutilsLogWriter.on_message_received writes for
        classic data frames (its timestamp rule included), without a can.Message per frame
        and in one write (tests/test_can.py compares the bytes). python-can's way, a can.Message
        and on_message_received per frame, took 19 % of a profiled CAN loop (cProfile)."""
        pending = self._log_pending
        if not pending:
            return
        log = self._log
        last = log.last_timestamp
        ids = _LOG_IDS
        lines: list[str] = []
        line = lines.append
        stamp: float | None = None
        head = ""
        for ts, rx, frames in pending:
            if last is None:
                last = log.last_timestamp = ts or 0.0
            if ts < last:
                ts = last
            if ts != stamp or not ts:  # a tick's frames, both ways, share a stamp (not 0.0 and -0.0)
                stamp = ts
                head = f"({ts:f}) {LOG_CHANNEL} "
            eol = " R\n" if rx else " T\n"
            for mid, payload in frames:
                line(f"{head}{ids[mid] if 0 <= mid < 0x1000 else f'{mid:03X}#'}{payload.hex().upper()}{eol}")
        log.file.write("".join(lines))
        pending.clear()

    def _stop_log(self) -> None:
        if self._log is not None:
            self._flush_log()
            self._log.stop()
            self._log = None

    @property
    def stats(self) -> CanStats:
        return self._stats

    def encode(self, msg_id: int, payload: bytes) -> bytes:
        line = slcan_line(msg_id, payload)
        if 0 <= msg_id <= 0x7FF and len(payload) <= 8:  # a canonical line: send_framed knows it
            self._encoded = (line, [(msg_id, payload)])
        return line

    def _transmit(self, msg_id: int, payload: bytes) -> None:
        import can

        try:
            self.bus.send(can.Message(arbitration_id=msg_id, data=payload, is_extended_id=False))
        except can.CanError as err:
            raise LinkClosedError(f"{self.url}: send failed ({err})") from err

    def _transmit_lines(self, msgs: list[Message], wire: bytes | None) -> None:
        """Send ``msgs``; ``wire`` is their canonical Lawicel text when the caller has it."""
        for mid, payload in msgs:
            self._transmit(mid, payload)

    def _count(self, msgs: list[Message], received: bool) -> None:
        """Count (and log) the frames that left or arrived: frames, payload bytes, bus bits."""
        st = self._stats
        n_bytes = bits = 0
        for _, p in msgs:
            n_bytes += len(p)
            bits += FRAME_BITS[len(p)]
        st.bits += bits
        if received:
            st.rx_frames += len(msgs)
            st.rx_bytes += n_bytes
        else:
            st.tx_frames += len(msgs)
            st.tx_bytes += n_bytes
        if self._log is not None:
            self._log_frames(msgs, received)

    def _sent(self, msgs: list[Message]) -> None:
        self._count(msgs, False)

    def send(self, msg_id: int, payload: bytes) -> None:
        self._transmit(msg_id, payload)
        self._sent([(msg_id, payload)])

    def send_framed(self, frame: bytes, n_frames: int = 1) -> None:
        """Send the frames of Lawicel text built by ``encode`` (possibly damaged by a fault: a
        line that no longer parses is discarded, as a CRC error would be on a bus)."""
        line, msgs = self._encoded
        if frame is line:  # as encode() made it
            canonical = True
        else:
            msgs, bad, canonical = _parse(frame, (b"",))
            self._stats.discarded += bad
        if msgs:
            self._transmit_lines(msgs, frame if canonical else None)
            self._sent(msgs)

    def recv(self, timeout: float | None) -> list[Message]:
        import can

        out: list[Message] = []
        try:
            msg = self.bus.recv(timeout)
            while msg is not None:
                if not msg.is_error_frame and not msg.is_remote_frame:
                    out.append((msg.arbitration_id, bytes(msg.data)))
                msg = self.bus.recv(0.0)
        except (can.CanError, OSError) as err:
            raise LinkClosedError(f"{self.url}: the other end closed ({err})") from err
        return self._received(out)

    def _received(self, out: list[Message]) -> list[Message]:
        if out:
            self._count(out, True)
        return out

    def check_bandwidth(self, tick_rate_hz: int, control_period_ticks: int, telemetry_level: int = 0) -> None:
        check_can_budget(self.bitrate, tick_rate_hz, control_period_ticks, self.catalogue, telemetry_level)

    def close(self) -> None:
        if not self.closed:
            self._stop_log()
            with contextlib.suppress(Exception):  # closing is best effort
                self.bus.shutdown()
        super().close()


class SlcanPtyLink(CanLink):
    """SLCAN on a pty made by the rig, for the native firmware: the firmware gets ``master``.

    The rig's end is read and written here rather than through python-can's slcan bus, which
    takes the pty a byte at a time (about 1x real time in lockstep): through the serial pty's
    own end (links.PtyEnd: a read takes whatever the pty holds and polls only when nothing is
    there yet), and the frames of a tick leave in one write. The
    complete Lawicel lines read are parsed by the same rules (``parse_lines``; canonical lines
    by a fast path that gives the same result). It opens the channel as python-can does (close,
    bitrate, open) and keeps python-can for real adapters and for the candump log."""

    def __init__(self, catalogue: Catalogue | None = None, bitrate: int = DEFAULT_BITRATE) -> None:
        import tty

        from can.interfaces.slcan import slcanBus

        check_classic_can(catalogue or load_catalogue())
        if bitrate not in slcanBus._BITRATES:
            raise LinkError(f"SLCAN cannot run at {bitrate} bit/s; choose one of "
                            f"{', '.join(str(b) for b in slcanBus._BITRATES)}")
        self.master, self._fd = os.openpty()
        self.slave_path = os.ttyname(self._fd)
        tty.setraw(self._fd)
        self._end = PtyEnd(self._fd, f"can://slcan/{self.slave_path} (pty)")
        self._rx = bytearray()
        super().__init__(None, f"can://slcan/{self.slave_path} (pty)", bitrate, catalogue)
        self._write(b"C\r" + slcanBus._BITRATES[bitrate].encode() + b"\rO\r")

    def _write(self, data: bytes) -> None:
        self._end.write(data)

    def _read(self, timeout: float | None) -> bytes:
        return self._end.read(timeout)

    def _transmit(self, msg_id: int, payload: bytes) -> None:
        self._write(slcan_line(msg_id, payload))

    def _transmit_lines(self, msgs: list[Message], wire: bytes | None) -> None:
        self._write(wire if wire is not None else b"".join([slcan_line(m, p) for m, p in msgs]))

    def recv(self, timeout: float | None) -> list[Message]:
        if self.closed:
            raise LinkClosedError(f"{self.url}: closed")
        chunk = self._read(timeout)
        if not chunk:
            return []
        rx = self._rx
        if not rx and chunk[-1] == 13:  # whole lines, the usual case
            blob = chunk
        else:
            rx += chunk
            end = rx.rfind(b"\r")
            if end < 0:
                if len(rx) > MAX_LINE_BYTES:  # babble with no line end: one bad line, dropped
                    self._stats.discarded += 1
                    rx.clear()
                return []
            blob = bytes(rx[:end + 1])
            del rx[:end + 1]
        out, bad, _ = _parse(blob, ACKS)
        if bad:
            self._stats.discarded += bad
        return self._received(out)

    def release_master(self) -> None:
        """Close the rig's copy of the firmware's end once the firmware holds it."""
        if self.master >= 0:
            os.close(self.master)
            self.master = -1

    def close(self) -> None:
        if not self.closed:
            self._stop_log()
            with contextlib.suppress(OSError):
                os.close(self._fd)
        Link.close(self)
        self.release_master()


def open_can(url: str, catalogue: Catalogue | None = None) -> CanLink:
    if url == "can":
        return SlcanPtyLink(catalogue)
    parts = urlsplit(url)
    opts = dict(parse_qsl(parts.query))
    bitrate = int(opts.pop("bitrate", DEFAULT_BITRATE))
    if opts:
        raise LinkUrlError(f"{url}: unknown option(s) {', '.join(opts)}; only bitrate")
    iface = parts.netloc
    channel = parts.path or None
    if iface not in ("slcan", "socketcan", "virtual"):
        raise LinkUrlError(f"{url}: unknown CAN interface {iface!r}; known: slcan, socketcan, virtual")
    check_classic_can(catalogue or load_catalogue())
    import can

    try:
        kwargs: dict[str, Any] = {"bitrate": bitrate} if iface == "slcan" else {}
        bus = can.Bus(interface=iface, channel=(channel or "").lstrip("/") if iface != "slcan" else channel,
                      **kwargs)
    except (can.CanError, OSError, ValueError) as err:
        raise LinkError(f"cannot open {url}: {err}") from err
    return CanLink(bus, url, bitrate, catalogue)
