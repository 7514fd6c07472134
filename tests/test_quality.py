"""Lint and types are part of the suite: ruff and mypy strict, as configured."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff not installed")
def test_ruff() -> None:
    res = subprocess.run(["ruff", "check", "."], cwd=ROOT, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout


def test_mypy_strict() -> None:
    res = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True,
                         check=False)
    assert res.returncode == 0, res.stdout


def test_firmware_builds_warning_free_in_both_variants() -> None:
    for variant in ("host", "host-asan"):
        res = subprocess.run(["make", "-C", "firmware", f"VARIANT={variant}", "-s", "-B",
                              f"build/{variant}/orthosis"],
                             cwd=ROOT, capture_output=True, text=True, check=False)
        assert res.returncode == 0, res.stdout + res.stderr
        assert "warning" not in (res.stdout + res.stderr).lower()
