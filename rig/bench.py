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
from rig.loop import Run, build_fixtures
from rig.processes import FirmwareProcess, build_firmware, resolve_firmware
from rig.recorder import TICK_STRUCT, Recorder
from rig.scenario import DEFAULT_SCENARIO, load_scenario
from sim import Plant
from virtual_device import VirtualDevice, load_profile

N_MICRO = 5000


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


def run_bench(seconds: float = 10.0, firmware: str | None = None) -> dict[str, Any]:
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
            lambda: encode_frame(sensor.frame_id, sensor.encode(1, 0, 2048, 2048, 2048, 2048)))
        answer = b"".join(encode_frame(cat[n].frame_id, bytes(cat[n].length))
                          for n in ("TELEM_REF", "TELEM_CTRL", "COMMAND"))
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
    return {
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version()},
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
        "floor_us": {"pybullet_step": bare_step, "pty_echo_round_trip": echo_us,
                     "pty_echo_before_loop": echo_before, "pty_echo_after_loop": echo_after},
        "rmse_deg": res.metrics.get("rmse_deg"),
    }


def format_bench(r: dict[str, Any]) -> str:
    lines = [
        f"machine: {r['machine']['cpus']} CPUs, {r['machine']['processor']}, Python {r['machine']['python']}",
        f"lockstep loop: {r['loop_us_per_tick']:.1f} us/tick over {r['sim_seconds']:.0f} s simulated "
        f"= {r['real_time_factor']:.1f}x real time",
        f"floor: {r['floor_us_per_tick']:.1f} us/tick (PyBullet step {r['floor_us']['pybullet_step']:.1f} + "
        f"pty echo {r['floor_us']['pty_echo_round_trip']:.1f}: {r['floor_us']['pty_echo_before_loop']:.1f} "
        f"before the loop, {r['floor_us']['pty_echo_after_loop']:.1f} after); "
        f"floor ratio {r['floor_ratio']:.2f}",
        "stages, each alone (us per tick):",
    ]
    for k, v in r["stages_us"].items():
        lines.append(f"  {k:<24} {v:8.1f}" if v is not None else f"  {k:<24}        -")
    return "\n".join(lines)
