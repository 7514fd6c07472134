"""The catalogue generated per joint count (firmware_link/devicecat.py): N = 2 is catalogue.dbc
byte for byte; N = 1, 3, 7 load in cantools, follow the naming of docs/protocol.md and round-trip."""

from __future__ import annotations

import random
import re

import cantools
import pytest

from firmware_link import load_catalogue
from firmware_link.can_link import check_classic_can, open_can
from firmware_link.catalogue import DBC_PATH, catalogue_for_joints
from firmware_link.devicecat import (
    JOINT_PARAMS,
    MAX_JOINTS,
    PARAM_JOINT_STRIDE,
    catalogue_dbc,
    fault_names,
    framing_payload_limit,
    message_lengths,
    param_ids,
)
from firmware_link.errors import LinkError
from firmware_link.framing import MAX_ENCODED, FrameDecoder, encode_frame

COUNTS = (1, 3, 7)


def test_two_joints_is_the_committed_catalogue_byte_for_byte() -> None:
    assert catalogue_dbc(2) == DBC_PATH.read_text()
    assert catalogue_for_joints(2) is load_catalogue()


@pytest.mark.parametrize("n", [0, -1, MAX_JOINTS + 1, 2.0, True, "3"])
def test_a_joint_count_the_catalogue_cannot_carry_is_refused_in_one_line(n: object) -> None:
    with pytest.raises(ValueError, match="n_joints") as err:
        catalogue_dbc(n)  # type: ignore[arg-type]
    assert "\n" not in str(err.value)
    if n == MAX_JOINTS + 1:
        assert f"> {MAX_JOINTS}" in str(err.value) and "COMMAND.faults" in str(err.value)


@pytest.mark.parametrize("n", COUNTS)
def test_the_generated_catalogue_loads_in_cantools_with_the_contract_names(n: int) -> None:
    db = cantools.database.load_string(catalogue_dbc(n), database_format="dbc", strict=True)
    assert isinstance(db, cantools.database.can.Database)
    sig = {m.name: [s.name for s in m.signals] for m in db.messages}
    js = range(1, n + 1)
    assert sig["SENSOR"] == ["tick", "status", *[f"adc_pot{j}" for j in js], *[f"adc_cur{j}" for j in js]]
    assert sig["COMMAND"] == ["tick_echo", "state", *[f"duty{j}" for j in js], *[f"enable{j}" for j in js],
                              "faults"]
    assert sig["WAYPOINT"] == ["index", "t", *[f"q{j}" for j in js]]
    assert sig["TELEM_REF"] == ["tick", "controller", *[f"q_d{j}" for j in js], "bad_frames"]
    assert sig["TELEM_CTRL"] == [*[f"tau{j}" for j in js], *[f"s{j}" for j in js]]
    assert sig["TELEM_GAIN"] == [*[f"k_a{j}" for j in js], *[f"k_b{j}" for j in js]]
    assert sig["TELEM_IMP"] == ["w", *[f"f_hat{j}" for j in js], "ddelta_src", "held"]
    for m in db.messages:  # the bytes its signals need, no more
        end = max(s.start + s.length for s in m.signals)
        assert m.length == (end + 7) // 8, m.name
        assert m.length == message_lengths(n)[m.name]
    sensor = db.get_message_by_name("SENSOR")
    assert all(s.length == 12 for s in sensor.signals if s.name.startswith("adc_"))
    assert sensor.get_signal_by_name("status").length >= n  # a DIAG bit per H-bridge
    faults = db.get_message_by_name("COMMAND").get_signal_by_name("faults")
    assert faults.length >= len(fault_names(n)) and faults.length <= 32


@pytest.mark.parametrize("n", COUNTS)
def test_tick_field_attributes_cover_every_joint(n: int) -> None:
    cat = catalogue_for_joints(n)
    assert cat.n_joints == n
    fields = {s.tick_field for c in cat.by_name.values() for s in c.signals if s.tick_field}
    for name in ("duty", "enable", "q_d", "tau_cmd", "s", "k_a", "k_b", "f_hat"):
        assert {f"{name}[{j}]" for j in range(n)} <= fields, name
        assert f"{name}[{n}]" not in fields
    assert {"fw_state", "fw_faults", "fw_bad_frames", "w"} <= fields
    assert cat["TELEM_IMP"].signals[0].tick_default == 1.0


@pytest.mark.parametrize("n", COUNTS)
def test_fast_codecs_round_trip_against_cantools(n: int) -> None:
    cat = catalogue_for_joints(n)
    rng = random.Random(n)
    for codec in cat.by_name.values():
        msg = cat.db.get_message_by_name(codec.name)
        for _ in range(50):
            raw = []
            for s in codec.signals:
                if s.is_float:
                    raw.append(float(rng.choice([0.0, 1.5, -2.25, 3.0e5])))
                elif s.signed:
                    raw.append(rng.randint(-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1))
                else:
                    raw.append(rng.randint(0, s.mask))
            payload = codec.encode(*raw)
            assert len(payload) == codec.length
            assert codec.decode(payload) == tuple(raw)
            ref = msg.decode(payload, scaling=False, decode_choices=False)
            assert isinstance(ref, dict)
            assert [ref[s.name] for s in codec.signals] == raw, codec.name
            again = msg.encode(dict(zip([s.name for s in codec.signals], raw, strict=True)), scaling=False,
                               strict=False)
            assert bytes(again) == payload, codec.name
        # physical round trip through cantools (the handshake path)
        values = {}
        for sg in msg.signals:
            assert sg.minimum is not None and sg.maximum is not None
            mid = (sg.minimum + sg.maximum) / 2
            values[sg.name] = mid if sg.is_float else codec.scale(sg.name, codec.raw(sg.name, mid))
        decoded = cat.decode_physical(codec.frame_id, cat.encode_physical(codec.name, values))
        assert decoded == pytest.approx(values), codec.name


def test_param_ids_keep_todays_and_never_collide() -> None:
    today = catalogue_for_joints(2).choices("PARAM", "param_id")
    for n in range(1, MAX_JOINTS + 1):
        ids = dict(param_ids(n))
        assert len(set(ids.values())) == len(ids), n  # no two names share an id
        assert all(0 <= v < 0xFFFF for v in ids.values())  # 0xFFFF: CONFIG_ACK's "none"
        # every name that exists today keeps its id; globals are in every catalogue
        assert {k: v for k, v in ids.items() if k in today} == {k: today[k] for k in ids if k in today}
        globals_ = {k for k in today if not re.search(r"[12]", k.replace("G1_", ""))}
        assert globals_ <= set(ids), n
        assert catalogue_for_joints(n).choices("PARAM", "param_id") == ids if n in (1, 2, 3, 7) else True
    ids7 = dict(param_ids(7))
    assert ids7["KP3"] == 0 + 2 * PARAM_JOINT_STRIDE and ids7["MODEL_M7"] == 100 + 6 * PARAM_JOINT_STRIDE
    assert ids7["ASMC_KTR0_3"] == 52 + 2 * PARAM_JOINT_STRIDE and ids7["POT5_ZERO_COUNTS"] == 10 + 4 * 256
    assert len(JOINT_PARAMS) == 24  # the contract's per-joint names (docs/protocol.md)
    assert set(dict(param_ids(1))) == {k for k in today if not re.search(r"(?<!G)2", k)}


def test_fault_bits_are_todays_for_two_joints() -> None:
    assert fault_names(2) == ["LINK_SILENCE", "BAD_FRAMES", "POT1", "POT2", "CUR1", "CUR2", "DIAG1", "DIAG2",
                              "WALL_GUARD", "OVERCURRENT", "JOINT_LIMIT", "INTERACTION"]
    assert fault_names(3)[2:11] == ["POT1", "POT2", "POT3", "CUR1", "CUR2", "CUR3", "DIAG1", "DIAG2", "DIAG3"]


def test_framing_takes_the_longer_messages_of_more_joints() -> None:
    assert framing_payload_limit(2) == framing_payload_limit(4) == 16
    assert framing_payload_limit(7) == 32
    assert FrameDecoder(load_catalogue().lengths).max_encoded == MAX_ENCODED == 22
    cat = catalogue_for_joints(7)
    dec = FrameDecoder(cat.lengths)
    payload = cat["TELEM_CTRL"].encode(*range(1, 15))
    assert len(payload) == 28
    assert dec.feed(encode_frame(cat["TELEM_CTRL"].frame_id, payload)) == [(0x51, payload)]
    # a 28-byte payload is an overlong run for the orthosis's decoder
    assert FrameDecoder(load_catalogue().lengths).feed(encode_frame(0x51, payload)) == [(-1, b"")]


def test_classic_can_refuses_a_message_longer_than_8_bytes_naming_it() -> None:
    check_classic_can(load_catalogue())
    check_classic_can(catalogue_for_joints(1))
    with pytest.raises(LinkError, match=r"SENSOR \(11 bytes\).*CAN FD") as err:
        check_classic_can(catalogue_for_joints(3))
    assert "\n" not in str(err.value) and "COMMAND (11 bytes)" in str(err.value)
    with pytest.raises(LinkError, match="TELEM_CTRL"):
        open_can("can://virtual/njfw-test", catalogue_for_joints(3))


def test_telem_ctrl_carries_every_joint_s_torque_range() -> None:
    """TELEM_CTRL tau{j} spans what the firmware may command on that joint: the orthosis's
    TAU_MAX, and on the exoskeleton each torque drive's peak at the joint (TQ{j}_MAX_NM), so the
    logged tau_cmd is not clipped at a pwm joint's 0.33 N.m."""
    from firmware_link.catalogue import catalogue_for
    from firmware_link.devicecat import DeviceSpec
    from virtual_device import device_spec, load_profile
    from virtual_device.torque_device import TorqueDevice

    prof = load_profile("upper_limb_exoskeleton")
    spec = DeviceSpec(*device_spec(prof))
    cal = TorqueDevice(prof, 1e-3, seed=0).firmware_calibration()
    msg = catalogue_for(spec)["TELEM_CTRL"]
    for j in range(1, spec.n_joints + 1):
        top = msg.scale(f"tau{j}", (1 << 15) - 1)
        assert top >= cal[f"TQ{j}_MAX_NM"], (j, top, cal[f"TQ{j}_MAX_NM"])
        assert msg.scale(f"tau{j}", 1) <= 0.01 * cal[f"TQ{j}_MAX_NM"]  # a bit is at most 1 % of it
    orth = catalogue_for(DeviceSpec(2))["TELEM_CTRL"]
    assert orth.scale("tau1", 1) == pytest.approx(1e-5) and orth.scale("tau1", (1 << 15) - 1) >= 0.29
