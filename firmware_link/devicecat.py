"""The message catalogue generated for a device: N joints of the orthosis's hardware class, or a
:class:`DeviceSpec` with torque drives, an F/T sensor and a dead-man button.

    catalogue_dbc(n_joints | DeviceSpec) -> str

A DeviceSpec's torque joints, F/T sensor and dead-man change SENSOR, COMMAND, the fault bits and
the PARAM table as docs/protocol.md "Torque drives, the F/T sensor and the dead-man" says; a
plain spec (all "pwm", no extras) is the int's catalogue byte for byte. For an int:

Each joint has a potentiometer, a current sensor and a PWM H-bridge with a DC gearmotor
(docs/protocol.md, "Joint count"). ``catalogue_dbc(2)`` is firmware_link/catalogue.dbc byte
for byte (tests/test_catalogue.py and ``python -m firmware_link.codegen --check`` hold it so);
any other N follows the same patterns:

- per-joint signals are numbered 1..N (``adc_pot1..adc_potN``, ``duty1..dutyN``, ``q_d1``, ...),
  each message's length is the bytes its signals need;
- SENSOR.status has one H-bridge DIAG bit per joint (at least 4 bits, as today);
- COMMAND.faults holds the fault bits of :func:`fault_names` (6 + 3 N, at least 14 bits);
- a per-joint parameter of joint j >= 3 has the id of its joint-1 parameter plus
  ``PARAM_JOINT_STRIDE * (j - 1)`` (KP3 = 0 + 512, MODEL_M3 = 100 + 512); joints 1 and 2 keep
  today's ids and every joint-1 and global id is below the stride, so no two ids collide.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

from firmware_link.framing import PAYLOAD_LIMITS as FRAMING_PAYLOAD_LIMITS
from firmware_link.framing import payload_limit

#: a joint-j (j >= 3) parameter's id is its joint-1 id + PARAM_JOINT_STRIDE * (j - 1)
PARAM_JOINT_STRIDE = 256
#: the most joints: COMMAND.faults (6 + 3 N bits) must fit 32 bits (the firmware's fault word),
#: and TELEM_CTRL / TELEM_GAIN (4 N bytes) the serial framing's 32-byte payload limit
MAX_JOINTS = 8
# the serial framing's payload limits (firmware_link/framing.py, firmware/core/frame.h): 16 bytes
# hold every message up to 4 joints; 5..MAX_JOINTS joints need 32 (TELEM_CTRL is 4 N bytes)
#: classic CAN's payload (firmware_link/can_link.py)
CAN_CLASSIC_MAX = 8


#: the hardware classes of a joint's drive (docs/protocol.md, "Torque drives")
DRIVES = ("pwm", "torque")


@dataclass(frozen=True)
class DeviceSpec:
    """What the catalogue and the firmware need to know of a device.

    ``drives[j]``: joint j + 1's hardware class: ``"pwm"`` (a pot and a current sensor on the
    ADC, a PWM H-bridge and a DC gearmotor: the orthosis's) or ``"torque"`` (a pot on a bipolar
    A/D, a D/A torque reference to a drive in torque mode with a servo-on line, no current
    sensor). ``ft_sensor``: a 6-axis force/torque sensor at the handle through the A/D;
    ``deadman``: a dead-man button (a digital input, 1 = pressed). ``drives`` defaults to all
    ``"pwm"``; ``DeviceSpec(n)`` is the device ``catalogue_dbc(n)`` has always described.
    """

    n_joints: int
    drives: tuple[str, ...] | None = None
    ft_sensor: bool = False
    deadman: bool = False

    def __post_init__(self) -> None:
        n = check_joints(self.n_joints)
        drives = ("pwm",) * n if self.drives is None else tuple(self.drives)
        if len(drives) != n:
            raise ValueError(f"drives: {len(drives)} given for {n} joints; give one drive per joint "
                             f"({' or '.join(map(repr, DRIVES))})")
        for j, d in enumerate(drives, 1):
            if d not in DRIVES:
                raise ValueError(f"drives[{j - 1}]: {d!r} (joint {j}) is no drive class; use "
                                 f"{' or '.join(map(repr, DRIVES))}")
        for name in ("ft_sensor", "deadman"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: {getattr(self, name)!r} is not a bool")
        object.__setattr__(self, "drives", drives)

    @property
    def joint_drives(self) -> tuple[str, ...]:
        assert self.drives is not None
        return self.drives

    def is_torque(self, j: int) -> bool:
        """Joint ``j`` (1-based) has a torque drive."""
        return self.joint_drives[j - 1] == "torque"

    @property
    def pwm_joints(self) -> list[int]:
        return [j for j in range(1, self.n_joints + 1) if not self.is_torque(j)]

    @property
    def torque_joints(self) -> list[int]:
        return [j for j in range(1, self.n_joints + 1) if self.is_torque(j)]

    @property
    def plain(self) -> bool:
        """All "pwm" without extras: today's catalogue of ``n_joints`` joints."""
        return not self.torque_joints and not self.ft_sensor and not self.deadman

    @property
    def drives_code(self) -> str:
        """One letter per joint, ``p`` (pwm) or ``t`` (torque): make's DRIVES=."""
        return "".join("t" if d == "torque" else "p" for d in self.joint_drives)

    @property
    def tag(self) -> str:
        """The build's name: ``nj<n>`` for a plain device, else ``nj<n>-<drives>[-ft][-dm]``
        (make -C firmware computes the same: build/<variant>-<tag>)."""
        tag = f"nj{self.n_joints}"
        if self.torque_joints:
            tag += f"-{self.drives_code}"
        return tag + ("-ft" if self.ft_sensor else "") + ("-dm" if self.deadman else "")

    def make_args(self) -> list[str]:
        """The arguments of ``make -C firmware`` that build this device's firmware."""
        args = [f"NJ={self.n_joints}"]
        if self.torque_joints:
            args.append(f"DRIVES={self.drives_code}")
        if self.ft_sensor:
            args.append("FT=1")
        if self.deadman:
            args.append("DEADMAN=1")
        return args

    @classmethod
    def from_code(cls, n_joints: int, drives: str = "", ft_sensor: bool = False,
                  deadman: bool = False) -> DeviceSpec:
        """From make's arguments: ``drives`` one letter per joint (``p``/``t``; empty: all pwm)."""
        if drives and set(drives) - {"p", "t"}:
            raise ValueError(f"DRIVES={drives}: one letter per joint, p (pwm) or t (torque)")
        d = tuple("torque" if c == "t" else "pwm" for c in drives) if drives else None
        return cls(n_joints, d, ft_sensor, deadman)


SpecLike = Union[int, DeviceSpec]  # noqa: UP007 (a runtime alias: Python 3.9's typing)


def as_spec(spec_or_n: object) -> DeviceSpec:
    """A DeviceSpec, or the plain one of an int joint count."""
    if isinstance(spec_or_n, DeviceSpec):
        return spec_or_n
    return DeviceSpec(check_joints(spec_or_n))


@dataclass(frozen=True)
class JointParam:
    """A parameter with one value per joint: ``pattern`` with ``{j}`` the joint number, and the
    ids of joints 1 and 2 (today's catalogue)."""

    pattern: str
    id1: int
    id2: int
    #: the firmware's name of the field (firmware/core/gen/fw_joints.h FW_JP_<kind>)
    kind: str
    #: the drive classes whose joints have it (None: every joint)
    drives: tuple[str, ...] | None = None

    def applies(self, spec: DeviceSpec, j: int) -> bool:
        return self.drives is None or spec.joint_drives[j - 1] in self.drives

    def name(self, j: int) -> str:
        return self.pattern.format(j=j)

    def id(self, j: int) -> int:
        if j == 1:
            return self.id1
        if j == 2:
            return self.id2
        return self.id1 + PARAM_JOINT_STRIDE * (j - 1)


def _jp(pattern: str, id1: int, id2: int, drives: tuple[str, ...] | None = None) -> JointParam:
    kind = pattern.replace("{j}", "").replace("__", "_").rstrip("_")
    return JointParam(pattern, id1, id2, kind, drives)


def _g(name: str, pid: int) -> tuple[str, int]:
    return (name, pid)


#: the PARAM value table in catalogue order: a global (name, id), or a block of per-joint
#: parameters emitted joint by joint (KP1 KP2 .. KPN; POT1_ZERO POT1_DEG POT2_ZERO ...)
PARAM_TABLE: tuple[tuple[str, int] | tuple[JointParam, ...], ...] = (
    (_jp("KP{j}", 0, 1),), (_jp("KI{j}", 2, 3),), (_jp("KD{j}", 4, 5),),
    (_jp("POT{j}_ZERO_COUNTS", 10, 12), _jp("POT{j}_DEG_PER_COUNT", 11, 13)),
    (_jp("CUR{j}_ZERO_COUNTS", 14, 16, ("pwm",)), _jp("CUR{j}_AMPS_PER_COUNT", 15, 17, ("pwm",))),
    _g("MOTOR_R_OHM", 20), _g("MOTOR_KT_OUT", 21), _g("MOTOR_KE_OUT", 22), _g("SUPPLY_V", 23),
    _g("TAU_MAX", 24), _g("DUTY_MAX", 25), _g("BACKEMF_COMP", 26), _g("SPEED_FILTER_HZ", 27),
    _g("TRAJ_STEEPNESS", 30), _g("TRAJ_SHAPE", 31),
    (_jp("Q{j}_MIN_DEG", 40, 42), _jp("Q{j}_MAX_DEG", 41, 43)),
    _g("POT_RAIL_MARGIN", 44), _g("CURRENT_MAX_A", 45), _g("OVERCURRENT_A", 46), _g("OVERCURRENT_MS", 47),
    _g("INTERACTION_LIMIT_NM", 48), _g("INTERACTION_MS", 49),
    (_jp("SMC_K{j}", 6, 7),), (_jp("SMC_H{j}", 8, 9),),
    (_jp("ASMC_H{j}", 50, 51),), (_jp("ASMC_KTR0_{j}", 52, 53),), (_jp("ASMC_KC0_{j}", 54, 55),),
    _g("ASMC_KPLUS", 56), _g("ASMC_MU", 57),
    (_jp("ASMC_ADAPT_M{j}", 58, 59),),
    _g("ASMC_GAMMA0", 60), _g("ASMC_GAMMA1", 61), _g("ASMC_ALPHA", 62), _g("ASMC_LAMBDA", 63),
    _g("ASMC_EPS", 64), _g("ASMC_EPS_S", 65), _g("ASMC_RATIO_TAU", 66), _g("ASMC_YIELD", 67),
    _g("IMP_R", 68), _g("IMP_B", 69), _g("IMP_C", 70), _g("IMP_KR", 71), _g("IMP_KY", 72),
    _g("IMP_ENABLE", 73),
    (_jp("FSMC_KP{j}", 80, 81),), (_jp("FSMC_KI{j}", 82, 83),), (_jp("FSMC_KD{j}", 84, 85),),
    (_jp("FSMC_EPS_HAT{j}", 86, 87),), (_jp("FSMC_DEPS_MAX{j}", 88, 89),),
    (_jp("FSMC_DELTA{j}", 90, 91),), (_jp("FSMC_S_SCALE{j}", 92, 93),),
    (_jp("FSMC_DS_SCALE{j}", 94, 95),),
    (_jp("MODEL_M{j}", 100, 101),),
    _g("MODEL_G1_A", 102), _g("MODEL_G1_B", 103), _g("MODEL_FRIC_B", 104), _g("MODEL_FRIC_C", 105),
    _g("DIFF_MODE", 110), _g("STA_L", 111),
    _g("EST_KO", 120), _g("EST_SOURCE", 121), _g("EST_KIND", 122), _g("EST_Q_TAU", 123),
    _g("EST_Q_ACC", 124), _g("EST_R", 125),
    # the joints under test (bit j - 1: joint j runs CONFIG.controller; the others hold their
    # reference with the PID, KPj/KIj/KDj): docs/protocol.md "Joints under test". The rig sends
    # it only when some joint is held, so a run of every joint is today's on the wire
    _g("CONTROLLER_JOINTS", 150),
)

#: the parameters of the torque class and the device extras (docs/protocol.md "Torque drives"),
#: after PARAM_TABLE and only on a device that has them: (what the device needs, the items)
#: "torque": a torque joint; "ft": the F/T sensor; "deadman": the dead-man button
EXTRA_PARAM_TABLE: tuple[tuple[str, tuple[tuple[str, int] | tuple[JointParam, ...], ...]], ...] = (
    ("torque", ((_jp("TQ{j}_NM_PER_VOLT", 130, 131, ("torque",)), _jp("TQ{j}_MAX_NM", 132, 133, ("torque",))),
                _g("DAC_ZERO_COUNTS", 134), _g("DAC_VOLTS_PER_COUNT", 135))),
    ("ft", (_g("FT_ZERO_COUNTS", 140), _g("FT_N_PER_COUNT", 141), _g("FT_NM_PER_COUNT", 142),
            _g("INTERACTION_LIMIT_N", 143))),
    ("deadman", (_g("DEADMAN_MS", 144),)),
)


def _has(spec: DeviceSpec, need: str) -> bool:
    return {"torque": bool(spec.torque_joints), "ft": spec.ft_sensor, "deadman": spec.deadman}[need]

#: every per-joint parameter of the orthosis's class, in table order
JOINT_PARAMS: tuple[JointParam, ...] = tuple(
    p for item in PARAM_TABLE if isinstance(item[0], JointParam) for p in item
)
#: the per-joint parameters of the extras (the torque class's TQ{j}_NM_PER_VOLT, TQ{j}_MAX_NM)
EXTRA_JOINT_PARAMS: tuple[JointParam, ...] = tuple(
    p for _, items in EXTRA_PARAM_TABLE for item in items if isinstance(item[0], JointParam)
    for p in item
)


def check_joints(n_joints: object) -> int:
    """``n_joints`` as an int in 1..MAX_JOINTS, or a one-line ValueError naming the limit."""
    if isinstance(n_joints, bool) or not isinstance(n_joints, int):
        raise ValueError(f"n_joints: {n_joints!r} is not an integer joint count (1..{MAX_JOINTS})")
    if n_joints < 1:
        raise ValueError(f"n_joints: {n_joints} < 1; a device has at least one joint")
    if n_joints > MAX_JOINTS:
        raise ValueError(
            f"n_joints: {n_joints} > {MAX_JOINTS}, the most that COMMAND.faults (6 + 3 N bits, at most 32) "
            f"and TELEM_CTRL (4 N bytes, at most the framing's {FRAMING_PAYLOAD_LIMITS[-1]}) hold")
    return n_joints


def param_items(spec_or_n: SpecLike) -> list[tuple[str, int] | tuple[JointParam, ...]]:
    """The PARAM table's items a device has: PARAM_TABLE, then the extras it needs."""
    spec = as_spec(spec_or_n)
    items = list(PARAM_TABLE)
    for need, extra in EXTRA_PARAM_TABLE:
        if _has(spec, need):
            items.extend(extra)
    return items


def joint_param_entries(spec_or_n: SpecLike) -> list[tuple[JointParam, int]]:
    """Every (per-joint parameter, joint) the device has, in catalogue order."""
    spec = as_spec(spec_or_n)
    out: list[tuple[JointParam, int]] = []
    for item in param_items(spec):
        if isinstance(item[0], JointParam):
            for p in item:
                assert isinstance(p, JointParam)
                out.extend((p, j) for j in range(1, spec.n_joints + 1) if p.applies(spec, j))
    return out


def param_ids(spec_or_n: SpecLike) -> list[tuple[str, int]]:
    """The PARAM value table of a device (an int: ``n`` joints of the orthosis's class), (name, id)
    in catalogue order."""
    spec = as_spec(spec_or_n)
    out: list[tuple[str, int]] = []
    for item in param_items(spec):
        if isinstance(item[0], JointParam):
            for j in range(1, spec.n_joints + 1):
                out.extend((p.name(j), p.id(j)) for p in item
                           if isinstance(p, JointParam) and p.applies(spec, j))
        else:
            out.append(item)
    return out


def status_bits(spec_or_n: SpecLike) -> int:
    """Width of SENSOR.status: one bit per joint (an H-bridge's DIAG; a torque joint's bit is
    reserved, 0), at least today's 4."""
    return max(4, as_spec(spec_or_n).n_joints)


def fault_names(spec_or_n: SpecLike) -> list[str]:
    """COMMAND.faults bit by bit (bit i = element i): the orthosis's layout for N = 2. A torque
    joint keeps its CUR and DIAG bits (never set: it has no current sensor or H-bridge); a device
    with a dead-man button has DEADMAN after INTERACTION."""
    spec = as_spec(spec_or_n)
    js = range(1, spec.n_joints + 1)
    return (["LINK_SILENCE", "BAD_FRAMES"] + [f"POT{j}" for j in js]
            + [f"CUR{j}" for j in js] + [f"DIAG{j}" for j in js]
            + ["WALL_GUARD", "OVERCURRENT", "JOINT_LIMIT", "INTERACTION"]
            + (["DEADMAN"] if spec.deadman else []))


def fault_bits(spec_or_n: SpecLike) -> int:
    """Width of COMMAND.faults: every fault bit, at least today's 14."""
    return max(14, len(fault_names(spec_or_n)))


#: the F/T sensor's channels in SENSOR (adc_fx .. adc_tz), forces then torques
FT_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")
#: width of a D/A count (dac{j}) and of an A/D count
DAC_BITS = 12


def command_joint_bits(spec: DeviceSpec, j: int) -> int:
    """COMMAND bits of joint j's output: duty (16, signed) or D/A counts (12, unsigned)."""
    return DAC_BITS if spec.is_torque(j) else 16


def sensor_bits(spec: DeviceSpec) -> int:
    n = spec.n_joints
    return (12 + status_bits(spec) + 12 * n + 12 * len(spec.pwm_joints)
            + (12 * len(FT_AXES) if spec.ft_sensor else 0) + (1 if spec.deadman else 0))


def command_bits(spec: DeviceSpec) -> int:
    return (16 + sum(command_joint_bits(spec, j) for j in range(1, spec.n_joints + 1)) + spec.n_joints
            + fault_bits(spec))


def _sg(name: str, start: int, length: int, signed: bool, factor: str, lo: str, hi: str, unit: str,
        rx: str) -> str:
    sign = "-" if signed else "+"
    return f' SG_ {name} : {start}|{length}@1{sign} ({factor},0) [{lo}|{hi}] "{unit}" {rx}'


def _bo(frame_id: int, name: str, bits: int, sender: str, signals: list[str]) -> str:
    return "\n".join([f"BO_ {frame_id} {name}: {(bits + 7) // 8} {sender}", *signals]) + "\n"


_HEADER = """VERSION "orthosis-hil 2"

NS_ :

BS_:

BU_: RIG FW

BO_ 16 HELLO: 4 RIG
 SG_ protocol_version : 0|8@1+ (1,0) [0|255] "" FW
 SG_ tick_rate_hz : 8|16@1+ (1,0) [1|65535] "Hz" FW
 SG_ pacing : 24|8@1+ (1,0) [0|1] "" FW

BO_ 17 IDENT: 8 FW
 SG_ protocol_version : 0|8@1+ (1,0) [0|255] "" RIG
 SG_ fw_major : 8|8@1+ (1,0) [0|255] "" RIG
 SG_ fw_minor : 16|8@1+ (1,0) [0|255] "" RIG
 SG_ fw_patch : 24|8@1+ (1,0) [0|255] "" RIG
 SG_ max_waypoints : 32|8@1+ (1,0) [0|255] "" RIG
 SG_ controllers : 40|8@1+ (1,0) [0|255] "" RIG
 SG_ capabilities : 48|16@1+ (1,0) [0|65535] "" RIG

BO_ 32 CONFIG: 8 RIG
 SG_ controller : 0|8@1+ (1,0) [0|255] "" FW
 SG_ control_period_ticks : 8|8@1+ (1,0) [1|255] "tick" FW
 SG_ link_timeout_ms : 16|16@1+ (1,0) [1|65535] "ms" FW
 SG_ bad_frame_limit : 32|8@1+ (1,0) [1|255] "" FW
 SG_ n_waypoints : 40|8@1+ (1,0) [0|255] "" FW
 SG_ n_params : 48|8@1+ (1,0) [0|255] "" FW
 SG_ start : 56|1@1+ (1,0) [0|1] "" FW
 SG_ telemetry_level : 57|2@1+ (1,0) [0|3] "" FW

BO_ 33 CONFIG_ACK: 8 FW
 SG_ result : 0|8@1+ (1,0) [0|255] "" RIG
 SG_ controller : 8|8@1+ (1,0) [0|255] "" RIG
 SG_ control_period_ticks : 16|8@1+ (1,0) [0|255] "tick" RIG
 SG_ params_received : 24|8@1+ (1,0) [0|255] "" RIG
 SG_ bad_param_id : 32|16@1+ (1,0) [0|65535] "" RIG
 SG_ bad_waypoint : 48|8@1+ (1,0) [0|255] "" RIG
 SG_ reserved : 56|8@1+ (1,0) [0|255] "" RIG

BO_ 34 PARAM: 6 RIG
 SG_ param_id : 0|16@1+ (1,0) [0|65535] "" FW
 SG_ value : 16|32@1- (1,0) [-3.4e+38|3.4e+38] "" FW
"""

_CLOCK = """BO_ 66 CLOCK: 6 RIG
 SG_ tick : 0|12@1+ (1,0) [0|4095] "tick" FW
 SG_ reason : 12|4@1+ (1,0) [0|15] "" FW
 SG_ tick_full : 16|32@1+ (1,0) [0|4294967295] "tick" FW
"""


#: TELEM_CTRL tau{j}'s (factor, min, max) per drive class
TAU_RANGE = {"pwm": ("1e-05", "-0.32768", "0.32767"), "torque": ("0.005", "-163.84", "163.835")}


def _messages(spec: DeviceSpec) -> list[str]:
    n = spec.n_joints
    js = range(1, n + 1)
    out = [_HEADER]
    # WAYPOINT: index, t, q1..qN
    sig = [_sg("index", 0, 8, False, "1", "0", "255", "", "FW"),
           _sg("t", 8, 24, False, "0.001", "0", "16777.215", "s", "FW")]
    sig += [_sg(f"q{j}", 32 + 16 * (j - 1), 16, True, "0.01", "-327.68", "327.67", "deg", "FW") for j in js]
    out.append(_bo(35, "WAYPOINT", 32 + 16 * n, "RIG", sig))
    # SENSOR: tick, status, adc_pot1..N, adc_cur{j} of each pwm joint, [adc_fx..adc_tz], [deadman]
    sb = status_bits(spec)
    sig = [_sg("tick", 0, 12, False, "1", "0", "4095", "tick", "FW"),
           _sg("status", 12, sb, False, "1", "0", str((1 << sb) - 1), "", "FW")]
    at = 12 + sb
    names = [f"adc_pot{j}" for j in js] + [f"adc_cur{j}" for j in spec.pwm_joints]
    names += [f"adc_{a}" for a in FT_AXES] if spec.ft_sensor else []
    for name in names:
        sig.append(_sg(name, at, 12, False, "1", "0", "4095", "count", "FW"))
        at += 12
    if spec.deadman:
        sig.append(_sg("deadman", at, 1, False, "1", "0", "1", "", "FW"))
        at += 1
    assert at == sensor_bits(spec)
    out.append(_bo(64, "SENSOR", at, "RIG", sig))
    # COMMAND: tick_echo, state, per joint duty{j} (pwm) or dac{j} (torque), enable1..N, faults
    fb = fault_bits(spec)
    sig = [_sg("tick_echo", 0, 12, False, "1", "0", "4095", "tick", "RIG"),
           _sg("state", 12, 4, False, "1", "0", "15", "", "RIG")]
    at = 16
    for j in js:
        if spec.is_torque(j):
            sig.append(_sg(f"dac{j}", at, DAC_BITS, False, "1", "0", "4095", "count", "RIG"))
        else:
            sig.append(_sg(f"duty{j}", at, 16, True, "0.0001", "-1", "1", "", "RIG"))
        at += command_joint_bits(spec, j)
    sig += [_sg(f"enable{j}", at + (j - 1), 1, False, "1", "0", "1", "", "RIG") for j in js]
    at += n
    sig.append(_sg("faults", at, fb, False, "1", "0", str((1 << fb) - 1), "", "RIG"))
    assert at + fb == command_bits(spec)
    out.append(_bo(65, "COMMAND", at + fb, "FW", sig))
    out.append(_CLOCK)
    # TELEM_REF: tick, controller, q_d1..N, bad_frames
    sig = [_sg("tick", 0, 12, False, "1", "0", "4095", "tick", "RIG"),
           _sg("controller", 12, 4, False, "1", "0", "15", "", "RIG")]
    sig += [_sg(f"q_d{j}", 16 + 16 * (j - 1), 16, True, "0.01", "-327.68", "327.67", "deg", "RIG")
            for j in js]
    sig.append(_sg("bad_frames", 16 + 16 * n, 16, False, "1", "0", "65535", "", "RIG"))
    out.append(_bo(80, "TELEM_REF", 32 + 16 * n, "FW", sig))
    # TELEM_CTRL: tau1..N, s1..N
    # a pwm joint's torque is the orthosis's gearmotor's (TAU_MAX 0.29 N.m): 10 uN.m a bit; a torque
    # drive's reaches the servo's peak through its gearhead (152 N.m at the exoskeleton's shoulder,
    # docs/exoskeleton.md): 5 mN.m a bit, +-163.8 N.m
    sig = [_sg(f"tau{j}", 16 * (j - 1), 16, True, *TAU_RANGE[spec.joint_drives[j - 1]], "N.m", "RIG")
           for j in js]
    sig += [_sg(f"s{j}", 16 * (n + j - 1), 16, True, "0.0001", "-3.2768", "3.2767", "rad", "RIG") for j in js]
    out.append(_bo(81, "TELEM_CTRL", 32 * n, "FW", sig))
    # TELEM_GAIN: k_a1..N, k_b1..N
    sig = [_sg(f"k_a{j}", 16 * (j - 1), 16, False, "0.001", "0", "65.535", "", "RIG") for j in js]
    sig += [_sg(f"k_b{j}", 16 * (n + j - 1), 16, False, "0.001", "0", "65.535", "", "RIG") for j in js]
    out.append(_bo(82, "TELEM_GAIN", 32 * n, "FW", sig))
    # TELEM_IMP: w, f_hat1..N, ddelta_src, held (bit j - 1: joint j holds its reference)
    sig = [_sg("w", 0, 16, False, "2e-05", "0", "1.3107", "", "RIG")]
    sig += [_sg(f"f_hat{j}", 16 * j, 16, True, "0.0001", "-3.2768", "3.2767", "N.m", "RIG") for j in js]
    sig += [_sg("ddelta_src", 16 + 16 * n, 8, False, "1", "0", "255", "", "RIG"),
            _sg("held", 24 + 16 * n, 8, False, "1", "0", "255", "", "RIG")]
    out.append(_bo(83, "TELEM_IMP", 32 + 16 * n, "FW", sig))
    return out


def _comments(spec: DeviceSpec) -> list[str]:
    n = spec.n_joints
    js = range(1, n + 1)
    joints = {1: "its joint", 2: "both joints"}.get(n, f"all {n} joints")
    status = "; ".join(f"bit {j - 1}: " + (f"reserved (0), joint {j}'s torque drive"
                                           if spec.is_torque(j) else f"H-bridge {j} DIAG asserted")
                       for j in js)
    lines = [
        'CM_ BO_ 16 "Rig to firmware: opens the handshake. pacing 0 = lockstep, 1 = real time.";',
        'CM_ BO_ 17 "Firmware to rig: answers HELLO with its protocol and firmware versions.";',
        'CM_ BO_ 32 "Rig to firmware: selects the controller and period; start = 1 arms the control loop.";',
        'CM_ BO_ 33 "Firmware to rig: answers CONFIG; result 0 = accepted; bad_param_id / bad_waypoint '
        'name the '
        'first refused PARAM / WAYPOINT (0xFFFF / 0xFF: none).";',
        'CM_ BO_ 34 "Rig to firmware: one named parameter (gains, calibration, limits), IEEE-754 float.";',
        f'CM_ BO_ 35 "Rig to firmware: one therapy waypoint, {joints}, at time t from the start.";',
        ('CM_ BO_ 64 "Rig to firmware, once per tick: raw 12-bit ADC counts and the H-bridge DIAG pins.";'
         if spec.plain else
         'CM_ BO_ 64 "Rig to firmware, once per tick: raw 12-bit ADC and A/D counts, the H-bridge DIAG pins'
         + (', the F/T sensor (offset binary, 2048 = 0 V)' if spec.ft_sensor else '')
         + (', the dead-man button (1 = pressed)' if spec.deadman else '') + '.";'),
        ('CM_ BO_ 65 "Firmware to rig: PWM duties and enables answering SENSOR or CLOCK tick_echo.";'
         if not spec.torque_joints else
         'CM_ BO_ 65 "Firmware to rig: PWM duties, D/A torque references (offset binary, 2048 = 0 V) and '
         'enables (servo-on) answering SENSOR or CLOCK tick_echo.";'),
        'CM_ BO_ 66 "Rig to firmware: the tick advanced but no SENSOR frame was delivered (reason), or a '
        'resynchronisation after a silence; tick_full is the tick counter, not wrapped.";',
        'CM_ BO_ 80 "Firmware to rig, each control step: desired angles and the firmware\'s bad-frame '
        'count.";',
        'CM_ BO_ 81 "Firmware to rig, each control step: torque commands and the controller\'s error '
        'or sliding '
        'variable.";',
        f'CM_ SG_ 64 status "{status}.";',
        'CM_ SG_ 65 state "0 idle, 1 run, 2 safe.";',
        'CM_ SG_ 65 faults "Bit set per active or unacknowledged fault; see docs/protocol.md.";',
        'CM_ BO_ 82 "Firmware to rig, each control step at telemetry level 1: adaptive or switching gains '
        '(ASMC: K_tr, K_c; FSMC: epsilon, delta epsilon).";',
        'CM_ BO_ 83 "Firmware to rig, each control step at telemetry level 1: weighting w ([GV2019] '
        'eq. 6) and '
        'the estimated interaction torque f_hat.";',
        'CM_ SG_ 32 telemetry_level "0: TELEM_REF, TELEM_CTRL; 1: also TELEM_GAIN, TELEM_IMP.";',
        'CM_ SG_ 83 ddelta_src "0: filtered finite difference, 1: super-twisting differentiator.";',
        'CM_ SG_ 83 held "Bit j-1 set: joint j holds its reference with the PID (PARAM CONTROLLER_JOINTS); '
        '0: every joint runs the controller.";',
    ]
    lines += [f'CM_ SG_ 81 s{j} "PID: tracking error q{j} - q_d{j}; sliding-mode controllers: S{j}.";'
              for j in js]
    return lines


def _attributes(spec: DeviceSpec) -> list[str]:
    n = spec.n_joints
    js = range(1, n + 1)

    def tf(frame_id: int, sig: str, field: str) -> str:
        return f'BA_ "TickField" SG_ {frame_id} {sig} "{field}";'

    lines = ['BA_DEF_ SG_ "TickField" STRING ;', 'BA_DEF_ SG_ "TickDefault" FLOAT -1000000 1000000;',
             'BA_DEF_DEF_ "TickField" "";', 'BA_DEF_DEF_ "TickDefault" 0;', tf(65, "state", "fw_state")]
    lines += [tf(65, f"dac{j}", f"dac[{j - 1}]") if spec.is_torque(j)
              else tf(65, f"duty{j}", f"duty[{j - 1}]") for j in js]
    lines += [tf(65, f"enable{j}", f"enable[{j - 1}]") for j in js]
    lines.append(tf(65, "faults", "fw_faults"))
    lines += [tf(80, f"q_d{j}", f"q_d[{j - 1}]") for j in js]
    lines.append(tf(80, "bad_frames", "fw_bad_frames"))
    lines += [tf(81, f"tau{j}", f"tau_cmd[{j - 1}]") for j in js]
    lines += [tf(81, f"s{j}", f"s[{j - 1}]") for j in js]
    lines += [tf(82, f"k_a{j}", f"k_a[{j - 1}]") for j in js]
    lines += [tf(82, f"k_b{j}", f"k_b[{j - 1}]") for j in js]
    lines += [tf(83, "w", "w"), 'BA_ "TickDefault" SG_ 83 w 1;']
    lines += [tf(83, f"f_hat{j}", f"f_hat[{j - 1}]") for j in js]
    return lines


def _values(spec: DeviceSpec) -> list[str]:
    params = " ".join(f'{pid} "{name}"' for name, pid in param_ids(spec))
    return [
        'VAL_ 16 pacing 0 "LOCKSTEP" 1 "REALTIME" ;',
        'VAL_ 32 controller 0 "PID" 1 "SMC" 2 "ASMC" 3 "FSMC" ;',
        'VAL_ 33 result 0 "OK" 1 "BAD_CONTROLLER" 2 "BAD_PERIOD" 3 "PARAM_COUNT" 4 "WAYPOINT_COUNT" '
        '5 "BAD_PARAM_VALUE" ;',
        'VAL_ 65 state 0 "IDLE" 1 "RUN" 2 "SAFE" ;',
        'VAL_ 66 reason 0 "NONE" 1 "SENSOR_SUPPRESSED" 2 "LINK_DOWN" 3 "RESYNC" ;',
        f"VAL_ 34 param_id {params} ;",
    ]


def catalogue_dbc(spec_or_n: SpecLike) -> str:
    """The DBC text of a device's catalogue: an int ``n`` is ``n`` joints of the orthosis's class
    (2: firmware_link/catalogue.dbc), a :class:`DeviceSpec` any device (a plain one, all "pwm"
    without extras, gives the int's text byte for byte)."""
    spec = as_spec(spec_or_n)
    parts = ["\n".join(_messages(spec)).rstrip("\n"), "\n".join(_comments(spec)),
             "\n".join(_attributes(spec)), "SIG_VALTYPE_ 34 value : 1;", "\n".join(_values(spec))]
    return "\n\n".join(parts) + "\n"


def message_lengths(spec_or_n: SpecLike) -> dict[str, int]:
    """Payload bytes of each message of a device (without parsing the DBC)."""
    spec = as_spec(spec_or_n)
    n = spec.n_joints
    return {"HELLO": 4, "IDENT": 8, "CONFIG": 8, "CONFIG_ACK": 8, "PARAM": 6, "CLOCK": 6,
            "WAYPOINT": 4 + 2 * n, "SENSOR": (sensor_bits(spec) + 7) // 8,
            "COMMAND": (command_bits(spec) + 7) // 8, "TELEM_REF": 4 + 2 * n,
            "TELEM_CTRL": 4 * n, "TELEM_GAIN": 4 * n, "TELEM_IMP": 4 + 2 * n}


def framing_payload_limit(spec_or_n: SpecLike) -> int:
    """The serial framing's payload limit a device needs: 16 bytes (the orthosis's) up to 4 joints
    of the orthosis's class, 32 beyond (the exoskeleton's 7 torque joints with the F/T sensor and
    the dead-man: SENSOR 22 bytes, TELEM_CTRL 28, within 32)."""
    return payload_limit(max(message_lengths(spec_or_n).values()))
