"""The torque-drive hardware class, the F/T sensor and the dead-man button (docs/protocol.md
"Torque drives, the F/T sensor and the dead-man"): the catalogue of a DeviceSpec, the firmware core
built for the [FSMC-exo] exoskeleton's spec (7 torque joints, F/T, dead-man) with the host warnings
and under ASan/UBSan, and driven through ctypes: the D/A counts the PID commands, the dead-man,
SR-6 on the measured force, SR-1 on joint 7's pot; and a mixed device (a pwm and a torque joint)."""

from __future__ import annotations

import math
import re

import pytest

from firmware_link.can_link import check_classic_can
from firmware_link.catalogue import catalogue_for, catalogue_for_joints
from firmware_link.devicecat import (
    DeviceSpec,
    catalogue_dbc,
    fault_names,
    framing_payload_limit,
    message_lengths,
    param_ids,
)
from firmware_link.errors import LinkError
from firmware_link.framing import encode_frame
from tests.fwcore import FIRMWARE_DIR, DeviceCore, build_device, nj_core
from tests.protocol_doc import accepts, extra_param_table, probes

#: the exoskeleton's spec (virtual_device/profiles/upper_limb_exoskeleton.toml: shoulder and elbow
#: AC servos in torque mode, the wrist's BLDC drivers with an analog torque reference)
EXO = DeviceSpec(7, ("torque",) * 7, ft_sensor=True, deadman=True)
MIXED = DeviceSpec(2, ("pwm", "torque"))
BAD_PARAM_VALUE = 5
MID = 2048
VOLTS_PER_COUNT = 20.0 / 4096  # the PCL-726's +-10 V over 12 bits (the firmware's default)


# -- the catalogue -------------------------------------------------------------------------------

@pytest.mark.parametrize("n", range(1, 9))
def test_a_plain_spec_is_todays_catalogue_byte_for_byte(n: int) -> None:
    assert catalogue_dbc(DeviceSpec(n)) == catalogue_dbc(DeviceSpec(n, ("pwm",) * n)) == catalogue_dbc(n)
    assert catalogue_for(DeviceSpec(n)) is catalogue_for_joints(n)


def test_the_exoskeletons_messages_follow_the_contract() -> None:
    cat = catalogue_for(EXO)
    sensor = [s.name for s in cat.db.get_message_by_name("SENSOR").signals]
    assert sensor == (["tick", "status"] + [f"adc_pot{j}" for j in range(1, 8)]
                      + ["adc_fx", "adc_fy", "adc_fz", "adc_tx", "adc_ty", "adc_tz", "deadman"])
    command = cat.db.get_message_by_name("COMMAND")
    assert [s.name for s in command.signals] == (["tick_echo", "state"] + [f"dac{j}" for j in range(1, 8)]
                                                 + [f"enable{j}" for j in range(1, 8)] + ["faults"])
    dac = command.get_signal_by_name("dac3")
    assert (dac.length, dac.is_signed, dac.scale) == (12, False, 1)
    assert command.get_signal_by_name("dac3").dbc.attributes["TickField"].value == "dac[2]"
    assert fault_names(EXO)[-1] == "DEADMAN" and fault_names(EXO)[:-1] == fault_names(7)
    # SENSOR 22 bytes, COMMAND 17, TELEM_CTRL 28: the framing's 32-byte limit holds them, as it
    # does for 7 joints of the orthosis's class (nothing raised)
    lengths = message_lengths(EXO)
    assert (lengths["SENSOR"], lengths["COMMAND"], max(lengths.values())) == (22, 17, 28)
    assert framing_payload_limit(EXO) == 32
    for m in cat.db.messages:
        assert m.length == lengths[m.name], m.name
    with pytest.raises(LinkError, match=r"SENSOR \(22 bytes\)"):
        check_classic_can(cat)


def test_the_mixed_device_has_a_current_sensor_and_a_duty_only_on_its_pwm_joint() -> None:
    cat = catalogue_for(MIXED)
    assert [s.name for s in cat.db.get_message_by_name("SENSOR").signals] == [
        "tick", "status", "adc_pot1", "adc_pot2", "adc_cur1"]
    assert [s.name for s in cat.db.get_message_by_name("COMMAND").signals] == [
        "tick_echo", "state", "duty1", "dac2", "enable1", "enable2", "faults"]
    ids = dict(param_ids(MIXED))
    assert "CUR1_ZERO_COUNTS" in ids and "CUR2_ZERO_COUNTS" not in ids
    assert "TQ2_NM_PER_VOLT" in ids and "TQ1_NM_PER_VOLT" not in ids
    assert "FT_N_PER_COUNT" not in ids and "DEADMAN_MS" not in ids
    check_classic_can(cat)  # 8 bytes at most: it fits a classic CAN frame


def test_param_ids_of_the_extras_never_collide_and_keep_todays() -> None:
    ids = dict(param_ids(EXO))
    assert len(set(ids.values())) == len(ids)
    today = dict(param_ids(7))
    assert {k: v for k, v in ids.items() if k in today} == {k: today[k] for k in today if k in ids}
    assert (ids["TQ1_NM_PER_VOLT"], ids["TQ2_NM_PER_VOLT"], ids["TQ7_MAX_NM"]) == (130, 131, 132 + 6 * 256)
    assert {ids[k] for k in ("DAC_ZERO_COUNTS", "DAC_VOLTS_PER_COUNT", "FT_ZERO_COUNTS", "FT_N_PER_COUNT",
                             "FT_NM_PER_COUNT", "INTERACTION_LIMIT_N", "DEADMAN_MS")} == {
        134, 135, 140, 141, 142, 143, 144}
    assert not any(re.match(r"CUR\d", k) for k in ids)  # a torque drive has no current sensor


@pytest.mark.parametrize(("bad", "match"), [
    ({"n_joints": 2, "drives": ("pwm",)}, r"drives: 1 given for 2 joints"),
    ({"n_joints": 2, "drives": ("pwm", "servo")}, r"drives\[1\]: 'servo' \(joint 2\) is no drive class"),
    ({"n_joints": 9}, r"n_joints: 9 > 8"),
    ({"n_joints": 1, "ft_sensor": 1}, r"ft_sensor: 1 is not a bool"),
])
def test_a_spec_the_catalogue_cannot_carry_is_refused_naming_the_field(bad: dict[str, object],
                                                                     match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DeviceSpec(**bad)


def test_the_build_tag_is_the_makefiles() -> None:
    assert DeviceSpec(3).tag == "nj3" and DeviceSpec(3).make_args() == ["NJ=3"]
    assert EXO.tag == "nj7-ttttttt-ft-dm"
    assert EXO.make_args() == ["NJ=7", "DRIVES=ttttttt", "FT=1", "DEADMAN=1"]
    assert DeviceSpec.from_code(7, "ttttttt", True, True) == EXO
    assert DeviceSpec.from_code(2, "pp") == DeviceSpec(2)


# -- the firmware ----------------------------------------------------------------------------

@pytest.mark.firmware
@pytest.mark.parametrize("variant", ["host", "host-asan"])
def test_the_exoskeletons_firmware_builds_warning_free(variant: str) -> None:
    build = build_device(EXO, variant)  # the Makefile's WARN has -Werror
    assert build == FIRMWARE_DIR / "build" / f"{variant}-nj7-ttttttt-ft-dm"
    for f in ("orthosis", "echo", "libfwcore.so"):
        assert (build / f).is_file(), f
    header = (nj_core(build) / "gen" / "fw_joints.h").read_text()
    for line in ("#define FW_NJ 7\n", "#define FW_DRIVE_TORQUE_MASK 0x7fu\n", "#define FW_FT_SENSOR 1\n",
                 "#define FW_DEADMAN 1\n", f"#define FW_FAULT_DEADMAN_BIT {6 + 3 * 7}u\n",
                 "#define FRAME_MAX_PAYLOAD 32u\n"):
        assert line in header, line
    # the orthosis's core/gen has none of it: its fw_config.h defaults are the orthosis's class
    orthosis = (FIRMWARE_DIR / "core" / "gen" / "fw_joints.h").read_text()
    assert "FW_DRIVE_TORQUE_MASK" not in orthosis and "#define FW_NJ 2\n" in orthosis


class Core(DeviceCore):
    """A device's core through ctypes, fed framed messages of its catalogue."""

    def __init__(self, spec: DeviceSpec) -> None:
        super().__init__(spec)
        self.faults = fault_names(spec)

    def bit(self, name: str) -> int:
        return 1 << self.faults.index(name)

    def sensor(self, tick: int, pots: list[int], curs: list[int] | None = None, ft: list[int] | None = None,
               deadman: int = 1, status: int = 0) -> dict[str, float]:
        """One SENSOR; the COMMAND it is answered with."""
        values = [tick & 0xFFF, status, *pots, *(curs or [MID] * len(self.spec.pwm_joints))]
        if self.spec.ft_sensor:
            values += ft or [MID] * 6
        if self.spec.deadman:
            values.append(deadman)
        codec = self.cat["SENSOR"]
        self.fw.sent.clear()
        self.fw.feed(encode_frame(codec.frame_id, codec.encode(*values)))
        (cmd,) = [self.cat.decode_physical(i, p) for i, p in self.fw.sent
                  if self.cat.by_id[i].name == "COMMAND"]
        return cmd


#: the whole chain of a shoulder joint [E]: the SERVOPACK's 3 V per rated 1.27 N.m, the 40:1
#: gearhead at 0.85 and the Bowden cable at 0.73 (upper_limb_exoskeleton.toml [servo], [gearhead],
#: [bowden]): 1.27 / 3 x 40 x 0.85 x 0.73 = 10.5 N.m per volt at the joint
TQ_NM_PER_VOLT = 1.27 / 3.0 * 40 * 0.85 * 0.73
KP = 20.0  # N.m/rad
HOLD = {"TAU_MAX": 100.0, **{f"KP{j}": KP for j in range(1, 8)}, **{f"KI{j}": 0.0 for j in range(1, 8)},
        **{f"KD{j}": 0.0 for j in range(1, 8)}, **{f"TQ{j}_NM_PER_VOLT": TQ_NM_PER_VOLT for j in range(1, 8)},
        **{f"TQ{j}_MAX_NM": 50.0 for j in range(1, 8)}, "DEADMAN_MS": 20.0}
DEG_PER_COUNT = 300.0 / 4096  # POT{j}_DEG_PER_COUNT's default


def dac_expected(tau: float, tq_max: float = 50.0) -> int:
    tau = max(-tq_max, min(tq_max, tau))
    return math.floor(MID + tau / TQ_NM_PER_VOLT / VOLTS_PER_COUNT + 0.5)


@pytest.fixture(scope="module")
def exo_build() -> None:
    build_device(EXO)


@pytest.mark.firmware
def test_pid_holds_the_joints_with_d_a_counts_of_the_right_sign_and_size(exo_build: None) -> None:
    core = Core(EXO)
    ack = core.configure(HOLD)
    assert ack["result"] == 0 and ack["bad_param_id"] == 0xFFFF
    # joint 3 100 counts above its plan (7.3 deg), joint 6 60 counts below: each torque opposes
    # its own joint's error, tau = -Kp (q - q_d)
    pots = [MID, MID, MID + 100, MID, MID, MID - 60, MID]
    for tick in range(5):
        cmd = core.sensor(tick, pots)
    assert cmd["state"] == 1 and cmd["faults"] == 0
    assert [cmd[f"enable{j}"] for j in range(1, 8)] == [1] * 7  # servo-on
    tau3 = -KP * math.radians(100 * DEG_PER_COUNT)
    tau6 = -KP * math.radians(-60 * DEG_PER_COUNT)
    dacs = [cmd[f"dac{j}"] for j in range(1, 8)]
    assert dacs == [MID, MID, dac_expected(tau3), MID, MID, dac_expected(tau6), MID]
    assert dacs[2] == 1998 and dacs[5] == 2078  # -2.56 N.m -> -0.244 V; +1.53 N.m -> +0.146 V
    # the chain's limit: TQ3_MAX_NM 1 N.m clips joint 3 at -1 N.m, -0.095 V, 19.48 counts below zero
    core.configure({**HOLD, "TQ3_MAX_NM": 1.0})
    cmd = core.sensor(0, pots)
    assert cmd["dac3"] == dac_expected(tau3, 1.0) == MID - 19 and cmd["dac6"] == dac_expected(tau6)
    # a torque the card cannot put out is clamped to its full scale, not wrapped
    core.configure({**HOLD, "TQ3_NM_PER_VOLT": 0.01})
    assert core.sensor(0, pots)["dac3"] == 0
    core.configure({**HOLD, "TQ6_NM_PER_VOLT": 0.01})
    assert core.sensor(0, pots)["dac6"] == 4095


@pytest.mark.firmware
def test_releasing_the_dead_man_makes_it_safe_within_deadman_ms_and_latches(exo_build: None) -> None:
    core = Core(EXO)
    assert core.configure(HOLD)["result"] == 0
    pots = [MID + 100] * 7
    tick = 0
    for tick in range(10):
        assert core.sensor(tick, pots)["state"] == 1
    # a release shorter than the debounce (19 samples): no reaction, and pressing restarts it
    for tick in range(10, 29):
        assert core.sensor(tick, pots, deadman=0)["state"] == 1
    assert core.sensor(29, pots, deadman=1)["state"] == 1
    released = 30
    for tick in range(released, released + 19):
        cmd = core.sensor(tick, pots, deadman=0)
        assert cmd["state"] == 1, tick
        assert cmd["dac1"] < MID  # still driving
    cmd = core.sensor(released + 19, pots, deadman=0)  # the 20th released sample: DEADMAN_MS
    assert cmd["state"] == 2 and cmd["faults"] == core.bit("DEADMAN") == 1 << 27
    assert [cmd[f"dac{j}"] for j in range(1, 8)] == [MID] * 7  # every D/A at 0 V
    assert [cmd[f"enable{j}"] for j in range(1, 8)] == [0] * 7  # servo-on dropped
    # latched: pressing the button again does not re-arm (only a new CONFIG does)
    for tick in range(released + 20, released + 80):
        cmd = core.sensor(tick, pots, deadman=1)
    assert cmd["state"] == 2 and cmd["faults"] == core.bit("DEADMAN") and cmd["dac1"] == MID
    assert core.configure(HOLD)["result"] == 0
    assert core.sensor(0, pots)["state"] == 1


@pytest.mark.firmware
def test_a_dead_man_debounce_of_0_ms_reacts_on_the_first_released_sample(exo_build: None) -> None:
    core = Core(EXO)
    assert core.configure({**HOLD, "DEADMAN_MS": 0.0})["result"] == 0
    assert core.sensor(0, [MID] * 7)["state"] == 1
    assert core.sensor(1, [MID] * 7, deadman=0)["state"] == 2


def _ft(fx: float = 0.0, fy: float = 0.0, fz: float = 0.0, tx: float = 0.0) -> list[int]:
    """A/D counts of the F/T channels for forces (N) and a torque (N.m) at the defaults."""
    n_per, nm_per = 125.0 / 2048, 3.0 / 2048
    return [round(MID + f / n_per) for f in (fx, fy, fz)] + [round(MID + tx / nm_per), MID, MID]


@pytest.mark.firmware
@pytest.mark.parametrize(("ft", "trips"), [
    (_ft(fx=25.0), True),                        # 25 N against INTERACTION_LIMIT_N 20
    (_ft(fx=12.0, fy=-12.0, fz=12.0), True),     # no axis over 20 N, the norm 20.8 N is
    (_ft(fx=19.0), False),                       # just below: no reaction
    (_ft(fx=11.0, fy=11.0, fz=-11.0, tx=2.5), False),  # norm 19.05 N; the torque is no force
])
def test_sr6_trips_on_the_handles_measured_force_norm_after_interaction_ms(
        exo_build: None, ft: list[int], trips: bool) -> None:
    core = Core(EXO)
    assert core.configure({**HOLD, "INTERACTION_LIMIT_N": 20.0, "INTERACTION_MS": 20.0})["result"] == 0
    for tick in range(5):
        assert core.sensor(tick, [MID] * 7)["state"] == 1
    for tick in range(5, 24):  # 19 samples above the limit: not yet
        assert core.sensor(tick, [MID] * 7, ft=ft)["state"] == 1
    cmd = core.sensor(24, [MID] * 7, ft=ft)  # the 20th: INTERACTION_MS
    if trips:
        assert cmd["state"] == 2 and cmd["faults"] == core.bit("INTERACTION")
        assert [cmd[f"dac{j}"] for j in range(1, 8)] == [MID] * 7
    else:
        for tick in range(25, 300):
            cmd = core.sensor(tick, [MID] * 7, ft=ft)
        assert cmd["state"] == 1 and cmd["faults"] == 0


@pytest.mark.firmware
def test_sr6_restarts_its_timer_when_the_force_drops_below_the_limit(exo_build: None) -> None:
    core = Core(EXO)
    assert core.configure({**HOLD, "INTERACTION_LIMIT_N": 20.0, "INTERACTION_MS": 20.0})["result"] == 0
    tick = 0
    for _ in range(10):  # 19 ms over, 1 ms under, ten times: never 20 ms in a row
        for _ in range(19):
            assert core.sensor(tick, [MID] * 7, ft=_ft(fx=30.0))["state"] == 1
            tick += 1
        assert core.sensor(tick, [MID] * 7, ft=_ft(fx=5.0))["state"] == 1
        tick += 1


@pytest.mark.firmware
def test_joint_7s_open_pot_makes_it_safe(exo_build: None) -> None:
    core = Core(EXO)
    assert core.configure(HOLD)["result"] == 0
    for tick in range(5):
        assert core.sensor(tick, [MID] * 7)["state"] == 1
    pots = [MID] * 6 + [0]  # the wiper at the rail: FW_IMPLAUSIBLE_DEBOUNCE = 3 samples
    assert core.sensor(5, pots)["state"] == 1
    assert core.sensor(6, pots)["state"] == 1
    cmd = core.sensor(7, pots)
    assert cmd["state"] == 2 and cmd["faults"] == core.bit("POT7") == 1 << 8
    assert [cmd[f"dac{j}"] for j in range(1, 8)] == [MID] * 7
    assert [cmd[f"enable{j}"] for j in range(1, 8)] == [0] * 7


@pytest.mark.firmware
def test_the_firmware_accepts_exactly_the_documented_ranges_of_the_new_parameters(exo_build: None) -> None:
    """docs/protocol.md's table of the torque class and the extras, probed at each range's edges
    (tests/protocol_doc.py), against the exoskeleton's firmware; a refusal names the id."""
    core = Core(EXO)
    ids = core.cat.choices("PARAM", "param_id")
    config: dict[str, float] = {"controller": 0, "control_period_ticks": 1, "link_timeout_ms": 50,
                               "bad_frame_limit": 10,
              "n_waypoints": 0, "n_params": 1, "start": 0, "telemetry_level": 0}

    def configure(pid: int, value: float) -> dict[str, float]:
        core.send("HELLO", {"protocol_version": 2, "tick_rate_hz": 1000, "pacing": 0})
        codec = core.cat["PARAM"]  # raw: NaN and inf too, which cantools refuses to encode
        core.fw.feed(encode_frame(codec.frame_id, codec.encode(pid, value)))
        ((_, ack),) = core.send("CONFIG", config)
        return ack

    table = extra_param_table()
    assert len(table) == 11
    wrong = []
    for p in table.values():
        assert ids[p.name] == p.id, p.name
        for v in probes(p.range):
            ack = configure(p.id, v)
            refused = ack["result"] == BAD_PARAM_VALUE and ack["bad_param_id"] == p.id
            if refused == accepts(p.range, v) or (not refused and ack["result"] != 0):
                wrong.append(f"{p.name} = {v}: documented {p.range}, CONFIG_ACK result {ack['result']}")
    # joint j >= 3's TQ parameters are joint 1's (TQ7_MAX_NM = 132 + 6 * 256)
    for v, ok in ((1e-3, True), (0.0, False), (-1.0, False)):
        ack = configure(ids["TQ7_MAX_NM"], v)
        if (ack["result"] == 0) != ok:
            wrong.append(f"TQ7_MAX_NM = {v}: CONFIG_ACK result {ack['result']}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.firmware
def test_the_mixed_device_builds_and_drives_a_duty_and_a_torque_reference() -> None:
    core = Core(MIXED)
    assert core.configure({"KP1": 6.0, "KP2": 20.0, "KI2": 0.0, "KD2": 0.0, "TAU_MAX": 100.0,
                           "TQ2_NM_PER_VOLT": TQ_NM_PER_VOLT, "TQ2_MAX_NM": 50.0})["result"] == 0
    for tick in range(5):
        cmd = core.sensor(tick, [MID + 100, MID + 100], curs=[MID])
    assert cmd["state"] == 1 and cmd["enable1"] == 1 and cmd["enable2"] == 1
    assert cmd["duty1"] < -0.05  # the pwm joint: a duty through motor.c, as on the orthosis
    assert cmd["dac2"] == dac_expected(-20.0 * math.radians(100 * DEG_PER_COUNT)) == 1998
    # the torque joint's status bit is reserved: ignored; the pwm joint's DIAG still acts
    assert core.sensor(5, [MID, MID], curs=[MID], status=0b10)["state"] == 1
    cmd = core.sensor(6, [MID, MID], curs=[MID], status=0b01)
    assert cmd["state"] == 2 and cmd["faults"] == core.bit("DIAG1")
    assert cmd["dac2"] == MID and cmd["duty1"] == 0 and cmd["enable2"] == 0
    # SR-1 on the pwm joint's current sensor (the rail: 2048 counts from zero, > CURRENT_MAX_A)
    core.configure({})
    for tick in range(3):
        cmd = core.sensor(tick, [MID, MID], curs=[4095])
    assert cmd["state"] == 2 and cmd["faults"] == core.bit("CUR1")


def test_no_hand_written_core_file_names_a_device() -> None:
    """The drives and extras come from the generated header (FW_DRIVE_TORQUE_MASK, FW_FT_SENSOR,
    FW_DEADMAN) and the generated glue: no core file's code (its comments may) names a device or
    a signal of one."""
    hits = []
    for f in sorted((FIRMWARE_DIR / "core").glob("*.[ch]")):
        code = re.sub(r"/\*.*?\*/|//[^\n]*", lambda m: "\n" * m.group(0).count("\n"), f.read_text(),
                      flags=re.S)
        for i, line in enumerate(code.splitlines(), 1):
            if re.search(r"(?i)exo|orthosis|\b(adc_f[xyz]|adc_t[xyz]|dac[0-9]|deadman)\b", line):
                hits.append(f"{f.name}:{i}: {line.strip()}")
    assert not hits, "\n".join(hits)
