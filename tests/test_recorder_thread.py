"""The recorder's writer thread: ticks go into a preallocated ring on the caller's thread; the
chunks are compressed and written on the writer thread; the bytes do not depend on the threads'
timing; a full disk and a stalled writer are handled (rig/recorder.py)."""

from __future__ import annotations

import errno
import os
import random
import threading
import time
import tracemalloc
from pathlib import Path
from typing import Any

import lz4.frame
import pytest

import rig.recorder
from rig.recorder import LOG_FORMAT, LogWriteError, Recorder, read_log, tick_layout

META = {"format": LOG_FORMAT, "scenario": "x", "tick_rate_hz": 1000}


def row(k: int, n_joints: int = 2) -> tuple[Any, ...]:
    kinds = [t for _, t, c in tick_layout(n_joints).fields for _ in range(c)][2:]
    rest = [(k * 7 + i) % 251 for i in range(len(kinds))]
    return (k, k / 1000, *(v * 0.5 if t == "float64" else v for v, t in zip(rest, kinds, strict=True)))


def write_log(path: Path, ticks: int = 700, *, chunk_size: int = 2048, direct: bool = True,
              pause: random.Random | None = None, n_joints: int = 2) -> Recorder:
    """Ticks with events between them; ``pause`` sleeps at random between the calls, so the
    writer thread runs at other moments than without it."""
    rec = Recorder(path, META, chunk_size=chunk_size, n_joints=n_joints)
    if not direct:
        rec._direct = None
    for k in range(ticks):
        rec.tick(k * 1_000_000, row(k, n_joints))
        if k % 97 == 13:
            rec.event(k * 1_000_000, "mark", k=k)
        if pause is not None and pause.random() < 0.05:
            time.sleep(pause.random() * 0.003)
    rec.close()
    return rec


def test_chunks_are_compressed_and_written_off_the_calling_thread(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The caller's thread (the paced loop) neither compresses nor writes a chunk: after the
    header, every LZ4 call and every write of the log is the writer thread's."""
    me = threading.get_ident()
    compressed: list[int] = []
    written: list[int] = []
    real_compress, real_write = lz4.frame.compress, rig.recorder._os_write

    def compress(data: Any, *a: Any, **kw: Any) -> bytes:
        compressed.append(threading.get_ident())
        return real_compress(data, *a, **kw)

    def write(fd: int, data: Any) -> int:
        written.append(threading.get_ident())
        return real_write(fd, data)

    monkeypatch.setattr(lz4.frame, "compress", compress)
    monkeypatch.setattr(rig.recorder, "_os_write", write)
    rec = Recorder(tmp_path / "a.mcap", META, n_joints=2)
    header_writes = len(written)
    for k in range(2000):
        rec.tick(k * 1_000_000, row(k))
    rec.event(2000 * 1_000_000, "end")
    rec.close()
    assert len(compressed) >= 10, "the ticks should span several chunks"
    assert me not in compressed, "a chunk was compressed on the caller's thread"
    assert me not in written[header_writes:], "a chunk was written on the caller's thread"
    lg = read_log(tmp_path / "a.mcap")
    assert lg.complete and len(lg) == 2000 and list(lg["tick"][-3:]) == [1997, 1998, 1999]


def test_a_tick_keeps_nothing_allocated(tmp_path: Path) -> None:
    """A tick goes into the ring preallocated with the recorder: ticks on the caller's side leave
    no memory block of the recorder's behind (the bytes of a packed record held until a
    hand-over were one a tick)."""
    rec = Recorder(tmp_path / "a.mcap", META, n_joints=2)
    rows = [row(k) for k in range(20)]  # fewer than a hand-over: the writer is not woken
    tracemalloc.start()
    try:
        for k, r in enumerate(rows):
            rec.tick(k * 1_000_000, r)
        snap = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    ours = snap.filter_traces([tracemalloc.Filter(True, rig.recorder.__file__)])
    held = sum(s.size for s in ours.statistics("lineno"))
    rec.close()
    assert held == 0, f"{held} bytes allocated by rig/recorder.py are alive after 20 ticks"
    assert len(read_log(tmp_path / "a.mcap")) == 20


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_bytes_do_not_depend_on_the_threads_timing(tmp_path: Path, seed: int) -> None:
    """With pauses between the calls (the writer thread then runs at other moments, or between
    a hand-over's ticks), the file is byte for byte the one written without, and the one
    add_message writes."""
    write_log(tmp_path / "plain.mcap")
    write_log(tmp_path / "paused.mcap", pause=random.Random(seed))
    write_log(tmp_path / "add_message.mcap", direct=False, pause=random.Random(seed + 10))
    plain = (tmp_path / "plain.mcap").read_bytes()
    assert (tmp_path / "paused.mcap").read_bytes() == plain
    assert (tmp_path / "add_message.mcap").read_bytes() == plain
    lg = read_log(tmp_path / "plain.mcap")
    assert lg.complete and len(lg) == 700
    assert [e["k"] for e in lg.events] == [k for k in range(700) if k % 97 == 13]


def test_a_stalled_writer_makes_the_caller_wait_and_loses_nothing(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The ring holds a few chunks; with the writer thread stalled the caller waits for room
    instead of overwriting ticks not yet written."""
    gate = threading.Event()
    real_feed = Recorder._feed_slots

    def slow_feed(self: Recorder, *a: Any) -> None:
        gate.wait(10)
        real_feed(self, *a)

    monkeypatch.setattr(Recorder, "_feed_slots", slow_feed)
    rec = Recorder(tmp_path / "a.mcap", META, chunk_size=2048, n_joints=2)
    ticks = 3 * rec._cap
    done = threading.Event()

    def produce() -> None:
        for k in range(ticks):
            rec.tick(k * 1_000_000, row(k))
        done.set()

    t = threading.Thread(target=produce)
    t.start()
    time.sleep(0.3)
    assert not done.is_set(), "the caller ran on over ticks the writer had not taken"
    gate.set()
    t.join(20)
    rec.close()
    lg = read_log(tmp_path / "a.mcap")
    assert lg.complete and len(lg) == ticks
    assert (lg["tick"] == range(ticks)).all()
    assert (lg["q"][:, 0] == [row(k)[2] for k in range(ticks)]).all()


def test_a_full_disk_on_the_writer_thread_is_raised_once_to_the_caller(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    raised: list[BaseException | None] = []
    monkeypatch.setattr(threading, "excepthook", lambda a: raised.append(a.exc_value))
    written = [0]
    real_write = rig.recorder._os_write

    def write(fd: int, data: Any) -> int:
        if written[0] + len(data) > 20_000:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written[0] += len(data)
        return real_write(fd, data)

    monkeypatch.setattr(rig.recorder, "_os_write", write)
    path = tmp_path / "a.mcap"
    rec = Recorder(path, META, n_joints=2)
    got: LogWriteError | None = None
    for k in range(100_000):
        try:
            rec.tick(k * 1_000_000, row(k))
        except LogWriteError as err:
            got = err
            break
        time.sleep(0.00001 if k % 32 == 0 else 0)
    assert got is not None and str(got).startswith(f"cannot write the log {path}: No space left on device")
    assert k < 5000, f"the error reached the caller only {k} ticks later"
    rec.event(k * 1_000_000, "end")  # after the error: nothing, and no second raise
    rec.close()
    assert raised == []
    lg = read_log(path)
    assert 0 < len(lg) < k and not lg.complete and lg.meta["format"] == LOG_FORMAT
