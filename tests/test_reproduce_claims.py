"""rig reproduce: every claim is computed from the runs' numbers, and an asserted claim that does
not hold makes the command exit 1 (no firmware: the rows are given)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig import reproduce
from rig.cli import main
from rig.loop import Run
from rig.scenario import load_scenario


def fsmc_exo_rows(fsmc_tv: float, fsmc_err: float) -> list[dict[str, Any]]:
    def row(label: str, controller: str, preset: str, err: float, tv: float) -> dict[str, Any]:
        return {"name": f"fsmc_exo_{label}", "group": "fsmc_exo", "controller": controller, "preset": preset,
                "period_ms": 1, "label": label, "rmse_deg": [0.1, 0.0], "max_err_deg": [0.3, 0.0],
                "tracking_error_pct": err, "energy": 1.0, "chattering_tv": tv,
                "chattering_hf_fraction": [0.1, 0.1], "peak_interaction_nm": None}
    return [row("PID (fsmc_exo)", "PID", "fsmc_exo", 6.27, 860.0),
            row("PID (tuned)", "PID", "tuned", 1.53, 64.0),
            row("FSMC (tuned)", "FSMC", "tuned", fsmc_err, fsmc_tv)]


def by_key(claims: list[reproduce.Claim]) -> dict[str, reproduce.Claim]:
    return {c.key: c for c in claims}


def test_claims_are_computed_from_the_numbers() -> None:
    c = by_key(reproduce.compute_claims(fsmc_exo_rows(fsmc_tv=241.6, fsmc_err=0.47)))
    assert c["fsmc_exo_track_paper_pid"].holds and c["fsmc_exo_track_tuned_pid"].holds
    assert c["fsmc_exo_chatter_paper_pid"].holds and not c["fsmc_exo_chatter_tuned_pid"].holds
    assert "241.6/s against 64.0/s" in c["fsmc_exo_chatter_tuned_pid"].numbers
    assert "0.47 % against 1.53 %" in c["fsmc_exo_track_tuned_pid"].numbers
    assert c["fsmc_exo_track_paper_pid"].asserted
    assert not c["fsmc_exo_track_tuned_pid"].asserted and not c["fsmc_exo_chatter_tuned_pid"].asserted
    assert reproduce.failed_assertions(list(c.values())) == []
    # worse than the tuned PID only: a finding, not a failure
    worse = by_key(reproduce.compute_claims(fsmc_exo_rows(fsmc_tv=241.6, fsmc_err=1.6)))
    assert worse["fsmc_exo_track_paper_pid"].holds and not worse["fsmc_exo_track_tuned_pid"].holds
    assert reproduce.failed_assertions(list(worse.values())) == []
    # worse than the paper's PID too: the paper's claim fails
    worst = by_key(reproduce.compute_claims(fsmc_exo_rows(fsmc_tv=241.6, fsmc_err=7.0)))
    assert [x.key for x in reproduce.failed_assertions(list(worst.values()))] == ["fsmc_exo_track_paper_pid"]


@pytest.mark.parametrize(("err", "code"), [(0.47, 0), (1.6, 0), (7.0, 1)])
def test_an_asserted_claim_that_fails_fails_the_command(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str],
                                                        err: float, code: int) -> None:
    rows = fsmc_exo_rows(fsmc_tv=241.6, fsmc_err=err)
    monkeypatch.setattr(reproduce, "reproduce",
                        lambda *a, **k: (rows, reproduce.compute_claims(rows)))
    assert main(["reproduce", "--out", str(tmp_path), "--doc", str(tmp_path / "r.md")]) == code
    out = capsys.readouterr().out
    claim = "asserted claim does not hold: fsmc_exo_1: the fuzzy SMC tracks better than the paper's PID"
    assert (claim in out) == bool(code)


def test_a_case_pattern_that_matches_nothing_is_a_clear_error(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "--cases", "nothing_*", "--out", str(tmp_path)]) == 2
    assert "--cases 'nothing_*' matches no case" in capsys.readouterr().err


def test_the_exo_cases_exist_on_shoulder_rotation_at_1ms() -> None:
    """The paper's PID and fuzzy SMC (the departures on the held joints), the PID tuned for this
    plant on q3 (the held joints as the paper's PID), and both controllers with the paper's gains
    on every joint (no departure: what the departures are for)."""
    exo = {c.name: c for c in reproduce.cases() if c.name.startswith("exo_")}
    assert set(exo) == {"exo_pid_1ms", "exo_pid_tuned_1ms", "exo_fsmc_1ms", "exo_pid_every_joint_1ms",
                        "exo_fsmc_every_joint_1ms"}
    assert {(c.controller, c.preset) for c in exo.values()} == {("PID", "fsmc_exo"), ("FSMC", "paper")}
    assert all(c.period_ms == 1 and c.joint == 2 for c in exo.values())
    assert {n for n, c in exo.items() if c.scenario_params} == {"exo_pid_1ms", "exo_pid_tuned_1ms",
                                                                "exo_fsmc_1ms"}
    assert {c.scenario for c in exo.values()} == {"exo_shoulder_rotation", "exo_shoulder_rotation_fsmc"}
    assert set(exo["exo_pid_tuned_1ms"].params) == {"KP3", "KI3", "KD3"}
    assert len({c.label for c in exo.values()}) == len(exo)  # the claims pick the rows by label
    # the shipped cases hold every joint but q3; the every-joint ones run the controller on all 7
    for name, c in exo.items():
        ctl = reproduce.case_scenario(c).controller
        every = "every_joint" in name
        assert ctl.joints == (None if every else (3,)), name
        assert (ctl.hold_preset is None) == (every or c.controller == "PID"), name
        assert ctl.firmware_params(7).get("CONTROLLER_JOINTS") == (None if every else 4.0), name


def test_the_exo_tuned_pid_is_the_orthosis_rule_on_the_nominal_inertia() -> None:
    """docs/tracking.md's rule (omega_n 40 rad/s, zeta 0.4, Ki = 5 Kp) on q3's nominal inertia
    MODEL_M3 at the scenario's start pose, as the firmware gets it (rig/loop.py torque_model)."""
    import math

    from rig.loop import torque_model
    from sim.exoskeleton import ExoskeletonPlant
    from virtual_device import load_profile

    prof = load_profile(reproduce.EXO_DEVICE)
    q0 = [math.radians(x) for x in load_scenario("exo_shoulder_rotation").initial_q_deg]
    plant = ExoskeletonPlant(prof, 1e-3)
    try:
        m3 = torque_model(prof, plant, q0)["MODEL_M3"]
    finally:
        plant.close()
    gains = reproduce.exo_tuned_pid()
    assert gains["MODEL_M3"] == pytest.approx(m3)
    assert gains["KP3"] == pytest.approx(m3 * 40.0**2)
    assert gains["KD3"] == pytest.approx(2 * 0.4 * 40.0 * m3)
    assert gains["KI3"] == pytest.approx(5.0 * gains["KP3"])
    assert next(c for c in reproduce.cases() if c.name == "exo_pid_tuned_1ms").params == {
        k: gains[k] for k in ("KP3", "KI3", "KD3")}


def exo_rows(fsmc_err: float, pid_err: float = 4.88, fsmc_tv: float = 574.2,
             every_e5: float = 17.9, every_safe: list[str] | None = None) -> list[dict[str, Any]]:
    def row(name: str, controller: str, preset: str, label: str, err: float, tv: float, e5: float = 0.2,
            safe: list[str] | None = None) -> dict[str, Any]:
        return {"name": name, "group": "exo", "controller": controller, "preset": preset, "period_ms": 1,
                "label": label, "rmse_deg": [0.0] * 7, "max_err_deg": [0.0] * 4 + [e5, 0.0, 0.0],
                "tracking_error_pct": err, "energy": 1.0, "chattering_tv": tv,
                "chattering_hf_fraction": [0.0] * 7, "peak_interaction_nm": None,
                "safe_s": None if safe is None else 0.112, "safe_faults": safe or []}
    return [row("exo_pid_1ms", "PID", "fsmc_exo", "PID (fsmc_exo)", pid_err, 57.4),
            row("exo_pid_tuned_1ms", "PID", "fsmc_exo", "PID (tuned q3)", 0.22, 68.3),
            row("exo_fsmc_1ms", "FSMC", "paper", "FSMC (paper)", fsmc_err, fsmc_tv),
            row("exo_pid_every_joint_1ms", "PID", "fsmc_exo", "PID (fsmc_exo, every joint)", 4.76, 674.2,
                e5=every_e5),
            row("exo_fsmc_every_joint_1ms", "FSMC", "paper", "FSMC (paper, every joint)", 79.8, 1.1,
                safe=["JOINT_LIMIT"] if every_safe is None else every_safe)]


def test_the_exo_claims_are_computed_from_the_numbers() -> None:
    c = by_key(reproduce.compute_claims(exo_rows(fsmc_err=3.22)))
    assert c["exo_track_paper_pid"].holds and c["exo_track_paper_pid"].asserted
    assert "3.22 % against 4.88 %; the paper: 4.15 % against 11.42 %" in c["exo_track_paper_pid"].numbers
    assert not c["exo_ratio_paper"].holds and not c["exo_ratio_paper"].asserted  # 0.66 > 0.36
    assert c["exo_ratio_paper"].section == "exo_1"
    assert by_key(reproduce.compute_claims(exo_rows(fsmc_err=1.5)))["exo_ratio_paper"].holds
    worst = reproduce.compute_claims(exo_rows(fsmc_err=5.0))
    assert [x.key for x in reproduce.failed_assertions(worst)] == ["exo_track_paper_pid"]
    # both baselines, tracking and chattering: findings, not assertions
    def claim(key: str, **kw: Any) -> reproduce.Claim:
        return by_key(reproduce.compute_claims(exo_rows(fsmc_err=3.22, **kw)))[key]

    assert not c["exo_track_tuned_pid"].holds and "3.22 % against 0.22 %" in c["exo_track_tuned_pid"].numbers
    assert not c["exo_chatter_paper_pid"].holds
    assert "574.2/s against 57.4/s" in c["exo_chatter_paper_pid"].numbers
    assert not c["exo_chatter_tuned_pid"].holds
    assert claim("exo_chatter_paper_pid", fsmc_tv=20.0).holds
    findings = ("exo_track_tuned_pid", "exo_chatter_paper_pid", "exo_chatter_tuned_pid", "exo_departure_pid",
                "exo_departure_fsmc")
    assert not any(c[k].asserted for k in findings)
    # the departures, computed from the runs with the paper's gains on every joint
    assert c["exo_departure_pid"].holds
    assert "17.90° with the paper's gains on every joint" in c["exo_departure_pid"].numbers
    assert not claim("exo_departure_pid", every_e5=0.5).holds
    assert c["exo_departure_fsmc"].holds and "JOINT_LIMIT at 0.112 s" in c["exo_departure_fsmc"].numbers
    assert not claim("exo_departure_fsmc", every_safe=[]).holds


def test_the_exo_section_gives_no_paper_number_to_the_tuned_pid_and_types_no_constant() -> None:
    rows = exo_rows(fsmc_err=3.22)
    lines: list[str] = []
    reproduce._exo_section(lines.append, rows, reproduce.compute_claims(rows), {"exo_1": "figures/x.png"})
    text = "\n".join(lines)
    tuned = next(line for line in lines if line.startswith("| exo_pid_tuned_1ms |"))
    assert tuned.split(" | ")[4] == "–", tuned  # the paper has no tuned PID
    assert "| exo_pid_1ms | PID | fsmc_exo | 4.88 | 11.42 |" in text
    assert "the fuzzy SMC tracks shoulder rotation better than the PID tuned" in text
    assert "`exo_pid_tuned_1ms` (scenarios/exo_shoulder_rotation.toml): KD5 = 0.1" in text
    assert "1.4 g·m²" not in text and "2 ms lag" not in text  # read or measured, not typed


@pytest.mark.firmware
def test_the_exo_rows_carry_the_tracking_error_on_q3(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each exo case runs (2 s of the scenario, in process) and its row's tracking_error_pct is
    fsmc_exo_error_pct on q3: q1 is held at 0 there, so the q1 definition would divide by 0."""
    load = load_scenario

    def short(name: str):  # type: ignore[no-untyped-def]
        sc = load(name)
        sc.duration = 2.0
        return sc

    seen: dict[str, dict[str, float]] = {}
    run = Run

    def spy(sc, *a, **k):  # type: ignore[no-untyped-def]
        seen[sc.name] = dict(sc.controller.params)
        return run(sc, *a, **k)

    monkeypatch.setattr(reproduce, "load_scenario", short)
    monkeypatch.setattr(reproduce, "Run", spy)
    for case in (c for c in reproduce.cases() if c.name.startswith("exo_")):
        row, log = reproduce.run_case(case, tmp_path, "inproc")
        given = seen[case.scenario]
        assert row["name"] == case.name and row["group"] == "exo"
        err = row["tracking_error_pct"]
        assert err is not None and err > 0.0 and (err < 100.0 or "every_joint" in case.name)
        assert err == reproduce.fsmc_exo_error_pct(log, joint=2)
        assert np.abs(log.ticks["q_ref"][:, 0]).max() == 0.0  # q1 is not the joint under test
        # the scenario's own held-joint gains are kept under the supervisors' switch-off (but in
        # the every-joint cases), the case's own (the tuned q3) over them
        own = load(case.scenario).controller.params
        assert own
        kept = own if case.scenario_params else {}
        assert given == {**reproduce.NO_SUPERVISORS, **kept, **case.params}, case.name
        assert (row["safe_s"] is None and row["safe_faults"] == []) or "every_joint" in case.name


def test_the_gains_section_computes_how_far_the_papers_gains_are_beyond_the_motors() -> None:
    lines: list[str] = []
    rows = [{"controller": "SMC", "preset": "paper"}, {"controller": "PID", "preset": "paper"}]
    reproduce._gains_section(lines.append, rows, {"TAU_MAX": 0.29})
    text = " ".join(lines)
    assert "several" not in text
    assert "switches ±40 N·m, 138 times the motors' 0.29 N·m" in text
    assert "asks 0.873 N·m for a 1° error, 3.0 times" in text
