"""Real-time mode: the rig paces itself on the wall clock; lateness is bounded statistically.

These are the only tests that look at wall-clock time; the bounds are loose
enough for a loaded 2-core CI machine and tight enough to catch a pacer
that does not pace (the 5-minute figures are `rig bench`'s job).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig import Run, load_scenario, read_log
from rig.cli import main

pytestmark = [pytest.mark.realtime, pytest.mark.firmware]


def test_realtime_run_keeps_time_and_tracks(asan_firmware: Path, tmp_path: Path) -> None:
    sc = load_scenario("lateral_bending")
    sc.duration = 3.0
    run = Run(sc, tmp_path, firmware=asan_firmware, mode="realtime")
    res = run.execute()
    assert res.error is None, res.error
    rt = res.realtime
    assert rt is not None and rt["ticks"] == 3000
    # it really ran on the wall clock: 3 s of simulated time took about 3 s
    assert 2.9 < run.loop_seconds < 4.0
    assert rt["lateness_us_p50"] < 1000.0  # most ticks start within a tick of their deadline
    assert rt["miss_rate"] < 0.05  # and get their command in time (the rest are held and counted)
    assert max(res.metrics["rmse_deg"]) < 1.0  # the firmware controls unchanged in this mode
    assert rt["owed"] == 3000 - 1


def test_realtime_log_records_the_firmware_telemetry(asan_firmware: Path, tmp_path: Path) -> None:
    """The answers go through the tick path lockstep uses (rig/tickpath.py): TELEM_CTRL's torque
    command and the PID's tracking error s = q - q_d are in the log, not placeholders."""
    sc = load_scenario("lateral_bending")
    sc.duration = 1.0
    res = Run(sc, tmp_path, firmware=asan_firmware, mode="realtime").execute()
    assert res.error is None, res.error
    lg = read_log(res.log)
    applied = lg["cmd_tick"] >= 0
    assert applied.mean() > 0.9
    assert (lg["tau_cmd"][applied] != 0).mean() > 0.9
    err = np.abs(lg["s"] - (lg["q"] - lg["q_d"]))[applied]  # rad; the firmware's q is the pot's
    assert np.quantile(err, 0.95) < 0.01


def test_rig_run_realtime_json_and_histogram(asan_firmware: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", "--mode", "realtime", "--duration", "1.5", "--firmware", str(asan_firmware),
                 "--out", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["mode"] == "realtime"
    for k in ("lateness_us_p50", "lateness_us_p99", "lateness_us_p999", "lateness_us_max", "miss_rate",
              "overruns", "misses", "scheduler"):
        assert k in out["realtime"]
    assert (tmp_path / "realtime.png").is_file()


def test_attribution_counts_each_cause_of_the_overruns_and_late_ticks() -> None:
    """RealtimeStats.attribution lays the overruns and the late ticks against the marks: a tick
    counts under every cause it has, and under ``unexplained`` when it has none."""
    import array

    from rig.realtime import (
        AFTER_OVERRUN,
        WAIT_CHUNK,
        WAIT_DESCHEDULED,
        WAIT_WRITER,
        WORK_CHUNK,
        WORK_GC,
        RealtimeStats,
    )

    st = RealtimeStats()
    #            quiet  overran:chunk  late:after  overran:none  late:desched  overran:work+gc
    st.lateness_ns = array.array("q", [5_000, 10_000, 900_000, 1_000, 300_000, 2_000])
    st.work_ns = array.array("q", [80_000, 950_000, 90_000, 1_200_000, 90_000, 1_500_000])
    st.marks = array.array("H", [0, WORK_CHUNK, AFTER_OVERRUN, 0, WAIT_DESCHEDULED | WAIT_CHUNK | WAIT_WRITER,
                                 WORK_GC])
    st.overran = array.array("B", [0, 1, 0, 1, 0, 1])
    a = st.attribution()
    o, late = a["overruns"], a["late_ticks"]
    assert o["ticks"] == 3 and o["chunk_written"] == 1 and o["gc"] == 1
    assert o["own_work_over_1ms"] == 2 and o["unexplained"] == 0 and o["descheduled"] == 0
    assert late["ticks"] == 2 and late["after_overrun"] == 1
    assert late["descheduled"] == 1 and late["chunk_written"] == 1 and late["unexplained"] == 0
    assert late["writer_ran"] == 1 and o["writer_ran"] == 0
    assert a["ticks_with"] == {"chunk_written": 2, "writer_ran": 1, "descheduled": 1, "gc": 1, "woke_late": 0}
    assert a["work_us"]["max"] == 1500.0
    assert a["work_us_chunk_ticks"]["max"] == 950.0


def test_the_paced_loop_marks_a_long_tick_a_collection_and_the_chunks(asan_firmware: Path, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Per tick the loop records its own work time and marks a garbage collection and the chunks
    the log's writer thread wrote: a tick made 3 ms long overruns with its own work over 1 ms, a
    tick that collects is marked, the chunks are seen."""
    import gc
    import time

    from rig.realtime import WAIT_CHUNK, WORK_CHUNK, WORK_GC
    from rig.recorder import Recorder

    real_tick = Recorder.tick

    def tick(self: Recorder, t_ns: int, values: tuple) -> None:  # type: ignore[type-arg]
        if values[0] == 200:
            end = time.perf_counter() + 0.003
            while time.perf_counter() < end:
                pass
        elif values[0] == 300:
            gc.collect()
        real_tick(self, t_ns, values)

    monkeypatch.setattr(Recorder, "tick", tick)
    sc = load_scenario("lateral_bending")
    sc.duration = 1.0
    run = Run(sc, tmp_path, firmware=asan_firmware, mode="realtime")
    res = run.execute()
    assert res.error is None, res.error
    st = run.rt_stats
    assert st is not None and len(st.work_ns) == len(st.marks) == 1000
    assert st.overran[200] == 1 and st.work_ns[200] > 3_000_000
    assert st.marks[300] & WORK_GC
    chunks = sum(1 for m in st.marks if m & (WAIT_CHUNK | WORK_CHUNK))
    assert chunks >= 3, f"1000 ticks are about 6 chunks; {chunks} ticks saw one written"
    a = res.realtime["attribution"]  # type: ignore[index]
    assert a["overruns"]["own_work_over_1ms"] >= 1 and a["ticks_with"]["gc"] >= 1
