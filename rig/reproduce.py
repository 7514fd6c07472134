"""``rig reproduce``: the papers' comparisons, rerun on this plant, written up.

Three comparisons, each at the paper board's 10 ms control period and at 1 ms:

- seed-1 Fig. 5-7: simultaneous lateral and frontal therapy, no resistance,
  PID vs first-order SMC vs adaptive SMC;
- seed-1 Fig. 8-9: a gradual and a fast patient push, held 5 s, released:
  adaptive SMC with the impedance part (hold; and yield) vs without it;
- seed-2 eq. 21: the sinusoid on q1 scaled by 1/3, PID (8.5, 3.8, 1.2) vs
  fuzzy SMC.

Every run is a lockstep closed loop against the native firmware; all
numbers in docs/reproduction.md come from the run that wrote it.
"""

from __future__ import annotations

import fnmatch
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rig.loop import Run
from rig.metrics import compute_metrics
from rig.recorder import Log, read_log
from rig.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reproduction.md"
PERIODS = (10, 1)
PUSH_WINDOW = (2.0, 9.1)  # s: from the push's start to the end of its release
SEED2_END = 15.0
SEED2_PAPER = {"PID": 11.42, "FSMC": 4.15}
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


def cases() -> list[Case]:
    out: list[Case] = []
    for per in PERIODS:
        asmc_preset = "tuned" if per == 1 else "tuned_10ms"
        for ctl, preset in (("PID", "tuned"), ("SMC", "tuned"), ("ASMC", asmc_preset)):
            out.append(Case(f"fig5_{ctl.lower()}_{per}ms", "fig5", "seed1_fig5_therapy", ctl, preset, per,
                            label=ctl))
        # the output-feedback variant: delta_b from the super-twisting differentiator (eq. 44-48)
        out.append(Case(f"fig5_asmc_sta_{per}ms", "fig5", "seed1_fig5_therapy", "ASMC", asmc_preset, per,
                        label="ASMC+STA", differentiator="sta"))
        for push in ("gradual", "fast"):
            for variant, params in (("impedance", {}), ("yield", {"ASMC_YIELD": 1.0}),
                                    ("no_impedance", {"IMP_ENABLE": 0.0})):
                # the paper's firmware has no interaction-torque supervisor (SR-6): switch
                # it off so that the controllers themselves are compared
                out.append(Case(f"fig8_{push}_{variant}_{per}ms", f"fig8_{push}", f"patient_push_{push}",
                                "ASMC", asmc_preset, per, {**params, **NO_SUPERVISORS},
                                label=variant.replace("_", " ")))
        for ctl, preset in (("PID", "seed2"), ("FSMC", "tuned")):
            out.append(Case(f"seed2_{ctl.lower()}_{per}ms", "seed2", "seed2_sinusoid", ctl, preset, per,
                            label=f"{ctl} ({preset})"))
    return out


def seed2_error_pct(log: Log, end: float = SEED2_END) -> float:
    """seed-2's average tracking error, interpreted (spec/controllers.md) as
    100 mean|e| / max|theta_d| on q1 over [0, end]."""
    t = log.ticks
    sel = t["t"] <= end
    e = np.abs(t["q"][sel, 0] - t["q_ref"][sel, 0])
    return float(100.0 * e.mean() / np.abs(t["q_ref"][sel, 0]).max())


def run_case(case: Case, out_dir: Path, firmware: str | None,
             link: str = "pty") -> tuple[dict[str, Any], Log]:
    sc = load_scenario(case.scenario)
    sc.controller.name = case.controller
    sc.controller.preset = case.preset
    sc.controller.params = {**NO_SUPERVISORS, **case.params}
    sc.controller.differentiator = case.differentiator
    sc.firmware.control_period_ms = case.period_ms
    res = Run(sc, out_dir / case.name, firmware=firmware, link=link).execute()
    if res.error:
        raise RuntimeError(f"{case.name}: {res.error}")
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
    if case.group == "seed2":
        row["tracking_error_pct"] = seed2_error_pct(log)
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
    fig.suptitle(f"seed-1 Fig. 5: tracking without resistance, {per} ms control period")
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
    fig.suptitle(f"seed-1 Fig. 6 (zoom, 3.5-5 s): error and control signal, {per} ms")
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
    fig.suptitle(f"seed-1 Fig. {8 if push == 'gradual' else 9}: {push} push held 5 s (shaded), {per} ms")
    return _save(fig, figdir / f"{group}_{per}ms.png")


def _fig_seed2(rows: list[dict[str, Any]], logs: dict[str, Log], per: int, figdir: Path) -> Path:
    sel = [r for r in rows if r["group"] == "seed2" and r["period_ms"] == per]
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
    fig.suptitle(f"seed-2 eq. 21: PID vs fuzzy SMC, {per} ms")
    return _save(fig, figdir / f"seed2_{per}ms.png")


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# -- the document ----------------------------------------------------------------

def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, list):
        return " / ".join(f"{v:.{nd}f}" for v in x)
    return f"{x:.{nd}f}"


def _rank(rows: list[dict[str, Any]], key: str) -> list[str]:
    return [r["label"] for r in sorted(rows, key=lambda r: (r[key] if not isinstance(r[key], list)
                                                           else sum(r[key])))]


def _gains_section(a: Any, rows: list[dict[str, Any]]) -> None:
    from rig.presets import PRESETS

    used = sorted({(r["controller"], r["preset"]) for r in rows})
    a("")
    a("## Gains used")
    a("")
    a("Firmware parameters of each preset in these runs (SI units; sliding gains in rad/s).")
    a("The papers' own values are the presets `paper` (seed-1) and `seed2`; on this plant")
    a("they would ask several times the motors' 0.29 N·m.")
    a("")
    a("| controller | preset | parameters |")
    a("| --- | --- | --- |")
    for ctl, preset in used:
        params = ", ".join(f"{k} = {v:g}" for k, v in PRESETS[ctl][preset].items())
        a(f"| {ctl} | {preset} | {params} |")


def write_document(rows: list[dict[str, Any]], figs: dict[str, Path], path: Path) -> None:
    rel = {k: v.relative_to(path.parent).as_posix() for k, v in figs.items()}
    lines: list[str] = []
    a = lines.append
    a("# The papers' comparisons, reproduced on this plant")
    a("")
    a("Generated by `rig reproduce` — do not edit by hand. Every number comes from a lockstep")
    a("closed-loop run against the native firmware in the run that wrote this page;")
    a("metric definitions: [metrics.md](metrics.md); gains: `rig/presets.py` (`tuned`, and")
    a("the papers' values as `paper`/`seed2`). Each comparison runs at the paper board's")
    a("10 ms control period and at 1 ms. The plant is not the authors' plant: what must")
    a("reproduce is the ranking and the behaviour, and where it does not, the reason is given.")
    a("")
    a("The firmware's sustained-overcurrent (SR-2) and interaction-torque (SR-6) supervisors are")
    a("off in these runs, as the papers' firmware had none (docs/safety.md verifies them). With them")
    a("on, *no impedance* in Fig. 8–9 ends in the safe state (it forces the patient past 0.25 N·m),")
    a("and so do seed-2's PID at 10 ms and the output-feedback ASMC+STA (their duty saturates and")
    a("the current stays above 0.6 A for more than 200 ms).")
    for per in PERIODS:
        sel = [r for r in rows if r["group"] == "fig5" and r["period_ms"] == per]
        if not sel:
            continue
        a("")
        a(f"## seed-1 Fig. 5–7: tracking without resistance, {per} ms")
        a("")
        a("| controller | preset | RMSE q1 / q2 (°) | max \\|e\\| q1 / q2 (°) | energy (J) | TV (1/s) "
          "| HF power > 10 Hz q1 / q2 |")
        a("| --- | --- | --- | --- | --- | --- | --- |")
        for r in sel:
            a(f"| {r['label']} | {r['preset']} | {_f(r['rmse_deg'])} | {_f(r['max_err_deg'])} | "
              f"{_f(r['energy'], 2)} | {_f(r['chattering_tv'], 1)} | {_f(r['chattering_hf_fraction'], 2)} |")
        a("")
        main3 = [r for r in sel if r["label"] in ("PID", "SMC", "ASMC")]
        by_rmse = _rank(main3, "rmse_deg")
        by_tv = _rank(main3, "chattering_tv")
        by_e = _rank(main3, "energy")
        a(f"Ranking by RMSE (sum over joints): {' < '.join(by_rmse)}; by chattering: "
          f"{' < '.join(by_tv)}; by energy: {' < '.join(by_e)}. ASMC+STA is the output-feedback")
        a("variant (δ_b from the super-twisting differentiator, seed-1 eq. 44–48, L = 300 rad/s²),")
        a("shown beside the ranking.")
        a("")
        claims = []
        claims.append(("tracks better than PID and SMC", by_rmse[0] == "ASMC"))
        claims.append(("chatters less than SMC", by_tv.index("ASMC") < by_tv.index("SMC")))
        claims.append(("uses less energy than both", by_e[0] == "ASMC"))
        for text, ok in claims:
            verdict = "reproduced" if ok else "not reproduced"
            a(f"- seed-1's claim that the adaptive SMC {text}: **{verdict}**.")
        if not all(ok for _, ok in claims):
            a("")
            a("Why this plant differs: the gearbox's Coulomb friction (35 mN·m at the joint) and")
            a("gravity on the phantom are the main loads, and the firmware measures angle through a")
            a("300° potentiometer quantised at 0.073° per count. PID's integral removes the static")
            a("load at low gain, so it needs little energy; the sliding-mode controllers hold the")
            a("load with their switching term, whose boundary layer turns the quantisation noise of")
            a("the speed estimate into duty activity (chattering and energy). At 10 ms the boundary")
            a("layer must widen for stability (K·T/ε_s < 1), which costs the adaptive SMC its")
            a("tracking advantage.")
        a("")
        a(f"![Fig. 5 tracking, {per} ms]({rel[f'fig5_{per}']})")
        a("")
        a(f"![Fig. 6 zoom, {per} ms]({rel[f'fig6_{per}']})")
    _gains_section(a, rows)
    for push in ("gradual", "fast"):
        for per in PERIODS:
            sel = [r for r in rows if r["group"] == f"fig8_{push}" and r["period_ms"] == per]
            if not sel:
                continue
            a("")
            a(f"## seed-1 Fig. {8 if push == 'gradual' else 9}: {push} patient push held 5 s, {per} ms")
            a("")
            a("A resisting patient (K_st = 100 N/m at the head, ≈ 1.2 N·m/rad at q1) engages at 2 s")
            rise = "2 s" if push == "gradual" else "0.2 s"
            a(f"({rise} rise), holds 5 s, releases at 9 s, while the therapy moves q1 to")
            a("20° and back. *impedance* is the adaptive SMC with eq. 5–7 in hold mode (the paper's")
            a("figures), *yield* lets q_d follow the patient, *no impedance* keeps w = 1.")
            a("")
            a("| variant | peak interaction torque (N·m) | w min | q1 range while w < 0.05 (°) "
              "| max \\|e\\| from 2 s after release (°) |")
            a("| --- | --- | --- | --- | --- |")
            for r in sel:
                a(f"| {r['label']} | {_f(r['peak_interaction_nm'])} | {_f(r['w_min'], 2)} | "
                  f"{_f(r['held_range_deg'], 2)} | {_f(r['err_2s_after_release_deg'], 2)} |")
            imp = next(r for r in sel if r["label"] == "impedance")
            non = next(r for r in sel if r["label"] == "no impedance")
            a("")
            ok = non["peak_interaction_nm"] > imp["peak_interaction_nm"]
            a(f"- With the impedance part the orthosis stops forcing the patient (w → {imp['w_min']:.2f}, "
              f"position held) and resumes after release; without it the controller keeps forcing: "
              f"peak {non['peak_interaction_nm']:.3f} N·m against {imp['peak_interaction_nm']:.3f} N·m — "
              f"**{'reproduced' if ok else 'not reproduced'}**.")
            a("")
            a(f"![Fig. {8 if push == 'gradual' else 9}, {per} ms]({rel[f'fig8_{push}_{per}']})")
    for per in PERIODS:
        sel = [r for r in rows if r["group"] == "seed2" and r["period_ms"] == per]
        if not sel:
            continue
        a("")
        a(f"## seed-2 eq. 21: PID vs fuzzy SMC, {per} ms")
        a("")
        a("The trajectory on q1 scaled by 1/3 to the orthosis's range (45/60/30° → 15/20/10°),")
        a("given at its extrema and joined by half cosines (exact between extrema). Average")
        a("tracking error, interpreted as 100·mean|e| / max|θ_d| over 0–15 s.")
        a("")
        a("| controller | preset | tracking error (%) | paper (%) | RMSE q1 (°) | TV (1/s) | energy (J) |")
        a("| --- | --- | --- | --- | --- | --- | --- |")
        for r in sel:
            a(f"| {r['controller']} | {r['preset']} | {_f(r['tracking_error_pct'], 2)} | "
              f"{SEED2_PAPER[r['controller']]:.2f} | {_f(r['rmse_deg'][0])} | {_f(r['chattering_tv'], 1)} | "
              f"{_f(r['energy'], 2)} |")
        pid = next(r for r in sel if r["controller"] == "PID")
        fs = next(r for r in sel if r["controller"] == "FSMC")
        ok = fs["tracking_error_pct"] < pid["tracking_error_pct"]
        a("")
        a(f"- Fuzzy SMC tracks better than seed-2's PID: **{'reproduced' if ok else 'not reproduced'}** "
          f"({fs['tracking_error_pct']:.2f} % against {pid['tracking_error_pct']:.2f} %; the paper "
          f"4.15 % against 11.42 % on its exoskeleton).")
        more = fs["chattering_tv"] > pid["chattering_tv"]
        a(f"- Chattering: the fuzzy SMC's TV is {fs['chattering_tv']:.0f}/s against PID's "
          f"{pid['chattering_tv']:.0f}/s" + (" — seed-2's 'visibly less chattering' is not reproduced here: "
          "the switching term acts on the quantised speed estimate." if more else "."))
        a("")
        a(f"![seed-2, {per} ms]({rel[f'seed2_{per}']})")
    a("")
    path.write_text("\n".join(lines) + "\n")


def reproduce(out_dir: Path, doc: Path = DOC, firmware: str | None = None, only: str | None = None,
              progress: bool = True, link: str = "pty") -> list[dict[str, Any]]:
    todo = [c for c in cases() if only is None or fnmatch.fnmatch(c.name, only)]
    if not todo:
        raise ValueError(f"no case matches {only!r}; cases: {', '.join(c.name for c in cases())}")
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
        if any(r["group"] == "seed2" and r["period_ms"] == per for r in rows):
            figs[f"seed2_{per}"] = _fig_seed2(rows, logs, per, figdir)
    write_document(rows, figs, doc)
    (out_dir / "reproduction.json").write_text(json.dumps({"cases": rows}, indent=2))
    return rows


JSON_KEYS = ("name", "controller", "rmse_deg", "max_err_deg", "tracking_error_pct", "energy",
             "chattering_tv", "peak_interaction_nm")


def as_json(rows: list[dict[str, Any]]) -> dict[str, Any]:
    return {"cases": [{k: r[k] for k in JSON_KEYS} | {"period_ms": r["period_ms"], "preset": r["preset"]}
                      for r in rows]}
