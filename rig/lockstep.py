"""The lockstep hot loop: one tick per iteration, the firmware's round trip hidden.

Sensing, actuation, the decoding of the answers and the record are the tick
path both modes share (rig/tickpath.py); this module is lockstep's exchange:
when SENSOR(k) goes out and how COMMAND(k) is awaited.

Time model (docs/time-model.md): the rig owns the clock. At tick k (t = k dt) the
device samples the plant and SENSOR(k) goes out; the plant steps over
[k, k+1) with the command in force; on a tick that owes a command
(k % control_period == 0) the rig waits for COMMAND(k), which applies
``latency`` ticks later (default 1: over [k+1, k+2), as a real board's
would).

Pipelining (latency >= 1). COMMAND(k) is not needed before step k+1, and
SENSOR(k+1) depends only on the state after step k, so the rig sends
SENSOR(k+1) *before* it waits for COMMAND(k): the firmware works on tick
k+1 while the rig records tick k, and the rig's Python work overlaps the
pty round trip instead of adding to it. The firmware still sees one
ordered stream and answers each tick from the inputs up to it, so the run
is exactly what a strictly alternating loop would give, byte for byte.
Messages are consumed in stream order and a wait stops right after the
awaited COMMAND; what follows stays queued for the next wait, so the
telemetry recorded with tick k is always the telemetry of tick k.
A firmware action (kill, suspend) due at tick k+1 turns the pipelining off
for that tick, so that it lands after the firmware has answered tick k.

An owed COMMAND that does not come is waited for ``command_timeout`` of wall
time, unless the link says no answer can come any more
(``Link.answer_possible()``: the in-process core runs only inside the rig's
writes, so a stalled one never answers); then it is counted missing at once,
with the same drop, log and verdict.

A SENSOR suppressed by a fault is replaced by CLOCK(k): the wire is silent
for data but the firmware's clock still advances, so its link-silence
watchdog fires at the right simulated tick (docs/protocol.md).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from firmware_link import LinkClosedError
from firmware_link.framing import BAD_FRAME
from firmware_link.links import Link
from rig.errors import FirmwareExited, FirmwareStalled
from rig.estimator import OnlineEstimator
from rig.faults import FaultSet
from rig.processes import FirmwareProcess, describe_exit
from rig.protocol_monitor import ProtocolMonitor
from rig.recorder import Recorder
from rig.tickpath import TickPath
from rig.trajectory import SigmoidTrajectory
from sim import Plant
from virtual_device import VirtualDevice
from virtual_device.torque_device import TorqueDevice

STALL_DROPS = 3  # consecutive missing commands that mean the firmware stalled
FirmwareAction = Callable[[FirmwareProcess], None]


def firmware_exited(proc: FirmwareProcess | None, k: int) -> FirmwareExited:
    """The error for a firmware that went away at tick k, with its status and last words."""
    code = proc.wait(1.0) if proc else None
    return FirmwareExited(f"the firmware exited at tick {k} ({describe_exit(code)})"
                          + stderr_tail(proc), code, k)


def stderr_tail(proc: FirmwareProcess | None) -> str:
    if proc is None:
        return ""
    time.sleep(0.05)  # let the stderr reader catch the last lines
    lines = proc.last_lines(5)
    return ("; its last stderr lines:\n  " + "\n  ".join(lines)) if lines else ""


def run_lockstep(*, link: Link, plant: Plant, device: VirtualDevice | TorqueDevice, traj: SigmoidTrajectory,
                 rec: Recorder, proc: FirmwareProcess | None, n_ticks: int, tick_rate_hz: int,
                 period: int, latency: int, command_timeout: float,
                 faults: FaultSet | None = None,
                 actions: Sequence[tuple[int, FirmwareAction]] = (),
                 frame_filter: Callable[[int, bytes], tuple[bytes, bool]] | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 estimator: OnlineEstimator | None = None,
                 monitor: ProtocolMonitor | None = None) -> int:
    """Run ``n_ticks`` ticks; return the number run. Raises FirmwareExited/Stalled.

    ``monitor`` checks every message the firmware sends (rig/protocol_monitor.py)."""
    path = TickPath(link, device=device, plant=plant, traj=traj, rec=rec, tick_rate_hz=tick_rate_hz,
                    period=period, estimator=estimator, faults=faults, monitor=monitor, lockstep=True)
    dt = path.dt
    mon = path.monitor
    cmd_id, cmd_dec = path.command_id, path.decode_command
    apply_command = path.apply_command
    telemetry = path.telemetry.get
    sense, sensor_frame, actuate, record = path.sense, path.sensor_frame, path.actuate, path.record
    live = path.live
    stats = link.stats
    record_rtt = stats.record_rtt
    send_framed = link.send_framed
    recv = link.recv
    # whether an owed answer can still come while the rig waits (False for the in-process core,
    # which runs only inside the rig's writes): a property of the link, asked once
    possible = link.answer_possible()
    wait_s = 0.05 if possible else 0.0
    perf = time.perf_counter_ns
    monotonic = time.monotonic
    todo = deque(sorted(actions, key=lambda a: a[0]))
    backlog: deque[tuple[int, bytes]] = deque()
    # counters recorded per tick count what the loop has consumed, in stream
    # order: the link's own counters depend on when reads happened
    consumed = 0
    bad_consumed = 0

    pending: deque[tuple[int, int, tuple[float, ...]]] = deque()
    drops_in_a_row = 0
    sent_max = -1  # the newest tick whose SENSOR/CLOCK went out
    rechecked = False  # the COMMAND at the backlog's head was already checked (put back)

    def exited(k: int) -> FirmwareExited:
        return firmware_exited(proc, k)

    def wait_command(k: int, t_sent: int) -> tuple[float, ...] | None:
        """Consume the stream up to COMMAND(k); None if it never comes.

        With a link delay, k is the (older) tick of the SENSOR that went out."""
        nonlocal drops_in_a_row, consumed, bad_consumed, rechecked
        want = k & 0xFFF
        deadline = 0.0
        while True:
            while backlog:
                mid, payload = backlog.popleft()
                consumed += 1
                if mid == cmd_id:
                    c = cmd_dec(payload)
                    ahead = (int(c[0]) - want) & 0xFFF
                    full = k + ahead if ahead < 0x800 else k + ahead - 0x1000
                    checked, rechecked = rechecked, False
                    if not checked:
                        mon.command(c, full, k)
                        if not mon.control_tick(full):
                            mon.echo_violation(k, f"COMMAND({full}) answers a tick that is not a control "
                                                  f"tick (period {period})")
                    if ahead == 0:
                        record_rtt(perf() - t_sent)
                        drops_in_a_row = 0
                        mon.last_answered = k
                        if faults is not None and faults.stall is not None:
                            faults.answered_while_stalled(k)
                        return c
                    if ahead < 0x800:  # the answer to a later tick: ours was lost
                        if full > sent_max:
                            mon.echo_violation(k, f"COMMAND echoes tick {full}, which was never sent "
                                                  f"(awaiting {k})")
                        elif mon.strict:
                            mon.echo_violation(k, f"tick {k} was not answered (the next COMMAND answers "
                                                  f"{full})")
                        backlog.appendleft((mid, payload))
                        consumed -= 1
                        rechecked = True
                        _drop(k)
                        return None
                    if full < 0:
                        mon.echo_violation(k, f"COMMAND echoes {int(c[0])} (tick {full}) before any tick "
                                              f"was answered (awaiting {k})")
                    elif full <= mon.last_answered:
                        if not mon.safe_report(c, full):
                            mon.echo_violation(k, f"tick {full} answered twice (awaiting {k})")
                    elif mon.strict:
                        mon.echo_violation(k, f"an answer to tick {full} arrived while {k} was awaited")
                    stats.late += 1
                elif (store := telemetry(mid)) is not None:
                    mon.telemetry(mid, store(payload), k)
                elif mid == BAD_FRAME:
                    bad_consumed += 1
                    consumed -= 1
                else:
                    mon.unexpected(mid, k)
            try:
                backlog.extend(recv(wait_s))
            except LinkClosedError:
                raise exited(k) from None
            if backlog:
                continue
            if proc is not None and not proc.alive():
                raise exited(k)
            if not possible:  # nothing more can come (an in-process core not stepped): no wait
                _drop(k, waited=False)
                return None
            now = monotonic()
            if not deadline:
                deadline = now + command_timeout
            elif now > deadline:
                _drop(k)
                return None

    def _drop(k: int, waited: bool = True) -> None:
        nonlocal drops_in_a_row
        stats.drops += 1
        drops_in_a_row += 1
        if drops_in_a_row >= STALL_DROPS:
            if not waited:
                raise FirmwareStalled(
                    f"the firmware stopped answering: no COMMAND for {STALL_DROPS} owed ticks in a row "
                    f"(last tick {k}): none could come, the in-process core was not stepped", k)
            raise FirmwareStalled(
                f"the firmware stopped answering: no COMMAND for {STALL_DROPS} owed ticks in a row, "
                f"{command_timeout:g} s each (last tick {k}); it is still running", k)
        return

    stamp = hasattr(link, "now")  # a CAN link stamps its traffic log with simulated time

    def prepare(k: int) -> tuple[Any, ...]:
        """Sample the plant at tick k (faults applied) and build what goes on the wire."""
        if stamp:
            link.now = k * dt  # type: ignore[attr-defined]
        q, dq, currents, adc, diag = sense(k, live)
        frame, expect, delivered = sensor_frame(k, diag, adc)
        if frame_filter is not None:
            frame, answer = frame_filter(k, frame)
            if not answer:
                expect = None
        return frame, expect, not delivered, q, dq, currents, adc, diag

    def send(k: int, frame: bytes) -> int:
        nonlocal sent_max
        while todo and todo[0][0] <= k:
            act = todo.popleft()[1]
            if proc is not None:
                act(proc)
        t = perf()
        if not frame:
            return t  # the link carried nothing this tick (a fault)
        sent_max = k
        try:
            send_framed(frame)
        except LinkClosedError:
            raise exited(k) from None
        return t

    cur = prepare(0)
    t_cur = send(0, cur[0])
    for k in range(n_ticks):
        _, expect, suppressed, q, dq, currents, adc, diag = cur
        owed = expect is not None and expect % period == 0
        if owed and latency == 0:
            c = wait_command(expect, t_cur)
            if c is not None:
                pending.append((k, expect, c))
        while pending and pending[0][0] <= k:
            _, answered, c = pending.popleft()
            apply_command(c, answered)
        v, tau = actuate(dq)  # steps the plant: its ee and tau_ext are those of tick k, its q of k+1
        early = False
        if k + 1 < n_ticks:
            nxt = prepare(k + 1)
            early = latency > 0 and not (todo and todo[0][0] <= k + 1)
            if early:
                t_nxt = send(k + 1, nxt[0])
        if owed and latency > 0:
            c = wait_command(expect, t_cur)
            if c is not None:
                pending.append((k + latency, expect, c))
        record(k, q, dq, tau, v, currents, adc, 0 if suppressed else 1, diag,
               (stats.tx_frames, consumed, bad_consumed, stats.drops))
        if progress is not None and k % 1000 == 0:
            progress(k, n_ticks)
        if k + 1 < n_ticks:
            if not early:
                t_nxt = send(k + 1, nxt[0])
            cur, t_cur = nxt, t_nxt
    if progress is not None:
        progress(n_ticks, n_ticks)
    return n_ticks
