"""The `hil` API (rig/hil.py): assertions that cannot pass by mistake, and say enough when they fail."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rig.conditions import JOINT_STEMS, signals
from rig.hil import Hil, HilAssertionError, HilResult, HilUsageError
from rig.recorder import TICK_FIELDS
from rig.report import TestEntry, write_html

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run(asan_firmware: Path, tmp_path_factory: pytest.TempPathFactory) -> HilResult:
    """0.5 s of the default therapy; pot1 opens at 0.2 s (a plain string, not hil.fault)."""
    h = Hil(tmp_path_factory.mktemp("hil"), firmware=str(asan_firmware))
    return h.run("lateral_bending", duration=0.5, faults=["pot1:open@0.2s"])


@pytest.fixture
def r(run: HilResult) -> HilResult:
    run.checks.clear()
    return run


# -- 1. windows outside the run fail, and say why ------------------------------------------
@pytest.mark.firmware
@pytest.mark.parametrize("window", ["1s-2s", "0s-1s", (0.4, 0.6)])
def test_a_window_reaching_outside_the_run_fails(r: HilResult, window: str | tuple[float, float]) -> None:
    with pytest.raises(HilAssertionError, match=r"reaches outside the run, which covers 0 s to 0.5 s"):
        r.assert_max("|e1|", below=100.0, window=window)


@pytest.mark.firmware
def test_windows_inside_the_run_are_inclusive_and_open_ended(r: HilResult) -> None:
    lo, hi, sel = r.window("0.1s-0.2s")
    assert (lo, hi) == (0.1, 0.2) and sel.sum() == 101  # both bounds inclusive: ticks 100..200
    lo, hi, sel = r.window("0.3s-")
    assert hi == 0.5 and sel.sum() == 200
    with pytest.raises(HilUsageError, match="window"):
        r.window("soon")


# -- 1. the arguments go through the scenario language's validators --------------------------
@pytest.mark.parametrize(("kwargs", "message"), [
    ({"controller": "LQR"}, "hil.run(controller=…): expected one of 'PID', 'SMC', 'ASMC', 'FSMC', got 'LQR'"),
    ({"preset": "fast"}, "hil.run(preset=…): expected one of 'tuned', 'paper', 'fsmc_exo', got 'fast'"),
    ({"faults": ["pot9:open@1s"]}, "hil.run(faults[0]): fault 'pot9:open@1s': unknown target 'pot9'"),
    ({"faults": "pot1:open@later"}, "hil.run(faults[0]): fault start 'later'"),
    ({"faults": [3]}, "hil.run(faults[0]): expected a string like 'pot1:open@2s'"),
    ({"patient": Hil.patient(stiffness=-1.0)}, "hil.run(patient=…): stiffness: expected a number from 0"),
    ({"patient": Hil.patient_force("wobble", 1.0)}, "hil.run(patient=…): profile: expected one of"),
    ({"patient": Hil.patient_force("tremor", 1.0, speed=2.0)}, "hil.run(patient=…): speed: unknown key"),
    ({"phantom": Hil.phantom(stiffness=-5.0)}, "hil.run(phantom=…): stiffness: expected a number from 0"),
    ({"params": {"KP9": 1.0}}, "hil.run(params=…): KP9: unknown firmware parameter"),
    ({"duration": 0.0}, "hil.run(duration=…): expected a number > 0.0"),
    ({"duration": 1.0, "timeout": 2.0}, "disagree"),
])
def test_wrong_arguments_get_the_scenario_languages_message(tmp_path: Path, kwargs: dict[str, object],
                                                            message: str) -> None:
    with pytest.raises(HilUsageError) as err:
        Hil(tmp_path).run("lateral_bending", **kwargs)  # type: ignore[arg-type]
    assert message in str(err.value)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "run1").exists()  # refused before anything started


def test_a_triggered_fault_keeps_its_condition(tmp_path: Path) -> None:
    from rig.hil import validated_overrides
    from rig.scenario import load_scenario

    f = Hil.fault("pot1:open", when="|q1| > 10deg")
    v = validated_overrides(duration=None, seed=None, controller=None, preset=None, params=None,
                            base=load_scenario("lateral_bending"), faults=[f, "link:drop=0.2@1s-2s"],
                            patient=None, phantom=None)
    assert [x.spec for x in v.faults] == ["pot1:open", "link:drop=0.2@1s-2s"]
    assert v.faults[0].schedule.when is not None and v.faults[0].schedule.when.text == "|q1| > 10deg"


@pytest.mark.firmware
def test_a_run_that_did_not_test_what_it_was_asked_fails(asan_firmware: Path, tmp_path: Path) -> None:
    h = Hil(tmp_path, firmware=str(asan_firmware), figures=False)
    with pytest.raises(HilAssertionError, match=r"run 1 cannot be trusted: .*pot1:open@1s"):
        h.run("lateral_bending", duration=0.3, faults=["pot1:open@1s"])  # after the run's end
    r = h.run("lateral_bending", duration=0.3, faults=["pot1:open@1s"], check=False)
    assert r.metrics["failures"] and r.metrics["faults"][0]["onset_s"] is None
    strict = tmp_path / "strict.toml"
    strict.write_text("[scenario]\nduration = 0.3\n[therapy]\n"
                      "waypoints = [[0.0, 0.0, 0.0], [0.3, 10.0, 0.0]]\n[pass]\nmax_rmse_deg = 1e-6\n")
    with pytest.raises(HilAssertionError, match="failed the scenario's own pass criteria: RMSE"):
        h.run(strict, criteria=True)
    assert h.run(strict).metrics["failures"]  # reported, left to the test's assertions


# -- 1. failure messages: the peak and when, and the first crossing ------------------------
@pytest.mark.firmware
def test_a_failed_max_gives_the_peak_and_the_first_crossing(r: HilResult) -> None:
    x = r.signal("|q1|")
    lim = 0.5 * float(x.max())
    assert lim > 0.0  # the joint moved
    with pytest.raises(HilAssertionError) as err:
        r.assert_max("|q1|", below=lim)
    k, first = int(np.argmax(x)), int(np.flatnonzero(x >= lim)[0])
    msg = str(err.value)
    assert f"peaked at {x[k]:.4g} deg at t = {r.t[k]:.3f} s" in msg
    assert f"first at or above it at t = {r.t[first]:.3f} s" in msg
    assert Path(msg.split("figure: ")[1]).is_file()
    assert r.checks[-1].passed is False and r.checks[-1].value == pytest.approx(x[k])


@pytest.mark.firmware
def test_named_states_and_quantities_work_as_limits(r: HilResult) -> None:
    with pytest.raises(HilAssertionError, match="fw_state peaked at SAFE"):
        r.assert_max("fw_state", below="SAFE")
    r.assert_min("fw_state", above="RUN", window="0.21s-0.5s")  # SAFE from the fault on
    assert r.assert_max("|e1|", below="1deg", window="0s-0.19s") < 1.0
    with pytest.raises(HilUsageError, match="does not fit e1"):
        r.assert_max("e1", below="1N.m")


# -- 2. assert_holds, expect, signals by name --------------------------------------------------
@pytest.mark.firmware
def test_assert_holds_and_expect_use_the_condition_language(r: HilResult) -> None:
    t_safe = r.expect("fw_state == SAFE", after="fault 0", within="5ms")
    k = int(np.flatnonzero(r.signal("fw_state") == 2)[0])
    assert t_safe == pytest.approx(r.t[k]) and 0.2 < t_safe <= 0.205
    assert r.assert_reaction("fault 0", "fw_state == SAFE", "5ms") == pytest.approx((t_safe - 0.2) * 1e3)
    r.assert_holds("fw_state == SAFE", window=(t_safe, 0.5))
    r.assert_holds("enable1 == 0", window=(t_safe, 0.5))
    with pytest.raises(HilAssertionError, match=r"'fw_state == RUN' does not hold over 0.1 s-0.5 s: "
                                                r"first fails at t = 0\.2\d\d s \(SAFE\)"):
        r.assert_holds("fw_state == RUN", window="0.1s-0.5s")
    with pytest.raises(HilAssertionError, match=r"took \d ms .*expected within 0.5 ms"):
        r.expect("fw_state == SAFE", after="fault 0", within="0.5ms")
    with pytest.raises(HilAssertionError, match=r"never held after 0\.3s"):
        r.expect("fw_state == RUN", after="0.3s")
    with pytest.raises(HilUsageError, match=r"there is no fault 1; this run has fault 0 = pot1:open@0\.2s"):
        r.expect("fw_state == SAFE", after="fault 1")
    margins = [c.margin for c in r.checks if c.kind == "expect" and c.passed]
    assert margins and re.fullmatch(r"\d ms of 5 ms", margins[0])


@pytest.mark.firmware
def test_every_logged_field_is_a_signal_with_a_unit(r: HilResult) -> None:
    fields = {f for f, *_ in signals(r.n_joints).values()} | {"q", "q_ref"}  # e1/e2 derive from both
    assert {name for name, *_ in TICK_FIELDS} <= fields
    assert r.signal("link_tx_frames")[-1] > 0 and set(np.unique(r.signal("enable1"))) <= {0.0, 1.0}
    with pytest.raises(HilUsageError, match="unknown signal 'torque'"):
        r.signal("torque")


def test_a_signal_the_firmware_does_not_send_at_the_runs_level_is_refused(r: HilResult) -> None:
    # a PID run's telemetry (level 0) has no TELEM_IMP or TELEM_GAIN: f_hat, w, k_a, k_b hold their
    # defaults, and an assertion on them would pass without looking at anything
    for call in (lambda: r.signal("f_hat1"), lambda: r.assert_max("|f_hat1|", below=0.25),
                 lambda: r.assert_holds("w > 0.5"), lambda: r.expect("k_a1 > 1", after="0s"),
                 lambda: r.assert_min("k_b2", above=-1.0)):
        with pytest.raises(HilUsageError, match=r"not reported in this run: .* TELEM_(IMP|GAIN) at telemetry "
                                                r"level 1 \(ASMC, FSMC\), and a PID run uses level 0"):
            call()
    assert not r.checks
    r.assert_max("|tau_cmd1|", below=1.0)  # TELEM_CTRL is sent at level 0


def test_the_api_reference_lists_every_signal_and_argument() -> None:
    doc = (ROOT / "docs" / "hil-api.md").read_text()
    # a per-joint signal is listed as `q{j}`, j = 1..N; the others by name
    names = [s for s in signals(1) if s[:-1] not in JOINT_STEMS] + [f"{stem}{{j}}" for stem in JOINT_STEMS]
    missing = [s for s in names if f"`{s}`" not in doc]
    assert not missing, f"docs/hil-api.md does not list {missing}"
    import inspect

    for fn in (Hil.run, Hil.fault, Hil.patient, Hil.patient_force, Hil.phantom, HilResult.assert_max,
               HilResult.assert_min, HilResult.assert_holds, HilResult.assert_rmse, HilResult.expect):
        for name in inspect.signature(fn).parameters:
            if name != "self":
                assert f"`{name}`" in doc, f"docs/hil-api.md: {fn.__qualname__}({name}) is not documented"


@pytest.mark.firmware
def test_the_result_repr_is_one_short_line(r: HilResult) -> None:
    text = repr(r)
    assert "\n" not in text and len(text) < 160
    assert text.startswith("<HilResult run1 lateral_bending PID/tuned seed=1 faults=[pot1:open@0.2s]")


@pytest.mark.firmware
def test_rmse_checks_both_joints_and_passing_checks_draw_their_figure(r: HilResult) -> None:
    v = r.assert_rmse(max_deg=5.0)
    assert len(v) == 2 and [c.text.split()[0] for c in r.checks] == ["RMSE(e1)", "RMSE(e2)"]
    assert all(c.passed and c.figure and Path(c.figure).is_file() for c in r.checks)
    rms = float(np.sqrt(np.mean(r.signal("e1") ** 2)))
    assert rms > 0.0
    with pytest.raises(HilAssertionError, match="RMSE of q1 against q_ref is"):
        r.assert_rmse(max_deg=0.5 * rms, joints=(1,))


# -- 4. the report ------------------------------------------------------------------------------
def _entry(nodeid: str, outcome: str, controller: str = "PID") -> TestEntry:
    check = {"kind": "expect", "text": "fw_state == SAFE after fault 0 within 5 ms",
             "passed": outcome == "passed", "value": 3.0, "limit": 5.0, "unit": "ms",
             "margin": "3 ms of 5 ms", "t": 2.003, "figure": None, "run": 1}
    run = {"index": 1, "config": {"scenario": "lateral_bending", "controller": controller, "preset": "tuned",
                                  "seed": 1, "duration_s": 3.0, "faults": ["pot1:open@2s"], "patient": "",
                                  "params": {}},
           "metrics": {"rmse_deg": [0.1, 0.02], "safe_ticks": 997, "log": "/nonexistent/run.mcap",
                       "protocol_violations": {"count": 2, "by_rule": {"duty_range": 2}, "first": []},
                       "link": {"tx_frames": 3000}},
           "figures": [], "checks": [check], "link_counters": {"link_drops": 4}}
    return TestEntry(nodeid, outcome, "boom" if outcome == "failed" else "", [run], None, 1.5)


def test_the_summary_puts_failures_first_and_links_each_test(tmp_path: Path) -> None:
    entries = [_entry("t.py::test_a", "passed"), _entry("t.py::test_b[PID]", "passed"),
               _entry("t.py::test_b[SMC]", "failed", "SMC")]
    html = write_html(tmp_path / "report.html", entries, "r").read_text()
    summary = html[html.index("<table id='summary'"):html.index("</table>")]
    rows = re.findall(r"<tr class='row (\w+)'.*?href='#([^']+)'", summary)
    assert [o for o, _ in rows] == ["failed", "passed", "passed"]
    for _, anchor in rows:
        assert f"<section id='{anchor}'" in html
    assert "3 ms of 5 ms" in summary and "pot1:open@2s" in summary and "SMC/tuned" in summary
    assert "Run 1: lateral_bending · PID/tuned · seed 1 · 3 s · pot1:open@2s" in html
    assert "Parametrized tests compared" in html and "t.py::test_b" in html
    assert "duty_range" in html and "link_drops" in html
    assert html.index("t.py::test_b[SMC] — failed") < html.index("t.py::test_a — passed")


@pytest.mark.firmware
def test_every_run_figure_marks_the_fault(r: HilResult, monkeypatch: pytest.MonkeyPatch,
                                          tmp_path: Path) -> None:
    from matplotlib.colors import to_rgb
    from matplotlib.figure import Figure

    import rig.figures as figures

    assert r.metrics["safe_ticks"] > 0  # pot1 opens at 0.2 s: the firmware goes safe
    drawn: list[tuple[str, Figure]] = []
    save = figures._save

    def spy(fig: Figure, path: Path, faults: list[figures.FaultSpan] | None = None,
            t_end: float = 0.0, safe: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
        out = save(fig, path, faults, t_end, safe)
        drawn.append((path.name, fig))
        return out

    monkeypatch.setattr(figures, "_save", spy)
    names = [p.name for p in figures.write_figures(r.data, tmp_path, "t", faults=r.fault_spans,
                                                   patient=True, link=True)]
    assert names == ["angles.png", "duty.png", "currents.png", "adc.png", "patient.png", "link.png"]
    for name, fig in drawn:
        for ax in fig.get_axes():
            onsets = [line.get_xdata()[0] for line in ax.get_lines() if len(set(line.get_xdata())) == 1]
            assert 0.2 in onsets, f"{name}: an axis without the fault's onset"
            red = [pa for pa in ax.patches if pa.get_facecolor()[:3] == to_rgb("tab:red")]
            assert red, f"{name}: an axis without the firmware's safe state (red)"
    # from the log alone (rig report, rig run --figures): the time-scheduled fault
    spans = figures.logged_fault_spans(["pot1:open@0.2s", "pot2:open"])
    assert spans == [("fault 0: pot1:open@0.2s", 0.2, None)]


@pytest.mark.firmware
def test_a_controller_override_drops_the_scenarios_criteria_it_cannot_report(asan_firmware: Path,
                                                                            tmp_path: Path) -> None:
    """patient_push_gradual judges the ASMC's weighting w; run with PID (no TELEM_IMP), its criteria on
    w are not this run's: dropped when not asked for, refused in one line when asked for."""
    h = Hil(tmp_path, firmware=str(asan_firmware))
    res = h.run("patient_push_gradual", controller="PID", duration=0.3, check=False)
    assert res.t[-1] > 0.29
    with pytest.raises(HilUsageError, match=r"hil.run: criteria `.+`: w is not reported in this run"):
        h.run("patient_push_gradual", controller="PID", duration=0.3, criteria=True)


@pytest.mark.firmware
def test_figures_do_not_draw_a_signal_the_controller_does_not_report(r: HilResult, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A PID run sends no TELEM_IMP: its log holds f_hat = 0 and w = 0 as defaults, and a figure
    that drew them would show an estimator reading zero. The figure says they are not reported."""
    from matplotlib.figure import Figure

    import rig.figures as figures

    drawn: dict[str, Figure] = {}
    save = figures._save

    def spy(fig: Figure, path: Path, faults: list[figures.FaultSpan] | None = None,
            t_end: float = 0.0, safe: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
        drawn[path.name] = fig
        return save(fig, path, faults, t_end, safe)

    monkeypatch.setattr(figures, "_save", spy)
    assert r.data.meta["controller"] == "PID"
    figures.write_figures(r.data, tmp_path, "t", patient=True)
    fig = drawn["patient.png"]
    labels = [ln.get_label() for ax in fig.get_axes() for ln in ax.get_lines()]
    assert not [lb for lb in labels if lb.startswith(("f_hat", "w "))], labels
    assert any(lb.startswith("tau_ext1") for lb in labels)
    notes = " ".join(t.get_text() for ax in fig.get_axes() for t in ax.texts)
    assert "f_hat is not reported in this run" in notes and "w is not reported in this run" in notes


# -- the run's own device: what it does not have is refused before the run --------------------
PWM_ONLY = "is a fault of the pwm class's hardware"


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"faults": ["cur1:open@0.1s"]}, f"hil.run(faults[0]): fault 'cur1:open@0.1s': cur1:open {PWM_ONLY}"),
    ({"faults": ["pot1:open@0.1s", "bridge2:fault@0.1s"]}, f"hil.run(faults[1]): fault 'bridge2:fault@0.1s': "
                                                           f"bridge2:fault {PWM_ONLY}"),
    ({"faults": ["supply:sag=3@0.1s"]}, f"supply:sag {PWM_ONLY}"),
    ({"faults": ["motor3:torque_loss=0.5@0.1s"]}, f"motor3:torque_loss {PWM_ONLY}"),
    ({"faults": ["joint1:friction=0.5@0.1s"]}, f"joint1:friction {PWM_ONLY}"),
    ({"faults": ["cur1:stuck@0.1s"]}, f"cur1:stuck {PWM_ONLY}"),
    ({"faults": [Hil.fault("pot1:open", when="|current1| > 0.1A")]},
     "hil.run(faults[0]): fault 'pot1:open': when `|current1| > 0.1A` names 'current1'"),
    ({"patient": Hil.patient(stiffness=50.0)}, "hil.run(patient=…): a patient_push"),
    ({"patient": Hil.patient_force("step", 5.0)}, "hil.run(patient=…): a patient_force"),
    ({"phantom": Hil.phantom(stiffness=500.0)}, "hil.run(phantom=…): a spring_phantom"),
])
def test_the_exoskeleton_refuses_what_it_does_not_have_before_the_run(
        tmp_path: Path, kwargs: dict[str, object], message: str) -> None:
    # a torque-class device (pots on a bipolar A/D, drives in torque mode): no current sensor, H-bridge,
    # DC motor, supply or gearbox friction to fault, no head for the orthosis's phantom and patient
    with pytest.raises(HilUsageError) as err:
        Hil(tmp_path).run("exo_shoulder_rotation", duration=0.1, **kwargs)  # type: ignore[arg-type]
    assert message in str(err.value), str(err.value)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "run1").exists()  # refused before anything started


def test_the_orthosis_refuses_a_dead_man_fault_before_the_run(tmp_path: Path) -> None:
    with pytest.raises(HilUsageError, match=r"hil.run\(faults\[0\]\): fault 'deadman:release@0.1s': deadman: "
                                            r"this device has no dead-man button"):
        Hil(tmp_path).run("lateral_bending", duration=0.1, faults=["deadman:release@0.1s"])
    assert not (tmp_path / "run1").exists()


def test_a_scenario_file_is_checked_against_its_device(tmp_path: Path) -> None:
    # rig check and rig run read the same rules: a pwm-only fault on the exoskeleton fails on loading
    from rig.errors import ScenarioError
    from rig.scenario import check_fault, load_scenario

    text = (ROOT / "scenarios" / "exo_shoulder_rotation.toml").read_text()
    bad = tmp_path / "exo_cur.toml"
    bad.write_text(text + '\n[[faults]]\nspec = "cur3:open@1s"\n')
    with pytest.raises(ScenarioError, match=rf"faults\[0\]: fault 'cur3:open@1s': cur3:open {PWM_ONLY}"):
        load_scenario(bad)
    from virtual_device import device_spec, load_profile

    exo = device_spec(load_profile("upper_limb_exoskeleton"))
    with pytest.raises(ScenarioError, match=rf"--fault 1: fault 'supply:sag=2': supply:sag {PWM_ONLY}"):
        check_fault("--fault 1", "supply:sag=2", n_joints=7, device=exo)
    assert check_fault("--fault 1", "pot3:open@1s", n_joints=7, device=exo).target == "pot3"


@pytest.fixture(scope="module")
def exo(tmp_path_factory: pytest.TempPathFactory) -> HilResult:
    """0.3 s of the exoskeleton's shoulder rotation (the in-process firmware: no NJ=7 build)."""
    return Hil(tmp_path_factory.mktemp("exo"), firmware="inproc", figures=False).run(
        "exo_shoulder_rotation", duration=0.3)


@pytest.mark.parametrize(("name", "why"), [
    ("duty1", "record has no 'duty' field"),
    ("|current3|", "no current sensor"),
    ("adc_cur1", "no current sensor"),
    ("diag", "no H-bridge"),
    ("tau_friction2", "no joint friction"),
    ("est_tau1", "no Kalman"),
    ("est_sigma1", "no Kalman"),
])
def test_a_signal_the_exoskeleton_does_not_have_is_refused(exo: HilResult, name: str, why: str) -> None:
    # its log keeps these columns at 0 (or fills adc's cur slots with the F/T counts): an assertion on
    # them would pass without looking at anything
    exo.checks.clear()
    base = name.strip("|")
    for call in (lambda: exo.signal(name), lambda: exo.assert_max(name, below=1.0),
                 lambda: exo.assert_holds(f"{name} < 1"), lambda: exo.expect(f"{name} > 1")):
        with pytest.raises(HilUsageError, match=re.escape(base)) as err:
            call()
        assert why in str(err.value) and "\n" not in str(err.value)
    assert not exo.checks


def test_the_exoskeletons_drive_signals_are_reachable(exo: HilResult) -> None:
    dac = exo.signal("dac3")  # the D/A counts of its torque references, 0 .. 4095
    assert dac.min() >= 0 and dac.max() <= 4095 and np.ptp(dac) > 0
    assert exo.assert_max("|voltage3|", below="10.1V") <= 10.0  # the D/A's volts


@pytest.mark.firmware
def test_the_orthosis_has_no_dac_signal(r: HilResult) -> None:
    with pytest.raises(HilUsageError, match=r"'dac1' is not in this run's log: its record has no 'dac' field "
                                            r"\(a pwm-class device's: its H-bridges take duty1, duty2\)"):
        r.signal("dac1")


@pytest.mark.parametrize(("scenario", "criterion", "message"), [
    ("exo_shoulder_rotation", 'max = "|current3|"', "current3 is no signal of a torque-class device"),
    ("exo_shoulder_rotation", 'max = "duty1"', "duty1 is no signal of a torque-class device"),
    ("lateral_bending", 'max = "dac1"', "dac1 is no signal of a pwm-class device"),
])
def test_a_criterion_on_a_signal_the_device_does_not_have_is_refused(tmp_path: Path, scenario: str,
                                                                    criterion: str, message: str) -> None:
    from rig.errors import ScenarioError
    from rig.scenario import load_scenario

    f = tmp_path / "s.toml"
    f.write_text((ROOT / "scenarios" / f"{scenario}.toml").read_text()
                 + f'\n[[criteria]]\nname = "x"\n{criterion}\nbelow = 1.0\n')
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(f)


def test_params_are_checked_against_the_devices_own_catalogue(tmp_path: Path) -> None:
    from rig.hil import validated_overrides
    from rig.scenario import load_scenario

    exo = load_scenario("exo_shoulder_rotation")
    # the exoskeleton's SR-6 limit is a force at its F/T handle (N), not the orthosis's torque
    v = validated_overrides(duration=None, seed=None, controller=None, preset=None, base=exo, faults=[],
                            params={"INTERACTION_LIMIT_N": 60.0, "TQ3_MAX_NM": 20.0}, patient=None,
                            phantom=None)
    assert v.controller.params == {"INTERACTION_LIMIT_N": 60.0, "TQ3_MAX_NM": 20.0}
    # a current sensor's calibration: the pwm class's; it used to pass here and fail the handshake
    with pytest.raises(HilUsageError, match=r"hil.run\(params=…\): CUR1_AMPS_PER_COUNT: unknown firmware "
                                            r"parameter"):
        Hil(tmp_path).run(exo, duration=0.1, params={"CUR1_AMPS_PER_COUNT": 1.0})
    assert not (tmp_path / "run1").exists()
    with pytest.raises(HilUsageError, match=r"hil.run\(params=…\): DEADMAN_MS: unknown firmware parameter"):
        Hil(tmp_path).run("lateral_bending", duration=0.1, params={"DEADMAN_MS": 5.0})


def test_an_unknown_target_on_the_exoskeleton_lists_only_its_own(tmp_path: Path) -> None:
    with pytest.raises(HilUsageError) as err:
        Hil(tmp_path).run("exo_shoulder_rotation", duration=0.1, faults=["pwm:stuck@0.1s"])
    text = str(err.value)
    assert "hil.run(faults[0]): fault 'pwm:stuck@0.1s': unknown target 'pwm'" in text
    assert "pot1..pot7, joint1..joint7:locked, deadman, link, firmware" in text and "cur1" not in text
