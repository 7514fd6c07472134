"""Every scenario shipped in scenarios/ states its purpose as criteria that can fail, runs
against the firmware and meets them."""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware_link.devicecat import DeviceSpec
from rig import Run, load_scenario
from rig.processes import build_firmware
from rig.scenario import SCENARIO_DIR
from virtual_device import device_spec, load_profile

FILES = sorted(SCENARIO_DIR.glob("*.toml"))


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_scenario_file_states_criteria(path: Path) -> None:
    """A scenario without criteria only proves that it finishes."""
    sc = load_scenario(path)
    assert sc.criteria or sc.max_rmse_deg is not None, f"{path.name}: no [[criteria]] and no max_rmse_deg"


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
