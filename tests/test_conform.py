"""``rig conform``: the project's firmware passes; each deliberately broken firmware fails
exactly the rows of the rule it breaks (docs/conformance.md)."""

from __future__ import annotations

import json
import stat
import sys
from pathlib import Path

import pytest

from rig.cli import main
from rig.conform import CHECKS, conform

FAKEFW = Path(__file__).with_name("fakefw.py")
ALL = [c[0] for c in CHECKS]


def fake_firmware(tmp_path: Path, *breaks: str) -> Path:
    script = tmp_path / ("fakefw-" + "-".join(breaks or ("good",)))
    flags = " ".join(f"--break {b}" for b in breaks)
    script.write_text(f'#!/bin/sh\nexec {sys.executable} {FAKEFW} "$@" {flags}\n')
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def failed(report: dict) -> set[str]:  # type: ignore[type-arg]
    return {r["id"] for r in report["requirements"] if not r["passed"]}


def test_the_project_firmware_conforms(asan_firmware: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["conform", "--firmware", str(asan_firmware), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["passed"] is True and failed(report) == set()
    assert [r["id"] for r in report["requirements"]] == ALL
    for r in report["requirements"]:
        assert set(r) >= {"id", "title", "passed", "evidence"} and r["evidence"]
    assert {r["id"] for r in report["requirements"]} >= {f"SR-{i}" for i in range(1, 8)}
    assert report["wall_seconds"] < 15.0


def test_the_firmware_written_from_the_docs_conforms(tmp_path: Path) -> None:
    report = conform(fake_firmware(tmp_path))
    assert failed(report) == set(), [r for r in report["requirements"] if not r["passed"]]


BROKEN = [
    ("period_ignored", {"tick_echo"}),
    ("echo_minus_1", {"tick_echo"}),
    ("answer_duplicate", {"duplicates"}),
    ("no_resync", {"bad_frames"}),
    ("unknown_id_ignored", {"unknown_id"}),
    ("accept_unknown_param", {"param_unknown"}),
    ("no_range_check", {"param_range"}),
    ("hello_keeps_params", {"hello_reset"}),
    ("idle_answers", {"idle"}),
    ("watchdog_at_config", {"watchdog_realtime"}),
    ("limit_on_rail", {"precedence"}),
    ("first_fault_only", {"precedence"}),
    ("debounce_4", {"SR-1"}),
    ("overcurrent_300ms", {"SR-2"}),
    ("diag_self_clears", {"SR-3"}),
    ("silence_late", {"SR-4"}),
    ("limit_ignored", {"SR-5"}),
    ("no_interaction", {"SR-6"}),
    ("bad_frames_11", {"SR-7"}),
    ("recover_21", {"recovery"}),
    ("duty_sign", {"scaling"}),
    ("cosine_as_sigmoid", {"trajectory"}),
]


@pytest.mark.parametrize(("brk", "rows"), BROKEN, ids=[b for b, _ in BROKEN])
def test_a_broken_rule_fails_exactly_its_rows(tmp_path: Path, brk: str, rows: set[str]) -> None:
    report = conform(fake_firmware(tmp_path, brk))
    assert failed(report) == rows
    assert report["passed"] is False
    for r in report["requirements"]:
        if not r["passed"]:
            assert r["evidence"] and r["sent"], r


def test_a_crc_in_the_wrong_byte_order_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["conform", "--firmware", str(fake_firmware(tmp_path, "crc_order"))]) == 1
    out = capsys.readouterr().out
    assert "with a bad CRC arrived: check the CRC's byte order" in out
    assert "not checked: the handshake failed" in out
    assert "0 of 23 requirements met" in out


def test_only_and_unknown_ids(asan_firmware: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["conform", "--firmware", str(asan_firmware), "--only", "SR-4", "--json"]) == 0
    assert [r["id"] for r in json.loads(capsys.readouterr().out)["requirements"]] == ["SR-4"]
    assert main(["conform", "--firmware", str(asan_firmware), "--only", "SR-9"]) == 2
    assert "--only SR-9: no such requirement" in capsys.readouterr().err
    assert main(["conform", "--link", "can"]) == 2
    assert "rig conform checks the serial framing" in capsys.readouterr().err


def test_closed_loop_rows_come_from_verify_safety(asan_firmware: Path, tmp_path: Path) -> None:
    report = conform(asan_firmware, only=["SR-3"], closed_loop=tmp_path)
    rows = {r["id"]: r for r in report["requirements"]}
    assert set(rows) == {"SR-3", "SR-3 closed loop"} and report["passed"]
    assert "rig verify-safety" in rows["SR-3 closed loop"]["evidence"]
    # verify-safety brackets the rule: a run below the threshold and one at it
    assert (tmp_path / "SR-3" / "below" / "run.mcap").is_file()
    assert (tmp_path / "SR-3" / "at" / "run.mcap").is_file()


@pytest.mark.parametrize("joints", [1, 3])
def test_a_device_of_another_joint_count_conforms(tmp_path: Path, joints: int,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """`rig conform --profile`: the device's catalogue (its N pots, currents, duties and fault
    layout) and its own firmware build (NJ=N); every requirement checked on it."""
    if joints == 1:
        profile = "one_joint_example"
    else:
        from tests.test_njoint_device import chain_urdf, three_joint_text

        (tmp_path / "chain.urdf").write_text(chain_urdf())
        (tmp_path / "chain.toml").write_text(three_joint_text())
        profile = str(tmp_path / "chain.toml")
    assert main(["conform", "--profile", profile, "--json"]) == 0, capsys.readouterr().out[-3000:]
    report = json.loads(capsys.readouterr().out)
    assert report["passed"] is True and failed(report) == set()
    assert [r["id"] for r in report["requirements"]] == ALL
    assert report["joints"] == joints


def test_conform_refuses_a_torque_class_device(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The exoskeleton's drives take D/A torque references and it has no current sensor or
    H-bridge: the suite's duty, current and DIAG rows do not apply; one line says so and where its
    safety requirements are checked."""
    assert main(["conform", "--profile", "upper_limb_exoskeleton"]) == 2
    err = capsys.readouterr().err
    assert "torque" in err and "rig verify-safety --device upper_limb_exoskeleton" in err
    assert len(err.strip().splitlines()) == 1
    # and --closed-loop runs verify-safety's orthosis scenarios: not for another device
    assert main(["conform", "--profile", "one_joint_example", "--closed-loop", str(tmp_path)]) == 2
    assert "--closed-loop" in capsys.readouterr().err
