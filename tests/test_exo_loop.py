"""The [FSMC-exo] exoskeleton closed-loop (docs/exoskeleton.md): its DeviceSpec picks the
catalogue and the firmware build (7 torque joints, the F/T sensor, the dead-man), the rig drives
virtual_device.TorqueDevice and sim/exoskeleton.py's plant in lockstep, and the record carries
the COMMAND's D/A counts (dac) in place of the duties."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from firmware_link.devicecat import DeviceSpec, fault_names
from rig import Run, load_scenario, read_log
from rig.cli import main
from rig.faults import FaultError, parse_fault
from virtual_device import device_spec, load_profile

pytestmark = pytest.mark.firmware

SAFE = 2
SPEC = DeviceSpec(*device_spec(load_profile("upper_limb_exoskeleton")))
BIT = {name: 1 << i for i, name in enumerate(fault_names(SPEC))}


def _scenario(seconds: float | None = None, name: str = "exo_shoulder_rotation"):  # type: ignore[no-untyped-def]
    sc = load_scenario(name)
    if seconds is not None:
        sc.duration = seconds
    return sc


def test_the_exo_scenarios_run_and_pass_in_process(tmp_path: Path) -> None:
    """The whole eq. 21 run (15.5 s) on the in-process core, PID and the fuzzy SMC: both pass,
    the record is the exoskeleton's (7 joints, dac uint16[7], the SENSOR's 14 raw values), and
    [FSMC-exo]'s comparison holds: the fuzzy SMC's RMS error on shoulder rotation is below PID's
    (measured 2.4 against 4.4 deg; over the first 6 s, 45 deg at 0.25 Hz only, PID is ahead)."""
    res = Run(_scenario(), tmp_path / "pid", firmware="inproc").execute()
    assert res.error is None and res.passed, res.failures
    lg = read_log(res.log)
    assert lg.n_joints == 7 and lg.joint_names[2] == "shoulder_rotation"
    assert lg["q"].shape == (15500, 7)
    assert "duty" not in (lg.ticks.dtype.names or ()) and lg["dac"].shape == (15500, 7)
    assert lg["dac"].dtype == np.uint16 and lg["adc"].shape == (15500, 14)  # pots, F/T, dead-man
    assert (lg["adc"][:, 13] == 1).all()  # the dead-man held pressed throughout
    assert (lg["fw_state"] != SAFE).all()
    q3 = np.degrees(lg["q"][:, 2])
    assert q3.max() > 55.0 and q3.min() < -55.0  # it went there: the 60 deg half of eq. 21
    rmse = res.metrics["rmse_deg"]
    assert len(rmse) == 7 and 2.0 < rmse[2] < 5.0  # PID 8.5 N.m/rad lags the 0.5 Hz swing
    # the D/A reference moved on the tested joint, within its 12 bits
    assert lg["dac"][:, 2].min() < 2000 < 2100 < lg["dac"][:, 2].max()
    fsmc = Run(_scenario(name="exo_shoulder_rotation_fsmc"), tmp_path / "fsmc", firmware="inproc").execute()
    assert fsmc.error is None and fsmc.passed, fsmc.failures
    assert fsmc.metrics["rmse_deg"][2] < 0.7 * rmse[2]


def test_the_exo_runs_on_the_native_firmware_as_in_process(tmp_path: Path) -> None:
    """A short run on the native build over the pty: the same ticks as in process, byte for byte."""
    pty = Run(_scenario(1.0), tmp_path / "native", firmware="native").execute()
    inproc = Run(_scenario(1.0), tmp_path / "inproc", firmware="inproc").execute()
    assert pty.error is None and inproc.error is None, (pty.error, inproc.error)
    assert pty.ticks == 1000 and (read_log(pty.log)["fw_state"] != SAFE).all()
    assert Path(pty.log).read_bytes() == Path(inproc.log).read_bytes()


def test_an_open_pot7_goes_safe(tmp_path: Path) -> None:
    res = Run(_scenario(1.0), tmp_path, firmware="inproc",
              faults=[parse_fault("pot7:open@0.5s", n_joints=7)]).execute()
    lg = read_log(res.log)
    t, state = lg["t"], lg["fw_state"]
    assert (state[t < 0.5] != SAFE).all()
    assert (state[t > 0.505] == SAFE).all()  # SR-1 within its 5 ms
    assert lg["fw_faults"][-1] & BIT["POT7"]
    # SAFE: every D/A at zero counts and every servo-on dropped
    assert (lg["dac"][t > 0.51] == 2048).all() and (lg["enable"][t > 0.51] == 0).all()


def test_the_deadman_released_goes_safe_within_its_debounce(tmp_path: Path) -> None:
    deadman_ms = load_profile("upper_limb_exoskeleton").number("deadman.debounce")
    res = Run(_scenario(1.0), tmp_path, firmware="inproc",
              faults=[parse_fault("deadman:release@0.5s", n_joints=7)]).execute()
    lg = read_log(res.log)
    k = lg["tick"]
    released = k >= 500
    assert (lg["adc"][released, 13] == 0).all() and (lg["adc"][~released, 13] == 1).all()
    safe = np.flatnonzero(lg["fw_state"] == SAFE)
    assert len(safe) and k[safe[0]] <= 500 + deadman_ms + 1  # DEADMAN_MS, and a tick's latency
    assert k[safe[0]] >= 500 + deadman_ms - 1  # not before the debounce
    assert (lg["fw_state"][safe[0]:] == SAFE).all()  # latched
    assert lg["fw_faults"][-1] & BIT["DEADMAN"]


@pytest.mark.parametrize("spec", ["cur3:open@0.5s", "bridge2:fault@0.5s", "supply:sag=12@0.5s"])
def test_a_pwm_fault_target_is_refused_in_one_line(tmp_path: Path, spec: str) -> None:
    with pytest.raises(FaultError) as err:
        Run(_scenario(0.2), tmp_path, firmware="inproc", isolate=False,
            faults=[parse_fault(spec, n_joints=7)]).execute()
    text = str(err.value)
    assert "\n" not in text and "pwm class's hardware" in text and "pot1..pot7" in text


def test_the_deadman_fault_is_refused_on_a_device_without_the_button(tmp_path: Path) -> None:
    sc = load_scenario("lateral_bending")
    sc.duration = 0.2
    with pytest.raises(FaultError, match="this device has no dead-man button"):
        Run(sc, tmp_path, firmware="inproc", isolate=False,
            faults=[parse_fault("deadman:release@0.1s")]).execute()


def test_rig_run_writes_summary_log_and_figures_for_7_joints(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "exo_shoulder_rotation", "--duration", "0.5", "--firmware", "inproc",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "RMSE q1..q7" in out and "figures              angles.png, dac.png, torques.png, adc.png" in out
    for name in ("run.mcap", "angles.png", "dac.png", "torques.png", "adc.png"):
        assert (tmp_path / name).stat().st_size > 0, name


def test_the_hil_api_on_the_exoskeleton(tmp_path: Path) -> None:
    """The pytest plugin's `hil` runs the exoskeleton as it runs the orthosis: faults by name,
    event assertions, signals of its seven joints."""
    from rig.hil import Hil, HilUsageError

    h = Hil(tmp_path, firmware="inproc")
    r = h.run("exo_shoulder_rotation", duration=1.0, faults=["pot7:open@0.5s"])
    assert r.expect("fw_state == SAFE", after="fault 0", within="5ms") <= 0.505
    r.assert_max("|e3|", 5.0, window="0s-0.49s")
    r.assert_max("|q7|", 90.0)
    with pytest.raises(HilUsageError, match="q8"):
        r.assert_max("|q8|", 1.0)
