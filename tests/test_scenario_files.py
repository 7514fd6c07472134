"""Every scenario shipped in scenarios/ states its purpose as criteria that can fail, runs
against the firmware and meets them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from firmware_link.devicecat import DeviceSpec
from rig import Run, load_scenario
from rig.conditions import STATES
from rig.metrics import compute_metrics
from rig.processes import build_firmware
from rig.recorder import tick_layout
from rig.scenario import SCENARIO_DIR, Scenario
from rig.trajectory import SigmoidTrajectory
from virtual_device import device_spec, load_profile

FILES = sorted(SCENARIO_DIR.glob("*.toml"))


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_scenario_file_states_criteria(path: Path) -> None:
    """A scenario without criteria only proves that it finishes."""
    sc = load_scenario(path)
    assert sc.criteria or sc.max_rmse_deg is not None, f"{path.name}: no [[criteria]] and no max_rmse_deg"


def idle_device_ticks(sc: Scenario, state: str) -> np.ndarray:
    """The log of a device that does nothing for the whole run: the joints stay at the scenario's
    initial pose, every sensor and command reads 0, w = 1 (the robot in charge), the therapy's
    reference as the firmware would plan it, and the firmware in ``state`` throughout."""
    n = len(sc.initial_q_deg)
    ticks = np.zeros(sc.ticks, dtype=tick_layout(n).dtype)
    dt = 1.0 / sc.tick_rate_hz
    ticks["t"] = np.arange(sc.ticks) * dt
    ticks["tick"] = np.arange(sc.ticks)
    traj = SigmoidTrajectory([(w[0], *(math.radians(x) for x in w[1:])) for w in sc.waypoints],
                             sc.steepness, sc.shape)
    ticks["q_ref"] = [traj(float(t))[0] for t in ticks["t"]]
    ticks["q"] = np.radians(sc.initial_q_deg)
    ticks["w"] = 1.0
    ticks["fw_state"] = STATES[state]
    return ticks


def idle_passes(sc: Scenario, state: str) -> bool:
    """Whether the scenario's own pass rule (its criteria and max_rmse_deg) accepts the idle device."""
    ticks = idle_device_ticks(sc, state)
    dt = 1.0 / sc.tick_rate_hz
    onsets: list[float | None] = [f.schedule.start for f in sc.faults]
    ok = all(c.evaluate(ticks, onsets, len(ticks) * dt)["passed"] for c in sc.criteria)
    if sc.max_rmse_deg is not None:
        ok = ok and max(compute_metrics(ticks, dt)["rmse_deg"]) <= sc.max_rmse_deg
    return ok


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_scenario_file_criteria_can_fail(path: Path) -> None:
    """A device that does nothing fails every shipped scenario, in control or in its safe state
    from the first tick: the criteria state the scenario's purpose, not only that it finished."""
    sc = load_scenario(path)
    failed = [state for state in ("RUN", "SAFE") if not idle_passes(sc, state)]
    assert failed, f"{path.name}: an idle device passes, in RUN and in SAFE: its criteria cannot fail"


@pytest.mark.firmware
@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_scenario_file_runs_and_passes(asan_firmware: Path, tmp_path: Path, path: Path) -> None:
    sc = load_scenario(path)
    spec = DeviceSpec(*device_spec(load_profile(sc.profile)))  # the sanitizer build for the device
    firmware = asan_firmware if spec == DeviceSpec(2) else build_firmware("host-asan", n_joints=spec)
    res = Run(sc, tmp_path, firmware=firmware).execute()
    assert res.error is None, res.error
    assert res.ticks == sc.ticks
    failed = {c["name"] for c in res.criteria if not c["passed"]}
    assert not failed, failed
    assert res.passed is True, res.failures


@pytest.mark.firmware
def test_push_criteria_fail_without_the_impedance_part(asan_firmware: Path, tmp_path: Path) -> None:
    """The Fig. 9 criteria are not met by the adaptive SMC without eq. 5-7: they can fail."""
    sc = load_scenario("patient_push_fast")
    sc.controller.params = {**sc.controller.params, "IMP_ENABLE": 0.0, "INTERACTION_LIMIT_NM": 100.0}
    res = Run(sc, tmp_path, firmware=asan_firmware).execute()
    assert res.error is None, res.error
    failed = {c["name"] for c in res.criteria if not c["passed"]}
    assert res.passed is False
    assert any("w falls below 0.05" in n for n in failed), failed
    assert any("peak interaction torque" in n for n in failed), failed
