"""``rig reproduce``: the papers' comparisons, rerun on this plant, written up.

Three comparisons, each at the paper board's 10 ms control period and at 1 ms:

- [GV2019] Fig. 5-7: simultaneous lateral and frontal therapy, no resistance,
  PID (the paper's gains and tuned for this plant) vs first-order SMC vs
  adaptive SMC;
- [GV2019] Fig. 8-9: a gradual and a fast patient push, held 5 s, released:
  adaptive SMC with the impedance part (hold; and yield) vs without it;
- [FSMC-exo] eq. 21: the sinusoid on q1 scaled by 1/3, PID (the paper's
  8.5, 3.8, 1.2 and tuned for this plant) vs fuzzy SMC (the orthosis stand-in);
- [FSMC-exo] eq. 21 at full scale on the exoskeleton's shoulder rotation (q3), the
  paper's PID and a PID tuned for this plant vs the paper's fuzzy SMC, at 1 ms only
  (cases ``exo_*``; with the paper's gains on every joint too, which the departures on the
  held joints are measured against).

Every run is a lockstep closed loop against the native firmware; all
numbers in docs/reproduction.md come from the run that wrote it, and every
claim there is computed from them (``compute_claims``). The command exits 1
when a run fails or a claim in ``ASSERTED`` does not hold.
"""

from __future__ import annotations

import fnmatch
import functools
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

from rig import docstamp
from rig.errors import RigError
from rig.loop import Run
from rig.metrics import compute_metrics
from rig.recorder import Log, read_log
from rig.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reproduction.md"
PERIODS = (10, 1)
PUSH_WINDOW = (2.0, 9.1)  # s: from the push's start to the end of its release
FSMC_EXO_END = 15.0
FSMC_EXO_PAPER = {"PID": 11.42, "FSMC": 4.15}
#: the exoskeleton's joint under test: q3, shoulder internal/external rotation ([FSMC-exo] eq. 21)
EXO_JOINT = 2
EXO_PERIOD_MS = 1
EXO_DEVICE = "upper_limb_exoskeleton"
#: the design rule of this plant's tuned PID (docs/tracking.md: the orthosis's gains are
#: omega_n = 40 rad/s and zeta = 0.4 on the head's inertia, Ki = 5 Kp), applied to q3 on the
#: exoskeleton: Kp = M omega_n^2, Kd = 2 zeta omega_n M, Ki = 5 Kp
TUNE_WN, TUNE_ZETA, TUNE_KI_PER_KP = 40.0, 0.4, 5.0
#: the held forearm pronation's error above which it "rings" (scenarios/exo_shoulder_rotation.toml's
#: criterion "the held forearm pronation does not ring: |e5| below 1 deg")
EXO_RING_DEG = 1.0
EXO_RING_JOINT = 4  # q5, forearm pronation


@functools.cache
def exo_tuned_pid() -> dict[str, float]:
    """q3's PID gains by ``TUNE_*`` on MODEL_M3, the firmware's nominal inertia of shoulder rotation
    at exo_shoulder_rotation's start pose (rig/loop.py torque_model, read off the plant); and M3."""
    from rig.loop import torque_model
    from sim.exoskeleton import ExoskeletonPlant
    from virtual_device import load_profile

    prof = load_profile(EXO_DEVICE)
    q0 = [math.radians(x) for x in load_scenario("exo_shoulder_rotation").initial_q_deg]
    plant = ExoskeletonPlant(prof, 1e-3)
    try:
        m3 = torque_model(prof, plant, q0)["MODEL_M3"]
    finally:
        plant.close()
    kp = m3 * TUNE_WN**2
    return {"KP3": kp, "KI3": TUNE_KI_PER_KP * kp, "KD3": 2.0 * TUNE_ZETA * TUNE_WN * m3, "MODEL_M3": m3}


#: the papers' firmware has no overcurrent (SR-2) or interaction-torque (SR-6) supervisor:
#: off here, so that the controllers themselves are compared (docs/safety.md has them on)
NO_SUPERVISORS = {"INTERACTION_LIMIT_NM": 100.0, "OVERCURRENT_A": 100.0}


@dataclass
class Case:
    name: str
    group: str
    scenario: str
    controller: str
    preset: str
    period_ms: int
    params: dict[str, float] = field(default_factory=dict)
    label: str = ""
    differentiator: str = "fd"
    #: keep the scenario's own [controller] params under the case's (the exo scenarios' departures
    #: from the paper's gains on the held joints); the orthosis cases replace them
    scenario_params: bool = False
    #: the joint the tracking error is computed on
    joint: int = 0
    #: the case's controller on every joint: the scenario's joints under test and its hold dropped
    every_joint: bool = False


def cases() -> list[Case]:
    out: list[Case] = []
    for per in PERIODS:
        asmc_preset = "tuned" if per == 1 else "tuned_10ms"
        for ctl, preset in (("PID", "tuned"), ("SMC", "tuned"), ("ASMC", asmc_preset)):
            out.append(Case(f"fig5_{ctl.lower()}_{per}ms", "fig5", "gv2019_fig5_therapy", ctl, preset, per,
                            label="PID (tuned)" if ctl == "PID" else ctl))
        # the paper's own PID gains (Kp 50, Ki 0.5, Kd 2) beside the PID tuned for this plant
        out.append(Case(f"fig5_pid_paper_{per}ms", "fig5", "gv2019_fig5_therapy", "PID", "paper", per,
                        label="PID (paper)"))
        # the output-feedback variant: delta_b from the super-twisting differentiator (eq. 44-48)
        out.append(Case(f"fig5_asmc_sta_{per}ms", "fig5", "gv2019_fig5_therapy", "ASMC", asmc_preset, per,
                        label="ASMC+STA", differentiator="sta"))
        for push in ("gradual", "fast"):
            for variant, params in (("impedance", {}), ("yield", {"ASMC_YIELD": 1.0}),
                                    ("no_impedance", {"IMP_ENABLE": 0.0})):
                # the paper's firmware has no interaction-torque supervisor (SR-6): switch
                # it off so that the controllers themselves are compared
                out.append(Case(f"fig8_{push}_{variant}_{per}ms", f"fig8_{push}", f"patient_push_{push}",
                                "ASMC", asmc_preset, per, {**params, **NO_SUPERVISORS},
                                label=variant.replace("_", " ")))
        # the paper's PID (8.5, 3.8, 1.2) and the PID tuned for this plant, against the fuzzy SMC
        for ctl, preset, name in (("PID", "fsmc_exo", "pid"), ("PID", "tuned", "pid_tuned"),
                                  ("FSMC", "tuned", "fsmc")):
            out.append(Case(f"fsmc_exo_{name}_{per}ms", "fsmc_exo", "fsmc_exo_sinusoid", ctl, preset, per,
                            label=f"{ctl} ({preset})"))
    # [FSMC-exo] eq. 21 at full scale on the exoskeleton: the paper's PID (8.5, 3.8, 1.2) and its
    # fuzzy SMC, each with the departures on the held joints its scenario states, 1 ms only; the PID
    # tuned for this plant on q3 (exo_tuned_pid), the held joints as the paper's PID's
    tuned = {k: v for k, v in exo_tuned_pid().items() if k != "MODEL_M3"}
    for ctl, preset, name, scenario, params, label in (
            ("PID", "fsmc_exo", "pid", "exo_shoulder_rotation", {}, "PID (fsmc_exo)"),
            ("PID", "fsmc_exo", "pid_tuned", "exo_shoulder_rotation", tuned, "PID (tuned q3)"),
            ("FSMC", "paper", "fsmc", "exo_shoulder_rotation_fsmc", {}, "FSMC (paper)")):
        out.append(Case(f"exo_{name}_{EXO_PERIOD_MS}ms", "exo", scenario, ctl, preset, EXO_PERIOD_MS, params,
                        label=label, scenario_params=True, joint=EXO_JOINT))
    # and both with the paper's gains on every joint, no departure: what the departures are for
    for ctl, preset, name, scenario in (("PID", "fsmc_exo", "pid", "exo_shoulder_rotation"),
                                        ("FSMC", "paper", "fsmc", "exo_shoulder_rotation_fsmc")):
        out.append(Case(f"exo_{name}_every_joint_{EXO_PERIOD_MS}ms", "exo", scenario, ctl, preset,
                        EXO_PERIOD_MS, label=f"{ctl} ({preset}, every joint)", joint=EXO_JOINT,
                        every_joint=True))
    return out


def fsmc_exo_error_pct(log: Log, end: float = FSMC_EXO_END, joint: int = 0) -> float:
    """[FSMC-exo]'s average tracking error, interpreted (docs/controllers.md) as
    100 mean|e| / max|theta_d| on the joint ``joint`` (q1 on the orthosis, q3 shoulder rotation
    on the exoskeleton) over [0, end]."""
    t = log.ticks
    sel = t["t"] <= end
    e = np.abs(t["q"][sel, joint] - t["q_ref"][sel, joint])
    return float(100.0 * e.mean() / np.abs(t["q_ref"][sel, joint]).max())


def case_scenario(case: Case) -> Scenario:
    """The scenario a case runs: its scenario file with the case's controller, preset, params,
    differentiator and period."""
    sc = load_scenario(case.scenario)
    sc.controller.name = case.controller
    sc.controller.preset = case.preset
    own = dict(sc.controller.params) if case.scenario_params else {}
    sc.controller.params = {**NO_SUPERVISORS, **own, **case.params}
    if case.every_joint:
        sc.controller.joints = sc.controller.hold_preset = None
    sc.controller.differentiator = case.differentiator
    sc.firmware.control_period_ms = case.period_ms
    return sc


def run_case(case: Case, out_dir: Path, firmware: str | None,
             link: str = "pty") -> tuple[dict[str, Any], Log]:
    sc = case_scenario(case)
    res = Run(sc, out_dir / case.name, firmware=firmware, link=link).execute()
    if res.error:
        raise RigError(f"reproduce: case {case.name} did not run: {res.error}")
    log = read_log(res.log)
    t = log.ticks
    m = compute_metrics(t, 1.0 / sc.tick_rate_hz)
    row: dict[str, Any] = {
        "name": case.name, "group": case.group, "controller": case.controller, "preset": case.preset,
        "period_ms": case.period_ms, "label": case.label,
        "rmse_deg": m["rmse_deg"], "max_err_deg": m["max_err_deg"],
        "tracking_error_pct": None, "energy": float(sum(m["energy_j"])),
        "chattering_tv": float(sum(m["chattering_tv_per_s"])),
        "chattering_hf_fraction": m["chattering_hf_fraction"],
        "peak_interaction_nm": None,
    }
    if case.group in ("fsmc_exo", "exo"):
        row["tracking_error_pct"] = fsmc_exo_error_pct(log, joint=case.joint)
    if case.group == "exo":
        row["safe_s"], row["safe_faults"] = _first_safe(t, sc.profile)
    if case.group.startswith("fig8"):
        win = (t["t"] >= PUSH_WINDOW[0]) & (t["t"] <= PUSH_WINDOW[1])
        row["peak_interaction_nm"] = float(np.abs(t["tau_ext"][win, 0]).max())
        held = win & (t["w"] < 0.05)
        row["w_min"] = float(t["w"].min())
        row["held_range_deg"] = (float(np.degrees(np.ptp(t["q"][held, 0]))) if held.any() else None)
        after = t["t"] > PUSH_WINDOW[1] + 2.0
        row["err_2s_after_release_deg"] = float(
            np.degrees(np.abs(t["q"][after, 0] - t["q_ref"][after, 0]).max()))
    return row, log


def _first_safe(t: np.ndarray, profile: str) -> tuple[float | None, list[str]]:
    """(the first tick in the safe state, s, and its fault bits' names) or (None, [])."""
    from firmware_link.devicecat import DeviceSpec, fault_names
    from virtual_device import device_spec, load_profile

    safe = np.flatnonzero(t["fw_state"] == 2)
    if not len(safe):
        return None, []
    names = fault_names(DeviceSpec(*device_spec(load_profile(profile))))
    bits = int(t["fw_faults"][safe[0]])
    return float(t["t"][safe[0]]), [n for i, n in enumerate(names) if bits >> i & 1]


# -- figures ---------------------------------------------------------------------

def _fig_fig5(rows: list[dict[str, Any]], logs: dict[str, Log], per: int, figdir: Path) -> list[Path]:
    sel = [r for r in rows if r["group"] == "fig5" and r["period_ms"] == per]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    t0 = logs[sel[0]["name"]].ticks
    for j in range(2):
        axes[j].plot(t0["t"], np.degrees(t0["q_ref"][:, j]), "k--", lw=1, label="reference")
    for r in sel:
        t = logs[r["name"]].ticks
        for j in range(2):
            axes[j].plot(t["t"], np.degrees(t["q"][:, j]), lw=0.9, label=r["label"])
        axes[2].plot(t["t"], np.degrees(t["q"][:, 0] - t["q_ref"][:, 0]), lw=0.8, label=r["label"])
    axes[0].set_ylabel("q1 lateral (deg)")
    axes[1].set_ylabel("q2 flexion (deg)")
    axes[2].set_ylabel("e1 (deg)")
    axes[2].set_xlabel("time (s)")
    axes[0].legend(fontsize=8, ncol=4)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"[GV2019] Fig. 5: tracking without resistance, {per} ms control period")
    p1 = _save(fig, figdir / f"fig5_tracking_{per}ms.png")
    # Fig. 6 in its manner: a zoom on a hold and the move out of it
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for r in sel:
        t = logs[r["name"]].ticks
        z = (t["t"] >= 3.5) & (t["t"] <= 5.0)
        axes[0].plot(t["t"][z], np.degrees(t["q"][z, 0] - t["q_ref"][z, 0]), lw=0.9, label=r["label"])
        axes[1].plot(t["t"][z], t["duty"][z, 0], lw=0.7, label=r["label"])
    axes[0].set_ylabel("e1 (deg)")
    axes[1].set_ylabel("duty 1")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"[GV2019] Fig. 6 (zoom, 3.5-5 s): error and control signal, {per} ms")
    return [p1, _save(fig, figdir / f"fig6_zoom_{per}ms.png")]


def _fig_fig8(rows: list[dict[str, Any]], logs: dict[str, Log], group: str, per: int, figdir: Path) -> Path:
    sel = [r for r in rows if r["group"] == group and r["period_ms"] == per]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    t0 = logs[sel[0]["name"]].ticks
    axes[0].plot(t0["t"], np.degrees(t0["q_ref"][:, 0]), "k--", lw=1, label="therapy plan")
    for r in sel:
        t = logs[r["name"]].ticks
        axes[0].plot(t["t"], np.degrees(t["q"][:, 0]), lw=1, label=f"q1, {r['label']}")
        axes[1].plot(t["t"], t["w"], lw=1, label=r["label"])
        axes[2].plot(t["t"], t["tau_ext"][:, 0] * 1000, lw=1, label=r["label"])
    for ax in axes:
        ax.axvspan(*PUSH_WINDOW, color="tab:orange", alpha=0.08, lw=0)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("q1 (deg)")
    axes[1].set_ylabel("w (eq. 6)")
    axes[2].set_ylabel("interaction torque (mN.m)")
    axes[2].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    push = group.split("_")[1]
    fig.suptitle(f"[GV2019] Fig. {8 if push == 'gradual' else 9}: {push} push held 5 s (shaded), {per} ms")
    return _save(fig, figdir / f"{group}_{per}ms.png")


def _fig_fsmc_exo(rows: list[dict[str, Any]], logs: dict[str, Log], per: int, figdir: Path) -> Path:
    sel = [r for r in rows if r["group"] == "fsmc_exo" and r["period_ms"] == per]
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t0 = logs[sel[0]["name"]].ticks
    axes[0].plot(t0["t"], np.degrees(t0["q_ref"][:, 0]), "k--", lw=1, label="theta_d (eq. 21 / 3)")
    for r in sel:
        t = logs[r["name"]].ticks
        axes[0].plot(t["t"], np.degrees(t["q"][:, 0]), lw=0.9, label=r["label"])
        axes[1].plot(t["t"], np.degrees(t["q_ref"][:, 0] - t["q"][:, 0]), lw=0.8, label=r["label"])
    axes[0].set_ylabel("q1 (deg)")
    axes[1].set_ylabel("e = theta_d - theta (deg)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"[FSMC-exo] eq. 21: PID vs fuzzy SMC, {per} ms")
    return _save(fig, figdir / f"fsmc_exo_{per}ms.png")


def _fig_exo(rows: list[dict[str, Any]], logs: dict[str, Log], figdir: Path) -> Path:
    # the every-joint runs leave the scale (the fuzzy SMC's goes safe at its first tenth of a second)
    sel = [r for r in rows if r["group"] == "exo" and "every_joint" not in r["name"]]
    j = EXO_JOINT
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t0 = logs[sel[0]["name"]].ticks
    axes[0].plot(t0["t"], np.degrees(t0["q_ref"][:, j]), "k--", lw=1, label="theta_d (eq. 21)")
    for r in sel:
        t = logs[r["name"]].ticks
        axes[0].plot(t["t"], np.degrees(t["q"][:, j]), lw=0.9, label=r["label"])
        axes[1].plot(t["t"], np.degrees(t["q_ref"][:, j] - t["q"][:, j]), lw=0.8, label=r["label"])
    axes[0].set_ylabel(f"q{j + 1} shoulder rotation (deg)")
    axes[1].set_ylabel("e = theta_d - theta (deg)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"[FSMC-exo] eq. 21 on the exoskeleton's shoulder rotation: PID vs fuzzy SMC, "
                 f"{EXO_PERIOD_MS} ms")
    return _save(fig, figdir / f"exo_shoulder_rotation_{EXO_PERIOD_MS}ms.png")


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# -- the claims -------------------------------------------------------------------

#: w below this is "human in charge" ([GV2019] eq. 6: w -> 0), here and in the held-range column
W_HANDOVER = 0.05
#: claims this project asserts reproduce on this plant: `rig reproduce` exits 1 when one of them
#: does not hold (the others are findings, reported either way). The papers' own claims are
#: asserted against the papers' baselines; the comparisons with a PID tuned for this plant are
#: findings (at 10 ms the tuned PID tracks better than the fuzzy SMC here)
ASSERTED = ("fig5_chatter_smc", "fig8_stops_forcing", "fig8_hands_over", "fig8_resumes",
            "fsmc_exo_track_paper_pid", "exo_track_paper_pid")


@dataclass
class Claim:
    key: str  # what is claimed, e.g. fig5_chatter_smc (the same for every period)
    section: str  # the section it belongs to, e.g. fig5_10
    paper: str
    text: str
    holds: bool
    numbers: str

    @property
    def asserted(self) -> bool:
        return self.key in ASSERTED


def calibration() -> dict[str, float]:
    """The firmware's calibration and nominal model with the default profile: the constants the
    document quotes are read here, not typed."""
    from sim.urdf import nominal_model
    from virtual_device import VirtualDevice, load_profile

    prof = load_profile()
    return {**VirtualDevice(prof, 1e-3, 0).firmware_calibration(), **nominal_model(prof)}


def _sum(x: Any) -> float:
    return float(sum(x)) if isinstance(x, list) else float(x)


def _pick(rows: list[dict[str, Any]], group: str, per: int) -> dict[str, dict[str, Any]]:
    return {r["label"]: r for r in rows if r["group"] == group and r["period_ms"] == per}


def compute_claims(rows: list[dict[str, Any]]) -> list[Claim]:
    """Every claim of the papers that these runs test, computed from the runs' numbers."""
    out: list[Claim] = []
    pot_deg = calibration()["POT1_DEG_PER_COUNT"]
    for per in PERIODS:
        r = _pick(rows, "fig5", per)
        if {"PID (tuned)", "PID (paper)", "SMC", "ASMC"} <= set(r):
            sec, paper = f"fig5_{per}", "[GV2019]"
            a, smc, pt, pp = r["ASMC"], r["SMC"], r["PID (tuned)"], r["PID (paper)"]
            rm = {k: _sum(v["rmse_deg"]) for k, v in r.items()}
            for key, base, name in (("fig5_track_tuned_pid", pt, "PID (tuned)"),
                                    ("fig5_track_paper_pid", pp, "PID (paper gains)")):
                out.append(Claim(key, sec, paper, f"the adaptive SMC tracks better than {name} and SMC",
                                 rm["ASMC"] < min(_sum(base["rmse_deg"]), rm["SMC"]),
                                 f"RMSE summed over the joints {rm['ASMC']:.3f}° against "
                                 f"{_sum(base['rmse_deg']):.3f}° and {rm['SMC']:.3f}°"))
            out.append(Claim("fig5_chatter_smc", sec, paper, "the adaptive SMC chatters less than SMC",
                             a["chattering_tv"] < smc["chattering_tv"],
                             f"TV {a['chattering_tv']:.1f}/s against {smc['chattering_tv']:.1f}/s"))
            for key, base, name in (("fig5_energy_tuned_pid", pt, "PID (tuned)"),
                                    ("fig5_energy_paper_pid", pp, "PID (paper gains)")):
                out.append(Claim(key, sec, paper, f"the adaptive SMC uses less energy than {name} and SMC",
                                 a["energy"] < min(base["energy"], smc["energy"]),
                                 f"{a['energy']:.2f} J against {base['energy']:.2f} J and "
                                 f"{smc['energy']:.2f} J"))
        for push in ("gradual", "fast"):
            r = _pick(rows, f"fig8_{push}", per)
            if not {"impedance", "no impedance"} <= set(r):
                continue
            sec, paper = f"fig8_{push}_{per}", "[GV2019]"
            imp, non = r["impedance"], r["no impedance"]
            out.append(Claim("fig8_stops_forcing", sec, paper,
                             "with the impedance part the orthosis forces the patient less than without it",
                             imp["peak_interaction_nm"] < non["peak_interaction_nm"],
                             f"peak interaction torque {imp['peak_interaction_nm']:.3f} N·m against "
                             f"{non['peak_interaction_nm']:.3f} N·m"))
            out.append(Claim("fig8_hands_over", sec, paper, "the impedance part hands control to the patient "
                             f"(w → 0: below {W_HANDOVER})", imp["w_min"] < W_HANDOVER,
                             f"w min {imp['w_min']:.3f}"))
            out.append(Claim("fig8_resumes", sec, paper, "tracking resumes after the release as well as "
                             "without the impedance part (within one potentiometer count)",
                             imp["err_2s_after_release_deg"] <= non["err_2s_after_release_deg"] + pot_deg,
                             f"max |e1| from 2 s after the release {imp['err_2s_after_release_deg']:.2f}° "
                             f"against {non['err_2s_after_release_deg']:.2f}°; one count {pot_deg:.3f}°"))
        r = _pick(rows, "fsmc_exo", per)
        if {"PID (fsmc_exo)", "PID (tuned)", "FSMC (tuned)"} <= set(r):
            sec, paper = f"fsmc_exo_{per}", "[FSMC-exo]"
            fs = r["FSMC (tuned)"]
            for tag, base, name in (("paper_pid", r["PID (fsmc_exo)"], "the paper's PID"),
                                    ("tuned_pid", r["PID (tuned)"], "the PID tuned for this plant")):
                fe, be = fs["tracking_error_pct"], base["tracking_error_pct"]
                out.append(Claim(f"fsmc_exo_track_{tag}", sec, paper,
                                 f"the fuzzy SMC tracks better than {name}", fe < be,
                                 f"{fe:.2f} % against {be:.2f} %; the paper: "
                                 f"{FSMC_EXO_PAPER['FSMC']:.2f} % against {FSMC_EXO_PAPER['PID']:.2f} %"))
                out.append(Claim(f"fsmc_exo_chatter_{tag}", sec, paper,
                                 f"the fuzzy SMC chatters visibly less than {name}",
                                 fs["chattering_tv"] < base["chattering_tv"],
                                 f"TV {fs['chattering_tv']:.1f}/s against {base['chattering_tv']:.1f}/s"))
    out += _exo_claims(_pick(rows, "exo", EXO_PERIOD_MS))
    return out


def _exo_claims(r: dict[str, dict[str, Any]]) -> list[Claim]:
    """The exoskeleton's claims: the paper's against both baselines, and the departures."""
    out: list[Claim] = []
    sec, paper = f"exo_{EXO_PERIOD_MS}", "[FSMC-exo]"
    kf, kp = FSMC_EXO_PAPER["FSMC"], FSMC_EXO_PAPER["PID"]
    fs = r.get("FSMC (paper)")
    if fs is not None and "PID (fsmc_exo)" in r:
        fe, pe = fs["tracking_error_pct"], r["PID (fsmc_exo)"]["tracking_error_pct"]
        out.append(Claim("exo_track_paper_pid", sec, paper,
                         "on the exoskeleton the fuzzy SMC tracks shoulder rotation better than the "
                         "paper's PID",
                         fe < pe, f"{fe:.2f} % against {pe:.2f} %; the paper: {kf:.2f} % against {kp:.2f} %"))
        out.append(Claim("exo_ratio_paper", sec, paper,
                         "the fuzzy SMC cuts PID's tracking error by at least the paper's factor",
                         fe / pe <= kf / kp,
                         f"fuzzy SMC / PID {fe / pe:.2f} against the paper's {kf / kp:.2f}"))
    if fs is not None:
        for tag, label, name in (("paper_pid", "PID (fsmc_exo)", "the paper's PID"),
                                 ("tuned_pid", "PID (tuned q3)", "the PID tuned for this plant")):
            base = r.get(label)
            if base is None:
                continue
            if tag == "tuned_pid":
                fe, be = fs["tracking_error_pct"], base["tracking_error_pct"]
                out.append(Claim("exo_track_tuned_pid", sec, paper,
                                 f"the fuzzy SMC tracks shoulder rotation better than {name}", fe < be,
                                 f"{fe:.2f} % against {be:.2f} %"))
            out.append(Claim(f"exo_chatter_{tag}", sec, paper, f"the fuzzy SMC chatters less than {name}",
                             fs["chattering_tv"] < base["chattering_tv"],
                             f"TV summed over the 7 joints {fs['chattering_tv']:.1f}/s against "
                             f"{base['chattering_tv']:.1f}/s"))
    j = EXO_RING_JOINT
    dep, every = r.get("PID (fsmc_exo)"), r.get("PID (fsmc_exo, every joint)")
    if dep is not None and every is not None:
        e_all, e_dep = every["max_err_deg"][j], dep["max_err_deg"][j]
        out.append(Claim("exo_departure_pid", sec, paper,
                         f"the PID's departure is needed: with the paper's D on every joint the held "
                         f"forearm pronation (q{j + 1}) rings past {EXO_RING_DEG:g}°, with the departure "
                         "it does not", e_all > EXO_RING_DEG >= e_dep,
                         f"max |e{j + 1}| {e_all:.2f}° with the paper's gains on every joint, {e_dep:.2f}° "
                         f"with the departure; drive energy {every['energy']:.0f} J against "
                         f"{dep['energy']:.2f} J"))
    dep, every = r.get("FSMC (paper)"), r.get("FSMC (paper, every joint)")
    if dep is not None and every is not None:
        trip = every.get("safe_faults") or []
        out.append(Claim("exo_departure_fsmc", sec, paper,
                         "the position hold is needed: with the fuzzy SMC at the paper's gains on every "
                         "joint a joint not under test reaches its soft limit and SR-5 takes the device to "
                         "the safe state; with those joints held it does not",
                         "JOINT_LIMIT" in trip and dep.get("safe_s") is None,
                         (f"the safe state, {', '.join(trip)} at {every['safe_s']:.3f} s," if trip else
                          "never safe") + " with the fuzzy SMC on every joint; "
                         + ("never safe" if dep.get("safe_s") is None else f"safe at {dep['safe_s']:.3f} s")
                         + " with the other joints held"))
    return out


def failed_assertions(claims: list[Claim]) -> list[Claim]:
    return [c for c in claims if c.asserted and not c.holds]


# -- the document ----------------------------------------------------------------

def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, list):
        return " / ".join(f"{v:.{nd}f}" for v in x)
    return f"{x:.{nd}f}"


def _rank(rows: list[dict[str, Any]], key: str) -> list[str]:
    return [r["label"] for r in sorted(rows, key=lambda r: _sum(r[key]))]


def _claim_lines(a: Any, claims: list[Claim], section: str) -> None:
    for c in claims:
        if c.section == section:
            verdict = "holds" if c.holds else "does not hold"
            mark = " (asserted: `rig reproduce` fails when it does not hold)" if c.asserted else ""
            a(f"- {c.paper}: {c.text} — **{verdict}** ({c.numbers}){mark}.")


def _gains_section(a: Any, rows: list[dict[str, Any]], cal: dict[str, float]) -> None:
    from rig.presets import PRESETS

    used = sorted({(r["controller"], r["preset"]) for r in rows})
    a("")
    a("## Gains used")
    a("")
    a("Firmware parameters of each preset in these runs (SI units; sliding gains in rad/s).")
    tau_max = cal["TAU_MAX"]
    smc_k, pid_kp = PRESETS["SMC"]["paper"]["SMC_K1"], PRESETS["PID"]["paper"]["KP1"]
    pid_1deg = pid_kp * math.radians(1.0)
    a("The papers' own values are the presets `paper` ([GV2019]) and `fsmc_exo` ([FSMC-exo]). Here,")
    a(f"[GV2019]'s SMC switches ±{smc_k:g} N·m, {smc_k / tau_max:.0f} times the motors' {tau_max:.2f} N·m,")
    a(f"and its PID asks {pid_1deg:.3f} N·m for a 1° error, {pid_1deg / tau_max:.1f} times.")
    a("")
    a("| controller | preset | parameters |")
    a("| --- | --- | --- |")
    for ctl, preset in used:
        params = ", ".join(f"{k} = {v:g}" for k, v in PRESETS[ctl][preset].items())
        a(f"| {ctl} | {preset} | {params} |")


def _exo_section(a: Any, rows: list[dict[str, Any]], claims: list[Claim], rel: dict[str, str]) -> None:
    from rig.presets import PRESETS

    sel = [r for r in rows if r["group"] == "exo"]
    if not sel:
        return
    j = EXO_JOINT
    byname = {c.name: c for c in cases()}
    tuned = exo_tuned_pid()
    paper_pid = PRESETS["PID"]["fsmc_exo"]
    a("")
    a(f"## [FSMC-exo] eq. 21 on the exoskeleton: shoulder rotation, {EXO_PERIOD_MS} ms")
    a("")
    a("The paper's experiment on the 7-joint upper-limb exoskeleton (docs/exoskeleton.md, profile")
    a(f"`{EXO_DEVICE}`): eq. 21 at full scale on shoulder internal/external rotation (q3), the")
    a("other joints held at the starting pose by the firmware's position hold, the PID on each")
    a("held joint (`controller.joints = [3]`, docs/scenarios.md; scenarios/exo_shoulder_rotation.toml")
    a("gives the motion and the pose). `exo_pid_*` is the paper's PID (preset `fsmc_exo`: "
      f"{paper_pid['KP1']:g}, {paper_pid['KI1']:g}, {paper_pid['KD1']:g}),")
    a("`exo_fsmc_*` the paper's fuzzy SMC (preset `paper`), both at the 1 ms period only.")
    a("`exo_pid_tuned_*` is the PID tuned for this plant on q3 by the rule the orthosis's PID")
    a(f"follows (docs/tracking.md: ω_n = {TUNE_WN:g} rad/s, ζ = {TUNE_ZETA:g}, K_i = {TUNE_KI_PER_KP:g}·K_p) "
      "on the firmware's")
    a(f"nominal inertia of q3 at the start pose, MODEL_M3 = {tuned['MODEL_M3']:.4g} kg·m²: "
      f"K_p3 = {tuned['KP3']:.4g} N·m/rad,")
    a(f"K_i3 = {tuned['KI3']:.4g} N·m/(rad·s), K_d3 = {tuned['KD3']:.3g} N·m·s/rad; its held joints "
      "are the paper's PID's.")
    a("The `*_every_joint_*` cases run the case's controller on every joint at the paper's gains:")
    a("no joint held, none of the departures below.")
    a(f"Tracking error as in the orthosis's [FSMC-exo] sections: 100·mean|e| / max|θ_d| on q{j + 1}")
    a(f"over 0–{FSMC_EXO_END:g} s (`fsmc_exo_error_pct`, joint {j + 1}); TV is summed over the 7 joints.")
    a("")
    a(f"| case | controller | preset | tracking error q{j + 1} (%) | paper (%) | RMSE q{j + 1} (°) "
      f"| max \\|e\\| q{j + 1} (°) | TV (1/s) | energy (J) | safe state |")
    a("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in sel:
        case = byname.get(r["name"])
        # the paper's number belongs to the paper's gains, not to the PID tuned here
        paper = FSMC_EXO_PAPER[r["controller"]] if case is None or not case.params else None
        safe = ("–" if r.get("safe_s") is None else
                f"{r['safe_s']:.3f} s ({', '.join(r.get('safe_faults') or [])})")
        a(f"| {r['name']} | {r['controller']} | {r['preset']} | {_f(r['tracking_error_pct'], 2)} | "
          f"{_f(paper, 2)} | {_f(r['rmse_deg'][j])} | {_f(r['max_err_deg'][j])} | "
          f"{_f(r['chattering_tv'], 1)} | {_f(r['energy'], 2)} | {safe} |")
    a("")
    _claim_lines(a, claims, f"exo_{EXO_PERIOD_MS}")
    a("")
    a("**Departures from the paper's gains**, on the held joints only (the tested joint q3 runs the")
    a("paper's gains, or the tuned ones), as the scenarios state in their comments (the mechanism);")
    a("the `departure` claims above measure what they are for:")
    a("")
    for r in sel:
        case = byname.get(r["name"])
        if case is None or not case.scenario_params:
            continue
        own = load_scenario(case.scenario).controller.params
        sc_ctl = load_scenario(case.scenario).controller
        given = ", ".join([f"hold_preset = {sc_ctl.hold_preset}"] * (sc_ctl.hold_preset is not None)
                          + [f"{k} = {v:g}" for k, v in own.items()]) or "none"
        a(f"- `{r['name']}` (scenarios/{case.scenario}.toml): {given}.")
    a("")
    a("**The orthosis stand-in is kept.** The `fsmc_exo_*` cases above rerun [FSMC-exo]'s comparison")
    a("on the orthosis (eq. 21 scaled by 1/3 on q1): they are the orthosis's own firmware/plant")
    a("comparison of the two controllers, at both control periods, which these exoskeleton cases do")
    a("not replace.")
    a("")
    a(f"![[FSMC-exo] on the exoskeleton, {EXO_PERIOD_MS} ms]({rel[f'exo_{EXO_PERIOD_MS}']})")


def write_document(rows: list[dict[str, Any]], figs: dict[str, Path], path: Path) -> list[Claim]:
    from rig.presets import PRESETS

    cal = calibration()
    claims = compute_claims(rows)
    rel = {k: v.relative_to(path.parent).as_posix() for k, v in figs.items()}
    lines: list[str] = []
    a = lines.append
    a("# The papers' comparisons, rerun on this plant")
    a("")
    a("Generated by `rig reproduce` — do not edit by hand. Every number comes from a lockstep")
    a("closed-loop run against the native firmware in the run that wrote this page;")
    a("metric definitions: [metrics.md](metrics.md); gains: `rig/presets.py` (`tuned`, and")
    a("the papers' values as `paper`/`fsmc_exo`). Each orthosis comparison runs at the paper")
    a("board's 10 ms control period and at 1 ms (the exoskeleton's at 1 ms only), and every")
    a("PID comparison twice: with the paper's gains")
    a("and with the PID tuned for this plant, so that no controller is compared only against a")
    a("baseline that saturates. The plant is not the authors' plant: what must reproduce is the")
    a("ranking and the behaviour. Every claim below is computed from these runs (**holds** or")
    a("**does not hold**, with the numbers).")
    a("")
    a("The firmware's sustained-overcurrent (SR-2) and interaction-torque (SR-6) supervisors are")
    a("off in these runs, as the papers' firmware had none (docs/safety.md verifies them).")
    a("")
    asserted = [c for c in claims if c.asserted]
    bad = failed_assertions(claims)
    a("**Exit status.** `rig reproduce` exits 1 when a run fails or when one of the claims marked")
    a("*asserted* does not hold — the behaviour this project asserts reproduces on this plant")
    a(f"({', '.join(f'`{k}`' for k in ASSERTED)}, in `rig/reproduce.py`); the other claims are")
    a(f"findings, reported either way. In this run {len(asserted) - len(bad)} of {len(asserted)} "
      f"asserted claims hold" + (": " + "; ".join(f"{c.section} {c.key}" for c in bad) + " do not."
                                 if bad else "."))
    for per in PERIODS:
        sel = [r for r in rows if r["group"] == "fig5" and r["period_ms"] == per]
        if not sel:
            continue
        a("")
        a(f"## [GV2019] Fig. 5–7: tracking without resistance, {per} ms")
        a("")
        a("| controller | preset | RMSE q1 / q2 (°) | max \\|e\\| q1 / q2 (°) | energy (J) | TV (1/s) "
          "| HF power > 10 Hz q1 / q2 |")
        a("| --- | --- | --- | --- | --- | --- | --- |")
        for r in sel:
            a(f"| {r['label']} | {r['preset']} | {_f(r['rmse_deg'])} | {_f(r['max_err_deg'])} | "
              f"{_f(r['energy'], 2)} | {_f(r['chattering_tv'], 1)} | {_f(r['chattering_hf_fraction'], 2)} |")
        a("")
        main3 = [r for r in sel if r["label"] in ("PID (tuned)", "PID (paper)", "SMC", "ASMC")]
        a(f"Ranking by RMSE (sum over joints): {' < '.join(_rank(main3, 'rmse_deg'))}; by chattering: "
          f"{' < '.join(_rank(main3, 'chattering_tv'))}; by energy: {' < '.join(_rank(main3, 'energy'))}.")
        sta_l = PRESETS["ASMC"]["tuned" if per == 1 else "tuned_10ms"]["STA_L"]
        a("ASMC+STA is the output-feedback variant (δ_b from the super-twisting differentiator,")
        a(f"[GV2019] eq. 44–48, L = {sta_l:g} rad/s²), shown beside the ranking.")
        a("")
        _claim_lines(a, claims, f"fig5_{per}")
        if not all(c.holds for c in claims if c.section == f"fig5_{per}"):
            a("")
            a("Probable reasons (an explanation, not measured by these runs): the gearbox's Coulomb")
            a(f"friction ({cal['MODEL_FRIC_C'] * 1e3:.0f} mN·m at the joint) and gravity on the phantom are")
            a("the main loads, and the firmware measures angle through a potentiometer quantised at")
            a(f"{cal['POT1_DEG_PER_COUNT']:.3f}° a count. A PID's integral removes the static load at low")
            a("gain; the sliding-mode controllers hold it with their switching term, whose boundary")
            a("layer turns the quantisation noise of the speed estimate into duty activity.")
            if per != 1:
                e10, e1 = PRESETS["ASMC"]["tuned_10ms"]["ASMC_EPS_S"], PRESETS["ASMC"]["tuned"]["ASMC_EPS_S"]
                a(f"At {per} ms the adaptive SMC runs with a wider boundary layer (ε_s = {e10:g} against")
                a(f"{e1:g} at 1 ms, presets `tuned_10ms` and `tuned`), which the longer period needs for")
                a("stability and which costs it tracking.")
        a("")
        a(f"![Fig. 5 tracking, {per} ms]({rel[f'fig5_{per}']})")
        a("")
        a(f"![Fig. 6 zoom, {per} ms]({rel[f'fig6_{per}']})")
    _gains_section(a, rows, cal)
    for push in ("gradual", "fast"):
        for per in PERIODS:
            sel = [r for r in rows if r["group"] == f"fig8_{push}" and r["period_ms"] == per]
            if not sel:
                continue
            sc = load_scenario(f"patient_push_{push}")
            fx = next(f for f in sc.fixtures if f.type == "patient_push")
            from sim.urdf import Gimbal
            from virtual_device import load_profile

            hc = Gimbal.from_profile(load_profile()).hc
            a("")
            a(f"## [GV2019] Fig. {8 if push == 'gradual' else 9}: {push} patient push held "
              f"{fx.params['hold']:g} s, {per} ms")
            a("")
            a(f"A resisting patient (K_st = {fx.params['stiffness']:g} N/m at the head, "
              f"≈ {fx.params['stiffness'] * hc * hc:.1f} N·m/rad at q1) engages at {fx.params['start']:g} s")
            a(f"({fx.params['rise']:g} s rise), holds {fx.params['hold']:g} s and is released, while the "
              "therapy moves q1 to")
            a("20° and back. *impedance* is the adaptive SMC with eq. 5–7 in hold mode (the paper's")
            a("figures), *yield* lets q_d follow the patient, *no impedance* keeps w = 1. The papers")
            a("compare no PID here: the claims are about the impedance part.")
            a("")
            a(f"| variant | peak interaction torque (N·m) | w min | q1 range while w < {W_HANDOVER} (°) "
              "| max \\|e\\| from 2 s after release (°) |")
            a("| --- | --- | --- | --- | --- |")
            for r in sel:
                a(f"| {r['label']} | {_f(r['peak_interaction_nm'])} | {_f(r['w_min'], 2)} | "
                  f"{_f(r['held_range_deg'], 2)} | {_f(r['err_2s_after_release_deg'], 2)} |")
            a("")
            _claim_lines(a, claims, f"fig8_{push}_{per}")
            a("")
            a(f"![Fig. {8 if push == 'gradual' else 9}, {per} ms]({rel[f'fig8_{push}_{per}']})")
    for per in PERIODS:
        sel = [r for r in rows if r["group"] == "fsmc_exo" and r["period_ms"] == per]
        if not sel:
            continue
        a("")
        a(f"## [FSMC-exo] eq. 21: PID vs fuzzy SMC, {per} ms")
        a("")
        a("The trajectory on q1 scaled by 1/3 to the orthosis's range (45/60/30° → 15/20/10°),")
        a("given at its extrema and joined by half cosines (exact between extrema). Average")
        a(f"tracking error, interpreted as 100·mean|e| / max|θ_d| over 0–{FSMC_EXO_END:g} s. The paper's")
        a("numbers are for its PID and its fuzzy SMC on its exoskeleton.")
        a("")
        a("| controller | preset | tracking error (%) | paper (%) | RMSE q1 (°) | TV (1/s) | energy (J) |")
        a("| --- | --- | --- | --- | --- | --- | --- |")
        for r in sel:
            paper = FSMC_EXO_PAPER[r["controller"]] if r["preset"] in ("fsmc_exo", "tuned") and \
                (r["controller"] == "FSMC" or r["preset"] == "fsmc_exo") else None
            a(f"| {r['controller']} | {r['preset']} | {_f(r['tracking_error_pct'], 2)} | "
              f"{_f(paper, 2)} | {_f(r['rmse_deg'][0])} | {_f(r['chattering_tv'], 1)} | "
              f"{_f(r['energy'], 2)} |")
        a("")
        _claim_lines(a, claims, f"fsmc_exo_{per}")
        a("")
        a(f"![[FSMC-exo], {per} ms]({rel[f'fsmc_exo_{per}']})")
    _exo_section(a, rows, claims, rel)
    a("")
    docstamp.write(path, "\n".join(lines) + "\n", "rig.reproduce")
    return claims


def reproduce(out_dir: Path, doc: Path = DOC, firmware: str | None = None, only: str | None = None,
              progress: bool = True, link: str = "pty") -> tuple[list[dict[str, Any]], list[Claim]]:
    """Run the cases, write the document; (rows, the claims computed from them)."""
    todo = [c for c in cases() if only is None or fnmatch.fnmatch(c.name, only)]
    if not todo:
        raise RigError(f"--cases {only!r} matches no case; cases: {', '.join(c.name for c in cases())}")
    rows: list[dict[str, Any]] = []
    logs: dict[str, Log] = {}
    for i, case in enumerate(todo, 1):
        if progress:
            sys.stderr.write(f"  [{i}/{len(todo)}] {case.name}\n")
            sys.stderr.flush()
        row, log = run_case(case, out_dir, firmware, link)
        rows.append(row)
        logs[case.name] = log
    figdir = doc.parent / "figures"
    figs: dict[str, Path] = {}
    for per in PERIODS:
        if any(r["group"] == "fig5" and r["period_ms"] == per for r in rows):
            f5, f6 = _fig_fig5(rows, logs, per, figdir)
            figs[f"fig5_{per}"], figs[f"fig6_{per}"] = f5, f6
        for push in ("gradual", "fast"):
            if any(r["group"] == f"fig8_{push}" and r["period_ms"] == per for r in rows):
                figs[f"fig8_{push}_{per}"] = _fig_fig8(rows, logs, f"fig8_{push}", per, figdir)
        if any(r["group"] == "fsmc_exo" and r["period_ms"] == per for r in rows):
            figs[f"fsmc_exo_{per}"] = _fig_fsmc_exo(rows, logs, per, figdir)
    if any(r["group"] == "exo" for r in rows):
        figs[f"exo_{EXO_PERIOD_MS}"] = _fig_exo(rows, logs, figdir)
    claims = write_document(rows, figs, doc)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "reproduction.json").write_text(json.dumps(as_json(rows, claims), indent=2))
    return rows, claims


JSON_KEYS = ("name", "controller", "rmse_deg", "max_err_deg", "tracking_error_pct", "energy",
             "chattering_tv", "peak_interaction_nm")


def as_json(rows: list[dict[str, Any]], claims: list[Claim] | None = None) -> dict[str, Any]:
    return {"cases": [{k: r[k] for k in JSON_KEYS} | {"period_ms": r["period_ms"], "preset": r["preset"]}
                      for r in rows],
            "claims": [{"key": c.key, "section": c.section, "paper": c.paper, "claim": c.text,
                        "holds": c.holds, "numbers": c.numbers, "asserted": c.asserted}
                       for c in claims or []]}
