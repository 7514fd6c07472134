"""Scenario files (TOML): what a run does, validated before anything starts.

Every error names the file, the dotted field path and the expected form,
e.g. ``scenarios/x.toml: firmware.control_period_ms: expected an integer
from 1 to 255, got 0``. Unknown keys are refused with the known ones listed.
See docs/scenarios.md for the schema.

This is the one validator: ``rig check`` runs it, ``rig run`` runs it and
passes its command-line overrides (``--seed``, ``--duration``, ``--link``,
``--profile``) through the same rules (:func:`apply_overrides`), so that what
``rig check`` accepts ``rig run`` can run. Ranges come from where the value
goes: the catalogue's scaling for what goes on the wire (:func:`wire_range`),
the device profile for joint angles, the time step and the profile's masses
for what the simulation integrates. Values are never echoed in full (a
150 KB array is named, not printed), and names are names: ``scenario.name``
cannot place output outside the run folder, ``scenario.profile`` names a
profile in ``virtual_device/profiles/`` (a profile from elsewhere is given
on the command line, ``--profile PATH``).
"""

from __future__ import annotations

import math
import re
import struct
import tomllib
import unicodedata
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_link.catalogue import Catalogue, catalogue_for, load_catalogue
from firmware_link.devicecat import DeviceSpec
from firmware_link.errors import LinkUrlError
from rig.conditions import ConditionError, device_absent, parse_condition, unreported
from rig.criteria import Criterion, CriterionError, parse_criterion, signals_named
from rig.errors import RigError, ScenarioError
from rig.faults import GRAMMAR, Fault, FaultError, device_refusal, parse_fault, torque_targets
from rig.presets import CONTROLLERS, PRESETS, preset_params
from sim.fixtures import POSTURES, PROFILES
from sim.urdf import device_joints, mass_and_reach
from virtual_device import DeviceSpecData, Profile, ProfileError, device_spec, load_profile
from virtual_device.profile import PROFILE_DIR, check_joints

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
DEFAULT_SCENARIO = SCENARIO_DIR / "lateral_bending.toml"


@dataclass
class ControllerConfig:
    name: str = "PID"
    preset: str = "tuned"
    #: firmware PARAMs over the preset, by catalogue name
    params: dict[str, float] = field(default_factory=dict)
    #: None: the preset's SPEED_FILTER_HZ, else 25 Hz
    speed_filter_hz: float | None = None
    backemf_comp: bool = True
    differentiator: str = "fd"  # "fd" filtered finite difference, "sta" super-twisting
    #: the joints under test (1-based), which run this controller; the others hold their
    #: reference with the PID and their KPj/KIj/KDj. None: every joint (today's runs)
    joints: tuple[int, ...] | None = None
    #: the PID preset whose KPj/KIj/KDj the held joints take (None: the gains the preset and
    #: params give them, else the firmware's defaults); controller.params still override
    hold_preset: str | None = None

    def held_joints(self, n_joints: int) -> list[int]:
        """The joints (1-based) that hold their reference instead of running the controller."""
        if self.joints is None:
            return []
        return [j for j in range(1, n_joints + 1) if j not in self.joints]

    def firmware_params(self, n_joints: int = 2) -> dict[str, float]:
        """The PARAMs for a device of ``n_joints`` joints (rig/presets.py preset_params), and
        CONTROLLER_JOINTS when a joint is held (never otherwise: a run of every joint is the
        same on the wire as before the parameter existed)."""
        if self.held_joints(n_joints) and self.name == "ASMC":  # named after loading (reproduce, hil.run)
            raise ScenarioError(ASMC_HELD)
        out = {"SPEED_FILTER_HZ": 25.0}
        try:
            out.update(preset_params(self.name, self.preset, n_joints, self.params))
        except ValueError as err:
            raise ScenarioError(f"controller.preset: {err}") from None
        if self.speed_filter_hz is not None:
            out["SPEED_FILTER_HZ"] = self.speed_filter_hz
        out.update(BACKEMF_COMP=1.0 if self.backemf_comp else 0.0,
                   DIFF_MODE=1.0 if self.differentiator == "sta" else 0.0)
        held = self.held_joints(n_joints)
        if self.hold_preset is not None and held:
            try:
                hold = preset_params("PID", self.hold_preset, n_joints, self.params)
            except ValueError as err:
                raise ScenarioError(f"controller.hold_preset: {err}") from None
            out.update({f"{g}{j}": hold[f"{g}{j}"] for j in held for g in ("KP", "KI", "KD")})
        out.update(self.params)
        if held:
            out["CONTROLLER_JOINTS"] = float(sum(1 << (j - 1) for j in sorted(set(self.joints or ()))))
        return out


@dataclass
class FirmwareConfig:
    control_period_ms: int = 1
    link_timeout_ms: int = 50
    bad_frame_limit: int = 10
    latency_ticks: int = 1
    command_timeout_s: float = 2.0


@dataclass
class FixtureConfig:
    type: str
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class Scenario:
    path: Path
    text: str
    name: str
    description: str
    duration: float
    seed: int
    profile: str
    tick_rate_hz: int
    firmware: FirmwareConfig
    controller: ControllerConfig
    steepness: float
    waypoints: list[tuple[float, ...]]  # (s, q1 deg, ..., qN deg)
    shape: str
    fixtures: list[FixtureConfig]
    initial_q_deg: tuple[float, ...]
    max_rmse_deg: float | None
    faults: list[Fault] = field(default_factory=list)
    criteria: list[Criterion] = field(default_factory=list)
    current_sensor: str = "phidgets"
    #: protocol violations the run may have and still pass: a count, or "any" ([pass])
    expected_violations: int | str = 0

    @property
    def ticks(self) -> int:
        return round(self.duration * self.tick_rate_hz)


class _Reader:
    """Walks one table, checking each key; reports the dotted path on error."""

    def __init__(self, path: Path, where: str, table: Any) -> None:
        self.path = path
        self.where = where
        if not isinstance(table, dict):
            self.fail("", "a table", table)
        self.table: dict[str, Any] = table
        self.used: set[str] = set()

    def fail(self, key: str, expected: str, got: Any) -> None:
        dotted = f"{self.where}.{key}" if key else self.where
        raise ScenarioError(f"{self.path}: {dotted}: expected {expected}, got {show(got)}")

    def get(self, key: str, default: Any, check: Callable[[Any], bool], expected: str) -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is _REQUIRED:
                present = f" (the table has: {', '.join(self.table)})" if self.table else ""
                raise ScenarioError(f"{self.path}: {self.where}.{key}: missing; expected {expected}{present}")
            return default
        v = self.table[key]
        if not check(v):
            self.fail(key, expected, v)
        return v

    def number(self, key: str, default: Any, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False) -> float:
        def ok(v: Any) -> bool:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                return False
            if lo is not None and (v <= lo if lo_open else v < lo):
                return False
            return not (hi is not None and v > hi)
        rng = _range_text(lo, hi, lo_open)
        return float(self.get(key, default, ok, f"a number{rng}"))

    def integer(self, key: str, default: Any, lo: int, hi: int) -> int:
        return int(self.get(key, default,
                            lambda v: isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi,
                            f"an integer from {lo} to {hi}"))

    def angles(self, key: str, default: Any, n: int) -> tuple[float, ...]:
        def ok(v: Any) -> bool:
            return (isinstance(v, list) and len(v) == n
                    and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                            for x in v))
        v = self.get(key, default, ok, f"a list of {n} number{'s' if n != 1 else ''}, one per joint")
        return tuple(float(x) for x in v)

    def string(self, key: str, default: Any, choices: tuple[str, ...] | None = None) -> str:
        exp = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
        return str(self.get(key, default,
                            lambda v: isinstance(v, str) and (choices is None or v in choices), exp))

    def boolean(self, key: str, default: bool) -> bool:
        return bool(self.get(key, default, lambda v: isinstance(v, bool), "true or false"))

    def done(self) -> None:
        extra = sorted(set(self.table) - self.used)
        if extra:
            known = ", ".join(sorted(self.used))
            raise ScenarioError(
                f"{self.path}: {self.where}.{key_text(extra[0])}: unknown key; known keys here: {known}")


_REQUIRED = object()

MAX_FILE_BYTES = 1 << 20  # a scenario is a page of TOML; a bigger file is not one
MAX_DEPTH = 4  # a section is depth 1, scenario.name 2, fixtures[0].direction[2] 4
MAX_ITEMS = 256  # any array; therapy.waypoints has its own, smaller limit
MAX_STRING = 4096
#: a name is a name: letters, digits, '_', '-', '.', '+', not starting with '.' or '-'
NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,63}")


def show(v: Any) -> str:
    """A value for an error message: short ones as written, long ones named by type and size."""
    text = repr(v)
    if len(text) <= 60:
        return text
    if isinstance(v, list | dict):
        return f"a {'list' if isinstance(v, list) else 'table'} of {len(v)} items"
    if isinstance(v, str):
        return f"a string of {len(v)} characters"
    return text[:57] + "..."


def key_text(k: str) -> str:
    """A table key as written, unless it is long or not printable."""
    return k if len(k) <= 60 and k.isprintable() else show(k)


def _walk(p: Path, data: dict[str, Any]) -> None:
    """Every value of the file, before any field is read: finite numbers only, no deeper
    nesting than the schema has, no huge arrays or strings. Errors name the field."""
    stack: list[tuple[str, Any, int]] = [(key_text(k), v, 1) for k, v in data.items()]
    while stack:
        where, v, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise ScenarioError(f"{p}: {where}: nested deeper than any field of a scenario "
                                f"({MAX_DEPTH} levels)")
        if isinstance(v, float) and not math.isfinite(v):
            raise ScenarioError(f"{p}: {where}: expected a finite number, got {v}")
        if isinstance(v, str) and len(v) > MAX_STRING:
            raise ScenarioError(f"{p}: {where}: a string of {len(v)} characters; at most {MAX_STRING}")
        if isinstance(v, list):
            if len(v) > MAX_ITEMS:
                raise ScenarioError(f"{p}: {where}: an array of {len(v)} items; at most {MAX_ITEMS}")
            stack += [(f"{where}[{i}]", x, depth + 1) for i, x in enumerate(v)]
        elif isinstance(v, dict):
            stack += [(f"{where}.{key_text(k)}", x, depth + 1) for k, x in v.items()]


def _is_file(p: Path) -> bool:
    try:
        return p.is_file()
    except OSError:  # ENAMETOOLONG: a name too long for the file system is no file of it
        return False


def read_text(p: Path, kind: str = "scenario", error: type[RigError] = ScenarioError) -> str:
    """A ``kind`` file (scenario, campaign) as text: UTF-8 without a byte-order mark, at most
    MAX_FILE_BYTES; anything else is one ``error`` naming the file."""
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise error(f"{p}: {size} bytes; a {kind} file is at most {MAX_FILE_BYTES}")
        raw = p.read_bytes()
    except OSError as err:
        raise error(f"{p}: cannot read it: {err.strerror}") from None
    if raw.startswith(b"\xef\xbb\xbf"):
        raise error(f"{p}: starts with a byte-order mark (BOM); save it as UTF-8 without one")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw[:err.start].count(b"\n") + 1
        raise error(f"{p}: not UTF-8: byte 0x{raw[err.start]:02x} at line {line} "
                    f"(offset {err.start})") from None


def wire_range(message: str, signal: str) -> tuple[float, float]:
    """The physical values signal ``signal`` of ``message`` can carry, from the catalogue's
    layout and scaling: an IEEE-754 single's finite range, or the raw integer range scaled."""
    codec = load_catalogue()[message]
    sig = codec.signals[codec.index[signal]]
    if sig.is_float:
        top = float(struct.unpack("<f", b"\xff\xff\x7f\x7f")[0])  # the largest finite float32
        return -top, top
    lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.signed else (0, sig.mask)
    return lo * sig.scale + sig.offset, hi * sig.scale + sig.offset


#: PyBullet's default maximum joint velocity (rad/s; observed: a joint driven past it stays at it)
SIM_MAX_JOINT_VELOCITY = 100.0


def device_catalogue(n_joints: int) -> Catalogue:
    """The message catalogue for a device of ``n_joints`` joints of the orthosis's class
    (firmware_link.catalogue.catalogue_for_joints: the committed catalogue.dbc for its own count)."""
    from firmware_link.catalogue import catalogue_for_joints

    return catalogue_for_joints(n_joints)


def sim_limits(profile: Profile, rate_hz: int) -> dict[str, float]:
    """What the simulation can integrate at this tick rate (estimates, derived here).

    - stiffness: a spring k on the moving mass m, applied explicitly once per tick of dt,
      stays stable while its natural frequency satisfies w dt <= 1, k <= m / dt^2 (the
      stability limit of the explicit step is w dt < 2; measured at 1 kHz with the cervical
      profile: 2e5 N/m stays stable, 1e6 N/m does not);
    - force: one tick's impulse F dt must not move the mass faster than the simulation's
      joint-velocity clamp lets the head's centre move, F <= m v_max r / dt.

    m and r: sim/urdf.py mass_and_reach (the orthosis's head and frame, or a URDF file's links).
    """
    if "torque" in device_spec(profile).drives:  # the exoskeleton's model: its links, its segments
        from sim.exoskeleton import ExoModel

        model = ExoModel.from_profile(profile)
        m, r = model.total_mass, float(sum(dict(model.lengths).values()))
    else:
        m, r = mass_and_reach(profile)
    dt = 1.0 / rate_hz
    return {"stiffness": m / dt**2, "force": m * SIM_MAX_JOINT_VELOCITY * r / dt}


def joint_range(profile: Profile) -> list[tuple[float, float]]:
    """(lo, hi) in degrees of q1..qN: the profile's end stops."""
    out = []
    for j in range(1, len(profile.joints) + 1):
        key = f"geometry.q{j}_limits"
        lo, hi = profile.vector(key, 2)
        if not lo < hi:
            raise ProfileError(f"{profile.path}: {key}: expected [low, high] with low < high, got "
                               f"{[lo, hi]}")
        out.append((lo, hi))
    return out


#: profile parameters whose range the models assume but do not check (a fraction above 1 makes
#: torque or signal from nothing): (lo, hi, lo open)
PROFILE_FRACTIONS = {"motor.efficiency": (0.0, 1.0, True), "current_sensor.divider": (0.0, 1.0, True),
                     "potentiometer.nonlinearity": (0.0, 1.0, False),
                     "patient.head_mass_fraction": (0.0, 1.0, True),
                     "patient.head_com_fraction": (0.0, 1.0, True)}


def check_profile(where: str, prof: Profile) -> None:
    """What the device models take from a profile without checking its range: fractions within
    0..1, whole numbers whole, the ADC's codes within what SENSOR carries, and the firmware's soft
    limits (SR-5) inside the end stops. Errors: ``WHERE: PROFILE: KEY: ...``."""
    try:
        for key, (lo, hi, lo_open) in PROFILE_FRACTIONS.items():
            if key not in prof.params:
                continue  # a parameter the profile does not have fails where it is used, by name
            v = prof.number(key)
            if (v <= lo if lo_open else v < lo) or v > hi:
                raise ProfileError(f"{prof.path}: {key}: expected a number {'>' if lo_open else '>='} "
                                   f"{lo:g} and <= {hi:g}, got {v:g}")
        codec = load_catalogue()["SENSOR"]
        wire_bits = codec.signals[codec.index["adc_pot1"]].length
        for key, top in (("adc.bits", wire_bits), ("motor.gear_stages", 100)):
            if key not in prof.params:
                continue
            v = prof[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not float(v).is_integer() \
                    or not 1 <= v <= top:
                why = f" (SENSOR.adc_pot1 carries {wire_bits} bits)" if key == "adc.bits" else ""
                raise ProfileError(f"{prof.path}: {key}: expected an integer from 1 to {top}{why}, "
                                   f"got {v!r}")
        check_joints(prof)
        if "torque" not in device_spec(prof).drives:  # a torque-class device's plant builds its own URDF
            device_joints(prof)
        stops = {f"q{j}": r for j, r in enumerate(joint_range(prof), start=1)}
        for q, (s_lo, s_hi) in stops.items():
            key = f"firmware.{q}_soft_limits"
            if key not in prof.params:
                continue
            lo, hi = prof.vector(key, 2)
            if not lo < hi:
                raise ProfileError(f"{prof.path}: {key}: expected [low, high] with low < high, "
                                   f"got {[lo, hi]}")
            if lo < s_lo or hi > s_hi:
                raise ProfileError(f"{prof.path}: {key}: {[lo, hi]} reaches beyond the end stops "
                                   f"geometry.{q}_limits {[s_lo, s_hi]}: SR-5 could never trip there")
    except ProfileError as err:
        raise ScenarioError(f"{where}: {err}") from None


def check_ticks(where: str, duration: float, rate: int) -> None:
    """A run of ``duration`` s at ``rate`` Hz has at least one tick: 0 ticks would test nothing."""
    if round(duration * rate) < 1:
        raise ScenarioError(f"{where}: {duration:g} s is 0 ticks at {rate} Hz; at least one tick "
                            f"({1 / rate:g} s)")


#: bidirectional overrides and isolates: they reorder what a terminal shows (CVE-2021-42574)
_BIDI = {chr(c) for c in (*range(0x202A, 0x202F), *range(0x2066, 0x206A))}


def printable_line(text: str) -> bool:
    """One line a terminal shows as written: no C0/C1 control characters, DEL or bidi overrides."""
    return not any(unicodedata.category(c) == "Cc" or c in _BIDI for c in text)


def check_name(p: Path | str, field_name: str, v: str) -> str:
    if not NAME_RE.fullmatch(v) or ".." in v:
        raise ScenarioError(
            f"{p}: {field_name}: expected a name (letters, digits, '_', '-', '.', '+'; at most 64; "
            f"no '/', no '..', not starting with '.'), got {show(v)}")
    return v


def resolve_profile(p: Path | str, v: str) -> Profile:
    """``scenario.profile``: the name of a profile in the profile folder, or the file name of a
    profile next to the scenario file (``my_device.toml``: a user's own device, kept with its
    scenarios; no folders, so a scenario never reaches outside its own)."""
    check_name(p, "scenario.profile", v)
    if v.endswith(".toml"):
        path = Path(p).parent / v
        if not path.is_file():
            raise ScenarioError(f"{p}: scenario.profile: no file {v!r} next to the scenario (in "
                                f"{Path(p).parent}); a profile file goes beside its scenarios, name a "
                                f"profile of {PROFILE_DIR.name}/, or rig run --profile PATH")
        where: str | Path = path
    else:
        known = sorted(f.stem for f in PROFILE_DIR.glob("*.toml"))
        if v not in known:
            raise ScenarioError(f"{p}: scenario.profile: no profile {v!r} in {PROFILE_DIR.name}/ (known: "
                                f"{', '.join(known)}); your own device: a profile file next to the scenario "
                                "(profile = \"my_device.toml\"), or rig run --profile PATH")
        where = v
    try:
        prof = load_profile(where)
    except ProfileError as err:
        raise ScenarioError(f"{p}: scenario.profile: {err}") from None
    check_runnable(f"{p}: scenario.profile", prof)
    check_profile(f"{p}: scenario.profile", prof)
    return prof


def profile_option(profile: str | Path) -> Profile:
    """``--profile PATH``: loaded, runnable and checked, or one line naming the option."""
    try:
        prof = load_profile(Path(profile))
    except ProfileError as err:
        raise ScenarioError(f"--profile: {err}") from None
    check_runnable("--profile", prof)
    check_profile("--profile", prof)
    return prof


def check_runnable(where: str, prof: Profile) -> None:
    """A profile the loop can run, or one line saying it is a model only (``device.status``)."""
    try:
        status = prof.status
    except ProfileError as err:
        raise ScenarioError(f"{where}: {err}") from None
    if status == "model":
        runnable = ", ".join(f.stem for f in sorted(PROFILE_DIR.glob("*.toml"))
                             if load_profile(f).status == "loop")
        raise ScenarioError(f"{where}: {prof.path.stem} ({prof.name}) is a model only (device.status = "
                            f"\"model\": described and simulated, not yet run by the loop, the firmware "
                            f"and the catalogue); the loop runs: {runnable}")


def _range_text(lo: float | None, hi: float | None, lo_open: bool) -> str:
    if lo is not None and hi is not None:
        return f" > {lo} and <= {hi}" if lo_open else f" from {lo} to {hi}"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f" <= {hi}"
    return ""


FIXTURE_TYPES = {
    "spring_phantom": ("stiffness", "pretension", "guide", "attachment"),
    # [GV2019] Fig. 8-9 pushes: required keys below, attachment defaults to the head's centre
    "patient_push": ("stiffness", "start", "rise", "hold", "fall", "attachment"),
    # scripted patient forces (sim/fixtures.py PatientForce)
    "patient_force": ("profile", "amplitude", "direction", "start", "duration", "rise", "hold", "fall",
                      "frequency", "count", "period", "width", "tau", "attachment"),
    # a patient: de Leva head, passive neck, postural control (sim/fixtures.py Patient)
    "patient": ("posture", "body_mass", "start"),
}
FIXTURE_REQUIRED = {"patient_push": ("stiffness", "start", "rise", "hold", "fall"),
                    "patient_force": ("profile", "amplitude")}
SECTIONS = ("scenario", "firmware", "controller", "therapy", "fixtures", "faults", "initial", "pass",
            "criteria")


def load_scenario(path: str | Path, profile: str | Path | None = None) -> Scenario:
    """Parse and validate a scenario file; with ``profile`` (``--profile PATH``), against that
    profile instead of the file's ``scenario.profile``: a device of another joint count has
    waypoints and initial angles of its own length, which the file's profile would refuse.
    (:func:`apply_overrides` still checks the run against it, as for any ``--profile``.)"""
    p = Path(path)
    if not _is_file(p):
        cand = SCENARIO_DIR / f"{path}.toml"
        if _is_file(cand):
            p = cand
        else:
            raise ScenarioError(f"{show(str(path))}: no such scenario file (try `rig list`)")
    text = read_text(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{p}: TOML syntax error: {err}") from None
    except RecursionError:
        raise ScenarioError(f"{p}: nested too deeply for TOML to read; no scenario field nests "
                            f"more than {MAX_DEPTH} levels") from None
    for key in data:
        if key not in SECTIONS:
            raise ScenarioError(f"{p}: {key_text(key)}: unknown section; known: {', '.join(SECTIONS)}")
    _walk(p, data)

    s = _Reader(p, "scenario", data.get("scenario", {}))
    name = check_name(p, "scenario.name", s.string("name", p.stem if NAME_RE.fullmatch(p.stem) else
                                                   _REQUIRED))
    description = s.string("description", "")
    if not printable_line(description):
        s.fail("description", "one line of text (no control or bidirectional-override characters)",
               description)
    duration = s.number("duration", _REQUIRED, *DURATION)
    seed = s.integer("seed", 0, *SEED)
    profile_name = s.string("profile", "cervical_orthosis")
    prof = resolve_profile(p, profile_name) if profile is None else profile_option(profile)
    rate = s.integer("tick_rate_hz", 1000, 1, 10000)
    current_sensor = s.string("current_sensor", "phidgets", ("phidgets", "vnh5019"))
    s.done()
    check_ticks(f"{p}: scenario.duration", duration, rate)

    f = _Reader(p, "firmware", data.get("firmware", {}))
    fw = FirmwareConfig(
        control_period_ms=f.integer("control_period_ms", 1, 1, 255),
        link_timeout_ms=f.integer("link_timeout_ms", 50, 1, 65535),
        bad_frame_limit=f.integer("bad_frame_limit", 10, 1, 255),
        latency_ticks=f.integer("latency_ticks", 1, 0, 100),
        command_timeout_s=f.number("command_timeout_s", 2.0, lo=0.0, lo_open=True, hi=600.0),
    )
    f.done()
    if (fw.control_period_ms * rate) % 1000:
        raise ScenarioError(
            f"{p}: firmware.control_period_ms: {fw.control_period_ms} ms is not a whole number "
            f"of {rate} Hz ticks")

    c = _Reader(p, "controller", data.get("controller", {}))
    cname = c.string("name", "PID", CONTROLLERS)
    preset = c.string("preset", "tuned", tuple(PRESETS[cname]))
    raw_params = c.get("params", {}, lambda v: isinstance(v, dict),
                       "a table of firmware parameters, NAME = number")
    n_joints = len(prof.joints)
    try:  # what hardware the device has: the parameters, faults and fixtures it can take
        spec_of_device = device_spec(prof)
    except ProfileError as err:
        raise ScenarioError(f"{p}: scenario.profile: {err}") from None
    # a torque-class device's firmware has its own catalogue (rig/loop.py builds the run from it):
    # the F/T and D/A calibrations, INTERACTION_LIMIT_N; no current sensor's
    known = (catalogue_for(DeviceSpec(*spec_of_device)) if "torque" in spec_of_device.drives
             else device_catalogue(n_joints)).choices("PARAM", "param_id")
    lo, hi = wire_range("PARAM", "value")
    overrides: dict[str, float] = {}
    for key, v in raw_params.items():
        if key == "CONTROLLER_JOINTS":
            raise ScenarioError(f"{p}: controller.params.CONTROLLER_JOINTS: set by controller.joints; "
                                "write the joints under test as joints = [3] in [controller]")
        if key not in known:
            raise ScenarioError(f"{p}: controller.params.{key_text(key)}: unknown firmware parameter; "
                                f"known: {', '.join(sorted(known))}")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ScenarioError(f"{p}: controller.params.{key}: expected a finite number, got {show(v)}")
        if not lo <= v <= hi:
            raise ScenarioError(f"{p}: controller.params.{key}: {v:g} does not fit the wire (PARAM.value "
                                f"is a 32-bit float, at most {hi:.7g} in magnitude)")
        overrides[key] = float(v)
    ctl = ControllerConfig(
        name=cname, preset=preset, params=overrides,
        speed_filter_hz=(c.number("speed_filter_hz", None, lo=0.0, lo_open=True, hi=rate / 2)
                         if "speed_filter_hz" in c.table else None),
        backemf_comp=c.boolean("backemf_comp", True),
        differentiator=c.string("differentiator", "fd", ("fd", "sta")),
        joints=controller_joints(p, c.table["joints"], cname, n_joints, prof.name) if "joints" in c.table
        else None,
        hold_preset=(c.string("hold_preset", None, tuple(PRESETS["PID"])) if "hold_preset" in c.table
                     else None),
    )
    c.used.add("joints")
    c.done()
    if ctl.hold_preset is not None and ctl.joints is None:
        raise ScenarioError(f"{p}: controller.hold_preset: no joint is held; name the joints under test "
                            "in controller.joints (the others hold with the preset's gains), or drop "
                            "hold_preset")

    t = _Reader(p, "therapy", data.get("therapy", {}))
    steep = t.number("steepness", 10.0, lo=0.0, lo_open=True, hi=100.0)
    shape = t.string("shape", "sigmoid", ("sigmoid", "cosine"))

    def wp_ok(v: Any) -> bool:
        return isinstance(v, list) and 1 <= len(v) <= 64 and all(
            isinstance(w, list) and len(w) == n_joints + 1
            and all(isinstance(x, int | float) and not isinstance(x, bool) for x in w) for w in v)

    joints_text = f" ({prof.name}: {n_joints} joint{'s' if n_joints != 1 else ''})" if n_joints != 2 else ""
    wps_raw = t.get("waypoints", [[0.0] * (n_joints + 1)], wp_ok,
                    f"a list of 1 to 64 waypoints [t_s, {', '.join(angle_names(n_joints))}]{joints_text}")
    t.done()
    wps = [tuple(float(x) for x in w) for w in wps_raw]
    for i in range(1, len(wps)):
        if wps[i][0] <= wps[i - 1][0]:
            raise ScenarioError(
                f"{p}: therapy.waypoints[{i}]: time {wps[i][0]} s is not after "
                f"{wps[i - 1][0]} s; waypoint times must increase")
    t_lo, t_hi = wire_range("WAYPOINT", "t")
    for i, w in enumerate(wps):
        if not t_lo <= w[0] <= t_hi:
            raise ScenarioError(f"{p}: therapy.waypoints[{i}]: time must be within {t_lo:g}..{t_hi:g} s "
                                f"(WAYPOINT.t on the wire), got {w[0]:g}")

    fixtures: list[FixtureConfig] = []
    lims = sim_limits(prof, rate)
    raw_fx = data.get("fixtures", [])
    if not isinstance(raw_fx, list):
        raise ScenarioError(f"{p}: fixtures: expected an array of tables [[fixtures]]")
    for i, fx in enumerate(raw_fx):
        r = _Reader(p, f"fixtures[{i}]", fx)
        kind = r.string("type", _REQUIRED, tuple(FIXTURE_TYPES))
        if "torque" in spec_of_device.drives and prof.urdf is None:
            # sim/fixtures.py builds these at the orthosis's head (its phantom, its neck); the
            # exoskeleton's plant has neither, and the run would fail building them
            raise ScenarioError(f"{p}: fixtures[{i}]: a {kind} is the cervical orthosis's fixture (its head "
                                f"phantom, a patient at its head); device {prof.name} "
                                f"({spec_of_device.n_joints} torque-class joints) has no head: a scenario on "
                                "it takes no [[fixtures]]")
        params: dict[str, Any] = {}
        for key in FIXTURE_TYPES[kind]:
            if key == "profile":
                params[key] = r.string("profile", _REQUIRED, PROFILES)
            elif key == "posture":
                params[key] = r.string("posture", "holding", POSTURES)
            elif key in ("guide", "attachment", "direction"):
                if key in fx:
                    v = r.get(key, None, lambda v: isinstance(v, list) and len(v) == 3 and all(
                        isinstance(x, int | float) and not isinstance(x, bool) and abs(x) <= WORKSPACE_M
                        for x in v), f"a list of 3 numbers (m), each within +-{WORKSPACE_M:g}")
                    params[key] = tuple(float(x) for x in v)
                    if key == "direction" and not any(params[key]):
                        r.fail(key, "a direction (a non-zero vector)", v)
                else:
                    r.used.add(key)
            elif key == "count" and key in fx:
                params[key] = r.integer(key, None, 0, 10**6)
            elif key in fx:
                params[key] = r.number(key, None, *_fixture_range(key, lims, rate))
            elif key in FIXTURE_REQUIRED.get(kind, ()):
                raise ScenarioError(f"{p}: fixtures[{i}].{key}: missing; a {kind} needs "
                                    f"{', '.join(FIXTURE_REQUIRED[kind])}")
            else:
                r.used.add(key)
        r.done()
        fixtures.append(FixtureConfig(kind, params))

    faults: list[Fault] = []
    raw_faults = data.get("faults", [])
    if not isinstance(raw_faults, list):
        raise ScenarioError(f"{p}: faults: expected an array of tables [[faults]] with spec = \"{GRAMMAR}\"")
    for i, fx in enumerate(raw_faults):
        r = _Reader(p, f"faults[{i}]", fx)
        spec = r.string("spec", _REQUIRED)
        when_text = r.get("when", None, lambda v: isinstance(v, str), "a condition, e.g. '|q1| > 10deg'")
        optional = r.boolean("optional", False)
        r.done()
        faults.append(check_fault(f"{p}: faults[{i}]", spec, when_text, optional, rate, n_joints,
                                  spec_of_device))

    criteria: list[Criterion] = []
    raw_crit = data.get("criteria", [])
    if not isinstance(raw_crit, list):
        raise ScenarioError(f"{p}: criteria: expected an array of tables [[criteria]]")
    for i, ct in enumerate(raw_crit):
        if not isinstance(ct, dict):
            raise ScenarioError(f"{p}: criteria[{i}]: expected a table")
        try:
            criteria.append(parse_criterion(ct, i, len(faults), n_joints))
        except CriterionError as err:
            text = str(err)  # ".key: ..." names a key of the table
            sep = "" if text.startswith(".") else ": "
            raise ScenarioError(f"{p}: criteria[{i}]{sep}{text}") from None

    # what rig run refuses (rig/loop.py), rig check refuses: a signal this controller's telemetry
    # level does not carry holds its log default, and a check on it would judge nothing
    named = [(f"criteria[{i}]", n) for i, c in enumerate(criteria) for n in signals_named(c)]
    named += [(f"faults[{i}]: when `{f.schedule.when.text}`", f.schedule.when.signal)
              for i, f in enumerate(faults) if f.schedule.when is not None]
    for where, sig in named:
        why = unreported(cname, sig)
        absent = device_absent(sig, "torque" in spec_of_device.drives)
        if absent is not None:
            raise ScenarioError(f"{p}: {where}: {absent}; device {prof.name} has no such signal")
        if why is not None:
            raise ScenarioError(f"{p}: {where}: {why}; run it with ASMC or FSMC, or check another signal")

    ini = _Reader(p, "initial", data.get("initial", {}))
    q0 = ini.angles("q_deg", [0.0] * n_joints, n_joints)
    ini.done()
    check_angles(p, prof, q0, wps)

    pa = _Reader(p, "pass", data.get("pass", {}))
    max_rmse = pa.get("max_rmse_deg", None,
                      lambda v: isinstance(v, int | float) and not isinstance(v, bool) and v > 0,
                      "a positive number (deg)")
    expected_violations = pa.get(
        "protocol_violations", 0,
        lambda v: v == "any" or (isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 2**31),
        'the number of protocol violations the run may have and still pass, or "any"')
    pa.done()

    return Scenario(
        path=p, text=text, name=name, description=description, duration=duration, seed=seed,
        profile=(str(prof.path) if profile_name.endswith(".toml") else profile_name) if profile is None
        else str(profile), tick_rate_hz=rate, firmware=fw,
        controller=ctl, steepness=steep,
        waypoints=wps, shape=shape, fixtures=fixtures, initial_q_deg=q0,
        max_rmse_deg=float(max_rmse) if max_rmse is not None else None, faults=faults,
        criteria=criteria, current_sensor=current_sensor, expected_violations=expected_violations,
    )


ASMC_HELD = ("controller.joints: the ASMC couples the joints (S/|S| over all of them, [GV2019] eq. 19-24) "
             "and runs on every joint; drop controller.joints, or use PID, SMC or FSMC")


def controller_joints(p: Path, v: Any, controller: str, n_joints: int, device: str) -> tuple[int, ...]:
    """``controller.joints``: the joints under test, numbers 1..N, each once, at least one; one line
    naming the field and the fix otherwise."""
    where = f"{p}: controller.joints"
    fix = (f"list the joints under test by number, 1 to {n_joints} ({device}), "
           f"e.g. joints = [{min(3, n_joints)}]; the others hold their reference")
    if not isinstance(v, list) or not v:
        raise ScenarioError(f"{where}: expected a non-empty list of joint numbers, got {show(v)}; {fix}")
    seen: set[int] = set()
    for i, j in enumerate(v):
        if isinstance(j, bool) or not isinstance(j, int):
            raise ScenarioError(f"{where}[{i}]: expected a joint number, got {show(j)}; {fix}")
        if not 1 <= j <= n_joints:
            raise ScenarioError(f"{where}[{i}]: joint {j} is outside 1..{n_joints}; {fix}")
        if j in seen:
            raise ScenarioError(f"{where}[{i}]: joint {j} is listed twice; list each joint under test once")
        seen.add(j)
    if controller == "ASMC" and len(seen) < n_joints:
        raise ScenarioError(f"{p}: {ASMC_HELD}")
    return tuple(v)


SEED = (0, 2**32 - 1)
DURATION = (0.0, 86400.0, True)  # lo, hi, lo open: s
WORKSPACE_M = 1.0  # anchors, attachments: the device is 0.11 m tall (profile geometry)
_TIMES = ("start", "duration", "hold", "rise", "fall", "period", "width", "tau")


def _fixture_range(key: str, lims: dict[str, float], rate: int) -> tuple[float | None, float | None, bool]:
    """(lo, hi, lo open) of a fixture's numeric parameter."""
    if key == "stiffness":
        return 0.0, lims["stiffness"], False
    if key == "amplitude":
        return -lims["force"], lims["force"], False
    if key == "pretension":
        return 0.0, WORKSPACE_M, False
    if key == "body_mass":  # kg: the anthropometric tables' adult range, with margin
        return 20.0, 250.0, False
    if key == "frequency":
        return 0.0, rate / 2, True  # at most Nyquist
    if key in ("rise", "fall", "period", "width", "tau"):  # divided by
        return 0.0, DURATION[1], True
    assert key in _TIMES, key
    return 0.0, DURATION[1], False


def angle_names(n: int) -> list[str]:
    """The waypoint's angle columns: q1_deg .. qN_deg."""
    return [f"q{j}_deg" for j in range(1, n + 1)]


def check_angles(p: Path | str, prof: Profile, q0: tuple[float, ...],
                 wps: list[tuple[float, ...]]) -> None:
    """Initial angles and waypoints inside the profile's joint range (and the wire's), one angle
    per joint."""
    w_lo, w_hi = wire_range("WAYPOINT", "q1")
    stops = joint_range(prof)
    n = len(stops)
    each = ", ".join(f"q{j} {lo:g}..{hi:g}" for j, (lo, hi) in enumerate(stops, start=1))
    rng = f"{each} deg ({prof.name})"
    if len(q0) != n:
        raise ScenarioError(f"{p}: initial.q_deg: {len(q0)} angles, but {prof.name} has {n} joint"
                            f"{'s' if n != 1 else ''}: one per joint")
    if not all(lo <= x <= hi for x, (lo, hi) in zip(q0, stops, strict=True)):
        raise ScenarioError(f"{p}: initial.q_deg: {show(list(q0))} is outside the joint range, {rng}")
    for i, w in enumerate(wps):
        if len(w) != n + 1:
            raise ScenarioError(f"{p}: therapy.waypoints[{i}]: {len(w) - 1} angles, but {prof.name} has {n} "
                                f"joint{'s' if n != 1 else ''}: [t_s, {', '.join(angle_names(n))}]")
        if not (all(lo <= x <= hi for x, (lo, hi) in zip(w[1:], stops, strict=True))
                and w_lo <= min(w[1:]) <= max(w[1:]) <= w_hi):
            raise ScenarioError(f"{p}: therapy.waypoints[{i}]: angles {show(list(w[1:]))} are outside the "
                                f"joint range, {rng}")


MAX_FAULT_SPEC = 200


def check_fault(where: str, spec: str, when_text: str | None = None, optional: bool = False,
                rate: int | None = None, n_joints: int | None = None,
                device: DeviceSpecData | None = None) -> Fault:
    """A fault from the file (``where`` = "FILE: faults[i]") or from ``--fault``: the same
    grammar, the same ranges, finite times; at ``rate`` Hz, an intermittent fault's on- and
    off-times at least one tick (a shorter one is a pattern of float rounding, not a schedule);
    its targets and ``when`` signals those of a device of ``n_joints`` joints (None: the default
    profile's); with ``device`` (virtual_device.device_spec of the run's profile), one its hardware
    has (no current sensor or H-bridge on a torque-class device, no dead-man fault without a
    dead-man button), so that the run is refused before it starts, not when it binds its faults."""
    if len(spec) > MAX_FAULT_SPEC:
        raise ScenarioError(f"{where}: a fault spec of {len(spec)} characters; at most {MAX_FAULT_SPEC} "
                            f"({GRAMMAR})")
    try:
        when = parse_condition(when_text, n_joints) if when_text is not None else None
        fault = parse_fault(spec, when, optional, n_joints)
    except (FaultError, ConditionError) as err:
        text = str(err)
        if device is not None and "torque" in device.drives and ": unknown target " in text:
            # the grammar's list is the pwm class's targets (cur, bridge, motor, supply): not this device's
            text = f"{text.split('; ')[0].split(': the device has')[0]}; {torque_targets(device.n_joints)}"
        raise ScenarioError(f"{where}: {text}") from None
    if device is not None:
        why = device_refusal(fault, device.n_joints, "torque" in device.drives, device.deadman)
        if why is not None:
            raise ScenarioError(f"{where}: fault {spec!r}: {why}")
    sch = fault.schedule
    for name, v in (("start", sch.start), ("stop", sch.stop), ("on", sch.on), ("off", sch.off),
                    ("value", fault.value)):
        if v is not None and not math.isfinite(v):
            raise ScenarioError(f"{where}: fault {spec!r}: its {name} must be finite, got {v}")
    if rate is not None:
        for name, v in (("on-time", sch.on), ("off-time", sch.off)):
            if v is not None and v < 1.0 / rate - 1e-12:
                raise ScenarioError(f"{where}: fault {spec!r}: its {name} {v:g} s is shorter than a tick "
                                    f"({1 / rate:g} s at {rate} Hz)")
    return fault


def apply_overrides(sc: Scenario, *, seed: int | None = None, duration: float | None = None,
                    profile: str | None = None) -> Scenario:
    """The command line's overrides, through the file's own rules; errors name the flag."""
    if seed is not None:
        lo, hi = SEED
        if isinstance(seed, bool) or not isinstance(seed, int) or not lo <= seed <= hi:
            raise ScenarioError(f"--seed: expected an integer from {lo} to {hi}, got {show(seed)}")
        sc.seed = seed
    if duration is not None:
        lo_d, hi_d, _ = DURATION
        if not (isinstance(duration, int | float) and math.isfinite(duration) and lo_d < duration <= hi_d):
            raise ScenarioError(f"--duration: expected a number of seconds > {lo_d:g} and <= {hi_d:g}, "
                                f"got {show(duration)}")
        check_ticks("--duration", float(duration), sc.tick_rate_hz)
        sc.duration = float(duration)
    if profile is not None:
        prof = profile_option(profile)
        check_angles("--profile", prof, sc.initial_q_deg, sc.waypoints)
        if sc.controller.joints is not None:
            controller_joints(Path("--profile"), list(sc.controller.joints), sc.controller.name,
                              len(prof.joints), prof.name)
        lims = sim_limits(prof, sc.tick_rate_hz)
        for i, fx in enumerate(sc.fixtures):
            for key, v in fx.params.items():
                if key in ("stiffness", "amplitude"):
                    lo_f, hi_f, _ = _fixture_range(key, lims, sc.tick_rate_hz)
                    if not (lo_f or 0.0) <= v <= (hi_f or 0.0):
                        raise ScenarioError(f"--profile: fixtures[{i}].{key} = {v:g} is beyond what the "
                                            f"simulation integrates with this profile ({lo_f:g}..{hi_f:g})")
        sc.profile = str(profile)
    return sc


def check_link_url(url: str) -> str:
    """``--link``: the forms a pty or CAN link takes, checked before anything starts
    (the other forms are firmware_link's, which says what is wrong with them)."""
    if url.startswith("pty") and url not in ("pty", "pty://"):
        raise LinkUrlError(f"--link {show(url)}: a pty link takes no options (a pty has no baud rate); "
                           "use --link pty, or serial:///dev/ttyACM0?baud=921600 for a real port")
    if len(url) > 1024:
        raise LinkUrlError(f"--link: {show(url)}; a link URL is at most 1024 characters")
    return url


def list_scenarios(directory: Path = SCENARIO_DIR) -> list[tuple[str, str]]:
    """(name, description) of every scenario file in ``directory``."""
    out = []
    for f in sorted(directory.glob("*.toml")):
        try:
            sc = load_scenario(f)
            out.append((f.stem, sc.description))
        except ScenarioError as err:
            out.append((f.stem, f"INVALID: {err}"))
    return out
