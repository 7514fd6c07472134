"""HTML reports of HIL runs: from a pytest session, or from logs after the fact (``rig report``).

One self-contained page (relative links to the PNGs beside it): a summary table at the
top, failures first, each row linking to its test's section; a comparison of each
parametrized test's cases; then every test, failures first, with each run's configuration,
metrics, link statistics and protocol violations, its assertions with their margins and
figures, and the run's figures (docs/hil-api.md says why this is not pytest-html or Allure).
"""

from __future__ import annotations

import html
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

METRIC_KEYS = ("rmse_deg", "max_err_deg", "energy_j", "chattering_tv_per_s", "safe_ticks", "ticks",
               "sim_seconds", "firmware_exit_text", "error")
_ORDER = {"failed": 0, "error": 1, "skipped": 3, "passed": 4}


@dataclass
class TestEntry:
    __test__ = False  # not a pytest test class

    nodeid: str
    outcome: str
    message: str = ""
    #: one dict per run: config, metrics, figures, checks, link_counters (rig/hil.py Hil.entry)
    runs: list[dict[str, Any]] = field(default_factory=list)
    failure_figure: str | None = None
    duration: float | None = None

    @property
    def anchor(self) -> str:
        return "t-" + re.sub(r"[^A-Za-z0-9_-]+", "_", self.nodeid).strip("_")

    def to_json(self) -> str:
        return json.dumps(self.__dict__, indent=1, default=str)

    @classmethod
    def from_json(cls, text: str) -> TestEntry:
        return cls(**json.loads(text))


def _fmt(v: Any) -> str:
    if isinstance(v, list):
        return " / ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return "–" if v is None else str(v)


def _e(v: Any) -> str:
    return html.escape(_fmt(v) if not isinstance(v, str) else v)


def _img(path: str | Path, base: Path, width: int = 420, cls: str = "fig") -> str:
    rel = html.escape(os.path.relpath(path, base))
    return f'<a href="{rel}"><img class="{cls}" src="{rel}" width="{width}" alt="{rel}"></a>'


def _key_metrics(run: dict[str, Any]) -> str:
    m = run.get("metrics", {})
    parts = []
    if m.get("rmse_deg"):
        parts.append("RMSE " + " / ".join(f"{v:.3g}" for v in m["rmse_deg"]) + " deg")
    if m.get("safe_ticks") is not None:
        parts.append(f"safe_ticks {m['safe_ticks']}")
    pv = (m.get("protocol_violations") or {}).get("count", 0)
    parts.append(f"protocol violations {pv}")
    for c in run.get("checks", []):
        if c["kind"] == "expect" and c["value"] is not None:
            parts.append(f"reaction {c['value']:.0f} ms")
    return ", ".join(parts)


def _check_cell(c: dict[str, Any]) -> str:
    mark = "✔" if c["passed"] else "✘"
    cls = "passed" if c["passed"] else "failed"
    return f"<span class='{cls}'>{mark} {html.escape(c['text'])}: {html.escape(c['margin'])}</span>"


def _sorted(entries: list[TestEntry]) -> list[TestEntry]:
    return sorted(entries, key=lambda e: _ORDER.get(e.outcome, 2))


def _summary(entries: list[TestEntry]) -> list[str]:
    out = ["<table id='summary' class='summary'><thead><tr><th>test</th><th>status</th><th>duration</th>"
           "<th>controller</th><th>faults</th><th>patient</th><th>seed</th><th>key metrics</th>"
           "<th>assertions (margin)</th></tr></thead><tbody>"]
    for e in _sorted(entries):
        runs = e.runs
        col = {k: "<br>".join(html.escape(_cfg(r, k)) for r in runs) or "–"
               for k in ("controller", "faults", "patient", "seed")}
        checks = "<br>".join(_check_cell(c) for r in runs for c in r.get("checks", [])) or "–"
        metrics = "<br>".join(html.escape(_key_metrics(r)) for r in runs) or "–"
        dur = f"{e.duration:.1f} s" if e.duration is not None else "–"
        out.append(f"<tr class='row {e.outcome}' data-outcome='{e.outcome}'><td><a href='#{e.anchor}'>"
                   f"{html.escape(e.nodeid)}</a></td><td class='{e.outcome}'>{e.outcome}</td><td>{dur}</td>"
                   f"<td>{col['controller']}</td><td>{col['faults']}</td><td>{col['patient']}</td>"
                   f"<td>{col['seed']}</td><td>{metrics}</td><td>{checks}</td></tr>")
    out.append("</tbody></table>")
    return out


def _cfg(run: dict[str, Any], key: str) -> str:
    c = run.get("config", {})
    if key == "controller":
        return f"{c.get('controller', '?')}/{c.get('preset', '?')}" if c else "–"
    if key == "faults":
        return ", ".join(c.get("faults", [])) or "none"
    v = c.get(key)
    return "–" if v in (None, "") else str(v)


def _comparisons(entries: list[TestEntry], base: Path) -> list[str]:
    groups: dict[str, list[TestEntry]] = {}
    for e in entries:
        if "[" in e.nodeid and e.nodeid.endswith("]"):
            groups.setdefault(e.nodeid.split("[", 1)[0], []).append(e)
    out: list[str] = []
    for name, cases in groups.items():
        if len(cases) < 2:
            continue
        if not out:
            out.append("<h2 id='comparisons'>Parametrized tests compared</h2>")
        joints = joints_header(max((len(r.get("metrics", {}).get("rmse_deg") or []) for e in cases
                                     for r in e.runs or [{}]), default=0))
        out.append(f"<h3>{html.escape(name)}</h3><table class='compare'><tr><th>case</th><th>status</th>"
                   "<th>controller</th><th>faults</th><th>patient</th><th>seed</th>"
                   f"<th>RMSE {joints} (deg)</th>"
                   f"<th>max error {joints} (deg)</th><th>safe_ticks</th><th>assertions (margin)</th></tr>")
        for e in cases:
            case = e.nodeid.split("[", 1)[1][:-1]
            for r in e.runs or [{}]:
                m = r.get("metrics", {})
                checks = "<br>".join(_check_cell(c) for c in r.get("checks", [])) or "–"
                out.append(f"<tr><td><a href='#{e.anchor}'>{html.escape(case)}</a></td>"
                           f"<td class='{e.outcome}'>{e.outcome}</td><td>{_e(_cfg(r, 'controller'))}</td>"
                           f"<td>{_e(_cfg(r, 'faults'))}</td><td>{_e(_cfg(r, 'patient'))}</td>"
                           f"<td>{_e(_cfg(r, 'seed'))}</td><td>{_e(m.get('rmse_deg'))}</td>"
                           f"<td>{_e(m.get('max_err_deg'))}</td><td>{_e(m.get('safe_ticks'))}</td>"
                           f"<td>{checks}</td></tr>")
        out.append("</table>")
        fig = _comparison_figure(name, cases, base)
        if fig is not None:
            out.append("<p>" + _img(fig, base, 800, "fig compare-fig") + "</p>")
    return out


def _comparison_figure(name: str, cases: list[TestEntry], base: Path) -> Path | None:
    """The first run of each case: its first asserted signal (or e1) over time, and the RMSEs."""
    import matplotlib

    from rig.conditions import ConditionError, signal_array, signal_unit
    from rig.recorder import read_log

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(e.nodeid.split("[", 1)[1][:-1], e.runs[0]) for e in cases if e.runs]
    if not runs:
        return None
    firsts = {_first_signal(r) for _, r in runs}
    sig = firsts.pop() if len(firsts) == 1 else "|e1|"
    absolute, base_sig = sig.startswith("|"), sig.strip("|")
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5))
    for case, r in runs:
        try:
            tk = read_log(Path(r["metrics"]["log"])).ticks
        except (OSError, KeyError, ValueError):
            continue
        try:
            x = signal_array(tk, base_sig)
        except ConditionError:  # a signal this run's device does not have
            continue
        axes[0].plot(tk["t"], abs(x) if absolute else x, lw=1, label=case)
    limits = {c["limit"] for _, r in runs for c in r.get("checks", [])[:1] if c.get("limit") is not None}
    for lim in limits:
        axes[0].axhline(lim, color="tab:red", ls="--", lw=1)
    axes[0].set_ylabel(f"{sig} ({signal_unit(base_sig)})")
    axes[0].set_xlabel("simulated time (s)")
    if any(not str(line.get_label()).startswith("_") for line in axes[0].get_lines()):
        axes[0].legend(fontsize=7)
    axes[0].grid(alpha=0.3)
    labels = [case for case, _ in runs]
    rm = [r.get("metrics", {}).get("rmse_deg") or [] for _, r in runs]
    n = max((len(v) for v in rm), default=0)  # the joints: each run's record has its device's
    xs = range(len(labels))
    width = 0.8 / max(n, 1)
    for j in range(n):
        axes[1].bar([x - 0.4 + width * (j + 0.5) for x in xs], [v[j] if j < len(v) else 0.0 for v in rm],
                    width, label=f"q{j + 1}")
    axes[1].set_xticks(list(xs), labels, fontsize=7, rotation=15)
    axes[1].set_ylabel("RMSE (deg)")
    axes[1].legend(fontsize=7)
    axes[1].grid(alpha=0.3, axis="y")
    fig.suptitle(f"{name}: {sig} per case (limit dashed) and the tracking RMSE", fontsize=9)
    fig.tight_layout()
    path = base / ("compare_" + re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_")[:100] + ".png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def joints_header(n: int) -> str:
    """``q1 / q2`` (up to three joints), ``q1..q7`` past, ``per joint`` without a run."""
    if n == 0:
        return "per joint"
    return " / ".join(f"q{j + 1}" for j in range(n)) if n <= 3 else f"q1..q{n}"


def _first_signal(run: dict[str, Any]) -> str:
    for c in run.get("checks", []):
        text = c["text"]
        m = re.match(r"\s*(\|?[a-z_0-9]+\|?)", text)
        if c["kind"] in ("max", "min") and m:
            return m.group(1)
    return "|e1|"


def _run_section(i: int, run: dict[str, Any], base: Path) -> list[str]:
    from rig.hil import run_title

    m = run.get("metrics", {})
    c = run.get("config", {})
    title = run_title(run.get("index", i), c) if c else f"Run {i}: {m.get('scenario', '')}"
    out = [f"<h3>{html.escape(title)}</h3><div class='cols'><table class='metrics'>"]
    for k in METRIC_KEYS:
        if k in m:
            out.append(f"<tr><th>{k}</th><td>{_e(m[k])}</td></tr>")
    if c.get("params"):
        params = ", ".join(f"{k}={v:g}" for k, v in c["params"].items())
        out.append(f"<tr><th>params</th><td>{_e(params)}</td></tr>")
    if "log" in m:
        out.append(f"<tr><th>log</th><td>{html.escape(os.path.relpath(m['log'], base))}</td></tr>")
    out.append("</table><table class='link'><tr><th colspan='2'>link</th></tr>")
    for k, v in (m.get("link") or {}).items():
        out.append(f"<tr><th>{html.escape(str(k))}</th><td>{_e(v)}</td></tr>")
    for k, v in (run.get("link_counters") or {}).items():
        out.append(f"<tr><th>{html.escape(k)} (log, last tick)</th><td>{v}</td></tr>")
    pv = m.get("protocol_violations") or {}
    out.append(f"<tr><th>protocol violations</th><td>{pv.get('count', 0)}</td></tr>")
    for rule, n in (pv.get("by_rule") or {}).items():
        out.append(f"<tr><th>&nbsp;&nbsp;{html.escape(str(rule))}</th><td>{n}</td></tr>")
    for first in (pv.get("first") or [])[:5]:
        code = html.escape(json.dumps(first, default=str))
        out.append(f"<tr><td colspan='2'><code>{code}</code></td></tr>")
    for why in m.get("failures") or []:
        out.append(f"<tr><th>the run's verdict</th><td class='failed'>{html.escape(str(why))}</td></tr>")
    out.append("</table></div>")
    checks = run.get("checks", [])
    if checks:
        out.append("<table class='checks'><tr><th></th><th>assertion</th><th>margin</th><th>figure</th></tr>")
        for ch in checks:
            mark = "✔" if ch["passed"] else "✘"
            fig = _img(ch["figure"], base, 300, "fig check-fig") if ch.get("figure") else "–"
            cls = "passed" if ch["passed"] else "failed"
            out.append(f"<tr class='{cls}'><td class='{cls}'>{mark}</td><td>{html.escape(ch['text'])}</td>"
                       f"<td>{html.escape(ch['margin'])}</td><td>{fig}</td></tr>")
        out.append("</table>")
    out.append("<p>" + " ".join(_img(f, base) for f in run.get("figures", [])) + "</p>")
    return out


_STYLE = ("body{font-family:sans-serif;margin:1.5em} table{border-collapse:collapse;margin:0.5em 0}"
          " td,th{border:1px solid #ccc;padding:3px 8px;font-size:88%;vertical-align:top;text-align:left}"
          " td.failed,span.failed,h2.failed{color:#b00} td.passed,span.passed,h2.passed{color:#070}"
          " td.skipped,h2.skipped{color:#777} tr.row.failed{background:#fff0f0}"
          " pre{background:#f6f6f6;padding:8px;white-space:pre-wrap} .cols{display:flex;gap:1em}"
          " section{border-top:2px solid #ddd;margin-top:1.5em}")
#: a real browser counts the figures it could decode (tests/test_report_browser.py reads these)
_SCRIPT = ("<script>window.addEventListener('load',function(){var im=Array.from(document.images);"
           "document.body.setAttribute('data-images',im.length);document.body.setAttribute('data-images-loaded',"
           "im.filter(function(i){return i.complete&&i.naturalWidth>0;}).length);});</script>")


def write_html(path: Path, entries: list[TestEntry], title: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    base = path.parent
    counts = {k: sum(e.outcome == k for e in entries) for k in ("failed", "passed", "skipped")}
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
           f"<style>{_STYLE}</style>{_SCRIPT}</head><body>",
           f"<h1>{html.escape(title)}</h1><p id='counts'>{len(entries)} tests: {counts['failed']} failed, "
           f"{counts['passed']} passed, {counts['skipped']} skipped.</p>"]
    out += _summary(entries)
    out += _comparisons(entries, base)
    for e in _sorted(entries):
        out.append(f"<section id='{e.anchor}' class='test {e.outcome}'>"
                   f"<h2 class='{e.outcome}'>{html.escape(e.nodeid)} — {e.outcome}</h2>")
        if e.message:
            out.append(f"<pre>{html.escape(e.message)}</pre>")
        if e.failure_figure is not None:
            out.append("<h3>The failing signal, around the moment it failed</h3>")
            out.append(_img(e.failure_figure, base, 700, "fig failure-fig"))
        for i, run in enumerate(e.runs, start=1):
            out += _run_section(i, run, base)
        out.append("</section>")
    out.append("</body></html>")
    path.write_text("\n".join(out))
    return path


def report_logs(target: Path) -> tuple[Path, list[str]]:
    """``rig report``: figures for every log under ``target`` (a log or a directory) and an index.

    Returns the index and why each file that is not a run log was left out. A ``target``
    that is itself not a log raises NotALogError (rig/recorder.py)."""
    from rig.figures import write_figures
    from rig.metrics import compute_metrics
    from rig.recorder import NotALogError, open_log

    logs = [target] if target.is_file() else sorted(target.rglob("*.mcap"))
    if not logs:
        raise FileNotFoundError(f"no .mcap log under {target}")
    entries = []
    refused: list[str] = []
    for log in logs:
        try:
            lg = open_log(log)
        except NotALogError as err:
            if target.is_file():
                raise
            refused.append(str(err))
            continue
        rate = float(lg.meta.get("tick_rate_hz", 1000))
        metrics = compute_metrics(lg.ticks, 1.0 / rate) if len(lg) else {}
        metrics.update(scenario=lg.meta.get("scenario", log.parent.name), log=str(log), ticks=len(lg),
                       sim_seconds=len(lg) / rate)
        end = next((e for e in reversed(lg.events) if e.get("event") == "end"), None)
        reason = end.get("reason") if end else "cut short (no end event)"
        figures = write_figures(lg, log.parent, str(metrics["scenario"])) if len(lg) else []
        outcome = "passed" if reason == "completed" else "failed"
        entries.append(TestEntry(str(log), outcome, f"end: {reason}" + ("" if lg.complete else
                                                                        "; the log was cut short"),
                                 [{"metrics": metrics, "figures": [str(f) for f in figures]}]))
    if not entries:
        raise NotALogError(f"no run log under {target}: " + "; ".join(refused[:3]))
    index = (target.parent if target.is_file() else target) / "report.html"
    return write_html(index, entries, title=f"HIL runs in {target}"), refused

