"""rig bench's generated text: the real-time runs (without and with SCHED_FIFO) carry their
attribution table and the machine's pacer floor (rig/bench.py)."""

from __future__ import annotations

import array
from pathlib import Path
from typing import Any

from rig.bench import format_bench, pacer_floor, write_performance_doc
from rig.realtime import AFTER_OVERRUN, WAIT_DESCHEDULED, WORK_CHUNK, RealtimeStats


def _rt(scheduler: str) -> dict[str, Any]:
    st = RealtimeStats(scheduler=scheduler)
    st.lateness_ns = array.array("q", [1_000, 2_000, 700_000, 3_000])
    st.work_ns = array.array("q", [100_000, 1_300_000, 100_000, 120_000])
    st.marks = array.array("H", [0, WORK_CHUNK, AFTER_OVERRUN | WAIT_DESCHEDULED, 0])
    st.overran = array.array("B", [0, 1, 0, 0])
    st.owed, st.misses, st.overruns = 3, 0, 1
    s = st.summary()
    s["pacer_floor"] = {"seconds": 4.0, "lateness_us_p99": 3.0, "lateness_us_p999": 450.0,
                        "lateness_us_max": 3400.0, "late_ticks": 7, "steal_ms": 40.0}
    return s


def _result() -> dict[str, Any]:
    return {
        "machine": {"cpus": 2, "processor": "x86_64", "python": "3.11"},
        "sim_seconds": 10.0, "loop_us_per_tick": 100.0, "real_time_factor": 10.0,
        "floor_us_per_tick": 40.0, "floor_ratio": 2.5,
        "stages_us": {"recorder": 1.5},
        "floor_us": {"pybullet_step": 8.0, "pty_echo_round_trip": 32.0, "pty_echo_before_loop": 31.0,
                     "pty_echo_after_loop": 33.0},
        "realtime_detail": _rt("default"),
        "realtime_fifo_detail": _rt("SCHED_FIFO 50, CPU 1"),
    }


def test_the_doc_shows_both_runs_with_their_attribution_and_floor(tmp_path: Path) -> None:
    doc = tmp_path / "performance.md"
    write_performance_doc(_result(), doc)
    text = doc.read_text()
    assert "Over 4 ticks (0 s), default" in text and "Over 4 ticks (0 s), SCHED_FIFO 50, CPU 1" in text
    assert text.count("| cause | overruns (1) | ticks later than 200 µs (1) |") == 2
    assert text.count("| a chunk written by the log's writer thread | 1 | 0 |") == 2
    assert text.count("| descheduled (involuntary context switch) | 0 | 1 |") == 2
    assert text.count("| own work over 1 ms | 1 | – |") == 2
    assert text.count("p99.9 450, max 3400, 7 ticks later than 200 µs") == 2
    out = format_bench(_result())
    assert "real time (realtime_fifo):" in out and "| the tick before overran | 0 | 1 |" in out


def test_the_pacer_floor_measures_the_deadlines_it_is_given() -> None:
    fl = pacer_floor(0.2, fifo=False)
    assert fl["scheduler"] == "default" and fl["spin_us"] == 300.0
    assert fl["lateness_us_p50"] is not None and 0 <= fl["lateness_us_p50"] < 1000


def test_the_doc_gives_the_exoskeletons_speed(tmp_path: Path) -> None:
    doc = tmp_path / "performance.md"
    r = _result()
    write_performance_doc(r, doc)
    assert "exoskeleton" not in doc.read_text()  # no run, no line
    r.update(exo_real_time_factor=5.25, exo_inproc_real_time_factor=7.75)
    write_performance_doc(r, doc)
    assert ("The 7-joint exoskeleton (`exo_shoulder_rotation`, docs/exoskeleton.md): 5.2× real time "
            "over the pty, 7.8× in process") in doc.read_text()
