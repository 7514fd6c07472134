"""The pytest plugin, used the way a user would: test files outside tests/, in a subprocess."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.firmware


def pytest_in(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    # a user's own session: not a worker of this one when this suite runs under pytest-xdist
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_XDIST", "PYTEST_CURRENT"))}
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args],
                          cwd=cwd, capture_output=True, text=True, check=False, env=env)


def test_example_suite_outside_tests_runs_green(asan_firmware: Path, tmp_path: Path) -> None:
    junit = tmp_path / "junit.xml"
    res = pytest_in(tmp_path, str(ROOT / "examples" / "test_my_orthosis.py"), "-q",
                    "--hil-firmware", str(asan_firmware), "--hil-report", str(tmp_path / "report"),
                    f"--junitxml={junit}", "-o", "junit_family=xunit1")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "5 passed" in res.stdout
    assert "pybullet build time" not in res.stdout + res.stderr
    report = (tmp_path / "report" / "report.html").read_text()
    assert report.count("— passed") == 5 and "angles.png" in report
    case = next(c for c in ET.parse(junit).iter("testcase")
                if c.get("name") == "test_the_default_therapy_tracks")
    props = {p.get("name"): p.get("value") for p in case.iter("property")}
    assert float(props["run1_rmse_deg_q1"]) < 1.0 and props["run1_log"].endswith("run.mcap")
    assert props["run1_controller"] == "PID/tuned" and props["run1_protocol_violations"] == "0"
    case = next(c for c in ET.parse(junit).iter("testcase")
                if c.get("name") == "test_an_open_potentiometer_is_caught_within_5_ms")
    props = {p.get("name"): p.get("value") for p in case.iter("property")}
    assert props["run1_faults"] == "pot1:open@2s" and 0 < float(props["run1_reaction1_ms"]) <= 5
    assert int(props["run1_safe_ticks"]) > 900


FAILING = '''
def test_deliberately_failing(hil):
    result = hil.run("lateral_bending", duration=3.0)
    result.assert_max("|q1|", below=5.0)   # the therapy goes to 20 deg: this fails
'''


def test_failing_test_report_shows_the_failing_signal(asan_firmware: Path, tmp_path: Path) -> None:
    (tmp_path / "test_failing.py").write_text(FAILING)
    stale = tmp_path / "report" / "old_test_from_last_session"
    stale.mkdir(parents=True)
    (stale / ".hil-test").write_text("old\n")
    mine = tmp_path / "report" / "notes"  # not a test's folder: left alone
    mine.mkdir()
    res = pytest_in(tmp_path, "test_failing.py", "-q", "--hil-firmware", str(asan_firmware),
                    "--hil-report", str(tmp_path / "report"))
    assert res.returncode == 1
    assert not stale.exists() and mine.is_dir()
    assert "rig/hil.py" not in res.stdout  # the helper frames are hidden (__tracebackhide__)
    assert "peaked at 20" in res.stdout  # the therapy's 20 deg, not the first crossing
    assert "|q1| peaked at" in res.stdout and "expected < 5 deg" in res.stdout
    assert "first at or above it at t =" in res.stdout
    report = (tmp_path / "report" / "report.html").read_text()
    assert "— failed" in report and "The failing signal" in report
    m = re.search(r'src="([^"]*failure_1\.png)"', report)
    assert m is not None
    assert (tmp_path / "report" / m.group(1)).is_file()


def test_the_docs_snippet_runs(asan_firmware: Path, tmp_path: Path) -> None:
    text = (ROOT / "docs" / "first-hil-test.md").read_text()
    snippet = re.search(r"```python\n(.*?)```", text, re.S)
    assert snippet is not None
    (tmp_path / "test_first.py").write_text(snippet.group(1))
    res = pytest_in(tmp_path, "test_first.py", "-q", "--hil-firmware", str(asan_firmware))
    assert res.returncode == 0, res.stdout + res.stderr
    assert (tmp_path / "hil-report" / "report.html").is_file()


def test_rig_report_renders_logs_after_the_fact(asan_firmware: Path, tmp_path: Path) -> None:
    from rig import Run, load_scenario
    from rig.cli import main

    sc = load_scenario("lateral_bending")
    sc.duration = 1.0
    Run(sc, tmp_path / "a", firmware=asan_firmware).execute()
    assert main(["report", str(tmp_path)]) == 0
    html = (tmp_path / "report.html").read_text()
    assert "a/run.mcap" in html and (tmp_path / "a" / "angles.png").is_file()
    assert main(["report", str(tmp_path / "nothing-here")]) == 2


PARALLEL = '''
import pytest


@pytest.mark.parametrize("seed", [1, 2])
def test_short_run(hil, seed):
    hil.run("lateral_bending", duration=0.5, seed=seed).assert_max("|e1|", below="1deg")
'''


def test_two_xdist_workers_write_one_report(asan_firmware: Path, tmp_path: Path) -> None:
    pytest.importorskip("xdist", reason="pytest-xdist is not installed")
    (tmp_path / "test_parallel.py").write_text(PARALLEL)
    report = tmp_path / "report"
    # pytest-benchmark warns that xdist disables it, and the project's filterwarnings = error
    # (pytest finds pyproject.toml through the firmware's path) would make that an INTERNALERROR
    res = pytest_in(tmp_path, "test_parallel.py", "-q", "-n", "2", "-p", "no:benchmark",
                    "--hil-firmware", str(asan_firmware), "--hil-report", str(report))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "2 passed" in res.stdout and "HIL report:" in res.stdout
    html = (report / "report.html").read_text()
    assert html.count("<tr class='row passed'") == 2 and "Parametrized tests compared" in html
    for seed in (1, 2):
        (folder,) = report.glob(f"*test_short_run_{seed}")  # named after the node id
        assert (folder / "run1" / "run.mcap").is_file() and (folder / "entry.json").is_file()


@pytest.mark.parametrize(("args", "message"), [
    (("--hil-firmware", "nope"), "--hil-firmware nope: not an executable file"),
    (("--hil-report", "/dev/null"), "--hil-report /dev/null: not a directory"),
    (("--hil-link", "tcp:/x"), "--hil-link tcp:/x:"),
])
def test_bad_plugin_options_are_one_usage_error_not_a_traceback_per_test(
        tmp_path: Path, args: tuple[str, str], message: str) -> None:
    (tmp_path / "test_two.py").write_text(PARALLEL)
    res = pytest_in(tmp_path, "test_two.py", "-q", *args)
    out = res.stdout + res.stderr
    assert res.returncode == 4, out  # pytest's usage error: before any test runs
    assert message in out and "Traceback" not in out and "passed" not in out


def test_a_users_parallel_suite_gets_no_benchmark_warning(tmp_path: Path) -> None:
    # a user's own project (its own, empty, pytest.ini): pytest-benchmark would print that xdist
    # disables it, once per process, above the suite's output
    pytest.importorskip("xdist", reason="pytest-xdist is not installed")
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    (tmp_path / "test_quick.py").write_text("def test_quick():\n    assert True\n")
    res = pytest_in(tmp_path, "test_quick.py", "-q", "-n", "2", "-c", str(tmp_path / "pytest.ini"))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "1 passed" in res.stdout
    assert "Benchmarks are automatically disabled" not in res.stdout + res.stderr
