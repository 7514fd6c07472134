"""``rig bench``: the lockstep real-time factor, the cost of each stage, and the floor.

All numbers come from one invocation, so they can be compared as ratios on
a noisy machine. The floor is what no loop can beat here: a bare PyBullet
step of this model plus a bare pty round trip through a trivial C echo
program (firmware/tools/echo.c) carrying one SENSOR-sized frame each way.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from firmware_link import FrameDecoder, load_catalogue
from firmware_link.framing import encode_frame
from firmware_link.links import PtyLink
from rig import docstamp
from rig.loop import Run, build_fixtures
from rig.processes import FirmwareProcess, build_firmware, resolve_firmware
from rig.recorder import TICK_STRUCT, Recorder
from rig.scenario import DEFAULT_SCENARIO, load_scenario
from sim import Plant
from virtual_device import VirtualDevice, load_profile

N_MICRO = 5000
#: the real-time summary keys the JSON carries at its top (the rest is in ``realtime_detail``)
REALTIME_KEYS = ("lateness_us_p50", "lateness_us_p99", "lateness_us_p999", "lateness_us_max", "miss_rate",
                 "overruns", "scheduler")


def _per_call_us(fn: Any, n: int = N_MICRO) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e6


def _echo_rtt_us(n: int) -> float:
    binary = build_firmware("host").parent / "echo"
    link = PtyLink()
    proc = FirmwareProcess([str(binary), "--device", link.slave_path])
    try:
        frame = encode_frame(0x40, bytes(8))
        time.sleep(0.05)
        link.release_slave()
        fd = link.master
        os.set_blocking(fd, True)  # the bare floor: blocking write, blocking read
        for _ in range(200):  # warm-up
            os.write(fd, frame)
            got = 0
            while got < len(frame):
                got += len(os.read(fd, 64))
        t = time.perf_counter()
        for _ in range(n):
            os.write(fd, frame)
            got = 0
            while got < len(frame):
                got += len(os.read(fd, 64))
        return (time.perf_counter() - t) / n * 1e6
    finally:
        link.close()
        proc.stop()


def pacer_floor(seconds: float, fifo: bool) -> dict[str, Any]:
    """The machine's own floor for real time: the paced loop's wait (sleep, then spin the last
    SPIN_NS / SPIN_FIFO_NS) with no work, ``seconds`` of 1 kHz deadlines, in this thread
    (SCHED_FIFO on CPU 1 where ``fifo`` and permitted): its lateness quantiles, the ticks later
    than LATE_NS, and the VM's steal time meanwhile. What the rig's tail has beyond it is the rig's."""
    import array
    import select

    from rig.realtime import (
        LATE_NS,
        SPIN_FIFO_NS,
        SPIN_NS,
        _quantiles,
        _steal_ticks,
        restore_priority,
        set_realtime_priority,
    )

    saved = (os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0))
    scheduler = set_realtime_priority() if fifo else "default"
    spin = SPIN_FIFO_NS if "SCHED_FIFO" in scheduler.split(",")[0] else SPIN_NS
    n = int(seconds * 1000)
    lat = array.array("q", bytes(8 * n))
    mono = time.monotonic_ns
    steal0 = _steal_ticks()
    try:
        t0 = mono() + 2_000_000
        for k in range(n):
            deadline = t0 + k * 1_000_000
            left = deadline - mono()
            while left > spin:
                select.select((), (), (), (left - spin) / 1e9)
                left = deadline - mono()
            while mono() < deadline:
                pass
            lat[k] = mono() - deadline
    finally:
        restore_priority(saved)
    steal1 = _steal_ticks()
    q = _quantiles(list(lat))
    return {"seconds": seconds, "scheduler": scheduler, "spin_us": spin / 1e3,
            "lateness_us_p50": q["p50"], "lateness_us_p99": q["p99"], "lateness_us_p999": q["p999"],
            "lateness_us_max": q["max"], "late_ticks": sum(1 for x in lat if x > LATE_NS),
            "steal_ms": None if steal0 is None or steal1 is None
            else (steal1 - steal0) * 1000 / os.sysconf("SC_CLK_TCK")}


def _rss_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


#: the exoskeleton's scenario the bench times
EXO_SCENARIO = "exo_shoulder_rotation"


def _lockstep_rtf(
    sc: Any, firmware: str | None, tmp: Path, name: str, progress: Any = None, link: str = "pty"
) -> tuple[float, Any]:
    run = Run(sc, tmp / name, firmware=firmware, on_progress=progress, link=link)
    res = run.execute()
    if res.error:
        raise RuntimeError(f"bench run {name} failed: {res.error}")
    return res.sim_seconds / res.loop_seconds, res


def _inproc_stages() -> list[tuple[str, Any, str]]:
    """(stage, class, method) of an in-process lockstep tick that :func:`inproc_stage_us` times."""
    from firmware_link.framing import FrameDecoder
    from firmware_link.inproc import InprocLink
    from firmware_link.links import StreamLink
    from rig.estimator import OnlineEstimator
    from rig.protocol_monitor import ProtocolMonitor
    from rig.trajectory import SigmoidTrajectory
    from virtual_device.hbridge import HBridge
    from virtual_device.motor import GearMotor

    return [
        ("physics (Plant.step: PyBullet, fixtures, gear friction)", Plant, "step"),
        ("device (VirtualDevice.sample: sensors, ADC)", VirtualDevice, "sample"),
        ("device (HBridge.output)", HBridge, "output"),
        ("device (GearMotor.step)", GearMotor, "step"),
        ("estimator (OnlineEstimator.step)", OnlineEstimator, "step"),
        ("recorder (Recorder.tick)", Recorder, "tick"),
        ("firmware core (InprocLink._step: ctypes call, C core, answer copy)", InprocLink, "_step"),
        ("SENSOR framing (COBS + CRC)", StreamLink, "encode"),
        ("answer decoding (FrameDecoder.feed)", FrameDecoder, "feed"),
        ("protocol monitor (command)", ProtocolMonitor, "command"),
        ("protocol monitor (telemetry)", ProtocolMonitor, "telemetry"),
        ("trajectory (position)", SigmoidTrajectory, "position"),
    ]


def inproc_stage_us(sc: Any, tmp: Path) -> dict[str, float]:
    """Where an in-process lockstep tick goes: µs a tick of each stage, timed inside the loop.

    Each stage's method is wrapped with ``perf_counter_ns`` for one run (in this process, so
    without the supervised worker); the wrapper's own cost, measured on an empty function, is
    taken off each stage and off the loop. ``rest`` is the loop's own Python: rig/lockstep.py,
    the compiled tick path of rig/tickpath.py, the answers' stores, the link's counters.
    ``loop`` is the tick without the instrumentation (wall clock); ``loop_cpu`` the same in
    the loop thread's CPU time, steadier than the wall clock on a loaded machine (the stages'
    shares of ``loop`` times ``loop_cpu`` estimate their CPU cost)."""
    perf = time.perf_counter_ns
    spent: dict[str, int] = {}
    calls: dict[str, int] = {}

    def timed(name: str, fn: Any) -> Any:
        spent[name] = calls[name] = 0

        def wrapper(*a: Any, **k: Any) -> Any:
            t = perf()
            try:
                return fn(*a, **k)
            finally:
                spent[name] += perf() - t
                calls[name] += 1

        return wrapper

    def nothing() -> None:
        return None

    probe = timed("", nothing)
    t0 = perf()
    for _ in range(N_MICRO * 20):
        probe()
    outer = (perf() - t0) / (N_MICRO * 20)  # ns a wrapped call adds to its caller
    inner = spent.pop("") / calls.pop("")  # ns of that inside the timed window
    stages = _inproc_stages()
    saved = [(cls, attr, cls.__dict__[attr]) for _, cls, attr in stages]
    try:
        for name, cls, attr in stages:
            setattr(cls, attr, timed(name, cls.__dict__[attr]))
        run = Run(sc, tmp / "inproc-stages", firmware="inproc", isolate=False)
        loop_fn = run._loop
        cpu_ns = [0]

        def cpu_timed(*a: Any) -> int:
            t = time.thread_time_ns()
            try:
                return loop_fn(*a)
            finally:
                cpu_ns[0] = time.thread_time_ns() - t

        run._loop = cpu_timed  # type: ignore[method-assign,assignment]
        res = run.execute()
    finally:
        for cls, attr, fn in saved:
            setattr(cls, attr, fn)
    if res.error:
        raise RuntimeError(f"bench run inproc-stages failed: {res.error}")
    missed = [name for name, _, _ in stages if not calls[name]]
    if missed:
        raise RuntimeError(f"bench: the in-process tick never called {missed[0]!r}: the tick path changed; "
                           "update rig/bench.py _inproc_stages")
    n = res.ticks
    n_calls = sum(calls.values())
    out = {name: (spent[name] - calls[name] * inner) / n / 1000 for name, _, _ in stages}
    loop = (res.loop_seconds * 1e9 - n_calls * outer) / n / 1000
    out["rest"] = loop - sum(out.values())
    out["loop"] = loop
    out["loop_cpu"] = (cpu_ns[0] - n_calls * outer) / n / 1000
    return out


def _profile(sc: Any, firmware: str | None, tmp: Path) -> list[tuple[str, float, float]]:
    """cProfile of a short lockstep run: (function, own time %, calls per tick), top 12."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    run = Run(sc, tmp / "profile", firmware=firmware)
    orig = run._loop

    def wrapped(*a: Any) -> int:
        prof.enable()
        try:
            return orig(*a)
        finally:
            prof.disable()

    run._loop = wrapped  # type: ignore[method-assign,assignment]
    res = run.execute()
    st = pstats.Stats(prof)
    total = sum(v[2] for v in st.stats.values())  # type: ignore[attr-defined]
    rows = []
    for (file, line, fn), (_cc, nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        rows.append((f"{Path(file).name}:{line}({fn})", 100.0 * tt / total, nc / max(res.ticks, 1)))
    return sorted(rows, key=lambda r: -r[1])[:12]


def run_bench(
    seconds: float = 10.0,
    firmware: str | None = None,
    realtime_seconds: float = 30.0,
    rss_minutes: float = 10.0,
    doc: Path | None = None,
    campaign: bool = False,
    realtime_fifo: bool = True,
) -> dict[str, Any]:
    """All of ``rig bench``'s measurements in one invocation. ``realtime_fifo``: also the
    real-time run under SCHED_FIFO (where refused, that run says so in its ``scheduler``)."""
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = seconds
    resolve_firmware(firmware)  # build before timing
    profile = load_profile(sc.profile)
    dt = 1.0 / sc.tick_rate_hz
    cat = load_catalogue()

    # the pty floor drifts with the machine's load: measure it on both sides of the loop
    echo_before = _echo_rtt_us(N_MICRO)
    with tempfile.TemporaryDirectory() as tmp:
        run = Run(sc, Path(tmp) / "run", firmware=firmware)
        res = run.execute()
        if res.error:
            raise RuntimeError(f"bench run failed: {res.error}")
        loop_us = run.loop_seconds / res.ticks * 1e6
        rtt = res.link["rtt_us"]

        # -- stages, each alone --------------------------------------------------
        plant = Plant(profile, dt, fixtures=build_fixtures(sc, profile))
        physics = _per_call_us(lambda: plant.step((0.01, 0.0)))
        plant.close()
        bare = Plant(profile, dt)
        bare_step = _per_call_us(lambda: bare.step((0.01, 0.0)))
        bare.close()
        dev = VirtualDevice(profile, dt, 0)

        def device() -> None:
            dev.sample((0.1, 0.0))
            dev.actuate((0.2, 0.0), (True, True), (0.5, 0.0))

        device_us = _per_call_us(device)
        sensor = cat["SENSOR"]
        encode_us = _per_call_us(
            lambda: encode_frame(sensor.frame_id, sensor.encode(1, 0, 2048, 2048, 2048, 2048))
        )
        answer = b"".join(
            encode_frame(cat[n].frame_id, bytes(cat[n].length))
            for n in ("TELEM_REF", "TELEM_CTRL", "COMMAND")
        )
        dec = FrameDecoder(cat.lengths)
        codecs = cat.by_id

        def decode() -> None:
            for mid, payload in dec.feed(answer):
                codecs[mid].decode(payload)

        decode_us = _per_call_us(decode)
        rec = Recorder(Path(tmp) / "bench.mcap", {})
        row = tuple(0 for _ in range(len(TICK_STRUCT.unpack(bytes(TICK_STRUCT.size)))))
        recorder_us = _per_call_us(lambda: rec.tick(0, row))
        rec.close()
    echo_after = _echo_rtt_us(N_MICRO)
    echo_us = 0.5 * (echo_before + echo_after)
    floor_us = bare_step + echo_us
    extra: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp2:
        tmp_p = Path(tmp2)
        # lockstep at the paper board's 10 ms control period: it waits only on owed ticks
        sc10 = load_scenario(DEFAULT_SCENARIO)
        sc10.duration = seconds
        sc10.firmware.control_period_ms = 10
        # the in-process tier: the same core and frames, no process and no pty (docs/tiers.md)
        irtf, _ = _lockstep_rtf(sc, "inproc", tmp_p, "inproc")
        extra["inproc_real_time_factor"] = irtf
        extra["inproc_speedup"] = irtf / (1e6 * dt / loop_us)
        extra["inproc_stage_us"] = inproc_stage_us(sc, tmp_p)
        if firmware is None:  # CAN frames in SLCAN text on the pty (--link can): native firmware
            crtf, _ = _lockstep_rtf(sc, firmware, tmp_p, "can", link="can")
            extra["can_real_time_factor"] = crtf
            extra["can_speedup"] = crtf / (1e6 * dt / loop_us)
        # the 7-joint exoskeleton of [FSMC-exo] (docs/exoskeleton.md): its lockstep loop on the
        # tier asked for, and in process
        exo = load_scenario(EXO_SCENARIO)
        exo.duration = min(seconds, exo.duration)
        extra["exo_real_time_factor"], _ = _lockstep_rtf(exo, firmware, tmp_p, "exo")
        extra["exo_inproc_real_time_factor"], _ = _lockstep_rtf(exo, "inproc", tmp_p, "exo-inproc")
        rtf10, _ = _lockstep_rtf(sc10, firmware, tmp_p, "period10")
        extra["real_time_factor_10ms"] = rtf10
        extra["period_10ms_speedup"] = rtf10 / (1e6 * dt / loop_us)
        if realtime_seconds > 0:
            # without and with SCHED_FIFO (--rt-priority), one after the other in this run
            for key, prio in (("realtime", False), ("realtime_fifo", True))[: 2 if realtime_fifo else 1]:
                scr = load_scenario(DEFAULT_SCENARIO)
                scr.duration = realtime_seconds
                rrun = Run(scr, tmp_p / key, firmware=firmware, mode="realtime", rt_priority=prio)
                rres = rrun.execute()
                if rres.error:
                    raise RuntimeError(f"bench real-time run ({key}) failed: {rres.error}")
                rt = dict(rres.realtime or {})
                extra[key] = {k: rt.get(k) for k in REALTIME_KEYS}
                extra[f"{key}_detail"] = rt
                # the machine's floor right after, as long, under the same scheduler
                rt["pacer_floor"] = pacer_floor(min(realtime_seconds, 60.0), prio)
                if doc is not None and rrun.rt_stats is not None and key == "realtime":
                    from rig.figures import write_realtime_figure

                    extra["realtime_figure"] = str(
                        write_realtime_figure(
                            rrun.rt_stats.lateness_ns,
                            doc.parent / "figures" / "performance_realtime.png",
                            "rig bench",
                        )
                    )
        if rss_minutes > 0:
            scm = load_scenario(DEFAULT_SCENARIO)
            scm.duration = rss_minutes * 60.0
            samples: dict[str, int] = {}

            def sample_rss(k: int, n: int) -> None:
                if k == 60_000:
                    samples["minute1"] = _rss_kib()
                if k == n:
                    samples["end"] = _rss_kib()

            _lockstep_rtf(scm, firmware, tmp_p, "memory", sample_rss)
            if "minute1" in samples:
                extra["rss_kib_minute1"] = samples["minute1"]
                extra["rss_kib_end"] = samples["end"]
                extra["rss_growth_pct"] = 100.0 * (samples["end"] - samples["minute1"]) / samples["minute1"]
        scp = load_scenario(DEFAULT_SCENARIO)
        scp.duration = 3.0
        extra["profile"] = _profile(scp, firmware, tmp_p)
    result = {
        "firmware": firmware or "native",
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
        "sim_seconds": res.sim_seconds,
        "loop_us_per_tick": loop_us,
        "real_time_factor": 1e6 * dt / loop_us,
        "floor_us_per_tick": floor_us,
        "floor_ratio": loop_us / floor_us,
        "stages_us": {
            "physics_with_fixtures": physics,
            "device_models": device_us,
            "encode_sensor": encode_us,
            "decode_answer": decode_us,
            # pipelined: SENSOR(k) leaves one tick ahead, so this spans ~1.5 loop periods
            "link_round_trip_mean": rtt["mean"] if rtt else None,
            "link_round_trip_p50": rtt["p50"] if rtt else None,
            "recorder": recorder_us,
        },
        "floor_us": {
            "pybullet_step": bare_step,
            "pty_echo_round_trip": echo_us,
            "pty_echo_before_loop": echo_before,
            "pty_echo_after_loop": echo_after,
        },
        "rmse_deg": res.metrics.get("rmse_deg"),
        **extra,
    }
    if campaign:
        # the same small campaign on 1 and 2 local workers (rig/campaign/bench.py)
        from rig.campaign.bench import campaign_bench

        result["campaign"] = campaign_bench()
    if doc is not None:
        write_performance_doc(result, doc)
    return result


def write_performance_doc(r: dict[str, Any], path: Path) -> None:
    m = r["machine"]
    rt = r.get("realtime_detail")
    lines = [
        "# Performance",
        "",
        "Generated by `rig bench` — do not edit by hand. Machine: "
        f"{m['cpus']} CPUs ({m['processor']}), Python {m['python']}; a shared, noisy VM, so every",
        "number below is from one run of the command and comparisons are ratios within it.",
        "",
        "## Lockstep (estimator and recorder on)",
        "",
        f"- {r['loop_us_per_tick']:.1f} µs per tick: **{r['real_time_factor']:.1f}× real time** over "
        f"{r['sim_seconds']:.0f} s simulated (goal ≥ 12×).",
        f"- Floor: {r['floor_us_per_tick']:.1f} µs = a bare PyBullet step "
        f"{r['floor_us']['pybullet_step']:.1f} µs + a bare pty echo round trip "
        f"{r['floor_us']['pty_echo_round_trip']:.1f} µs (firmware/tools/echo.c; "
        f"{r['floor_us']['pty_echo_before_loop']:.1f} before the loop, "
        f"{r['floor_us']['pty_echo_after_loop']:.1f} after); **floor ratio {r['floor_ratio']:.2f}** "
        "(goal ≤ 1.3).",
    ]
    if "inproc_real_time_factor" in r:
        lines.append(
            f"- In process (`--firmware inproc`, docs/tiers.md): {r['inproc_real_time_factor']:.1f}× "
            f"real time, **{r['inproc_speedup']:.2f}×** the pty loop (goal ≥ 50× real time)."
        )
    if "can_real_time_factor" in r:
        lines.append(
            f"- CAN (`--link can`: SLCAN on a pty, read a pty-full at a time): "
            f"{r['can_real_time_factor']:.1f}× real time, **{r['can_speedup']:.2f}×** the serial loop "
            "(goal ≥ 8× real time)."
        )
    if "exo_real_time_factor" in r:
        lines.append(
            f"- The 7-joint exoskeleton (`{EXO_SCENARIO}`, docs/exoskeleton.md): "
            f"{r['exo_real_time_factor']:.1f}× real time over the pty, "
            f"{r['exo_inproc_real_time_factor']:.1f}× in process (goals ≥ 10× and ≥ 20×)."
        )
    if "real_time_factor_10ms" in r:
        lines.append(
            f"- At the paper board's 10 ms control period the loop waits only on the ticks that owe "
            f"a command: {r['real_time_factor_10ms']:.1f}× real time, "
            f"**{r['period_10ms_speedup']:.2f}×** the 1 ms loop."
        )
    if "rss_growth_pct" in r:
        lines.append(
            f"- Memory: RSS {r['rss_kib_minute1'] / 1024:.1f} MiB at simulated minute 1, "
            f"{r['rss_kib_end'] / 1024:.1f} MiB at the end of the run: "
            f"**{r['rss_growth_pct']:+.2f} %** (goal < 5 %)."
        )
    if "campaign" in r:
        c = r["campaign"]
        lines.append(
            f"- Campaign (`rig bench --campaign`, docs/campaigns.md): {c['runs']} runs of "
            f"{c['sim_seconds_per_run']:g} s in process, {c['one_worker_s']:.1f} s on one worker, "
            f"{c['two_workers_s']:.1f} s on two: **ratio {c['ratio']:.2f}** (goal ≤ 0.55 on 2 cores; "
            f"pure CPU work got {c['cpu_control_ratio']:.2f} at the time, load average "
            f"{c['load_average_1min']:.1f})."
        )
    lines += ["", "What each stage costs alone (µs per tick):", "", "| stage | µs |", "| --- | --- |"]
    for k, v in r["stages_us"].items():
        lines.append(f"| {k} | {'–' if v is None else f'{v:.1f}'} |")
    lines += [
        "",
        "The pipelined loop (rig/lockstep.py) hides the rig's own work in the firmware's round trip, so the",
        "loop costs about the larger of the two plus the syscalls; here the rig's Python work "
        "(the stages above,",
        "the pty write, the tuple for the log) is larger than the round trip, which is what keeps "
        "the floor ratio",
        "above the goal. Profile of a 3 s lockstep run (cProfile, own time):",
        "",
        "| function | own time % | calls per tick |",
        "| --- | --- | --- |",
    ]
    for fn, pct, calls in r.get("profile", []):
        lines.append(f"| `{fn}` | {pct:.1f} | {calls:.2f} |")
    if rt:
        lines += ["", "## Real time (1 kHz on the wall clock)", ""]
        for key in ("realtime_detail", "realtime_fifo_detail"):
            if r.get(key):
                lines += realtime_lines(r[key])
        lines += [
            "Policies (rig/realtime.py): a command is applied when it arrives; one not there by "
            "the tick it is",
            "owed for is a miss, and the last command is held; simulated time stays exact "
            "through an overrun,",
            "which is counted and shows as the next tick's lateness. The recorder packs a tick into "
            "a preallocated ring;",
            "its writer thread compresses and writes the chunks (rig/recorder.py), so a chunk costs "
            "the paced loop",
            "no work of its own, only the GIL while the writer's Python parts run.",
            "",
        ]
        if r.get("realtime_figure"):
            lines.append(f"![lateness histogram](figures/{Path(r['realtime_figure']).name})")
    docstamp.write(path, "\n".join(lines) + "\n", "rig.bench")


def _us(x: float | None) -> str:
    return "–" if x is None else f"{x:.0f}"


def realtime_lines(rt: dict[str, Any]) -> list[str]:
    """The generated text of one real-time run: the tail, and what the overruns and the late
    ticks coincide with (rig/realtime.py RealtimeStats.attribution)."""
    lines = [
        f"Over {rt['ticks']} ticks ({rt['ticks'] / 1000:.0f} s), {rt['scheduler']}, spinning the last "
        f"{rt.get('spin_us', 300):.0f} µs before each deadline:",
        "",
        f"- lateness p50 {rt['lateness_us_p50']:.1f} µs, p99 {rt['lateness_us_p99']:.1f} µs "
        f"(goal ≤ 50), p99.9 {rt['lateness_us_p999']:.1f} µs (goal ≤ 200), max "
        f"{rt['lateness_us_max']:.0f} µs;",
        f"- missed commands {rt['misses']} of {rt['owed']} owed ({100 * rt['miss_rate']:.2f} %, goal "
        f"≤ 0.1 %), held as the policy says; overruns {rt['overruns']}.",
    ]
    fl = rt.get("pacer_floor")
    if fl:
        lines.append(
            f"- the machine's floor, the same wait with no work right after ({fl['seconds']:.0f} s, "
            f"rig/bench.py pacer_floor): lateness p99 {_us(fl['lateness_us_p99'])} µs, p99.9 "
            f"{_us(fl['lateness_us_p999'])}, max {_us(fl['lateness_us_max'])}, {fl['late_ticks']} ticks "
            f"later than 200 µs; the VM's steal time {_us(fl['steal_ms'])} ms (the run's: "
            f"{_us(rt.get('steal_ms'))} ms);")
    a = rt.get("attribution")
    if a:
        o, late, tw, w = a["overruns"], a["late_ticks"], a["ticks_with"], a["work_us"]
        lines += [
            f"- the loop's own work a tick (start to the end of its record): p50 {_us(w['p50'])} µs, p99 "
            f"{_us(w['p99'])}, p99.9 {_us(w['p999'])}, max {_us(w['max'])}; "
            + (f"on the ticks a chunk was written during, p50 {_us(a['work_us_chunk_ticks']['p50'])} µs, "
               f"max {_us(a['work_us_chunk_ticks']['max'])};" if a["work_us_chunk_ticks"]["p50"] is not None
               else "no chunk was written during a tick's work (all in the waits between);"),
            f"- ticks the thread was descheduled in (an involuntary context switch, getrusage): "
            f"{tw['descheduled']}; with a chunk written: {tw['chunk_written']}; with a garbage "
            f"collection: {tw['gc']} (the collector is off in the loop).",
            "",
            "What the ticks that overran 1 ms and the late ticks coincide with (a tick may count "
            "under several):",
            "",
            f"| cause | overruns ({o['ticks']}) | ticks later than {a['late_us']:.0f} µs ({late['ticks']}) |",
            "| --- | --- | --- |",
            f"| descheduled (involuntary context switch) | {o['descheduled']} | {late['descheduled']} |",
            f"| a chunk written by the log's writer thread | {o['chunk_written']} | "
            f"{late['chunk_written']} |",
            f"| the writer thread ran (it takes the GIL) | {o['writer_ran']} | {late['writer_ran']} |",
            f"| garbage collection | {o['gc']} | {late['gc']} |",
            f"| the tick before overran | {o['after_overrun']} | {late['after_overrun']} |",
            f"| woke from its sleep after the deadline (kernel/VM wake-up) | {o['woke_late']} | "
            f"{late['woke_late']} |",
            f"| started more than {a['late_us']:.0f} µs late | {o['started_late']} | – |",
            f"| own work over 1 ms | {o['own_work_over_1ms']} | – |",
            f"| none of these | {o['unexplained']} | {late['unexplained']} |",
        ]
    return [*lines, ""]


def format_bench(r: dict[str, Any]) -> str:
    lines = [
        f"machine: {r['machine']['cpus']} CPUs, {r['machine']['processor']}, Python {r['machine']['python']}",
        f"lockstep loop, firmware {r.get('firmware', 'native')}: {r['loop_us_per_tick']:.1f} us/tick over "
        f"{r['sim_seconds']:.1f} s simulated = {r['real_time_factor']:.1f}x real time",
        f"floor: {r['floor_us_per_tick']:.1f} us/tick (PyBullet step {r['floor_us']['pybullet_step']:.1f} + "
        f"pty echo {r['floor_us']['pty_echo_round_trip']:.1f}: {r['floor_us']['pty_echo_before_loop']:.1f} "
        f"before the loop, {r['floor_us']['pty_echo_after_loop']:.1f} after); "
        f"floor ratio {r['floor_ratio']:.2f}",
        "stages, each alone (us per tick):",
    ]
    for k, v in r["stages_us"].items():
        lines.append(f"  {k:<24} {v:8.1f}" if v is not None else f"  {k:<24}        -")
    if "inproc_stage_us" in r:
        st = r["inproc_stage_us"]
        lines.append(f"in process: {r['inproc_real_time_factor']:.1f}x real time; its tick, timed inside "
                     f"the loop ({st['loop']:.1f} us, us per tick):")
        for k, v in st.items():
            if k not in ("loop", "loop_cpu"):
                lines.append(f"  {v:8.1f}  {k}")
        lines.append(f"  (the loop in CPU time: {st['loop_cpu']:.1f} us a tick)")
    if "exo_real_time_factor" in r:
        lines.append(f"exoskeleton ({EXO_SCENARIO}): {r['exo_real_time_factor']:.1f}x real time on "
                     f"{r.get('firmware', 'native')}, {r['exo_inproc_real_time_factor']:.1f}x in process")
    for key in ("realtime_detail", "realtime_fifo_detail"):
        if r.get(key):
            lines.append(f"real time ({key.removesuffix('_detail')}):")
            lines += [f"  {line}" for line in realtime_lines(r[key]) if line]
    if "campaign" in r:
        c = r["campaign"]
        lines.append(f"campaign: {c['runs']} runs, {c['one_worker_s']:.1f} s on 1 worker, "
                     f"{c['two_workers_s']:.1f} s on 2: ratio {c['ratio']:.2f} "
                     f"(pure CPU work: {c['cpu_control_ratio']:.2f})")
    return "\n".join(lines)
