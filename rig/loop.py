"""One closed-loop run: set-up, handshake, the loop (rig/lockstep.py), teardown.

Every path out of :meth:`Run.execute` — normal end, firmware crash or
stall, Ctrl-C, SIGTERM or SIGHUP (:func:`terminate_on_signals`), a full
disk, an exception — closes the log, ends the firmware process and reaps
it, and closes the link and the physics client.

One run owns its output folder (:func:`own_out_dir`): a second run on the
same folder, from this process or another, is refused while the first is
under way.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import math
import os
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict, Unpack, cast

from firmware_link import LinkError, open_link
from firmware_link.can_link import CanLink, SlcanPtyLink, frame_bits
from firmware_link.catalogue import catalogue_for
from firmware_link.devicecat import DeviceSpec
from firmware_link.inproc import InprocFirmware, InprocLink
from firmware_link.links import Link
from rig.errors import FirmwareExited, FirmwareStalled, HandshakeError, RigError, ScenarioError
from rig.estimator import OnlineEstimator, device_model, kf_params_for
from rig.faults import Fault, FaultSet, can_babble, parse_fault
from rig.handshake import FirmwareIdentity, LinkConfig, handshake
from rig.isolate import run_isolated
from rig.lockstep import run_lockstep
from rig.metrics import compute_metrics
from rig.presets import TELEMETRY_LEVEL
from rig.processes import (
    FirmwareProcess,
    describe_exit,
    firmware_link_url,
    release_link,
    resolve_firmware,
    start_on_link,
)
from rig.protocol_monitor import ProtocolMonitor
from rig.realtime import RealtimeStats, run_realtime
from rig.recorder import LogWriteError, Recorder, read_log, tick_layout
from rig.scenario import Scenario, device_catalogue
from rig.trajectory import SigmoidTrajectory
from rig.verdict import judge
from sim import Plant
from sim.fixtures import Fixture, build_fixture
from sim.urdf import nominal_model
from virtual_device import Profile, VirtualDevice, device_spec, load_profile
from virtual_device.torque_device import TorqueDevice


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP during a run: handled like Ctrl-C (a KeyboardInterrupt), and named."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.name = signal.Signals(signum).name


@contextlib.contextmanager
def terminate_on_signals(signums: Sequence[int] = (signal.SIGTERM, signal.SIGHUP)) -> Iterator[None]:
    """Within the block, the first of these signals raises :class:`Terminated` in the main
    thread, so that the run ends the way Ctrl-C ends it (log finalized, firmware reaped);
    later ones are ignored while it tears down. The previous handlers come back after."""
    fired: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        if not fired:
            fired.append(signum)
            raise Terminated(signum)

    old = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class OutputFolderError(RigError):
    """The output folder cannot be used: not creatable, not writable, or taken by another run."""


LOCK_NAME = ".rig.lock"
_held: dict[Path, int] = {}  # output folders this process owns -> depth (own_out_dir nests)


def _in_the_way(path: Path) -> str:
    """Why ``path`` cannot be a folder: the first part of it that exists and is not one."""
    for part in [path, *path.parents]:
        if part.exists() or part.is_symlink():
            if not part.is_dir():
                return f"{part} is a file, not a folder" if part != path else "it is a file, not a folder"
            break
    return ""


@contextlib.contextmanager
def own_out_dir(out_dir: Path) -> Iterator[Path]:
    """Create ``out_dir`` and hold it for one run: an exclusive ``flock`` on
    ``out_dir/.rig.lock``, which holds the owner's pid. A second run on the folder is refused
    with OutputFolderError naming that pid; the kernel drops the lock when the owner ends,
    even by SIGKILL, so a stale lock cannot block a later run. Nested use in one process
    (the CLI around :meth:`Run.execute`) is allowed."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        why = _in_the_way(out_dir) or f"cannot create it: {err.strerror}"
        raise OutputFolderError(f"output folder {out_dir}: {why}; choose another with --out") from None
    key = out_dir.resolve()
    if key in _held:
        _held[key] += 1
        try:
            yield out_dir
        finally:
            _held[key] -= 1
        return
    lock = out_dir / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as err:
        raise OutputFolderError(f"output folder {out_dir}: cannot write there ({err.strerror}); "
                                "choose another with --out") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise OutputFolderError(
                f"output folder {out_dir} is in use by another run (pid {owner}); wait for it to end "
                "or choose another with --out") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as err:
            raise OutputFolderError(f"output folder {out_dir}: cannot write there ({err.strerror}); "
                                    "choose another with --out") from None
        _held[key] = 1
        try:
            yield out_dir
        finally:
            del _held[key]
    finally:
        os.close(fd)  # drops the lock


@dataclass
class RunResult:
    scenario: str
    ticks: int
    sim_seconds: float
    wall_seconds: float
    log: Path
    out_dir: Path
    metrics: dict[str, Any]
    link: dict[str, Any]
    firmware_exit: int | None
    firmware_exit_text: str
    firmware_stderr: list[str]
    firmware: FirmwareIdentity | None
    error: str | None = None
    interrupted: bool = False
    passed: bool | None = None
    loop_seconds: float = 0.0
    criteria: list[dict[str, Any]] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    realtime: dict[str, Any] | None = None
    #: every reason the run did not pass (empty when it passed)
    failures: list[str] = field(default_factory=list)
    protocol_violations: dict[str, Any] = field(
        default_factory=lambda: {"count": 0, "by_rule": {}, "first": []})
    #: the ticks the scenario asked for (``ticks`` is how many ran)
    ticks_asked: int = 0
    #: the signal (SIGTERM, SIGHUP) that ended the run, if one did
    terminated_by: int | None = None

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "scenario": self.scenario,
            "ticks": self.ticks,
            "sim_seconds": self.sim_seconds,
            "wall_seconds": self.wall_seconds,
            "real_time_factor": self.sim_seconds / self.wall_seconds if self.wall_seconds else None,
            "log": str(self.log),
            "out_dir": str(self.out_dir),
            "link": self.link,
            "firmware_exit": self.firmware_exit,
            "firmware_exit_text": self.firmware_exit_text,
            "firmware_version": self.firmware.version if self.firmware else None,
            "error": self.error,
            "interrupted": self.interrupted,
            "passed": self.passed,
            "criteria": self.criteria,
            "mode": "realtime" if self.realtime else "lockstep",
            "realtime": self.realtime,
            "faults": self.faults,
            "failures": self.failures,
            "protocol_violations": self.protocol_violations,
            "ticks_asked": self.ticks_asked,
            "terminated_by": signal.Signals(self.terminated_by).name if self.terminated_by else None,
        }
        d.update(self.metrics)
        return d


def build_fixtures(sc: Scenario, profile: Profile) -> list[Fixture]:
    return [build_fixture(fx.type, fx.params, profile, sc.seed, 1.0 / sc.tick_rate_hz) for fx in sc.fixtures]


def torque_model(profile: Profile, plant: Any, q0: Sequence[float] = ()) -> dict[str, float]:
    """The firmware's nominal model and limits of an all-torque device (the exoskeleton, whose
    plant is sim/exoskeleton.py's): MODEL_M{j} the diagonal of the plant's mass matrix at the
    run's starting pose ``q0`` (rad; default q = 0), PyBullet's calculateMassMatrix. The pose
    matters: shoulder rotation's inertia is 0.0055 kg.m^2 with the arm hanging straight (q = 0)
    and 0.125 with the elbow at 90 deg, where the rotation swings the forearm. No gravity model
    (MODEL_G1_A = MODEL_G1_B = 0: the springs balance the arm, leaving at most the 0.60 N.m of
    the real springs' error on the shoulder and the hand's 0.37 N.m, docs/exoskeleton.md, to
    the integral term); no friction model (the chain's losses are the device's efficiency);
    TAU_MAX the largest chain's TQ_MAX (the firmware clamps every joint's controller output at
    TAU_MAX, then each joint at its own TQ{j}_MAX_NM); the soft limits (SR-5) from
    firmware.q{j}_soft_limits."""
    import pybullet as pb

    n = len(profile.joints)
    mm = pb.calculateMassMatrix(plant.body, [float(x) for x in q0] or [0.0] * n, physicsClientId=plant._cid)
    out = {f"MODEL_M{j + 1}": float(mm[j][j]) for j in range(n)}
    out.update(MODEL_G1_A=0.0, MODEL_G1_B=0.0, MODEL_FRIC_B=0.0, MODEL_FRIC_C=0.0)
    for j in range(1, n + 1):
        lo, hi = profile.vector(f"firmware.q{j}_soft_limits", 2)
        out[f"Q{j}_MIN_DEG"], out[f"Q{j}_MAX_DEG"] = lo, hi
    return out


def firmware_params(sc: Scenario, device: VirtualDevice | TorqueDevice,
                    plant: Any = None) -> dict[str, float]:
    """Everything the firmware is told at the handshake: its calibration and
    nominal model of the device, then the controller's preset and overrides. An all-torque
    device (``TorqueDevice``, with its ``plant``): :func:`torque_model`, no Kalman filter
    parameters (the firmware's defaults; the rig's online estimator is the orthosis's)."""
    p = dict(device.firmware_calibration())
    if isinstance(device, TorqueDevice):
        p.update(torque_model(device.profile, plant, [math.radians(x) for x in sc.initial_q_deg]))
        p["TAU_MAX"] = max(v for k, v in p.items() if k.startswith("TQ") and k.endswith("_MAX_NM"))
        p.update(sc.controller.firmware_params(device.n))
        p["TRAJ_STEEPNESS"] = sc.steepness
        p["TRAJ_SHAPE"] = 1.0 if sc.shape == "cosine" else 0.0
        return p
    p.update(nominal_model(device.profile))
    # the firmware's Kalman filter gets exactly the rig's filter parameters (rig/estimator.py)
    kp = kf_params_for(*device_model(device.profile, sc.current_sensor), 1.0 / sc.tick_rate_hz
                       * sc.firmware.control_period_ms * sc.tick_rate_hz / 1000)[0]
    p.update(EST_R=kp.r, EST_Q_TAU=kp.q_tau, EST_Q_ACC=kp.q_acc)
    p.update(sc.controller.firmware_params(len(device.joints)))
    p["TRAJ_STEEPNESS"] = sc.steepness
    p["TRAJ_SHAPE"] = 1.0 if sc.shape == "cosine" else 0.0
    return p


FirmwareAction = Callable[[FirmwareProcess], None]


def _built_for_the_device(spec: str | Path | None) -> bool:
    """The rig built (or picked) this firmware for the device's joint count itself."""
    return spec is None or str(spec) in ("native", "native-asan", "inproc", "qemu", "qemu-uart")


@dataclass(frozen=True)
class RunOptions:
    """How a scenario is run: everything but the scenario and the output folder.

    firmware
        ``native`` (default), ``native-asan``, ``inproc`` (the same core loaded into the
        rig's process, docs/tiers.md) or a path to a host binary.
    link
        Link URL (``pty`` for the native firmware; ``inproc`` takes none).
    gui
        Show PyBullet's GUI.
    faults
        Faults to inject (rig/faults.py), besides those of the scenario.
    on_progress
        Called with (tick, total) about every simulated second.
    estimator
        Run the interaction-torque Kalman filter online on the SENSOR counts
        and record it (``est_tau``, ``est_sigma``); on by default.
    mode, rt_priority
        ``lockstep`` (default) or ``realtime``; in real time, ask for SCHED_FIFO.

    Test hooks:

    sensor_gaps
        Intervals (s) during which SENSOR frames are withheld (CLOCK instead):
        shorthand for ``link:burst`` faults.
    firmware_actions
        (simulated time in s, action) pairs applied to the firmware process
        at the start of that tick, e.g. ``FirmwareProcess.suspend`` for a stall.
    frame_filter
        ``(tick, frame) -> (bytes, answer_expected)`` applied to every
        outgoing SENSOR/CLOCK frame: the hook through which wire corruption
        is injected. When the filter has made the frame undecodable it says
        so, and the rig does not wait for an answer (it holds the last
        command, as a board's PWM would).
    isolate
        With ``firmware="inproc"``, run in a worker process the rig supervises, so that a
        crash of the in-process C core cannot take the summary or the log with it (default).
    """

    firmware: str | Path | None = None
    link: str = "pty"
    gui: bool = False
    faults: Sequence[Fault] = ()
    on_progress: Callable[[int, int], None] | None = None
    estimator: bool = True
    mode: str = "lockstep"
    rt_priority: bool = False
    sensor_gaps: Sequence[tuple[float, float]] = ()
    firmware_actions: Sequence[tuple[float, FirmwareAction]] = ()
    frame_filter: Callable[[int, bytes], tuple[bytes, bool]] | None = None
    isolate: bool = True


class RunOptionsArgs(TypedDict, total=False):
    """:class:`RunOptions`' fields as keyword arguments of :class:`Run`."""

    firmware: str | Path | None
    link: str
    gui: bool
    faults: Sequence[Fault]
    on_progress: Callable[[int, int], None] | None
    estimator: bool
    mode: str
    rt_priority: bool
    sensor_gaps: Sequence[tuple[float, float]]
    firmware_actions: Sequence[tuple[float, FirmwareAction]]
    frame_filter: Callable[[int, bytes], tuple[bytes, bool]] | None
    isolate: bool


class Run:
    """One closed-loop run of a scenario against a firmware.

    ``Run(scenario, out_dir, options)``, or with the options' fields as keywords
    (``Run(sc, out, firmware="native", faults=[...])``), which override ``options``.
    See :class:`RunOptions`.
    """

    def __init__(self, scenario: Scenario, out_dir: Path, options: RunOptions | None = None,
                 **overrides: Unpack[RunOptionsArgs]) -> None:
        opts = dataclasses.replace(options or RunOptions(), **overrides)
        self.options = opts
        self.sc = scenario
        self.out_dir = Path(out_dir)
        self.firmware_spec = opts.firmware
        self.link_url = opts.link
        self.gui = opts.gui
        self.faults = list(opts.faults) + [parse_fault(f"link:burst@{a!r}s-{b!r}s")
                                           for a, b in opts.sensor_gaps]
        self.on_progress = opts.on_progress
        self.firmware_actions = sorted(
            (round(t * scenario.tick_rate_hz), i, a) for i, (t, a) in enumerate(opts.firmware_actions))
        self.frame_filter = opts.frame_filter
        self.estimator = opts.estimator
        if opts.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {opts.mode!r}")
        self.mode = opts.mode
        if self.mode == "realtime":  # its loop supplies no live signals (rig/realtime.py)
            for i, f in enumerate([*scenario.faults, *self.faults]):
                if f.schedule.when is not None:
                    raise ScenarioError(f"fault {i} `{f.spec}`: when `{f.schedule.when.text}` works in "
                                        "lockstep only (in real time no live signal reaches the condition); "
                                        "give it a time (@START) or run lockstep")
        _refuse_unreported(scenario, [*scenario.faults, *self.faults])
        self.rt_priority = opts.rt_priority
        self.isolate = opts.isolate
        self.rt_stats: RealtimeStats | None = None
        self.proc: FirmwareProcess | InprocFirmware | None = None
        self.fault_set: FaultSet | None = None
        self.monitor: ProtocolMonitor | None = None
        self.loop_seconds = 0.0
        #: the device's joint count (set from its profile when the run starts): picks the
        #: catalogue and the firmware build
        self.n_joints = 2
        #: what picks the firmware build: the joint count, or an all-torque device's DeviceSpec
        self.build_for: int | DeviceSpec = 2

    # -- set-up ------------------------------------------------------------
    def _open_link(self, cat: Any) -> Link:
        if self.firmware_spec != "inproc":
            return open_link(firmware_link_url(self.firmware_spec, self.link_url), cat)  # type: ignore[no-any-return]
        if self.link_url not in ("pty", "pty://", "inproc"):
            raise LinkError(f"--firmware inproc runs the core in the rig's process and takes no link "
                            f"(got --link {self.link_url}); use --firmware native for a pty or CAN link")
        return InprocLink(resolve_firmware("inproc", self.build_for), cat)

    def _start_firmware(self, link: Link) -> FirmwareProcess | InprocFirmware | None:
        if isinstance(link, InprocLink):
            return InprocFirmware(link, stderr_path=self.out_dir / "firmware.stderr.log")
        if isinstance(link, SlcanPtyLink):  # the native firmware on CAN: SLCAN on the pty's other end
            binary = resolve_firmware(self.firmware_spec, self.build_for)
            return FirmwareProcess([str(binary), "--fd", str(link.master), "--protocol", "slcan"],
                                   stderr_path=self.out_dir / "firmware.stderr.log", pass_fds=(link.master,))
        # a pty, or the datagram link of the ARM build under QEMU; a real board: nothing to start
        return start_on_link(link, self.firmware_spec, self.out_dir / "firmware.stderr.log", self.build_for)

    def execute(self) -> RunResult:
        """Run the scenario, owning the output folder meanwhile (OutputFolderError if another
        run has it or it cannot be written); with the in-process core, in a supervised worker
        (rig/isolate.py)."""
        with own_out_dir(self.out_dir):
            if self.firmware_spec == "inproc" and self.isolate:
                return run_isolated(self._execute, self._worker_died)
            return self._execute()

    def _worker_died(self, status: int) -> RunResult:
        """The result of a run whose worker died (the in-process firmware crashed it)."""
        sc = self.sc
        dt = 1.0 / sc.tick_rate_hz
        log_path = self.out_dir / "run.mcap"
        ticks = 0
        metrics: dict[str, Any] = {}
        if log_path.exists():
            lg = read_log(log_path)
            ticks = len(lg)
            metrics = compute_metrics(lg.ticks, dt) if ticks else {}
        how = describe_exit(os.waitstatus_to_exitcode(status))
        error = (f"the run's worker died ({how}) at about tick {ticks}: the in-process firmware "
                 f"crashed it; the log is valid up to tick {ticks}. Run the same scenario with "
                 f"--firmware native-asan to see the sanitizer's report")
        return RunResult(
            scenario=sc.name, ticks=ticks, sim_seconds=ticks * dt, wall_seconds=0.0, log=log_path,
            out_dir=self.out_dir, metrics=metrics, link={}, firmware_exit=os.waitstatus_to_exitcode(status),
            firmware_exit_text=how, firmware_stderr=[], firmware=None, error=error, passed=False,
            failures=[error], ticks_asked=sc.ticks)

    def _execute(self) -> RunResult:
        sc = self.sc
        profile = load_profile(sc.profile)
        dt = 1.0 / sc.tick_rate_hz
        period = sc.firmware.control_period_ms * sc.tick_rate_hz // 1000
        n_joints = len(profile.joints)
        spec = device_spec(profile)
        torque = "torque" in spec.drives
        if torque and "pwm" in spec.drives:
            raise ScenarioError(f"{profile.path}: device.joints: a device with both pwm and torque joints "
                                "is not run by the rig yet (the catalogue and the firmware have it)")
        cat = catalogue_for(DeviceSpec(*spec)) if torque else device_catalogue(n_joints)
        self.n_joints = n_joints
        self.build_for = DeviceSpec(*spec) if torque else n_joints
        plant: Plant | None = None
        device: VirtualDevice | TorqueDevice
        if torque:  # its F/T sensor reads the plant's handle (built below, before the first sample)
            device = TorqueDevice(profile, dt, sc.seed, wrench_source=lambda: plant.handle_wrench)  # type: ignore[union-attr]
        else:
            device = VirtualDevice(profile, dt, sc.seed, sc.current_sensor)
        log_path = self.out_dir / "run.mcap"
        wall0 = time.perf_counter()
        link: Link | None = None
        rec: Recorder | None = None
        fid: FirmwareIdentity | None = None
        error: str | None = None
        interrupted = False
        terminated_by: int | None = None
        ticks_done = 0
        try:
            link = self._open_link(cat)
            level = TELEMETRY_LEVEL[sc.controller.name]
            link.check_bandwidth(sc.tick_rate_hz, period, level)
            if isinstance(link, CanLink):
                link.start_log(str(self.out_dir / "can.log"))
            self.proc = self._start_firmware(link)
            proc = self.proc
            cfg = LinkConfig(controller=sc.controller.name, control_period_ticks=period,
                             pacing="REALTIME" if self.mode == "realtime" else "LOCKSTEP",
                             link_timeout_ms=sc.firmware.link_timeout_ms,
                             bad_frame_limit=sc.firmware.bad_frame_limit, tick_rate_hz=sc.tick_rate_hz,
                             telemetry_level=level)
            waypoints = sc.waypoints
            if torque:  # its nominal model is read off the plant (torque_model)
                plant = Plant(profile, dt, gui=self.gui, fixtures=build_fixtures(sc, profile))
            try:
                fid = handshake(link, cat, cfg, firmware_params(sc, device, plant), waypoints,
                                alive=(proc.alive if proc else (lambda: True)),
                                exit_code=proc.poll if proc else None)
            except HandshakeError as err:
                if not _built_for_the_device(self.firmware_spec):
                    # a firmware given by path may have been built for another joint count: its
                    # frames then have other lengths, which no field of IDENT says
                    raise HandshakeError(f"{err}; is {self.firmware_spec} built for this device's "
                                         f"{self.n_joints} joint{'s' if self.n_joints != 1 else ''}? "
                                         f"(`make -C firmware NJ={self.n_joints}`, or --firmware native, "
                                         "which builds it)") from None
                raise
            if isinstance(link, SlcanPtyLink):
                link.release_master()
            else:
                release_link(link)
            if self.mode == "realtime" and isinstance(proc, FirmwareProcess):
                # the rig takes CPU 1 (rig/realtime.py); keep the firmware off it
                with contextlib.suppress(OSError):
                    os.sched_setaffinity(proc.pid, {0})
            if plant is None:
                plant = Plant(profile, dt, gui=self.gui, fixtures=build_fixtures(sc, profile))
            self.fault_set = FaultSet([*sc.faults, *self.faults], sc.seed)
            self.fault_set.bind(device, plant, self.proc)
            if isinstance(link, CanLink):
                self.fault_set.babble_unit = can_babble
                per_tick = link.bitrate // sc.tick_rate_hz
                # n babble frames ahead of our SENSOR: it leaves only once they are through
                self.fault_set.babble_delay = lambda n: (frame_bits(8) * (n + 1)) // per_tick
            plant.reset(tuple(math.radians(x) for x in sc.initial_q_deg))
            traj = SigmoidTrajectory([(w[0], *(math.radians(x) for x in w[1:])) for w in waypoints],
                                     sc.steepness, sc.shape)
            meta = {"scenario": sc.name, "controller": sc.controller.name,
                    "preset": sc.controller.preset, "scenario_text": sc.text, "seed": sc.seed,
                    "profile": profile.name, "tick_rate_hz": sc.tick_rate_hz,
                    # the device the run had, for offline estimation (rig estimate)
                    "profile_file": str(profile.path), "profile_text": profile.path.read_text(),
                    "current_sensor": sc.current_sensor,
                    "control_period_ticks": period, "latency_ticks": sc.firmware.latency_ticks,
                    "firmware_version": fid.version, "protocol_version": fid.protocol_version,
                    "faults": [f.spec for f in self.fault_set.faults],
                    "format": "orthosis-hil log 1"}
            if sc.controller.held_joints(n_joints):  # only then: a run of every joint keeps its bytes
                meta["controller_joints"] = sorted(set(sc.controller.joints or ()))
                meta["held_joints"] = sc.controller.held_joints(n_joints)
            n_adc = len(cat["SENSOR"].signals) - 2  # the SENSOR's raw values after tick and status
            rec = (Recorder(log_path, meta, layout=tick_layout(n_joints, True, n_adc)) if torque
                   else Recorder(log_path, meta, n_joints=n_joints))
            rec.event(0, "start")
            rec_events = rec

            def violation_event(k: int, rule: str, detail: str) -> None:
                if self.monitor is not None and self.monitor.count <= 20:  # the first few, in the log
                    rec_events.event(round(k * dt * 1e9), "protocol_violation", tick=k, rule=rule,
                                     detail=detail)

            self.monitor = ProtocolMonitor(
                cat, period, level, on_violation=violation_event,
                strict_ticks=not any(f.layer == "link" for f in self.fault_set.faults)
                and self.frame_filter is None)
            t_loop = time.perf_counter()
            try:
                ticks_done = self._loop(link, plant, device, traj, rec, period, dt)
            finally:
                self.loop_seconds = time.perf_counter() - t_loop
            rec.event(round(ticks_done * dt * 1e9), "end", reason="completed", tick=ticks_done)
        except FirmwareExited as err:
            error = str(err)
            ticks_done = err.tick
            if rec:
                with contextlib.suppress(LogWriteError):
                    rec.event(round(err.tick * dt * 1e9), "end", reason="firmware_exited",
                              tick=err.tick, exit_code=err.exit_code)
        except FirmwareStalled as err:
            error = str(err)
            ticks_done = rec.ticks if rec else 0
            if rec:
                with contextlib.suppress(LogWriteError):
                    rec.event(round(err.tick * dt * 1e9), "end", reason="firmware_stalled", tick=err.tick)
        except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM/SIGHUP (Terminated)
            interrupted = True
            if isinstance(err, Terminated):
                terminated_by = err.signum
                error, reason = f"terminated ({err.name})", "terminated"
            else:
                error, reason = "interrupted (Ctrl-C)", "interrupted"
            ticks_done = rec.ticks if rec else 0
            if rec:
                with contextlib.suppress(LogWriteError):  # the log's own error wins below
                    rec.event(round(ticks_done * dt * 1e9), "end", reason=reason, tick=ticks_done)
        except LogWriteError as err:  # a full disk: the log ends at its last complete chunk
            error = str(err)
            ticks_done = rec.ticks if rec else 0
        finally:
            try:
                if rec:
                    rec.close()
            except LogWriteError as err:
                error = error or str(err)
            finally:
                code = self.proc.stop() if self.proc else None
                if link:
                    link.close()
                if plant:
                    plant.close()
        wall = time.perf_counter() - wall0
        if link is not None and hasattr(link.stats, "sim_seconds"):
            link.stats.sim_seconds = ticks_done * dt  # CAN: bus load over simulated time
        stderr = self.proc.last_lines() if self.proc else []
        metrics: dict[str, Any] = {}
        if log_path.exists():
            lg = read_log(log_path)
            metrics = compute_metrics(lg.ticks, dt)
        criteria: list[dict[str, Any]] = []
        if sc.criteria:
            if log_path.exists():
                onsets = self.fault_set.onset if self.fault_set else []
                criteria = [c.evaluate(lg.ticks, onsets, len(lg) * dt) for c in sc.criteria]
            else:
                criteria = [{"name": c.name, "value": None, "passed": False, "why": "there is no log"}
                            for c in sc.criteria]
        passed, failures = judge(sc, ticks_done=ticks_done, dt=dt, error=error, metrics=metrics,
                                 faults=self.fault_set, monitor=self.monitor, criteria=criteria)
        return RunResult(
            scenario=sc.name, ticks=ticks_done, sim_seconds=ticks_done * dt, wall_seconds=wall,
            log=log_path, out_dir=self.out_dir, metrics=metrics,
            link=link.stats.as_dict() if link else {}, firmware_exit=code,
            firmware_exit_text=describe_exit(code), firmware_stderr=stderr, firmware=fid,
            error=error, interrupted=interrupted, passed=passed, loop_seconds=self.loop_seconds,
            criteria=criteria, faults=self.fault_set.describe() if self.fault_set else [],
            realtime=self.rt_stats.summary() if self.rt_stats else None,
            failures=failures, ticks_asked=sc.ticks, terminated_by=terminated_by,
            protocol_violations=(self.monitor.summary() if self.monitor is not None
                                 else {"count": 0, "by_rule": {}, "first": []}),
        )

    def _proc(self) -> FirmwareProcess | None:
        """The firmware as the loops see it: the in-process core has the same interface."""
        return cast("FirmwareProcess | None", self.proc)

    def _loop(self, link: Link, plant: Plant, device: VirtualDevice | TorqueDevice, traj: SigmoidTrajectory,
              rec: Recorder, period: int, dt: float) -> int:
        sc = self.sc
        # the online estimator is the pwm class's (current sensors): none for a torque-class device
        est = (OnlineEstimator(load_profile(sc.profile), dt, sc.current_sensor)
               if self.estimator and not isinstance(device, TorqueDevice) else None)
        if self.mode == "realtime":
            self.rt_stats = RealtimeStats()
            return run_realtime(
                link=link, plant=plant, device=device, traj=traj, rec=rec, proc=self._proc(),
                n_ticks=sc.ticks, tick_rate_hz=sc.tick_rate_hz, period=period,
                latency=sc.firmware.latency_ticks, faults=self.fault_set, progress=self.on_progress,
                estimator=est, stats=self.rt_stats, priority=self.rt_priority, monitor=self.monitor)
        return run_lockstep(
            link=link, plant=plant, device=device, traj=traj, rec=rec, proc=self._proc(),
            n_ticks=sc.ticks, tick_rate_hz=sc.tick_rate_hz, period=period,
            latency=sc.firmware.latency_ticks, command_timeout=sc.firmware.command_timeout_s,
            faults=self.fault_set, actions=[(k, a) for k, _, a in self.firmware_actions],
            frame_filter=self.frame_filter, progress=self.on_progress,
            estimator=est, monitor=self.monitor)


def _refuse_unreported(sc: Scenario, faults: Sequence[Fault]) -> None:
    """A criterion or a fault's condition on a signal the firmware does not send at this
    controller's telemetry level would judge the column's default: refused, in one line."""
    from rig.conditions import unreported
    from rig.criteria import signals_named

    named = [(f"criteria `{c.name}`", name) for c in sc.criteria for name in signals_named(c)]
    named += [(f"fault {i} `{f.spec}`: when `{f.schedule.when.text}`", f.schedule.when.signal)
              for i, f in enumerate(faults) if f.schedule.when is not None]
    for where, name in named:
        why = unreported(sc.controller.name, name)
        if why is not None:
            raise ScenarioError(f"{where}: {why}; run it with ASMC or FSMC, or check another signal")
