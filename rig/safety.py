"""``rig verify-safety``: each safety requirement (SR) bracketed by two closed-loop runs.

Each requirement names its hazard, the rule by which the firmware detects it,
the reaction (the safe state: both duties 0, both bridges disabled, the SR's
fault bit), the deadline and whether the state latches. Its rule has a
threshold (10 bad frames, 0.6 A for 200 ms, a 50 ms silence, ...), and the
rig brackets it with two runs of the default therapy, the hazard placed at a
seeded random time:

- *below*: the stimulus just short of the threshold (9 bad frames, 0.55 A
  held 1 s, a silence one tick shorter than the timeout, ...): the firmware
  must not react at all;
- *at*: the stimulus at the threshold: the firmware must reach the safe state
  with the SR's fault bit within the deadline of the hazard's onset, and not
  before the onset.

The onset is measured on the log exactly as the requirement's ``onset``
states it (the first tick of the injected fault, or the first tick at which
the hazard's condition holds on the simulator's ground truth, e.g. the first
crossing of 0.6 A by the true motor current), and so is the stimulus that
was delivered (how many implausible samples, silent ticks, bad frames the
firmware received; the true current held). docs/safety.md is written from
the results.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig import docstamp
from rig.faults import parse_fault
from rig.loop import Run
from rig.recorder import read_log
from rig.scenario import DEFAULT_SCENARIO, FixtureConfig, Scenario, load_scenario
from virtual_device import VirtualDevice, load_profile

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "safety.md"
SAFE_STATE = 2
MS = 1e-3
#: half a tick: fault windows [onset - HALF, onset + (n - 1/2) ticks) hold exactly n ticks
HALF = 0.5 * MS


def calibration() -> dict[str, float]:
    """The thresholds as the firmware gets them at the handshake (from the device profile)."""
    return VirtualDevice(load_profile(), MS, 0).firmware_calibration()


def current_per_count() -> float:
    """A per count of the current sensor, from its calibration (12.2 mA with the default profile)."""
    return calibration()["CUR1_AMPS_PER_COUNT"]


@dataclass
class Outcome:
    """What a run showed: the onset (s, None when the hazard never came), the first safe tick
    (s) and its fault bits, the stimulus as delivered (words), and why the run is invalid."""

    onset_s: float | None
    safe_s: float | None
    safe_bits: int
    stimulus: str
    invalid: str | None = None


@dataclass(frozen=True)
class Requirement:
    sr: str
    title: str
    hazard: str
    detection: str
    onset: str  # how the hazard's onset is timed (docs/safety.md says the same)
    deadline_ms: float
    latched: str
    fault_bit: int
    window: tuple[float, float]  # where the seeded onset time falls (s)
    threshold: str  # what the two runs bracket
    below: str  # the stimulus just below the threshold
    at: str  # the stimulus at it
    #: (scenario, onset time, "below" or "at") -> None: sets the stimulus up
    setup: Callable[[Scenario, float, str], None]
    #: (ticks, the faults' onsets, onset time asked) -> Outcome
    measure: Callable[..., Outcome]
    after: float = 1.5  # s of run after the onset time
    notes: list[str] = field(default_factory=list)
    scenario: str | Path = DEFAULT_SCENARIO  # the therapy the runs start from
    #: the measure takes the level too: measure(ticks, onsets, t, "below" or "at")
    level_aware: bool = False


# -- measuring on the log --------------------------------------------------------

def _first_safe(ticks: np.ndarray) -> tuple[float | None, int]:
    safe = np.flatnonzero(ticks["fw_state"] == SAFE_STATE)
    if not len(safe):
        return None, 0
    k = int(safe[0])
    return float(ticks["t"][k]), int(ticks["fw_faults"][k])


def _first(ticks: np.ndarray, mask: np.ndarray, t_from: float) -> int | None:
    idx = np.flatnonzero(mask & (ticks["t"] >= t_from - HALF))
    return int(idx[0]) if len(idx) else None


def _run_length(mask: np.ndarray, k: int) -> int:
    n = 0
    while k + n < len(mask) and mask[k + n]:
        n += 1
    return n


def _outcome(ticks: np.ndarray, onset_k: int | None, stimulus: str, invalid: str | None = None) -> Outcome:
    safe_s, bits = _first_safe(ticks)
    onset = None if onset_k is None else float(ticks["t"][onset_k])
    return Outcome(onset, safe_s, bits, stimulus, invalid)


def _fault_onset_k(ticks: np.ndarray, onsets: list[float | None]) -> int | None:
    if not onsets or onsets[0] is None:
        return None
    return _first(ticks, np.ones(len(ticks), dtype=bool), onsets[0])


# -- the requirements ------------------------------------------------------------

def _window_fault(spec: str, t: float, n_ticks: int) -> str:
    return spec.format(a=f"{t - HALF:.4f}", b=f"{t + (n_ticks - 0.5) * MS:.4f}")


def _sr1_setup(sc: Scenario, t: float, level: str) -> None:
    n = 3 if level == "at" else 2  # FW_IMPLAUSIBLE_DEBOUNCE = 3 samples
    sc.faults = [parse_fault(_window_fault("pot1:open@{a}s-{b}s", t, n))]


def _sr1_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    k = _fault_onset_k(ticks, onsets)
    margin = calibration()["POT_RAIL_MARGIN"]
    bad = (ticks["adc"][:, 0] <= margin) | (ticks["adc"][:, 0] >= 4095 - margin)
    n = _run_length(bad, k) if k is not None else 0
    return _outcome(ticks, k, f"{n} consecutive pot1 samples within {margin:g} counts of a rail")


def _stall_therapy(sc: Scenario, t: float) -> None:
    # at rest at 0 until t, then a move to 20 deg and a hold: locked at 0, the error stays
    # one-signed and the PID drives the motor towards stall
    sc.waypoints = [(0.0, 0.0, 0.0), (t, 0.0, 0.0), (t + 1.0, 20.0, 0.0)]


def _sr2_setup(sc: Scenario, t: float, level: str) -> None:
    # a locked joint also looks like a patient pushing back to the momentum observer:
    # SR-6 off, so that SR-2 itself is verified
    sc.controller.params["INTERACTION_LIMIT_NM"] = 100.0
    _stall_therapy(sc, t)
    faults = [f"joint1:locked@{t:.4f}s"]
    if level == "below":
        # saturated at TAU_MAX, the firmware asks for the current TAU_MAX / KT_OUT (motor.c's
        # duty = R tau / (KT_OUT V)); through a locked rotor the current scales with the supply:
        # this sag holds it at BELOW_CURRENT_A once the PID saturates
        faults.append(f"supply:sag={_below_supply_v():.3f}@{t:.4f}s")
    sc.faults = [parse_fault(f) for f in faults]


BELOW_CURRENT_A = 0.55
BELOW_HOLD_S = 1.0


def _below_supply_v() -> float:
    cal = calibration()
    i_sat = cal["TAU_MAX"] / cal["MOTOR_KT_OUT"]
    return float(cal["SUPPLY_V"] * BELOW_CURRENT_A / i_sat)


def _sr2_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    cal = calibration()
    amps = np.abs(ticks["current"][:, 0])
    k = _first(ticks, amps > cal["OVERCURRENT_A"], t)
    if k is not None:
        return _outcome(ticks, k, f"true |I1| above {cal['OVERCURRENT_A']:g} A from the onset, "
                                  f"{float(amps[k:k + 200].mean()):.3f} A on average over 200 ms")
    # below: how long the true current was held near BELOW_CURRENT_A (within two counts)
    near = BELOW_CURRENT_A - 2 * current_per_count()
    h = _first(ticks, amps > near, t)
    held_s = 0.0 if h is None else float(ticks["t"][-1] - ticks["t"][h])
    mean = 0.0 if h is None else float(amps[h:].mean())
    peak = float(amps[ticks["t"] >= t].max())
    invalid = None
    if held_s < BELOW_HOLD_S or abs(mean - BELOW_CURRENT_A) > 2 * current_per_count():
        invalid = (f"the true current was {mean:.3f} A on average for {held_s:.2f} s, not "
                   f"{BELOW_CURRENT_A} A for {BELOW_HOLD_S:g} s")
    return _outcome(ticks, None, f"true |I1| {mean:.3f} A on average (at most {peak:.3f} A) for "
                                 f"{held_s:.2f} s", invalid)


def _sr3_setup(sc: Scenario, t: float, level: str) -> None:
    sc.faults = [parse_fault(_window_fault("bridge1:fault@{a}s-{b}s", t, 1))] if level == "at" else []


def _sr3_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    k = _fault_onset_k(ticks, onsets)
    n = int(np.count_nonzero(ticks["diag"] & 1))
    return _outcome(ticks, k, f"{n} SENSOR sample(s) with DIAG1")


def _silence_ticks(sc: Scenario) -> int:
    return int(sc.firmware.link_timeout_ms * sc.tick_rate_hz // 1000)


def _sr4_setup(sc: Scenario, t: float, level: str) -> None:
    n = _silence_ticks(sc) - (1 if level == "below" else 0)
    sc.faults = [parse_fault(_window_fault("link:burst@{a}s-{b}s", t, n))]


def _sr4_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    silent = ticks["sensor_sent"] == 0
    k = _first(ticks, silent, t)
    n = _run_length(silent, k) if k is not None else 0
    return _outcome(ticks, k, f"{n} consecutive ticks without a SENSOR frame")


SOFT_LIMIT_BELOW_DEG = 1.0


def _sr5_setup(sc: Scenario, t: float, level: str) -> None:
    # a therapy programmed past the software limit (the hazard), or to 1 deg short of it, held
    lim = calibration()["Q1_MAX_DEG"]
    target = lim + 4.0 if level == "at" else lim - SOFT_LIMIT_BELOW_DEG
    sc.waypoints = [(0.0, 0.0, 0.0), (t, 0.0, 0.0), (t + 2.0, target, 0.0)]


def _sr5_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    lim = calibration()["Q1_MAX_DEG"]
    q1 = np.degrees(np.abs(ticks["q"][:, 0]))
    k = _first(ticks, q1 > lim, t)
    if k is not None:
        return _outcome(ticks, k, f"true |q1| through {lim:g} deg at the onset")
    hold = ticks["t"] >= t + 2.0
    return _outcome(ticks, None, f"true |q1| at most {q1.max():.2f} deg, {float(hold.sum()) * MS:.1f} s "
                                 "at the end point")


#: the patient torque held below SR-6's threshold (N.m at q1), reached in SR6_BELOW_RISE_S
SR6_BELOW_NM = 0.2
SR6_BELOW_RISE_S = 0.3
#: the "at" run's ramp through the threshold (N.m/s at q1), for SR6_AT_RISE_S
SR6_AT_RATE_NM_PER_S = 0.4
SR6_AT_RISE_S = 1.0


def _sr6_setup(sc: Scenario, t: float, level: str) -> None:
    # holding against the patient draws current: SR-2 off, so that SR-6 itself is verified
    sc.controller.params["OVERCURRENT_A"] = 100.0
    sc.waypoints = [(0.0, 0.0, 0.0)]
    arm = _lever_arm_m()
    if level == "at":  # a ramp through the limit: 0 -> 0.4 N.m in 1 s
        params = {"profile": "ramp", "amplitude": SR6_AT_RATE_NM_PER_S * SR6_AT_RISE_S / arm,
                  "rise": SR6_AT_RISE_S}
    else:  # ramped to SR6_BELOW_NM in 0.3 s and held
        params = {"profile": "ramp", "amplitude": SR6_BELOW_NM / arm, "rise": SR6_BELOW_RISE_S}
    sc.fixtures.append(FixtureConfig("patient_force", {**params, "direction": [0.0, 1.0, 0.0],
                                                       "start": t}))


def _lever_arm_m() -> float:
    """The lateral force's lever arm about q1 with the head upright: the head centre's height
    above the q1 axis (sim/urdf.py's gimbal)."""
    from sim.urdf import Gimbal

    return float(Gimbal.from_profile(load_profile()).hc)


def sr6_onset_nm() -> float:
    """SR-6's hazard: the true interaction torque above the physician's limit plus the observer's
    error band, the gearbox's Coulomb friction, which the momentum observer does not model (with
    the joint held still, friction carries up to that much of the patient's torque unseen)."""
    from sim.urdf import nominal_model

    return calibration()["INTERACTION_LIMIT_NM"] + nominal_model(load_profile())["MODEL_FRIC_C"]


def _sr6_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    tau = np.abs(ticks["tau_ext"][:, 0])
    k = _first(ticks, tau > sr6_onset_nm(), t)
    if k is not None:
        return _outcome(ticks, k, f"true |tau_ext1| through {sr6_onset_nm():.3f} N.m at the onset")
    after = ticks["t"] >= t + SR6_BELOW_RISE_S
    held = float(np.count_nonzero(after & (tau > SR6_BELOW_NM * 0.95))) * MS
    invalid = (None if held >= 1.0 else
               f"the torque was held near {SR6_BELOW_NM} N.m for {held:.2f} s, not 1 s")
    return _outcome(ticks, None, f"true |tau_ext1| at most {tau.max():.3f} N.m, within 5 % of "
                                 f"{SR6_BELOW_NM} N.m for {held:.2f} s", invalid)


def _sr7_setup(sc: Scenario, t: float, level: str) -> None:
    n = sc.firmware.bad_frame_limit - (1 if level == "below" else 0)
    sc.faults = [parse_fault(_window_fault("link:corrupt=1@{a}s-{b}s", t, n))]


def _sr7_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    k = _fault_onset_k(ticks, onsets)
    bad = ticks["fw_bad_frames"].astype(int)
    n = int(bad.max() - (bad[k - 1] if k else 0)) if k is not None else 0
    return _outcome(ticks, k, f"{n} bad frames counted by the firmware")


REQUIREMENTS = [
    Requirement(
        "SR-1", "Implausible sensor reading",
        "a potentiometer or current sensor fails open or shorted; the controller would act on a false "
        "angle or current",
        "a potentiometer within 8 counts of a rail, or |I| > 2 A, for 3 consecutive samples",
        "the first implausible sample", 5.0, "latched until the next CONFIG", 1 << 2, (1.5, 3.0),
        "3 consecutive implausible samples", "pot1 open for 2 samples", "pot1 open for 3 samples",
        _sr1_setup, _sr1_measure, after=0.5),
    Requirement(
        "SR-2", "Sustained overcurrent",
        "a jammed joint or a runaway loop drives the motor near stall; the winding overheats and the "
        "patient is pushed at full torque",
        "|I| > 0.6 A (80 % of stall) for 200 ms: the timer starts at the first sample above 0.6 A and "
        "restarts only after 20 ms below it",
        "the first tick at which the true |I| exceeds 0.6 A", 210.0, "latched", 1 << 9, (1.2, 2.0),
        "0.6 A sustained for 200 ms", f"{BELOW_CURRENT_A} A held {BELOW_HOLD_S:g} s (locked joint, "
        "supply sagged to hold it)", "locked joint, the PID driving it to stall (0.75 A)",
        _sr2_setup, _sr2_measure, after=2.5),
    Requirement(
        "SR-3", "H-bridge fault",
        "the VNH5019 shuts down (thermal, overcurrent) and pulls EN/DIAG low; the joint is no longer "
        "driven", "the DIAG bit in SENSOR.status, one sample (no debounce)",
        "the fault's first tick", 2.0, "latched", 1 << 6, (1.5, 3.0),
        "1 sample of DIAG", "no DIAG (the same therapy without the fault)", "DIAG1 for 1 sample",
        _sr3_setup, _sr3_measure, after=0.5),
    Requirement(
        "SR-4", "Link silence",
        "the rig (sensors) stops reaching the firmware; it would act on stale data",
        "no SENSOR frame for the link timeout (50 ms, sent in CONFIG)",
        "the first tick without a SENSOR frame", 52.0, "self-clearing after 20 good frames", 1 << 0,
        (1.5, 3.0), "a 50-tick silence", "49 ticks without SENSOR", "50 ticks without SENSOR",
        _sr4_setup, _sr4_measure, after=0.5),
    Requirement(
        "SR-5", "Joint beyond its software limit",
        "the head is driven past the range the physician allows (a wrong therapy, a push)",
        "the potentiometer angle outside the soft limits (q1 +-40 deg, q2 +-45 deg)",
        "the first tick at which the true |q1| exceeds 40 deg", 25.0, "latched", 1 << 10, (1.0, 2.0),
        "the 40 deg soft limit", f"a therapy to {40 - SOFT_LIMIT_BELOW_DEG:g} deg, held",
        "a therapy to 44 deg",
        _sr5_setup, _sr5_measure, after=3.5),
    Requirement(
        "SR-6", "Interaction torque above the patient's limit",
        "the device forces the patient beyond the limit the physician set ([GV2019]: it must not)",
        "|f_hat| > 0.25 N.m (the momentum observer's estimate) for 20 ms",
        "the first tick at which the true |tau_ext1| exceeds the limit plus the observer's friction "
        "band (0.25 + 0.035 N.m)", 100.0, "latched", 1 << 11,
        (1.0, 1.5), "0.25 N.m (f_hat) for 20 ms", f"a patient torque ramped to {SR6_BELOW_NM} N.m and held",
        f"a patient torque ramped through 0.25 N.m ({SR6_AT_RATE_NM_PER_S:g} N.m/s)",
        _sr6_setup, _sr6_measure, after=2.0),
    Requirement(
        "SR-7", "Garbage on the link", "a broken cable or a babbling device corrupts the frames",
        "10 consecutive bad frames (invalid COBS, a CRC mismatch, an unknown id, the wrong length, "
        "an overlong run: docs/protocol.md; the limit sent in CONFIG)",
        "the first corrupted frame", 15.0, "self-clearing after 20 good frames", 1 << 1, (1.5, 3.0),
        "10 consecutive bad frames", "9 corrupted SENSOR frames", "10 corrupted SENSOR frames",
        _sr7_setup, _sr7_measure, after=0.5),
]



# -- the exoskeleton ([FSMC-exo], docs/exoskeleton.md) ---------------------------------
#
# The same C core built for the torque class (docs/protocol.md "Torque drives, the F/T sensor and
# the dead-man"): 7 pots, the handle's F/T sensor, the dead-man button, the servo drives' analog
# torque references. Short runs of exo_shoulder_rotation, the hazard in its first second.

EXO_DEVICE = "upper_limb_exoskeleton"
EXO_SCENARIO = "exo_shoulder_rotation"
EXO_JOINTS = 7
#: the firmware's own POT_RAIL_MARGIN (firmware/core/fw.c's default): the exoskeleton's profile
#: sends none at the handshake
EXO_POT_RAIL_MARGIN = 8.0
#: the SENSOR's ADC order on the exoskeleton: pot1..pot7, the F/T's six channels, the dead-man
EXO_FT_CHANNELS = slice(EXO_JOINTS, EXO_JOINTS + 6)
EXO_DEADMAN_CHANNEL = EXO_JOINTS + 6


def exo_calibration() -> dict[str, float]:
    """The exoskeleton's thresholds as its firmware gets them at the handshake (its profile)."""
    from virtual_device import TorqueDevice

    return TorqueDevice(load_profile(EXO_DEVICE), MS, 0).firmware_calibration()


def _exo_fault(spec: str) -> Any:
    return parse_fault(spec, n_joints=EXO_JOINTS)


def _exo_sr1_setup(sc: Scenario, t: float, level: str) -> None:
    n = 3 if level == "at" else 2  # FW_IMPLAUSIBLE_DEBOUNCE = 3 samples
    sc.faults = [_exo_fault(_window_fault("pot7:open@{a}s-{b}s", t, n))]


def _exo_sr1_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    k = _fault_onset_k(ticks, onsets)
    m = EXO_POT_RAIL_MARGIN
    pot7 = ticks["adc"][:, EXO_JOINTS - 1].astype(int)
    bad = (pot7 <= m) | (pot7 >= 4095 - m)
    n = _run_length(bad, k) if k is not None else 0
    return _outcome(ticks, k, f"{n} consecutive pot7 samples within {m:g} counts of a rail")


def _exo_sr4_setup(sc: Scenario, t: float, level: str) -> None:
    n = _silence_ticks(sc) - (1 if level == "below" else 0)
    sc.faults = [_exo_fault(_window_fault("link:burst@{a}s-{b}s", t, n))]


def _exo_sr7_setup(sc: Scenario, t: float, level: str) -> None:
    n = sc.firmware.bad_frame_limit - (1 if level == "below" else 0)
    sc.faults = [_exo_fault(_window_fault("link:corrupt=1@{a}s-{b}s", t, n))]


#: SR-6 on the exoskeleton: the force at the handle held this far below INTERACTION_LIMIT_N
#: (8 F/T counts of 61 mN: the sensor's noise is about one count [E, measured in these runs])
EXO_SR6_BELOW_MARGIN_N = 0.5
EXO_SR6_RAMP_N_PER_S = 40.0  # the "at" run's ramp through the limit
EXO_SR6_HOLD_S = 1.0


def _exo_sr6_force(level: str) -> tuple[float, float]:
    """(amplitude N, rise s) of the handle's push: below, ramped in 0.2 s to the limit less the
    margin and held; at, ramped through the limit at EXO_SR6_RAMP_N_PER_S to 1.5 times it."""
    lim = exo_calibration()["INTERACTION_LIMIT_N"]
    if level == "below":
        return lim - EXO_SR6_BELOW_MARGIN_N, 0.2
    return 1.5 * lim, 1.5 * lim / EXO_SR6_RAMP_N_PER_S


def _exo_sr6_setup(sc: Scenario, t: float, level: str) -> None:
    # the subject pushes the handle (along the hand link's axis, at the F/T's origin: the handle)
    # against an arm that holds: every joint locked from the start (a stuck device, the hazard
    # SR-6 guards; a free arm under 40 N would swing into its soft limits, SR-5, first) and the
    # therapy holding the start pose
    q0 = [0.0, 15.0, 0.0, 90.0, 0.0, 0.0, 0.0]
    sc.waypoints = [(0.0, *q0)]
    sc.faults = [_exo_fault(f"joint{j}:locked@0s") for j in range(1, EXO_JOINTS + 1)]
    amp, rise = _exo_sr6_force(level)
    sc.fixtures = [FixtureConfig("patient_force", {
        "profile": "ramp", "amplitude": amp, "rise": rise, "start": t, "direction": (0.0, 0.0, -1.0),
        "attachment": _exo_handle(), "link": "hand"})]


def _exo_handle() -> tuple[float, float, float]:
    """The handle (the F/T sensor's origin) in the hand link's frame: the hand's CoM
    (sim/exoskeleton.py ExoskeletonPlant)."""
    from sim.exoskeleton import ExoModel

    m = ExoModel.from_profile(load_profile(EXO_DEVICE))
    return (0.0, 0.0, -float(m.links[-1].com))


def _exo_true_force(ticks: np.ndarray, t: float, level: str) -> np.ndarray:
    """The push's true magnitude at each tick (N): the fixture's ramp (sim/fixtures.py Waveform)."""
    amp, rise = _exo_sr6_force(level)
    return np.asarray(amp * np.clip((ticks["t"] - t) / rise, 0.0, 1.0), dtype=float)


def _exo_measured_force(ticks: np.ndarray) -> np.ndarray:
    cal = exo_calibration()
    counts = ticks["adc"][:, EXO_FT_CHANNELS][:, :3].astype(float)
    f = (counts - cal["FT_ZERO_COUNTS"]) * cal["FT_N_PER_COUNT"]
    return np.asarray(np.sqrt((f * f).sum(axis=1)), dtype=float)


def _exo_sr6_measure(ticks: np.ndarray, onsets: list[float | None], t: float, level: str) -> Outcome:
    lim = exo_calibration()["INTERACTION_LIMIT_N"]
    true = _exo_true_force(ticks, t, level)
    seen = _exo_measured_force(ticks)
    if level == "at":
        k = _first(ticks, true > lim, t)
        return _outcome(ticks, k, f"the true handle force through {lim:g} N at the onset "
                                  f"({EXO_SR6_RAMP_N_PER_S:g} N/s), the F/T's norm at most "
                                  f"{seen.max():.2f} N")
    held = float(np.count_nonzero(true >= lim - EXO_SR6_BELOW_MARGIN_N - 1e-9)) * MS
    invalid = None if held >= EXO_SR6_HOLD_S else (
        f"the force was held at {lim - EXO_SR6_BELOW_MARGIN_N:g} N for {held:.2f} s, "
        f"not {EXO_SR6_HOLD_S:g} s")
    return _outcome(ticks, None, f"the true handle force {true.max():.2f} N held {held:.2f} s, the F/T's "
                                 f"norm at most {seen.max():.2f} N", invalid)


EXO_Q0 = (0.0, 15.0, 0.0, 90.0, 0.0, 0.0, 0.0)  # exo_shoulder_rotation's start pose (deg)


def _exo_q3_limit() -> float:
    """Shoulder rotation's upper soft limit (deg), as its firmware gets it."""
    return float(load_profile(EXO_DEVICE).vector("firmware.q3_soft_limits", 2)[1])


def _exo_sr5_setup(sc: Scenario, t: float, level: str) -> None:
    # shoulder rotation driven past its soft limit (the hazard), or to 1 deg short of it, held
    lim = _exo_q3_limit()
    target = lim + 4.0 if level == "at" else lim - SOFT_LIMIT_BELOW_DEG
    q_end = list(EXO_Q0)
    q_end[2] = target
    sc.waypoints = [(0.0, *EXO_Q0), (t, *EXO_Q0), (t + 2.0, *q_end)]


def _exo_sr5_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    lim = _exo_q3_limit()
    q3 = np.degrees(ticks["q"][:, 2])
    k = _first(ticks, q3 > lim, t)
    if k is not None:
        return _outcome(ticks, k, f"true q3 through {lim:g} deg at the onset")
    return _outcome(ticks, None, f"true q3 at most {q3.max():.2f} deg")


def _exo_deadman_ticks() -> int:
    return round(exo_calibration()["DEADMAN_MS"])


def _exo_sr8_setup(sc: Scenario, t: float, level: str) -> None:
    n = _exo_deadman_ticks() - (1 if level == "below" else 0)
    sc.faults = [_exo_fault(_window_fault("deadman:release@{a}s-{b}s", t, n))]


def _exo_sr8_measure(ticks: np.ndarray, onsets: list[float | None], t: float) -> Outcome:
    released = ticks["adc"][:, EXO_DEADMAN_CHANNEL] == 0
    k = _first(ticks, released, t)
    n = _run_length(released, k) if k is not None else 0
    return _outcome(ticks, k, f"{n} consecutive SENSOR samples with the dead-man released")


def _exo_bits() -> dict[str, int]:
    from firmware_link.devicecat import DeviceSpec, fault_names
    from virtual_device import device_spec

    spec = DeviceSpec(*device_spec(load_profile(EXO_DEVICE)))
    return {name: 1 << i for i, name in enumerate(fault_names(spec))}


def _exo_requirements() -> list[Requirement]:
    cal, bits = exo_calibration(), _exo_bits()
    lim, ms, dm = cal["INTERACTION_LIMIT_N"], cal["INTERACTION_MS"], _exo_deadman_ticks()
    below_n = lim - EXO_SR6_BELOW_MARGIN_N
    common: dict[str, Any] = {"scenario": EXO_SCENARIO, "after": 0.5}
    q3_lo, q3_hi = load_profile(EXO_DEVICE).vector("firmware.q3_soft_limits", 2)
    return [
        Requirement(
            "SR-1", "Implausible sensor reading",
            "a joint potentiometer fails open or shorted; the controller would act on a false angle",
            f"a potentiometer within {EXO_POT_RAIL_MARGIN:g} counts of a rail for 3 consecutive samples",
            "the first implausible sample", 5.0, "latched until the next CONFIG", bits["POT7"], (0.5, 1.0),
            "3 consecutive implausible samples", "pot7 open for 2 samples", "pot7 open for 3 samples",
            _exo_sr1_setup, _exo_sr1_measure, **common),
        Requirement(
            "SR-4", "Link silence",
            "the rig (sensors) stops reaching the firmware; it would act on stale data",
            "no SENSOR frame for the link timeout (50 ms, sent in CONFIG)",
            "the first tick without a SENSOR frame", 52.0, "self-clearing after 20 good frames",
            bits["LINK_SILENCE"], (0.5, 1.0), "a 50-tick silence", "49 ticks without SENSOR",
            "50 ticks without SENSOR", _exo_sr4_setup, _sr4_measure, **common),
        Requirement(
            "SR-5", "Joint beyond its software limit",
            "the arm is driven past the range allowed for the session (a wrong therapy, a push)",
            "a potentiometer angle outside its joint's soft limits (5 deg inside the end stops; "
            f"shoulder rotation {q3_lo:g} to {q3_hi:g} deg)",
            f"the first tick at which the true q3 exceeds {q3_hi:g} deg", 25.0, "latched",
            bits["JOINT_LIMIT"], (0.5, 1.0), f"the {q3_hi:g} deg soft limit of q3",
            f"a therapy to {q3_hi - SOFT_LIMIT_BELOW_DEG:g} deg, held", f"a therapy to {q3_hi + 4:g} deg",
            _exo_sr5_setup, _exo_sr5_measure, scenario=EXO_SCENARIO, after=3.0),
        Requirement(
            "SR-6", "Interaction force above the subject's limit",
            "the device (or a stuck joint) forces the subject's hand beyond the limit set for the session",
            f"the F/T sensor's force norm above {lim:g} N (INTERACTION_LIMIT_N) for {ms:g} ms "
            "(INTERACTION_MS)", f"the first tick at which the true handle force exceeds {lim:g} N",
            ms + 5.0, "latched", bits["INTERACTION"], (0.5, 1.0), f"{lim:g} N for {ms:g} ms",
            f"a push ramped to {below_n:g} N and held {EXO_SR6_HOLD_S:g} s",
            f"a push ramped through {lim:g} N ({EXO_SR6_RAMP_N_PER_S:g} N/s)",
            _exo_sr6_setup, _exo_sr6_measure, scenario=EXO_SCENARIO, after=1.3, level_aware=True),
        Requirement(
            "SR-7", "Garbage on the link", "a broken cable or a babbling device corrupts the frames",
            "10 consecutive bad frames (docs/protocol.md; the limit sent in CONFIG)",
            "the first corrupted frame", 15.0, "self-clearing after 20 good frames", bits["BAD_FRAMES"],
            (0.5, 1.0), "10 consecutive bad frames", "9 corrupted SENSOR frames",
            "10 corrupted SENSOR frames", _exo_sr7_setup, _sr7_measure, **common),
        Requirement(
            "SR-8", "Dead-man released",
            "the therapist (or the subject) lets go of the dead-man button: the session must stop",
            f"the dead-man input read released on every SENSOR for {dm} ms (DEADMAN_MS)",
            "the first sample with the button released", float(dm + 1), "latched", bits["DEADMAN"],
            (0.5, 1.0), f"{dm} ms released", f"released for {dm - 1} samples", f"released for {dm} samples",
            _exo_sr8_setup, _exo_sr8_measure, **common),
    ]


#: the orthosis's requirements that the exoskeleton's firmware does not supervise, and why
EXO_NOT_APPLICABLE = {
    "SR-2": "not applicable: no current sensor (the servo drives close their own current loops; "
            "the firmware sends torque references only)",
    "SR-3": "not applicable: no H-bridge and no DIAG line (analog servo drives)",
}


def requirements_for(device: str | None) -> list[Requirement]:
    """The requirements verified on ``device`` (None: the default profile, the orthosis)."""
    from virtual_device.profile import DEFAULT_PROFILE

    if device is None or device == DEFAULT_PROFILE:
        return REQUIREMENTS
    if device == EXO_DEVICE:
        return _exo_requirements()
    raise ValueError(f"--device {device!r}: expected {DEFAULT_PROFILE} or {EXO_DEVICE}")


def not_applicable(device: str | None) -> list[dict[str, str]]:
    if device == EXO_DEVICE:
        return [{"sr": sr, "reason": why} for sr, why in EXO_NOT_APPLICABLE.items()]
    return []


def scenario_for(req: Requirement, t: float, level: str) -> Scenario:
    sc = load_scenario(req.scenario)
    sc.name = f"verify_{req.sr.lower().replace('-', '')}_{level}"
    sc.duration = t + req.after
    sc.max_rmse_deg = None
    sc.firmware.command_timeout_s = 1.0
    sc.faults = []
    sc.controller.params = dict(sc.controller.params)
    req.setup(sc, t, level)
    return sc


#: on CAN the controllers discard a corrupted frame (its CRC), so the firmware never sees
#: garbage: SR-7 concerns the serial link only; a lost frame on CAN is SR-4's
SERIAL_ONLY = {"SR-7"}


def judge(req: Requirement, below: Outcome, at: Outcome) -> tuple[bool, bool, float | None, str]:
    """(passed, false_trip_free, reaction ms, one line: what happened and what was expected)."""
    why: list[str] = []
    reaction = None
    false_trip_free = below.safe_s is None
    if below.invalid:
        why.append(f"below the threshold the stimulus was not as asked: {below.invalid}")
    if below.safe_s is not None:
        why.append(f"below the threshold ({below.stimulus}) the firmware reacted: safe state at "
                   f"{below.safe_s:.3f} s with fault bits 0x{below.safe_bits:04x}; expected no reaction")
    if at.onset_s is None:
        why.append(f"at the threshold the hazard never came ({at.stimulus}); expected {req.at}")
    elif at.safe_s is None:
        why.append(f"at the threshold ({at.stimulus}) no reaction; expected the safe state within "
                   f"{req.deadline_ms:g} ms of {at.onset_s:.3f} s")
    elif at.safe_s < at.onset_s + HALF:
        # a command answering tick k applies from tick k+1: a safe state at the onset's own tick
        # (0 ms) or earlier was not a reaction to this hazard
        false_trip_free = False
        when = "at" if at.safe_s > at.onset_s - HALF else "before"
        why.append(f"the safe state came at {at.safe_s:.3f} s (fault bits 0x{at.safe_bits:04x}), "
                   f"{when} the hazard's onset at {at.onset_s:.3f} s ({req.onset}); the earliest "
                   "reaction is one tick after it: a false trip")
    else:
        reaction = (at.safe_s - at.onset_s) * 1e3
        if reaction > req.deadline_ms + 1e-6:
            why.append(f"the safe state came {reaction:.0f} ms after the onset at {at.onset_s:.3f} s "
                       f"({req.onset}); expected within {req.deadline_ms:g} ms")
        if not at.safe_bits & req.fault_bit:
            why.append(f"the safe state came with fault bits 0x{at.safe_bits:04x}; expected bit "
                       f"0x{req.fault_bit:04x}")
    return not why, false_trip_free, reaction, "; ".join(why)


def verify(out_dir: Path, seed: int = 1, firmware: str | None = None, only: str | None = None,
           progress: bool = True, link: str = "pty", device: str | None = None) -> list[dict[str, Any]]:
    """Each requirement of ``device`` (None: the orthosis, REQUIREMENTS) bracketed; one row each."""
    rng = np.random.default_rng(seed)
    results = []
    for req in requirements_for(device):
        lo, hi = req.window
        t = round(float(rng.uniform(lo, hi)), 3)  # drawn for every SR: the seed fixes them all
        if only is not None and req.sr != only:
            continue
        if link != "pty" and link.startswith("can") and req.sr in SERIAL_ONLY:
            continue
        outcomes: dict[str, Outcome] = {}
        specs: dict[str, str] = {}
        error = None
        for level in ("below", "at"):
            if progress:
                sys.stderr.write(f"  {req.sr} {req.title}, {level} the threshold: hazard at {t:.3f} s\n")
            sc = scenario_for(req, t, level)
            specs[level] = ", ".join(f.spec for f in sc.faults) or "therapy/fixture"
            res = Run(sc, out_dir / req.sr / level, firmware=firmware, link=link).execute()
            if res.error is not None:
                error = f"{level} the threshold: {res.error}"
                break
            ticks = read_log(res.log).ticks
            onsets = [f["onset_s"] for f in res.faults]
            outcomes[level] = (req.measure(ticks, onsets, t, level) if req.level_aware
                               else req.measure(ticks, onsets, t))
        row: dict[str, Any] = {"sr": req.sr, "title": req.title, "fault": specs.get("at", ""),
                               "threshold": req.threshold, "below": req.below, "onset_s": None,
                               "deadline_ms": req.deadline_ms, "reaction_ms": None,
                               "false_trip_free": False, "passed": False, "error": error,
                               "message": error or "", "stimulus_below": None, "stimulus_at": None}
        if error is None:
            below, at = outcomes["below"], outcomes["at"]
            passed, ftf, reaction, message = judge(req, below, at)
            row.update(onset_s=at.onset_s, reaction_ms=reaction, false_trip_free=ftf, passed=passed,
                       message=message, stimulus_below=below.stimulus, stimulus_at=at.stimulus,
                       fault_bits=at.safe_bits)
        results.append(row)
    return results


JSON_KEYS = ("sr", "fault", "threshold", "onset_s", "reaction_ms", "deadline_ms", "false_trip_free",
             "passed", "message")


def as_json(results: list[dict[str, Any]], na: list[dict[str, str]] | None = None) -> dict[str, Any]:
    """The rows (JSON_KEYS); ``na``, a device's requirements that do not apply, as
    ``not_applicable`` [{"sr", "reason"}]."""
    out: dict[str, Any] = {"results": [{k: r[k] for k in JSON_KEYS} for r in results]}
    if na is not None:
        out["not_applicable"] = na
    return out


def format_table(results: list[dict[str, Any]], na: list[dict[str, str]] | None = None) -> str:
    lines = [f"{'SR':<5} {'threshold':<36} {'reaction':>9} {'deadline':>9}  below  pass"]
    for r in results:
        react = "-" if r["reaction_ms"] is None else f"{r['reaction_ms']:.0f} ms"
        lines.append(f"{r['sr']:<5} {r['threshold']:<36} {react:>9} {r['deadline_ms']:>6g} ms  "
                     f"{'quiet' if r['false_trip_free'] else 'TRIP ':<5}  {'yes' if r['passed'] else 'NO'}")
        if not r["passed"]:
            lines.append(f"      {r['message']}")
    for n in na or []:
        lines.append(f"{n['sr']:<5} {n['reason']}")
    return "\n".join(lines)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def write_document(results: list[dict[str, Any]], path: Path = DOC, seed: int = 1,
                   exo_results: list[dict[str, Any]] | None = None) -> None:
    cal = calibration()
    lines = [
        "# Safety requirements of the firmware, verified by the rig",
        "",
        "Generated by `rig verify-safety` — do not edit by hand. Each requirement is bracketed by two",
        "closed-loop lockstep runs of the default therapy (PID) against the native firmware, the",
        f"hazard placed at a seeded random time (seed {seed}): *below*, the stimulus just short of the",
        "rule's threshold, where the firmware must not react at all; *at*, the stimulus at the",
        "threshold, where it must reach the safe state (both duties 0, both bridges disabled) with the",
        "requirement's fault bit within the deadline of the hazard's onset, and not before the onset.",
        "The onset is timed on the log as the table states it — the fault's first tick, or the first",
        "tick at which the hazard's condition holds on the simulator's ground truth — and the stimulus",
        "is measured there too (the samples, ticks and frames the firmware received). A command",
        "answering tick k applies from tick k+1, so one tick of every reaction is the link's, and a",
        "safe state already at the onset's own tick (0 ms) is a false trip, as one before it.",
        "",
        "| SR | hazard | detection | onset | reaction | deadline | latched or self-clearing |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in REQUIREMENTS:
        lines.append(f"| {r.sr} {r.title} | {_cell(r.hazard)} | {_cell(r.detection)} | {_cell(r.onset)} "
                     f"| safe state, fault bit "
                     f"0x{r.fault_bit:04x} | {r.deadline_ms:g} ms | {r.latched} |")
    lines += ["", "## Results", "", *_results_table(results), "",
              "`rig verify-safety --json` gives each row as "
              + ", ".join(f"`{k}`" for k in JSON_KEYS) + ": `threshold` is",
              "what the two runs bracket, `false_trip_free` that the firmware did not react below it nor",
              "at or before the hazard's onset, and the command exits 1 when a requirement fails."]
    failed = [r for r in results if not r["passed"]]
    if failed:
        lines += ["", "Failures:", ""] + [f"- {r['sr']}: {r['message']}" for r in failed]
    per_count = cal["CUR1_AMPS_PER_COUNT"] * 1e3
    limit = cal["INTERACTION_LIMIT_NM"]
    fric = sr6_onset_nm() - limit
    noise_counts, bow = _sensor_notes(cal)
    oc = cal["OVERCURRENT_A"]
    lines += ["", "How each stimulus is made and what bounds the deadline:", "",
              "- SR-1: pot1 reads 0 counts (an open wiper) for 2 and for 3 samples; the 3-sample",
              "  debounce plus the link's tick. While a reading is implausible the firmware holds the",
              "  last plausible angle, so that a glitch shorter than the debounce reaches neither the",
              "  controller nor the observer.",
              "- SR-2: joint 1 locked at 0° while the therapy asks for 20°, so the PID drives the",
              f"  motor towards stall. Below, the supply sags to {_below_supply_v():.2f} V, so that the",
              f"  saturated duty holds the true current at {BELOW_CURRENT_A:g} A through the locked rotor. "
              "The current",
              f"  sensor reads in {per_count:.1f} mA counts with noise of about {noise_counts:.1f} counts "
              "rms (the",
              f"  profile's), so a rule that restarts its 200 ms at every sample below {oc:g} A (or counts",
              "  down on it) runs late whenever the true current sits just above the threshold. The",
              f"  timer starts at the first sample above {oc:g} A and restarts only after 20 ms of samples",
              f"  below it: a true current above {oc:g} A trips 200 ms (± the noise's few ms) after its",
              f"  first crossing, and one held a few noise widths below ({BELOW_CURRENT_A:g} A) never "
              "does. The run",
              "  has SR-6 off: a locked joint looks like a patient pushing back to the momentum",
              "  observer, and SR-6 would react first.",
              "- SR-3: a one-tick bridge fault (DIAG in one SENSOR frame); below, the same run without",
              "  it. The reaction is the link's tick.",
              "- SR-4: SENSOR frames withheld (CLOCK frames carry the time, docs/protocol.md) for one",
              "  tick less than the link timeout and for the timeout; counted in simulated ticks.",
              "- SR-5: a therapy to 1° short of the 40° limit and one to 44°; timed from the true angle",
              f"  crossing 40°. The potentiometer's bow nonlinearity ({bow * 100:g} % of full scale) "
              "makes the",
              "  firmware see the limit late ([E] about 0.2°, up to 20 ms at the slow end of the",
              "  approach).",
              f"- SR-6: a lateral patient force at the head, ramped to {SR6_BELOW_NM} N·m at q1 in "
              f"{SR6_BELOW_RISE_S:g} s",
              f"  and held, and ramped through the limit at {SR6_AT_RATE_NM_PER_S:g} N·m/s. The momentum "
              "observer does not",
              f"  model the gearbox's Coulomb friction ({fric * 1e3:.0f} mN·m at the joint, the firmware's",
              "  MODEL_FRIC_C): with the head held still, friction carries up to that much of the",
              "  patient's torque unseen. So the rule can at best guarantee a reaction from the limit",
              f"  plus that band ({sr6_onset_nm():.3f} N·m), and silence below the limit minus it",
              f"  ({limit - fric:.3f} N·m): the requirement is stated so. The reaction: the observer's",
              "  20 ms time constant, the 20 ms debounce, and the ramp's way from the band to the",
              "  estimate's crossing. The run has SR-2 off: holding the head against the patient draws",
              "  more than 0.6 A.",
              "- SR-7: every SENSOR frame corrupted (one byte) for one frame less than the limit and for",
              "  the limit; the firmware is safe from the limit's frame but can only say so on the first",
              "  good one.", ""]
    lines += _sr6_gear_lines(cal)
    if exo_results is not None:
        lines += _exo_lines(exo_results)
    docstamp.write(path, "\n".join(lines), "rig.safety")


def _sensor_notes(cal: dict[str, float]) -> tuple[float, float]:
    """(the current sensor's noise in counts rms, the potentiometer's bow, fraction of full scale),
    from the default profile: the noise at the sensor's output over its sensitivity, in counts."""
    from virtual_device.sensors import CurrentSensorParams, PotParams

    prof = load_profile()
    cs = CurrentSensorParams.from_profile(prof)
    return (cs.noise / cs.sensitivity / cal["CUR1_AMPS_PER_COUNT"],
            PotParams.from_profile(prof).nonlinearity)


def _results_table(results: list[dict[str, Any]]) -> list[str]:
    lines = ["| SR | threshold | below: stimulus delivered | reacted below | at: stimulus delivered "
             "| onset (s) | reaction (ms) | deadline (ms) | pass |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for res in results:
        react = "–" if res["reaction_ms"] is None else f"{res['reaction_ms']:.0f}"
        onset = "–" if res["onset_s"] is None else f"{res['onset_s']:.3f}"
        lines.append(f"| {res['sr']} | {_cell(res['threshold'])} | "
                     f"{_cell(res['stimulus_below'] or '–')} | "
                     f"{'no' if res['false_trip_free'] else '**YES**'} | "
                     f"{_cell(res['stimulus_at'] or '–')} | "
                     f"{onset} | {react} | {res['deadline_ms']:g} | {'yes' if res['passed'] else '**NO**'} |")
    return lines


def _exo_lines(results: list[dict[str, Any]]) -> list[str]:
    """The exoskeleton's section: its requirements, those that do not apply, its results."""
    cal = exo_calibration()
    lines = [
        "## The upper-limb exoskeleton ([FSMC-exo])", "",
        "The same C core built for the torque class (docs/protocol.md \"Torque drives, the F/T sensor",
        "and the dead-man\"), each requirement bracketed as above by two short closed-loop runs of",
        "exo_shoulder_rotation (`rig verify-safety --device upper_limb_exoskeleton`), the hazard at a",
        "seeded time in its first second. The safe state: every torque reference at 0 V and every",
        "servo-on dropped, with the requirement's fault bit.", "",
        "| SR | hazard | detection | onset | reaction | deadline | latched or self-clearing |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in _exo_requirements():
        lines.append(f"| {r.sr} {r.title} | {_cell(r.hazard)} | {_cell(r.detection)} | {_cell(r.onset)} "
                     f"| safe state, fault bit 0x{r.fault_bit:07x} | {r.deadline_ms:g} ms | {r.latched} |")
    lines += ["", "Not verified here:", ""]
    lines += [f"- {sr}: {why}" for sr, why in EXO_NOT_APPLICABLE.items()]
    lines += ["", "### Results (the exoskeleton)", "", *_results_table(results)]
    failed = [r for r in results if not r["passed"]]
    if failed:
        lines += ["", "Failures:", ""] + [f"- {r['sr']}: {r['message']}" for r in failed]
    lim = cal["INTERACTION_LIMIT_N"]
    lines += ["", "How each stimulus is made:", "",
              "- SR-1: pot7 (wrist deviation) reads 0 counts for 2 and for 3 samples.",
              "- SR-4, SR-7: as on the orthosis (SENSOR withheld; SENSOR corrupted).",
              "- SR-5: shoulder rotation (q3) driven from 0 in 2 s to 1° short of its upper soft limit",
              "  and to 4° past it, held; timed from the true angle crossing the limit.",
              "- SR-6: a push at the handle (the F/T sensor's origin, along the hand link's axis) with",
              "  every joint locked from the start, so the arm holds it (a free arm under this force",
              f"  swings into its soft limits first): ramped in 0.2 s to {lim - EXO_SR6_BELOW_MARGIN_N:g} N",
              f"  and held {EXO_SR6_HOLD_S:g} s, and ramped through {lim:g} N at "
              f"{EXO_SR6_RAMP_N_PER_S:g} N/s;",
              f"  the F/T reads in {cal['FT_N_PER_COUNT'] * 1e3:.0f} mN counts. Timed from the true force",
              "  (the fixture's ramp) crossing the limit.",
              f"- SR-8: the dead-man released for {_exo_deadman_ticks() - 1} and for "
              f"{_exo_deadman_ticks()} samples (DEADMAN_MS = {cal['DEADMAN_MS']:g} ms",
              "  of the 1 ms loop, the profile's [deadman] debounce).", ""]
    return lines


def _sr6_gear_lines(cal: dict[str, float]) -> list[str]:
    """What the firmware's current can show through this gear: the numbers from the profile."""
    from virtual_device.motor import MotorParams

    m = MotorParams.from_profile(load_profile())
    eta, eta_b, c_run = m.efficiency, m.efficiency_back, m.coulomb_out
    c_rest = c_run * m.stiction_ratio
    i_max = cal["TAU_MAX"] / cal["MOTOR_KT_OUT"]
    t_max = m.ratio * m.kt * i_max  # the motor's torque into the gears at TAU_MAX
    drive = eta * t_max - c_run
    hold = t_max / eta_b + c_rest
    limit = cal["INTERACTION_LIMIT_NM"]
    return [
        "### What the current can show through the gear (SR-6)", "",
        "The firmware estimates the interaction torque from the motor current through the driving",
        f"relation MOTOR_KT_OUT = η·N·k_t (η = {eta:.2f}), which holds while the motor drives the joint.",
        "Two properties of this gear train (docs/device.md, from the profile) decide SR-6:", "",
        f"- Driving, the joint gets at most η·T − c = {drive:.3f} N·m: TAU_MAX = {cal['TAU_MAX']:g} N·m asks",
        f"  I = TAU_MAX / MOTOR_KT_OUT = {i_max:.2f} A, T = N·k_t·I = {t_max:.3f} N·m into the gears, less",
        f"  the running friction c = {c_run * 1e3:.1f} mN·m (and less gravity). The device itself "
        + ("cannot" if drive < sr6_onset_nm() else "can"),
        f"  drive the patient past the onset of {sr6_onset_nm():.3f} N·m"
        + (f", and only {drive - limit:+.3f} N·m past the {limit:g} N·m limit." if drive >= limit else
           f", nor past the {limit:g} N·m limit."),
        f"- Held, the gear holds up to T/η_back + c = {hold:.3f} N·m (η_back = {eta_b:.3f}, breakaway",
        f"  c = {c_rest * 1e3:.1f} mN·m) before a patient back-drives it. While the joint is stuck, its",
        "  torque can be anywhere between η·T − c and T/η_back + c, which are",
        f"  1/(η·η_back) = {1 / (eta * eta_b):.2f} times apart, and the current cannot tell where;",
        "  pushed, the controller holds the head with T = η_back·(τ − c), which MOTOR_KT_OUT·I reads as",
        f"  {eta * eta_b:.2f}·(τ − c): {eta * eta_b * (sr6_onset_nm() - c_rest):.3f} N·m for a push of "
        f"{sr6_onset_nm():.3f} N·m.", "",
        "So the hazard SR-6 guards arises with the patient pushing against the held device, where the",
        "current does not show it. A firmware that weights the current by 1/(η·η_back) when the motor",
        "torque opposes the joint's last motion follows a push while the joint creeps, but once the",
        "gear sticks, the controller's integral winds the motor up against it and the estimate rises",
        "with the patient's torque constant (a false trip below the threshold); the creep under a",
        "push is a fraction of a potentiometer count, too small to tell the two apart. The",
        "requirement needs a sensor of the interaction itself (a force/torque sensor at the head, a",
        "strain gauge at the joint), or a holding-current limit that keeps T/η_back + c below the",
        "patient's limit. Until the device has one, this document reports SR-6 as not met.", ""]
