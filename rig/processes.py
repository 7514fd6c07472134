"""The firmware as a process: build it, start it, watch it, end it.

Nothing is left behind. The firmware starts in a session and process group
of its own, so that everything it starts (a wrapper script's child, say)
is signalled with it: ``suspend`` stops the whole group (and says whether it
stopped), ``stop`` continues it, sends SIGTERM to the group, then SIGKILL to
whatever is left after a grace period, and reaps the child.

If the rig dies (even by SIGKILL, with the firmware stopped by a stall),
two things end the firmware. The child asks the kernel for SIGKILL at the
rig's death (PR_SET_PDEATHSIG), which a firmware may replace with its own
choice (the project's asks for SIGTERM, which a stopped process never acts
on) and which does not reach a wrapper's children. So a guardian, a
``/bin/sh`` in a session of its own, holds the read end of a pipe whose only
writer is the rig: when the rig dies the pipe closes and the guardian sends
SIGCONT and SIGKILL to the firmware's whole group; when the rig ends the
firmware itself, it tells the guardian so and the guardian exits. The host
firmware also exits when its pty hangs up. The stderr reader never raises: a full disk loses the copy on
disk, not the last lines kept in memory.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import IO, Any

from rig.errors import FirmwareBuildError, FirmwareError

FIRMWARE_DIR = Path(os.environ.get("ORTHOSIS_FIRMWARE_DIR",
                                   Path(__file__).resolve().parents[1] / "firmware"))
VARIANTS = ("host", "host-asan", "qemu")


def _default_joints() -> int:
    from virtual_device.profile import DEFAULT_PROFILE, load_profile

    return len(load_profile(DEFAULT_PROFILE).joints)


#: the joint count of the firmware's default build: the default profile's (the orthosis's; the
#: committed firmware/core/gen is generated for it); any other is built with NJ=<n>
DEFAULT_JOINTS = _default_joints()


def _device(n_joints: Any) -> tuple[int, Any]:
    """(joint count, firmware_link DeviceSpec or None for a plain int count) of ``n_joints``,
    an int or a DeviceSpec; a plain spec is its int."""
    if isinstance(n_joints, int):
        return n_joints, None
    return (n_joints.n_joints, None) if n_joints.plain else (n_joints.n_joints, n_joints)


def build_dir(variant: str, n_joints: Any = DEFAULT_JOINTS) -> Path:
    """Where ``make`` puts a build: build/<variant>, or build/<variant>-nj<n> for N joints, or
    build/<variant>-<spec.tag> for a DeviceSpec with torque drives or extras."""
    n, spec = _device(n_joints)
    if spec is not None:
        return FIRMWARE_DIR / "build" / f"{variant}-{spec.tag}"
    return FIRMWARE_DIR / "build" / (variant if n == DEFAULT_JOINTS else f"{variant}-nj{n}")


def build_firmware(variant: str = "host", quiet: bool = True, n_joints: Any = DEFAULT_JOINTS) -> Path:
    """Run the incremental build; return the binary (for ``qemu``: the build's folder's
    ``orthosis.elf``; rig/targets.py picks the ELF). A device of ``n_joints`` joints other than
    the default profile's: ``make NJ=<n>`` into build/<variant>-nj<n>; a DeviceSpec with torque
    drives or extras: ``make spec.make_args()`` into build/<variant>-<spec.tag> (the ARM build
    too: ``make qemu NJ=..`` into build/qemu-<tag>). Raises FirmwareBuildError."""
    device = n_joints
    n_joints, spec = _device(device)
    if variant not in VARIANTS:
        raise ValueError(f"unknown firmware variant {variant!r}; known: {', '.join(VARIANTS)}")
    if variant == "qemu":
        from rig import targets

        missing = targets.missing_tools()
        if missing:
            raise FirmwareBuildError(targets.missing_message(missing))
        cmd = ["make", "-C", str(FIRMWARE_DIR), "qemu", "-j2"]
        what, binary = "ARM firmware", "orthosis.elf"
    else:
        cmd = ["make", "-C", str(FIRMWARE_DIR), f"VARIANT={variant}", "-j2"]
        what, binary = "firmware", "orthosis"
    if spec is not None:
        cmd[-1:-1] = spec.make_args()
        what = f"{n_joints}-joint {what} ({spec.tag})"
    elif n_joints != DEFAULT_JOINTS:
        cmd.insert(-1, f"NJ={n_joints}")
        what = f"{n_joints}-joint {what}"
    if quiet:
        cmd.append("-s")
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except FileNotFoundError as err:
        raise FirmwareBuildError("`make` is not installed; install make and gcc") from err
    if res.returncode != 0:
        tail = "\n".join((res.stdout + res.stderr).strip().splitlines()[-25:])
        raise FirmwareBuildError(f"{what} build failed ({' '.join(cmd)}):\n{tail}")
    out = build_dir(variant, device) / binary
    if (n_joints != DEFAULT_JOINTS or spec is not None) and not out.is_file():
        raise FirmwareBuildError(f"{' '.join(cmd)} built no {out}: this firmware tree has no "
                                 f"{n_joints}-joint build (firmware/Makefile NJ=<n>)")
    return out


def resolve_firmware(spec: str | Path | None, n_joints: Any = DEFAULT_JOINTS) -> Path:
    """``None``/``native`` -> the optimised host build, ``native-asan`` ->
    the sanitizer build, ``inproc`` -> the core's shared library (all built when
    missing or stale), ``qemu``, ``qemu-uart`` or ``PATH.elf`` -> a launcher of the ARM
    build under QEMU, else a path. ``n_joints``: the device's joint count, which picks the
    build (``make NJ=<n>`` for any but the default profile's, the QEMU targets' too); or the
    device's DeviceSpec (firmware_link.devicecat), which picks the build of its drives."""
    if spec in (None, "native"):
        return build_firmware("host", n_joints=n_joints)
    if spec == "inproc":
        return build_firmware("host", n_joints=n_joints).parent / "libfwcore.so"
    if spec == "native-asan":
        return build_firmware("host-asan", n_joints=n_joints)
    from rig import targets  # qemu, qemu-uart, PATH.elf: the ARM build under QEMU (rig/targets.py)

    if targets.is_target(spec):
        return targets.resolve_target(spec, n_joints)
    p = Path(spec)
    if not p.is_file() or not os.access(p, os.X_OK):
        raise FirmwareError(f"firmware {spec}: not an executable file (or use 'native', 'native-asan', "
                            "'inproc', 'qemu', 'qemu-uart')")
    return p


def firmware_link_url(spec: str | Path | None, url: str) -> str:
    """The link to open for firmware ``spec`` when the user asked for ``url``: the default
    ``pty`` becomes ``dgram`` for a QEMU target built with the datagram link (``qemu``;
    rig/targets.py), and ``dgram`` is refused for anything else."""
    from rig import targets

    wants = targets.link_for(spec) if spec is not None and targets.is_target(spec) else None
    if url in ("pty", "pty://") and wants == "dgram":
        return "dgram"
    if url in ("dgram", "dgram://") and wants != "dgram":
        raise FirmwareError(f"--link dgram: firmware {spec or 'native'} does not speak the datagram link; "
                            "use --firmware qemu (the ARM build with the LAN9118 link), or --link pty")
    if url not in ("pty", "pty://") and wants == "dgram":
        raise FirmwareError(f"--link {url}: firmware {spec} speaks the datagram link only; "
                            "use --link dgram (or leave --link out), or --firmware qemu-uart for a tty")
    return url


def start_on_link(link: object, spec: str | Path | None, stderr_path: Path | None,
                  n_joints: Any = DEFAULT_JOINTS) -> FirmwareProcess | None:
    """Firmware ``spec`` started on ``link``: a pty's slave (``--device``) or a datagram
    link's socket (``--dgram-fd``, the ARM build under QEMU); None for any other link
    (a real board runs its own)."""
    from firmware_link.dgram_link import DatagramLink
    from firmware_link.links import PtyLink

    if isinstance(link, DatagramLink):
        return FirmwareProcess([str(resolve_firmware(spec, n_joints)), "--dgram-fd", str(link.peer_fd)],
                               stderr_path=stderr_path, pass_fds=(link.peer_fd,))
    if isinstance(link, PtyLink):
        return FirmwareProcess([str(resolve_firmware(spec, n_joints)), "--device", link.slave_path],
                               stderr_path=stderr_path)
    return None


def release_link(link: object) -> None:
    """Once the firmware holds its end of ``link``, close the rig's copy of it, so that the
    firmware's exit shows up as a closed link (a pty's hang-up, a datagram refused)."""
    from firmware_link.dgram_link import DatagramLink
    from firmware_link.links import PtyLink

    if isinstance(link, PtyLink):
        link.release_slave()
    elif isinstance(link, DatagramLink):
        link.release_peer()


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_prctl: Any
try:  # resolved here, not in the forked child
    _prctl = ctypes.CDLL(None, use_errno=True).prctl
except (OSError, AttributeError):  # not Linux: the pty hang-up still ends the firmware
    _prctl = None


def _child_setup(parent: int) -> None:
    """In the child, before exec: die with the rig, by SIGKILL, which also ends a stopped
    process. (The kernel sends it when the thread that started the child ends: Run
    starts the firmware from the thread that runs it.)"""
    if _prctl is not None:
        _prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the rig died before prctl took effect
        os._exit(1)


def group_members(pgid: int) -> dict[int, str]:
    """pid -> state letter (R, S, T, Z, ...) of every process in process group ``pgid``."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
        if int(fields[2]) == pgid:
            out[int(d.name)] = fields[0]
    return out


GUARDIAN = "read -r _ || {{ kill -s CONT -- -{pgid}; kill -s KILL -- -{pgid}; }} 2>/dev/null"


def _start_guardian(pgid: int) -> tuple[subprocess.Popen[bytes] | None, int | None]:
    """The guardian of process group ``pgid`` (see the module's docstring): (process, the
    write end of its pipe), or (None, None) where no shell can be started."""
    r, w = os.pipe2(os.O_CLOEXEC)
    try:
        guard = subprocess.Popen(["/bin/sh", "-c", GUARDIAN.format(pgid=pgid)], stdin=r,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                 start_new_session=True)
    except OSError:
        os.close(w)
        return None, None
    finally:
        os.close(r)
    return guard, w


class FirmwareProcess:
    """One running firmware in a process group of its own; its stderr is kept (last
    lines) and saved to a file."""

    def __init__(self, argv: list[str], stderr_path: Path | None = None, keep_lines: int = 20,
                 pass_fds: tuple[int, ...] = ()) -> None:
        self.argv = argv
        env = dict(os.environ)
        # a sanitizer report must end the process with a visible status
        env.setdefault("ASAN_OPTIONS", "abort_on_error=0:exitcode=86:detect_leaks=1")
        env.setdefault("UBSAN_OPTIONS", "halt_on_error=1:exitcode=87:print_stacktrace=1")
        parent = os.getpid()
        try:
            # a session of its own: its process group id is its pid
            self.proc = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                start_new_session=True, env=env, pass_fds=pass_fds,
                preexec_fn=lambda: _child_setup(parent),
            )
        except OSError as err:
            raise FirmwareError(f"cannot start firmware {argv[0]}: {err}") from err
        self.pid = self.proc.pid
        self.pgid = self.pid
        self._guardian, self._guard_fd = _start_guardian(self.pgid)
        self.lines: collections.deque[str] = collections.deque(maxlen=keep_lines)
        #: why the stderr copy on disk stopped (a full disk, say); None while it is written
        self.stderr_error: str | None = None
        self._file: IO[str] | None = None
        if stderr_path is not None:
            try:
                self._file = open(stderr_path, "w")  # noqa: SIM115 - closed in stop()
            except OSError as err:
                self.stderr_error = f"{stderr_path}: {err.strerror}"
        assert self.proc.stderr is not None
        self._thread = threading.Thread(target=self._drain, args=(self.proc.stderr,), daemon=True)
        self._thread.start()

    def _drain(self, pipe: IO[bytes]) -> None:
        try:
            for raw in iter(pipe.readline, b""):
                line = raw.decode(errors="replace").rstrip("\n")
                self.lines.append(line)
                if self._file is not None:
                    try:
                        self._file.write(line + "\n")
                        self._file.flush()
                    except (OSError, ValueError) as err:  # full disk, or closed under us
                        self.stderr_error = str(getattr(err, "strerror", None) or err)
                        self._close_file()
        except (OSError, ValueError):
            pass  # the pipe went away: nothing more to read
        finally:
            with contextlib.suppress(OSError, ValueError):
                pipe.close()

    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            with contextlib.suppress(OSError, ValueError):
                f.close()

    def poll(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def _signal_group(self, sig: int) -> bool:
        """Send ``sig`` to the firmware's process group; False when the group is gone.

        While the leader is unreaped its pid (the group's id) cannot name another
        group; once reaped, a group that still has members keeps its id reserved."""
        try:
            os.killpg(self.pgid, sig)
        except (ProcessLookupError, PermissionError):
            return False
        return True

    def _leader_exited(self) -> bool:
        """The leader has ended (a zombie, not yet reaped), without reaping it."""
        if self.proc.returncode is not None:
            return True
        try:
            info = os.waitid(os.P_PID, self.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            return True
        return info is not None

    def suspend(self, timeout: float = 0.5) -> bool:
        """SIGSTOP to the whole group: the firmware stalls (alive, silent). True when every
        process of the group is seen stopped within ``timeout``."""
        if not self._signal_group(signal.SIGSTOP):
            return False
        end = time.monotonic() + timeout
        while True:
            states = group_members(self.pgid)
            if states and all(st in "TtZ" for st in states.values()):
                return True
            if time.monotonic() > end:
                return False
            time.sleep(0.002)

    def resume(self) -> None:
        self._signal_group(signal.SIGCONT)

    def stop(self, grace: float = 2.0) -> int | None:
        """End the process group (continued first, should it be stopped) and reap the
        leader; return the leader's exit status. SIGTERM, then after ``grace`` seconds
        SIGKILL to whatever of the group is left, the leader or its children."""
        if self.proc.returncode is None or group_members(self.pgid):
            self._signal_group(signal.SIGCONT)
            self._signal_group(signal.SIGTERM)
            end = time.monotonic() + grace
            while time.monotonic() < end:
                if self._leader_exited() and not self._others_alive():
                    break
                time.sleep(0.005)
            # whatever ignored SIGTERM, children included (the leader is not reaped yet, so
            # the group id is still ours)
            self._signal_group(signal.SIGKILL)
        with contextlib.suppress(OSError, ValueError):
            self.proc.wait()
        self._release_guardian()
        self._thread.join(timeout=2.0)
        self._close_file()
        return self.proc.returncode

    def _release_guardian(self) -> None:
        """The group is ended: the guardian may go (it must not signal a reused group id)."""
        if self._guard_fd is not None:
            with contextlib.suppress(OSError):
                os.write(self._guard_fd, b"done\n")
            with contextlib.suppress(OSError):
                os.close(self._guard_fd)
            self._guard_fd = None
        if self._guardian is not None:
            try:
                self._guardian.wait(2.0)
            except subprocess.TimeoutExpired:
                self._guardian.kill()
                self._guardian.wait()
            self._guardian = None

    def _others_alive(self) -> bool:
        return any(pid != self.pid and st not in "Z" for pid, st in group_members(self.pgid).items())

    def last_lines(self, n: int = 10) -> list[str]:
        return list(self.lines)[-n:]


def describe_exit(code: int | None) -> str:
    """How a process ended, from its exit code as subprocess gives it (negative: the signal that
    killed it; None: still running). A raw wait status: ``describe_exit(os.waitstatus_to_exitcode(s))``."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"
