"""Nothing lost, nothing mixed, nobody left behind (issue 11, items 2-4).

Process groups, signals, a full disk and unwritable output folders, one
run per output folder; hostile inputs as parametrized cases. Waits in
these tests wait for a condition (with a deadline), never for a fixed time.
"""

from __future__ import annotations

import errno
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import rig
from rig.cli import main
from rig.processes import FirmwareProcess
from rig.recorder import Recorder, read_log

LOG_FORMAT = "orthosis-hil log 1"  # the format a run log declares in /meta

ROOT = Path(rig.__file__).resolve().parents[1]  # the checkout under test


def state(pid: int) -> str | None:
    """The process's state letter, None when it is gone (a zombie counts as gone)."""
    try:
        st = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    letter = st[st.rindex(")") + 2]
    return None if letter in "ZX" else letter


def until(cond: Callable[[], Any], timeout: float = 10.0) -> Any:
    """Poll ``cond`` until it is true or ``timeout`` passes; return its last value."""
    end = time.monotonic() + timeout
    while True:
        v = cond()
        if v or time.monotonic() > end:
            return v
        time.sleep(0.01)


def script(tmp_path: Path, name: str, body: str) -> Path:
    p = tmp_path / name
    p.write_text("#!/bin/sh\n" + body)
    p.chmod(p.stat().st_mode | stat.S_IEXEC)
    return p


def child_pid(pidfile: Path) -> int:
    assert until(lambda: pidfile.is_file() and pidfile.read_text().strip()), "the child never started"
    return int(pidfile.read_text())


# -- the firmware's process group --------------------------------------------------------

def stubborn(tmp_path: Path) -> tuple[Path, Path]:
    """A firmware that ignores SIGTERM and starts a child that ignores it too."""
    pidfile = tmp_path / "child.pid"
    return script(tmp_path, "stubborn", f"trap '' TERM\nsleep 600 &\necho $! > {pidfile}\nwait\n"), pidfile


def test_stop_ends_the_whole_group_even_when_sigterm_is_ignored(tmp_path: Path) -> None:
    fw, pidfile = stubborn(tmp_path)
    p = FirmwareProcess([str(fw)])
    child = child_pid(pidfile)
    p.stop(grace=0.2)
    assert state(p.pid) is None
    assert until(lambda: state(child) is None, 2.0), f"the firmware's child {child} outlived it"


def test_stop_ends_children_of_a_firmware_that_already_exited(tmp_path: Path) -> None:
    pidfile = tmp_path / "child.pid"
    fw = script(tmp_path, "leaver", f"trap '' TERM\nsleep 600 &\necho $! > {pidfile}\n")  # exits at once
    p = FirmwareProcess([str(fw)])
    child = child_pid(pidfile)
    until(lambda: not p.alive())
    p.stop(grace=0.2)
    assert until(lambda: state(child) is None, 2.0), f"the firmware's child {child} was left behind"


def test_suspend_stops_the_whole_group_and_stop_continues_and_ends_it(tmp_path: Path) -> None:
    fw, pidfile = stubborn(tmp_path)
    p = FirmwareProcess([str(fw)])
    child = child_pid(pidfile)
    assert p.suspend() is True
    assert state(p.pid) == "T" and state(child) == "T", "SIGSTOP did not reach the whole group"
    p.resume()
    assert until(lambda: state(child) not in ("T", None))
    assert p.suspend() is True
    p.stop(grace=0.2)  # a stopped group: continued, then ended
    assert state(p.pid) is None
    assert until(lambda: state(child) is None, 2.0)


def test_suspend_says_whether_the_group_stopped(tmp_path: Path) -> None:
    """True when every process of the group is seen stopped, False when there is nothing
    to stop (a child that left the group is caught by the rig's silence check instead)."""
    p = FirmwareProcess(["sleep", "600"])
    assert p.suspend() is True
    p.stop(grace=0.2)
    assert p.suspend() is False  # nothing left to stop


RIG_THAT_DIES = """
import sys, time
sys.path.insert(0, {root!r})
from rig.processes import FirmwareProcess
p = FirmwareProcess([{fw!r}])
{stall}
print(p.pid, flush=True)
time.sleep(600)
"""


@pytest.mark.parametrize("stall", [False, True], ids=["running", "stopped"])
def test_a_sigkilled_rig_leaves_no_firmware(tmp_path: Path, stall: bool) -> None:
    fw = script(tmp_path, "fw", "trap '' TERM HUP\nexec sleep 600\n")
    code = RIG_THAT_DIES.format(root=str(ROOT), fw=str(fw), stall="p.suspend()" if stall else "")
    with subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) as rig:
        try:
            assert rig.stdout is not None
            pid = int(rig.stdout.readline())
            assert state(pid) == "T" if stall else state(pid) is not None
        finally:
            rig.kill()
            rig.wait()
    try:
        assert until(lambda: state(pid) is None, 5.0), f"firmware {pid} outlived the rig ({state(pid)})"
    finally:
        if state(pid) is not None:
            os.kill(pid, signal.SIGKILL)


def test_the_stderr_reader_survives_a_full_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """/dev/full answers every write with ENOSPC: the reader keeps the lines in memory,
    says why the copy on disk stopped, and raises nothing in its thread."""
    raised: list[BaseException | None] = []
    monkeypatch.setattr(threading, "excepthook", lambda a: raised.append(a.exc_value))
    p = FirmwareProcess(["sh", "-c", "echo one >&2; echo two >&2"], stderr_path=Path("/dev/full"))
    until(lambda: not p.alive())
    p.stop()
    assert raised == []
    assert p.last_lines() == ["one", "two"]
    assert p.stderr_error is not None and "No space left" in p.stderr_error


def test_an_unopenable_stderr_file_is_not_a_crash(tmp_path: Path) -> None:
    p = FirmwareProcess(["sh", "-c", "echo hi >&2"], stderr_path=tmp_path / "missing" / "x.log")
    until(lambda: not p.alive())
    p.stop()
    assert p.last_lines() == ["hi"] and p.stderr_error is not None



# -- signals: SIGTERM and SIGHUP end a run the way Ctrl-C does -------------------------------

def rig_cli(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "rig.cli", "run", "--no-figures", *args], cwd=ROOT,
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)


def firmware_of(rig: subprocess.Popen[str]) -> int:
    """The pid of the firmware the rig started (its child in a session of its own)."""
    def find() -> int | None:
        for t in Path(f"/proc/{rig.pid}/task").iterdir():
            for c in (t / "children").read_text().split():
                return int(c)
        return None
    pid = until(find)
    assert pid, "the rig started no firmware"
    return int(pid)


def wait_for_line(rig: subprocess.Popen[str], text: str) -> None:
    assert rig.stderr is not None
    for line in rig.stderr:
        if text in line:
            return
    raise AssertionError(f"the rig never printed {text!r}")


def mcap_records_end_cleanly(path: Path) -> int:
    """Walk the file's MCAP records; the file must end exactly at a record boundary (a log
    valid up to its last complete record). Returns the number of records."""
    data = path.read_bytes()
    assert data[:8] == b"\x89MCAP0\r\n"
    pos, n = 8, 0
    while pos < len(data):
        if data[pos:] == b"\x89MCAP0\r\n":  # the closing magic
            return n
        assert pos + 9 <= len(data), f"a record header cut at byte {pos} of {len(data)}"
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        assert pos + 9 + length <= len(data), f"a record cut at byte {pos} of {len(data)}"
        pos += 9 + length
        n += 1
    return n


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_end_a_run_like_ctrl_c(asan_firmware: Path, tmp_path: Path, sig: int) -> None:
    with rig_cli("--out", str(tmp_path), "--firmware", str(asan_firmware), "--duration", "8") as rig:
        wait_for_line(rig, "running: 25 %")
        fw = firmware_of(rig)
        rig.send_signal(sig)
        out, rest = rig.communicate(timeout=60)
        assert rig.returncode == 128 + sig, rest
    name = signal.Signals(sig).name
    assert f"rig: error: terminated ({name})" in rest and "Traceback" not in rest
    assert "pass" in out and "NO" in out
    lg = read_log(tmp_path / "run.mcap")
    assert lg.complete and len(lg) > 0
    assert lg.events[-1]["reason"] == "terminated"
    assert state(fw) is None


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_a_rig_ended_during_a_stall_leaves_no_stopped_firmware(asan_firmware: Path, tmp_path: Path,
                                                               how: str) -> None:
    with rig_cli("--out", str(tmp_path), "--firmware", str(asan_firmware), "--duration", "20",
                 "--fault", "firmware:stall@0.5s") as rig:
        fw = firmware_of(rig)
        assert until(lambda: state(fw) == "T", 30), "the stall never stopped the firmware"
        rig.send_signal(getattr(signal, how))
        _, rest = rig.communicate(timeout=60)
    try:
        assert until(lambda: state(fw) is None, 5.0), f"the firmware was left {state(fw)}"
    finally:
        if state(fw) is not None:
            os.kill(fw, signal.SIGKILL)
    lg = read_log(tmp_path / "run.mcap")
    if how == "SIGTERM":
        assert rig.returncode == 143 and "Traceback" not in rest, rest
        assert lg.complete and lg.events[-1]["reason"] == "terminated"
    else:
        assert len(lg) >= 0  # cut short, and still readable


# -- one run owns its output folder ---------------------------------------------------------

def test_a_second_run_on_the_same_folder_is_refused(asan_firmware: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    with rig_cli("--out", str(tmp_path), "--firmware", str(asan_firmware), "--duration", "3") as first:
        wait_for_line(first, "running: ")
        code = main(["run", "--out", str(tmp_path), "--firmware", str(asan_firmware), "--duration", "0.5",
                     "--no-figures"])
        err = capsys.readouterr().err
        _, rest = first.communicate(timeout=120)
        assert first.returncode == 0, rest
    assert code == 2
    assert f"output folder {tmp_path} is in use by another run (pid {first.pid})" in err
    assert "Traceback" not in err
    lg = read_log(tmp_path / "run.mcap")  # the first run's log, whole and alone
    assert lg.complete and len(lg) == 3000 and lg.events[-1]["reason"] == "completed"


HOLDER = """
import sys, time
sys.path.insert(0, {root!r})
from pathlib import Path
from rig.loop import own_out_dir
with own_out_dir(Path({out!r})):
    print("held", flush=True)
    time.sleep(600)
"""


def test_the_lock_dies_with_its_owner(tmp_path: Path) -> None:
    from rig.loop import OutputFolderError, own_out_dir

    code = HOLDER.format(root=str(ROOT), out=str(tmp_path))
    with subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) as holder:
        try:
            assert holder.stdout is not None and holder.stdout.readline() == "held\n"
            with pytest.raises(OutputFolderError, match=rf"in use by another run \(pid {holder.pid}\)"), \
                    own_out_dir(tmp_path):
                pass
        finally:
            holder.kill()
            holder.wait()
    with own_out_dir(tmp_path), own_out_dir(tmp_path):  # free again; nested in one process
        pass


# -- unwritable --out and a full disk -------------------------------------------------------

def ro_tmpfs(tmp_path: Path, opts: str) -> Path:
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "none", str(mnt)], capture_output=True,
                         check=False)
    if res.returncode:
        pytest.skip("cannot mount a tmpfs here (not root?)")
    return mnt


def umount(mnt: Path) -> None:
    subprocess.run(["umount", "-l", str(mnt)], check=False)  # lazily: never leave a mount behind


UNWRITABLE: dict[str, Callable[[Path], Path]] = {
    "a file": lambda t: (t / "f").write_text("x") and t / "f",  # type: ignore[func-returns-value]
    "a path under a file": lambda t: ((t / "f").write_text("x"), t / "f" / "out")[1],
    "/dev/null": lambda t: Path("/dev/null"),
    "a folder it cannot create": lambda t: Path("/sys/rig-out"),
    "a read-only file system": lambda t: ro_tmpfs(t, "ro,size=64k"),
}


@pytest.mark.parametrize("where", list(UNWRITABLE))
def test_an_unwritable_out_is_one_clear_line(tmp_path: Path, where: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = UNWRITABLE[where](tmp_path)
    try:
        code = main(["run", "--out", str(out), "--duration", "0.1", "--no-figures"])
    finally:
        if where == "a read-only file system":
            umount(out)
    err = capsys.readouterr().err
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.startswith("rig: error:")]
    assert len(lines) == 1 and f"output folder {out}" in lines[0], err
    assert "Traceback" not in err


def failing_writes(after: int) -> Callable[[int, Any], int]:
    """An os.write that fails with ENOSPC once ``after`` bytes are written."""
    written = [0]

    def write(fd: int, data: Any) -> int:
        if written[0] + len(data) > after:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written[0] += len(data)
        return os.write(fd, data)
    return write


def test_a_full_disk_ends_the_run_cleanly(asan_firmware: Path, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    import rig.recorder

    raised: list[BaseException | None] = []
    monkeypatch.setattr(threading, "excepthook", lambda a: raised.append(a.exc_value))
    monkeypatch.setattr(rig.recorder, "_os_write", failing_writes(300_000))
    code = main(["run", "--out", str(tmp_path), "--firmware", str(asan_firmware), "--duration", "3",
                 "--no-figures"])
    err = capsys.readouterr().err
    assert code == 1 and raised == []
    assert f"rig: error: cannot write the log {tmp_path / 'run.mcap'}: No space left on device" in err
    assert "Traceback" not in err
    assert mcap_records_end_cleanly(tmp_path / "run.mcap") > 3
    lg = read_log(tmp_path / "run.mcap")
    assert 0 < len(lg) < 3000 and not lg.complete and lg.meta["format"] == LOG_FORMAT


def test_a_really_full_tmpfs(asan_firmware: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same on a 256 KiB tmpfs: the kernel's own ENOSPC, the firmware's stderr file too."""
    mnt = ro_tmpfs(tmp_path, "size=256k")
    try:
        code = main(["run", "--out", str(mnt), "--firmware", str(asan_firmware), "--duration", "5"])
        err = capsys.readouterr().err
        assert code == 1
        assert "No space left on device" in err and "Traceback" not in err, err
        assert mcap_records_end_cleanly(mnt / "run.mcap") > 3
        assert len(read_log(mnt / "run.mcap")) > 0
    finally:
        umount(mnt)


class _Signalled(Exception):
    pass


def _write_interrupted_log(path: Path, at_line: int) -> tuple[Recorder | None, int, bool]:
    """Write a small log (ticks across several chunks, an event, the summary) and send SIGTERM
    to this process at the ``at_line``-th line the recorder or the MCAP writer runs; the handler
    raises, as the rig's does, and the writing stops there (then close(), as the rig does).
    Returns the recorder, how many lines ran in all (at_line < 0: no signal) and whether the
    handler raised."""
    import rig.recorder
    from rig.recorder import TICK_FIELDS

    mcap_dir = str(Path(sys.modules["mcap.writer"].__file__ or "").parent)
    ours = rig.recorder.__file__
    n_fields = sum(c for _, _, c in TICK_FIELDS)
    count = [0]
    raised = [False]

    def trace(frame: Any, event: str, arg: Any) -> Any:
        f = frame.f_code.co_filename
        if f != ours and not f.startswith(mcap_dir):
            return None
        if event == "line":
            count[0] += 1
            if count[0] == at_line:
                os.kill(os.getpid(), signal.SIGTERM)
        return trace

    def handler(_sig: int, _frame: Any) -> None:
        raised[0] = True
        raise _Signalled

    old = signal.signal(signal.SIGTERM, handler)
    rec: Recorder | None = None
    try:
        sys.settrace(trace)
        try:
            rec = Recorder(path, {"format": LOG_FORMAT, "scenario": "x", "tick_rate_hz": 1000},
                           chunk_size=2048)
            for k in range(40):
                rec.tick(k * 1_000_000, (k, k / 1000) + (0,) * (n_fields - 2))
                if k == 9:
                    rec.event(k * 1_000_000, "mark", k=k)
            rec.close()
        except _Signalled:
            pass
        finally:
            sys.settrace(None)
        if rec is not None:
            rec.close()  # what the rig does on its way out
    except _Signalled:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
    return rec, count[0], raised[0]


def test_a_signal_at_any_line_of_the_log_writer_leaves_a_readable_log(tmp_path: Path) -> None:
    """Ctrl-C, SIGTERM and SIGHUP may come at any moment of a tick's write, a chunk's flush or the
    summary's: the log still reads back whole, with every tick the recorder counted."""
    _, lines, _ = _write_interrupted_log(tmp_path / "all.mcap", -1)
    assert lines > 200
    full = read_log(tmp_path / "all.mcap")
    assert full.complete and len(full) == 40
    bad = []
    for at in range(1, lines + 1, max(1, lines // 400)):
        path = tmp_path / f"cut{at}.mcap"
        rec, _, raised = _write_interrupted_log(path, at)
        assert raised, f"the signal at line {at} was lost"
        if rec is None:  # before the recorder existed
            continue
        mcap_records_end_cleanly(path)
        lg = read_log(path)
        if not (lg.complete and len(lg) == rec.ticks and lg.meta.get("format") == LOG_FORMAT):
            bad.append((at, lg.complete, len(lg), rec.ticks))
        path.unlink()
    assert bad == [], f"(line, complete, ticks read, ticks counted): {bad[:5]} of {len(bad)}"


def _varied_log(path: Path, direct: bool) -> Recorder:
    """A log of 700 ticks over several chunks (2 KiB: about 6 ticks a chunk, and the last
    chunk partial), with events between the ticks; ``direct=False`` makes the recorder hand
    every tick to ``Writer.add_message``."""
    from rig.recorder import TICK_FIELDS

    rec = Recorder(path, {"format": LOG_FORMAT, "scenario": "x", "tick_rate_hz": 1000}, chunk_size=2048)
    if not direct:
        rec._direct = None
    kinds = [t for _, t, c in TICK_FIELDS for _ in range(c)][2:]
    for k in range(700):
        rest = [(k * 7 + i) % 251 for i in range(len(kinds))]
        rec.tick(k * 1_000_000,
                 (k, k / 1000, *(v * 0.5 if t == "float64" else v for v, t in zip(rest, kinds, strict=True))))
        if k % 97 == 13:
            rec.event(k * 1_000_000, "mark", k=k)
    rec.close()
    return rec


def test_ticks_added_to_the_chunk_directly_write_the_bytes_add_message_writes(tmp_path: Path) -> None:
    """The recorder adds its tick records to the MCAP writer's open chunk itself (a Writer.add_message
    call a tick was half of the recorder's cost): the file is byte for byte the one add_message
    writes -- records, message indexes, chunk indexes, statistics -- and the path is in use with
    the installed mcap (if an mcap release moved its chunk, this says so instead of the rig
    silently slowing down)."""
    a = _varied_log(tmp_path / "direct.mcap", direct=True)
    _varied_log(tmp_path / "add_message.mcap", direct=False)
    assert a._direct is not None, "this mcap version's Writer keeps its chunk elsewhere (rig/recorder.py)"
    assert (tmp_path / "direct.mcap").read_bytes() == (tmp_path / "add_message.mcap").read_bytes()
    lg = read_log(tmp_path / "direct.mcap")
    assert lg.complete and len(lg) == 700 and list(lg["tick"][:3]) == [0, 1, 2]
    assert [e["k"] for e in lg.events] == [k for k in range(700) if k % 97 == 13]


# -- rig report and rig estimate refuse what is not a log -------------------------------------

def small_log(path: Path, ticks: int = 50) -> Path:
    from rig.recorder import TICK_FIELDS

    rec = Recorder(path, {"format": LOG_FORMAT, "scenario": "x", "tick_rate_hz": 1000})
    n = sum(c for _, _, c in TICK_FIELDS)
    for k in range(ticks):
        rec.tick(k * 1_000_000, (k, k / 1000) + (0,) * (n - 2))
    rec.close()
    return path


NOT_LOGS: dict[str, Callable[[Path], bytes]] = {
    "garbage": lambda t: os.urandom(4096),
    "empty": lambda t: b"",
    "a truncated header": lambda t: small_log(t / "real.mcap").read_bytes()[:20],
    "cut before its first chunk": lambda t: small_log(t / "real.mcap").read_bytes()[:40],
    "JSON": lambda t: b'{"format": "orthosis-hil log 1"}',
}


@pytest.mark.parametrize("what", list(NOT_LOGS))
@pytest.mark.parametrize("command", ["report", "estimate"])
def test_report_and_estimate_refuse_what_is_not_a_log(tmp_path: Path, what: str, command: str,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad" / "run.mcap"
    bad.parent.mkdir()
    bad.write_bytes(NOT_LOGS[what](tmp_path))
    code = main([command, str(bad)])
    cap = capsys.readouterr()
    assert code == 2, cap
    assert "not a run log" in cap.err and "Traceback" not in cap.err
    assert "wrote" not in cap.out


def test_report_still_reads_a_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = small_log(tmp_path / "run.mcap")
    assert main(["report", str(log)]) == 0
    assert "wrote" in capsys.readouterr().out


# -- one validation for every door -----------------------------------------------------------

GOOD = (ROOT / "scenarios" / "lateral_bending.toml").read_text()
PUSH = ('\n[[fixtures]]\ntype = "patient_push"\nstiffness = {k}\nstart = 1.0\nrise = {rise}\nhold = 1.0\n'
        'fall = 0.5\n')
FORCE = '\n[[fixtures]]\ntype = "patient_force"\nprofile = "{prof}"\namplitude = {a}\n{extra}\n'

#: id -> (edit of lateral_bending.toml as text, regex the error must match)
HOSTILE_FILES: dict[str, tuple[Callable[[str], str], str]] = {
    "waypoint time nan": (lambda t: t.replace("[7.0, -20.0, 0.0]", "[nan, -20.0, 0.0]"),
                          r"therapy\.waypoints\[4\]\[0\]: expected a finite number, got nan"),
    "waypoint angle nan": (lambda t: t.replace("[7.0, -20.0, 0.0]", "[7.0, nan, 0.0]"),
                           r"therapy\.waypoints\[4\]\[1\]: expected a finite number"),
    "waypoint angle -inf": (lambda t: t.replace("[7.0, -20.0, 0.0]", "[7.0, 0.0, -inf]"),
                            r"therapy\.waypoints\[4\]\[2\]: expected a finite number, got -inf"),
    "waypoint angle past the end stop": (lambda t: t.replace("[7.0, -20.0, 0.0]", "[7.0, -60.0, 0.0]"),
                                         r"therapy\.waypoints\[4\]: angles .* outside the joint range"),
    "duration inf": (lambda t: t.replace("duration = 20.0", "duration = inf"), r"scenario\.duration"),
    "seed 2^32": (lambda t: t.replace("seed = 1", "seed = 4294967296"), r"scenario\.seed"),
    "gain 1e300": (lambda t: t.replace('preset = "tuned"', 'preset = "tuned"\nparams = { KP1 = 1e300 }'),
                   r"controller\.params\.KP1: 1e\+300 does not fit the wire"),
    "gain 3.5e38": (lambda t: t.replace('preset = "tuned"', 'preset = "tuned"\nparams = { KD2 = -3.5e38 }'),
                    r"controller\.params\.KD2: -3\.5e\+38 does not fit the wire \(PARAM\.value is a 32-bit"),
    "gain nan": (lambda t: t.replace('preset = "tuned"', 'preset = "tuned"\nparams = { KP1 = nan }'),
                 r"controller\.params\.KP1: expected a finite number"),
    "phantom stiffness 1e12 N/m": (lambda t: t.replace('type = "spring_phantom"',
                                                       'type = "spring_phantom"\nstiffness = 1e12'),
                                   r"fixtures\[0\]\.stiffness: expected a number from 0\.0 to"),
    "push stiffness 1e12 N/m": (lambda t: t + PUSH.format(k="1e12", rise=0.3), r"fixtures\[1\]\.stiffness"),
    "push rise 0 s": (lambda t: t + PUSH.format(k=100, rise=0),
                      r"fixtures\[1\]\.rise: expected a number > 0"),
    "ramp rise 0 s (a division by zero)": (lambda t: t + FORCE.format(prof="ramp", a=1, extra="rise = 0"),
                                           r"fixtures\[1\]\.rise"),
    "spasm period 0 s": (lambda t: t + FORCE.format(prof="spasm", a=1, extra="period = 0"),
                         r"fixtures\[1\]\.period"),
    "ou tau 0 s": (lambda t: t + FORCE.format(prof="ou", a=1, extra="tau = 0"), r"fixtures\[1\]\.tau"),
    "force 1e300 N": (lambda t: t + FORCE.format(prof="step", a="1e300", extra=""),
                      r"fixtures\[1\]\.amplitude: expected a number from"),
    "zero direction": (lambda t: t + FORCE.format(prof="step", a=1, extra="direction = [0, 0, 0]"),
                       r"fixtures\[1\]\.direction: expected a direction \(a non-zero vector\)"),
    "direction of booleans": (lambda t: t + FORCE.format(prof="step", a=1, extra="direction = [true, 0, 0]"),
                              r"fixtures\[1\]\.direction: expected a list of 3 numbers"),
    "attachment 1e300 m": (lambda t: t + FORCE.format(prof="step", a=1, extra="attachment = [1e300, 0, 0]"),
                           r"fixtures\[1\]\.attachment"),
    "frequency 1e300 Hz": (lambda t: t + FORCE.format(prof="tremor", a=1, extra="frequency = 1e300"),
                           r"fixtures\[1\]\.frequency"),
    "count 1e300": (lambda t: t + FORCE.format(prof="spasm", a=1, extra="count = 1e300"),
                    r"fixtures\[1\]\.count: expected an integer"),
    "initial angle 1000 deg": (lambda t: t + "\n[initial]\nq_deg = [1000.0, 0.0]\n",
                               r"initial\.q_deg: \[1000\.0, 0\.0\] is outside the joint range, q1 -45\.\.45"),
    "initial angle nan": (lambda t: t + "\n[initial]\nq_deg = [0.0, nan]\n",
                          r"initial\.q_deg\[1\]: expected a finite number"),
    "fault start 1e400 s (inf)": (lambda t: t + '\n[[faults]]\nspec = "pot1:open@1e400s"\n',
                                  r"faults\[0\]: fault 'pot1:open@1e400s': its start must be finite"),
    "a 100 KB fault spec": (lambda t: t + f'\n[[faults]]\nspec = "pot1:{"x" * 100_000}"\n',
                            r"faults\[0\]\.spec: a string of 100005 characters"),
    "deep nesting (a RecursionError)": (lambda t: t + "\n[initial]\nq_deg = " + "[" * 5000 + "]" * 5000,
                                        r"nested too deeply for TOML"),
    "nesting beyond the schema": (lambda t: t + "\n[initial]\nq_deg = [[[[[[1]]]]]]\n",
                                  r"initial\.q_deg\[0\]\[0\]\[0\]: nested deeper than any field"),
    "150 KB of waypoints": (lambda t: t.replace("waypoints = [", "waypoints = [" + "[0, 0, 0], " * 10**4),
                            r"therapy\.waypoints: an array of 100\d\d items; at most"),
    "a control character in the description": (
        lambda t: t.replace('description = "', 'description = "\\u001b[2J'),
        r"scenario\.description: expected one line of text"),
    "an absolute name": (lambda t: t.replace('name = "lateral_bending"', 'name = "/tmp/x"'),
                         r"scenario\.name: expected a name"),
    "a name that climbs out": (lambda t: t.replace('name = "lateral_bending"', 'name = "../../../tmp/x"'),
                               r"scenario\.name: expected a name"),
    "a name with a separator": (lambda t: t.replace('name = "lateral_bending"', 'name = "runs/x"'),
                                r"scenario\.name: expected a name"),
    "the name ..": (lambda t: t.replace('name = "lateral_bending"', 'name = ".."'), r"scenario\.name"),
    "a hidden name": (lambda t: t.replace('name = "lateral_bending"', 'name = ".x"'), r"scenario\.name"),
    "an empty name": (lambda t: t.replace('name = "lateral_bending"', 'name = ""'), r"scenario\.name"),
    "a profile path that climbs out": (
        lambda t: t.replace('profile = "cervical_orthosis"', 'profile = "../../../../tmp/evil"'),
        r"scenario\.profile: expected a name"),
    "an absolute profile path": (
        lambda t: t.replace('profile = "cervical_orthosis"', 'profile = "/etc/passwd"'),
                                 r"scenario\.profile: expected a name"),
    "a profile file that is not next to the scenario": (
        lambda t: t.replace('profile = "cervical_orthosis"', 'profile = "cervical_orthosis.toml"'),
        r"scenario\.profile: no file 'cervical_orthosis\.toml' next to the scenario .*--profile PATH"),
}


@pytest.mark.parametrize("case", list(HOSTILE_FILES))
def test_rig_check_refuses_hostile_values_naming_the_field(tmp_path: Path, case: str,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    edit, match = HOSTILE_FILES[case]
    text = edit(GOOD)
    assert text != GOOD, "the edit did not apply"
    f = tmp_path / "s.toml"
    f.write_text(text)
    code = main(["check", str(f)])
    err = capsys.readouterr().err
    assert code == 2, err
    import re

    assert re.search(match, err), err[:500]
    assert len(err) < 600, f"the error echoes the input ({len(err)} characters)"
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize(("case", "data", "match"), [
    ("invalid UTF-8", GOOD.encode().replace(b"# The default", b"# Th\xe9 default"),
     r"not UTF-8: byte 0xe9 at line \d+"),
    ("a byte-order mark", b"\xef\xbb\xbf" + GOOD.encode(), r"starts with a byte-order mark"),
    ("NUL bytes", GOOD.encode() + b"\x00\x00", r"TOML syntax error"),
    ("2 MB", GOOD.encode() + b"#" * 2_000_000 + b"\n", r"\d+ bytes; a scenario file is at most"),
], ids=lambda v: v if isinstance(v, str) and len(v) < 30 else "")
def test_rig_check_refuses_files_that_are_not_scenario_text(tmp_path: Path, case: str, data: bytes,
                                                            match: str,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    import re

    f = tmp_path / "s.toml"
    f.write_bytes(data)
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and len(err) < 400 and "Traceback" not in err, err[:400]


#: flags -> what the one error line must say; each refused before anything starts
HOSTILE_FLAGS: dict[str, tuple[list[str], str]] = {
    "--seed -1": (["--seed", "-1"], "--seed: expected an integer from 0 to 4294967295, got -1"),
    "--seed 2^32": (["--seed", "4294967296"], "--seed: expected an integer from 0 to 4294967295"),
    "--duration nan": (["--duration", "nan"], "--duration: expected a number of seconds > 0 and <= 86400"),
    "--duration inf": (["--duration", "inf"], "--duration: expected a number of seconds"),
    "--duration 1e9": (["--duration", "1e9"], "--duration: expected a number of seconds > 0 and <= 86400"),
    "--duration 0": (["--duration", "0"], "--duration: expected a number of seconds > 0"),
    "--fault nan": (["--fault", "pot1:noise=nan"], "--fault 1: fault 'pot1:noise=nan'"),
    "--fault inf start": (["--fault", "pot1:open@1e400s"], "--fault 1: fault 'pot1:open@1e400s': its start"),
    "--fault 100 KB": (["--fault", "x" * 100_000], "--fault 1: a fault spec of 100000 characters"),
    "--link pty://?baud=9600": (["--link", "pty://?baud=9600"], "a pty link takes no options"),
    "--profile missing": (["--profile", "/nonexistent/p.toml"], "--profile: device profile"),
    "--out a file": (["--out", "/dev/null"], "output folder /dev/null: it is a file, not a folder"),
}


@pytest.mark.parametrize("case", list(HOSTILE_FLAGS))
def test_rig_run_flags_go_through_the_same_checks(tmp_path: Path, case: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    flags, expect = HOSTILE_FLAGS[case]
    if "--out" not in flags:
        flags = [*flags, "--out", str(tmp_path / "out")]
    code = main(["run", "--no-figures", *flags])
    err = capsys.readouterr().err
    assert code == 2, err[:500]
    lines = [ln for ln in err.splitlines() if ln.startswith("rig: error:")]
    assert len(lines) == 1 and expect in lines[0], err[:500]
    assert len(err) < 600 and "Traceback" not in err
    assert not (tmp_path / "out" / "run.mcap").exists()


def test_a_profile_from_elsewhere_is_given_on_the_command_line(asan_firmware: Path, tmp_path: Path) -> None:
    prof = tmp_path / "my_orthosis.toml"
    text = (ROOT / "virtual_device" / "profiles" / "cervical_orthosis.toml").read_text()
    prof.write_text(text.replace('name = "[GV2019] cervical orthosis"', 'name = "my orthosis"', 1))
    code = main(["run", "--profile", str(prof), "--duration", "0.3", "--out", str(tmp_path / "o"),
                 "--firmware", str(asan_firmware), "--no-figures", "--json"])
    assert code in (0, 1)
    assert read_log(tmp_path / "o" / "run.mcap").meta["profile"] == "my orthosis"


def test_an_escaping_name_writes_nothing_outside(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """`rig run` with the default output folder (runs/<name>): nothing is created for a name
    that is a path."""
    monkeypatch.chdir(tmp_path / ".")
    target = tmp_path / "escaped"
    f = tmp_path / "s.toml"
    f.write_text(GOOD.replace('name = "lateral_bending"', f'name = "../{target.name}"'))
    assert main(["run", str(f), "--duration", "0.1"]) == 2
    assert "scenario.name: expected a name" in capsys.readouterr().err
    assert not target.exists() and not (tmp_path / "runs").exists()


def test_a_stall_stops_a_firmware_behind_a_wrapper(asan_firmware: Path, tmp_path: Path) -> None:
    """firmware:stall stops the firmware's whole process group: a firmware started by a
    shell really falls silent (the stall is applied, not reported as missed)."""
    from rig.faults import parse_fault
    from rig.loop import Run
    from rig.scenario import load_scenario

    wrapper = script(tmp_path, "wrapper.sh", f'{asan_firmware} "$@" &\nwait\n')
    sc = load_scenario("lateral_bending")
    sc.duration = 1.0
    sc.firmware.command_timeout_s = 0.2
    res = Run(sc, tmp_path / "out", firmware=wrapper, faults=[parse_fault("firmware:stall@0.3s")]).execute()
    assert res.error is not None and "stopped answering" in res.error, res.failures
    assert not any("not applied" in f for f in res.failures), res.failures
