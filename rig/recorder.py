"""The run log: one MCAP file per run (docs/log-format.md).

Why MCAP: robotics viewers (Foxglove) open it directly; it is append-only,
so a file cut short by a crash is still readable up to its last complete
chunk (``read_log`` stops cleanly at the cut). Each tick is one message on
``/tick`` in ROS 1 encoding: the schema is plain fixed-size fields, so the
bytes are a packed little-endian struct that numpy reads back in one call.
Log times are simulated nanoseconds; nothing from the wall clock is written,
so lockstep runs with the same seed give byte-identical files.

``/meta`` (JSON, once) holds the scenario text, seed and firmware identity;
``/event`` (JSON) records run events (start, safe-state changes, the end).

A write that fails (a full disk, ENOSPC, or any other error) raises
:class:`LogWriteError`, one line naming the file and the cause; the file is
cut back to where that write began, so it ends at its last complete record
and reads back up to its last complete chunk.
"""

from __future__ import annotations

import _thread
import contextlib
import importlib
import io
import json
import os
import re
import signal
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from itertools import chain
from pathlib import Path
from types import FrameType
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader
from mcap.records import MessageIndex, Statistics
from mcap.writer import CompressionType, Writer

from rig.errors import RigError

#: the per-tick fields in wire order: (name, ROS 1 type, count), the count a number or a multiple of
#: the device's joint count ("n": one element per joint, "2n": the ADC's pot1..potN, cur1..curN)
_TEMPLATE: list[tuple[str, str, int | str]] = [
    ("tick", "uint32", 1),
    ("t", "float64", 1),          # s, simulated
    ("q", "float64", "n"),        # rad, ground truth
    ("dq", "float64", "n"),       # rad/s
    ("q_ref", "float64", "n"),    # rad, the rig's planner (reference for metrics)
    ("tau_motor", "float64", "n"),  # N.m, motor torque applied over this tick
    ("tau_ext", "float64", "n"),  # N.m, fixtures' J^T f
    ("tau_friction", "float64", "n"),  # N.m, gearbox Coulomb friction reaction
    ("ee", "float64", 3),         # m, the end effector (the orthosis: head phantom centre)
    ("current", "float64", "n"),  # A, true motor current at the sample
    ("voltage", "float64", "n"),  # V, bridge terminal voltage
    ("adc", "uint16", "2n"),      # counts sent to the firmware: pot1..potN, cur1..curN
    ("sensor_sent", "uint8", 1),  # 1 if SENSOR went out this tick, 0 if suppressed
    ("diag", "uint8", 1),         # SENSOR.status bits
    ("duty", "float64", "n"),     # duty applied over this tick
    ("enable", "uint8", "n"),
    ("cmd_tick", "int32", 1),     # tick whose command is applied (-1: none yet)
    ("fw_state", "uint8", 1),     # COMMAND.state of that command
    ("fw_faults", "uint16", 1),
    ("q_d", "float64", "n"),      # rad, firmware telemetry (TELEM_REF)
    ("tau_cmd", "float64", "n"),  # N.m, TELEM_CTRL
    ("s", "float64", "n"),        # TELEM_CTRL s1..sN
    ("w", "float64", 1),          # TELEM_IMP: weighting ([GV2019] eq. 6); 1 without telemetry level 1
    ("f_hat", "float64", "n"),    # N.m, TELEM_IMP: the firmware's interaction-torque estimate
    ("k_a", "float64", "n"),      # TELEM_GAIN: K_tr (ASMC) or epsilon (FSMC)
    ("k_b", "float64", "n"),      # TELEM_GAIN: K_c (ASMC) or delta epsilon (FSMC)
    ("est_tau", "float64", "n"),  # N.m, the rig's online Kalman estimate of the interaction torque
    ("est_sigma", "float64", "n"),  # N.m, its standard deviation
    ("fw_bad_frames", "uint16", 1),
    ("link_tx_frames", "uint32", 1),
    ("link_rx_frames", "uint32", 1),
    ("link_bad_frames", "uint32", 1),
    ("link_drops", "uint32", 1),
]
#: the fields with one element per joint (an array in the record for any joint count, also 1)
PER_JOINT_FIELDS = tuple(name for name, _, c in _TEMPLATE if c == "n")
#: the largest joint count a record takes (the ADC's 2N channels and the firmware's tables stay
#: far below it; a larger count is a mistake, refused with one line)
MAX_JOINTS = 64

_STRUCT_CODE = {"uint8": "B", "uint16": "H", "uint32": "I", "int32": "i", "float64": "d"}
_NP_CODE = {"uint8": "u1", "uint16": "<u2", "uint32": "<u4", "int32": "<i4", "float64": "<f8"}


def _check_joints(n_joints: int) -> int:
    if isinstance(n_joints, bool) or not isinstance(n_joints, int) or not 1 <= n_joints <= MAX_JOINTS:
        raise ValueError(f"tick record: n_joints must be a whole number 1..{MAX_JOINTS} (the device's "
                         f"joint count, len(profile.joints)), got {n_joints!r}")
    return n_joints


def tick_fields(n_joints: int, torque: bool = False, n_adc: int | None = None) -> list[tuple[str, str, int]]:
    """(name, ROS 1 type, count) of every per-tick field, in wire order, for a device with
    ``n_joints`` joints: the per-joint fields have n elements, ``adc`` 2n (pot1..potN, cur1..curN),
    ``ee`` 3. An all-torque device (``torque``, docs/exoskeleton.md): ``dac`` (uint16[n], the
    COMMAND's D/A counts) in place of ``duty``, ``voltage`` the D/A's volts, ``current`` 0 (no
    current sensor); ``n_adc``: the SENSOR's raw values after tick and status (default 2n)."""
    n = _check_joints(n_joints)
    out = [(name, t, n if c == "n" else 2 * n if c == "2n" else int(c)) for name, t, c in _TEMPLATE]
    # COMMAND.faults has max(14, 6 + 3N) bits on a pwm device, 3N + 7 with the dead-man's
    # (docs/protocol.md): past 16 bits (four joints and more, any torque device) it is a uint32
    if torque or 6 + 3 * n > 16:
        out = [(name, "uint32", c) if name == "fw_faults" else (name, t, c) for name, t, c in out]
    if torque:
        out = [("dac", "uint16", n) if name == "duty" else (name, t, c) for name, t, c in out]
    if n_adc is not None:
        out = [(name, t, n_adc) if name == "adc" else (name, t, c) for name, t, c in out]
    return out


class TickLayout:
    """One record layout: its fields, the struct that packs a tick, the numpy dtype that reads the
    ticks back, and the ROS 1 schema the log carries (the reader takes the layout from it).

    A field is an array when it has more than one element or is a per-joint field (so a 1-joint
    device's ``q`` is an array of one, as a 7-joint device's is of seven)."""

    def __init__(self, fields: list[tuple[str, str, int]], n_joints: int | None = None,
                 arrays: frozenset[str] | None = None) -> None:
        self.fields = [(str(name), str(t), int(c)) for name, t, c in fields]
        self.arrays = arrays if arrays is not None else frozenset(
            name for name, _, c in self.fields if c > 1 or name in PER_JOINT_FIELDS)
        counts = {name: c for name, _, c in self.fields}
        #: the joint count: the number of elements of ``q`` (None for a record without ``q``)
        self.n_joints = n_joints if n_joints is not None else counts.get("q")
        self.struct = struct.Struct("<" + "".join(f"{c}{_STRUCT_CODE[t]}" for _, t, c in self.fields))
        self.dtype = np.dtype([(name, _NP_CODE[t], (c,)) if name in self.arrays else (name, _NP_CODE[t])
                               for name, t, c in self.fields])
        assert self.dtype.itemsize == self.struct.size
        self.schema = "\n".join(f"{t}[{c}] {name}" if name in self.arrays else f"{t} {name}"
                                 for name, t, c in self.fields).encode()


_LAYOUTS: dict[Any, TickLayout] = {}
_SCHEMAS: dict[bytes, TickLayout | None] = {}
_SCHEMA_LINE = re.compile(r"(uint8|uint16|uint32|int32|float64)(?:\[([0-9]{1,6})\])? ([a-z_][a-z_0-9]*)")


def tick_layout(n_joints: int, torque: bool = False, n_adc: int | None = None) -> TickLayout:
    """The record layout of a device with ``n_joints`` joints (cached); ``torque``, ``n_adc``:
    :func:`tick_fields`'."""
    n = _check_joints(n_joints)
    key: Any = n if not torque and n_adc is None else (n, torque, n_adc)
    lay = _LAYOUTS.get(key)
    if lay is None:
        lay = _LAYOUTS[key] = TickLayout(tick_fields(n, torque, n_adc), n)
    return lay


def layout_from_schema(schema: bytes) -> TickLayout | None:
    """The layout a log's ``/tick`` schema describes, or None when it is not a record of this rig
    (a line that is not ``TYPE name`` / ``TYPE[count] name``, or no ``q``)."""
    if schema in _SCHEMAS:
        return _SCHEMAS[schema]
    lay: TickLayout | None = None
    try:
        lines = schema.decode("ascii").split("\n")
    except UnicodeDecodeError:
        lines = []
    fields: list[tuple[str, str, int]] = []
    arrays: set[str] = set()
    for line in lines:
        m = _SCHEMA_LINE.fullmatch(line)
        if m is None:
            fields = []
            break
        t, count, name = m.groups()
        fields.append((name, t, int(count) if count is not None else 1))
        if count is not None:
            arrays.add(name)
    names = [f[0] for f in fields]
    if fields and len(set(names)) == len(names) and "q" in arrays and all(c >= 1 for _, _, c in fields):
        lay = TickLayout(fields, arrays=frozenset(arrays))
    if len(_SCHEMAS) < 64:
        _SCHEMAS[schema] = lay
    return lay


def _default_joints() -> int:
    """The default device's joint count (virtual_device's default profile)."""
    from virtual_device import load_profile

    return len(load_profile().joints)


#: the default device's layout; module-level names kept for the code that packs or reads a tick
#: of it (a device of another joint count: :func:`tick_layout`)
DEFAULT_LAYOUT = tick_layout(_default_joints())
#: (name, ROS 1 type, count) of every per-tick field of the default device, in wire order
TICK_FIELDS: list[tuple[str, str, int]] = DEFAULT_LAYOUT.fields
TICK_STRUCT = DEFAULT_LAYOUT.struct
TICK_DTYPE = DEFAULT_LAYOUT.dtype
TICK_SCHEMA = DEFAULT_LAYOUT.schema


def log_joint_names(meta: dict[str, Any], n_joints: int) -> list[str]:
    """The joints' names of a run, from the profile its log records (``profile_text``), or
    ``joint 1`` .. ``joint N`` when the log has none that fits ``n_joints``."""
    names: list[str] = []
    text = meta.get("profile_text")
    if isinstance(text, str):
        import tomllib

        with contextlib.suppress(tomllib.TOMLDecodeError, AttributeError, TypeError):
            got = tomllib.loads(text).get("device", {}).get("joints")
            if isinstance(got, list) and all(isinstance(x, str) for x in got):
                names = got
    if len(names) != n_joints:
        names = [f"joint {j + 1}" for j in range(n_joints)]
    return names


class LogWriteError(RigError):
    """The log could not be written (full disk, read-only file system, ...)."""


class NotALogError(RigError):
    """A file that is not a run log (garbage, empty, a truncated header)."""


_os_write = os.write  # the one call that writes log bytes (tests inject ENOSPC here)


_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
#: the bytes the MCAP writer adds to a message's data: opcode (1), record length (8), channel id (2),
#: sequence (4), log and publish time (8 each)
_MESSAGE_OVERHEAD = 31
#: a chunk size the MCAP writer never reaches: the recorder closes each chunk itself
_NEVER = 1 << 62
#: ticks handed over to the chunk together (the rule the chunks' bytes follow: a chunk is written
#: at the first hand-over that completes it), and how often the writer thread is woken
_HAND_OVER_TICKS = 32


def _hold(sig: int, _frame: FrameType | None) -> None:
    _caught.append(sig)


_caught: list[int] = []
# the C functions under signal.getsignal/signal.signal: the same handlers, without the wrappers'
# conversion to enums (a failed enum lookup, an exception, per function handler: most of the
# swap's cost)
_c_signal = importlib.import_module("_signal")
_getsignal: Callable[[int], Any] = _c_signal.getsignal
_setsignal: Callable[[int, Any], Any] = _c_signal.signal

#: MCAP's opcode of a Message record, and the head of one: opcode, record length (u64), channel
#: id (u16), sequence (u32), log time, publish time (u64 each) -- mcap.records.Message.write
_OP_MESSAGE = 0x05
_MESSAGE_HEAD = "<BQHIQQ"
assert struct.calcsize(_MESSAGE_HEAD) == _MESSAGE_OVERHEAD


def _chunk_parts(w: Writer) -> tuple[Any, Statistics] | None:
    """The writer's open chunk and its statistics, for :meth:`Recorder._hand_over` to add the
    tick messages to directly, exactly as ``Writer.add_message`` would (tests/test_robust.py
    compares the bytes); None when this mcap version keeps them otherwise (the recorder then
    calls ``add_message``)."""
    cb = getattr(w, "_Writer__chunk_builder", None)
    st = getattr(w, "_Writer__statistics", None)
    if cb is None or not isinstance(st, Statistics):
        return None
    rw = getattr(cb, "record_writer", None)
    if not all(hasattr(cb, a) for a in ("message_indices", "message_start_time", "message_end_time",
                                        "num_messages", "count")) or not hasattr(rw, "write"):
        return None
    if not all(hasattr(st, a) for a in ("message_count", "message_start_time", "message_end_time",
                                        "channel_message_counts")):
        return None
    return cb, st


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Ctrl-C, SIGTERM and SIGHUP wait while the MCAP writer's state changes.

    Their Python handlers are what would raise in the middle of the writer (Python runs them in
    the main thread only, so off it there is nothing to hold): for the while, a handler that
    only notes the signal stands in; after, the rig's own handlers are back and each noted signal
    is raised again, so they act once the write is whole. (A signal mask would not do: the
    kernel hands a signal sent to the process to any thread that does not block it, such as
    the numerical library's, and Python then runs the handler in the main thread all the same.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    own = {s: h for s in _SIGNALS if (h := _getsignal(s)) is not None and h is not _hold}
    try:
        for s in own:
            _setsignal(s, _hold)
        yield
    finally:
        for s, h in own.items():
            _setsignal(s, h)
        if own:
            caught = [sig for sig in _caught if sig in own]
            _caught.clear()
            for sig in dict.fromkeys(caught):
                signal.raise_signal(sig)


class _LogFile:
    """The log's file without a user-space buffer: each write the MCAP writer makes (a
    header, a chunk, its indexes, the summary) reaches the file whole or not at all."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        self.pos = 0
        self.closed = False

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast("B")
        start = self.pos
        try:
            while view:
                n = _os_write(self.fd, view)
                view = view[n:]
            self.pos = start + len(data)
        except BaseException:  # a full disk, or Ctrl-C/SIGTERM between two partial writes
            with contextlib.suppress(OSError):  # back to the last complete record
                os.ftruncate(self.fd, start)
                os.lseek(self.fd, start, os.SEEK_SET)
            self.pos = start
            raise
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        return None

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self.fd)


class _TickIndex(MessageIndex):
    """The chunk's message index of the tick channel: the bytes ``MessageIndex.write`` writes,
    its entries packed in one call instead of two ``write8`` calls an entry (on the writer
    thread, whose Python work holds the GIL the paced thread waits for)."""

    def write(self, stream: Any) -> None:
        recs = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(recs) * 16)
        stream._buffer.write(struct.pack(f"<{2 * len(recs)}Q", *chain.from_iterable(recs)))
        stream.finish_record()


#: chunks' worth of ticks the ring holds: the paced thread waits for the writer only when it is
#: this far behind (8 chunks of the orthosis's ticks: about 1.4 s at 1 kHz)
_RING_CHUNKS = 8
#: the offset of a tick record's log time in the record (after opcode, length, channel, sequence)
_LOG_TIME_AT = 15


class Recorder:
    """Streams ticks to an MCAP file, the writing off the caller's thread.

    A tick is packed, with its MCAP record head, into a preallocated ring (``struct.pack_into``:
    nothing allocated, no system call, nothing of the MCAP writer's state touched); a writer
    thread takes the ticks from the ring, adds them to the open chunk, and compresses (LZ4, which
    releases the GIL) and writes the chunk once it is full (``chunk_size`` bytes of messages:
    64 KiB is about 170 ticks). Only the writer thread changes the MCAP writer's state after the
    header (the constructor writes that, with Ctrl-C, SIGTERM and SIGHUP held back), so a signal,
    whose Python handler runs in the main thread only, never lands inside the writer.

    The chunks are those the writing on the caller's thread made, whatever the threads' timing:
    the ticks are handed over 32 at a time (an event hands over the ticks before it first), and a
    chunk is written at the first hand-over that completes it -- the writer thread replays that
    rule from the tick count and the events' places, so a lockstep log is byte for byte the same.

    A write error (full disk) ends the writing; the next ``tick``, ``event`` or ``close`` raises
    it, once, as :class:`LogWriteError`. ``chunk_size`` bounds what a crash of the rig itself can
    lose (the ticks not yet in a written chunk); on every other path (firmware crash, Ctrl-C,
    exceptions) ``close`` writes the rest.
    """

    def __init__(self, path: Path, meta: dict[str, Any], chunk_size: int = 64 * 1024, *,
                 n_joints: int | None = None, layout: TickLayout | None = None) -> None:
        """``n_joints``: the device's joint count, which sets the record's layout
        (:func:`tick_layout`); or the ``layout`` itself; neither: the default device's."""
        self.path = path
        if layout is None:
            layout = DEFAULT_LAYOUT if n_joints is None else tick_layout(n_joints)
        elif n_joints is not None and layout.n_joints != n_joints:
            raise ValueError(f"Recorder: the layout has {layout.n_joints} joints, n_joints says {n_joints}")
        #: the record's layout: fields, struct, dtype and schema
        self.layout = layout
        #: the device's joint count the record is laid out for
        self.n_joints = layout.n_joints
        tick_struct = layout.struct
        self._size = tick_struct.size
        #: the write error that ended the log (nothing more is written after it)
        self.failed: LogWriteError | None = None
        self._reported = False  # the failure was raised to the caller
        self._crash: BaseException | None = None  # an unexpected error of the writer thread
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._f = _LogFile(path)
        except OSError as err:
            raise self._failure(err) from None
        stream: BinaryIO = self._f  # type: ignore[assignment]
        w = Writer(stream, chunk_size=_NEVER, compression=CompressionType.LZ4)
        self._w = w
        self._add = w.add_message
        #: the open chunk and the statistics the tick messages are added to directly, or None
        #: (then the writer thread calls add_message a tick)
        self._direct = _chunk_parts(w)
        #: a tick's MCAP record (head and data), as Message.write writes it, packed into the ring
        self._record = rec_struct = struct.Struct(_MESSAGE_HEAD + tick_struct.format.lstrip("<"))
        self._rsize = rsize = rec_struct.size
        self._pack_into = rec_struct.pack_into
        self._chunk_ticks = max(1, chunk_size // (tick_struct.size + _MESSAGE_OVERHEAD))
        self._slice = min(_HAND_OVER_TICKS, self._chunk_ticks)
        #: the ring of tick records: slot k % cap holds tick k until the writer has taken it
        self._cap = cap = _RING_CHUNKS * (self._chunk_ticks + self._slice)
        self._ring = bytearray(cap * rsize)
        self._times = np.ndarray((cap,), dtype=np.dtype({"names": ["t"], "formats": ["<u8"],
                                                         "offsets": [_LOG_TIME_AT], "itemsize": rsize}),
                                 buffer=self._ring)["t"]
        self._n = 0  # ticks recorded (the one store that commits a tick)
        self._events: deque[tuple[int, int, bytes]] = deque()  # (ticks before it, log time, data)
        # the writer thread is woken twice a chunk (each wake takes the GIL from the paced thread)
        self._wake_every = max(self._slice, self._chunk_ticks // 2)
        self._next_wake = self._wake_every
        # the writer thread's own state: the hand-over rule replayed
        self._consumed = 0  # ticks taken from the ring (their slots are free)
        self._mark = 0      # ticks up to the last hand-over
        self._in_chunk = 0  # ticks handed over into the chunk not yet written
        #: chunks the writer thread has written (the real-time loop marks the ticks it wrote in)
        self.chunks_written = 0
        #: True while the writer thread works (it holds the GIL for its Python parts)
        self.writer_busy = False
        #: the writer thread's rounds of work so far (each takes the GIL for a while)
        self.writer_rounds = 0
        self._closing = False
        self._finished = False
        self._wake = _thread.allocate_lock()
        self._wake.acquire()  # locked: nothing to do; released: work (the caller only releases)
        self._done = _thread.allocate_lock()
        self._done.acquire()  # released by the writer thread when it has closed the file
        try:
            with _signals_held():
                w.start(profile="", library="orthosis-hil rig")
                sid = w.register_schema(name="orthosis_hil/Tick", encoding="ros1msg", data=layout.schema)
                self._tick_ch = w.register_channel(topic="/tick", message_encoding="ros1", schema_id=sid)
                jid = w.register_schema(name="json", encoding="jsonschema", data=b"{}")
                self._meta_ch = w.register_channel(topic="/meta", message_encoding="json", schema_id=jid)
                self._event_ch = w.register_channel(topic="/event", message_encoding="json", schema_id=jid)
                self._json(self._meta_ch, 0, json.dumps(meta, sort_keys=True).encode())
        except OSError as err:
            self._f.close()
            raise self._failure(err) from None
        self._head = (_OP_MESSAGE, self._size + 22, self._tick_ch)
        self._thread = threading.Thread(target=self._run, name=f"log writer {path.name}", daemon=True)
        self._thread.start()

    @property
    def writer_thread_id(self) -> int | None:
        """The writer thread's kernel thread id (for its scheduling policy), None once it ended."""
        return self._thread.native_id if self._thread.is_alive() else None

    @property
    def ticks(self) -> int:
        """Ticks recorded (a tick is recorded once ``tick`` has put it in the ring)."""
        return self._n

    def _failure(self, err: OSError) -> LogWriteError:
        why = err.strerror or str(err)
        self.failed = LogWriteError(f"cannot write the log {self.path}: {why}; it is kept up to its last "
                                    "complete chunk")
        return self.failed

    def _json(self, channel: int, t_ns: int, data: bytes) -> None:
        self._add(channel_id=channel, log_time=t_ns, publish_time=t_ns, data=data)

    # -- the caller's side ---------------------------------------------------------------------

    def tick(self, t_ns: int, values: tuple[Any, ...]) -> None:
        """One tick: ``values`` flat in the layout's field order. Raises LogWriteError once the
        writer thread could not write."""
        n = self._n
        op, length, ch = self._head
        # the MCAP record whole: its sequence is the tick's number
        self._pack_into(self._ring, (n % self._cap) * self._rsize, op, length, ch, n, t_ns, t_ns, *values)
        self._n = n = n + 1
        if n >= self._next_wake:
            self._next_wake = n + self._wake_every
            self._kick()

    def _raise_failure(self) -> None:
        if self._crash is not None:
            crash, self._crash = self._crash, None
            raise crash
        if self.failed is not None and not self._reported:
            self._reported = True
            raise self.failed

    def _kick(self) -> None:
        """Wake the writer thread; wait for it when the ring has no room for the next ticks."""
        self._raise_failure()
        room = self._cap - 2 * self._wake_every
        while self._n - self._consumed > room and not self._finished:
            self._release()
            time.sleep(0.0005)
        self._raise_failure()
        self._release()

    def _release(self) -> None:
        if self._wake.locked():  # only this side releases, only the writer acquires
            with contextlib.suppress(RuntimeError):
                self._wake.release()

    def event(self, t_ns: int, kind: str, **fields: Any) -> None:
        """A run event, after the ticks recorded so far. Raises LogWriteError once the writer
        thread could not write; after that, writes nothing."""
        if self.failed is not None or self._finished:
            self._raise_failure()
            return
        data = json.dumps({"event": kind, **fields}, sort_keys=True).encode()
        self._events.append((self._n, t_ns, data))
        self._kick()

    def close(self) -> None:
        """Finish the file (the ticks not yet written, its summary and footer), waiting for the
        writer thread; after a write error, only close it. Raises LogWriteError when the rest
        cannot be written (or the error no call has raised yet)."""
        if not self._finished:
            self._closing = True
            self._release()
            self._done.acquire()  # Ctrl-C may end the wait; a second close waits again
            self._done.release()
        self._raise_failure()

    # -- the writer thread ---------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while True:
                self._wake.acquire(timeout=0.25)
                closing = self._closing
                self.writer_busy = True
                self.writer_rounds += 1
                self._advance(self._n)
                if closing:
                    if self.failed is None:
                        self._feed(self._n)
                        self._w.finish()  # type: ignore[no-untyped-call]
                    break
                self.writer_busy = False
        except OSError as err:
            self._failure(err)
        except BaseException as err:
            self._crash = err
        finally:
            self.writer_busy = False
            with contextlib.suppress(OSError):
                self._f.close()
            self._finished = True
            self._done.release()

    def _advance(self, n: int) -> None:
        """Replay the hand-over rule over the first ``n`` ticks and the events queued: a hand-over
        every 32 ticks, and before each event; a chunk written at the first hand-over that
        completes it."""
        events, chunk_ticks = self._events, self._chunk_ticks
        while True:
            end = self._mark + self._slice
            if events and events[0][0] < end:
                at, t_ns, data = events.popleft()
                self._feed(at)
                self._in_chunk += at - self._mark
                self._mark = at
                self._json(self._event_ch, t_ns, data)
            elif end <= n:
                self._in_chunk += end - self._mark
                self._mark = end
                if self._in_chunk >= chunk_ticks:
                    self._feed(end)
                    self._w.flush()  # type: ignore[no-untyped-call]
                    self._in_chunk = 0
                    self.chunks_written += 1
            else:
                return

    def _feed(self, upto: int) -> None:
        """Ticks ``self._consumed`` .. ``upto`` from the ring into the open chunk."""
        start = self._consumed
        cap = self._cap
        while start < upto:
            a = start % cap
            b = min(cap, a + (upto - start))
            self._feed_slots(start, a, b)
            start += b - a
            self._consumed = start

    def _feed_slots(self, first: int, a: int, b: int) -> None:
        """Ring slots a..b (ticks first ..) into the open chunk, as add_message would add them:
        the records in one write, the chunk's message index and the file's statistics kept as
        add_message keeps them, message by message."""
        rsize = self._rsize
        times = self._times[a:b].tolist()
        records = memoryview(self._ring)[a * rsize:b * rsize]
        ch, n = self._tick_ch, b - a
        if self._direct is None:
            for i, t_ns in enumerate(times):
                data = bytes(records[i * rsize + _MESSAGE_OVERHEAD:(i + 1) * rsize])
                self._add(ch, t_ns, data, t_ns, first + i)
            return
        cb, st = self._direct
        lo, hi = min(times), max(times)
        st.message_start_time = lo if st.message_count == 0 else min(lo, st.message_start_time)
        st.message_end_time = max(hi, st.message_end_time)
        st.channel_message_counts[ch] += n
        st.message_count += n
        cb.message_start_time = lo if cb.num_messages == 0 else min(cb.message_start_time, lo)
        cb.message_end_time = max(cb.message_end_time, hi)
        index = cb.message_indices.get(ch)
        if not index:
            index = cb.message_indices[ch] = _TickIndex(channel_id=ch, records=[])
        start = cb.count
        index.records.extend(zip(times, range(start, start + n * rsize, rsize), strict=True))
        cb.num_messages += n
        cb.record_writer.write(records)


class Log:
    """A run log read back: ``ticks`` is a numpy structured array in the layout the log's schema
    gives (:class:`TickLayout`; ``n_joints`` is its joint count)."""

    def __init__(self, meta: dict[str, Any], ticks: np.ndarray, events: list[dict[str, Any]],
                 complete: bool) -> None:
        self.meta = meta
        self.ticks = ticks
        self.events = events
        #: False when the file was cut short (the rig itself crashed)
        self.complete = complete

    @property
    def n_joints(self) -> int:
        """The joint count of the device the run had: the elements of the record's ``q``."""
        return ticks_joints(self.ticks)

    @property
    def joint_names(self) -> list[str]:
        """The joints' names from the profile the log records (``joint j`` without one)."""
        return log_joint_names(self.meta, self.n_joints)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.ticks[name]

    def __len__(self) -> int:
        return len(self.ticks)


def ticks_joints(ticks: np.ndarray) -> int:
    """The joint count of a tick array: the elements of its ``q`` field."""
    kinds: Any = ticks.dtype.fields or {}
    if "q" not in kinds:
        raise ValueError("the tick array has no field q: not a tick record of this rig")
    shape = kinds["q"][0].shape
    return int(shape[0]) if shape else 1


def _empty_layout(meta: dict[str, Any]) -> TickLayout:
    """The layout of a log without a tick: that of the profile it records, else the default's."""
    text = meta.get("profile_text")
    if isinstance(text, str):
        import tomllib

        with contextlib.suppress(tomllib.TOMLDecodeError, AttributeError, TypeError, ValueError):
            joints = tomllib.loads(text).get("device", {}).get("joints")
            if isinstance(joints, list) and joints:
                return tick_layout(len(joints))
    return DEFAULT_LAYOUT


def read_log(path: str | Path) -> Log:
    """Read a log, also one cut short: everything up to the cut comes back, in the layout of the
    log's own ``/tick`` schema (any joint count)."""
    data = Path(path).read_bytes()
    chunks: list[bytes] = []
    meta: dict[str, Any] = {}
    events: list[dict[str, Any]] = []
    complete = True
    schema: bytes | None = None
    foreign = False  # a /tick channel whose schema is not a record of this rig
    try:
        for sch, channel, msg in NonSeekingReader(io.BytesIO(data)).iter_messages(log_time_order=False):
            if channel.topic == "/tick":
                if schema is None:
                    schema = bytes(sch.data) if sch is not None else b""
                    foreign = layout_from_schema(schema) is None
                chunks.append(msg.data)
            elif channel.topic == "/meta":
                m = json.loads(msg.data)
                meta = m if isinstance(m, dict) else {}
            elif channel.topic == "/event":
                e = json.loads(msg.data)
                if isinstance(e, dict):
                    events.append(e)
    except (McapError, EOFError, struct.error, ValueError, RuntimeError):  # RuntimeError: lz4
        complete = False
    layout = layout_from_schema(schema) if schema is not None and not foreign else None
    if layout is None:
        layout = _empty_layout(meta)
        if schema is not None:  # tick messages this rig did not write
            chunks, complete = [], False
    try:
        ticks = np.frombuffer(b"".join(chunks), dtype=layout.dtype)
    except ValueError:  # tick messages of another size: not this rig's log
        ticks = np.zeros(0, dtype=layout.dtype)
        complete = False
    return Log(meta, ticks, events, complete)


LOG_FORMAT = "orthosis-hil log 1"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def open_log(path: str | Path) -> Log:
    """``read_log`` for a file handed in by a user (``rig report``, ``rig estimate``): refuses,
    with NotALogError, a file that is not a run log of this rig -- garbage, empty, a truncated
    header, another program's MCAP -- instead of reading nothing from it."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as err:
        raise NotALogError(f"{p}: cannot read it: {err.strerror}") from None
    if head != MCAP_MAGIC:
        what = "an empty file" if not head else "no MCAP header"
        raise NotALogError(f"{p}: not a run log ({what}); `rig run` writes run.mcap")
    lg = read_log(p)
    fmt = lg.meta.get("format")
    if fmt != LOG_FORMAT:
        why = ("it holds no run metadata (cut short before its first chunk?)" if not lg.meta
               else f"its format is {str(fmt)[:40]!r}, not {LOG_FORMAT!r}")
        raise NotALogError(f"{p}: not a run log of this rig: {why}")
    return lg
