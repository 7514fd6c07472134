"""The interaction-torque estimator: implementation, smoother, consistency, regression."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig import read_log
from rig.cli import main
from rig.estimator import Kf3, default_params, filterpy_filter, rts_smooth, run_filter
from rig.validate_estimator import chi2_bounds, effective_sample_size

P = default_params(2.2e-3, 1e-3, 300 / 4096)
ANEES_BOUNDS, ANIS_BOUNDS = (2.36, 3.72), (0.914, 1.090)


def simulate(params, n: int, seed: int, u_amp: float = 0.05):  # type: ignore[no-untyped-def]
    """Data drawn from the filter's own model: x_{k+1} = F x_k + B u_k + w, z = x0 + v."""
    rng = np.random.default_rng(seed)
    f, b, q = (np.array(m) for m in params.matrices())
    lq = np.linalg.cholesky(q + 1e-30 * np.eye(3))
    x = np.zeros(3)
    xs, zs, us = [], [], []
    for k in range(n):
        u = u_amp * np.sin(2 * np.pi * 0.5 * k * params.dt)
        xs.append(x.copy())
        zs.append(x[0] + rng.normal(0.0, np.sqrt(params.r)))
        us.append(u)
        x = f @ x + b * u + lq @ rng.standard_normal(3)
    return np.array(xs), np.array(zs), np.array(us)


def test_lean_filter_matches_filterpy() -> None:
    _, z, u = simulate(P, 3000, 1)
    lean, ref = Kf3(P), filterpy_filter(P)
    for k in range(len(z)):
        if k:
            lean.predict(float(u[k - 1]))
            ref.predict(u=np.array([[u[k - 1]]]))
        lean.update(float(z[k]))
        ref.update(np.array([[z[k]]]))
        if k % 100 == 0:
            assert np.allclose(lean.x, ref.x.ravel(), rtol=1e-9, atol=1e-12)
            assert np.allclose(lean.p, ref.P, rtol=1e-9, atol=1e-18)


def test_nees_and_nis_are_consistent_on_the_filters_own_model() -> None:
    """50 Monte-Carlo runs of data from the model itself: ANEES and ANIS in their 95 % bounds."""
    m, n = 50, 1000
    nees = np.zeros((m, n))
    nis = np.zeros((m, n))
    for s in range(m):
        x, z, u = simulate(P, n, 100 + s)
        run = run_filter(P, z, u, x0=(0.0, 0.0, 0.0))
        e = run.x - x
        nees[s] = np.einsum("ki,kij,kj->k", e, np.linalg.inv(run.p), e)
        nis[s] = run.nis
    anees = nees[:, 100:].mean(axis=0)  # per step, over the 50 runs
    inside = np.mean((anees > ANEES_BOUNDS[0]) & (anees < ANEES_BOUNDS[1]))
    assert inside > 0.9  # 95 % bounds: about 95 % of the steps inside
    assert ANEES_BOUNDS[0] < anees.mean() < ANEES_BOUNDS[1]
    assert ANIS_BOUNDS[0] < nis[0, 100:1100].mean() < ANIS_BOUNDS[1]


def test_smoother_carries_the_input_and_filterpy_s_does_not() -> None:
    from filterpy.kalman import rts_smoother

    x, z, u = simulate(P, 3000, 7, u_amp=0.2)
    run = run_filter(P, z, u, x0=(0.0, 0.0, 0.0))
    ours, _ = rts_smooth(P, run)
    fp = filterpy_filter(P, (0.0, 0.0, 0.0))
    fp.P = np.diag((1e-4, 1e-2, 1e-2))
    xs_f, ps_f = [], []
    for k in range(len(z)):
        if k:
            fp.predict(u=np.array([[u[k - 1]]]))
        fp.update(np.array([[z[k]]]))
        xs_f.append(fp.x.copy())
        ps_f.append(fp.P.copy())
    n = len(z)
    theirs, *_ = rts_smoother(np.array(xs_f), np.array(ps_f), np.array([fp.F] * n), np.array([fp.Q] * n))
    err = lambda est: float(np.sqrt(np.mean((est[:, 2] - x[:, 2]) ** 2)))  # noqa: E731
    assert err(ours) < err(run.x)  # smoothing helps
    assert err(np.asarray(theirs)[:, :, 0]) > 1.5 * err(ours)  # ignoring B u biases it


@pytest.mark.firmware
def test_validation_regression_and_cli(asan_firmware: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Seeded regression: on the gradual push with the device running, the offline KF's RMSE
    stays under 12 mN.m (7.1 measured by `rig validate-estimator`, 4 % of the peak; the
    firmware's filter on its nominal input: 33.7, 19 %), and beats the firmware's filter and
    both baselines; the command's exit code says whether every goal is met."""
    code = main(["validate-estimator", "--case", "push_gradual", "--seeds", "3", "--json",
                 "--out", str(tmp_path), "--doc", str(tmp_path / "estimator.md"),
                 "--firmware", str(asan_firmware)])
    out = json.loads(capsys.readouterr().out)
    assert code == (0 if all(g["met"] for g in out["goals"]) else 1)
    assert all(g["met"] for g in out["goals"] if "RMSE" in g["name"])  # 10 % of the peak: met
    rows = {r["estimator"]: r for r in out["cases"]}
    assert set(rows["kf"]) >= {"name", "estimator", "rmse_nm", "rmse_pct", "max_err_nm", "bias_nm",
                               "rise90_ms", "anees", "anees_bounds", "anis", "anis_bounds", "safe_fraction",
                               "coverage_2sigma", "group"}
    assert rows["kf"]["safe_fraction"] == 0.0  # a headline case: the device keeps running
    assert rows["kf"]["rmse_nm"] < 0.012
    assert rows["kf"]["rmse_nm"] < 0.5 * rows["kf_firmware"]["rmse_nm"]
    assert rows["kf"]["rmse_nm"] < rows["omega_map"]["rmse_nm"]
    assert rows["kf"]["rmse_nm"] < rows["momentum"]["rmse_nm"]
    # the RTS smoother beats the filter it runs back over (the single random walk, the filter
    # before the IMM); the IMM's own estimate is another filter, and on this case now the better
    single = json.loads((tmp_path / "estimator.json").read_text())["single_random_walk"]
    assert single[0]["name"] == "push_gradual"
    assert rows["smoothed"]["rmse_nm"] < single[0]["rmse_nm"]
    # bounds from the chi^2 distribution for this run's effective sample size, at most M * K
    # (M = 3 seeds, K ticks); the NEES of a stuck gear is correlated for seconds, so far fewer
    k = rows["kf"]["steps"]
    assert rows["kf"]["seeds"] == 3 and k == len(read_log(tmp_path / "push_gradual" / "run.mcap").ticks) - 200
    assert rows["kf"]["anees_bounds_independent"] == pytest.approx(list(chi2_bounds(3, 3 * k)))
    n_eff = rows["kf"]["anees_n_eff"]
    assert 1.0 <= n_eff < 0.1 * 3 * k
    assert rows["kf"]["anees_bounds"] == pytest.approx(list(chi2_bounds(3, n_eff)))
    assert rows["kf"]["anis_n_eff"] <= 3 * k
    # the NEES split by the filter's regime: every tick in one of the three
    by_regime = rows["kf"]["by_regime"]
    assert [g["regime"] for g in by_regime] == ["stuck", "driving", "back-driven"]
    assert sum(g["share"] for g in by_regime) == pytest.approx(1.0)
    # the online filter in the loop logged the same estimate the firmware's filter computes offline
    log = tmp_path / "push_gradual" / "run.mcap"
    t = read_log(log).ticks
    online = float(np.sqrt(np.mean((t["est_tau"][:, 0] - t["tau_ext"][:, 0]) ** 2)))
    assert online == pytest.approx(rows["kf_firmware"]["rmse_nm"], rel=1e-6)
    assert main(["estimate", str(log), "--json"]) == 0
    est = json.loads(capsys.readouterr().out)
    assert est["estimators"]["kf"][0]["rmse_nm"] == pytest.approx(rows["kf"]["rmse_nm"], rel=1e-9)
    assert log.with_suffix(".estimates.npz").is_file()


def test_chi2_bounds_are_the_textbook_ones() -> None:
    # Bar-Shalom, Li, Kirubarajan (2001): M = 50 runs, n = 3: [2.36, 3.72]; m = 1, K = 1000: [0.914, 1.090]
    lo, hi = chi2_bounds(3, 50)
    assert (round(lo, 2), round(hi, 2)) == (2.36, 3.72)
    lo, hi = chi2_bounds(1, 1000)
    assert lo == pytest.approx(0.914, abs=1e-3) and hi == pytest.approx(1.090, abs=1e-3)
    lo, hi = chi2_bounds(3, 50 * 15800)  # the matrix's M and K: far tighter than the per-step ones
    assert 2.99 < lo < 3.0 < hi < 3.01


def test_estimate_uses_the_runs_profile_and_tick_rate() -> None:
    from rig.recorder import Log
    from rig.validate_estimator import run_dt, run_profile
    from virtual_device import load_profile

    text = load_profile().path.read_text().replace("value = 248.98", "value = 100.0", 1)
    meta = {"profile_text": text, "profile_file": "bench.toml", "tick_rate_hz": 2000}
    log = Log(meta, np.zeros(0), [], True)
    assert run_profile(log).number("motor.ratio") == 100.0
    assert run_dt(log) == 0.5e-3
    with pytest.raises(ValueError, match="tick_rate_hz"):
        run_dt(Log({}, np.zeros(0), [], True))
    # a log without the profile's text: the scenario's profile by name
    old = Log({"scenario_text": '[scenario]\nprofile = "cervical_orthosis"\n'}, np.zeros(0), [], True)
    assert run_profile(old).number("motor.ratio") == 248.98


def test_committed_estimator_document_is_generated() -> None:
    doc = Path(__file__).resolve().parents[1] / "docs" / "estimator.md"
    text = doc.read_text()
    assert "Generated by `rig validate-estimator`" in text and "friction_mismatch" in text
    for case in ("spring_x0.3", "spring_x3", "push_top", "sinusoid_push", "patient_holding"):
        assert f"| {case} |" in text  # the generalisation cases
    assert "## Goals" in text


# -- the offline filter's drivetrain input, on synthetic data whose truth is known -------------


def _offline(dt: float = 1e-3):  # type: ignore[no-untyped-def]
    from rig.estimator import device_model, drivetrain, offline_params
    from virtual_device import load_profile

    profile = load_profile()
    dm, cal = device_model(profile)
    return drivetrain(profile), offline_params(profile, dm, cal, dt)[0]


def _sensed(theta: np.ndarray, current: np.ndarray, seed: int, lsb: float):  # type: ignore[no-untyped-def]
    """The pot's quantised noisy angle and the current sensor's noisy current (one lane)."""
    rng = np.random.default_rng(seed)
    z = np.round((theta + rng.normal(0.0, 6.3e-4, len(theta))) / lsb) * lsb
    i = current + rng.normal(0.0, 0.018, len(current))
    return z[:, None], i[:, None]


def _run(dr, kp, theta, current, seed=1):  # type: ignore[no-untyped-def]
    from rig.estimator import run_directional

    z, i = _sensed(theta, current, seed, dr.play)
    n = len(theta)
    return run_directional([kp], dr, z, i, np.zeros((n, 1)), np.zeros((n, 1)))


def test_back_driven_push_is_estimated_through_the_back_driving_efficiency() -> None:
    """A patient's push back-drives the gear: the joint creeps at 0.1 rad/s against the motor's
    0.3 A. The joint then carries T/eta_back + c, 3.59 times Kt_out*I plus the Coulomb friction;
    the filter calls it back-driven and its estimate lies within 2 sigma of the truth."""
    from rig.estimator import BACK_DRIVEN

    dr, kp = _offline()
    n, amps, omega = 3000, 0.3, -0.1
    theta = omega * kp.dt * np.arange(n)
    current = np.full(n, amps)
    t_in = dr.kt_out * amps / dr.eta  # T into the gears
    truth = -(t_in / dr.eta_back + dr.coulomb)  # the joint at constant speed: D + tau_ext = 0
    run = _run(dr, kp, theta, current)
    late = slice(1000, n)
    assert np.mean(run.regime[late, 0] == BACK_DRIVEN) > 0.99
    err = run.tau[late, 0] - truth
    assert abs(float(np.mean(err))) < 0.1 * abs(truth)
    assert np.mean(np.abs(err) <= 2.0 * run.sigma[late, 0]) > 0.9
    # the firmware's nominal input Kt_out*I - c would be 3 times short of the push
    assert abs(truth) > 2.5 * abs(dr.kt_out * amps - dr.coulomb)


def test_driving_motion_takes_the_forward_efficiency() -> None:
    from rig.estimator import DRIVING

    dr, kp = _offline()
    n, amps, omega = 3000, 0.3, 0.1
    theta = omega * kp.dt * np.arange(n)
    truth = -(dr.kt_out * amps - dr.coulomb)  # eta T - c
    run = _run(dr, kp, theta, np.full(n, amps))
    late = slice(1000, n)
    assert np.mean(run.regime[late, 0] == DRIVING) > 0.99
    err = run.tau[late, 0] - truth
    assert abs(float(np.mean(err))) < 0.1 * abs(truth)
    assert np.mean(np.abs(err) <= 2.0 * run.sigma[late, 0]) > 0.9


def test_stuck_gear_with_integral_windup_keeps_the_truth_in_its_band() -> None:
    """The push stops the joint (back-driven creep, then stuck) and the controller's integral
    winds the current up from 0.2 to 0.4 A against the stuck gear; the patient pushes no
    harder. The held torque stays right, the band covers the truth, and sigma grows while
    stuck (the patient could change the push unseen)."""
    from rig.estimator import STUCK

    dr, kp = _offline()
    n1, n2 = 1500, 2500
    theta = np.concatenate([-0.1 * kp.dt * np.arange(n1), np.full(n2, -0.1 * kp.dt * n1)])
    current = np.concatenate([np.full(n1, 0.2), np.linspace(0.2, 0.4, n2)])
    truth = -(dr.kt_out * 0.2 / dr.eta / dr.eta_back + dr.coulomb)
    run = _run(dr, kp, theta, current, seed=3)
    stuck = slice(n1 + 100, n1 + n2)
    assert np.mean(run.regime[stuck, 0] == STUCK) > 0.99
    err = run.tau[stuck, 0] - truth
    assert np.mean(np.abs(err) <= 2.0 * run.sigma[stuck, 0]) > 0.95
    assert run.sigma[n1 + n2 - 1, 0] > 2.0 * run.sigma[n1 - 1, 0]
    # the firmware's nominal input would read the windup as the patient pushing harder
    nominal_end = -dr.kt_out * 0.4
    assert abs(nominal_end - truth) > 4.0 * abs(float(err[-500:].mean()))


def test_a_sub_count_tremor_is_not_taken_for_sliding() -> None:
    """The quantiser toggling under a +-0.5 count oscillation is no motion of the gear."""
    from rig.estimator import STUCK

    dr, kp = _offline()
    n = 4000
    k = np.arange(n)
    theta = 0.5 * dr.play + 0.5 * dr.play * np.sin(2 * np.pi * 5.0 * k * kp.dt)
    run = _run(dr, kp, theta, np.full(n, 0.05))
    assert np.mean(run.regime[200:, 0] == STUCK) > 0.98


def test_pot_angles_invert_the_bow_the_linear_calibration_reads() -> None:
    from rig.estimator import pot_angles
    from virtual_device import VirtualDevice, load_profile

    profile = load_profile()
    pot = VirtualDevice(profile, 1e-3, 0).joints[0].pot
    zero, per = pot.calibration()
    q = np.radians(np.linspace(-30.0, 30.0, 61))
    counts = np.array([pot._adc.counts(pot.voltage(a)) for a in q])
    ours = pot_angles(counts, profile)
    linear = np.radians((counts - zero) * per)
    half = 0.5 * np.radians(per)
    assert np.max(np.abs(ours - q)) <= half * 1.05
    assert np.max(np.abs(linear - q)) > 0.04 * np.pi / 180  # the bow: 0.05 deg at 20 deg


# -- the effective sample size behind the consistency bounds -----------------------------------


def _ar1(n: int, r: float, seed: int, lanes: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((n, lanes))
    x = np.zeros((n, lanes))
    for k in range(1, n):
        x[k] = r * x[k - 1] + e[k]
    return x[:, 0] if lanes == 1 else x


def test_effective_sample_size_of_white_noise_is_the_sample_count() -> None:
    rng = np.random.default_rng(11)
    one = effective_sample_size(rng.standard_normal(50_000))
    assert one["n_eff"] == pytest.approx(50_000, rel=0.05)
    # M independent seeds of white noise: all M * K samples count
    many = effective_sample_size(rng.standard_normal((5_000, 20)))
    assert many["n_eff"] == pytest.approx(100_000, rel=0.1)
    assert many["m_eff"] == pytest.approx(20, rel=0.1)


@pytest.mark.parametrize("r", [0.5, 0.9, 0.98])
def test_effective_sample_size_of_an_ar1_series(r: float) -> None:
    """N (1 - r) / (1 + r) for x_k = r x_{k-1} + w_k (tau_int = (1 + r) / (1 - r))."""
    n = 200_000
    got = effective_sample_size(_ar1(n, r, 5))
    assert got["n_eff"] == pytest.approx(n * (1 - r) / (1 + r), rel=0.12)
    assert got["tau_int"] == pytest.approx((1 + r) / (1 - r), rel=0.12)


def test_seeds_that_share_the_error_count_once() -> None:
    """A component common to every seed (the model's error on the shared ground truth) is not
    re-drawn by the seeds: M copies of one series are worth one series."""
    x = _ar1(40_000, 0.9, 8)
    copies = effective_sample_size(np.repeat(x[:, None], 30, axis=1))
    single = effective_sample_size(x)
    assert copies["m_eff"] == pytest.approx(1.0)
    assert copies["n_eff"] == pytest.approx(single["n_eff"], rel=1e-9)
    # half the variance shared, half independent across 30 seeds: M_eff = 1 / (1/2 + 1/60)
    rng = np.random.default_rng(9)
    mixed = rng.standard_normal((40_000, 1)) + rng.standard_normal((40_000, 30))
    assert effective_sample_size(mixed)["m_eff"] == pytest.approx(1.0 / (0.5 + 0.5 / 30), rel=0.05)


def test_honest_bounds_cover_a_consistent_but_correlated_nees() -> None:
    """The NEES of a consistent filter is correlated in time: the mean of 3-dof chi^2 samples
    built from AR(1) components. Over 200 repetitions the bounds from M * K independent
    samples reject far more than 5 %, the ones from the effective sample size about 5 %."""
    rng = np.random.default_rng(21)
    k, r, reps = 2_000, 0.95, 200
    naive = honest = 0
    for _ in range(reps):
        comp = np.zeros((k, 3))
        e = rng.standard_normal((k, 3)) * np.sqrt(1 - r * r)
        comp[0] = rng.standard_normal(3)
        for i in range(1, k):
            comp[i] = r * comp[i - 1] + e[i]
        nees = (comp**2).sum(axis=1)  # chi^2(3) at every tick, correlated in time
        m = nees.mean()
        lo, hi = chi2_bounds(3, k)
        naive += not lo <= m <= hi
        lo, hi = chi2_bounds(3, effective_sample_size(nees)["n_eff"])
        honest += not lo <= m <= hi
    assert naive / reps > 0.4
    assert honest / reps < 0.12


def test_effective_sample_size_names_a_series_too_short() -> None:
    with pytest.raises(ValueError, match="at least 4"):
        effective_sample_size(np.zeros(3))


# -- the IMM of two random walks for the patient's torque ---------------------------------------


def _run_modes(dr, kp, theta, current, modes, seed=1):  # type: ignore[no-untyped-def]
    from rig.estimator import run_directional

    z, i = _sensed(theta, current, seed, dr.play)
    n = len(theta)
    return run_directional([kp], dr, z, i, np.zeros((n, 1)), np.zeros((n, 1)), modes=modes)


def test_an_imm_of_one_mode_is_the_single_filter() -> None:
    from dataclasses import replace

    from rig.estimator import Mode

    dr, kp = _offline()
    n = 1500
    theta = 0.1 * kp.dt * np.arange(n)
    current = np.full(n, 0.3)
    one = _run_modes(dr, kp, theta, current, (Mode(q_tau=3e-3, sojourn=1.0),))
    single = _run_modes(dr, replace(kp, q_tau=3e-3), theta, current, None)
    assert np.allclose(one.x, single.x, rtol=0, atol=1e-12)
    assert np.allclose(one.p, single.p, rtol=0, atol=1e-15)


def test_the_imm_takes_a_step_fast_and_a_steady_torque_with_a_narrow_band() -> None:
    """The joint drives at 0.1 rad/s; at 1.5 s the motor's current steps from 0.2 to 0.5 A, so
    the load on the joint steps by Kt_out * 0.3 A. The smooth mode alone follows the step
    late, the one random walk of Q_TAU is wider where the load is steady; the IMM switches to
    its fast mode at the step, follows it as fast as the fast walk, and its band is narrower
    than the fast walk's before the step, with the truth inside it."""
    from dataclasses import replace

    from rig.estimator import IMM_MODES, Q_TAU

    dr, kp = _offline()
    n, k0 = 3000, 1500
    theta = 0.1 * kp.dt * np.arange(n)
    current = np.where(np.arange(n) < k0, 0.2, 0.5)
    truth = -(dr.kt_out * current - dr.coulomb)
    imm = _run_modes(dr, kp, theta, current, IMM_MODES)
    slow = _run_modes(dr, replace(kp, q_tau=min(m.q_tau for m in IMM_MODES)), theta, current, None)
    walk = _run_modes(dr, replace(kp, q_tau=Q_TAU), theta, current, None)

    def rise(run):  # type: ignore[no-untyped-def]
        step = truth[k0] - truth[k0 - 1]
        hit = np.flatnonzero((run.tau[k0:, 0] - truth[k0 - 1]) / step >= 0.9)
        return int(hit[0])

    assert rise(imm) <= rise(walk) + 5
    assert rise(slow) > 2 * rise(imm)
    fast_p = imm.mode_probability[:, 0, 1]
    assert fast_p[k0 : k0 + 60].max() > 0.5 > fast_p[1000:k0].max()
    steady = slice(800, k0)
    assert np.median(imm.sigma[steady, 0]) < 0.7 * np.median(walk.sigma[steady, 0])
    assert np.mean(np.abs(imm.tau[200:, 0] - truth[200:]) <= 2.0 * imm.sigma[200:, 0]) > 0.9


def test_a_mode_that_leaves_within_a_tick_is_named() -> None:
    from rig.estimator import Mode, run_directional

    dr, kp = _offline()
    z = np.zeros((10, 1))
    with pytest.raises(ValueError, match="sojourn"):
        run_directional([kp], dr, z, z, z, z, modes=(Mode(1e-3, 10.0), Mode(0.2, 1e-4)))


def _release(dr, kp, n: int = 3000, k0: int = 1500):  # type: ignore[no-untyped-def]
    """A joint held by its stuck gear against a patient's -0.11 N.m while the controller's
    integral has wound the motor up to 0.3 A; at k0 the patient lets go. The motor then drives
    the joint for 30 ms before the current falls to zero, and the joint coasts to a stop on its
    Coulomb friction (the force step's release, docs/estimator.md)."""
    theta, cur, truth = np.zeros(n), np.zeros(n), np.zeros(n)
    th = om = 0.0
    for k in range(n):
        cur[k] = 0.3 if k < k0 + 30 else 0.0
        truth[k] = -0.11 if k < k0 else 0.0
        if k >= k0:
            tin = dr.kt_out * cur[k]
            d = tin - dr.coulomb * (np.sign(om) if om else 1.0)
            om_new = om + d / kp.m * kp.dt
            om_new = 0.0 if om and np.sign(om_new) != np.sign(om) else om_new
            th += 0.5 * (om + om_new) * kp.dt
            om = om_new
        theta[k] = th
    return theta, cur, truth, k0


def test_the_release_of_a_held_push_does_not_overshoot() -> None:
    """When the patient lets go the joint breaks away a few ticks before the potentiometer
    shows two counts of travel, and the filter, which held omega = 0 with the gear stuck, meets
    the joint already moving. Its speed is then uncertain by about a count over the last step's
    interval; without that in P the whole innovation went into tau_ext, through the fast mode,
    and the estimate overshot to three times the released torque (314 mN.m for 110)."""
    from rig.estimator import IMM_MODES

    dr, kp = _offline()
    theta, cur, truth, k0 = _release(dr, kp)
    assert np.degrees(theta[-1]) > 2.0  # the joint moved: tens of counts
    run = _run_modes(dr, kp, theta, cur, IMM_MODES)
    err = run.tau[k0:, 0] - truth[k0:]
    assert np.abs(err).max() < 1.2 * 0.11


# -- N joints, and the torque class ------------------------------------------------------------

def _estimate_cli(log: Path, capsys: pytest.CaptureFixture[str]) -> dict:  # type: ignore[type-arg]
    assert main(["estimate", str(log), "--json"]) == 0
    return json.loads(capsys.readouterr().out)  # type: ignore[no-any-return]


def test_rig_estimate_on_a_one_joint_device(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`rig estimate` on the one-joint example (a pwm device): every estimator, one joint."""
    from rig import Run, load_scenario
    from rig.scenario import SCENARIO_DIR

    sc = load_scenario(SCENARIO_DIR / "one_joint_swing.toml")
    sc.duration = 1.0
    res = Run(sc, tmp_path, firmware="inproc").execute()
    assert res.error is None
    out = _estimate_cli(res.log, capsys)
    assert set(out["estimators"]) == {"kf", "kf_firmware", "smoothed", "omega_map", "momentum"}
    for name, per_joint in out["estimators"].items():
        assert len(per_joint) == 1 and np.isfinite(per_joint[0]["rmse_nm"]), name
    npz = np.load(res.log.with_suffix(".estimates.npz"))
    assert npz["kf"].shape == npz["truth"].shape == (1000, 1)
    # the text output names the joint(s) it has
    assert main(["estimate", str(res.log)]) == 0
    text = capsys.readouterr().out
    assert "RMSE q1 " in text and "q2" not in text


def test_the_estimators_run_on_three_pwm_joints(tmp_path: Path) -> None:
    """estimate_run takes the joint count from the profile: N pots and N currents, N duties."""
    from rig.estimator import estimate_run
    from tests.test_njoint_device import chain_urdf, three_joint_text
    from virtual_device import VirtualDevice, load_profile

    (tmp_path / "chain.urdf").write_text(chain_urdf())
    (tmp_path / "chain.toml").write_text(three_joint_text())
    prof = load_profile(tmp_path / "chain.toml")
    dev = VirtualDevice(prof, 1e-3, 0)
    cal = dev.firmware_calibration()
    n = 300
    adc = np.zeros((n, 6))
    for j in range(3):
        adc[:, j] = round(cal[f"POT{j + 1}_ZERO_COUNTS"])
        adc[:, 3 + j] = round(cal[f"CUR{j + 1}_ZERO_COUNTS"])
    est = estimate_run(adc, np.zeros((n, 3)), prof, "phidgets", 1e-3)
    for name in ("kf", "kf_firmware", "smoothed", "omega_map", "momentum", "sigma"):
        a = getattr(est, name)
        assert a.shape == (n, 3) and np.all(np.isfinite(a)), name
    # the third joint at rest, no current: nothing there to estimate
    assert np.abs(est.kf_firmware[:, 2]).max() < 5e-3


def test_the_torque_class_estimates_with_the_commanded_torque(tmp_path: Path) -> None:
    """A torque drive has no current sensor: the filter's input is the drive's commanded torque
    (the D/A counts through TQ{j}_NM_PER_VOLT), as the firmware's own filter has it (fw.c). A
    joint of the exoskeleton's calibration driven by a known command against a constant
    patient torque: the filter finds the patient's torque."""
    from rig.estimator import estimate_torque_run
    from virtual_device import load_profile
    from virtual_device.torque_device import TorqueDevice

    prof = load_profile("upper_limb_exoskeleton")
    dt, n, m = 1e-3, 3000, 0.05
    cal = TorqueDevice(prof, dt, 0).firmware_calibration()
    nj = len(prof.joints)
    zero, vpc = cal["DAC_ZERO_COUNTS"], cal["DAC_VOLTS_PER_COUNT"]
    dac = np.full((n, nj), round(zero))
    per = [1.0 / (vpc * cal[f"TQ{j + 1}_NM_PER_VOLT"]) for j in range(nj)]  # counts per N.m
    # joint 3: a patient's 0.4 N.m from 0.5 s, the command a sinusoid of 0.3 N.m (whole counts)
    t = np.arange(n) * dt
    cmd = np.round(0.3 * np.sin(2 * np.pi * 0.5 * t) * per[2])
    dac[:, 2] = zero + cmd
    tau_cmd = cmd / per[2]
    truth = np.where(t >= 0.5, 0.4, 0.0)
    q, dq = np.zeros(n), 0.0
    for k in range(1, n):  # the joint a pure inertia m, the command in force over the tick before
        acc = (tau_cmd[k - 1] + truth[k - 1]) / m
        dq += acc * dt
        q[k] = q[k - 1] + dq * dt
    adc = np.zeros((n, nj))
    for j in range(nj):
        adc[:, j] = round(cal[f"POT{j + 1}_ZERO_COUNTS"])
    adc[:, 2] = np.round(cal["POT3_ZERO_COUNTS"] + np.degrees(q) / cal["POT3_DEG_PER_COUNT"])
    est = estimate_torque_run(adc, dac, prof, dt, masses=[m] * nj)
    assert est.kf.shape == (n, nj) and est.regime is None
    late = t > 1.5
    assert np.abs(est.kf[late, 2] - 0.4).max() < 0.05
    assert np.abs(est.kf[:, [0, 1, 3, 4, 5, 6]]).max() < 1e-6  # the still joints: nothing
    assert abs(float(np.mean(est.momentum[late, 2])) - 0.4) < 0.02  # the observer: on the KF's noisy rate


def test_rig_estimate_on_the_exoskeleton(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`rig estimate` on a run of the exoskeleton (torque drives, no current sensor): seven joints
    of every estimator, the filter on the commanded torque."""
    from rig import Run, load_scenario

    sc = load_scenario("exo_shoulder_rotation")
    sc.duration = 0.5
    res = Run(sc, tmp_path, firmware="inproc").execute()
    assert res.error is None
    out = _estimate_cli(res.log, capsys)
    for name, per_joint in out["estimators"].items():
        assert len(per_joint) == 7 and all(np.isfinite(x["rmse_nm"]) for x in per_joint), name
    assert main(["estimate", str(res.log)]) == 0
    assert "RMSE q1..q7" in capsys.readouterr().out


def test_regime_decomposition_splits_e2_over_p_by_the_filters_regime() -> None:
    """Where the NEES comes from: e_i^2 / P_ii averaged over the ticks of each regime the filter
    was in (0 stuck, 1 driving, 2 back-driven), with the regime's share of the ticks; a regime
    the run never entered has share 0 and no ratios."""
    from rig.validate_estimator import regime_decomposition

    # (K = 4 ticks, S = 1 lane, 3 states)
    e = np.array([[[1.0, 0.0, 2.0]], [[0.0, 1.0, 0.0]], [[2.0, 2.0, 1.0]], [[1.0, 1.0, 1.0]]])
    cov = np.tile(np.diag([1.0, 2.0, 4.0]), (4, 1, 1, 1))
    regime = np.array([[0], [0], [1], [1]])
    d = regime_decomposition(e, cov, regime)
    assert [r["regime"] for r in d] == ["stuck", "driving", "back-driven"]
    stuck, driving, back = d
    assert stuck["share"] == 0.5 and driving["share"] == 0.5 and back["share"] == 0.0
    assert stuck["e2_over_p"] == pytest.approx([0.5, 0.25, 0.5])  # (1 + 0) / 2, (0 + 1/2) / 2, (1 + 0) / 2
    # (4 + 1) / 2, (2 + 1/2) / 2, (1/4 + 1/4) / 2
    assert driving["e2_over_p"] == pytest.approx([2.5, 1.25, 0.25])
    assert stuck["nees"] == pytest.approx(1.25)  # (1 + 0 + 1) and (0 + 1/2 + 0) over two ticks
    assert driving["tau_rms_error"] == pytest.approx(1.0)
    assert driving["tau_rms_sigma"] == pytest.approx(2.0)
    assert back["e2_over_p"] is None and back["nees"] is None


def test_hold_age_profile_compares_the_held_error_with_its_sigma_as_the_hold_lasts() -> None:
    """While the gear is stuck: tau_ext's rms error and rms sigma by the time since the joint
    stopped; a hold's age restarts at every stop, and sliding ticks are left out."""
    from rig.validate_estimator import hold_age_profile

    dt = 0.1
    regime = np.array([1, 0, 0, 0, 1, 0, 0])[:, None]  # stuck ticks aged 0, 0.1, 0.2 s, then 0, 0.1 s
    err = np.array([9.0, 1.0, 3.0, 5.0, 9.0, 1.0, 3.0])[:, None]
    var = np.array([9.0, 4.0, 4.0, 16.0, 9.0, 4.0, 4.0])[:, None]
    prof = hold_age_profile(err, var, regime, dt, edges=(0.0, 0.15, 1.0))
    assert [(p["from_s"], p["to_s"]) for p in prof] == [(0.0, 0.15), (0.15, 1.0)]
    first, second = prof
    assert first["share"] == pytest.approx(4 / 7) and second["share"] == pytest.approx(1 / 7)
    assert first["tau_rms_error"] == pytest.approx(np.sqrt((1 + 9 + 1 + 9) / 4))
    assert first["tau_rms_sigma"] == pytest.approx(2.0)
    assert second["tau_rms_error"] == pytest.approx(5.0) and second["tau_rms_sigma"] == pytest.approx(4.0)


def test_regime_decomposition_counts_the_plants_motion_in_each_regime() -> None:
    """With the plant's omega (K,) given: the fraction of each regime's samples in which the
    joint actually moved faster than 1 mrad/s (a stuck call that is a slow slide counts)."""
    from rig.validate_estimator import regime_decomposition

    e = np.zeros((4, 2, 3))
    cov = np.tile(np.eye(3), (4, 2, 1, 1))
    regime = np.array([[0, 0], [0, 1], [0, 1], [1, 1]])
    omega = np.array([0.0, 0.05, -2e-3, 0.0])
    stuck, driving, back = regime_decomposition(e, cov, regime, omega)
    assert stuck["moving"] == pytest.approx(2 / 4)  # ticks 1 and 2 of the four stuck samples
    assert driving["moving"] == pytest.approx(2 / 4)
    assert back["moving"] is None
    assert regime_decomposition(e, cov, regime)[0]["moving"] is None
