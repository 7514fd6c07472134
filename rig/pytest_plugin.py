"""pytest plugin for HIL tests (entry point ``pytest11: orthosis_hil``).

Options (or environment variables), so that one suite targets the native
build or a real board unchanged:

    --hil-firmware  ORTHOSIS_FIRMWARE   native (default), native-asan, a binary path
    --hil-link      ORTHOSIS_LINK       pty (default) or a board's URL
    --hil-report    ORTHOSIS_HIL_REPORT where runs, figures and report.html go

Each test's runs keep their logs and figures in the test's own folder under
the report directory (cleared at the start of each session); ``report.html``
has a summary table (failures first), each parametrized test's cases side by
side, and every test with its runs, assertions and figures. JUnit XML
(``--junitxml``) carries each run's configuration and metrics as properties.
Under pytest-xdist (``-n 2``) each worker writes its tests' entries beside
their runs and the controlling process merges them into one report.
"""

from __future__ import annotations

import os
import re
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rig.hil import Hil, HilAssertionError
from rig.report import TestEntry, write_html

#: pytest-benchmark warns once per process (the controller and each worker) that pytest-xdist
#: disables it: nothing a HIL suite run with -n 2 can act on. Installed at the plugin's import,
#: before pytest-benchmark's pytest_configure; a suite's own filterwarnings ("error") still
#: comes first and needs the same ignore (the project's pyproject.toml has it)
XDIST_BENCHMARK_WARNING = r"Benchmarks are automatically disabled because xdist plugin is active"
warnings.filterwarnings("ignore", message=XDIST_BENCHMARK_WARNING)

#: the file that marks a folder as one test's (cleared at the next session's start)
MARKER = ".hil-test"
ENTRY = "entry.json"


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("orthosis-hil")
    g.addoption("--hil-firmware", default=os.environ.get("ORTHOSIS_FIRMWARE"),
                help="firmware target: native (default), native-asan, or a binary path")
    g.addoption("--hil-link", default=os.environ.get("ORTHOSIS_LINK", "pty"),
                help="link URL: pty (default, the native build) or a board's serial URL")
    g.addoption("--hil-report", default=os.environ.get("ORTHOSIS_HIL_REPORT", "hil-report"),
                help="directory for the runs, figures and report.html (default ./hil-report)")


def _is_worker(config: pytest.Config) -> bool:
    return hasattr(config, "workerinput")


def _root(config: pytest.Config) -> Path:
    """The report directory, as the controlling process resolved it (a worker's cwd may differ)."""
    given = getattr(config, "workerinput", {}).get("hil_report")
    return Path(given) if given else Path(config.getoption("--hil-report")).resolve()


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node: Any) -> None:
    """pytest-xdist, in the controlling process: every worker writes under the same directory."""
    node.workerinput["hil_report"] = str(_root(node.config))


def pytest_configure(config: pytest.Config) -> None:
    for line in ("hardware: needs a real board (run with --hil-link serial://…)",
                 "realtime: measures wall-clock lateness",
                 "slow: long campaigns"):
        config.addinivalue_line("markers", line)
    if _is_worker(config):
        return
    _check_options(config)
    root = _root(config)
    if root.is_dir():  # stale per-test folders and report of the last session
        for d in root.iterdir():
            if d.is_dir() and (d / MARKER).is_file():
                shutil.rmtree(d, ignore_errors=True)
        for f in [root / "report.html", *root.glob("compare_*.png")]:
            f.unlink(missing_ok=True)
    if getattr(config.option, "numprocesses", None):
        # build once here, before the workers start, so that they never run make side by side
        from rig.processes import resolve_firmware

        spec = config.getoption("--hil-firmware")
        if spec in (None, "native", "native-asan"):
            resolve_firmware(spec)


def _check_options(config: pytest.Config) -> None:
    """The plugin's options, checked once before any test: one usage error, not a traceback a test."""
    if config.getoption("help", False) or config.getoption("collectonly", False):
        return
    from firmware_link import LinkError
    from firmware_link.links import parse_link_url
    from rig.scenario import check_link_url

    report = Path(config.getoption("--hil-report"))
    if report.exists() and not report.is_dir():
        raise pytest.UsageError(f"--hil-report {report}: not a directory (give a folder for the runs, "
                                "figures and report.html)")
    link = config.getoption("--hil-link")
    try:
        parse_link_url(check_link_url(link))
    except LinkError as err:
        raise pytest.UsageError(f"--hil-link {link}: {str(err).removeprefix('--link ')}") from None
    spec = config.getoption("--hil-firmware")
    if spec in (None, "native", "native-asan", "inproc"):
        return
    from rig import targets

    if not targets.is_target(spec) and not (Path(spec).is_file() and os.access(spec, os.X_OK)):
        raise pytest.UsageError(f"--hil-firmware {spec}: not an executable file (or use 'native', "
                                "'native-asan', 'inproc', 'qemu', 'qemu-uart')")


def _slug(nodeid: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", nodeid).strip("_")[:120]


@pytest.fixture
def hil(request: pytest.FixtureRequest) -> Iterator[Hil]:
    """Runs scenarios closed-loop against the configured firmware target (docs/hil-api.md)."""
    cfg = request.config
    folder = _root(cfg) / _slug(request.node.nodeid)
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    (folder / MARKER).write_text(request.node.nodeid + "\n")
    h = Hil(folder, firmware=cfg.getoption("--hil-firmware"), link=cfg.getoption("--hil-link"))
    request.node._hil = h
    yield h
    props = request.node.user_properties
    for r in h.results:
        i, c, m = r.index, r.config, r.metrics
        props += [(f"run{i}_controller", f"{c['controller']}/{c['preset']}"),
                  (f"run{i}_seed", str(c["seed"])),
                  (f"run{i}_faults", ", ".join(c["faults"])), (f"run{i}_patient", c["patient"]),
                  (f"run{i}_safe_ticks", str(m.get("safe_ticks"))),
                  (f"run{i}_protocol_violations", str((m.get("protocol_violations") or {}).get("count", 0)))]
        for key in ("rmse_deg", "max_err_deg"):
            for j, v in enumerate(m.get(key) or [], start=1):
                props.append((f"run{i}_{key}_q{j}", f"{v:.6g}"))
        n = 0
        for ch in r.checks:
            if ch.kind == "expect" and ch.value is not None:
                n += 1
                props.append((f"run{i}_reaction{n}_ms", f"{ch.value:.6g}"))
        props.append((f"run{i}_log", str(r.log)))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]) -> Any:
    rep = yield
    h: Hil | None = getattr(item, "_hil", None)
    if h is None or rep.when != "call":
        return rep
    failure = None
    message = ""
    if call.excinfo is not None:
        if isinstance(call.excinfo.value, HilAssertionError):
            failure = call.excinfo.value.figure
            message = str(call.excinfo.value)
        else:
            message = call.excinfo.exconly()
    entry = TestEntry(nodeid=item.nodeid, outcome=rep.outcome, message=message, runs=h.entry()["runs"],
                      failure_figure=str(failure) if failure else None, duration=rep.duration)
    (h.out_dir / ENTRY).write_text(entry.to_json())
    return rep


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if _is_worker(session.config):
        return
    root = _root(session.config)
    entries = []
    if root.is_dir():
        for f in sorted(root.glob(f"*/{ENTRY}")):
            if (f.parent / MARKER).is_file():
                entries.append(TestEntry.from_json(f.read_text()))
    if not entries:
        return
    path = write_html(root / "report.html", entries, title="HIL test report")
    tr = session.config.pluginmanager.get_plugin("terminalreporter")
    if tr is not None:
        tr.write_line(f"HIL report: {path}")
