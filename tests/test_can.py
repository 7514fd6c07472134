"""The catalogue on CAN (python-can): framing, bus load, and the closed loop over SLCAN."""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware_link import BandwidthError, load_catalogue
from firmware_link.can_link import check_can_budget, frame_bits, open_can, parse_lines, slcan_line
from rig import Run, load_scenario, read_log

CAT = load_catalogue()


def test_frame_bits_with_worst_case_stuffing() -> None:
    assert frame_bits(8) == 135  # spec/device.md: a classic 8-byte frame is <= 135 bits
    assert frame_bits(0) == 47 + 8


def test_bus_load_budget() -> None:
    # SENSOR + REF + CTRL + COMMAND every ms: 4 x 135 bits = 54 % of 1 Mbit/s (spec/device.md: ~55 %)
    assert check_can_budget(1_000_000, 1000, 1, CAT)["bus_load"] == pytest.approx(0.54)
    with pytest.raises(BandwidthError, match="500000 bit/s cannot carry 1000 Hz"):
        check_can_budget(500_000, 1000, 1, CAT, telemetry_level=1)


def test_lawicel_lines_round_trip_and_corruption_is_discarded() -> None:
    payload = CAT["SENSOR"].encode(5, 0, 2048, 2047, 2050, 2040)
    line = slcan_line(0x40, payload)
    assert line == b"t0408" + payload.hex().upper().encode() + b"\r"
    assert parse_lines(line + line) == ([(0x40, payload)] * 2, 0)
    bad = bytearray(line)
    bad[3] = ord("#")
    assert parse_lines(bytes(bad) + line) == ([(0x40, payload)], 1)


def test_virtual_bus_carries_the_catalogue() -> None:
    a = open_can("can://virtual/rig-test")
    b = open_can("can://virtual/rig-test")
    payload = CAT["COMMAND"].encode(7, 1, 100, -100, 1, 1, 0)
    a.send(0x41, payload)
    assert b.recv(1.0) == [(0x41, payload)]
    assert a.stats.as_dict()["bits"] == frame_bits(8)
    a.close()
    b.close()


@pytest.mark.firmware
def test_closed_loop_over_can_matches_serial(asan_firmware: Path, tmp_path: Path) -> None:
    """Lockstep makes the transport invisible: over SLCAN the run is the serial run."""
    results = {}
    for link in ("pty", "can"):
        sc = load_scenario("lateral_bending")
        sc.duration = 2.0
        res = Run(sc, tmp_path / link, firmware=asan_firmware, link=link).execute()
        assert res.error is None, res.error
        results[link] = res
    assert results["can"].metrics["rmse_deg"] == results["pty"].metrics["rmse_deg"]
    t_can, t_ser = read_log(results["can"].log).ticks, read_log(results["pty"].log).ticks
    assert (t_can["q"] == t_ser["q"]).all() and (t_can["duty"] == t_ser["duty"]).all()
    link = results["can"].link
    # SENSOR each tick + TELEM_REF, TELEM_CTRL, COMMAND back: 4 frames of 135 bits a ms
    assert link["bus_load"] == pytest.approx(0.54, abs=0.01)
    assert results["can"].firmware_exit == 0


@pytest.mark.firmware
def test_killing_the_firmware_over_can(asan_firmware: Path, tmp_path: Path) -> None:
    sc = load_scenario("lateral_bending")
    sc.duration = 3.0
    run = Run(sc, tmp_path, firmware=asan_firmware, link="can",
              firmware_actions=[(1.0, lambda p: p.proc.kill())])
    res = run.execute()
    assert res.error is not None and "SIGKILL" in res.error
    assert read_log(res.log).complete
