"""rig campaign: expansion with stable ids, local workers, the table, resume, crashes, hangs, Ctrl-C,
the tiers' agreement and a Dask LocalCluster (docs/campaigns.md).

Runs are short (a few hundred simulated ms) on the in-process tier; the whole file stays well under
a minute on a loaded 2-core machine.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import psutil
import pytest

from rig.campaign import CampaignError, load_campaign, run_campaign, run_id
from rig.campaign import runner as runner_mod
from rig.campaign.report import write_report
from rig.campaign.table import read_table, write_table
from rig.cli import main

SMALL = """
[campaign]
name = "small"
scenario = "lateral_bending"
seeds = [1, 2]
unset = ["pass.max_rmse_deg"]
{extra}

[set]
pass.protocol_violations = "any"

[[axis]]
faults = [{{spec = "pot1:open", expect = "SR-1"}}, {{spec = "link:burst", length = 0.1, expect = "SR-4"}}]
onsets = [0.15]
after = 0.25
"""


def _campaign_file(tmp: Path, extra: str = "", body: str = SMALL) -> Path:
    p = tmp / "c.toml"
    p.write_text(body.format(extra=extra))
    return p


def _children() -> list[psutil.Process]:
    """This process' descendants; multiprocessing's resource tracker (started by Dask's spawn, it ends
    with this process) is a helper of ours, not a run's leftover."""
    return [c for c in psutil.Process().children(recursive=True) if c.status() != psutil.STATUS_ZOMBIE
            and "multiprocessing.resource_tracker" not in " ".join(c.cmdline())]


def test_expansion_ids_are_hashes_of_the_parameters(tmp_path: Path) -> None:
    camp = load_campaign(_campaign_file(tmp_path))
    assert len(camp.runs) == 4
    assert camp.axes == ["fault", "onset", "seed"]
    for r in camp.runs:
        assert r.id == run_id(r.params)
    assert len({r.id for r in camp.runs}) == 4
    # another axis around them leaves the ids of the same parameters alone
    other = tmp_path / "other"
    other.mkdir()
    wider = load_campaign(_campaign_file(other, body=SMALL.replace("seeds = [1, 2]", "seeds = [2, 1, 3]")))
    assert {r.id for r in camp.runs} < {r.id for r in wider.runs}
    s1 = [r.id for r in wider.sample(3, seed=7)]
    assert s1 == [r.id for r in wider.sample(3, seed=7)]
    assert len(set(s1)) == 3
    # the fault axis writes the schedule and the duration into the run's scenario
    r = next(r for r in camp.runs if r.params["fault"] == "link:burst/0.1s")
    assert r.data["faults"][-1]["spec"] == "link:burst@0.15s-0.25s"
    assert r.data["scenario"]["duration"] == pytest.approx(0.4)
    assert r.expect is not None and r.expect.srs == ("SR-4",)
    # onsets drawn at random: seeded by the campaign's seed, the same on every expansion
    rnd = tmp_path / "rnd"
    rnd.mkdir()
    body = SMALL.replace("onsets = [0.15]", "onsets = {{uniform = [0.1, 0.3], count = 3}}")
    a = load_campaign(_campaign_file(rnd, body=body))
    onsets = sorted({x.params["onset"] for x in a.runs})
    assert len(onsets) == 3 and all(0.1 <= o <= 0.3 for o in onsets)
    assert [x.id for x in load_campaign(_campaign_file(rnd, body=body)).runs] == [x.id for x in a.runs]


@pytest.mark.parametrize(("body", "where"), [
    (SMALL.replace('expect = "SR-1"', 'expect = "SR-9"'), "axis[0].faults[0].expect"),
    (SMALL.replace('spec = "pot1:open"', 'spec = "pot1:open@1s"'), "axis[0].faults[0].spec"),
    (SMALL.replace('spec = "pot1:open"', 'spec = "pot7:open"'), "axis[0].faults[0].spec"),
    (SMALL + '\n[[axis]]\nfield = "controller.params.NOT_A_PARAM"\nvalues = [1.0]\n',
     "controller.params.NOT_A_PARAM"),
    (SMALL + '\n[[axis]]\nfield = "firmware.link_timeout_ms"\nuniform = [1, 5]\n', "axis[1].count"),
    (SMALL.replace("[set]", "[set]\nnosuch.x = 1"), "set.nosuch.x"),
    (SMALL.replace("seeds = [1, 2]", "seeds = [1, 2]\nworkers = 3"), "campaign.workers"),
], ids=["sr", "schedule", "target", "param", "count", "set", "campaign-key"])
def test_campaign_file_errors_name_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             body: str, where: str) -> None:
    path = _campaign_file(tmp_path, body=body)
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and where in err and "Traceback" not in err, err


def test_local_campaign_table_resume_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _campaign_file(tmp_path)
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "2", "--csv"]) == 0
    rows = read_table(out)
    assert len(rows) == 4 and (out / "results.csv").is_file()
    by = {(r["p_fault"], r["p_seed"]): r for r in rows}
    for seed in (1, 2):
        opn, burst = by[("pot1:open", seed)], by[("link:burst/0.1s", seed)]
        assert opn["verdict"] == "pass" and opn["caught_by"] == "SR-1" and opn["reaction_ms"] <= 5
        assert burst["verdict"] == "pass" and burst["caught_by"] == "SR-4" and burst["reaction_ms"] <= 52
    for r in rows:
        assert Path(r["log"]).is_file() and r["wall_s"] > 0 and json.loads(r["params"])["seed"] in (1, 2)
        assert r["rmse_deg_1"] is not None and r["ticks"] == 400
        assert Path(r["log"]).parent.name == r["id"]  # each run in its own folder
    err = capsys.readouterr().err
    assert "4/4 done, 0 failed, 0 errors" in err and "left" in err
    # a second campaign into the same folder must say --resume
    assert main(["campaign", str(path), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    # --resume skips what the table has: drop one row, only that one runs again
    write_table(out, rows[1:])
    res = run_campaign(load_campaign(path), out, workers=2, resume=True)
    assert res.ran == 1 and res.skipped == 3 and len(res.rows) == 4
    again = {r["id"]: r for r in res.rows}
    assert again[rows[0]["id"]]["rmse_deg_1"] == rows[0]["rmse_deg_1"]  # lockstep: the same run
    html, cov = write_report(out, tmp_path / "coverage.md", figures=1)
    text = html.read_text()
    assert "angles.png" in text and "run.mcap" in text  # the worst run, linked to its log and figures
    assert "fault × onset" in text and "pot1:open" in text and "SR-1" in text
    assert cov is not None and "| `pot1:open` | SR-1 |" in cov.read_text()
    # the worst runs, drawn by the pytest plugin's report code (rig/report.py), one section each
    worst = (out / "worst_runs.html").read_text()
    assert "<table id='summary'" in worst and worst.count("<section id='t-") == 4
    first = rows[0]["id"]
    assert f"href='worst_runs.html#t-{first}" in text and f"<section id='t-{first}" in worst
    assert "safe state within 5 ms" in worst and "angles.png" in worst and "rmse_deg" in worst
    assert "seed 1" in worst and "pot1:open@0.15s" in worst  # the run's title: its configuration
    assert not _children()


def test_crashed_and_hung_runs_fail_with_their_reason(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    camp = load_campaign(_campaign_file(tmp_path))
    crash, hang = camp.runs[0].id, camp.runs[1].id
    real = runner_mod.execute_run

    def flaky(run_dir: Path, firmware: str | None) -> dict[str, Any]:
        if run_dir.name == crash:
            os.kill(os.getpid(), signal.SIGSEGV)
        if run_dir.name == hang:
            signal.pause()  # a hung worker: the campaign's wall-clock limit ends it
        return real(run_dir, firmware)

    real_prepare = runner_mod.prepare

    def prepare(*args: Any) -> list[runner_mod.Task]:
        tasks = real_prepare(*args)
        for t in tasks:  # the hung run's limit is short; the others' generous, however loaded the machine
            t.timeout_s = 4.0 if t.run.id == hang else 600.0
        return tasks

    monkeypatch.setattr(runner_mod, "execute_run", flaky)
    monkeypatch.setattr(runner_mod, "prepare", prepare)
    res = run_campaign(camp, tmp_path / "out", workers=2)
    by = {r["id"]: r for r in res.rows}
    assert by[crash]["verdict"] == "error" and "killed by SIGSEGV" in by[crash]["reason"]
    assert by[hang]["verdict"] == "error" and "was stopped after 4 s" in by[hang]["reason"]
    others = [r for i, r in by.items() if i not in (crash, hang)]
    assert len(others) == 2 and all(r["verdict"] == "pass" for r in others)
    assert res.counts == {"error": 2, "pass": 2}
    assert not _children()
    # an error row is run again by --resume
    monkeypatch.setattr(runner_mod, "execute_run", real)
    monkeypatch.setattr(runner_mod, "prepare", real_prepare)
    again = run_campaign(camp, tmp_path / "out", workers=2, resume=True)
    assert again.ran == 2 and again.counts == {"pass": 4}


def test_ctrl_c_stops_cleanly_and_leaves_the_table_valid(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    camp = load_campaign(_campaign_file(tmp_path))
    real = runner_mod.Progress.update

    def interrupt(self: runner_mod.Progress, verdict: str) -> None:
        real(self, verdict)
        raise KeyboardInterrupt  # as Ctrl-C in the middle of the campaign

    monkeypatch.setattr(runner_mod.Progress, "update", interrupt)
    res = run_campaign(camp, tmp_path / "out", workers=2)
    assert res.interrupted
    rows = read_table(tmp_path / "out")
    assert len(rows) == 1 and rows[0]["verdict"] == "pass"
    assert not _children()
    assert not list((tmp_path / "out").glob(".*.tmp"))


AGREE = """
[campaign]
name = "tiers"
scenario = "lateral_bending"
seeds = [1, 2]
unset = ["pass.max_rmse_deg"]

[set]
pass.protocol_violations = "any"

[[axis]]
faults = [{spec = "pot1:open", expect = "SR-1"}, {spec = "bridge1:fault", expect = "SR-3"},
          {spec = "link:corrupt=1", length = 0.012, expect = "SR-7"},
          {spec = "pot1:offset=100", expect = "none"}]
onsets = [0.2]
after = 0.2
"""


@pytest.mark.firmware
def test_inproc_and_pty_campaign_verdicts_agree(tmp_path: Path) -> None:
    """Issue 20.3: the same sample of a campaign on the in-process tier and on the native pty."""
    p = tmp_path / "tiers.toml"
    p.write_text(AGREE)
    camp = load_campaign(p)
    tables = {}
    for fw in ("inproc", "native"):
        res = run_campaign(camp, tmp_path / fw, workers=2, sample=4, sample_seed=3, firmware=fw)
        tables[fw] = {r["id"]: r for r in res.rows}
    assert len(tables["inproc"]) == 4 and tables["inproc"].keys() == tables["native"].keys()
    for i, a in tables["inproc"].items():
        b = tables["native"][i]
        for k in ("verdict", "caught_by", "reaction_ms", "fault_bits", "ticks", "rmse_deg_1", "energy_j_1"):
            assert a[k] == b[k], (i, k, a[k], b[k])
    assert not _children()


@pytest.mark.slow  # a LocalCluster starts its scheduler and worker processes: ~25 s on a loaded machine
def test_local_cluster_gives_the_same_table(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """--cluster local (Dask LocalCluster): the same sample, the same table, order aside; no orphans;
    and Dask's own start-up and shut-down chatter (INFO) does not bury the campaign's progress."""
    import logging

    pytest.importorskip("dask.distributed")
    path = _campaign_file(tmp_path)
    local = run_campaign(load_campaign(path), tmp_path / "local", workers=2, sample=2, sample_seed=1)
    dask = run_campaign(load_campaign(path), tmp_path / "dask", workers=2, sample=2, sample_seed=1,
                        cluster="local")
    skip = {"wall_s", "run_wall_s", "log"}
    a = {r["id"]: {k: v for k, v in r.items() if k not in skip} for r in local.rows}
    b = {r["id"]: {k: v for k, v in r.items() if k not in skip} for r in dask.rows}
    assert len(a) == 2 and a == b
    assert not _children()
    chatter = [r.getMessage() for r in caplog.records
               if r.name.startswith("distributed") and r.levelno < logging.WARNING]
    assert not chatter, chatter[:3]
    # a run that outlives its limit on the cluster is killed with its session and fails with the reason
    slow = tmp_path / "slow"
    slow.mkdir()
    # 10 simulated minutes cannot end within 2 s of wall time on any machine this runs on
    long_run = ('[campaign]\nname = "long"\nscenario = "lateral_bending"\nseeds = [1]\ntimeout_s = 2\n'
                '[set]\nscenario.duration = 600.0\n')
    hung = run_campaign(load_campaign(_campaign_file(slow, body=long_run)), tmp_path / "hung",
                        workers=1, cluster="local")
    assert hung.counts == {"error": 1} and "was stopped after 2 s" in hung.rows[0]["reason"]
    assert not _children()


ROOT = Path(__file__).resolve().parents[1]


def test_shipped_campaigns_and_the_documented_example_expand_into_valid_scenarios(tmp_path: Path) -> None:
    from rig.campaign.spec import write_run_scenario
    from rig.scenario import load_scenario

    doc = (ROOT / "docs" / "campaigns.md").read_text()
    example = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "example.toml").write_text(example)
    files = [*sorted((ROOT / "campaigns").glob("*.toml")), tmp_path / "example.toml"]
    for f in files:
        camp = load_campaign(f)
        assert camp.runs, f
        for r in camp.runs[:: max(1, len(camp.runs) // 12)]:  # a spread of them: each a valid scenario
            sc = load_scenario(write_run_scenario(camp, r, tmp_path / camp.name / r.id))
            if "seed" in r.params:
                assert sc.seed == r.params["seed"]
    sm = load_campaign(ROOT / "campaigns" / "safety_matrix.toml")
    kinds = {r.params["fault"].split("/")[0].split("=")[0].split(":")[1] for r in sm.runs}
    # every fault kind of docs/scenarios.md's table
    assert kinds >= {"open", "short_gnd", "short_supply", "stuck", "offset", "gain", "drift", "noise",
                     "intermittent", "lost_resolution", "fault", "torque_loss", "sag", "friction",
                     "backlash", "locked", "drop", "burst", "corrupt", "delay", "jitter", "duplicate",
                     "reorder", "disconnect", "babble", "stall"}
    assert {r.params["seed"] for r in sm.runs} == {1, 2, 3} and len({r.params["onset"] for r in sm.runs}) == 3


def test_bench_campaign_times_one_and_two_workers() -> None:
    from rig.campaign.bench import campaign_bench

    out = campaign_bench(runs=2, seconds=0.2)
    assert 0.3 < out["cpu_control_ratio"] < 3
    assert out["runs"] == 2 and out["one_worker_s"] > 0 and out["two_workers_s"] > 0
    assert out["ratio"] == pytest.approx(out["two_workers_s"] / out["one_worker_s"])


def test_report_gain_matrix_heatmap_and_confidence_intervals(tmp_path: Path) -> None:
    from rig.campaign.report import ci95, distributions

    # Student's t, 2 degrees of freedom: t(0.975) = 4.302653
    mean, half, sd = ci95([1.0, 2.0, 3.0])
    assert (mean, sd) == (2.0, 1.0) and half == pytest.approx(4.302653 / 3**0.5, rel=1e-6)
    rows = []
    for kp, kd, seed in ((a, b, s) for a in (2.0, 4.0) for b in (0.04, 0.08) for s in (1, 2, 3)):
        rows.append({"id": run_id({"kp": kp, "kd": kd, "seed": seed}),
                     "verdict": "pass" if kp == 4.0 else "fail",
                     "reason": None if kp == 4.0 else "RMSE too large", "params": "{}",
                     "p_kp": kp, "p_kd": kd, "p_seed": seed, "rmse_deg_1": kp * kd + seed / 100, "log": None})
    write_table(tmp_path, rows)
    (tmp_path / "campaign.json").write_text(json.dumps({"name": "gains", "axes": ["kp", "kd", "seed"],
                                                        "firmware": "inproc"}))
    dist = distributions(read_table(tmp_path), ["kp", "kd", "seed"])
    assert len(dist) == 4 and all(d["n"] == 3 for d in dist)
    assert dist[0]["metrics"]["rmse_deg_1"]["mean"] == pytest.approx(2.0 * 0.04 + 0.02)
    html, cov = write_report(tmp_path)
    text = html.read_text()
    assert cov is None and "kp × kd" in text and "heatmap_kp_kd.png" in text
    assert (tmp_path / "report_figures" / "heatmap_kp_kd.png").is_file()
    assert ">3/3<" in text and ">0/3<" in text  # kp 4 passes in every cell, kp 2 in none
    assert "± " in text and "RMSE too large" in text


def test_sigint_to_the_campaign_ends_every_run_and_keeps_the_table(tmp_path: Path) -> None:
    """A real Ctrl-C (SIGINT) to `rig campaign` after its first finished run: exit 130, a valid table
    with the finished runs, and no process of the campaign left anywhere."""
    import subprocess
    import sys
    import uuid

    path = _campaign_file(tmp_path, body=SMALL.replace("seeds = [1, 2]", "seeds = [1, 2, 3]"))
    mark = uuid.uuid4().hex
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RIG_TEST_MARK": mark}
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-c", "import sys; from rig.cli import main; sys.exit(main())",
                          "campaign", str(path), "--out", str(out), "--workers", "2"],
                         stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    assert p.stderr is not None
    for line in p.stderr:  # blocks until the campaign says it finished a run
        if " done, " in line and not line.strip().startswith("campaign: 0/"):
            break
    p.send_signal(signal.SIGINT)
    rest = p.stderr.read()
    p.stderr.close()
    assert p.wait(timeout=120) == 130, rest
    assert "interrupted" in rest
    rows = read_table(out)
    assert 1 <= len(rows) < 6 and all(r["verdict"] == "pass" for r in rows)

    def ours() -> list[int]:
        found = []
        for proc in psutil.process_iter():
            try:
                if proc.environ().get("RIG_TEST_MARK") == mark and proc.status() != psutil.STATUS_ZOMBIE:
                    found.append(proc.pid)
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
        return found

    assert not ours()


def test_unset_removes_a_whole_section_of_the_base(tmp_path: Path) -> None:
    """A fault matrix on a base whose [[criteria]] judge the healthy therapy (the exoskeleton's
    held joints, "the firmware stays in control") needs them gone: `unset = ["criteria"]` removes
    the section, as `unset = ["pass.max_rmse_deg"]` removes a field; a section the base does not
    have is still refused."""
    from rig.campaign.spec import write_run_scenario
    from rig.errors import RigError
    from rig.scenario import load_scenario

    body = ('[campaign]\nname = "exo"\nscenario = "exo_shoulder_rotation"\nseeds = [1]\n'
            'unset = ["criteria", "scenario.description"]\n'
            '[[axis]]\nfaults = [{{spec = "link:burst", length = 0.2, expect = "SR-4"}}]\n'
            'onsets = [1.0]\nafter = 1.0\n')
    assert load_scenario("exo_shoulder_rotation").criteria  # the base has some
    camp = load_campaign(_campaign_file(tmp_path, body=body))
    sc = load_scenario(write_run_scenario(camp, camp.runs[0], tmp_path / "run"))
    assert sc.criteria == [] and sc.faults and sc.duration == pytest.approx(2.0)
    other = tmp_path / "other"
    other.mkdir()
    with pytest.raises(RigError, match=r"campaign.unset\[0\]: 'fixtures' is not a field"):
        load_campaign(_campaign_file(other, body=body.replace('"criteria", ', '"fixtures", ')))


def _safe_at(bits: int, n: int = 10) -> Any:
    """Ticks in SAFE from the first one, with ``bits`` in the fault word."""
    import numpy as np

    ticks = np.zeros(n, dtype=[("t", "f8"), ("fw_state", "u1"), ("fw_faults", "u4")])
    ticks["t"] = np.arange(n) * 1e-3
    ticks["fw_state"] = 2
    ticks["fw_faults"] = bits
    return ticks


def test_caught_by_decodes_the_fault_bits_of_the_device_s_catalogue() -> None:
    """The SRs a safe state names come from the device's fault layout (firmware_link.devicecat
    fault_names), not the orthosis's: on the exoskeleton bit 8 is POT7 (SR-1), not the wall guard,
    and the dead-man bit is SR-8."""
    from firmware_link.devicecat import DeviceSpec, fault_names
    from rig.campaign.execute import safety_outcome, sr_bits

    exo = DeviceSpec(7, ("torque",) * 7, True, True)
    names = fault_names(exo)
    assert safety_outcome(_safe_at(1 << names.index("POT7")), 0.0, exo)["caught_by"] == "SR-1"
    assert safety_outcome(_safe_at(1 << names.index("DEADMAN")), 0.0, exo)["caught_by"] == "SR-8"
    assert safety_outcome(_safe_at(1 << names.index("WALL_GUARD")), 0.0, exo)["caught_by"] == "wall guard"
    both = (1 << names.index("LINK_SILENCE")) | (1 << names.index("INTERACTION"))
    assert safety_outcome(_safe_at(both), 0.0, exo)["caught_by"] == "SR-4+SR-6"
    # the orthosis's table is unchanged, and a 3-joint device's POT3 is SR-1 too
    assert sr_bits(2) == {"SR-4": 1, "SR-7": 2, "SR-1": 0x3c, "SR-3": 0xc0, "wall guard": 0x100,
                          "SR-2": 0x200, "SR-5": 0x400, "SR-6": 0x800}
    assert safety_outcome(_safe_at(1 << fault_names(3).index("POT3")), 0.0, 3)["caught_by"] == "SR-1"
    # and a run on the exoskeleton judges SR-8 by verify-safety's deadline for it
    from rig.campaign.execute import deadlines_for, judge_expectation
    from virtual_device.profile import load_profile

    row = {"caught_by": "SR-8", "reaction_ms": 10.0}
    assert judge_expectation(row, {"srs": ["SR-8"], "within_ms": None}, "done",
                             deadlines_for(load_profile("upper_limb_exoskeleton"))) is None
    assert row["deadline_ms"] > 10.0


def test_a_campaign_may_expect_the_dead_man_s_requirement(tmp_path: Path) -> None:
    """SR-8 (the dead-man) is a requirement a campaign on the exoskeleton can expect, and its
    seventh potentiometer a target (the base scenario's device names them, not the default's)."""
    f = tmp_path / "dm.toml"
    f.write_text('[campaign]\nname = "dm"\nscenario = "exo_shoulder_rotation"\n\n'
                 '[[axis]]\nfaults = [{spec = "deadman:release", length = 0.05, expect = "SR-8"},\n'
                 '          {spec = "pot7:open", expect = "SR-1"}]\nonsets = [0.2]\nafter = 0.2\n')
    camp = load_campaign(f)
    assert sorted(r.expect.srs for r in camp.runs) == [("SR-1",), ("SR-8",)]
    f.write_text(f.read_text().replace("exo_shoulder_rotation", "lateral_bending"))
    with pytest.raises(CampaignError, match=r"pot7.*2 joints"):
        load_campaign(f)
