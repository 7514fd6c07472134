"""`rig run` builds the firmware itself when it is missing or stale."""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from rig.errors import FirmwareError
from rig.processes import FIRMWARE_DIR, build_firmware, resolve_firmware


def test_stale_firmware_is_rebuilt() -> None:
    binary = build_firmware("host")
    up_to_date = subprocess.run(["make", "-q", "-C", str(FIRMWARE_DIR), "VARIANT=host", str(
        binary.relative_to(FIRMWARE_DIR))], check=False)
    assert up_to_date.returncode == 0
    # make the binary older than its sources (no timestamps in the future: make warns)
    past = time.time() - 3600
    os.utime(binary, (past, past))
    before = binary.stat().st_mtime_ns
    assert resolve_firmware("native") == binary
    assert binary.stat().st_mtime_ns > before


def test_firmware_path_must_be_executable(tmp_path) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "not-a-binary"
    f.write_text("")
    with pytest.raises(FirmwareError, match="not an executable"):
        resolve_firmware(str(f))
