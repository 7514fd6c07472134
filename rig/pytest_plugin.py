"""pytest plugin for HIL tests (entry point ``pytest11: orthosis_hil``).

Options (or environment variables), so that one suite targets the native
build or a real board unchanged:

    --hil-firmware  ORTHOSIS_FIRMWARE   native (default), native-asan, a binary path
    --hil-link      ORTHOSIS_LINK       pty (default) or a board's URL
    --hil-report    ORTHOSIS_HIL_REPORT where runs, figures and report.html go

Each test's runs keep their logs and figures under the report directory;
``report.html`` lists every test with its metrics and figures (and the
figure of a failed ``assert_*``); the metrics also go into JUnit XML as
properties (``--junitxml``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rig.hil import Hil, HilAssertionError
from rig.report import TestEntry, write_html

_ENTRIES: list[TestEntry] = []


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("orthosis-hil")
    g.addoption("--hil-firmware", default=os.environ.get("ORTHOSIS_FIRMWARE"),
                help="firmware target: native (default), native-asan, or a binary path")
    g.addoption("--hil-link", default=os.environ.get("ORTHOSIS_LINK", "pty"),
                help="link URL: pty (default, the native build) or a board's serial URL")
    g.addoption("--hil-report", default=os.environ.get("ORTHOSIS_HIL_REPORT", "hil-report"),
                help="directory for the runs, figures and report.html (default ./hil-report)")


def pytest_configure(config: pytest.Config) -> None:
    for line in ("hardware: needs a real board (run with --hil-link serial://…)",
                 "realtime: measures wall-clock lateness",
                 "slow: long campaigns"):
        config.addinivalue_line("markers", line)


def _slug(nodeid: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", nodeid).strip("_")[:120]


@pytest.fixture
def hil(request: pytest.FixtureRequest) -> Iterator[Hil]:
    """Runs scenarios closed-loop against the configured firmware target."""
    cfg = request.config
    root = Path(cfg.getoption("--hil-report")).resolve()
    h = Hil(root / _slug(request.node.nodeid), firmware=cfg.getoption("--hil-firmware"),
            link=cfg.getoption("--hil-link"))
    request.node._hil = h
    yield h
    for i, r in enumerate(h.results, start=1):
        for key in ("rmse_deg", "max_err_deg"):
            if r.metrics.get(key):
                for j, v in enumerate(r.metrics[key], start=1):
                    request.node.user_properties.append((f"run{i}_{key}_q{j}", f"{v:.6g}"))
        request.node.user_properties.append((f"run{i}_log", str(r.log)))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]) -> Any:
    rep = yield
    h: Hil | None = getattr(item, "_hil", None)
    if h is None or rep.when != "call":
        return rep
    failure = None
    if call.excinfo is not None and isinstance(call.excinfo.value, HilAssertionError):
        failure = call.excinfo.value.figure
    _ENTRIES.append(TestEntry(nodeid=item.nodeid, outcome=rep.outcome,
                              message=str(call.excinfo.value) if call.excinfo else "",
                              runs=[(r.metrics, r.figures) for r in h.results], failure_figure=failure))
    return rep


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if not _ENTRIES:
        return
    root = Path(session.config.getoption("--hil-report")).resolve()
    path = write_html(root / "report.html", _ENTRIES, title="HIL test report")
    tr = session.config.pluginmanager.get_plugin("terminalreporter")
    if tr is not None:
        tr.write_line(f"HIL report: {path}")
    _ENTRIES.clear()
