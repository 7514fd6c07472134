"""Real-time pacing: the rig steps on the wall clock at the tick rate, as with a real board.

Each tick k has the deadline t0 + k dt (CLOCK_MONOTONIC). The rig sleeps
until shortly before it and spins the rest (``SPIN_NS``), sends SENSOR(k),
applies every command that has arrived (the newest one; a command is applied
when it arrives, at the next tick boundary), steps the plant over [k, k+1)
and records the tick. Policies, stated:

- **missing command**: when the command answering an owed tick j has not
  arrived by the start of tick j + 1 + latency, the last command is held and
  the tick is counted as a miss;
- **overrun**: simulated time stays exact — no tick is skipped or stretched;
  a tick whose work ends after the next deadline is counted as an overrun,
  and the next tick starts late (its lateness shows it).

Lateness (start of the tick's work minus its deadline), round-trip times and
both counters are reported; they come from the wall clock, so a real-time
log is not byte-reproducible (a lockstep one is). Sensing, actuation, the
decoding of the answers and the record are the tick path lockstep uses too
(rig/tickpath.py); the log's link counters are the link's own (lockstep's count
what its loop has consumed).
"""

from __future__ import annotations

import array
import gc
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from firmware_link import LinkClosedError
from firmware_link.framing import BAD_FRAME
from firmware_link.links import Link
from rig.errors import FirmwareExited
from rig.estimator import OnlineEstimator
from rig.faults import FaultSet
from rig.lockstep import firmware_exited
from rig.processes import FirmwareProcess
from rig.protocol_monitor import ProtocolMonitor
from rig.recorder import Recorder
from rig.tickpath import TickPath
from rig.trajectory import SigmoidTrajectory
from sim import Plant
from virtual_device import VirtualDevice
from virtual_device.torque_device import TorqueDevice

SPIN_NS = 300_000  # spin the last 0.3 ms before a deadline; wait on the link before that
# SCHED_FIFO is optional (--rt-priority): measured here it made p99 lateness worse (240 us
# against 47 without), because the spinning rig starves the kernel worker that moves pty
# data on its CPU; a real board's USB-serial path may differ (docs/performance.md)


@dataclass
class RealtimeStats:
    lateness_ns: array.array[int] = field(default_factory=lambda: array.array("q"))
    misses: int = 0
    overruns: int = 0
    owed: int = 0
    scheduler: str = "default"

    def summary(self) -> dict[str, Any]:
        s = sorted(self.lateness_ns)
        n = len(s)

        def q(p: float) -> float | None:
            return s[min(n - 1, int(p * n))] / 1e3 if n else None

        return {"ticks": n, "lateness_us_p50": q(0.5), "lateness_us_p99": q(0.99),
                "lateness_us_p999": q(0.999), "lateness_us_max": s[-1] / 1e3 if n else None,
                "misses": self.misses, "owed": self.owed,
                "miss_rate": self.misses / self.owed if self.owed else 0.0,
                "overruns": self.overruns, "scheduler": self.scheduler}


def set_realtime_priority(cpu: int | None = 1) -> str:
    """SCHED_FIFO and a CPU where permitted; returns what was obtained, never raises."""
    got = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        got.append("SCHED_FIFO 50")
    except (PermissionError, OSError, AttributeError) as err:
        got.append(f"default scheduler (SCHED_FIFO refused: {err}; run as root or grant CAP_SYS_NICE)")
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            if cpu in os.sched_getaffinity(0):
                os.sched_setaffinity(0, {cpu})
                got.append(f"CPU {cpu}")
        except OSError as err:
            got.append(f"no affinity ({err})")
    return ", ".join(got)


def restore_priority(saved: tuple[int, Any, set[int]] | None) -> None:
    if saved is None:
        return
    policy, param, cpus = saved
    try:
        os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, cpus)
    except OSError:
        pass


def run_realtime(*, link: Link, plant: Plant, device: VirtualDevice | TorqueDevice, traj: SigmoidTrajectory,
                 rec: Recorder, proc: FirmwareProcess | None, n_ticks: int, tick_rate_hz: int,
                 period: int, latency: int, faults: FaultSet | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 estimator: OnlineEstimator | None = None, priority: bool = False,
                 stats: RealtimeStats | None = None, monitor: ProtocolMonitor | None = None) -> int:
    # a cut link carries nothing in real time; CLOCK(RESYNC) when it is back (lockstep=False)
    path = TickPath(link, device=device, plant=plant, traj=traj, rec=rec, tick_rate_hz=tick_rate_hz,
                    period=period, estimator=estimator, faults=faults, monitor=monitor, lockstep=False)
    dt_ns = 1_000_000_000 // tick_rate_hz
    mon = path.monitor
    cmd_id, cmd_dec = path.command_id, path.decode_command
    apply_command = path.apply_command
    telemetry = path.telemetry.get
    sense, sensor_frame, actuate, record = path.sense, path.sensor_frame, path.actuate, path.record
    st = stats if stats is not None else RealtimeStats()
    lstats = link.stats
    perf = time.perf_counter_ns
    mono = time.monotonic_ns
    sleep = time.sleep
    sent_ns = [0] * 4096
    saved = None
    if priority:
        try:
            saved = (os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0))
        except OSError:
            saved = None
        st.scheduler = set_realtime_priority()

    last_answered = -1

    def exited(k: int) -> FirmwareExited:
        return firmware_exited(proc, k)

    inbox: list[tuple[int, bytes, int]] = []  # (id, payload, arrival ns)
    fd = link.fileno() if hasattr(link, "fileno") else None
    rlist = [fd] if fd is not None else []
    recv = link.recv

    def drain() -> None:
        try:
            got = recv(0.0)
        except LinkClosedError:
            raise exited(-1) from None
        if got:
            now = perf()
            inbox.extend((mid, payload, now) for mid, payload in got)

    gc.collect()
    gc.disable()  # no collector pauses inside the paced loop; re-enabled after it
    t0 = mono() + 2 * dt_ns
    try:
        for k in range(n_ticks):
            deadline = t0 + k * dt_ns
            # hybrid wait: sleep to SPIN_NS before the deadline, then spin, reading the link
            # meanwhile so that a command's arrival time (its round trip) is measured to the us
            left = deadline - mono()
            while left > SPIN_NS:
                if fd is None:
                    sleep((left - SPIN_NS) / 1e9)
                elif select.select(rlist, (), (), (left - SPIN_NS) / 1e9)[0]:
                    drain()  # woken by data: its arrival time is its round trip
                left = deadline - mono()
            while mono() < deadline:
                drain()
            st.lateness_ns.append(mono() - deadline)
            q, dq, currents, adc, diag = sense(k, None)
            sent_ns[k & 0xFFF] = perf()
            frame, _, delivered = sensor_frame(k, diag, adc)
            try:
                if frame:
                    link.send_framed(frame)
            except LinkClosedError:
                raise exited(k) from None
            drain()
            # apply what has arrived: the newest command wins, when it arrives
            msgs, inbox[:] = list(inbox), []
            for mid, payload, arrived in msgs:
                if mid == cmd_id:
                    c = cmd_dec(payload)
                    echo = int(c[0])
                    lstats.record_rtt(arrived - sent_ns[echo])
                    ahead = (k - echo) & 0xFFF
                    answered = k - ahead
                    mon.command(c, answered, k)
                    if answered < 0 or not mon.control_tick(answered):
                        mon.echo_violation(k, f"COMMAND echoes {echo}: not a control tick sent so far")
                    # the newest wins; a COMMAND repeating the last answered tick is the firmware's
                    # unsolicited safe-state report (its watchdog tripped between ticks)
                    if answered > last_answered or mon.safe_report(c, answered):
                        last_answered = answered
                        mon.last_answered = answered
                        apply_command(c, answered)
                    else:
                        mon.echo_violation(k, f"COMMAND({answered}) after COMMAND({last_answered}): "
                                              "answered twice or out of order")
                elif (store := telemetry(mid)) is not None:
                    mon.telemetry(mid, store(payload), k)
                elif mid != BAD_FRAME:
                    mon.unexpected(mid, k)
            # the command owed for this tick's step is that of tick k - 1 - latency + 1 = k - latency
            owed_tick = k - max(latency, 1)
            if owed_tick >= 0 and owed_tick % period == 0:
                st.owed += 1
                if last_answered < owed_tick:
                    st.misses += 1  # hold the last command
                    lstats.drops += 1
            if proc is not None and not proc.alive():
                raise exited(k)
            v, tau = actuate(dq)  # steps the plant over [k, k+1)
            record(k, q, dq, tau, v, currents, adc, 1 if delivered else 0, diag,
                   (lstats.tx_frames, lstats.rx_frames, lstats.bad_frames, lstats.drops))
            if mono() > deadline + dt_ns:
                st.overruns += 1
            if progress is not None and k % 1000 == 0:
                progress(k, n_ticks)
    finally:
        gc.enable()
        restore_priority(saved)
    if progress is not None:
        progress(n_ticks, n_ticks)
    return n_ticks
