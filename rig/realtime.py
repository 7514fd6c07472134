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
import resource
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
#: the spin under SCHED_FIFO. Measured (20 s FIFO runs, 2026-12-22, load 1.3-3.9 on 2 cores; the
#: ticks whose sleep ended after the deadline): 50 us 798 and 120, 150 us 44 and 44, 250 us 62, 32
#: and 8, 400 us 18 and 37 -- the VM wakes the rig late often enough that a short spin does not
#: absorb it; [E] 250 us leaves the kernel's pty worker on the rig's CPU three quarters of a tick
SPIN_FIFO_NS = 250_000
# SCHED_FIFO is optional (--rt-priority). On this shared 2-core VM (load 3-5) it is what makes real
# time usable: 20 s runs, rig bench, 2026-12-22: overruns 163 against 4623 without, misses 1.6 %
# against 12.6 %; the tail that is left is the VM's wake-up latency (every late tick woke late,
# docs/performance.md). An earlier measurement on a quiet machine had FIFO worse at p99 (240 us
# against 47), put down to a 300 us spin starving the kernel's pty worker on the rig's CPU; with
# the writer and the firmware also under FIFO that did not show today (SPIN_FIFO_NS).


#: what happened around a tick (RealtimeStats.marks): in the wait before its start (from the
#: previous tick's end), and in its work (from its start to the end of its record)
WAIT_DESCHEDULED = 1  # the thread was preempted (an involuntary context switch, getrusage)
WAIT_CHUNK = 2        # the log's writer thread wrote a chunk, or was at work when the tick began
WAIT_GC = 4           # the garbage collector ran
WORK_DESCHEDULED = 8
WORK_CHUNK = 16
WORK_GC = 32
AFTER_OVERRUN = 64    # the tick before overran (this one starts late because of it)
WAIT_WRITER = 128     # the log's writer thread ran (it takes the GIL), with or without a chunk
WORK_WRITER = 256
WAIT_WOKE_LATE = 512  # the thread came out of its sleep after the deadline (the kernel's or the VM's
#                       wake-up, or the GIL on the way back): the spin had nothing left to absorb
#: a tick this late counts as late in the attribution (the p99.9 goal, docs/performance.md)
LATE_NS = 200_000


def _quantiles(values: list[int], scale: float = 1e3) -> dict[str, float | None]:
    s = sorted(values)
    n = len(s)

    def q(p: float) -> float | None:
        return s[min(n - 1, int(p * n))] / scale if n else None

    return {"p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": s[-1] / scale if n else None}


@dataclass
class RealtimeStats:
    lateness_ns: array.array[int] = field(default_factory=lambda: array.array("q"))
    #: the paced loop's own work a tick: from the tick's start to the end of its record
    work_ns: array.array[int] = field(default_factory=lambda: array.array("q"))
    #: per tick, the WAIT_* / WORK_* / AFTER_OVERRUN bits
    marks: array.array[int] = field(default_factory=lambda: array.array("H"))
    #: per tick, 1 if its work ended after the next tick's deadline
    overran: array.array[int] = field(default_factory=lambda: array.array("B"))
    misses: int = 0
    overruns: int = 0
    owed: int = 0
    scheduler: str = "default"
    spin_us: float = SPIN_NS / 1e3
    #: CPU time the hypervisor took from this VM over the loop (/proc/stat steal), ms
    steal_ms: float | None = None

    def attribution(self) -> dict[str, Any]:
        """What the ticks that overran and the late ticks (lateness > LATE_NS) coincide with: a
        tick may count under several causes; ``unexplained`` has none of them."""
        lat, marks, over, work = self.lateness_ns, self.marks, self.overran, self.work_ns
        n = min(len(lat), len(marks), len(over), len(work))
        o = {"ticks": 0, "chunk_written": 0, "writer_ran": 0, "gc": 0, "descheduled": 0,
             "after_overrun": 0, "woke_late": 0, "started_late": 0, "own_work_over_1ms": 0,
             "unexplained": 0}
        late = {"ticks": 0, "chunk_written": 0, "writer_ran": 0, "gc": 0, "descheduled": 0,
                "after_overrun": 0, "woke_late": 0, "unexplained": 0}
        for k in range(n):
            m = marks[k]
            if over[k]:
                o["ticks"] += 1
                causes = [("chunk_written", m & (WAIT_CHUNK | WORK_CHUNK)),
                          ("writer_ran", m & (WAIT_WRITER | WORK_WRITER)), ("gc", m & (WAIT_GC | WORK_GC)),
                          ("descheduled", m & (WAIT_DESCHEDULED | WORK_DESCHEDULED)),
                          ("after_overrun", m & AFTER_OVERRUN), ("woke_late", m & WAIT_WOKE_LATE),
                          ("started_late", lat[k] > LATE_NS),
                          ("own_work_over_1ms", work[k] > 1_000_000)]
                hit = [name for name, c in causes if c]
                for name in hit:
                    o[name] += 1
                if not hit:
                    o["unexplained"] += 1
            if lat[k] > LATE_NS:
                late["ticks"] += 1
                causes = [("chunk_written", m & WAIT_CHUNK), ("writer_ran", m & WAIT_WRITER),
                          ("gc", m & WAIT_GC),
                          ("descheduled", m & WAIT_DESCHEDULED), ("after_overrun", m & AFTER_OVERRUN),
                          ("woke_late", m & WAIT_WOKE_LATE)]
                hit = [name for name, c in causes if c]
                for name in hit:
                    late[name] += 1
                if not hit:
                    late["unexplained"] += 1
        chunk = [work[k] for k in range(n) if marks[k] & WORK_CHUNK]
        plain = [work[k] for k in range(n) if not marks[k] & (WORK_CHUNK | WORK_DESCHEDULED | WORK_GC)]
        return {"overruns": o, "late_ticks": late, "late_us": LATE_NS / 1e3,
                "ticks_with": {"chunk_written": sum(1 for k in range(n)
                                                    if marks[k] & (WAIT_CHUNK | WORK_CHUNK)),
                               "descheduled": sum(1 for k in range(n)
                                                  if marks[k] & (WAIT_DESCHEDULED | WORK_DESCHEDULED)),
                               "writer_ran": sum(1 for k in range(n)
                                                 if marks[k] & (WAIT_WRITER | WORK_WRITER)),
                               "gc": sum(1 for k in range(n) if marks[k] & (WAIT_GC | WORK_GC)),
                               "woke_late": sum(1 for k in range(n) if marks[k] & WAIT_WOKE_LATE)},
                "work_us": _quantiles(list(work[:n])),
                "work_us_chunk_ticks": _quantiles(chunk),
                "work_us_quiet_ticks": _quantiles(plain)}

    def summary(self) -> dict[str, Any]:
        q = _quantiles(list(self.lateness_ns))
        n = len(self.lateness_ns)
        return {"ticks": n, "lateness_us_p50": q["p50"], "lateness_us_p99": q["p99"],
                "lateness_us_p999": q["p999"], "lateness_us_max": q["max"],
                "misses": self.misses, "owed": self.owed,
                "miss_rate": self.misses / self.owed if self.owed else 0.0,
                "overruns": self.overruns, "scheduler": self.scheduler, "spin_us": self.spin_us,
                "steal_ms": self.steal_ms,
                "attribution": self.attribution()}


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


def _writer_fifo(rec: Recorder) -> str | None:
    """The log's writer thread under SCHED_FIFO one below the paced loop's, so that no ordinary
    process preempts it while it holds the GIL the loop waits for; None where refused."""
    tid = rec.writer_thread_id
    if tid is None:
        return None
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(49))
    except (PermissionError, OSError):
        return None
    return "log writer SCHED_FIFO 49"


def _firmware_fifo(proc: FirmwareProcess | None) -> str | None:
    """The firmware process under SCHED_FIFO 48 (it blocks on its link between ticks), so that the
    machine's other processes on its CPU do not delay its answers into misses; None where
    refused or there is no process."""
    pid = getattr(proc, "pid", None)
    if not isinstance(pid, int):
        return None
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(48))
    except (PermissionError, OSError):
        return None
    return "firmware SCHED_FIFO 48"


def _steal_ticks() -> int | None:
    """The VM's steal time so far (/proc/stat, clock ticks), None where there is none."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return None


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
                 stats: RealtimeStats | None = None, monitor: ProtocolMonitor | None = None,
                 spin_ns: int | None = None) -> int:
    """Run ``n_ticks`` ticks paced on the wall clock; return the number run.

    Per tick, ``stats`` gets the lateness, the loop's own work time, whether the work ended
    after the next deadline, and marks (WAIT_* / WORK_*): an involuntary context switch of this
    thread, a chunk the log's writer thread wrote, a garbage collection, in the wait before the
    tick and in its work -- what ``RealtimeStats.attribution`` lays the overruns and late ticks
    against. ``spin_ns``: the spin before each deadline (SPIN_NS, or SPIN_FIFO_NS with
    ``priority``)."""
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
        if "FIFO" in st.scheduler:
            for got in (_writer_fifo(rec), _firmware_fifo(proc)):
                if got is not None:
                    st.scheduler += f", {got}"
    spin = spin_ns if spin_ns is not None else (SPIN_FIFO_NS if priority and "FIFO" in st.scheduler
                                                 else SPIN_NS)
    st.spin_us = spin / 1e3
    # per-tick measurements, preallocated (nothing grows inside the loop)
    lateness = array.array("q", bytes(8 * n_ticks))
    work = array.array("q", bytes(8 * n_ticks))
    marks = array.array("H", bytes(2 * n_ticks))
    overran = array.array("B", bytes(n_ticks))
    usage = resource.getrusage
    thread = resource.RUSAGE_THREAD
    gcs = [0]

    def gc_seen(phase: str, _info: dict[str, Any]) -> None:
        if phase == "start":
            gcs[0] += 1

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
    gc.callbacks.append(gc_seen)
    k = 0
    t0 = mono() + 2 * dt_ns
    csw = usage(thread).ru_nivcsw
    chunks, rounds = rec.chunks_written, rec.writer_rounds
    steal0 = _steal_ticks()
    gc_n = 0
    after = 0
    try:
        for k in range(n_ticks):
            deadline = t0 + k * dt_ns
            # hybrid wait: sleep to `spin` before the deadline, then spin, reading the link
            # meanwhile so that a command's arrival time (its round trip) is measured to the us
            left = deadline - mono()
            while left > spin:
                if fd is None:
                    sleep((left - spin) / 1e9)
                elif select.select(rlist, (), (), (left - spin) / 1e9)[0]:
                    drain()  # woken by data: its arrival time is its round trip
                left = deadline - mono()
            woke_late = left < 0
            while mono() < deadline:
                drain()
            start = mono()
            lateness[k] = start - deadline
            # the wait's marks: from the previous tick's end to this start
            sw, w = usage(thread).ru_nivcsw, rec.chunks_written
            m = (after | WAIT_WOKE_LATE) if woke_late else after
            if sw != csw:
                m |= WAIT_DESCHEDULED
            if w != chunks:
                m |= WAIT_CHUNK
            if rec.writer_rounds != rounds or rec.writer_busy:
                m |= WAIT_WRITER
            if gcs[0] != gc_n:
                m |= WAIT_GC
            csw, chunks, gc_n, rounds = sw, w, gcs[0], rec.writer_rounds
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
            for mid, payload, arrived in inbox:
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
            inbox.clear()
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
            end = mono()
            work[k] = end - start
            # the work's marks: from this start to the end of its record
            sw, w = usage(thread).ru_nivcsw, rec.chunks_written
            if sw != csw:
                m |= WORK_DESCHEDULED
            if w != chunks:
                m |= WORK_CHUNK
            if rec.writer_rounds != rounds:
                m |= WORK_WRITER
            if gcs[0] != gc_n:
                m |= WORK_GC
            csw, chunks, gc_n, rounds = sw, w, gcs[0], rec.writer_rounds
            marks[k] = m
            if end > deadline + dt_ns:
                st.overruns += 1
                overran[k] = 1
                after = AFTER_OVERRUN
            else:
                after = 0
            if progress is not None and k % 1000 == 0:
                progress(k, n_ticks)
        k = n_ticks
    finally:
        gc.callbacks.remove(gc_seen)
        gc.enable()
        restore_priority(saved)
        steal1 = _steal_ticks()
        if steal0 is not None and steal1 is not None:
            st.steal_ms = (steal1 - steal0) * 1000 / os.sysconf("SC_CLK_TCK")
        done = k  # the ticks measured (all of them, or up to the one that ended the run)
        st.lateness_ns = lateness[:done] if done < n_ticks else lateness
        st.work_ns, st.marks, st.overran = work[:done], marks[:done], overran[:done]
    if progress is not None:
        progress(n_ticks, n_ticks)
    return n_ticks
