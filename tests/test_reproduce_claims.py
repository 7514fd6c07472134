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
    exo = {c.name: c for c in reproduce.cases() if c.name.startswith("exo_")}
    assert set(exo) == {"exo_pid_1ms", "exo_fsmc_1ms"}
    assert {(c.controller, c.preset) for c in exo.values()} == {("PID", "fsmc_exo"), ("FSMC", "paper")}
    assert all(c.period_ms == 1 and c.joint == 2 and c.scenario_params for c in exo.values())
    assert {c.scenario for c in exo.values()} == {"exo_shoulder_rotation", "exo_shoulder_rotation_fsmc"}


def exo_rows(fsmc_err: float, pid_err: float = 4.88) -> list[dict[str, Any]]:
    def row(name: str, controller: str, preset: str, err: float) -> dict[str, Any]:
        return {"name": name, "group": "exo", "controller": controller, "preset": preset, "period_ms": 1,
                "label": f"{controller} ({preset})", "rmse_deg": [0.0] * 7, "max_err_deg": [0.0] * 7,
                "tracking_error_pct": err, "energy": 1.0, "chattering_tv": 1.0,
                "chattering_hf_fraction": [0.0] * 7, "peak_interaction_nm": None}
    return [row("exo_pid_1ms", "PID", "fsmc_exo", pid_err), row("exo_fsmc_1ms", "FSMC", "paper", fsmc_err)]


def test_the_exo_claims_are_computed_from_the_numbers() -> None:
    c = by_key(reproduce.compute_claims(exo_rows(fsmc_err=3.22)))
    assert c["exo_track_paper_pid"].holds and c["exo_track_paper_pid"].asserted
    assert "3.22 % against 4.88 %; the paper: 4.15 % against 11.42 %" in c["exo_track_paper_pid"].numbers
    assert not c["exo_ratio_paper"].holds and not c["exo_ratio_paper"].asserted  # 0.66 > 0.36
    assert c["exo_ratio_paper"].section == "exo_1"
    assert by_key(reproduce.compute_claims(exo_rows(fsmc_err=1.5)))["exo_ratio_paper"].holds
    worst = reproduce.compute_claims(exo_rows(fsmc_err=5.0))
    assert [x.key for x in reproduce.failed_assertions(worst)] == ["exo_track_paper_pid"]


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
        assert row["name"] == case.name and row["group"] == "exo"
        err = row["tracking_error_pct"]
        assert err is not None and 0.0 < err < 100.0
        assert err == reproduce.fsmc_exo_error_pct(log, joint=2)
        assert np.abs(log.ticks["q_ref"][:, 0]).max() == 0.0  # q1 is not the joint under test
        # the scenario's own held-joint gains are kept under the supervisors' switch-off
        own = load(case.scenario).controller.params
        assert own and seen[case.scenario] == {**reproduce.NO_SUPERVISORS, **own}
