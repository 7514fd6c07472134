"""``rig validate-estimator``: the estimators against the simulator's ground truth.

Each case is one closed-loop lockstep run; the estimators then run offline
on exactly the counts the firmware received. Monte-Carlo seeds re-draw the
sensor noise on the same ground truth (the sensor models of virtual_device,
fresh seeds), so NEES and NIS are averaged over M independent measurement
sequences without M closed-loop runs.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rig import docstamp
from rig.estimator import (
    IMM_MODES,
    Q_MODEL,
    Q_TAU,
    Estimates,
    Mode,
    device_model,
    drivetrain,
    duty_in_effect,
    estimate_run,
    estimate_torque_run,
    offline_params,
    pot_angles,
    run_directional,
    torque_device_masses,
)
from rig.faults import parse_fault
from rig.loop import Run
from rig.recorder import Log, read_log
from rig.scenario import FixtureConfig, Scenario, load_scenario
from virtual_device import Profile, VirtualDevice, load_profile
from virtual_device.profile import profile_from_text

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "estimator.md"
ESTIMATORS = ("kf", "kf_firmware", "smoothed", "omega_map", "momentum")
NO_SR6 = {"INTERACTION_LIMIT_NM": 100.0}
SKIP = 200  # ticks of filter start-up left out of NEES, NIS and coverage

# the goals the matrix is held to (issue 12.5); `rig validate-estimator` exits 1 when one fails
GOAL_RMSE_PCT = 10.0  # KF RMSE, % of the peak interaction torque, push cases with the device running
GOAL_RISE_MS = 50.0  # KF 90 % rise on the force step
GOAL_COVERAGE = (0.90, 0.98)  # fraction of ticks with |error| <= 2 sigma (95 % for a consistent filter)
PUSH_STIFFNESS = 40.0  # N/m: a push the device carries without its overcurrent supervisor tripping


def chi2_bounds(dof_per_sample: int, samples: float, p: float = 0.95) -> tuple[float, float]:
    """Two-sided p bounds of the mean of ``samples`` independent chi^2(dof) variables:
    chi^2(dof * samples) quantiles / samples (Bar-Shalom, Li, Kirubarajan 2001, Sec. 5.4).
    ``samples`` may be an effective sample size (not an integer)."""
    from scipy.stats import chi2

    n = dof_per_sample * samples
    a = (1.0 - p) / 2.0
    return float(chi2.ppf(a, n) / samples), float(chi2.ppf(1.0 - a, n) / samples)


ESS_WINDOW_C = 10.0  # the Bartlett window's lag: the smallest L >= ESS_WINDOW_C * tau_int(L)


def effective_sample_size(x: np.ndarray, c: float = ESS_WINDOW_C) -> dict[str, float]:
    """How many independent samples the mean of ``x`` is worth: (K,) one series, or (K, M) K
    ticks of M Monte-Carlo seeds that share one ground truth (so the seeds are not independent
    either where the error is the model's, not the noise's).

    Var(mean) = gamma0 * tau_int / K, with gamma0 the variance of the seed-averaged series and
    tau_int = 1 + 2 sum_{l<L} (1 - l/L) rho(l) its integrated autocorrelation time, estimated
    with the Bartlett (triangular) lag window (Priestley 1981, Spectral Analysis and Time Series,
    Sec. 6.2.3: the spectral density at zero frequency); the lag L is the smallest with
    L >= c * tau_int(L) (the automatic window of Madras & Sokal 1988, J. Stat. Phys. 50), at most
    K / 2. N_eff = var(x) / Var(mean): K * M for white noise and independent seeds, K (1 - r) /
    (1 + r) for an AR(1) series of coefficient r. Returned: n_eff, tau_int (ticks), m_eff (the
    seeds' worth: var(x) / gamma0, between 1 and M) and the lag L."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    k, m = a.shape
    if k < 4:
        raise ValueError(f"effective_sample_size: {k} samples in time; it needs at least 4")
    v = float(a.var())
    ybar = a.mean(axis=1)
    y = ybar - ybar.mean()
    g0 = float(np.mean(y * y))
    if v <= 0.0 or g0 <= 0.0:
        return {"n_eff": float(k * m), "tau_int": 1.0, "m_eff": float(m), "lag": 1.0}
    nfft = 1 << int(np.ceil(np.log2(2 * k)))
    f = np.fft.rfft(y, nfft)
    acov = np.fft.irfft(f * np.conj(f), nfft)[:k] / k  # biased estimator: positive definite
    rho = acov / acov[0]
    lags = np.arange(k)
    s1, s2 = np.cumsum(rho[1:]), np.cumsum(lags[1:] * rho[1:])  # sums over 1..L-1 at index L-2
    big_l = lags[2:] if k > 2 else lags
    tau = 1.0 + 2.0 * (s1[: len(big_l)] - s2[: len(big_l)] / big_l)  # tau_int(L), L = 2..K-1
    ok = np.flatnonzero((big_l >= c * tau) | (big_l >= k // 2))
    i = int(ok[0]) if len(ok) else len(big_l) - 1
    tau_int = max(float(tau[i]), 1.0 / k)
    m_eff = min(max(v / g0, 1.0), float(m))
    n_eff = min(k * m_eff / tau_int, float(k * m))
    return {"n_eff": n_eff, "tau_int": tau_int, "m_eff": m_eff, "lag": float(big_l[i])}


REGIMES = ("stuck", "driving", "back-driven")  # DirectionalKf's regime codes 0, 1, 2
HOLD_AGES = (0.0, 0.05, 0.2, 1.0, 3.0, math.inf)  # s since the joint stopped: hold_age_profile's bins


MOVING = 1e-3  # rad/s: the plant's joint moves (a count of the pot, 1.3 mrad, in about a second)


def regime_decomposition(e: np.ndarray, cov: np.ndarray, regime: np.ndarray,
                         omega: np.ndarray | None = None) -> list[dict[str, Any]]:
    """Where the NEES comes from: over the ticks of each regime the filter was in (``regime``
    (K, S), 0 stuck, 1 driving, 2 back-driven), their share of the K*S samples, the mean NEES,
    the mean e_i^2 / P_ii of each state (1 for a consistent filter) and tau_ext's rms error and
    rms sigma; ``e`` (K, S, 3) the errors, ``cov`` (K, S, 3, 3) the covariance the filter reports.
    With the plant's ``omega`` (K,), ``moving`` is the fraction of the regime's samples in which
    the joint moved faster than MOVING. A regime the run never entered has share 0 and None for
    the rest."""
    e, cov, regime = np.asarray(e), np.asarray(cov), np.asarray(regime)
    if e.shape[:2] != regime.shape or cov.shape[:2] != regime.shape:
        raise ValueError(f"regime_decomposition: e {e.shape}, cov {cov.shape} and regime {regime.shape} "
                         "must share their (K, S) ticks and lanes")
    nees = np.einsum("ksi,ksij,ksj->ks", e, np.linalg.inv(cov), e)
    out = []
    for code, name in enumerate(REGIMES):
        m = regime == code
        row: dict[str, Any] = {"regime": name, "share": float(np.mean(m)), "nees": None, "e2_over_p": None,
                               "tau_rms_error": None, "tau_rms_sigma": None, "moving": None}
        if m.any():
            row.update(
                nees=float(nees[m].mean()),
                e2_over_p=[float(np.mean(e[..., i][m] ** 2 / cov[..., i, i][m])) for i in range(3)],
                tau_rms_error=float(np.sqrt(np.mean(e[..., 2][m] ** 2))),
                tau_rms_sigma=float(np.sqrt(np.mean(cov[..., 2, 2][m]))))
            if omega is not None:
                fast = np.broadcast_to((np.abs(np.asarray(omega)) > MOVING)[:, None], m.shape)
                row["moving"] = float(np.mean(fast[m]))
        out.append(row)
    return out


def hold_age_profile(err: np.ndarray, var: np.ndarray, regime: np.ndarray, dt: float,
                     edges: tuple[float, ...] = HOLD_AGES) -> list[dict[str, Any]]:
    """While the gear is stuck, tau_ext's rms error against its rms sigma by the hold's age (the
    time since the joint stopped, 0 at the first stuck tick, restarting at every stop): ``err``,
    ``var`` and ``regime`` are (K, S); bins [edges[i], edges[i+1]) s, each with its share of the
    K*S samples. A held error that stays put while sigma grows is a consider variance growing
    faster than the patient's torque changes."""
    err, var, regime = np.asarray(err), np.asarray(var), np.asarray(regime)
    stuck = regime == 0
    age = np.zeros(regime.shape)
    for k in range(1, len(regime)):
        age[k] = np.where(stuck[k] & stuck[k - 1], age[k - 1] + dt, 0.0)
    out = []
    for a, b in itertools.pairwise(edges):
        m = stuck & (age >= a - 1e-12) & (age < b - 1e-12)
        out.append({"from_s": a, "to_s": b, "share": float(np.mean(m)),
                    "tau_rms_error": float(np.sqrt(np.mean(err[m] ** 2))) if m.any() else None,
                    "tau_rms_sigma": float(np.sqrt(np.mean(var[m]))) if m.any() else None})
    return out


def _push(stiffness: float,
          attachment: tuple[float, float, float] | None = None) -> Callable[[Scenario], None]:
    def edit(sc: Scenario) -> None:
        fixtures = []
        for f in sc.fixtures:
            if f.type == "patient_push":
                params = {**f.params, "stiffness": stiffness}
                if attachment is not None:
                    params["attachment"] = attachment
                f = FixtureConfig(f.type, params)
            fixtures.append(f)
        sc.fixtures = fixtures

    return edit


def _spring(scale: float) -> Callable[[Scenario], None]:
    def edit(sc: Scenario) -> None:
        k = load_profile(sc.profile).number("phantom.stiffness")
        sc.fixtures = [FixtureConfig(f.type, {**f.params, "stiffness": scale * k})
                       if f.type == "spring_phantom" else f for f in sc.fixtures]

    return edit


def _force_step(sc: Scenario) -> None:
    sc.fixtures = [f for f in sc.fixtures if f.type == "spring_phantom"] + [
        FixtureConfig("patient_force", {"profile": "step", "amplitude": 1.0, "direction": (0.0, 1.0, 0.0),
                                        "start": 2.0, "duration": 3.0})]
    sc.criteria = []


def _sinusoid_push(sc: Scenario) -> None:
    sc.controller.name, sc.controller.preset = "PID", "tuned"
    sc.fixtures = [*sc.fixtures, FixtureConfig("patient_push", {"stiffness": PUSH_STIFFNESS, "start": 2.0,
                                                                "rise": 2.0, "hold": 5.0, "fall": 0.1})]


@dataclass
class Case:
    name: str
    scenario: str
    description: str
    group: str = "headline"  # headline: the device must keep running; generalisation; stress
    params: dict[str, float] = field(default_factory=dict)
    faults: tuple[str, ...] = ()
    edit: Callable[[Scenario], None] | None = None
    step_at: float | None = None  # s: a step-like push starts here (rise time)
    current_sensor: str = "phidgets"
    push: bool = False  # the RMSE goal applies (a push case)


CASES = [
    Case("push_gradual", "patient_push_gradual",
         f"gradual push (2 s rise), K_st = {PUSH_STIFFNESS:g} N/m, PID",
         params=NO_SR6, edit=_push(PUSH_STIFFNESS), push=True),
    Case("push_fast", "patient_push_fast", f"fast push (0.2 s rise), K_st = {PUSH_STIFFNESS:g} N/m, PID",
         params=NO_SR6, edit=_push(PUSH_STIFFNESS), push=True),
    Case("vnh5019_sense", "patient_push_gradual", "gradual push, current from the VNH5019's sense pin",
         params=NO_SR6, edit=_push(PUSH_STIFFNESS), current_sensor="vnh5019", push=True),
    Case("force_step", "tremor_hold", "a 1 N step at the head for 3 s, holding upright", edit=_force_step,
         step_at=2.0),
    Case("tremor", "tremor_hold", "5 Hz tremor then a spasm burst, holding upright"),
    Case("spring_only", "lateral_bending", "therapy against the spring phantom alone"),
    Case("spring_x0.3", "lateral_bending", "the spring phantom at 0.3x its stiffness", "generalisation",
         edit=_spring(0.3)),
    Case("spring_x3", "lateral_bending", "the spring phantom at 3x its stiffness", "generalisation",
         edit=_spring(3.0)),
    # 18 cm above q1 instead of 11: K_st scaled by (11/18)^2 for the same stiffness at the joint
    Case("push_top", "patient_push_gradual", "gradual push at the top of the head (7 cm above its centre), "
         f"K_st = {PUSH_STIFFNESS * (0.11 / 0.18) ** 2:.1f} N/m", "generalisation", params=NO_SR6,
         edit=_push(PUSH_STIFFNESS * (0.11 / 0.18) ** 2, (0.0, 0.0, 0.13)), push=True),
    Case("sinusoid_push", "fsmc_exo_sinusoid",
         "the [FSMC-exo] sinusoid (0.25-1 Hz) under a gradual push, PID",
         "generalisation", params=NO_SR6, edit=_sinusoid_push, push=True),
    Case("patient_holding", "patient_holding", "an adult patient holding the head, +-3 deg (docs/patient.md)",
         "generalisation"),
    Case("stiff_patient", "patient_push_gradual", "push with K_st = 250 N/m: the device may go safe",
         "stress",
         params=NO_SR6, edit=_push(250.0), push=True),
    Case("friction_mismatch", "patient_push_gradual", "gradual push, plant friction 1.5x the model's",
         "stress", params=NO_SR6, faults=("joint1:friction=1.5",), edit=_push(PUSH_STIFFNESS), push=True),
]


def run_case(case: Case, out: Path, firmware: str | None) -> Log:
    sc = load_scenario(case.scenario)
    if case.scenario.startswith("patient_push"):
        # the estimator under a PID: the scenario's own criteria judge its adaptive SMC's weighting
        # w, which a PID run does not report (rig/conditions.unreported), so they are not this run's
        sc.controller.name, sc.controller.preset = "PID", "tuned"
        sc.criteria = []
    sc.controller.params.update(case.params)
    sc.current_sensor = case.current_sensor
    if case.edit is not None:
        case.edit(sc)
    res = Run(sc, out / case.name, firmware=firmware, faults=[parse_fault(f) for f in case.faults]).execute()
    if res.error:
        raise RuntimeError(f"{case.name}: {res.error}")
    return read_log(res.log)


def metrics(
    est: np.ndarray, truth: np.ndarray, t: np.ndarray, dq: np.ndarray, step_at: float | None,
    sigma: np.ndarray | None = None,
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
        "coverage_2sigma": (float(np.mean(np.abs(e[SKIP:]) <= 2.0 * sigma[SKIP:]))
                            if sigma is not None and len(e) > SKIP else None),
    }
    if step_at is not None:
        # from the step of the truth to the estimate reaching 90 % of it
        k0 = int(np.searchsorted(t, step_at))
        plateau = float(np.median(truth[k0 + 200 : k0 + 1500]))
        hit = np.flatnonzero(np.sign(plateau) * est[k0:] >= 0.9 * abs(plateau))
        if len(hit):
            out["rise90_ms"] = float((t[k0 + hit[0]] - t[k0]) * 1e3)
    return out


def run_profile(log: Log) -> Profile:
    """The device profile the run had: its text in the log, else the scenario's profile by name."""
    meta = log.meta
    if "profile_text" in meta:
        return profile_from_text(str(meta["profile_text"]), str(meta.get("profile_file", "log")))
    import tomllib

    sc = tomllib.loads(str(meta.get("scenario_text", ""))).get("scenario", {})
    return load_profile(str(sc.get("profile", "cervical_orthosis")))


def run_initial_q(log: Log, n_joints: int) -> list[float]:
    """The run's starting pose (rad): its scenario's ``initial.q_deg`` (the log's scenario text),
    else every joint at 0."""
    import tomllib

    try:
        q = tomllib.loads(str(log.meta.get("scenario_text", ""))).get("initial", {}).get("q_deg")
    except tomllib.TOMLDecodeError:
        q = None
    if not isinstance(q, list) or len(q) != n_joints:
        return [0.0] * n_joints
    return [math.radians(float(x)) for x in q]


def run_dt(log: Log) -> float:
    rate = log.meta.get("tick_rate_hz")
    if not isinstance(rate, int | float) or rate <= 0:
        raise ValueError("the log's /meta has no tick_rate_hz: not a log of this rig")
    return 1.0 / float(rate)


def nees_nis(log: Log, profile: Profile, seeds: int, dt: float, q_tau: float = Q_TAU,
             modes: tuple[Mode, ...] | None = IMM_MODES, walk_while_stuck: bool = False) -> dict[str, Any]:
    """q1's offline filter (rig/estimator.py DirectionalKf) on M = ``seeds`` fresh draws of the
    sensor noise over the run's ground truth (the recorded current, plus the PWM ripple the ADC
    sees at its phase): ANEES over seeds and time, the time-averaged NIS, the fraction of ticks
    whose seed-averaged NEES lies in its per-tick 95 % bounds, each with its chi^2 bounds. The
    NEES takes the covariance the filter reports (its P plus the stuck gear's consider
    variance on tau_ext)."""
    dm, cal = device_model(profile)
    t = log.ticks
    n = len(t)
    k_steps = n - SKIP
    if k_steps <= 0 or seeds <= 0:
        return {}
    kp = offline_params(profile, dm, cal, dt, q_tau)[0]
    czero, cper = cal["CUR1_ZERO_COUNTS"], cal["CUR1_AMPS_PER_COUNT"]
    volts = np.concatenate([[0.0], t["voltage"][:-1, 0]])  # the voltage of the step before the sample
    # the M measurement sequences (scalar sensor models, fresh seeds), then M filters at once
    counts = np.zeros((n, seeds))
    cur_counts = np.zeros((n, seeds))
    q1, cur, vk = t["q"][:, 0].tolist(), t["current"][:, 0].tolist(), volts.tolist()
    for s in range(seeds):
        dev = VirtualDevice(profile, dt, 1000 + s)
        pot, cs = dev.joints[0].pot, dev.joints[0].current_sensor
        for k in range(n):
            counts[k, s] = pot.counts(q1[k])
            i = cur[k]
            if i != 0.0:
                i += dev.ripple(vk[k], dev.sample_phase())
            cur_counts[k, s] = cs.counts(i)
    z = pot_angles(counts, profile)
    amps = (cur_counts - czero) * cper
    md = dm.model
    grav = np.sin(z) * (md.g1a + md.g1b * np.cos(t["q"][:, 1]))[:, None]
    duty = np.repeat(duty_in_effect(t["duty"][:, 0])[:, None], seeds, axis=1)
    run = run_directional([kp] * seeds, drivetrain(profile), z, amps, duty, grav, modes=modes,
                          walk_while_stuck=walk_while_stuck)
    truth = np.stack([t["q"][:, 0], t["dq"][:, 0], t["tau_ext"][:, 0]], axis=1)
    e = run.x[SKIP:] - truth[SKIP:, None, :]
    cov = run.covariance()[SKIP:]
    nees = np.einsum("ksi,ksij,ksj->ks", e, np.linalg.inv(cov), e)
    nis = run.nis[SKIP:]
    per_tick = nees.mean(axis=1)
    ess_nees, ess_nis = effective_sample_size(nees), effective_sample_size(nis)
    # per tick, the M seeds are worth m_eff independent ones (they share the ground truth)
    lo, hi = chi2_bounds(3, ess_nees["m_eff"])
    # the potentiometer's error against R: with the joint still, the quantiser's error depends on
    # where the angle sits within a count, the same for every seed; ANIS cannot be nearer 1
    meas = z[SKIP:] - t["q"][SKIP:, 0][:, None]
    return {
        "seeds": seeds,
        "steps": k_steps,
        "anees": float(nees.mean()),
        "anees_bounds": list(chi2_bounds(3, ess_nees["n_eff"])),
        "anees_bounds_independent": list(chi2_bounds(3, seeds * k_steps)),
        "anees_n_eff": ess_nees["n_eff"],
        "anees_tau_ticks": ess_nees["tau_int"],
        "anees_m_eff": ess_nees["m_eff"],
        "anis": float(nis.mean()),
        "anis_bounds": list(chi2_bounds(1, ess_nis["n_eff"])),
        "anis_bounds_independent": list(chi2_bounds(1, seeds * k_steps)),
        "anis_n_eff": ess_nis["n_eff"],
        "anis_tau_ticks": ess_nis["tau_int"],
        "measurement_var_over_r": float(np.mean(meas**2) / kp.r),
        "nees_per_state": [float(np.mean(e[..., i] ** 2 / cov[..., i, i])) for i in range(3)],
        "by_regime": regime_decomposition(e, cov, run.regime[SKIP:], truth[SKIP:, 1]),
        "hold_age": hold_age_profile(e[..., 2], cov[..., 2, 2], run.regime[SKIP:], dt),
        "nees_tick_bounds": [lo, hi],
        "nees_ticks_inside": float(np.mean((per_tick >= lo) & (per_tick <= hi))),
    }


def figure(case: Case, t: np.ndarray, truth: np.ndarray, est: Estimates, path: Path) -> Path:
    fig, ax = plt.subplots(1, 1, figsize=(10, 4))
    ax.fill_between(
        t,
        (est.kf[:, 0] - 2 * est.sigma[:, 0]) * 1e3,
        (est.kf[:, 0] + 2 * est.sigma[:, 0]) * 1e3,
        color="tab:blue",
        alpha=0.2,
        lw=0,
        label="offline KF ± 2σ",
    )
    ax.plot(t, est.kf[:, 0] * 1e3, color="tab:blue", lw=0.8, label="offline KF")
    if est.kf_firmware is not None:
        ax.plot(t, est.kf_firmware[:, 0] * 1e3, color="tab:orange", lw=0.6, alpha=0.7, label="firmware's KF")
    ax.plot(t, est.momentum[:, 0] * 1e3, color="tab:green", lw=0.6, alpha=0.7, label="momentum observer")
    ax.plot(t, est.omega_map[:, 0] * 1e3, color="tab:gray", lw=0.4, alpha=0.5, label="Ω(I) static map")
    ax.plot(t, truth[:, 0] * 1e3, "k", lw=1.2, label="ground truth Jᵀf")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("interaction torque at q1 (mN·m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=6)
    fig.suptitle(f"{case.name}: {case.description}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


@dataclass
class Goal:
    name: str
    met: bool
    detail: str


def goals(rows: list[dict[str, Any]]) -> list[Goal]:
    """The stated goals and claims, each met or not, from the rows of this run."""
    out: list[Goal] = []
    kf = [r for r in rows if r["estimator"] == "kf"]
    for r in kf:
        if r["group"] == "headline":
            out.append(Goal(f"{r['name']}: the device keeps running", r["safe_fraction"] == 0.0,
                            f"{100 * r['safe_fraction']:.1f} % of the run in SAFE"))
        if r["push"] and r["group"] == "headline" and r["rmse_pct"] is not None:
            out.append(Goal(f"{r['name']}: KF RMSE <= {GOAL_RMSE_PCT:g} % of peak",
                            r["rmse_pct"] <= GOAL_RMSE_PCT, f"{r['rmse_pct']:.1f} %"))
        if r["name"] == "force_step":
            rise = r["rise90_ms"]
            out.append(Goal(f"force_step: KF 90 % rise <= {GOAL_RISE_MS:g} ms",
                            rise is not None and rise <= GOAL_RISE_MS,
                            "never reached 90 %" if rise is None else f"{rise:.0f} ms"))
        if r["group"] == "headline" and r.get("anees") is not None:
            lo, hi = r["anees_bounds"]
            out.append(Goal(f"{r['name']}: ANEES in its 95 % bounds", lo <= r["anees"] <= hi,
                            f"{r['anees']:.3g} against [{lo:.4g}, {hi:.4g}]"))
            lo, hi = r["anis_bounds"]
            out.append(Goal(f"{r['name']}: ANIS in its 95 % bounds", lo <= r["anis"] <= hi,
                            f"{r['anis']:.3g} against [{lo:.4g}, {hi:.4g}]"))
        if r["group"] == "headline" and r["coverage_2sigma"] is not None:
            lo, hi = GOAL_COVERAGE
            out.append(Goal(f"{r['name']}: 2σ coverage near 95 %", lo <= r["coverage_2sigma"] <= hi,
                            f"{100 * r['coverage_2sigma']:.1f} % (goal {100 * lo:g}-{100 * hi:g} %)"))
    return out


def validate(
    out: Path,
    doc: Path = DOC,
    firmware: str | None = None,
    seeds: int = 50,
    only: str | None = None,
    progress: bool = True,
) -> tuple[list[dict[str, Any]], list[Goal], dict[str, float | None]]:
    rows: list[dict[str, Any]] = []
    figs: dict[str, Path] = {}
    names = [c.name for c in CASES]
    if only is not None and only not in names:
        raise ValueError(f"--case {only}: expected one of {', '.join(names)}")
    floor: dict[str, float | None] = {}
    kept: list[tuple[Case, Log, Profile, float]] = []
    for case in CASES:
        if only is not None and case.name != only:
            continue
        if progress:
            sys.stderr.write(f"  {case.name}: closed-loop run, estimators, {seeds} noise seeds\n")
        log = run_case(case, out, firmware)
        profile, dt = run_profile(log), run_dt(log)
        t = log.ticks
        est = estimate_run(t["adc"], t["duty"], profile, case.current_sensor, dt)
        truth = np.asarray(t["tau_ext"])
        safe = float(np.mean(t["fw_state"] == 2))
        cons = nees_nis(log, profile, seeds, dt) if case.current_sensor == "phidgets" else {}
        if case.name in ("push_gradual", "vnh5019_sense"):
            floor[case.current_sensor] = rest_floor(t, est)
            floor[f"{case.current_sensor}_filter"] = float(3.0 * np.median(est.sigma[SKIP:, 0]))
        for name in ESTIMATORS:
            m = metrics(getattr(est, name)[:, 0], truth[:, 0], t["t"], t["dq"][:, 0], case.step_at,
                        est.sigma[:, 0] if name == "kf" else None)
            row: dict[str, Any] = {
                "name": case.name, "group": case.group, "push": case.push, "estimator": name,
                "current_sensor": case.current_sensor, "safe_fraction": safe, **m,
                "anees": None, "anees_bounds": None, "anis": None, "anis_bounds": None,
                "seeds": None, "steps": None, "nees_ticks_inside": None, "nees_tick_bounds": None,
                "anees_n_eff": None, "anis_n_eff": None,
            }
            if name == "kf":
                row.update(cons)
            rows.append(row)
        if case.group == "headline" and case.current_sensor == "phidgets":
            kept.append((case, log, profile, dt))
        fig = doc.parent / "figures" / f"estimator_{case.name}.png"
        figs[case.name] = figure(case, t["t"], truth, est, fig)
    trade = single_walk(kept, seeds)
    met = goals(rows)
    write_document(rows, met, figs, doc, seeds, floor, only, trade)
    out.mkdir(parents=True, exist_ok=True)
    (out / "estimator.json").write_text(json.dumps(
        {"cases": rows, "goals": [g.__dict__ for g in met], "smallest_torque_3sigma_nm": floor,
         "single_random_walk": trade}, indent=2))
    return rows, met, floor


def fastest_push_rate(log: Log, window: int = 10) -> float:
    """N.m/s: the largest rate of the interaction torque at q1 over ``window`` ticks."""
    tau = np.asarray(log.ticks["tau_ext"][:, 0])
    dt = run_dt(log)
    return float(np.max(np.abs(tau[window:] - tau[:-window])) / (window * dt))


def single_walk(kept: list[tuple[Case, Log, Profile, float]], seeds: int) -> list[dict[str, Any]]:
    """The headline cases again with one random walk of Q_TAU in place of the IMM: what the
    two modes buy. With the fast push in the run, its largest torque rate too (the smooth mode's
    q_tau is stated from it)."""
    fast = next((k for k in kept if k[0].name == "push_fast"), None)
    rate = fastest_push_rate(fast[1]) if fast is not None else None
    out = []
    for case, log, profile, dt in kept:
        t = log.ticks
        est = estimate_run(t["adc"], t["duty"], profile, case.current_sensor, dt, modes=None)
        m = metrics(est.kf[:, 0], t["tau_ext"][:, 0], t["t"], t["dq"][:, 0], case.step_at, est.sigma[:, 0])
        out.append({"name": case.name, "q_tau": Q_TAU, "rate": rate, **m,
                    **nees_nis(log, profile, seeds, dt, Q_TAU, modes=None, walk_while_stuck=True)})
    return out


def rest_floor(t: np.ndarray, est: Estimates) -> float | None:
    """3 sigma of the KF's estimate over the ticks at rest with no interaction: the smallest
    torque it tells from zero. Rest: |dq| < 1 mrad/s and |truth| < 2 mN.m."""
    rest = (np.abs(t["dq"][:, 0]) < 1e-3) & (np.abs(t["tau_ext"][:, 0]) < 2e-3)
    rest[:SKIP] = False
    if rest.sum() < 100:
        return None
    return float(3.0 * np.std(est.kf[rest, 0]))


def _diagnosis(kf_rows: list[dict[str, Any]]) -> list[str]:
    """Where the NEES comes from, per case: the effective sample sizes behind the bounds, the
    mean of e_i^2 / P_ii for each state (1 for a consistent filter) and the potentiometer's
    actual error variance against R (computed)."""
    rows = [r for r in kf_rows if r.get("anees_n_eff") is not None]
    if not rows:
        return []
    out = [
        "| case | N_eff of NEES (τ_int, M_eff) | N_eff of NIS (τ_int) | e²/P: θ | ω | τ_ext "
        "| var(z − θ)/R |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        th, om, ta = r["nees_per_state"]
        out.append(
            f"| {r['name']} | {r['anees_n_eff']:.0f} "
            f"({r['anees_tau_ticks']:.0f} ticks, {r['anees_m_eff']:.1f}) "
            f"| {r['anis_n_eff']:.0f} ({r['anis_tau_ticks']:.2g}) | {th:.2f} | {om:.2f} | {ta:.2f} "
            f"| {r['measurement_var_over_r']:.3f} |")
    out += [
        "",
        "e²/P below 1 means σ wider than the error: the filter is pessimistic in that state, above",
        "1 over-confident. Most of the pessimism left is τ_ext's while the gear is stuck: its consider",
        "variance grows as the smooth mode's random walk (and the chance of the fast mode) says the",
        "patient's torque may have changed, but at rest it does not change, and a random walk's",
        "variance grows without end (the tables below split it by regime and by the hold's age). The",
        "other way, a 5 Hz tremor under a stuck gear, which the potentiometer cannot see at all,",
        "changes faster than either mode allows: the filter is over-confident there, and so it is",
        "on the patient fixture (its postural torque changes faster than a push, and the head's",
        "slow sway is called stuck while it creeps) and under a friction 1.5 times the model's (a",
        "model error no Q of the nominal plant covers): the smooth mode's q_τ is stated from the",
        "pushes, not from them. The last column bounds ANIS from the measurement alone: with the",
        "joint still the quantiser's error depends on where the angle sits within a count, the same for",
        "every seed, so even a filter with the right P would read this ratio, not 1.",
        "",
    ]
    out += _regime_section(rows)
    return out


def _regime_section(rows: list[dict[str, Any]]) -> list[str]:
    """e^2/P by the filter's regime, and the held error against sigma by the hold's age (computed)."""
    rows = [r for r in rows if r.get("by_regime")]
    if not rows:
        return []
    out = ["**By regime.** The same seeds, their ticks split by the regime the filter was in (its",
           "play operator's call, not the plant's; *plant moving*: the joint's true |ω| above "
           f"{MOVING:g} rad/s):",
           "",
           "| case | regime | share of ticks | plant moving | NEES | e²/P: θ | ω | τ_ext "
           "| τ_ext: rms error / rms σ (mN·m) |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        for g in r["by_regime"]:
            if g["e2_over_p"] is None:
                continue
            th, om, ta = g["e2_over_p"]
            mv = f"{100 * g['moving']:.0f} %" if g["moving"] is not None else "–"
            out.append(f"| {r['name']} | {g['regime']} | {100 * g['share']:.0f} % | {mv} | {g['nees']:.2f} "
                       f"| {th:.2f} | {om:.2f} | {ta:.2f} "
                       f"| {1e3 * g['tau_rms_error']:.1f} / {1e3 * g['tau_rms_sigma']:.1f} |")
    ages = rows[0]["hold_age"]

    def span(a: dict[str, Any]) -> str:
        lo = f"{1e3 * a['from_s']:.0f} ms" if a["from_s"] < 1.0 else f"{a['from_s']:g} s"
        if math.isinf(a["to_s"]):
            return f"≥ {lo}"
        hi = f"{1e3 * a['to_s']:.0f} ms" if a["to_s"] < 1.0 else f"{a['to_s']:g} s"
        return f"{lo} – {hi}"

    out += ["", "While stuck, τ_ext's rms error / rms σ (mN·m) by the hold's age, the time since the joint",
            "stopped (– where no hold lasted that long):", "",
            "| case | " + " | ".join(span(a) for a in ages) + " |",
            "| --- | " + " | ".join("---" for _ in ages) + " |"]
    for r in rows:
        cells = [f"{1e3 * a['tau_rms_error']:.1f} / {1e3 * a['tau_rms_sigma']:.1f}"
                 if a["tau_rms_error"] is not None else "–" for a in r["hold_age"]]
        out.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    drv = ", ".join(f"{r['name']} {g['e2_over_p'][1]:.2f}" for r in rows
                    if r.get("group") == "headline" for g in r["by_regime"]
                    if g["regime"] == "driving" and g["e2_over_p"] is not None)
    out += ["",
            "At the stop the consider variance starts from zero, so the first column sets the held torque's",
            "error as the joint stops against what the sliding filter's P had then.",
            "Where the held error stays about the size it had when the joint stopped while σ grows with the",
            "hold's age, the consider variance grows faster than the patient's torque changed; where the",
            "error exceeds σ (a tremor, the patient) the torque changed under the held gear faster than it",
            "allows. The potentiometer sees neither, so no one growth of the consider variance serves both",
            "(a bounded one, Gauss–Markov, tried, made the tremor and the stiff patient over-confident).",
            f"ω's e²/P while driving ({drv}): where it is below",
            "1 that part of its pessimism is not inherited from the consider variance but is the white",
            f"q_model = {Q_MODEL:g} (rad/s)²/s, more than the current's own noise while driving; while stuck",
            "q_model stands for the motion the play operator calls stuck (a slide slower than a count in",
            "four step intervals, a breakaway not yet called, the last count of a stop: *plant moving*",
            "above), and without it there θ and ω diverge.",
            ""]
    return out


def _q_paragraph(dt: float = 1e-3) -> list[str]:
    """Q as the offline filter has it, from what the sensors and the drivetrain give (computed)."""
    profile = load_profile()
    dm, cal = device_model(profile)
    kp = offline_params(profile, dm, cal, dt, Q_TAU)[0]
    dr = drivetrain(profile)
    sigma_tau = dr.kt_out * dr.sigma_i
    q_sensor = (sigma_tau / kp.m) ** 2 * dt
    back = 1.0 / (dr.eta * dr.eta_back)
    fast = max(IMM_MODES, key=lambda md: md.q_tau)
    slow = min(IMM_MODES, key=lambda md: md.q_tau)
    return [
        "**Q, stated.** The white acceleration noise is the current sensor's, through the regime's",
        f"gain: its noise and quantisation give σ_τ = {1e3 * sigma_tau:.1f} mN·m a tick, q = (g·σ_τ/M)²·dt "
        f"= {q_sensor:.3g} (rad/s)²/s driving",
        f"(g = 1), {back * back * q_sensor:.3g} back-driven (g = 1/(η·η_back) = {back:.2f}), none stuck "
        "(the held torque does not",
        f"follow the current), plus q_model = {Q_MODEL:g} (rad/s)²/s for what the model still lacks "
        "(the Stribeck term",
        "between the regimes, a regime called late). With the PWM sampled asynchronously the",
        "ripple's variance at the duty joins σ_τ; sampled synchronously its value at the sampling",
        "phase is taken out of the current. τ_ext is the patient's torque, and its model is the",
        "interacting multiple model (IMM) of Bar-Shalom, Li, Kirubarajan (2001, Sec. 11.6) over two",
        "random walks, because the patient's torque is smooth most of the time and changes fast now",
        "and then, and one random walk cannot be both (the last section shows what one costs). Each",
        "q_τ follows the guideline of Sec. 6.3.3 (the standard deviation of the increment over a",
        "tick between half and all of its largest value): the smooth mode, "
        f"q_τ = {slow.q_tau:.2g} N²·m²/s, takes half",
        "the fast push's largest rate (about 1.45 N·m/s, measured in the last section; the gradual",
        "pushes and the spring are slower);",
        f"the fast mode, q_τ = {fast.q_tau:g} N²·m²/s, lets a step of 0.1 N·m (1 N at the head, 11 cm "
        "above q1)",
        f"come within the 50 ms of the rise goal (0.1²/0.05). The modes' sojourns ({slow.sojourn:g} s and "
        f"{1e3 * fast.sojourn:g} ms;",
        "Sec. 11.6.7, p_ii = 1 − dt/sojourn) are estimates [E]: one change of the patient's torque in",
        "a run of the matrix, lasting about the rise. While the gear is stuck the patient's torque",
        "changes unseen: its random walk then grows the consider variance alone (in P too it would",
        "count twice, and through ω' = (u + τ_ext)/M make the held joint accelerate with it), capped",
        "by a uniform torque over the gear's range; the IMM mixes the modes' consider variances as",
        "it mixes their covariances. R is the potentiometer's quantisation and its noise from the",
        f"profile (σ = {math.degrees(math.sqrt(kp.r)):.3f}°); the angle goes through the pot's bow "
        "nonlinearity, inverted.",
        "",
    ]


def _ms(v: float | None) -> float | None:
    return None if v is None else 1e3 * v


def _f(v: Any, nd: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return f"{v:.{nd}g}"


def write_document(
    rows: list[dict[str, Any]], met: list[Goal], figs: dict[str, Path], path: Path, seeds: int,
    floor: dict[str, float | None], only: str | None, trade: list[dict[str, Any]] | None = None,
) -> None:
    kf_rows = [r for r in rows if r["estimator"] == "kf"]
    m_k = next((r for r in kf_rows if r.get("steps")), None)
    lines = [
        "# The interaction-torque estimator, validated against the ground truth",
        "",
        "Generated by `rig validate-estimator` — do not edit by hand. Each case is a closed-loop",
        "lockstep run against the native firmware; the estimators run on exactly the ADC counts the",
        "firmware received, with the run's own profile and tick rate, and are compared with the",
        "simulator's ground truth on q1 (Jᵀf of the fixtures; with a patient, the neck's torque and",
        "the head's weight). Formulation: rig/estimator.py `DirectionalKf` (a 3-state Kalman filter",
        "per joint, x = [θ, ω, τ_ext], measurement the potentiometer angle), two of them in an IMM",
        "that differ in how fast τ_ext may change (see *Q, stated*).",
        "Its input is the drivetrain's torque in the regime the potentiometer shows: the angle",
        "low-passed at 50 Hz feeds a play operator of one count; two counts of travel in one",
        "direction mean sliding, and then the torque is Kt_out·I when the motor drives along the",
        "motion and Kt_out·I/(η·η_back) (3.59 times it) when the load back-drives the gear, less the",
        "Coulomb friction c(ω); no count for three step intervals (at most 50 ms) means stuck, and",
        "then the gear holds the torque it had when the joint stopped, clipped to what it can pass,",
        "[η·T − c_s, T/η_back + c_s] for the T = Kt_out·I/η the motor puts in. While stuck the",
        "patient's torque and the gear's are seen only as their sum: a consider variance (Schmidt)",
        "on τ_ext carries it and passes into P when the joint moves again; σ below includes it.",
        "There the variance of ω gains (h/Δt)², a count h over the last step's interval Δt: the",
        "joint broke away before the potentiometer showed two counts, while the stuck filter held",
        "ω = 0.",
        "*kf_firmware* is the firmware's filter (firmware/core/est_kf.c) on its nominal input",
        "Kt_out·I − F(ω̂). Baselines: the static map Ω(I) of [GV2019] and the generalized-momentum",
        "observer, both on the firmware's input. *smoothed* is the fixed-interval RTS smoother of",
        "the single offline filter (one random walk of q_τ = 0.01 N²·m²/s), carrying B·u.",
        "",
        "The plant is the one of docs/device.md: a gear train that loses more back-driven than",
        "driving, Stribeck breakaway friction, the PWM current ripple at the ADC's sampling phase,",
        "round-to-nearest conversion; the phantom is the restoring spring of docs/phantom.md.",
        "",
        "**Groups.** *headline* cases must keep the device running (no SAFE); *generalisation*",
        "cases change what the filter was not tuned on (spring stiffness ×0.3 and ×3, another",
        "attachment point, another trajectory, an adult patient); *stress* cases may go safe, and",
        "their `safe_fraction` says how much of the run had the bridge off.",
        "",
    ]
    if m_k is not None:
        lines += [
            f"**Consistency.** M = {m_k['seeds']} Monte-Carlo seeds re-draw the sensor noise on each",
            f"case's ground truth; K = {m_k['steps']} ticks of each are averaged (the first {SKIP} left",
            "out). ANEES (n = 3) and ANIS (m = 1) are the averages over the M·K samples; their 95 %",
            "bounds are the χ² ones of Bar-Shalom, Li, Kirubarajan (2001, *Estimation with Applications",
            "to Tracking and Navigation*, Sec. 5.4.2), χ²(n·N_eff)/N_eff quantiles, but with an",
            "*effective* sample size N_eff in place of M·K: the filter's errors are correlated in time",
            "(a held gear's error lasts as long as the joint stays stuck), and the seeds share one",
            "ground truth, so where the error is the model's and not the noise's they are not",
            "independent either. N_eff = var(x)/Var(mean), Var(mean) = γ₀·τ_int/K from the series x̄_k",
            "averaged over the seeds, γ₀ its variance and τ_int = 1 + 2 Σ_{l<L} (1 − l/L) ρ(l) its",
            "integrated autocorrelation time with the Bartlett lag window (Priestley 1981, *Spectral",
            "Analysis and Time Series*, Sec. 6.2.3), the lag L the smallest with L ≥ "
            f"{ESS_WINDOW_C:g}·τ_int(L)",
            "(the automatic window of Madras & Sokal 1988), at most K/2. White noise gives N_eff = M·K,",
            "an AR(1) series of coefficient r gives K(1 − r)/(1 + r) (tests/test_estimator.py). Under",
            "M·K independent samples the bounds would be "
            f"[{m_k['anees_bounds_independent'][0]:.4g}, {m_k['anees_bounds_independent'][1]:.4g}] "
            "for ANEES, too",
            "narrow by far. For a consistent filter the innovations are white (Bar-Shalom et al. Sec.",
            "5.4.2), so the NIS keeps an N_eff near M·K and its bounds stay tight; that is a property",
            "of the test, not a weakness of the bound. *NEES in bounds* is the fraction of ticks whose",
            "NEES averaged over the M seeds lies in χ²(3·M_eff)/M_eff, M_eff = var(NEES)/γ₀ the seeds'",
            f"worth ([{m_k['nees_tick_bounds'][0]:.3g}, {m_k['nees_tick_bounds'][1]:.3g}] for "
            f"M_eff = {m_k['anees_m_eff']:.1f} in {m_k['name']}). 2σ coverage is the",
            "fraction of ticks with |τ̂ − τ| ≤ 2σ on the closed-loop run (95 % for a consistent",
            "filter).",
            "",
        ]
        lines += _diagnosis(kf_rows)
    lines += _q_paragraph()
    lines += [
        "| case | group | SAFE | estimator | RMSE (mN·m) | RMSE (% of peak) | max error (mN·m) "
        "| bias at rest (mN·m) | 90 % rise (ms) | 2σ coverage | ANEES [bounds] | ANIS [bounds] "
        "| NEES in bounds |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        anees = f"{_f(r['anees'], 3)} [{r['anees_bounds'][0]:.4g}, {r['anees_bounds'][1]:.4g}]" \
            if r["anees"] is not None else "–"
        anis = f"{_f(r['anis'], 3)} [{r['anis_bounds'][0]:.4g}, {r['anis_bounds'][1]:.4g}]" \
            if r["anis"] is not None else "–"
        cov = f"{100 * r['coverage_2sigma']:.1f} %" if r["coverage_2sigma"] is not None else "–"
        inside = f"{100 * r['nees_ticks_inside']:.1f} %" if r["nees_ticks_inside"] is not None else "–"
        lines.append(
            f"| {r['name']} | {r['group']} | {100 * r['safe_fraction']:.0f} % | {r['estimator']} | "
            f"{_f(_ms(r['rmse_nm']), 3)} | {_f(r['rmse_pct'], 3)} | {_f(_ms(r['max_err_nm']), 3)} | "
            f"{_f(_ms(r['bias_nm']), 3)} | {_f(r['rise90_ms'], 3)} | {cov} | {anees} | {anis} | {inside} |"
        )
    if trade:
        rate = trade[0]["rate"]
        lines += ["", "## The filter before the IMM, on the same runs", "",
                  f"τ_ext one random walk of q_τ = {Q_TAU:g} N²·m²/s, which also entered P while the gear",
                  "was stuck (the filter this document validated before; its RTS track is *smoothed*",
                  "above), on the same runs and seeds, its bounds from the same effective sample size"
                  + ("" if rate is None else
                     f" (the fast push's torque rises at up to {rate:.2f} N·m/s over 10 ms, the rate the"
                     " smooth mode's q_τ is stated from)") + ":",
                  "",
                  "| case | RMSE (% of peak) | 90 % rise (ms) | 2σ coverage | ANEES [bounds] "
                  "| ANIS [bounds] |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for r in trade:
            cov = f"{100 * r['coverage_2sigma']:.1f} %" if r["coverage_2sigma"] is not None else "–"
            anees = (f"{r['anees']:.3g} [{r['anees_bounds'][0]:.4g}, {r['anees_bounds'][1]:.4g}]"
                     if r.get("anees") is not None else "–")
            anis = (f"{r['anis']:.3g} [{r['anis_bounds'][0]:.4g}, {r['anis_bounds'][1]:.4g}]"
                    if r.get("anis") is not None else "–")
            lines.append(f"| {r['name']} | {_f(r['rmse_pct'], 3)} | {_f(r['rise90_ms'], 3)} | {cov} "
                         f"| {anees} | {anis} |")
    lines += ["", "## Goals", ""]
    if only is not None:
        lines += [f"This document covers the case {only} alone (`--case`).", ""]
    lines += ["| goal | met | measured |", "| --- | --- | --- |"]
    for g in met:
        lines.append(f"| {g.name} | {'yes' if g.met else '**no**'} | {g.detail} |")
    failed = [g for g in met if not g.met]
    lines += ["", (f"{len(failed)} of {len(met)} goals are not met; `rig validate-estimator` exits 1."
                   if failed else f"All {len(met)} goals are met.")]
    lines += ["", "## What the current sensors allow", ""]
    from rig.estimator import device_model as _dm

    for source, label in (("phidgets", "the Phidgets 20 A sensor"), ("vnh5019", "the VNH5019's sense pin")):
        dm, cal = _dm(load_profile(), source)
        quantum = cal["CUR1_AMPS_PER_COUNT"]
        v = floor.get(source)
        own = floor.get(f"{source}_filter")
        txt = (f"{1e3 * v:.1f} mN·m" if v is not None else "not measured in this run")
        if own is not None:
            txt += f" (the filter's own 3σ: {1e3 * own:.1f} mN·m)"
        lines.append(f"- {label}: {1e3 * quantum:.1f} mA a count, {1e3 * quantum * dm.kt_out:.1f} mN·m at "
                     f"the joint (Kt_out = {dm.kt_out:.3f} N·m/A); the smallest interaction torque the KF "
                     f"tells from zero at 3σ (the scatter of its estimate at rest before the push): {txt}.")
    lines += [
        "",
        "At rest the gearbox's friction can take any value in its stiction range, which the filter",
        "cannot tell from a patient's torque: the bias column shows it.",
        "",
        "## The firmware port",
        "",
        "firmware/core/est_kf.c is the *kf_firmware* filter in float (single precision: the TM4C1294's FPU),",
        "fed by the firmware's own calibration, run at the control period and sent as f̂ in",
        "TELEM_IMP when `EST_KIND = 1` (preset `tuned_kf` of the adaptive SMC, which then uses it in",
        "w(f̂) of [GV2019] eq. 6 and in the interaction supervisor SR-6). tests/test_back_to_back.py",
        "compares it with the float64 filter step by step, and tests/test_controllers.py finds the",
        "firmware's f̂ equal to the rig's online estimate in a closed-loop push.",
    ]
    for name, fig in figs.items():
        lines += ["", f"![{name}]({fig.relative_to(path.parent).as_posix()})"]
    docstamp.write(path, "\n".join(lines) + "\n", "rig.validate_estimator")


def estimate_log_summary(log_path: Path) -> dict[str, Any]:
    """`rig estimate LOG`: every estimator on a recorded log, against its ground truth, with the
    run's own profile, current source and tick rate (from the log's /meta)."""
    log = read_log(log_path)
    profile, dt = run_profile(log), run_dt(log)
    source = str(log.meta.get("current_sensor", "phidgets"))
    t = log.ticks
    nj = len(profile.joints)
    if "dac" in (t.dtype.names or ()):  # a torque-class device: the commanded torque, no current
        est = estimate_torque_run(t["adc"], t["dac"], profile, dt,
                                  torque_device_masses(profile, run_initial_q(log, nj), dt),
                                  cmd_tick=t["cmd_tick"])
        source = "none (torque drives: the commanded torque)"
    else:
        est = estimate_run(t["adc"], t["duty"], profile, source, dt)
    per: dict[str, Any] = {}
    out: dict[str, Any] = {"log": str(log_path), "ticks": len(t), "profile": profile.name, "dt": dt,
                           "current_sensor": source, "estimators": per}
    for name in ESTIMATORS:
        per[name] = [
            metrics(getattr(est, name)[:, j], t["tau_ext"][:, j], t["t"], t["dq"][:, j], None)
            for j in range(nj)
        ]
    np.savez(
        log_path.with_suffix(".estimates.npz"),
        t=t["t"],
        truth=t["tau_ext"],
        kf=est.kf,
        sigma=est.sigma,
        kf_firmware=est.kf_firmware if est.kf_firmware is not None else est.kf,
        smoothed=est.smoothed,
        omega_map=est.omega_map,
        momentum=est.momentum,
    )
    return out
