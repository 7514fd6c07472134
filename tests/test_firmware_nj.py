"""The firmware core for N joints (FW_NJ from core/gen/fw_joints.h): the builds of 1 and 3 joints
(``make -C firmware NJ=n``) with the host warnings and under ASan/UBSan, the 3-joint core driven
through ctypes, and no hand-written core file that names a joint count."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from firmware_link.catalogue import catalogue_for_joints
from firmware_link.codegen import make_tree
from firmware_link.devicecat import JOINT_PARAMS, DeviceSpec, fault_names
from firmware_link.framing import encode_frame
from tests.fwcore import CORE_DIR, DeviceCore, build_nj, nj_core

pytestmark = pytest.mark.firmware


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("variant", ["host", "host-asan"])
def test_the_n_joint_firmware_builds_warning_free(n: int, variant: str) -> None:
    build = build_nj(n, variant)  # the Makefile's WARN has -Werror
    for f in ("orthosis", "echo", "libfwcore.so"):
        assert (build / f).is_file(), f
    header = (nj_core(build) / "gen" / "fw_joints.h").read_text()
    assert f"#define FW_NJ {n}\n" in header
    # the generated sources are out of the repository's tree: core/gen stays the orthosis's
    assert "#define FW_NJ 2\n" in (CORE_DIR / "gen" / "fw_joints.h").read_text()


#: what would name the orthosis's two joints in a hand-written core file: a per-joint array of 2
#: declared, a loop to 2, a per-joint signal or parameter of joint 1 or 2, a per-joint fault bit
_JOINT_COUNT = re.compile(
    r"\b\w+\s+\*?\w+\[2\]|\bj [<>]=? ?2\b|\b(adc_pot|adc_cur|duty|enable|q_d|tau|k_a|k_b|f_hat|q)[12]\b"
    r"|PARAM_ID_(" + "|".join(p.pattern.format(j="[12]") for p in JOINT_PARAMS) + r")_CHOICE"
    r"|FW_FAULT_(POT|CUR|DIAG)[12]\b")


def test_no_hand_written_core_file_names_a_joint_count() -> None:
    hits = []
    for f in sorted(CORE_DIR.glob("*.[ch]")):
        for i, line in enumerate(f.read_text().splitlines(), 1):
            code = re.sub(r"/\*.*?\*/|//.*|^\s*\*.*", "", line)  # comments may name the orthosis
            if _JOINT_COUNT.search(code):
                hits.append(f"{f.name}:{i}: {line.strip()}")
    assert not hits, "\n".join(hits)


class Core3(DeviceCore):
    """The 3-joint core through ctypes, fed framed messages of the 3-joint catalogue."""

    def __init__(self) -> None:
        super().__init__(DeviceSpec(3), telemetry_level=1)

    def sensor(self, tick: int, pots: list[int], curs: list[int]) -> list[tuple[str, dict[str, float]]]:
        self.fw.sent.clear()
        codec = self.cat["SENSOR"]
        self.fw.feed(encode_frame(codec.frame_id, codec.encode(tick & 0xFFF, 0, *pots, *curs)))
        return [(self.cat.by_id[i].name, self.cat.decode_physical(i, p)) for i, p in self.fw.sent]


def test_the_3_joint_core_takes_joint_3s_parameters_and_refuses_a_4th_joints() -> None:
    core = Core3()
    ack = core.configure({"KP3": 6.0, "POT3_ZERO_COUNTS": 2048.0, "Q3_MAX_DEG": 40.0})
    assert ack["result"] == 0 and ack["params_received"] == 3 and ack["bad_param_id"] == 0xFFFF
    # a zero gain of the pot of joint 3 is refused and named (POT3_DEG_PER_COUNT = 11 + 2 * 256)
    ack = core.configure({"KP3": 6.0, "POT3_DEG_PER_COUNT": 0.0})
    assert ack["result"] == 5 and ack["bad_param_id"] == 11 + 512
    # joint 4 does not exist on this device: KP4's id (0 + 3 * 256) is no parameter of it
    assert "KP4" not in core.cat.choices("PARAM", "param_id")
    core.send("HELLO", {"protocol_version": 2, "tick_rate_hz": 1000, "pacing": 0})
    core.fw.feed(encode_frame(core.cat["PARAM"].frame_id, core.cat["PARAM"].encode(3 * 256, 1.0)))
    config: dict[str, float] = {"controller": 0, "control_period_ticks": 1, "link_timeout_ms": 50,
                                "bad_frame_limit": 10, "n_waypoints": 0, "n_params": 1, "start": 1,
                                "telemetry_level": 0}
    ((name, refused),) = core.send("CONFIG", config)
    assert name == "CONFIG_ACK" and refused["result"] == 5 and refused["bad_param_id"] == 768


def test_the_3_joint_core_commands_3_duties_and_makes_joint_3s_open_pot_safe() -> None:
    core = Core3()
    assert core.configure({"KP3": 6.0})["result"] == 0
    mid = [2048, 2048, 2048]
    # joint 3 about 7.3 deg off its plan (100 counts of 300/4096 deg): PID pushes it back
    out = []
    for tick in range(10):
        out = core.sensor(tick, [2048, 2048, 2148], mid)
        assert [name for name, _ in out] == ["TELEM_REF", "TELEM_CTRL", "TELEM_GAIN", "TELEM_IMP", "COMMAND"]
    cmd = out[-1][1]
    assert cmd["state"] == 1 and cmd["faults"] == 0
    assert [cmd[f"enable{j}"] for j in (1, 2, 3)] == [1, 1, 1]
    assert cmd["duty1"] == 0 and cmd["duty2"] == 0 and cmd["duty3"] < -0.05
    ctrl = out[1][1]
    assert ctrl["s3"] == pytest.approx(100 * 300 / 4096 * 3.14159265 / 180, abs=2e-4)  # PID: q3 - q_d3
    assert ctrl["tau3"] < 0 and ctrl["tau1"] == 0
    # SR-1: joint 3's potentiometer open (the wiper at the rail), FW_IMPLAUSIBLE_DEBOUNCE = 3 samples
    for k in range(3):
        cmd = core.sensor(10 + k, [2048, 2048, 0], mid)[-1][1]
    pot3 = 1 << fault_names(3).index("POT3")
    assert pot3 == 1 << 4
    assert cmd["state"] == 2 and cmd["faults"] == pot3
    assert [cmd[f"enable{j}"] for j in (1, 2, 3)] == [0, 0, 0]
    assert [cmd[f"duty{j}"] for j in (1, 2, 3)] == [0, 0, 0]


def test_the_3_joint_core_reports_each_joints_diag_pin() -> None:
    core = Core3()
    assert core.configure({})["result"] == 0
    codec = core.cat["SENSOR"]
    core.fw.sent.clear()
    core.fw.feed(encode_frame(codec.frame_id, codec.encode(0, 0b100, 2048, 2048, 2048, 2048, 2048, 2048)))
    cmd = core.cat.decode_physical(core.fw.sent[-1][0], core.fw.sent[-1][1])
    assert cmd["state"] == 2 and cmd["faults"] == 1 << fault_names(3).index("DIAG3")


def test_the_generated_tree_is_rewritten_only_where_it_changed(tmp_path: Path) -> None:
    tree = tmp_path / "nj1"
    first = make_tree(1, tree)
    assert (tree / "core" / "fw.c").is_file()
    assert "#define FW_NJ 1\n" in (tree / "core/gen/fw_joints.h").read_text()
    assert len(first) > 40
    stale = tree / "core" / "old.c"
    stale.write_text("/* deleted from the repository */\n")
    assert make_tree(1, tree) == []  # nothing changed: nothing written, the build stays incremental
    assert not stale.exists()  # a file the repository no longer has is pruned
    changed = {p.relative_to(tree).as_posix() for p in make_tree(4, tree)}
    assert changed == {f"core/gen/{f}" for f in ("proto_msgs.h", "proto_msgs.c", "fw_joints.h", "fw_glue.h",
                                                 "fw_glue.c", "fw_fuzz.h")}


def test_the_tree_refuses_a_folder_it_did_not_make(tmp_path: Path) -> None:
    (tmp_path / "mine.txt").write_text("keep me\n")
    with pytest.raises(ValueError, match="not made by --tree"):
        make_tree(3, tmp_path)
    assert (tmp_path / "mine.txt").read_text() == "keep me\n"


def test_the_3_joint_asan_binary_runs_the_handshake_and_sr1_on_joint_3() -> None:
    """The native host binary of 3 joints, under ASan/UBSan (any report aborts it), over a pty."""
    from firmware_link.links import PtyLink
    from rig.conform.session import Session
    from rig.processes import FirmwareProcess

    binary = build_nj(3, "host-asan") / "orthosis"
    cat = catalogue_for_joints(3)
    link = PtyLink(cat)
    proc = FirmwareProcess([str(binary), "--device", link.slave_path])
    try:
        s = Session(link, cat, alive=proc.alive)
        ack = s.configure({"KP3": 6.0}, waypoints=(), base=False)
        assert ack is not None and ack["result"] == 0
        mid = (2048, 2048, 2048)
        for k in range(5):
            cmd = s.exchange(s.frame("SENSOR", k, 0, 2048, 2048, 2148, *mid)).command
            assert cmd is not None and cmd["state"] == 1
        assert cmd["duty3"] < -0.05 and cmd["duty1"] == 0 and cmd["enable3"] == 1
        for k in range(5, 8):
            cmd = s.exchange(s.frame("SENSOR", k, 0, 2048, 2048, 0, *mid)).command
        assert cmd is not None and cmd["state"] == 2 and cmd["faults"] == 1 << fault_names(3).index("POT3")
        assert proc.alive()
    finally:
        proc.stop()
        link.close()
