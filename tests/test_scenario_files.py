"""Every scenario shipped in scenarios/ runs against the firmware and meets its own criteria."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig import Run, load_scenario
from rig.scenario import SCENARIO_DIR

FILES = sorted(SCENARIO_DIR.glob("*.toml"))


@pytest.mark.firmware
@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_scenario_file_runs_and_passes(asan_firmware: Path, tmp_path: Path, path: Path) -> None:
    sc = load_scenario(path)
    res = Run(sc, tmp_path, firmware=asan_firmware).execute()
    assert res.error is None, res.error
    assert res.ticks == sc.ticks
    failed = [c for c in res.criteria if not c["passed"]]
    assert not failed, failed
    assert res.passed in (True, None)
