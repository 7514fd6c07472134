"""The seed controllers' behaviours, in closed loop and on the nominal model."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rig import Run, load_scenario, read_log
from rig.cli import main
from rig.presets import preset_params
from rig.reference.common import CtlIn, Model
from rig.reference.sliding import Asmc, AsmcParams


def test_asmc_sliding_variable_converges_on_the_nominal_model() -> None:
    """docs/controllers.md: with tau = M H^-1 (w tau_tr + (1 - w) tau_c) the sliding
    dynamics are dS/dt = -K nu S/|S| on the nominal model, so S -> 0. A wrong sign in
    eq. 19 would drive it away instead."""
    p = preset_params("ASMC", "tuned")
    params = AsmcParams(h=(0.02, 0.02), ktr0=(4.0, 4.0), kc0=(4.0, 4.0), k_plus=10.0, mu=2.5,
                        adapt_m=(10.0, 10.0), gamma0=2.5, gamma1=4.2, alpha=0.5, lam=0.2, eps=0.05,
                        eps_s=p["ASMC_EPS_S"], ratio_tau=0.05)
    m = (2.2e-3, 9e-4)
    ctl = Asmc(params, Model(m=m, g1a=0.0, g1b=0.0))
    q, dq, dt = [0.2, -0.1], [0.0, 0.0], 1e-4
    s_norm = []
    for k in range(20000):  # 2 s, q_d = 0
        x = CtlIn(q=list(q), dq=list(dq), qd=[0.0, 0.0], dqd=[0.0, 0.0], ddqd=[0.0, 0.0],
                  ddelta=list(dq), f_hat=[0.0, 0.0], w=1.0, dt=dt)
        out = ctl.step(x)
        for j in range(2):  # the nominal plant: M ddq = tau
            dq[j] += out.tau[j] / m[j] * dt
            q[j] += dq[j] * dt
        if k % 1000 == 0:
            s_norm.append(math.hypot(*out.s))
    assert s_norm[0] > 0.2
    assert s_norm[-1] < 1e-3  # inside the boundary layer eps_s and shrinking
    assert abs(q[0]) < 1e-3 and abs(q[1]) < 1e-3


@pytest.mark.firmware
@pytest.mark.parametrize("controller", ["SMC", "ASMC", "FSMC"])
def test_each_controller_tracks_the_default_therapy(asan_firmware: Path, tmp_path: Path,
                                                    controller: str) -> None:
    sc = load_scenario("lateral_bending")
    sc.duration = 8.0
    sc.controller.name = controller
    res = Run(sc, tmp_path, firmware=asan_firmware).execute()
    assert res.error is None
    assert max(res.metrics["rmse_deg"]) < 1.0  # the bound of docs/tracking.md
    t = read_log(res.log).ticks
    if controller in ("ASMC", "FSMC"):  # telemetry level 1 reaches the log
        assert np.all(t["k_a"][100:, 0] > 0)


@pytest.fixture(scope="module")
def pushes(asan_firmware: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    out = {}
    for label, params in (("impedance", {}), ("none", {"IMP_ENABLE": 0.0})):
        sc = load_scenario("patient_push_gradual")
        # the controllers themselves, without the interaction-torque supervisor (SR-6)
        sc.controller.params = {**params, "INTERACTION_LIMIT_NM": 100.0}
        res = Run(sc, tmp_path_factory.mktemp(label), firmware=asan_firmware).execute()
        assert res.error is None
        out[label] = read_log(res.log).ticks
    return out


PUSH = (2.0, 9.1)  # the push's start and the end of its release (scenario)


@pytest.mark.firmware
def test_impedance_part_stops_forcing_and_holds(pushes: dict[str, np.ndarray]) -> None:
    t = pushes["impedance"]
    win = (t["t"] >= PUSH[0]) & (t["t"] <= PUSH[1])
    # below 0.2 N.m, two thirds of the motors' 0.29 N.m: the orthosis yields the lead
    peak = np.abs(t["tau_ext"][win, 0]).max()
    assert peak < 0.2
    # with the push fully on (rise over at 4 s) the patient is in charge and q_d is
    # frozen (eq. 7 with w = 0); around the threshold w wavers, so judge the plateau. With
    # the gear's load-dependent losses (docs/device.md) the held gear carries part of the push
    # through its friction, so the current-based f_hat scatters (0.10-0.19 N.m against a true
    # 0.16 N.m) and w leaves 0 on about 1 % of the plateau's ticks: q_d creeps by a tenth of
    # a degree instead of standing still
    plateau = (t["t"] >= 4.5) & (t["t"] <= 8.5)
    assert np.mean(t["w"][plateau] < 0.05) > 0.98
    assert np.degrees(np.ptp(t["q_d"][plateau, 0])) < 0.25
    assert np.degrees(np.ptp(t["q"][plateau, 0])) < 0.5  # and the position is held
    # after the release the tracking error falls below 0.5 deg within 2 s
    after = t["t"] > PUSH[1] + 2.0
    assert np.degrees(np.abs(t["q"][after, 0] - t["q_ref"][after, 0])).max() < 0.5


@pytest.mark.firmware
def test_without_the_impedance_part_the_controller_keeps_forcing(pushes: dict[str, np.ndarray]) -> None:
    win = (pushes["none"]["t"] >= PUSH[0]) & (pushes["none"]["t"] <= PUSH[1])
    peak_none = np.abs(pushes["none"]["tau_ext"][win, 0]).max()
    peak_imp = np.abs(pushes["impedance"]["tau_ext"][win, 0]).max()
    assert np.all(pushes["none"]["w"] == 1.0)
    assert peak_none > 1.5 * peak_imp
    assert peak_none > 0.29  # the motors push as hard as they can


@pytest.mark.firmware
def test_rig_reproduce_json_and_document(asan_firmware: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    doc = tmp_path / "docs" / "reproduction.md"
    code = main(["reproduce", "--cases", "fsmc_exo_*_1ms", "--out", str(tmp_path / "runs"), "--doc", str(doc),
                 "--firmware", str(asan_firmware), "--json"])
    assert code == 0
    cases = json.loads(capsys.readouterr().out)["cases"]
    assert {c["name"] for c in cases} == {"fsmc_exo_pid_1ms", "fsmc_exo_pid_tuned_1ms", "fsmc_exo_fsmc_1ms"}
    for c in cases:
        assert set(c) >= {"name", "controller", "rmse_deg", "max_err_deg", "tracking_error_pct", "energy",
                          "chattering_tv", "peak_interaction_nm"}
        assert c["peak_interaction_nm"] is None  # no push in this comparison
    by = {(c["controller"], c["preset"]): c for c in cases}
    assert by["FSMC", "tuned"]["tracking_error_pct"] < by["PID", "fsmc_exo"]["tracking_error_pct"]
    text = doc.read_text()
    assert "Generated by `rig reproduce`" in text and "[FSMC-exo] eq. 21" in text
    assert "the fuzzy SMC tracks better than the PID tuned for this plant — **holds**" in text
    assert (doc.parent / "figures" / "fsmc_exo_1ms.png").is_file()


def test_committed_reproduction_document_is_generated() -> None:
    doc = Path(__file__).resolve().parents[1] / "docs" / "reproduction.md"
    text = doc.read_text()
    assert text.startswith("# The papers' comparisons, rerun on this plant")
    assert "Generated by `rig reproduce`" in text
    for fig in ("fig5_tracking_1ms", "fig6_zoom_10ms", "fig8_gradual_1ms", "fig8_fast_10ms", "fsmc_exo_1ms",
                "exo_shoulder_rotation_1ms"):
        assert (doc.parent / "figures" / f"{fig}.png").is_file()
    assert "[FSMC-exo] eq. 21 on the exoskeleton" in text


@pytest.mark.firmware
def test_impedance_controller_with_the_kalman_estimate(asan_firmware: Path, tmp_path: Path) -> None:
    """f_hat from the firmware's Kalman filter (preset tuned_kf): it is the rig's filter
    to the telemetry's resolution, and the controller still stops forcing the patient."""
    sc = load_scenario("patient_push_gradual")
    sc.controller.preset = "tuned_kf"
    sc.controller.params = {"INTERACTION_LIMIT_NM": 100.0}
    res = Run(sc, tmp_path, firmware=asan_firmware).execute()
    assert res.error is None
    t = read_log(res.log).ticks
    from firmware_link import load_catalogue

    lsb = load_catalogue()["TELEM_IMP"].scale("f_hat1", 1)  # TELEM_IMP carries f_hat in these steps
    assert np.abs(t["f_hat"][5:, 0] - t["est_tau"][5:, 0]).max() < 0.5 * lsb + 5e-6
    win = (t["t"] >= PUSH[0]) & (t["t"] <= PUSH[1])
    assert np.abs(t["tau_ext"][win, 0]).max() < 0.2
    plateau = (t["t"] >= 4.5) & (t["t"] <= 8.5)
    # as in test_impedance_part_stops_forcing_and_holds: the held gear's friction scatters the
    # current-based f_hat (0.10-0.19 N.m against 0.17), and w leaves 0 on a few ticks
    assert np.mean(t["w"][plateau] < 0.05) > 0.98
    assert np.degrees(np.ptp(t["q_d"][plateau, 0])) < 0.25
