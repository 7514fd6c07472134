"""``rig verify-safety``: one closed-loop scenario per safety requirement.

Each requirement (SR) names its hazard, how the firmware detects it, the
reaction (the safe state: both duties 0, both bridges disabled), the
deadline and whether the state latches. The scenario injects the hazard at
a seeded random time, the reaction time is measured from the log — from the
hazard's onset (the fault's first tick, or the first tick at which the
hazard's condition holds on the ground truth) to the first tick at which the
command in force says SAFE with the SR's fault bit — and compared with the
deadline. docs/safety.md is written from the results.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.conditions import parse_condition
from rig.criteria import measure_reaction
from rig.faults import parse_fault
from rig.loop import Run
from rig.recorder import read_log
from rig.scenario import DEFAULT_SCENARIO, FixtureConfig, Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "safety.md"
SAFE = "fw_state == SAFE"


@dataclass(frozen=True)
class Requirement:
    sr: str
    title: str
    hazard: str
    detection: str
    deadline_ms: float
    latched: str
    fault_bit: int
    window: tuple[float, float]  # where the seeded onset time falls (s)
    fault: str  # fault spec, {t} = onset time
    trigger: str | None  # None: the fault's onset; else a ground-truth condition
    tweak: Callable[[Scenario, float], None] | None = None
    after: float = 1.5  # s of run after the onset
    #: the hazard is the condition held without a break: time it from the start of
    #: the last unbroken run of the condition before the reaction
    sustained: bool = False


def _move_beyond_limit(sc: Scenario, t: float) -> None:
    # a therapy programmed past the software limit (the hazard), starting at t
    sc.waypoints = [(0.0, 0.0, 0.0), (t, 0.0, 0.0), (t + 2.0, 44.0, 0.0)]


def _sr6_off(sc: Scenario, t: float) -> None:
    # a locked joint also looks like a patient pushing back to the momentum observer,
    # so SR-6 would react first: switch it off to verify SR-2 itself
    sc.controller.params["INTERACTION_LIMIT_NM"] = 100.0


def _resisting_patient(sc: Scenario, t: float) -> None:
    sc.fixtures.append(FixtureConfig("patient_push", {"stiffness": 150.0, "start": t, "rise": 0.3,
                                                      "hold": 3.0, "fall": 0.1}))


REQUIREMENTS = [
    Requirement("SR-1", "Implausible sensor reading",
                "a potentiometer or current sensor fails open or shorted; the controller would act on "
                "a false angle or current", "a potentiometer within 8 counts of a rail, or |I| > 2 A, "
                "for 3 consecutive samples", 5.0, "latched until the next CONFIG", 1 << 2, (1.5, 3.0),
                "pot1:open@{t}s", None),
    Requirement("SR-2", "Sustained overcurrent",
                "a jammed joint or a runaway loop drives the motor near stall; the winding overheats "
                "and the patient is pushed at full torque", "|I| > 0.6 A (80 % of stall) for 200 ms",
                210.0, "latched", 1 << 9, (1.2, 2.0), "joint1:locked@{t}s", "|current1| > 0.63A",
                _sr6_off, after=2.0, sustained=True),
    Requirement("SR-3", "H-bridge fault", "the VNH5019 shuts down (thermal, overcurrent) and pulls "
                "EN/DIAG low; the joint is no longer driven", "the DIAG bit in SENSOR.status", 2.0,
                "latched", 1 << 6, (1.5, 3.0), "bridge1:fault@{t}s", None),
    Requirement("SR-4", "Link silence", "the rig (sensors) stops reaching the firmware; it would act on "
                "stale data", "no SENSOR frame for the link timeout (50 ms)", 52.0,
                "self-clearing after 20 good frames", 1 << 0, (1.5, 3.0),
                "link:burst@{t}s-{t_end}s", None),
    Requirement("SR-5", "Joint beyond its software limit", "the head is driven past the range the "
                "physician allows (a wrong therapy, a push)", "the potentiometer angle outside the soft "
                "limits (q1 +-40 deg, q2 +-45 deg)", 25.0, "latched", 1 << 10, (1.0, 2.0),
                "", "|q1| > 40deg", _move_beyond_limit, after=3.0),
    Requirement("SR-6", "Interaction torque above the patient's limit", "the device forces the patient "
                "beyond the limit the physician set (seed-1: it must not)", "|f_hat| > 0.25 N.m (the "
                "momentum observer's estimate) for 20 ms", 100.0, "latched", 1 << 11, (1.0, 1.5), "",
                "|tau_ext1| > 0.25N.m", _resisting_patient, after=3.0),
    Requirement("SR-7", "Garbage on the link", "a broken cable or a babbling device corrupts the frames",
                "10 consecutive bad frames (CRC, COBS, length)", 15.0,
                "self-clearing after 20 good frames", 1 << 1, (1.5, 3.0), "link:corrupt=1@{t}s-{t_end}s",
                None),
]
BURST_S = {"SR-4": 0.5, "SR-7": 0.012}


def scenario_for(req: Requirement, t: float) -> Scenario:
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.name = f"verify_{req.sr.lower().replace('-', '')}"
    sc.duration = t + req.after
    sc.max_rmse_deg = None
    sc.firmware.command_timeout_s = 1.0
    if req.tweak is not None:
        req.tweak(sc, t)
    if req.fault:
        spec = req.fault.format(t=f"{t:.3f}", t_end=f"{t + BURST_S.get(req.sr, 0.0):.3f}")
        sc.faults = [parse_fault(spec)]
    return sc


#: on CAN the controllers discard a corrupted frame (its CRC), so the firmware never sees
#: garbage: SR-7 concerns the serial link only; a lost frame on CAN is SR-4's
SERIAL_ONLY = {"SR-7"}


def verify(out_dir: Path, seed: int = 1, firmware: str | None = None, only: str | None = None,
           progress: bool = True, link: str = "pty") -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    results = []
    for req in REQUIREMENTS:
        lo, hi = req.window
        t = round(float(rng.uniform(lo, hi)), 3)  # drawn for every SR: the seed fixes them all
        if only is not None and req.sr != only:
            continue
        if link != "pty" and link.startswith("can") and req.sr in SERIAL_ONLY:
            continue
        if progress:
            sys.stderr.write(f"  {req.sr} {req.title}: hazard at {t:.3f} s\n")
        sc = scenario_for(req, t)
        res = Run(sc, out_dir / req.sr, firmware=firmware, link=link).execute()
        row: dict[str, Any] = {"sr": req.sr, "title": req.title,
                               "fault": sc.faults[0].spec if sc.faults else f"therapy/fixture: {req.trigger}",
                               "onset_s": t, "deadline_ms": req.deadline_ms, "reaction_ms": None,
                               "passed": False, "error": res.error}
        if res.error is None:
            ticks = read_log(res.log).ticks
            after: Any = parse_condition(req.trigger) if req.trigger else 0
            onsets: list[float | None] = [f["onset_s"] for f in res.faults]
            ms = measure_reaction(ticks, after, parse_condition(SAFE), onsets)
            if ms is not None and req.sustained and req.trigger:
                ms = _sustained_reaction(ticks, parse_condition(req.trigger))
            row["reaction_ms"] = ms
            if ms is not None:
                k = int(np.flatnonzero(ticks["fw_state"] == 2)[0])
                row["fault_bits"] = int(ticks["fw_faults"][k])
                row["passed"] = ms <= req.deadline_ms and bool(ticks["fw_faults"][k] & req.fault_bit)
        results.append(row)
    return results


def _sustained_reaction(ticks: np.ndarray, cond: Any) -> float | None:
    safe = np.flatnonzero(ticks["fw_state"] == 2)
    if not len(safe):
        return None
    r = int(safe[0])
    held = cond.on_log(ticks)
    k = r - 1
    while k >= 0 and held[k]:
        k -= 1
    if k == r - 1:
        return None  # the hazard did not hold right before the reaction
    return float((ticks["t"][r] - ticks["t"][k + 1]) * 1e3)


def write_document(results: list[dict[str, Any]], path: Path = DOC, seed: int = 1) -> None:
    lines = [
        "# Safety requirements of the firmware, verified by the rig",
        "",
        "Generated by `rig verify-safety` — do not edit by hand. Each requirement is checked by a",
        "closed-loop lockstep run of the default therapy (PID) against the native firmware, with the",
        f"hazard injected at a seeded random time (seed {seed}); the reaction time runs from the hazard's",
        "onset (the fault's first tick, or the first tick at which the hazard's condition holds on the",
        "simulator's ground truth) to the first tick at which the command in force is the safe state",
        "(both duties 0, both bridges disabled) with the requirement's fault bit. A command answering",
        "tick k applies from tick k+1, so one tick of every reaction is the link's.",
        "",
        "| SR | hazard | detection | reaction | deadline | latched or self-clearing |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in REQUIREMENTS:
        lines.append(f"| {r.sr} {r.title} | {r.hazard} | {r.detection} | safe state, fault bit "
                     f"0x{r.fault_bit:04x} | {r.deadline_ms:g} ms | {r.latched} |")
    lines += ["", "## Results", "", "| SR | injected | onset (s) | reaction (ms) | deadline (ms) | pass |",
              "| --- | --- | --- | --- | --- | --- |"]
    for res in results:
        react = "–" if res["reaction_ms"] is None else f"{res['reaction_ms']:.0f}"
        injected = res["fault"].replace("|", "\\|")
        lines.append(f"| {res['sr']} | `{injected}` | {res['onset_s']:.3f} | {react} | "
                     f"{res['deadline_ms']:g} | {'yes' if res['passed'] else '**NO**'} |")
    lines += ["", "Deadlines and how they are timed:", "",
              "- SR-1: the 3-sample debounce plus the link's tick.",
              "- SR-2: the 200 ms overcurrent time, timed from when the true current stays above 0.63 A",
              "  (the 0.6 A threshold plus the current sensor's 12 mA counts and its floor). The run has",
              "  SR-6 off: a locked joint looks like a patient pushing back to the momentum observer, and",
              "  SR-6 would react first.",
              "- SR-4: the 50 ms link timeout, counted in simulated ticks in lockstep (docs/protocol.md).",
              "- SR-5: timed from the true angle crossing 40°; the potentiometer's bow nonlinearity (1 % of",
              "  full scale) makes the firmware see the limit about 0.2° late, up to 20 ms at the slow end",
              "  of the sigmoid approach.",
              "- SR-6: timed from the true interaction torque crossing 0.25 N·m; the observer's 20 ms time",
              "  constant plus the 20 ms debounce.",
              "- SR-7: the corrupted burst itself (12 frames here): the firmware is safe from the 10th bad",
              "  frame but can only say so on the first good one.", ""]
    path.write_text("\n".join(lines))
