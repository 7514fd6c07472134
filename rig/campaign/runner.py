"""Running a campaign: local worker processes by default, Dask distributed given ``--cluster``.

Locally every run is a child forked from the campaign's process, in a process
group of its own (the runs' firmware processes with it), asked to die with the
campaign (PR_SET_PDEATHSIG), its output in ``worker.log``. The campaign
waits for the children on SIGCHLD; a child that dies without its result (a
segfault, an abort, an exception) or outlives its wall-clock limit (killed
with its whole group) fails that run with the reason, and the campaign goes
on. Ctrl-C ends the running children and their groups, reaps them and leaves
the table as it was after the last finished run.

On a cluster every run is a Dask task that starts a fresh interpreter
(``python -m rig.campaign.worker``) in a session of its own, with the same
limit and the same kill; ``--cluster local`` starts a LocalCluster.
The table is written by the campaign's process only, after every finished
run, atomically (rig/campaign/table.py).
"""

from __future__ import annotations

import contextlib
import copy
import faulthandler
import json
import os
import select
import signal
import subprocess
import sys
import time
import tomllib
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rig.campaign.execute import RESULT, collect, execute_run, write_json_atomic
from rig.campaign.spec import Campaign, RunSpec, to_toml, write_run_scenario
from rig.campaign.table import read_table, write_table
from rig.errors import RigError
from rig.processes import describe_exit

#: how long a child has to end after SIGTERM before SIGKILL (Ctrl-C)
GRACE_S = 3.0
#: what the local scheduler waits for: a child's end, or the campaign's own end
_WAIT = {signal.SIGCHLD, signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


@dataclass
class Task:
    run: RunSpec
    run_dir: Path
    timeout_s: float


@dataclass
class CampaignResult:
    out_dir: Path
    table: Path
    rows: list[dict[str, Any]]
    ran: int = 0
    skipped: int = 0
    interrupted: bool = False
    wall_s: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _timeout_for(camp: Campaign, duration_s: float) -> float:
    if camp.timeout_s is not None:
        return camp.timeout_s
    # generous: a run here goes at a few times real time even on a loaded machine
    return max(60.0, 20.0 * duration_s)


def prepare(camp: Campaign, runs: list[RunSpec], out_dir: Path, firmware: str) -> list[Task]:
    """Write every run's folder (scenario.toml, task.json), validating the scenarios first."""
    from rig.scenario import load_scenario

    tasks = []
    for r in runs:
        d = out_dir / "runs" / r.id
        path = write_run_scenario(camp, r, d)
        sc = load_scenario(path)
        (d / RESULT).unlink(missing_ok=True)
        expect = None if r.expect is None else {"srs": list(r.expect.srs), "within_ms": r.expect.within_ms}
        write_json_atomic(d / "task.json", {"id": r.id, "params": r.params, "expect": expect,
                                            "firmware": firmware})
        tasks.append(Task(r, d, _timeout_for(camp, sc.duration)))
    return tasks


def make_row(t: Task, how_ended: str | None, wall_s: float | None) -> dict[str, Any]:
    row: dict[str, Any] = {"id": t.run.id, "params": json.dumps(t.run.params, sort_keys=True)}
    row.update({f"p_{k}": v for k, v in t.run.params.items()})
    row["expect"] = None if t.run.expect is None else t.run.expect.text()
    row.update(collect(t.run_dir, how_ended))
    row["wall_s"] = wall_s
    return row


# -- local workers ----------------------------------------------------------------------------------

def _child(t: Task, firmware: str, mask: Any, parent: int) -> None:
    """The forked worker: never returns."""
    code = 1
    try:
        os.setpgid(0, 0)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(s, signal.SIG_DFL)
        from rig.isolate import _die_with_parent

        _die_with_parent()
        if os.getppid() != parent:  # the campaign died before the request took: go with it
            os._exit(1)
        fd = os.open(t.run_dir / "worker.log", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", closefd=False)
        sys.stderr = os.fdopen(2, "w", closefd=False)
        if faulthandler.is_enabled():  # a crash's traceback goes to the run's worker.log
            faulthandler.enable(file=sys.stderr)
        execute_run(t.run_dir, firmware)
        code = 0
    except BaseException:
        with contextlib.suppress(BaseException):
            traceback.print_exc()
    finally:
        with contextlib.suppress(BaseException):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _kill_group(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, sig)


def run_local(tasks: list[Task], workers: int, firmware: str,
              on_done: Callable[[Task, str | None, float], None]) -> None:
    """Run the tasks on ``workers`` forked children; ``on_done(task, how_it_failed, wall_s)``."""
    pending = list(reversed(tasks))
    running: dict[int, tuple[Task, float]] = {}
    timed_out: dict[int, float] = {}
    # SIGINT (Ctrl-C), SIGTERM and SIGHUP are blocked and taken here with SIGCHLD, in one place of the
    # loop: an interrupt cannot land in a fork (whose at-fork handlers would swallow it) nor halfway
    # through a table write
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _WAIT)
    me = os.getpid()
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        while pending or running:
            while pending and len(running) < workers:
                t = pending.pop()
                pid = os.fork()
                if pid == 0:
                    _child(t, firmware, old, me)
                with contextlib.suppress(OSError):  # the child does it too; whoever is first
                    os.setpgid(pid, pid)
                running[pid] = (t, time.monotonic())
            got = signal.sigtimedwait(_WAIT, 0.5)
            if got is not None and got.si_signo != signal.SIGCHLD:
                raise KeyboardInterrupt
            now = time.monotonic()
            for pid, (t, t0) in list(running.items()):
                # has it ended? asked without reaping it: while it is a zombie its pid (its group's id)
                # cannot be reused, so the kill of what the run left in its group hits only that
                if os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None:
                    _kill_group(pid, signal.SIGKILL)
                    _, status = os.waitpid(pid, 0)
                    del running[pid]
                    if pid in timed_out:
                        how: str | None = (f"was stopped after {timed_out.pop(pid):.0f} s of wall time "
                                           "without finishing (a hung firmware or rig; timeout_s)")
                    else:
                        code = os.waitstatus_to_exitcode(status)
                        how = None if code == 0 else describe_exit(code)
                    on_done(t, how, now - t0)
                elif pid not in timed_out and now - t0 > t.timeout_s:
                    timed_out[pid] = now - t0
                    _kill_group(pid, signal.SIGKILL)
    except BaseException:
        _stop_children(running)
        raise
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _stop_children(running: dict[int, tuple[Task, float]]) -> None:
    for pid in running:
        _kill_group(pid, signal.SIGTERM)
    end = time.monotonic() + GRACE_S
    left = set(running)
    while left and time.monotonic() < end:
        for pid in list(left):
            with contextlib.suppress(ChildProcessError):
                if os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None:
                    continue
                _kill_group(pid, signal.SIGKILL)  # before the reap: the group's id is still its own
                os.waitpid(pid, 0)
            left.discard(pid)
        if left:
            signal.sigtimedwait({signal.SIGCHLD}, 0.05)
    for pid in left:
        _kill_group(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)


# -- a Dask cluster ---------------------------------------------------------------------------------

def run_in_subprocess(run_dir: str, firmware: str, timeout_s: float) -> tuple[str | None, float]:
    """A Dask task: the run in a fresh interpreter, in a session of its own, killed with its
    session when it outlives ``timeout_s``; returns (how it failed or None, wall seconds)."""
    import rig

    t0 = time.monotonic()
    env = dict(os.environ)
    root = str(Path(rig.__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with open(Path(run_dir) / "worker.log", "wb") as log:
        p = subprocess.Popen([sys.executable, "-m", "rig.campaign.worker", run_dir, "--firmware", firmware],
                             stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True, env=env)
        try:
            fd = os.pidfd_open(p.pid)
            try:
                ended = bool(select.select([fd], [], [], timeout_s)[0])
            finally:
                os.close(fd)
            # ended or not, it is not reaped yet: its pid (its session's group) is still its own
            _kill_group(p.pid, signal.SIGKILL)  # the whole session: the run and what it left
            code = p.wait()
            if not ended:
                how: str | None = (f"was stopped after {timeout_s:.0f} s of wall time without finishing "
                                   "(a hung firmware or rig; timeout_s)")
            else:
                how = None if code == 0 else (f"killed by {signal.Signals(-code).name}" if code < 0
                                              else f"exit status {code}")
        except BaseException:
            _kill_group(p.pid, signal.SIGKILL)
            p.wait()
            raise
    return how, time.monotonic() - t0


def run_dask(tasks: list[Task], cluster: str, workers: int, firmware: str,
             on_done: Callable[[Task, str | None, float], None]) -> None:
    try:
        import dask.distributed as dd
    except ImportError:
        raise RigError("--cluster needs Dask distributed: pip install 'orthosis-hil[campaign]' "
                       "(or pip install 'dask[distributed]')") from None
    dist: Any = dd  # Dask's API is not typed throughout
    with _quiet_dask():
        _run_dask(dist, tasks, cluster, workers, firmware, on_done)


@contextlib.contextmanager
def _quiet_dask() -> Any:
    """Dask's loggers come configured at INFO (its config's ``logging.distributed: info``), and its
    records reach the rig's stderr handler: two dozen lines of scheduler and nanny start-up and
    shut-down around the progress. Keep its warnings and errors; ``rig -v`` keeps everything."""
    import logging

    dask_log = logging.getLogger("distributed")
    before = dask_log.level
    if not logging.getLogger("rig").isEnabledFor(logging.DEBUG):
        dask_log.setLevel(logging.WARNING)
    try:
        yield
    finally:
        dask_log.setLevel(before)


def _run_dask(dist: Any, tasks: list[Task], cluster: str, workers: int, firmware: str,
              on_done: Callable[[Task, str | None, float], None]) -> None:
    lc = None
    if cluster == "local":
        lc = dist.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=40)
        client = dist.Client(lc)
    elif cluster.startswith(("tcp://", "tls://")):
        try:
            client = dist.Client(cluster, timeout=30)
        except (OSError, TimeoutError) as err:
            if lc is not None:
                lc.close()
            raise RigError(f"--cluster {cluster}: cannot reach the Dask scheduler ({err})") from None
    else:
        raise RigError(f"--cluster {cluster}: expected 'local' or a Dask scheduler address "
                       "tcp://HOST:8786")
    futures: dict[Any, Task] = {}
    try:
        for t in tasks:
            fut = client.submit(run_in_subprocess, str(t.run_dir), firmware, t.timeout_s,
                                key=f"run-{t.run.id}-{os.getpid()}-{time.monotonic_ns()}", pure=False)
            futures[fut] = t
        for fut in dist.as_completed(list(futures)):
            t = futures[fut]
            try:
                how, wall = fut.result()
            except Exception as err:  # the task itself failed on the cluster (a worker lost, ...)
                how, wall = f"failed on the cluster: {type(err).__name__}: {err}", 0.0
            on_done(t, how, wall)
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(list(futures), force=True)
        raise
    finally:
        with contextlib.suppress(Exception):
            client.close()
        if lc is not None:
            with contextlib.suppress(Exception):
                lc.close()


# -- the campaign -----------------------------------------------------------------------------------

class Progress:
    """Runs done, failed, errors and time left, on stderr (one line, rewritten on a terminal)."""

    def __init__(self, total: int, stream: TextIO | None) -> None:
        self.total = total
        self.stream = stream
        self.t0 = time.monotonic()
        self.n = 0
        self.counts: dict[str, int] = {}
        self.last_pct = -1

    def update(self, verdict: str) -> None:
        self.n += 1
        self.counts[verdict] = self.counts.get(verdict, 0) + 1
        if self.stream is None:
            return
        elapsed = time.monotonic() - self.t0
        left = elapsed / self.n * (self.total - self.n)
        line = (f"  campaign: {self.n}/{self.total} done, {self.counts.get('fail', 0)} failed, "
                f"{self.counts.get('error', 0)} errors, {_mmss(elapsed)} elapsed, about {_mmss(left)} left")
        if self.stream.isatty():
            self.stream.write("\r" + line + ("\n" if self.n == self.total else ""))
        else:
            pct = 10 * self.n // max(self.total, 1)
            if pct == self.last_pct and self.n != self.total:
                return
            self.last_pct = pct
            self.stream.write(line + "\n")
        self.stream.flush()


def _mmss(s: float) -> str:
    s = max(0, round(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


def _check_resumable(camp: Campaign, out_dir: Path, existing: list[dict[str, Any]]) -> None:
    """--resume continues this campaign's table only: another campaign's rows (or rows of runs the
    file no longer has) would be counted in this campaign's verdict."""
    meta = out_dir / "campaign.json"
    if meta.is_file():
        try:
            old = json.loads(meta.read_text()).get("name")
        except (ValueError, AttributeError):
            old = None
        if old is not None and old != camp.name:
            raise RigError(f"{out_dir}: holds the campaign {old!r}, not {camp.name!r}; give another --out "
                           "(--resume continues the same campaign)")
    by_id = {r.id: r for r in camp.runs}
    foreign = [r.get("id") for r in existing if r.get("id") not in by_id]
    if foreign:
        n = len(foreign)
        raise RigError(f"{out_dir}: {n} row{' is' if n == 1 else 's are'} not a run of this campaign "
                       f"(id {foreign[0]}): the table is another campaign's, or the file changed its "
                       "runs; give another --out")
    # an id hashes the axis values only: after an edit of [set], unset or the base scenario a kept
    # row would be a result of another scenario
    for row in existing:
        if row.get("verdict") not in ("pass", "fail"):
            continue  # run again anyway
        old_file = out_dir / "runs" / str(row["id"]) / "scenario.toml"
        if not old_file.is_file():
            continue
        try:
            old = tomllib.loads(old_file.read_text())
        except (OSError, ValueError):
            continue  # unreadable: prepare() rewrites it; the row's result stands as recorded
        run = by_id[row["id"]]
        now = copy.deepcopy(run.data)
        now.setdefault("scenario", {})["name"] = f"{camp.name}_{run.id}"
        diff = _first_difference(old, tomllib.loads(to_toml(now)))
        if diff is not None:
            where, then, now_v = diff
            raise RigError(f"{out_dir}: run {run.id} ran with another scenario ({where}: {then} then, "
                           f"{now_v} now); the campaign or its base changed since: give another --out, or "
                           "undo the change to resume")


def _shown(v: Any) -> str:
    if isinstance(v, list | dict):
        return f"{len(v)} items"
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _first_difference(a: Any, b: Any, where: str = "") -> tuple[str, str, str] | None:
    """(dotted path, old value, new value) of the first place two TOML data trees differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in [*a, *(k for k in b if k not in a)]:
            if k not in a or k not in b:
                return (f"{where}{k}", _shown(a[k]) if k in a else "absent",
                        _shown(b[k]) if k in b else "absent")
            d = _first_difference(a[k], b[k], f"{where}{k}.")
            if d is not None:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            d = _first_difference(x, y, f"{where.rstrip('.')}[{i}].")
            if d is not None:
                return d
        return None
    if a != b or type(a) is not type(b):
        return where.rstrip("."), _shown(a), _shown(b)
    return None


def run_campaign(camp: Campaign, out_dir: Path, *, workers: int | None = None, cluster: str | None = None,
                 resume: bool = False, sample: int | None = None, sample_seed: int = 0,
                 firmware: str = "inproc", csv: bool = False,
                 progress: TextIO | None = None) -> CampaignResult:
    """Run a campaign (or a seeded sample of it) into ``out_dir``; the table is ``results.parquet``."""
    from rig.processes import resolve_firmware

    t_start = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    existing = read_table(out_dir)
    if existing and not resume:
        raise RigError(f"{out_dir}: already has a results table ({len(existing)} runs); add --resume to "
                       "continue it, or give another --out")
    if existing:
        _check_resumable(camp, out_dir, existing)
    runs = camp.runs if sample is None else camp.sample(sample, sample_seed)
    if sample is not None and sample > len(camp.runs) and progress is not None:
        progress.write(f"rig campaign: --sample {sample}: the campaign has {len(camp.runs)} "
                       f"run{'s' if len(camp.runs) != 1 else ''}; running all of it\n")
    # a run whose worker died or hung ("error") is run again on --resume; pass and fail are kept
    kept = [r for r in existing if r.get("verdict") in ("pass", "fail")]
    done_ids = {r["id"] for r in kept}
    todo = [r for r in runs if r.id not in done_ids]
    resolve_firmware(firmware)  # built once here, not by every worker at once
    (out_dir / "campaign.toml").write_text(camp.path.read_text())
    write_json_atomic(out_dir / "campaign.json", {
        "name": camp.name, "description": camp.description, "file": str(camp.path), "base": str(camp.base),
        "axes": camp.axes, "firmware": firmware, "runs": len(camp.runs),
        "sample": None if sample is None else {"n": sample, "seed": sample_seed},
        "expectations": {r.id: None if r.expect is None else
                         {"srs": list(r.expect.srs), "within_ms": r.expect.within_ms, "note": r.expect.note}
                         for r in runs}})
    tasks = prepare(camp, todo, out_dir, firmware)
    rows = {r["id"]: r for r in kept}
    order = [r.id for r in runs]
    order += [i for i in rows if i not in set(order)]
    prog = Progress(len(tasks), progress)
    if progress is not None:
        where = f"cluster {cluster}" if cluster else f"{workers or default_workers()} local workers"
        progress.write(f"rig campaign {camp.name}: {len(tasks)} runs to do ({len(runs) - len(tasks)} already "
                       f"in the table) on {where}, firmware {firmware}; "
                       f"table {out_dir / 'results.parquet'}\n")
        cpus = default_workers()
        if not cluster and workers is not None and workers > cpus:
            progress.write(f"rig campaign: warning: --workers {workers} is more than the {cpus} CPUs this "
                           "process may use: lockstep runs will slow each other down, and one that "
                           "outlives timeout_s ends as an error\n")
        progress.flush()

    def table_rows() -> list[dict[str, Any]]:
        return [rows[i] for i in order if i in rows]

    def on_done(t: Task, how: str | None, wall: float) -> None:
        row = make_row(t, how, wall)
        rows[t.run.id] = row
        write_table(out_dir, table_rows(), csv)
        prog.update(str(row.get("verdict")))

    interrupted = False
    write_table(out_dir, table_rows(), csv)
    try:
        if cluster:
            run_dask(tasks, cluster, workers or default_workers(), firmware, on_done)
        else:
            run_local(tasks, max(1, workers or default_workers()), firmware, on_done)
    except KeyboardInterrupt:
        interrupted = True
        for stale in out_dir.glob(".results.*.tmp"):  # a write the interrupt cut short
            stale.unlink(missing_ok=True)
        if progress is not None:
            progress.write(f"\nrig campaign: interrupted; the table has the {len(rows)} finished runs "
                           "(--resume continues)\n")
    final = table_rows()
    counts: dict[str, int] = {}
    for r in final:
        counts[str(r.get("verdict"))] = counts.get(str(r.get("verdict")), 0) + 1
    return CampaignResult(out_dir=out_dir, table=write_table(out_dir, final, csv), rows=final,
                          ran=prog.n, skipped=len(runs) - len(tasks), interrupted=interrupted,
                          wall_s=time.monotonic() - t_start, counts=counts)
