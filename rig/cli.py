"""Command line: ``rig run | check | list | bench``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from firmware_link import LinkError
from rig.errors import RigError
from rig.faults import Fault, FaultError
from rig.scenario import (
    DEFAULT_SCENARIO,
    Scenario,
    apply_overrides,
    check_fault,
    check_link_url,
    list_scenarios,
    load_scenario,
)
from virtual_device import ProfileError, device_spec, load_profile

log = logging.getLogger("rig")


def _progress_printer(stream: Any) -> Any:
    tty = stream.isatty()
    state = {"last": -1}

    def show(k: int, n: int) -> None:
        pct = 100 * k // max(n, 1)
        if tty:
            stream.write(f"\r  running: {k / 1000:7.1f} s of {n / 1000:.1f} s simulated ({pct:3d} %)")
            if k >= n:
                stream.write("\n")
            stream.flush()
        elif pct // 25 != state["last"]:
            state["last"] = pct // 25
            stream.write(f"  running: {pct} %\n")
            stream.flush()

    return show


def _fmt_pair(v: list[float] | None, fmt: str = "{:.3f}") -> str:
    return " / ".join(fmt.format(x) for x in v) if v else "-"


def cmd_run(args: argparse.Namespace) -> int:
    from rig.loop import own_out_dir, terminate_on_signals

    with terminate_on_signals():
        # one validation for every door: the flags go through the file's own rules
        sc = apply_overrides(load_scenario(args.scenario, profile=args.profile), seed=args.seed,
                             duration=args.duration,
                             profile=args.profile)
        check_link_url(args.link)
        out = Path(args.out) if args.out else Path("runs") / sc.name
        prof = load_profile(sc.profile)
        faults = [check_fault(f"--fault {i + 1}", f, rate=sc.tick_rate_hz, n_joints=len(prof.joints),
                              device=device_spec(prof))
                  for i, f in enumerate(args.fault)]
        with own_out_dir(out):
            return _run(args, sc, out, faults)


def _run(args: argparse.Namespace, sc: Scenario, out: Path, faults: list[Fault]) -> int:
    from rig.figures import write_figures
    from rig.loop import Run
    from rig.recorder import read_log

    err = sys.stderr
    if not args.json:
        err.write(f"rig: {sc.name} — {sc.description}\n  {sc.duration:g} s, seed {sc.seed}, "
                  f"link {_link_shown(args.firmware, args.link)}, firmware {args.firmware or 'native'}\n")
    run = Run(sc, out, firmware=args.firmware, link=args.link, gui=args.gui, faults=faults,
              on_progress=None if args.json else _progress_printer(err), mode=args.mode,
              rt_priority=args.rt_priority)
    res = run.execute()
    figures: list[str] = []
    if res.log.exists() and not args.no_figures:
        try:
            lg = read_log(res.log)
            if len(lg):
                figures = [str(p) for p in write_figures(lg, out, sc.name)]
            if run.rt_stats is not None and len(run.rt_stats.lateness_ns):
                from rig.figures import write_realtime_figure

                fig = write_realtime_figure(run.rt_stats.lateness_ns, out / "realtime.png", sc.name)
                figures.append(str(fig))
        except OSError as e:  # a full disk: the run's verdict still stands
            err.write(f"rig: warning: figures not written: {e.strerror or e}\n")
    d = res.as_dict()
    d["figures"] = figures
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        _summary(d)
    if res.error:
        err.write(f"rig: error: {res.error}\n")
        if res.interrupted:
            return 128 + res.terminated_by if res.terminated_by else 130
    for why in res.failures:
        if why != res.error:
            err.write(f"rig: FAIL: {why}\n")
    return 0 if res.passed else 1


def _joints(n: int) -> str:
    return f"{n} joint{'s' if n != 1 else ''}"


def _summary(d: dict[str, Any]) -> None:
    from rig.report import joints_header

    link = d["link"]
    rtt = link.get("rtt_us") or {}
    qs = joints_header(len(d.get("rmse_deg") or []))
    rows = [
        ("scenario", d["scenario"]),
        ("ticks", f"{d['ticks']} of {d.get('ticks_asked', d['ticks'])} ({d['sim_seconds']:.1f} s simulated)"),
        ("wall time", f"{d['wall_seconds']:.2f} s ({d['real_time_factor'] or 0:.1f}x real time)"),
        (f"RMSE {qs}", f"{_fmt_pair(d.get('rmse_deg'))} deg"),
        (f"max |e| {qs}", f"{_fmt_pair(d.get('max_err_deg'))} deg"),
        (f"energy {qs}", f"{_fmt_pair(d.get('energy_j'))} J"),
        ("chattering TV", f"{_fmt_pair(d.get('chattering_tv_per_s'), '{:.2f}')} /s"),
        ("safe-state ticks", str(d.get("safe_ticks", "-"))),
        ("link frames tx/rx", f"{link.get('tx_frames', 0)} / {link.get('rx_frames', 0)}"),
        ("link bad frames", f"{link.get('bad_frames', 0)} (CRC {link.get('crc_errors', 0)}"
                            f"{_wrong_lengths(link)}), drops {link.get('drops', 0)}"),
        ("round trip", f"p50 {rtt.get('p50', 0):.0f} us, p99 {rtt.get('p99', 0):.0f} us" if rtt else "-"),
        *([("real time", _rt_line(d["realtime"]))] if d.get("realtime") else []),
        ("firmware", f"{d['firmware_version'] or '?'}, {d['firmware_exit_text']}"),
        ("faults", ", ".join(f["spec"] + ("" if f.get("applied", True) else " (NOT APPLIED)")
                             for f in d.get("faults", [])) or "none"),
        ("protocol violations", _violations_line(d.get("protocol_violations") or {})),
        ("pass", "yes" if d["passed"] else "NO (" + _count(len(d.get("failures", [])), "reason") + " below)"),
        ("log", d["log"]),
    ]
    if d.get("figures"):
        rows.append(("figures", ", ".join(Path(f).name for f in d["figures"])))
    w = max(len(k) for k, _ in rows)
    print("\n".join(f"  {k:<{w}}  {v}" for k, v in rows))


def _link_shown(firmware: str | None, url: str) -> str:
    """The link the run will open, not only the one asked for: ``pty`` is ``dgram`` for the QEMU
    datagram build and ``inproc`` for the in-process core (a refused pair is reported by the run)."""
    from rig.processes import firmware_link_url

    if firmware == "inproc":
        return "inproc (frames in process)"
    try:
        return firmware_link_url(firmware, url)
    except Exception:  # the run itself names what is wrong with the pair
        return url


def _wrong_lengths(link: dict[str, Any]) -> str:
    """'; wrong length: COMMAND x3' for the messages that arrived with the wrong length."""
    by_id = link.get("length_errors_by_id") or {}
    if not by_id:
        return ""
    from firmware_link import load_catalogue

    cat = load_catalogue()
    names = {c.frame_id: n for n, c in cat.by_name.items()}
    parts = []
    for mid, n in by_id.items():
        name = names.get(int(mid, 16), f"id {mid}")
        want = f", the catalogue says {cat[name].length} bytes" if name in cat.by_name else ""
        parts.append(f"{name} x{n}{want}")
    return "; wrong length: " + ", ".join(parts)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _violations_line(v: dict[str, Any]) -> str:
    if not v.get("count"):
        return "none"
    rules = ", ".join(f"{r} x{n}" for r, n in v["by_rule"].items())
    first = v["first"][0]
    return f"{v['count']} ({rules}); first at tick {first['tick']}: {first['detail']}"


def _rt_line(rt: dict[str, Any]) -> str:
    return (f"lateness p50 {rt['lateness_us_p50']:.0f} / p99 {rt['lateness_us_p99']:.0f} / p99.9 "
            f"{rt['lateness_us_p999']:.0f} / max {rt['lateness_us_max']:.0f} us; misses {rt['misses']} of "
            f"{rt['owed']}; overruns {rt['overruns']}; {rt['scheduler']}")


def cmd_check(args: argparse.Namespace) -> int:
    for path in args.scenarios:
        sc = load_scenario(path)
        print(f"{sc.path}: ok ({sc.name}: {sc.duration:g} s, {len(sc.waypoints)} waypoints, "
              f"{len(sc.fixtures)} fixtures)")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from virtual_device.profile import ProfileError, list_profiles

    rows = list_scenarios(Path(args.dir)) if args.dir else list_scenarios()
    w = max((len(n) for n, _ in rows), default=0)
    print("Scenarios (rig run NAME):")
    for name, desc in rows:
        print(f"  {_printable(name):<{w}}  {_printable(desc)}")
    print("\nDevices (virtual_device/profiles/; a scenario names one in scenario.profile):")
    devices: list[tuple[str, str]] = []
    for prof in list_profiles():
        try:
            what = ("runs in the loop" if prof.status == "loop"
                    else "model only (simulated, not yet run by the loop)")
            devices.append((prof.path.stem, f"{prof.name}: {_joints(len(prof.joints))}; {what}"))
        except ProfileError as err:
            devices.append((prof.path.stem, f"INVALID: {err}"))
    w = max((len(n) for n, _ in devices), default=0)
    for name, desc in devices:
        print(f"  {name:<{w}}  {desc}")
    return 0


def _printable(text: str) -> str:
    """A file name for the terminal: control characters escaped (a name may carry an escape
    sequence; descriptions are refused at load if they do)."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def cmd_bench(args: argparse.Namespace) -> int:
    from rig.bench import run_bench

    res = run_bench(seconds=args.seconds, firmware=args.firmware, realtime_seconds=args.realtime_seconds,
                    rss_minutes=args.rss_minutes, doc=None if args.no_doc else Path(args.doc),
                    campaign=args.campaign, realtime_fifo=not args.no_fifo)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        from rig.bench import format_bench
        print(format_bench(res))
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from rig.reproduce import DOC, as_json, failed_assertions, reproduce

    rows, claims = reproduce(Path(args.out), Path(args.doc) if args.doc else DOC, firmware=args.firmware,
                             only=args.cases, progress=not args.json, link=args.link)
    bad = failed_assertions(claims)
    if args.json:
        print(json.dumps(as_json(rows, claims), indent=2))
    else:
        print(f"wrote {args.doc or DOC} ({len(rows)} cases; logs in {args.out})")
        for c in bad:
            print(f"asserted claim does not hold: {c.section}: {c.text} ({c.numbers})")
    return 1 if bad else 0


def cmd_verify_safety(args: argparse.Namespace) -> int:
    from rig.safety import (
        DOC,
        EXO_DEVICE,
        as_json,
        format_table,
        not_applicable,
        requirements_for,
        verify,
        write_document,
    )

    try:
        requirements_for(args.device)
    except ValueError as err:
        raise RigError(str(err)) from err
    if args.device == EXO_DEVICE:
        # one device: its requirements, its rows, nothing written
        results = verify(Path(args.out), seed=args.seed, firmware=args.firmware, only=args.sr,
                         progress=not args.json, link=args.link, device=args.device)
        na = not_applicable(args.device)
        print(json.dumps(as_json(results, na), indent=2) if args.json else format_table(results, na))
        return 0 if all(r["passed"] for r in results) else 1
    results = verify(Path(args.out), seed=args.seed, firmware=args.firmware, only=args.sr,
                     progress=not args.json, link=args.link)
    exo: list[dict[str, Any]] | None = None
    if args.sr is None and args.link == "pty":
        # the document covers both devices: the exoskeleton on its own build (--exo-firmware)
        exo = verify(Path(args.out) / EXO_DEVICE, seed=args.seed, firmware=args.exo_firmware,
                     progress=not args.json, device=EXO_DEVICE)
        write_document(results, Path(args.doc) if args.doc else DOC, seed=args.seed, exo_results=exo)
    if args.json:
        out = as_json(results)
        if exo is not None:
            out[EXO_DEVICE] = as_json(exo, not_applicable(EXO_DEVICE))
        print(json.dumps(out, indent=2))
    else:
        print(format_table(results))
        if exo is not None:
            print(f"\n{EXO_DEVICE}:\n{format_table(exo, not_applicable(EXO_DEVICE))}")
    return 0 if all(r["passed"] for r in results + (exo or [])) else 1


def cmd_conform(args: argparse.Namespace) -> int:
    from rig.conform import conform, format_rows

    report = conform(args.firmware, args.link, only=args.only,
                     closed_loop=Path(args.closed_loop) if args.closed_loop else None, profile=args.profile)
    print(json.dumps(report, indent=2) if args.json else format_rows(report))
    return 0 if report["passed"] else 1


def cmd_report(args: argparse.Namespace) -> int:
    from rig.report import report_logs

    target = Path(args.target)
    if not target.exists():
        raise RigError(f"{target}: no such log or directory")
    try:
        path, refused = report_logs(target)
    except FileNotFoundError as err:
        raise RigError(str(err)) from None
    for why in refused:
        print(f"rig: skipped {why}", file=sys.stderr)
    print(f"wrote {path}")
    return 1 if refused else 0


def cmd_estimate(args: argparse.Namespace) -> int:
    from rig.recorder import NotALogError, open_log
    from rig.validate_estimator import estimate_log_summary

    log = Path(args.log)
    if not log.is_file():
        raise RigError(f"{log}: no such log")
    if not len(open_log(log)):
        raise NotALogError(f"{log}: the log holds no tick; nothing to estimate")
    out = estimate_log_summary(log)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{out['log']}: {out['ticks']} ticks; estimates written beside it (.estimates.npz)")
        from rig.report import joints_header

        for name, per_joint in out["estimators"].items():
            rmse = " / ".join(f"{j['rmse_nm'] * 1e3:7.2f}" for j in per_joint)
            worst = " / ".join(f"{j['max_err_nm'] * 1e3:.1f}" for j in per_joint)
            print(f"  {name:<10} RMSE {joints_header(len(per_joint))} {rmse} mN.m, max error {worst} mN.m")
    return 0


def cmd_validate_estimator(args: argparse.Namespace) -> int:
    from rig.validate_estimator import DOC, validate

    try:
        rows, met, floor = validate(Path(args.out), Path(args.doc) if args.doc else DOC,
                                    firmware=args.firmware, seeds=args.seeds, only=args.case,
                                    progress=not args.json)
    except ValueError as err:
        raise RigError(str(err)) from None
    if args.json:
        print(json.dumps({"cases": rows, "goals": [g.__dict__ for g in met],
                          "smallest_torque_3sigma_nm": floor}, indent=2))
    else:
        for r in rows:
            print(f"{r['name']:<18} {r['estimator']:<10} SAFE {100 * r['safe_fraction']:5.1f} %  "
                  f"RMSE {r['rmse_nm'] * 1e3:7.2f} mN.m ({_pct(r['rmse_pct'])}), "
                  f"max {r['max_err_nm'] * 1e3:6.1f} mN.m"
                  + (f", ANEES {r['anees']:.2f}, ANIS {r['anis']:.3f}" if r["anees"] is not None else ""))
        for g in met:
            print(f"  {'met    ' if g.met else 'NOT MET'}  {g.name}: {g.detail}")
    failed = [g for g in met if not g.met]
    if failed:
        sys.stderr.write(f"rig: {len(failed)} of {len(met)} estimator goals not met (docs/estimator.md)\n")
        return 1
    return 0


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f} %"


# -- rig campaign (docs/campaigns.md) ------------------------------------------------------------------

def cmd_campaign(args: argparse.Namespace) -> int:
    if args.target[0] == "report":
        if len(args.target) != 2:
            raise RigError("usage: rig campaign report DIR [--coverage FILE.md]")
        from rig.campaign.report import write_report

        html_path, coverage = write_report(Path(args.target[1]),
                                           Path(args.coverage) if args.coverage else None)
        print(f"wrote {html_path}" + (f" and {coverage}" if coverage else ""))
        return 0
    if len(args.target) != 1:
        raise RigError(f"rig campaign takes one campaign file, got {' '.join(args.target)} "
                       "(or: rig campaign report DIR)")
    from rig.campaign import load_campaign, run_campaign

    if args.workers is not None and args.workers < 1:
        raise RigError(f"--workers must be >= 1, got {args.workers}")
    if args.seed is not None and args.sample is None:
        raise RigError("--seed chooses the sample: give --sample N with it")
    if args.seed is not None and args.seed < 0:
        raise RigError(f"--seed: expected an integer >= 0 (it seeds the sample), got {args.seed}")
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise RigError(f"--out {args.out}: it is a file, not a folder")
    camp = load_campaign(args.target[0])
    out = Path(args.out) if args.out else Path("runs") / "campaigns" / camp.name
    res = run_campaign(camp, out, workers=args.workers, cluster=args.cluster, resume=args.resume,
                       sample=args.sample, sample_seed=args.seed or 0, firmware=args.firmware,
                       csv=args.csv, progress=sys.stderr)
    c = res.counts
    print(f"{camp.name}: {len(res.rows)} runs in the table ({res.ran} run now, {res.skipped} already there): "
          f"{c.get('pass', 0)} passed, {c.get('fail', 0)} failed, {c.get('error', 0)} errors; "
          f"{res.wall_s:.1f} s; {res.table}" + (f" and {res.table.with_suffix('.csv')}" if args.csv else ""))
    if res.interrupted:
        return 130
    return 0 if c.get("fail", 0) == 0 and c.get("error", 0) == 0 else 1


def _add_campaign_parser(sub: Any) -> None:
    cp = sub.add_parser("campaign", help="fault matrices, sweeps and Monte-Carlo runs from a campaign file; "
                        "`rig campaign report DIR` for its HTML page")
    cp.add_argument("target", nargs="+", metavar="FILE.toml | report DIR",
                    help="a campaign file (docs/campaigns.md), or `report` and a campaign's output folder")
    cp.add_argument("--workers", type=int, default=None,
                    help="local worker processes, or LocalCluster workers (default: the CPUs this process "
                         "may use)")
    cp.add_argument("--cluster", default=None,
                    help="run on Dask distributed: tcp://SCHEDULER:8786, or 'local' for a LocalCluster")
    cp.add_argument("--out", default=None, help="output folder (default runs/campaigns/<name>)")
    cp.add_argument("--resume", action="store_true", help="skip the runs already in the folder's table")
    cp.add_argument("--sample", type=int, default=None, metavar="N", help="run a seeded sample of N runs")
    cp.add_argument("--seed", type=int, default=None, metavar="S", help="the sample's seed (default 0)")
    cp.add_argument("--firmware", default="inproc",
                    help="the tier: 'inproc' (default, docs/tiers.md), 'native', 'native-asan', "
                         "'qemu' (the ARM binary under QEMU, docs/qemu.md) or a binary")
    cp.add_argument("--csv", action="store_true", help="also write results.csv")
    cp.add_argument("--coverage", default=None, metavar="FILE.md",
                    help="report: also write the safety coverage matrix as Markdown "
                         "(docs/safety-coverage.md)")
    cp.set_defaults(func=cmd_campaign)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rig",
                                 description="Hardware-in-the-loop rig for the orthosis firmware.")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scenario closed-loop against the firmware")
    r.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                   help="scenario file or name (default: lateral_bending)")
    r.add_argument("--firmware", default=None,
                   help="'native' (default; built if missing or stale), 'native-asan', 'inproc' "
                   "(the same core in the rig's process, docs/tiers.md), 'qemu' (the ARM build under "
                   "QEMU, datagram link), 'qemu-uart' (the same on UART0; docs/qemu.md), a PATH.elf, "
                   "or a binary path")
    r.add_argument("--link", default="pty",
                   help="link URL: pty (default; dgram for --firmware qemu), "
                   "serial:///dev/ttyACM0?baud=921600, …")
    r.add_argument("--out", default=None, help="output directory (default runs/<scenario>)")
    r.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    r.add_argument("--duration", type=float, default=None, help="override the duration (s)")
    r.add_argument("--profile", default=None, metavar="PATH",
                   help="a device profile file to use instead of the scenario's (a scenario names only "
                        "profiles in virtual_device/profiles/)")
    r.add_argument("--gui", action="store_true", help="show PyBullet's GUI")
    r.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (default: deterministic, as fast as possible) or realtime (1 kHz on the "
                        "wall clock, as with a real board)")
    r.add_argument("--rt-priority", action="store_true",
                   help="realtime: ask for SCHED_FIFO and a CPU of its own (reported when refused)")
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, TARGET:KIND[=VALUE][@START[-STOP][~ON/OFF]], e.g. pot1:open@5s "
                        "(repeatable; see rig/faults.py)")
    r.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("check", help="validate scenario files without running them")
    c.add_argument("scenarios", nargs="+")
    c.set_defaults(func=cmd_check)

    ls = sub.add_parser("list", help="list the scenarios and the devices")
    ls.add_argument("--dir", default=None)
    ls.set_defaults(func=cmd_list)

    rp = sub.add_parser("reproduce", help="rerun the papers' comparisons; regenerate docs/reproduction.md")
    rp.add_argument("--out", default="runs/reproduce", help="where the runs' logs go")
    rp.add_argument("--doc", default=None, help="the document to write (default docs/reproduction.md)")
    rp.add_argument("--cases", default=None, help="only the cases matching this glob, e.g. 'fsmc_exo_*'")
    rp.add_argument("--firmware", default=None)
    rp.add_argument("--link", default="pty", help="pty (default) or can")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=cmd_reproduce)

    vs = sub.add_parser("verify-safety", help="one scenario per safety requirement; docs/safety.md")
    vs.add_argument("--out", default="runs/verify-safety")
    vs.add_argument("--seed", type=int, default=1, help="seeds the hazards' onset times")
    vs.add_argument("--sr", default=None,
                    help="only this requirement, e.g. SR-4 (the document is not written)")
    vs.add_argument("--doc", default=None, help="the document to write (default docs/safety.md)")
    vs.add_argument("--firmware", default=None)
    vs.add_argument("--link", default="pty", help="pty (default) or can (SR-7 is serial-only); "
                    "the document is written for pty")
    vs.add_argument("--device", default=None,
                    help="only this device's requirements, e.g. upper_limb_exoskeleton (the document "
                         "is not written); default: the orthosis, and for the document the exoskeleton too")
    vs.add_argument("--exo-firmware", default="native",
                    help="the exoskeleton's firmware for the document's section (default native: its "
                         "own build)")
    vs.add_argument("--json", action="store_true")
    vs.set_defaults(func=cmd_verify_safety)

    cf = sub.add_parser("conform", help="check a firmware against docs/protocol.md and docs/safety.md "
                                       "(docs/conformance.md)")
    cf.add_argument("--firmware", default=None,
                    help="a host binary started on a pty (default: the native build)")
    cf.add_argument("--link", default="pty",
                    help="pty (default), or serial:///dev/ttyACM0?baud=921600 for a board")
    cf.add_argument("--only", action="append", default=None, metavar="ID",
                    help="only this requirement (repeatable), e.g. SR-4")
    cf.add_argument("--profile", default=None, metavar="NAME|PATH",
                    help="the device (a profile name or file; default the orthosis): its joint count picks "
                         "the catalogue and the firmware build; the orthosis's hardware class only")
    cf.add_argument("--closed-loop", default=None, metavar="DIR",
                    help="also run verify-safety's closed-loop scenarios (about 10 s), logs in DIR")
    cf.add_argument("--json", action="store_true")
    cf.set_defaults(func=cmd_conform)

    rep = sub.add_parser("report", help="figures and an HTML report from logs after the fact")
    rep.add_argument("target", help="a run.mcap log, or a directory searched for logs")
    rep.set_defaults(func=cmd_report)

    es = sub.add_parser("estimate", help="run the interaction-torque estimators on a recorded log")
    es.add_argument("log")
    es.add_argument("--json", action="store_true")
    es.set_defaults(func=cmd_estimate)

    ve = sub.add_parser("validate-estimator", help="estimators against ground truth; docs/estimator.md")
    ve.add_argument("--out", default="runs/validate-estimator")
    ve.add_argument("--doc", default=None)
    ve.add_argument("--seeds", type=int, default=50, help="Monte-Carlo noise seeds for NEES/NIS")
    ve.add_argument("--case", default=None, help="only this case (the document then covers it alone)")
    ve.add_argument("--firmware", default=None)
    ve.add_argument("--json", action="store_true")
    ve.set_defaults(func=cmd_validate_estimator)

    b = sub.add_parser("bench", help="real-time factor, per-stage cost and the floor")
    b.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    b.add_argument("--firmware", default=None)
    b.add_argument("--realtime-seconds", type=float, default=30.0,
                   help="length of the real-time measurement (0 skips it; 300 for the 5-minute goal)")
    b.add_argument("--no-fifo", action="store_true",
                   help="skip the second real-time run, under SCHED_FIFO (--rt-priority)")
    b.add_argument("--rss-minutes", type=float, default=10.0,
                   help="simulated minutes of the memory run (RSS at minute 1 and at the end; 0 skips)")
    b.add_argument("--doc", default=str(Path(__file__).resolve().parents[1] / "docs" / "performance.md"))
    b.add_argument("--no-doc", action="store_true", help="do not rewrite docs/performance.md")
    b.add_argument("--campaign", action="store_true",
                   help="also time a small campaign on 1 and 2 local workers (the ratio; docs/campaigns.md)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
    _add_campaign_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(name)s: %(message)s")
    try:
        return int(args.func(args))
    except (RigError, LinkError, ProfileError, FaultError) as err:
        print(f"rig: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:  # outside a run (a run reports its own)
        from rig.loop import Terminated

        if isinstance(err, Terminated):
            print(f"rig: terminated ({err.name})", file=sys.stderr)
            return 128 + err.signum
        print("rig: interrupted", file=sys.stderr)
        return 130
    except OSError as err:  # the machine refused (a full disk, a read-only folder): one line
        where = f"{err.filename}: " if err.filename else ""
        print(f"rig: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
