"""``rig validate-estimator``: the estimators against the simulator's ground truth.

Each case is one closed-loop lockstep run; the estimators then run offline
on exactly the counts the firmware received. Monte-Carlo seeds re-draw the
sensor noise on the same ground truth (the sensor models of virtual_device,
fresh seeds), so NEES and NIS are averaged over M independent measurement
sequences without M closed-loop runs.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rig.estimator import Estimates, Kf3, device_model, estimate, inputs_from_counts, kf_params_for
from rig.faults import parse_fault
from rig.loop import Run
from rig.recorder import Log, read_log
from rig.scenario import FixtureConfig, load_scenario
from virtual_device import VirtualDevice, load_profile

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "estimator.md"
ANEES_BOUNDS = (2.36, 3.72)  # M = 50, n = 3 (spec/device.md)
ANIS_BOUNDS = (0.914, 1.090)  # time-averaged, m = 1, K = 1000
ESTIMATORS = ("kf", "smoothed", "omega_map", "momentum")
NO_SR6 = {"INTERACTION_LIMIT_NM": 100.0}


@dataclass
class Case:
    name: str
    scenario: str
    description: str
    params: dict[str, float] = field(default_factory=dict)
    faults: tuple[str, ...] = ()
    stiffness: float | None = None
    step_at: float | None = None  # s: a step-like push starts here (rise time)
    current_sensor: str = "phidgets"


CASES = [
    Case("spring_only", "lateral_bending", "therapy against the spring phantom alone"),
    Case("push_gradual", "patient_push_gradual", "gradual seed-1 push (2 s rise), PID", NO_SR6),
    Case("push_fast", "patient_push_fast", "fast seed-1 push (0.2 s rise), PID", NO_SR6),
    Case("tremor", "tremor_hold", "5 Hz tremor then a spasm burst, holding upright"),
    Case("force_step", "tremor_hold", "a 1 N step at the head for 3 s, holding upright", step_at=2.0),
    Case(
        "stiff_patient",
        "patient_push_gradual",
        "seed-1 patient model with K_st = 250 N/m",
        NO_SR6,
        stiffness=250.0,
    ),
    Case(
        "vnh5019_sense",
        "patient_push_gradual",
        "gradual push, current from the VNH5019's sense pin",
        NO_SR6,
        current_sensor="vnh5019",
    ),
    Case(
        "friction_mismatch",
        "patient_push_gradual",
        "gradual push, plant friction 1.5x the model's",
        NO_SR6,
        faults=("joint1:friction=1.5",),
    ),
]


def run_case(case: Case, out: Path, firmware: str | None) -> Log:
    sc = load_scenario(case.scenario)
    if case.scenario.startswith("patient_push"):
        sc.controller.name, sc.controller.preset = "PID", "tuned"
    sc.controller.params.update(case.params)
    sc.current_sensor = case.current_sensor
    if case.name == "force_step":
        sc.fixtures = [f for f in sc.fixtures if f.type == "spring_phantom"] + [
            FixtureConfig(
                "patient_force",
                {
                    "profile": "step",
                    "amplitude": 1.0,
                    "direction": (0.0, 1.0, 0.0),
                    "start": 2.0,
                    "duration": 3.0,
                },
            )
        ]
        sc.criteria = []
    if case.stiffness is not None:
        sc.fixtures = [
            FixtureConfig(f.type, {**f.params, "stiffness": case.stiffness})
            if f.type == "patient_push"
            else f
            for f in sc.fixtures
        ]
    res = Run(sc, out / case.name, firmware=firmware, faults=[parse_fault(f) for f in case.faults]).execute()
    if res.error:
        raise RuntimeError(f"{case.name}: {res.error}")
    return read_log(res.log)


def metrics(
    est: np.ndarray, truth: np.ndarray, t: np.ndarray, dq: np.ndarray, step_at: float | None
) -> dict[str, Any]:
    e = est - truth
    peak = float(np.abs(truth).max())
    rmse = float(np.sqrt(np.mean(e**2)))
    rest = (np.abs(dq) < 1e-3) & (np.abs(truth) < 2e-3)
    out: dict[str, Any] = {
        "rmse_nm": rmse,
        "rmse_pct": 100.0 * rmse / peak if peak > 0 else None,
        "max_err_nm": float(np.abs(e).max()),
        "bias_nm": float(np.mean(e[rest])) if rest.any() else None,
        "rise90_ms": None,
    }
    if step_at is not None:
        # from the step of the truth to the estimate reaching 90 % of it
        k0 = int(np.searchsorted(t, step_at))
        plateau = float(np.median(truth[k0 + 200 : k0 + 1500]))
        hit = np.flatnonzero(np.sign(plateau) * est[k0:] >= 0.9 * abs(plateau))
        if len(hit):
            out["rise90_ms"] = float((t[k0 + hit[0]] - t[k0]) * 1e3)
    return out


def nees_nis(log: Log, profile: Any, seeds: int) -> tuple[float, float]:
    """ANEES (q1's 3-state filter, averaged over seeds and time) and the time-averaged NIS."""
    dm, cal = device_model(profile)
    t = log.ticks
    truth = np.stack([t["q"][:, 0], t["dq"][:, 0], t["tau_ext"][:, 0]], axis=1)
    kp = kf_params_for(dm, cal, 1e-3)[0]
    zero, per = cal["POT1_ZERO_COUNTS"], cal["POT1_DEG_PER_COUNT"]
    czero, cper = cal["CUR1_ZERO_COUNTS"], cal["CUR1_AMPS_PER_COUNT"]
    nees_sum, nis_sum, n = 0.0, 0.0, len(t)
    for s in range(seeds):
        dev = VirtualDevice(profile, 1e-3, 1000 + s)
        pot, cs = dev.joints[0].pot, dev.joints[0].current_sensor
        kf = Kf3(kp, (float(t["q"][0, 0]), 0.0, 0.0))
        nees = nis = u = 0.0
        for k in range(n):
            theta = math.radians((pot.counts(t["q"][k, 0]) - zero) * per)
            if k:
                kf.predict(u)
            kf.update(theta)
            tau_m = dm.kt_out * (cs.counts(t["current"][k, 0]) - czero) * cper
            g = dm.model.gravity([theta, float(t["q"][k, 1])])[0]
            u = tau_m + g - dm.friction(0, kf.x1)
            if k >= 200:
                e = np.array(kf.x) - truth[k]
                nees += float(e @ np.linalg.solve(np.array(kf.p), e))
                nis += kf.nis
        nees_sum += nees / (n - 200)
        nis_sum += nis / (n - 200)
    return nees_sum / seeds, nis_sum / seeds


def figure(case: Case, t: np.ndarray, truth: np.ndarray, est: Estimates, path: Path) -> Path:
    fig, ax = plt.subplots(1, 1, figsize=(10, 4))
    ax.fill_between(
        t,
        (est.kf[:, 0] - 2 * est.sigma[:, 0]) * 1e3,
        (est.kf[:, 0] + 2 * est.sigma[:, 0]) * 1e3,
        color="tab:blue",
        alpha=0.2,
        lw=0,
        label="KF ± 2σ",
    )
    ax.plot(t, est.kf[:, 0] * 1e3, color="tab:blue", lw=0.8, label="KF")
    ax.plot(t, est.momentum[:, 0] * 1e3, color="tab:green", lw=0.6, alpha=0.7, label="momentum observer")
    ax.plot(t, est.omega_map[:, 0] * 1e3, color="tab:gray", lw=0.4, alpha=0.5, label="Ω(I) static map")
    ax.plot(t, truth[:, 0] * 1e3, "k", lw=1.2, label="ground truth Jᵀf")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("interaction torque at q1 (mN·m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=5)
    fig.suptitle(f"{case.name}: {case.description}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def validate(
    out: Path,
    doc: Path = DOC,
    firmware: str | None = None,
    seeds: int = 50,
    only: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    profile = load_profile()
    dm, cal = device_model(profile)
    rows: list[dict[str, Any]] = []
    figs: dict[str, Path] = {}
    for case in CASES:
        if only is not None and case.name != only:
            continue
        if progress:
            sys.stderr.write(f"  {case.name}: closed-loop run, estimators, {seeds} noise seeds\n")
        log = run_case(case, out, firmware)
        t = log.ticks
        dm_c, cal_c = device_model(profile, case.current_sensor)
        signed = t["duty"] if case.current_sensor == "vnh5019" else None
        inp = inputs_from_counts(t["adc"].astype(float), cal_c, 1e-3, signed)
        est = estimate(inp, dm_c, kf_params_for(dm_c, cal_c, 1e-3))
        truth = np.asarray(t["tau_ext"])
        anees, anis = (
            nees_nis(log, profile, seeds) if seeds and case.current_sensor == "phidgets" else (None, None)
        )
        for name in ESTIMATORS:
            m = metrics(getattr(est, name)[:, 0], truth[:, 0], t["t"], t["dq"][:, 0], case.step_at)
            row = {
                "name": case.name,
                "estimator": name,
                **m,
                "anees": None,
                "anees_bounds": None,
                "anis": None,
                "anis_bounds": None,
            }
            if name == "kf":
                row.update(
                    anees=anees, anees_bounds=list(ANEES_BOUNDS), anis=anis, anis_bounds=list(ANIS_BOUNDS)
                )
            rows.append(row)
        figs[case.name] = figure(
            case, t["t"], truth, est, doc.parent / "figures" / f"estimator_{case.name}.png"
        )
    write_document(rows, figs, doc, seeds, sigma_rest=_rest_sigma(rows, out, cal, dm))
    (out / "estimator.json").write_text(json.dumps({"cases": rows}, indent=2))
    return rows


def _rest_sigma(rows: list[dict[str, Any]], out: Path, cal: dict[str, float], dm: Any) -> float | None:
    log_path = out / "spring_only" / "run.mcap"
    if not log_path.exists():
        return None
    t = read_log(log_path).ticks
    est = estimate(inputs_from_counts(t["adc"].astype(float), cal, 1e-3), dm, kf_params_for(dm, cal, 1e-3))
    rest = t["t"] > 18.5  # the final hold at 0 deg
    return float(np.std(est.kf[rest, 0])) if rest.any() else None


def _f(v: Any, nd: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return f"{v:.{nd}g}"


def write_document(
    rows: list[dict[str, Any]], figs: dict[str, Path], path: Path, seeds: int, sigma_rest: float | None
) -> None:
    lines = [
        "# The interaction-torque estimator, validated against the ground truth",
        "",
        "Generated by `rig validate-estimator` — do not edit by hand. Each case is a closed-loop",
        "lockstep run against the native firmware; the estimators run on exactly the ADC counts the",
        "firmware received, and are compared with the simulator's ground truth Jᵀf on q1. Formulation:",
        "rig/estimator.py (a 3-state Kalman filter per joint, x = [θ, ω, τ_ext], τ_ext a random walk,",
        "input the measured current through the firmware's calibration, measurement the",
        "potentiometer angle). Baselines: seed-1's static map Ω(I) and the generalized-momentum",
        "observer. *smoothed* is the fixed-interval RTS smoother carrying B·u.",
        "",
        f"NEES and NIS: {seeds} Monte-Carlo seeds re-draw the sensor noise on each case's ground truth;",
        "ANEES is the 3-state NEES averaged over seeds and time, compared with the per-step 95 % bounds",
        "for M = 50, n = 3; ANIS the time-averaged NIS against its K = 1000 bounds. Outside the bounds,",
        "the filter's model (no friction mismatch, a random-walk τ_ext, white sensor noise) is not the",
        "plant's; the consistency of the implementation itself is tested on data drawn from its own",
        "model (tests/test_estimator.py).",
        "",
        "| case | estimator | RMSE (N·m) | RMSE (% of peak) | max error (N·m) | bias at rest (N·m) "
        "| 90 % rise (ms) | ANEES [bounds] | ANIS [bounds] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        anees = f"{_f(r['anees'], 3)} {_f(r['anees_bounds'])}" if r["anees"] is not None else "–"
        anis = f"{_f(r['anis'], 3)} {_f(r['anis_bounds'])}" if r["anis"] is not None else "–"
        lines.append(
            f"| {r['name']} | {r['estimator']} | {_f(r['rmse_nm'])} | {_f(r['rmse_pct'], 3)} | "
            f"{_f(r['max_err_nm'])} | {_f(r['bias_nm'])} | {_f(r['rise90_ms'], 3)} | {anees} | {anis} |"
        )
    lines += [
        "",
        "## What the current sensor allows",
        "",
        "The Phidgets 20 A sensor behind a 3.3/5 divider gives 12.2 mA per ADC count, so the whole",
        "0–0.75 A motor range spans about 60 counts and one count is "
        f"{0.4355 * 0.0122 * 1e3:.1f} mN·m at the joint (Kt_out = 0.436 N·m/A).",
    ]
    if sigma_rest is not None:
        lines += [
            f"At rest the filter's estimate scatters with σ = {sigma_rest * 1e3:.2f} mN·m (spring_only, the",
            f"final hold), so the smallest interaction torque it tells from zero at 3σ is about "
            f"{3 * sigma_rest * 1e3:.1f} mN·m,",
            "reached within the filter's settling time (the 90 % rise above); gearbox stiction",
            "(35 mN·m) is indistinguishable from a patient torque while the joint is at rest, which",
            "the bias column shows.",
        ]
    lines += [
        "",
        "The VNH5019's own sense pin (140 mV/A, 6 mA a count, |I| only, signed here from the duty)",
        "halves the current quantum; in the vnh5019_sense case the filter's error barely changes,",
        "because friction and the model's other mismatches, not the current's resolution, dominate it.",
        "",
        "## The firmware port",
        "",
        "firmware/core/est_kf.c is the same filter in float (single precision: the TM4C1294's FPU),",
        "fed by the firmware's own calibration, run at the control period and sent as f̂ in",
        "TELEM_IMP when `EST_KIND = 1` (preset `tuned_kf` of the adaptive SMC, which then uses it in",
        "w(f̂) of seed-1 eq. 6 and in the interaction supervisor SR-6). tests/test_back_to_back.py",
        "compares it with the float64 filter step by step (within 2·10⁻⁵ N·m), and",
        "tests/test_controllers.py finds the firmware's f̂ equal to the rig's online estimate",
        "within the same bound in a closed-loop push.",
    ]
    for name, fig in figs.items():
        lines += ["", f"![{name}]({fig.relative_to(path.parent).as_posix()})"]
    path.write_text("\n".join(lines) + "\n")


def estimate_log_summary(log_path: Path) -> dict[str, Any]:
    """`rig estimate LOG`: every estimator on a recorded log, against its ground truth."""
    profile = load_profile(read_log(log_path).meta.get("profile_file", "cervical_orthosis"))
    dm, cal = device_model(profile)
    t = read_log(log_path).ticks
    est = estimate(inputs_from_counts(t["adc"].astype(float), cal, 1e-3), dm, kf_params_for(dm, cal, 1e-3))
    per: dict[str, Any] = {}
    out: dict[str, Any] = {"log": str(log_path), "ticks": len(t), "estimators": per}
    for name in ESTIMATORS:
        per[name] = [
            metrics(getattr(est, name)[:, j], t["tau_ext"][:, j], t["t"], t["dq"][:, j], None)
            for j in range(2)
        ]
    np.savez(
        log_path.with_suffix(".estimates.npz"),
        t=t["t"],
        truth=t["tau_ext"],
        kf=est.kf,
        sigma=est.sigma,
        smoothed=est.smoothed,
        omega_map=est.omega_map,
        momentum=est.momentum,
    )
    return out
