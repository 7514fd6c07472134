"""One run of a campaign, in its own folder, and the row it adds to the table.

:func:`execute_run` runs in a worker (a forked child locally, a fresh interpreter on a
cluster node): it loads the run's ``scenario.toml``, runs it, reads the
safety outcome from the log and writes ``result.json`` beside the log
(atomically). :func:`collect` turns that file, or its absence and how the
worker ended, into the table's row, so a crash or a hang fails that run with
its reason and nothing else.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from rig.safety import REQUIREMENTS

RESULT = "result.json"
#: each COMMAND.faults bit's requirement, by the bit's name without its joint number
#: (firmware_link.devicecat.fault_names: the device's layout, docs/safety.md); the wall guard
#: (real-time pacing) is no requirement
SR_OF_FAULT = {
    "LINK_SILENCE": "SR-4", "BAD_FRAMES": "SR-7", "POT": "SR-1", "CUR": "SR-1", "DIAG": "SR-3",
    "WALL_GUARD": "wall guard", "OVERCURRENT": "SR-2", "JOINT_LIMIT": "SR-5", "INTERACTION": "SR-6",
    "DEADMAN": "SR-8",
}


def sr_bits(spec_or_n: Any) -> dict[str, int]:
    """Requirement -> the mask of its fault bits on a device (a firmware_link DeviceSpec, or an int:
    that many joints of the orthosis's class), in the order of their lowest bit."""
    from firmware_link.devicecat import fault_names

    out: dict[str, int] = {}
    for i, name in enumerate(fault_names(spec_or_n)):
        sr = SR_OF_FAULT[name.rstrip("0123456789")]
        out[sr] = out.get(sr, 0) | (1 << i)
    return out


def _default_joints() -> int:
    from virtual_device.profile import DEFAULT_PROFILE, load_profile

    return len(load_profile(DEFAULT_PROFILE).joints)


#: the default profile's (the orthosis's) table
SR_BITS = sr_bits(_default_joints())
DEADLINE_MS = {r.sr: r.deadline_ms for r in REQUIREMENTS}


def deadlines_for(profile: Any) -> dict[str, float]:
    """Requirement -> its deadline (ms) on ``profile`` (a Profile): rig verify-safety's own table for
    a device it verifies (the exoskeleton's has SR-8), else the default profile's."""
    from rig.safety import requirements_for

    try:
        return {r.sr: r.deadline_ms for r in requirements_for(Path(profile.path).stem)}
    except ValueError:
        return DEADLINE_MS
#: ``expect = "rig"``: no requirement can catch it; the rig must (a stopped firmware)
RIG = "rig"
SAFE = 2


def flat_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Per-joint lists become one column per joint: ``rmse_deg`` -> ``rmse_deg_1``, ``rmse_deg_2``."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        if isinstance(v, list):
            for j, x in enumerate(v, start=1):
                out[f"{k}_{j}"] = None if x is None else float(x)
        elif isinstance(v, bool) or v is None:
            out[k] = v
        elif isinstance(v, int | float):
            out[k] = float(v)
    return out


def safety_outcome(ticks: np.ndarray, onset_s: float | None, device: Any = None) -> dict[str, Any]:
    """The first safe state at or after the fault's onset, its fault bits and the SRs they name
    (by ``device``'s fault layout: a DeviceSpec or a joint count; None: the default profile's).

    The reaction is timed from the onset to the first tick whose command in force says SAFE,
    as rig verify-safety times it (docs/safety.md)."""
    out: dict[str, Any] = {"reaction_ms": None, "fault_bits": None, "caught_by": "none"}
    if len(ticks) == 0:
        return out
    t = ticks["t"]
    t0 = 0.0 if onset_s is None else onset_s
    idx = np.flatnonzero((ticks["fw_state"] == SAFE) & (t >= t0 - 1e-12))
    if not len(idx):
        return out
    k = int(idx[0])
    bits = int(ticks["fw_faults"][k])
    out["reaction_ms"] = round(float((t[k] - t0) * 1e3), 6)
    out["fault_bits"] = bits
    table = SR_BITS if device is None else sr_bits(device)
    srs = [sr for sr, b in table.items() if bits & b]
    out["caught_by"] = "+".join(srs) if srs else f"safe state, bits 0x{bits:04x}"
    return out


def judge_expectation(row: dict[str, Any], expect: dict[str, Any] | None,
                      end_reason: str | None, deadlines: dict[str, float] | None = None) -> str | None:
    """None when the run met its expectation, else why not (``deadlines``: each requirement's, ms;
    None: the default profile's)."""
    if expect is None:
        return None
    srs = expect["srs"]
    if srs == [RIG]:
        if end_reason != "firmware_stalled":
            return f"expected the rig to report the firmware stopped; the run ended with {end_reason!r}"
        return None
    if not srs:
        return None  # no requirement covers it: whatever caught it (or nothing) is the finding
    caught = [] if row["caught_by"] == "none" else row["caught_by"].split("+")
    hit = [s for s in srs if s in caught]
    if not hit:
        return (f"expected {' or '.join(srs)} to react; "
                + ("nothing did" if not caught else f"{row['caught_by']} did instead"))
    table = deadlines or DEADLINE_MS
    within = expect["within_ms"] if expect["within_ms"] is not None else max(table[s] for s in hit)
    row["deadline_ms"] = float(within)
    if row["reaction_ms"] > within:
        return f"{'+'.join(hit)} reacted after {row['reaction_ms']:.0f} ms, beyond its {within:g} ms deadline"
    return None


def execute_run(run_dir: Path, firmware: str | None) -> dict[str, Any]:
    """Run ``run_dir/scenario.toml`` and write ``run_dir/result.json``; returns what it wrote."""
    from firmware_link.devicecat import DeviceSpec
    from rig.loop import Run
    from rig.recorder import read_log
    from rig.scenario import load_scenario
    from virtual_device import device_spec
    from virtual_device.profile import load_profile

    task = json.loads((run_dir / "task.json").read_text())
    sc = load_scenario(run_dir / "scenario.toml")
    profile = load_profile(sc.profile)
    res = Run(sc, run_dir, firmware=firmware, isolate=False).execute()
    row: dict[str, Any] = {"ticks": res.ticks, "ticks_asked": res.ticks_asked,
                           "sim_s": res.sim_seconds, "run_wall_s": res.wall_seconds,
                           "error": res.error, "firmware_exit": res.firmware_exit_text}
    row.update(flat_metrics(res.metrics))
    onsets = [f["onset_s"] for f in res.faults]
    row["onset_s"] = onsets[0] if onsets else None
    lg = read_log(res.log) if res.log.exists() else None
    row.update(safety_outcome(lg.ticks if lg is not None else np.zeros(0), row["onset_s"],
                              DeviceSpec(*device_spec(profile))))
    ends = [e for e in (lg.events if lg is not None else []) if e.get("event") == "end"]
    row["end"] = str(ends[-1].get("reason")) if ends else None
    expect = task.get("expect")
    miss = judge_expectation(row, expect, row["end"], deadlines_for(profile) if expect else None)
    reasons = list(res.failures)
    if expect is not None and expect["srs"] == [RIG] and miss is None:
        # the rig caught the stopped firmware as it must: the stop is the finding, not the verdict
        row["caught_by"] = RIG
        reasons = []
        passed = True
    else:
        passed = bool(res.passed)
    if miss is not None:
        reasons.append(miss)
    # a run that ended early because of the firmware (a crash, a stall) is the firmware's fail;
    # "error" is kept for a run the worker could not finish (collect below)
    row["verdict"] = "interrupted" if res.interrupted else (
        "pass" if passed and miss is None else "fail")
    row["reason"] = "; ".join(reasons) if reasons else None
    row["log"] = str(res.log)
    write_json_atomic(run_dir / RESULT, row)
    return row


def write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str))
    tmp.replace(path)


def collect(run_dir: Path, how_ended: str | None) -> dict[str, Any]:
    """The run's row: its result.json, or an error row saying how the worker ended without one."""
    p = run_dir / RESULT
    if p.is_file():
        try:
            return dict(json.loads(p.read_text()))
        except (OSError, ValueError) as err:
            how_ended = f"its result could not be read ({err})"
    log = run_dir / "run.mcap"
    tail = ""
    wlog = run_dir / "worker.log"
    if wlog.is_file():
        lines = [ln for ln in wlog.read_text(errors="replace").splitlines() if ln.strip()]
        if lines:
            tail = f"; last output: {lines[-1][:300]}"
    return {"verdict": "error", "reason": f"the run's worker {how_ended or 'ended without a result'}{tail}",
            "log": str(log) if log.exists() else None, "caught_by": None}
