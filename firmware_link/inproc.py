"""The in-process tier: the firmware core loaded into the rig's process.

``InprocLink`` is a byte-stream link like the pty: SENSOR frames are still
encoded and framed by the rig, and the firmware's answers are still framed
by the firmware and decoded by the rig's :class:`FrameDecoder`. Only the
process boundary and the system calls are gone: the bytes the rig writes go
straight into the core's frame decoder (firmware/port/inproc/inproc.c), and
what the core sends comes back as the bytes the host port would have
written. Link faults act on those bytes, so they act exactly as on the pty.

``InprocFirmware`` stands where a firmware process stands (alive, suspend,
resume, stop, last stderr lines): a stall is the rig not stepping the core,
with the bytes that arrive meanwhile held, as in a stopped process's tty
buffer, and delivered on resume.
"""

from __future__ import annotations

import collections
import ctypes
import os
import time
from pathlib import Path

from firmware_link.catalogue import Catalogue
from firmware_link.links import StreamLink

#: room for a tick's answers (the firmware sends at most a handful of frames per tick)
_OUT_CAP = 4096
_EVENT_NAMES = ("hello", "config accepted", "config rejected", "safe state entered", "safe state left")
_libs: dict[str, ctypes.CDLL] = {}


def load_core(path: str | Path) -> ctypes.CDLL:
    """The core's shared library with the in-process port's signatures declared (loaded once)."""
    key = str(Path(path).resolve())
    lib = _libs.get(key)
    if lib is None:
        lib = ctypes.CDLL(key)
        u8p = ctypes.POINTER(ctypes.c_uint8)
        lib.inproc_sizeof.restype = ctypes.c_size_t
        lib.inproc_sizeof.argtypes = []
        lib.inproc_init.restype = None
        lib.inproc_init.argtypes = [ctypes.c_void_p]
        lib.inproc_io.restype = ctypes.c_size_t
        # the handle and the output buffer as addresses: a plain int converts faster than a
        # ctypes object on every call of the 1 kHz path
        lib.inproc_io.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint32,
                                  ctypes.c_void_p, ctypes.c_size_t]
        lib.inproc_events.restype = ctypes.c_uint32
        lib.inproc_events.argtypes = [ctypes.c_void_p, ctypes.c_uint32, u8p,
                                      ctypes.POINTER(ctypes.c_uint32), ctypes.POINTER(ctypes.c_uint32),
                                      ctypes.c_uint32]
        lib.inproc_dropped.restype = ctypes.c_uint32
        lib.inproc_dropped.argtypes = [ctypes.c_void_p]
        _libs[key] = lib
    return lib


def _now_us() -> int:
    """The port's monotonic clock (µs, wrapping at 32 bits), as the host port's CLOCK_MONOTONIC."""
    return (_monotonic_ns() // 1000) & 0xFFFFFFFF


_monotonic_ns = time.monotonic_ns


class InprocLink(StreamLink):
    """A link whose other end is the firmware core in this process."""

    #: nothing between the rig and the core can lose or damage a byte
    lossless = True

    def __init__(self, library: str | Path, catalogue: Catalogue | None = None) -> None:
        super().__init__(catalogue, baud=None)
        self.url = "inproc"
        self._lib = load_core(library)
        self._h = ctypes.create_string_buffer(self._lib.inproc_sizeof())
        self._lib.inproc_init(self._h)
        self._out = (ctypes.c_uint8 * _OUT_CAP)()
        self._io = self._lib.inproc_io
        self._h_addr, self._out_addr = ctypes.addressof(self._h), ctypes.addressof(self._out)
        self._out_view = memoryview(self._out).cast("B")
        self._answers = bytearray()
        #: bytes written while the core was stalled, delivered on resume
        self.held = bytearray()
        self.stalled = False

    def _step(self, data: bytes) -> None:
        n = self._io(self._h_addr, data, len(data), (_monotonic_ns() // 1000) & 0xFFFFFFFF,
                     self._out_addr, _OUT_CAP)
        if n:
            self._answers += self._out_view[:n]

    def _write(self, data: bytes) -> None:
        if self.stalled:
            self.held += data
        else:
            self._step(data)

    def send_framed(self, frame: bytes, n_frames: int = 1) -> None:
        """StreamLink.send_framed with the write inlined (the 1 kHz path's SENSOR)."""
        if self.stalled:
            self.held += frame
        else:
            self._step(frame)
        st = self._stats
        st.tx_frames += n_frames
        st.tx_bytes += len(frame)

    def _read(self, timeout: float | None) -> bytes:
        if not self._answers:
            # nothing can arrive asynchronously: the core runs only inside _write; a wait is
            # a wait, but without burning the CPU the pty's poll would not burn either
            if timeout:
                time.sleep(min(timeout, 0.05))
            return b""
        data = bytes(self._answers)
        self._answers.clear()
        return data

    def recv(self, timeout: float | None) -> list[tuple[int, bytes]]:
        """StreamLink.recv with the read inlined: the answers made so far, decoded."""
        answers = self._answers
        if not answers:
            return super().recv(timeout)  # waits as _read does (answer_possible() says it is vain)
        data = bytes(answers)
        answers.clear()
        st = self._stats
        st.rx_bytes += len(data)
        msgs = self.decoder.feed(data)
        st.rx_frames = self.decoder.frames
        return msgs

    def answer_possible(self) -> bool:
        """False: the core runs only inside :meth:`_write` (not at all while stalled), and its
        answers are buffered as it makes them, so once they are read nothing more can arrive
        until the rig writes again."""
        return False

    def suspend(self) -> None:
        self.stalled = True

    def resume(self) -> None:
        if self.stalled:
            self.stalled = False
            held, self.held = bytes(self.held), bytearray()
            self._step(held)

    def events(self, since: int = 0) -> tuple[int, list[tuple[str, int, int]]]:
        """(total count, [(name, tick, fault bits)]) of the firmware's events numbered ``since`` on."""
        cap = 16
        ev = (ctypes.c_uint8 * cap)()
        tick = (ctypes.c_uint32 * cap)()
        faults = (ctypes.c_uint32 * cap)()
        total = self._lib.inproc_events(self._h, since, ev, tick, faults, cap)
        got = min(cap, total - since) if total > since else 0
        return total, [(_EVENT_NAMES[ev[i]] if ev[i] < len(_EVENT_NAMES) else f"event {ev[i]}",
                        tick[i], faults[i]) for i in range(got)]

    @property
    def dropped_answers(self) -> int:
        """Messages the core could not queue (its output buffer was full): 0 on a healthy run."""
        return int(self._lib.inproc_dropped(self._h))


class InprocFirmware:
    """The in-process core seen as a firmware process (the interface the loops use)."""

    pid = os.getpid()

    def __init__(self, link: InprocLink, stderr_path: Path | None = None, keep_lines: int = 20) -> None:
        self.link = link
        self.argv = ["inproc"]
        self.lines: collections.deque[str] = collections.deque(maxlen=keep_lines)
        self._seen = 0
        self._stderr_path = stderr_path
        self.returncode: int | None = None

    def _collect(self) -> None:
        total, evs = self.link.events(self._seen)
        self._seen = total
        for name, tick, faults in evs:
            line = f"orthosis: {name} at tick {tick} (faults 0x{faults:04x})"
            self.lines.append(line)
            if self._stderr_path is not None:
                with open(self._stderr_path, "a") as f:
                    f.write(line + "\n")

    def poll(self) -> int | None:
        return self.returncode

    def alive(self) -> bool:
        return self.returncode is None

    def wait(self, timeout: float) -> int | None:
        return self.returncode

    def suspend(self) -> bool:
        self.link.suspend()
        return True

    def resume(self) -> None:
        self.link.resume()

    def stop(self, grace: float = 2.0) -> int | None:
        if self.returncode is None:
            self._collect()
            self.link.stalled = False
            self.returncode = 0
        return self.returncode

    def last_lines(self, n: int = 10) -> list[str]:
        self._collect()
        return list(self.lines)[-n:]
