"""``rig campaign report DIR``: the campaign's HTML page, and the safety coverage matrix.

The page shows the pass/fail matrices (fault × onset, and every pair of the
other axes, e.g. gain × gain, as heatmaps), the distribution of each metric
across seeds with its 95 % confidence interval (Student's t over the seeds of
the same parameters), and the worst runs, linked to their logs and to the
figures drawn for them here (rig/figures.py, the same figures as ``rig run``
and the pytest plugin's report).

The worst runs also get a page of their own, ``worst_runs.html``, written by the
pytest plugin's report code (rig/report.py ``write_html``): each run a section with
its configuration, metrics, expectation and figures, as a HIL test's run is shown.

With ``--coverage FILE.md`` it also writes the safety coverage matrix as
Markdown (docs/safety-coverage.md for campaigns/safety_matrix.toml): for
every fault, the requirement expected to catch it, which one did, within
which time, and which faults no requirement catches.
"""

from __future__ import annotations

import contextlib
import html
import itertools
import json
import math
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

from rig.campaign.table import read_table
from rig.errors import RigError

#: the metrics summarised across seeds (those present in the table)
METRICS = ("rmse_deg_1", "rmse_deg_2", "max_err_deg_1", "energy_j_1", "chattering_tv_per_s_1",
           "reaction_ms", "safe_ticks")
WORST = 10
#: the worst runs whose figures are drawn (four PNGs each, a few seconds on a loaded machine)
FIGURES = 3


def _e(v: Any) -> str:
    return html.escape(str(v))


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _key(v: Any) -> Any:
    """Sort key for axis values of mixed types."""
    return (0, v, "") if isinstance(v, int | float) and not isinstance(v, bool) else (1, 0, str(v))


def ci95(values: list[float]) -> tuple[float, float, float]:
    """(mean, half-width of the 95 % confidence interval, sample standard deviation); Student's t."""
    from scipy import stats

    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, float("nan"), float("nan")
    sd = math.sqrt(sum((x - mean) ** 2 for x in values) / (n - 1))
    return mean, float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n), sd


def _colour(frac: float) -> str:
    # red (all fail) .. green (all pass)
    r = round(220 - 120 * frac)
    g = round(120 + 100 * frac)
    return f"rgb({r},{g},120)"


def _matrix(rows: list[dict[str, Any]], a: str, b: str, cell_extra: bool) -> str:
    cells: dict[tuple[Any, Any], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        cells[(r.get(f"p_{a}"), r.get(f"p_{b}"))].append(r)
    av = sorted({k[0] for k in cells}, key=_key)
    bv = sorted({k[1] for k in cells}, key=_key)
    out = [f"<table class='matrix'><tr><th>{_e(a)} \\ {_e(b)}</th>"
           + "".join(f"<th>{_e(_fmt(x))}</th>" for x in bv) + "</tr>"]
    for x in av:
        out.append(f"<tr><th>{_e(_fmt(x))}</th>")
        for y in bv:
            rs = cells.get((x, y), [])
            if not rs:
                out.append("<td></td>")
                continue
            n_pass = sum(r.get("verdict") == "pass" for r in rs)
            text = f"{n_pass}/{len(rs)}"
            if cell_extra:
                caught = sorted({str(r.get("caught_by")) for r in rs})
                react = [r["reaction_ms"] for r in rs if r.get("reaction_ms") is not None]
                text += "<br><small>" + _e(", ".join(caught))
                if react:
                    text += (f" {min(react):.0f}–{max(react):.0f} ms" if len(set(react)) > 1
                             else f" {react[0]:.0f} ms")
                text += "</small>"
            title = "; ".join(sorted({str(r.get("reason")) for r in rs if r.get("reason")}))[:500]
            out.append(f"<td style='background:{_colour(n_pass / len(rs))}' title='{_e(title)}'>{text}</td>")
        out.append("</tr>")
    out.append("</table>")
    return "".join(out)


def _heatmap_png(rows: list[dict[str, Any]], a: str, b: str, metric: str, path: Path) -> Path | None:
    """A matplotlib heatmap of the mean of ``metric`` over two numeric axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    av = sorted({r.get(f"p_{a}") for r in rows}, key=_key)
    bv = sorted({r.get(f"p_{b}") for r in rows}, key=_key)
    grid = np.full((len(av), len(bv)), np.nan)
    acc: dict[tuple[int, int], list[float]] = defaultdict(list)
    for r in rows:
        if r.get(metric) is not None:
            acc[(av.index(r.get(f"p_{a}")), bv.index(r.get(f"p_{b}")))].append(float(r[metric]))
    for (i, j), vs in acc.items():
        grid[i, j] = sum(vs) / len(vs)
    if np.isnan(grid).all():
        return None
    fig, ax = plt.subplots(figsize=(1.2 + 0.7 * len(bv), 1.0 + 0.5 * len(av)))
    im = ax.imshow(grid, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(bv)), [_fmt(x) for x in bv], rotation=45)
    ax.set_yticks(range(len(av)), [_fmt(x) for x in av])
    ax.set_xlabel(b)
    ax.set_ylabel(a)
    fig.colorbar(im, ax=ax, label=f"mean {metric}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _numeric(rows: list[dict[str, Any]], axis: str) -> bool:
    vals = [r.get(f"p_{axis}") for r in rows if r.get(f"p_{axis}") is not None]
    return bool(vals) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)


def distributions(rows: list[dict[str, Any]], axes: list[str]) -> list[dict[str, Any]]:
    """Per set of parameters without the seed: n, mean, CI and sd of each metric over the seeds."""
    others = [a for a in axes if a != "seed"]
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        if r.get("verdict") == "error":
            continue
        groups[tuple(r.get(f"p_{a}") for a in others)].append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple(_key(x) for x in k)):
        rs = groups[key]
        entry: dict[str, Any] = {"params": dict(zip(others, key, strict=True)), "n": len(rs), "metrics": {}}
        for m in METRICS:
            vs = [float(r[m]) for r in rs if r.get(m) is not None]
            if vs:
                mean, half, sd = ci95(vs)
                entry["metrics"][m] = {"n": len(vs), "mean": mean, "ci95": half, "sd": sd,
                                       "min": min(vs), "max": max(vs)}
        out.append(entry)
    return out


def _dist_figure(dist: list[dict[str, Any]], metric: str, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [(", ".join(f"{k}={_fmt(v)}" for k, v in d["params"].items()) or "all", d["metrics"][metric])
           for d in dist if metric in d["metrics"]]
    if not pts:
        return None
    pts = pts[:60]
    fig, ax = plt.subplots(figsize=(8, 0.8 + 0.22 * len(pts)))
    y = list(range(len(pts)))
    ax.errorbar([p[1]["mean"] for p in pts], y, xerr=[0 if math.isnan(p[1]["ci95"]) else p[1]["ci95"]
                                                       for p in pts], fmt="o", ms=3, capsize=2)
    ax.set_yticks(y, [p[0] for p in pts], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel(f"{metric}: mean and 95 % CI over the seeds")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _worst(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rank = {"error": 0, "fail": 1, "interrupted": 2, "pass": 3}

    def key(r: dict[str, Any]) -> tuple[int, float]:
        return rank.get(str(r.get("verdict")), 2), -float(r.get("rmse_deg_1") or 0.0)

    return sorted(rows, key=key)[:WORST]


def _run_figures(r: dict[str, Any]) -> list[Path]:
    from rig.figures import write_figures
    from rig.recorder import read_log

    log = r.get("log")
    if not log or not Path(log).is_file():
        return []
    fig_dir = Path(log).parent / "figures"
    have = sorted(fig_dir.glob("*.png"))
    if have:
        return have
    lg = read_log(Path(log))
    return write_figures(lg, fig_dir, r["id"]) if len(lg) else []


def _run_config(r: dict[str, Any]) -> dict[str, Any]:
    """The run's configuration as the pytest plugin's report shows it (rig/hil.py's ``config``),
    from the scenario the campaign wrote for it; {} when that file is gone."""
    import tomllib

    log = r.get("log")
    path = Path(log).parent / "scenario.toml" if log else None
    try:
        data = tomllib.loads(path.read_text()) if path is not None else {}
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    scn, ctl = data.get("scenario", {}), data.get("controller", {})
    if not isinstance(scn.get("duration"), (int, float)):
        return {}
    return {"scenario": scn.get("name"), "controller": ctl.get("name", "PID"),
            "preset": ctl.get("preset", "tuned"), "params": dict(ctl.get("params", {})),
            "seed": scn.get("seed", 0), "duration_s": scn.get("duration"),
            "faults": [f.get("spec", "?") for f in data.get("faults", [])],
            "patient": "; ".join(str(f.get("type")) for f in data.get("fixtures", [])
                                 if str(f.get("type", "")).startswith("patient"))}


def _per_joint(r: dict[str, Any], name: str) -> list[Any] | None:
    vals = []
    j = 1
    while f"{name}_{j}" in r:
        vals.append(r[f"{name}_{j}"])
        j += 1
    return vals or None


def _expect_check(r: dict[str, Any]) -> dict[str, Any] | None:
    """The run's expectation as a check of the plugin's report (rig/hil.py ``Check``)."""
    exp = r.get("expect")
    if not exp or exp == "none":
        return None
    react, dl = r.get("reaction_ms"), r.get("deadline_ms")
    ok = r.get("verdict") == "pass"
    if exp == "rig":
        text, margin = "the rig reports the stopped firmware", "reported" if ok else str(r.get("end"))
    else:
        within = f" within {_fmt(dl)} ms" if dl is not None else ""
        text = f"{exp} puts the firmware in the safe state{within}"
        margin = ("no reaction" if react is None else
                  f"{_fmt(react)} ms of {_fmt(dl)} ms, by {r.get('caught_by') or '?'}")
    return {"kind": "expect", "text": text, "passed": ok, "value": react, "limit": dl, "unit": "ms",
            "margin": margin, "t": r.get("onset_s"), "figure": None, "run": 0}


def write_worst_runs(out_dir: Path, worst: list[dict[str, Any]], figures: int, title: str) -> Path:
    """``out_dir/worst_runs.html``: the worst runs through the pytest plugin's report code."""
    from rig.report import TestEntry, write_html

    entries = []
    for i, r in enumerate(worst):
        verdict = str(r.get("verdict"))
        metrics: dict[str, Any] = {k: v for k, v in (
            ("rmse_deg", _per_joint(r, "rmse_deg")), ("max_err_deg", _per_joint(r, "max_err_deg")),
            ("energy_j", _per_joint(r, "energy_j")),
            ("chattering_tv_per_s", _per_joint(r, "chattering_tv_per_s")),
            ("safe_ticks", r.get("safe_ticks")), ("ticks", r.get("ticks")), ("sim_seconds", r.get("sim_s")),
            ("firmware_exit_text", r.get("firmware_exit")), ("error", r.get("error"))) if v is not None}
        if r.get("log"):
            metrics["log"] = r["log"]
        reason = r.get("reason") or ""
        metrics["failures"] = [w for w in reason.split("; ") if w]
        check = _expect_check(r)
        run = {"index": i + 1, "config": _run_config(r), "metrics": metrics,
               "figures": [str(f) for f in _run_figures(r)] if i < figures else [],
               "checks": [check] if check else []}
        outcome = {"pass": "passed", "fail": "failed"}.get(verdict, "error")
        entries.append(TestEntry(nodeid=f"{r['id']} {r.get('params', '')}", outcome=outcome,
                                 message=reason, runs=[run], duration=r.get("wall_s")))
    return write_html(out_dir / "worst_runs.html", entries, f"{title}: the worst {len(worst)} runs")


def coverage(rows: list[dict[str, Any]], manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """Per fault: expected, caught by (with counts), reaction range, deadline, runs within it, passes."""
    exps = manifest.get("expectations", {})
    by: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        if r.get("p_fault") is not None:
            by[str(r["p_fault"])].append(r)
    order = list(dict.fromkeys(str(r["p_fault"]) for r in rows if r.get("p_fault") is not None))
    out = []
    for f in order:
        rs = by[f]
        e = next((exps.get(r["id"]) for r in rs if exps.get(r["id"])), None)
        caught: dict[str, int] = defaultdict(int)
        for r in rs:
            caught[str(r.get("caught_by") or "error")] += 1
        react = [float(r["reaction_ms"]) for r in rs if r.get("reaction_ms") is not None]
        dl = [float(r["deadline_ms"]) for r in rs if r.get("deadline_ms") is not None]
        within = sum(1 for r in rs if r.get("deadline_ms") is not None and r.get("reaction_ms") is not None
                     and r["reaction_ms"] <= r["deadline_ms"])
        out.append({
            "fault": f, "expect": (" or ".join(e["srs"]) if e and e["srs"] else "none") if e else "–",
            "note": (e or {}).get("note", ""), "caught": dict(caught), "runs": len(rs),
            "reaction_ms": (min(react), max(react)) if react else None,
            "deadline_ms": max(dl) if dl else None, "within": within if dl else None,
            "passed": sum(r.get("verdict") == "pass" for r in rs),
            # no requirement caught it in any run (the rig's own report of a stopped firmware is no SR)
            "uncaught": all(str(r.get("caught_by")) in ("none", "rig", "error") for r in rs),
        })
    return out


def _within(c: dict[str, Any]) -> str:
    return "–" if c["within"] is None else f"{c['within']}/{c['runs']}"


def _caught_text(c: dict[str, int], runs: int) -> str:
    ranked = sorted(c.items(), key=lambda kv: -kv[1])
    return ", ".join(k if n == runs else f"{k} ({n}/{runs})" for k, n in ranked)


def write_coverage_md(cov: list[dict[str, Any]], manifest: dict[str, Any], rows: list[dict[str, Any]],
                      path: Path, out_dir: Path) -> Path:
    seeds = sorted({r.get("p_seed") for r in rows if r.get("p_seed") is not None}, key=_key)
    onsets = sorted({r.get("p_onset") for r in rows if r.get("p_onset") is not None}, key=_key)
    n_pass = sum(r.get("verdict") == "pass" for r in rows)
    camp_file = manifest.get("file", "")
    with contextlib.suppress(ValueError):
        camp_file = os.path.relpath(camp_file, Path.cwd())
    sample = manifest.get("sample")
    doc_name = f"docs/{path.name}" if path.parent.name == "docs" else path.name
    lines = [
        "# Safety coverage: which fault each requirement catches",
        "",
        "Generated by `rig campaign report` — do not edit by hand. The command:",
        "",
        "```sh",
        f"rig campaign {camp_file} --out runs/safety_matrix"
        + (f" --sample {sample['n']} --seed {sample['seed']}" if sample else ""),
        f"rig campaign report runs/safety_matrix --coverage {doc_name}",
        "```",
        "",
        f"Every fault kind of docs/scenarios.md, injected at {len(onsets)} onsets over the default therapy",
        f"({', '.join(_fmt(o) + ' s' for o in onsets)}) with {len(seeds)} seeds "
        f"({', '.join(str(s) for s in seeds)}): {len(rows)} closed-loop lockstep runs",
        f"on the `{manifest.get('firmware', '?')}` tier (docs/tiers.md), {n_pass} of them as expected. "
        "The reaction is timed",
        "from the fault's onset to the first tick whose command in force is the safe state (as in",
        "docs/safety.md); *caught by* names the requirements whose fault bits that safe state carries",
        "(firmware/core/fw.h), over all onsets and seeds. *Expected* is the requirement whose detection",
        "covers the fault by its definition (docs/safety.md), written in the campaign file before the runs;",
        "a fault no requirement is meant to see says *none*, and whatever caught it then is a finding.",
        "",
        "| fault | expected | caught by | reaction (ms) | deadline (ms) | within it | as expected |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in cov:
        react = "–" if c["reaction_ms"] is None else (
            f"{c['reaction_ms'][0]:.0f}" if c["reaction_ms"][0] == c["reaction_ms"][1]
            else f"{c['reaction_ms'][0]:.0f}–{c['reaction_ms'][1]:.0f}")
        lines.append(f"| `{c['fault']}` | {c['expect']} | {_caught_text(c['caught'], c['runs'])} | {react} | "
                     f"{_fmt(c['deadline_ms'])} | {_within(c)} | "
                     f"{c['passed']}/{c['runs']}{'' if c['passed'] == c['runs'] else ' **no**'} |")
    uncaught = [c for c in cov if c["uncaught"]]
    lines += ["", "## Findings: faults no requirement catches", ""]
    if uncaught:
        lines.append("No requirement brings the firmware to the safe state under these faults, in any run; "
                     "each is a gap to judge against the hazard analysis, not a failure of the campaign:")
        lines.append("")
        lines += [f"- `{c['fault']}`" + (" (the rig reports it)" if "rig" in c["caught"] else "")
                  + (f" — {c['note']}" if c["note"] else "") for c in uncaught]
    else:
        lines.append("None: every fault reached the safe state in every run.")
    partly = [c for c in cov if not c["uncaught"] and c["expect"] != "none"
              and ("none" in c["caught"] or "rig" in c["caught"])]
    if partly:
        lines += ["", "Caught in some runs only (the onset or the seed decides):", ""]
        lines += [f"- `{c['fault']}`: {_caught_text(c['caught'], c['runs'])}" for c in partly]
    surprises = [c for c in cov if c["expect"] == "none" and not c["uncaught"]]
    if surprises:
        lines += ["", "Caught, in some runs or all, although no requirement is meant to see them: a "
                  "requirement", "meant for another hazard saw the fault's consequence:", ""]
        lines += [f"- `{c['fault']}`: {_caught_text(c['caught'], c['runs'])}" for c in surprises]
    failed = [c for c in cov if c["passed"] < c["runs"]]
    if failed:
        lines += ["", "## Not as expected", ""]
        for c in failed:
            reasons = sorted({str(r.get("reason")) for r in rows
                              if str(r.get("p_fault")) == c["fault"] and r.get("verdict") != "pass"})
            lines.append(f"- `{c['fault']}` ({c['runs'] - c['passed']} of {c['runs']} runs): "
                         + "; ".join(x[:300] for x in reasons[:3]))
    notes = [c for c in cov if c["note"] and not c["uncaught"]]
    if notes:
        lines += ["", "## Notes on the expectations", ""]
        lines += [f"- `{c['fault']}`: {c['note']}." for c in notes]
    lines.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


def write_report(out_dir: Path, coverage_md: Path | None = None,
                 figures: int = FIGURES) -> tuple[Path, Path | None]:
    """Write ``out_dir/report.html`` (and the coverage Markdown); returns their paths.

    The ``figures`` worst runs get their figures drawn (rig/figures.py), the others a link to the log."""
    if not out_dir.is_dir():
        raise RigError(f"{out_dir}: no such campaign folder")
    rows = read_table(out_dir)
    if not rows:
        raise RigError(f"{out_dir}: no results table (results.parquet); run "
                       f"`rig campaign FILE --out {out_dir}`")
    mpath = out_dir / "campaign.json"
    manifest: dict[str, Any] = json.loads(mpath.read_text()) if mpath.is_file() else {}
    axes = [a for a in manifest.get("axes", []) if any(f"p_{a}" in r for r in rows)] or sorted(
        {k[2:] for r in rows for k in r if k.startswith("p_")})
    name = str(manifest.get("name", out_dir.name))
    counts: dict[str, int] = defaultdict(int)
    for r in rows:
        counts[str(r.get("verdict"))] += 1
    fig_dir = out_dir / "report_figures"
    css = ("body{font-family:sans-serif;margin:2em} table{border-collapse:collapse;margin:0.5em 0}"
           " td,th{border:1px solid #ccc;padding:3px 8px;font-size:85%;text-align:center}"
           " .fail,.error{color:#b00} .pass{color:#070} small{color:#333}")
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{_e(name)}</title><style>{css}</style>"
           "</head><body>", f"<h1>Campaign {_e(name)}</h1>",
           f"<p>{_e(manifest.get('description', ''))}</p>",
           f"<p>{len(rows)} runs on the <code>{_e(manifest.get('firmware', '?'))}</code> tier: "
           + ", ".join(f"{n} {_e(k)}" for k, n in sorted(counts.items()))
           + f". Axes: {_e(', '.join(axes))}. Table: <a href='results.parquet'>results.parquet</a>.</p>"]

    # pass/fail matrices
    out.append("<h2>Pass/fail matrices</h2><p>Each cell: runs as expected / runs (over the other axes); "
               "green all pass, red none. Hover a cell for the reasons.</p>")
    cross = [a for a in axes if a != "seed"]
    if "fault" in cross and "onset" in cross:
        out.append("<h3>fault × onset</h3>" + _matrix(rows, "fault", "onset", True))
        cross = [a for a in cross if a not in ("fault", "onset")]
    for a, b in itertools.combinations(cross, 2):
        out.append(f"<h3>{_e(a)} × {_e(b)}</h3>" + _matrix(rows, a, b, False))
        if _numeric(rows, a) and _numeric(rows, b):
            png = _heatmap_png(rows, a, b, "rmse_deg_1", fig_dir / f"heatmap_{a}_{b}.png")
            if png is not None:
                rel = os.path.relpath(png, out_dir)
                out.append(f"<p><img src='{_e(rel)}'></p>")
    if len(cross) == 1:
        other = "seed" if "seed" in axes else cross[0]
        out.append(f"<h3>{_e(cross[0])}</h3>" + _matrix(rows, cross[0], other,
                                                         False))

    # coverage
    cov = coverage(rows, manifest) if any(r.get("p_fault") is not None for r in rows) else []
    if cov:
        out.append("<h2>Safety coverage</h2><table><tr><th>fault</th><th>expected</th><th>caught by</th>"
                   "<th>reaction (ms)</th><th>deadline (ms)</th><th>as expected</th></tr>")
        for c in cov:
            rm = c["reaction_ms"]
            react = "–" if rm is None else f"{rm[0]:.0f}–{rm[1]:.0f}"
            cls = "pass" if c["passed"] == c["runs"] else "fail"
            out.append(f"<tr><td>{_e(c['fault'])}</td><td>{_e(c['expect'])}</td>"
                       f"<td>{_e(_caught_text(c['caught'], c['runs']))}</td><td>{react}</td>"
                       f"<td>{_e(_fmt(c['deadline_ms']))}</td>"
                       f"<td class='{cls}'>{c['passed']}/{c['runs']}</td></tr>")
        out.append("</table>")
        unc = [c["fault"] for c in cov if c["uncaught"]]
        out.append(f"<p>Faults no requirement catches (findings): {_e(', '.join(unc) or 'none')}.</p>")

    # distributions across seeds
    dist = distributions(rows, axes)
    if "seed" in axes:
        out.append("<h2>Metrics across seeds</h2><p>Mean ± half-width of the 95 % confidence interval "
                   "(Student's t over the seeds), [min, max].</p>")
        shown = [m for m in METRICS if any(m in d["metrics"] for d in dist)]
        for m in ("rmse_deg_1", "reaction_ms"):
            png = _dist_figure(dist, m, fig_dir / f"dist_{m}.png")
            if png is not None:
                out.append(f"<p><img src='{_e(os.path.relpath(png, out_dir))}'></p>")
        out.append("<table><tr>" + "".join(f"<th>{_e(a)}</th>" for a in axes if a != "seed")
                   + "<th>seeds</th>" + "".join(f"<th>{_e(m)}</th>" for m in shown) + "</tr>")
        for d in dist:
            out.append("<tr>" + "".join(f"<td>{_e(_fmt(v))}</td>" for v in d["params"].values())
                       + f"<td>{d['n']}</td>")
            for m in shown:
                s = d["metrics"].get(m)
                out.append("<td></td>" if s is None else
                           f"<td>{s['mean']:.4g} ± {_fmt(s['ci95'])}<br><small>[{s['min']:.4g}, "
                           f"{s['max']:.4g}]</small></td>")
            out.append("</tr>")
        out.append("</table>")

    # the worst runs
    out.append(f"<h2>The worst {min(WORST, len(rows))} runs</h2><p>Errors, then failures, then the largest "
               "RMSE of q1.</p><table><tr><th>id</th><th>verdict</th><th>parameters</th>"
               "<th>rmse q1 (deg)</th>"
               "<th>reason</th><th>log and figures</th></tr>")
    worst = _worst(rows)
    from rig.report import TestEntry

    for i, r in enumerate(worst):
        links = []
        if r.get("log") and Path(r["log"]).is_file():
            links.append(f"<a href='{_e(os.path.relpath(r['log'], out_dir))}'>run.mcap</a>")
        for f in _run_figures(r) if i < figures else []:
            links.append(f"<a href='{_e(os.path.relpath(f, out_dir))}'>{_e(f.stem)}</a>")
        anchor = TestEntry(nodeid=f"{r['id']} {r.get('params', '')}", outcome="").anchor
        out.append(f"<tr><td><a href='worst_runs.html#{_e(anchor)}'>{_e(r['id'])}</a></td>"
                   f"<td class='{_e(r.get('verdict'))}'>{_e(r.get('verdict'))}</td>"
                   f"<td>{_e(r.get('params'))}</td><td>{_e(_fmt(r.get('rmse_deg_1')))}</td>"
                   f"<td style='text-align:left'>{_e(r.get('reason') or '')}</td>"
                   f"<td>{' '.join(links)}</td></tr>")
    out.append("</table><p>Each run in full (configuration, metrics, expectation, figures), as the "
               "pytest plugin's report shows a test's run: <a href='worst_runs.html'>worst_runs.html</a>.</p>"
               "</body></html>")
    write_worst_runs(out_dir, worst, figures, name)
    path = out_dir / "report.html"
    path.write_text("\n".join(out))
    cov_path = write_coverage_md(cov, manifest, rows, coverage_md, out_dir) if coverage_md and cov else None
    if coverage_md and not cov:
        raise RigError(f"{out_dir}: --coverage needs a campaign with a fault axis")
    return path, cov_path
