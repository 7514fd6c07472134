"""The lockstep loop: plant -> device -> SENSOR -> firmware -> COMMAND -> device.

Time model (DESIGN.md): the rig owns the clock. At tick k (t = k dt) the
device samples the plant, SENSOR(k) goes out, the plant steps over
[k, k+1) with the command in force, and on a tick that owes a command
(k % control_period == 0) the rig waits for COMMAND(k). A command applies
``latency_ticks`` after the tick it answers (default 1: over [k+1, k+2),
as a real board's would). With latency >= 1 the physics of tick k overlaps
the firmware's round trip; with 0 the rig waits before stepping.

A SENSOR suppressed by a fault is replaced by CLOCK(k): the wire is silent
for data but the firmware's sense of time still advances, so its
link-silence watchdog fires at the right simulated tick (docs/protocol.md).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_link import LinkClosedError, load_catalogue, open_link
from firmware_link.framing import encode_frame
from firmware_link.links import PtyLink, StreamLink
from rig.errors import FirmwareExited, FirmwareStalled
from rig.handshake import FirmwareIdentity, LinkConfig, handshake
from rig.metrics import compute_metrics
from rig.processes import FirmwareProcess, describe_exit, resolve_firmware
from rig.recorder import Recorder, read_log
from rig.scenario import Scenario
from rig.trajectory import SigmoidTrajectory
from sim import Plant, SpringPhantom
from sim.fixtures import Fixture
from virtual_device import Profile, VirtualDevice, load_profile

STALL_DROPS = 3  # consecutive missing commands that mean the firmware stalled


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
        }
        d.update(self.metrics)
        return d


def build_fixtures(sc: Scenario, profile: Profile) -> list[Fixture]:
    out: list[Fixture] = []
    for fx in sc.fixtures:
        if fx.type == "spring_phantom":
            out.append(SpringPhantom(
                stiffness=fx.params.get("stiffness", profile.number("phantom.stiffness", min_value=0)),
                rest_length=fx.params.get("rest_length", profile.number("phantom.rest_length", min_value=0)),
                anchor=fx.params.get("anchor", profile.vector("phantom.anchor", 3)),
                local_point=fx.params.get("attachment", profile.vector("phantom.attachment", 3)),
            ))
    return out


def firmware_params(sc: Scenario, device: VirtualDevice) -> dict[str, float]:
    c = sc.controller
    p = dict(device.firmware_calibration())
    p.update(KP1=c.kp[0], KP2=c.kp[1], KI1=c.ki[0], KI2=c.ki[1], KD1=c.kd[0], KD2=c.kd[1],
             SPEED_FILTER_HZ=c.speed_filter_hz, BACKEMF_COMP=1.0 if c.backemf_comp else 0.0,
             TRAJ_STEEPNESS=sc.steepness)
    return p


class Run:
    """One closed-loop lockstep run of a scenario against a firmware.

    Parameters
    ----------
    scenario
        A loaded scenario.
    out_dir
        Where the log, the firmware's stderr and figures go.
    firmware
        ``native`` (default), ``native-asan`` or a path to a host binary.
    link
        Link URL (``pty`` for the native firmware).
    sensor_gaps
        Intervals (s) during which SENSOR frames are withheld (CLOCK instead).
    on_progress
        Called with (tick, total) about every simulated second.
    firmware_actions
        (simulated time in s, action) pairs applied to the firmware process
        at the start of that tick, e.g. ``FirmwareProcess.suspend`` for a stall.
    frame_filter
        ``(tick, frame) -> (bytes, answer_expected)`` applied to every
        outgoing SENSOR/CLOCK frame: the hook through which wire corruption
        is injected. When the filter has made the frame undecodable it says
        so, and the rig does not wait for an answer (it holds the last
        command, as a board's PWM would).
    """

    def __init__(self, scenario: Scenario, out_dir: Path, *, firmware: str | Path | None = None,
                 link: str = "pty", gui: bool = False,
                 sensor_gaps: Sequence[tuple[float, float]] = (),
                 on_progress: Callable[[int, int], None] | None = None,
                 firmware_actions: Sequence[tuple[float, Callable[[FirmwareProcess], None]]] = (),
                 frame_filter: Callable[[int, bytes], tuple[bytes, bool]] | None = None) -> None:
        self.sc = scenario
        self.out_dir = Path(out_dir)
        self.firmware_spec = firmware
        self.link_url = link
        self.gui = gui
        self.sensor_gaps = [(round(a * scenario.tick_rate_hz), round(b * scenario.tick_rate_hz))
                            for a, b in sensor_gaps]
        self.on_progress = on_progress
        self.firmware_actions = sorted(
            (round(t * scenario.tick_rate_hz), i, a) for i, (t, a) in enumerate(firmware_actions))
        self.frame_filter = frame_filter
        self.proc: FirmwareProcess | None = None
        self.loop_seconds = 0.0

    # -- set-up ------------------------------------------------------------
    def _start_firmware(self, link: StreamLink) -> FirmwareProcess | None:
        if not isinstance(link, PtyLink):
            return None  # a real board: nothing to start
        binary = resolve_firmware(self.firmware_spec)
        return FirmwareProcess([str(binary), "--device", link.slave_path],
                               stderr_path=self.out_dir / "firmware.stderr.log")

    def execute(self) -> RunResult:
        sc = self.sc
        self.out_dir.mkdir(parents=True, exist_ok=True)
        profile = load_profile(sc.profile)
        dt = 1.0 / sc.tick_rate_hz
        period = sc.firmware.control_period_ms * sc.tick_rate_hz // 1000
        cat = load_catalogue()
        device = VirtualDevice(profile, dt, sc.seed)
        log_path = self.out_dir / "run.mcap"
        wall0 = time.perf_counter()
        link: StreamLink | None = None
        plant: Plant | None = None
        rec: Recorder | None = None
        fid: FirmwareIdentity | None = None
        error: str | None = None
        interrupted = False
        ticks_done = 0
        try:
            link = open_link(self.link_url, cat)
            link.check_bandwidth(sc.tick_rate_hz, period)
            self.proc = self._start_firmware(link)
            proc = self.proc
            cfg = LinkConfig(controller=sc.controller.name, control_period_ticks=period,
                             link_timeout_ms=sc.firmware.link_timeout_ms,
                             bad_frame_limit=sc.firmware.bad_frame_limit, tick_rate_hz=sc.tick_rate_hz)
            waypoints = sc.waypoints
            fid = handshake(link, cat, cfg, firmware_params(sc, device), waypoints,
                            alive=(proc.alive if proc else (lambda: True)))
            if isinstance(link, PtyLink):
                link.release_slave()
            plant = Plant(profile, dt, gui=self.gui, fixtures=build_fixtures(sc, profile))
            plant.reset((math.radians(sc.initial_q_deg[0]), math.radians(sc.initial_q_deg[1])))
            traj = SigmoidTrajectory([(t, math.radians(a), math.radians(b)) for t, a, b in waypoints],
                                     sc.steepness)
            meta = {"scenario": sc.name, "scenario_text": sc.text, "seed": sc.seed,
                    "profile": profile.name, "tick_rate_hz": sc.tick_rate_hz,
                    "control_period_ticks": period, "latency_ticks": sc.firmware.latency_ticks,
                    "firmware_version": fid.version, "protocol_version": fid.protocol_version,
                    "format": "orthosis-hil log 1"}
            rec = Recorder(log_path, meta)
            rec.event(0, "start")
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
                rec.event(round(err.tick * dt * 1e9), "end", reason="firmware_exited",
                          tick=err.tick, exit_code=err.exit_code)
        except FirmwareStalled as err:
            error = str(err)
            ticks_done = rec.ticks if rec else 0
            if rec:
                rec.event(round(err.tick * dt * 1e9), "end", reason="firmware_stalled", tick=err.tick)
        except KeyboardInterrupt:
            interrupted = True
            error = "interrupted (Ctrl-C)"
            ticks_done = rec.ticks if rec else 0
            if rec:
                rec.event(round(ticks_done * dt * 1e9), "end", reason="interrupted", tick=ticks_done)
        finally:
            if rec:
                rec.close()
            code = self.proc.stop() if self.proc else None
            if link:
                link.close()
            if plant:
                plant.close()
        wall = time.perf_counter() - wall0
        stderr = self.proc.last_lines() if self.proc else []
        metrics: dict[str, Any] = {}
        if log_path.exists():
            lg = read_log(log_path)
            metrics = compute_metrics(lg.ticks, dt)
        passed = None
        if sc.max_rmse_deg is not None and metrics.get("rmse_deg"):
            passed = error is None and max(metrics["rmse_deg"]) <= sc.max_rmse_deg
        return RunResult(
            scenario=sc.name, ticks=ticks_done, sim_seconds=ticks_done * dt, wall_seconds=wall,
            log=log_path, out_dir=self.out_dir, metrics=metrics,
            link=link.stats.as_dict() if link else {}, firmware_exit=code,
            firmware_exit_text=describe_exit(code), firmware_stderr=stderr, firmware=fid,
            error=error, interrupted=interrupted, passed=passed, loop_seconds=self.loop_seconds,
        )

    # -- the hot loop --------------------------------------------------------
    def _loop(self, link: StreamLink, plant: Plant, device: VirtualDevice, traj: SigmoidTrajectory,
              rec: Recorder, period: int, dt: float) -> int:
        sc = self.sc
        cat = link.catalogue
        n_ticks = sc.ticks
        latency = sc.firmware.latency_ticks
        sensor = cat["SENSOR"]
        sensor_id = sensor.frame_id
        sensor_enc = sensor.encode
        clock = cat["CLOCK"]
        cmd_id = cat["COMMAND"].frame_id
        cmd_dec = cat["COMMAND"].decode
        tref_id = cat["TELEM_REF"].frame_id
        tref_dec = cat["TELEM_REF"].decode
        tctl_id = cat["TELEM_CTRL"].frame_id
        tctl_dec = cat["TELEM_CTRL"].decode
        duty_scale = cat["COMMAND"].scale("duty1", 1)
        qd_scale = math.radians(cat["TELEM_REF"].scale("q_d1", 1))
        tau_scale = cat["TELEM_CTRL"].scale("tau1", 1)
        s_scale = cat["TELEM_CTRL"].scale("s1", 1)
        stats = link.stats
        rtt = stats.rtt_ns
        decoder = link.decoder
        send_framed = link.send_framed
        recv = link.recv
        perf = time.perf_counter_ns
        proc = self.proc
        timeout = sc.firmware.command_timeout_s
        gaps = self.sensor_gaps
        actions = deque(self.firmware_actions)
        frame_filter = self.frame_filter
        progress = self.on_progress
        rec_tick = rec.tick
        j1, j2 = device.joints
        b1, b2 = j1.bridge, j2.bridge
        m1, m2 = j1.motor, j2.motor
        sample = device.sample
        status_bits = device.status_bits
        step = plant.step

        # the command in force and the latest telemetry
        # (decoded signals are typed float; the integer ones hold ints)
        duty1 = duty2 = 0.0
        en1: float = 0
        en2: float = 0
        cmd_tick = -1
        fw_state: float = 0
        fw_faults: float = 0
        qd1 = qd2 = 0.0
        tau1 = tau2 = 0.0
        s1 = s2 = 0.0
        fw_bad: float = 0
        pending: deque[tuple[int, int, tuple[float, ...]]] = deque()
        consecutive_drops = 0

        def wait_command(k: int, t_sent: int) -> tuple[float, ...] | None:
            nonlocal qd1, qd2, tau1, tau2, s1, s2, fw_bad, consecutive_drops
            want = k & 0xFFF
            deadline = time.monotonic() + timeout
            while True:
                try:
                    msgs = recv(0.05)
                except LinkClosedError:
                    code = proc.wait(1.0) if proc else None
                    raise FirmwareExited(
                        f"the firmware exited at tick {k} ({describe_exit(code)})"
                        + _stderr_tail(proc), code, k) from None
                got = None
                for mid, payload in msgs:
                    if mid == cmd_id:
                        c = cmd_dec(payload)
                        if c[0] == want:
                            got = c
                        else:
                            stats.late += 1
                    elif mid == tref_id:
                        r = tref_dec(payload)
                        qd1, qd2, fw_bad = r[2] * qd_scale, r[3] * qd_scale, r[4]
                    elif mid == tctl_id:
                        r = tctl_dec(payload)
                        tau1, tau2 = r[0] * tau_scale, r[1] * tau_scale
                        s1, s2 = r[2] * s_scale, r[3] * s_scale
                if got is not None:
                    rtt.append(perf() - t_sent)
                    consecutive_drops = 0
                    return got
                if proc is not None and not proc.alive():
                    code = proc.wait(1.0)
                    raise FirmwareExited(f"the firmware exited at tick {k} ({describe_exit(code)})"
                                         + _stderr_tail(proc), code, k)
                if time.monotonic() > deadline:
                    stats.drops += 1
                    consecutive_drops += 1
                    if consecutive_drops >= STALL_DROPS:
                        raise FirmwareStalled(
                            f"the firmware stopped answering: no COMMAND for {STALL_DROPS} owed ticks "
                            f"in a row, {timeout:g} s each (last tick {k}); it is still running",
                            k - STALL_DROPS + 1)
                    return None

        gap_i = 0
        k = 0
        for k in range(n_ticks):
            while actions and actions[0][0] <= k:
                action = actions.popleft()[2]
                if proc is not None:
                    action(proc)
            q = plant.q
            dq = plant.dq
            i1, i2 = m1.current, m2.current
            adc = sample(q)
            diag = status_bits()
            while gap_i < len(gaps) and k >= gaps[gap_i][1]:
                gap_i += 1
            suppressed = gap_i < len(gaps) and gaps[gap_i][0] <= k
            if suppressed:
                frame = encode_frame(clock.frame_id, clock.encode(k & 0xFFF, 1))
            else:
                frame = encode_frame(sensor_id, sensor_enc(k & 0xFFF, diag, *adc))
            answer = True
            if frame_filter is not None:
                frame, answer = frame_filter(k, frame)
            t_sent = perf()
            try:
                send_framed(frame)
            except LinkClosedError:
                code = proc.wait(1.0) if proc else None
                raise FirmwareExited(f"the firmware exited at tick {k} ({describe_exit(code)})"
                                     + _stderr_tail(proc), code, k) from None
            owed = answer and k % period == 0
            if owed and latency == 0:
                c = wait_command(k, t_sent)
                if c is not None:
                    pending.append((k, k, c))
            while pending and pending[0][0] <= k:
                _, cmd_tick, c = pending.popleft()
                fw_state = c[1]
                duty1, duty2 = c[2] * duty_scale, c[3] * duty_scale
                en1, en2 = c[4], c[5]
                fw_faults = c[6]
            v1, c1 = b1.output(duty1, en1 == 1)
            v2, c2 = b2.output(duty2, en2 == 1)
            tau = (m1.step(v1, c1, dq[0]), m2.step(v2, c2, dq[1]))
            step(tau)
            if owed and latency > 0:
                c = wait_command(k, t_sent)
                if c is not None:
                    pending.append((k + latency, k, c))
            (r1, r2), _ = traj(k * dt)
            te = plant.tau_ext
            tf = plant.tau_friction
            ee = plant.end_effector()
            t_ns = k * 1_000_000_000 // sc.tick_rate_hz
            rec_tick(t_ns, (
                k, k * dt, q[0], q[1], dq[0], dq[1], r1, r2, tau[0], tau[1], te[0], te[1],
                tf[0], tf[1], ee[0], ee[1], ee[2], i1, i2, v1, v2, adc[0], adc[1], adc[2], adc[3],
                0 if suppressed else 1, diag, duty1, duty2, en1, en2, cmd_tick, fw_state, fw_faults,
                qd1, qd2, tau1, tau2, s1, s2, fw_bad, stats.tx_frames, stats.rx_frames,
                decoder.bad_frames, stats.drops,
            ))
            if progress is not None and k % 1000 == 0:
                progress(k, n_ticks)
        if progress is not None:
            progress(n_ticks, n_ticks)
        return n_ticks


def _stderr_tail(proc: FirmwareProcess | None) -> str:
    if proc is None:
        return ""
    time.sleep(0.05)  # let the stderr reader catch the last lines
    lines = proc.last_lines(5)
    return ("; its last stderr lines:\n  " + "\n  ".join(lines)) if lines else ""
