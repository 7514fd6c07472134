"""The interaction-torque estimator: implementation, smoother, consistency, regression."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig import read_log
from rig.cli import main
from rig.estimator import Kf3, default_params, filterpy_filter, rts_smooth, run_filter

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
    """Seeded regression: on the gradual push, the KF's RMSE stays under 18 mN.m
    (13.8 measured by `rig validate-estimator`), and beats both baselines."""
    code = main(["validate-estimator", "--case", "push_gradual", "--seeds", "3", "--json",
                 "--out", str(tmp_path), "--doc", str(tmp_path / "estimator.md"),
                 "--firmware", str(asan_firmware)])
    assert code == 0
    rows = {r["estimator"]: r for r in json.loads(capsys.readouterr().out)["cases"]}
    assert set(rows["kf"]) >= {"name", "estimator", "rmse_nm", "rmse_pct", "max_err_nm", "bias_nm",
                               "rise90_ms", "anees", "anees_bounds", "anis", "anis_bounds"}
    assert rows["kf"]["rmse_nm"] < 0.018
    assert rows["kf"]["rmse_nm"] < rows["omega_map"]["rmse_nm"]
    assert rows["kf"]["rmse_nm"] < rows["momentum"]["rmse_nm"]
    assert rows["smoothed"]["rmse_nm"] < rows["kf"]["rmse_nm"]
    # the online filter in the loop logged the same estimate the offline one computes
    log = tmp_path / "push_gradual" / "run.mcap"
    t = read_log(log).ticks
    online = float(np.sqrt(np.mean((t["est_tau"][:, 0] - t["tau_ext"][:, 0]) ** 2)))
    assert online == pytest.approx(rows["kf"]["rmse_nm"], rel=1e-6)
    assert main(["estimate", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimators"]["kf"][0]["rmse_nm"] == pytest.approx(rows["kf"]["rmse_nm"], rel=1e-9)
    assert log.with_suffix(".estimates.npz").is_file()


def test_committed_estimator_document_is_generated() -> None:
    doc = Path(__file__).resolve().parents[1] / "docs" / "estimator.md"
    text = doc.read_text()
    assert "Generated by `rig validate-estimator`" in text and "friction_mismatch" in text
