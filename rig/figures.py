"""PNG figures of a run, from its log (matplotlib, Agg backend)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rig.conditions import unreported
from rig.recorder import Log

#: (label, onset s or None if it never became active, stop s or None if it lasts to the end)
FaultSpan = tuple[str, float | None, float | None]
_STATE_NAMES = {0: "IDLE", 1: "RUN", 2: "SAFE"}
_FAULT_COLOURS = ("tab:purple", "tab:brown", "tab:olive", "tab:cyan", "tab:pink", "tab:gray")


def mark_faults(ax: Axes, faults: list[FaultSpan] | None, t_end: float, legend: bool = False) -> None:
    """A dashed line at each fault's onset and a hatched band while it lasts."""
    for i, (label, onset, stop) in enumerate(faults or []):
        if onset is None:
            continue
        c = _FAULT_COLOURS[i % len(_FAULT_COLOURS)]
        ax.axvline(onset, color=c, ls="--", lw=1.0, label=label if legend else None)
        end = t_end if stop is None else min(stop, t_end)
        if end > onset:
            ax.axvspan(onset, end, color=c, alpha=0.07, lw=0)


def _note(ax: Axes, text: str) -> None:
    """A boxed note inside the axes, wrapped to its width."""
    import textwrap

    ax.text(0.01, 0.95, "\n".join(textwrap.wrap(text, 110)), transform=ax.transAxes, fontsize=7,
            va="top", ha="left", bbox={"boxstyle": "round", "fc": "white", "ec": "0.6", "alpha": 0.9})


def _safe_spans(ax: Axes, t: np.ndarray, state: np.ndarray) -> None:
    safe = state == 2
    if not safe.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate(([0], safe.astype(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="tab:red", alpha=0.12, lw=0)


def joint_labels(log: Log) -> list[str]:
    """``q1 frontal``, ``q2 sagittal``: each joint's angle name with its name from the profile the
    log records (just ``q3`` when the log has no profile)."""
    names = log.joint_names
    generic = [f"joint {j + 1}" for j in range(len(names))]
    return [f"q{j + 1}" if names == generic else f"q{j + 1} {name}" for j, name in enumerate(names)]


def _panels(n: int, figsize_one_column: tuple[float, float],
            row_height: float = 2.0) -> tuple[Figure, list[Axes]]:
    """``n`` panels over a shared time axis: one column up to four panels (the orthosis' figures
    as they were), else two columns; the panels in reading order, unused cells hidden."""
    if n <= 4:
        fig, grid = plt.subplots(n, 1, figsize=figsize_one_column, sharex=True, squeeze=False)
        return fig, [row[0] for row in grid]
    rows = (n + 1) // 2
    height = max(figsize_one_column[1], row_height * rows)
    fig, grid = plt.subplots(rows, 2, figsize=(14, height), sharex=True, squeeze=False)
    axes = [ax for row in grid for ax in row]
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[n - 2:n]:  # the bottom panel of each column carries the time axis' ticks
        ax.xaxis.set_tick_params(labelbottom=True)
    return fig, axes[:n]


def _pairs(n: int, figsize_two_joints: tuple[float, float]) -> tuple[Figure, list[list[Axes]]]:
    """One row per joint, two panels each (current and torque, pot and current counts)."""
    w, h = figsize_two_joints
    fig, grid = plt.subplots(n, 2, figsize=(w, h if n <= 2 else max(h, 1.7 * n)), sharex=True, squeeze=False)
    return fig, [list(row) for row in grid]


def angles_figure(log: Log, title: str = "") -> Figure:
    """angles.png: each joint's reference, firmware q_d and ground truth q, then every joint's
    tracking error; one panel per joint (two columns past three joints), time shared."""
    tk, n = log.ticks, log.n_joints
    t = tk["t"]
    labels = joint_labels(log)
    fig, axes = _panels(n + 1, (10, 8) if n <= 2 else (10, 2.2 * (n + 1)))
    for j in range(n):
        ax = axes[j]
        ax.plot(t, np.degrees(tk["q_ref"][:, j]), "k--", lw=1, label="reference (rig)")
        ax.plot(t, np.degrees(tk["q_d"][:, j]), color="tab:orange", lw=1, label="q_d (firmware)")
        ax.plot(t, np.degrees(tk["q"][:, j]), color="tab:blue", lw=1.2, label="q (ground truth)")
        ax.set_ylabel(f"{labels[j]} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    err = np.degrees(tk["q"] - tk["q_ref"])
    for j in range(n):
        axes[n].plot(t, err[:, j], label=f"e{j + 1}")
    axes[n].set_ylabel("error (deg)")
    for ax in axes[n - 1 if n + 1 > 4 else n:]:  # two columns: each column's bottom panel
        ax.set_xlabel("simulated time (s)")
    axes[n].legend(fontsize=8, ncol=1 if n <= 2 else 2)
    axes[n].grid(alpha=0.3)
    fig.suptitle(f"{title} — joint angles (red: firmware in safe state)")
    return fig


def _command_figure(log: Log, values: Any, ylabel: Callable[[int, str], str], suptitle: str) -> Figure:
    """One panel per joint of a per-tick command (``values``: ticks x joints) against time."""
    t, n = log.ticks["t"], log.n_joints
    labels = joint_labels(log)
    fig, axes = _panels(n, (10, 5) if n <= 2 else (10, 1.8 * n + 1))
    for j in range(n):
        axes[j].plot(t, values[:, j], lw=0.8)
        axes[j].set_ylabel(ylabel(j, labels[j]))
        axes[j].grid(alpha=0.3)
    for ax in axes[-2 if n > 4 else -1:]:
        ax.set_xlabel("simulated time (s)")
    fig.suptitle(suptitle)
    return fig


def duty_figure(log: Log, title: str = "") -> Figure:
    """duty.png: each joint's PWM duty, one panel per joint."""
    n = log.n_joints
    return _command_figure(log, log.ticks["duty"],
                           lambda j, name: f"duty {j + 1}" if n <= 2 else f"duty {j + 1}\n{name}",
                           f"{title} — PWM duty applied")


def dac_figure(log: Log, title: str = "") -> Figure:
    """dac.png (an all-torque device): each joint's D/A torque reference, one panel per joint."""
    return _command_figure(log, log.ticks["dac"].astype(float) - 2048.0,
                           lambda j, name: f"dac {j + 1} - 2048\n{name}",
                           f"{title} — D/A torque reference applied (counts from 0 V)")


def torques_figure(log: Log, title: str = "") -> Figure:
    """torques.png (an all-torque device, no current sensor): each joint's drive torque at the
    joint and the fixtures' J^T f, one panel per joint."""
    tk, n = log.ticks, log.n_joints
    t = tk["t"]
    labels = joint_labels(log)
    fig, axes = _panels(n, (10, 5) if n <= 2 else (10, 1.8 * n + 1))
    for j in range(n):
        axes[j].plot(t, tk["tau_motor"][:, j], lw=0.6, label="drive")
        axes[j].plot(t, tk["tau_ext"][:, j], lw=1.0, label="fixtures (J^T f)")
        axes[j].set_ylabel(f"{labels[j]} (N.m)")
        axes[j].grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    for ax in axes[-2 if n > 4 else -1:]:
        ax.set_xlabel("simulated time (s)")
    fig.suptitle(f"{title} — joint torques (ground truth)")
    return fig


#: the SENSOR's raw values after an all-torque device's pots, by how many there are
#: (docs/protocol.md: the F/T sensor's six axes, then the dead-man's bit)
_EXTRAS = {0: [], 1: ["deadman"], 6: ["fx", "fy", "fz", "tx", "ty", "tz"],
           7: ["fx", "fy", "fz", "tx", "ty", "tz", "deadman"]}


def torque_adc_figure(log: Log, title: str = "") -> Figure:
    """adc.png of an all-torque device: a row per joint, pot j (left), and on the right the
    SENSOR's values after the pots (the F/T sensor's counts, the dead-man's bit)."""
    tk, n = log.ticks, log.n_joints
    t = tk["t"]
    labels = joint_labels(log)
    width = tk["adc"].shape[1]
    extras = _EXTRAS.get(width - n, [f"adc{c + 1}" for c in range(n, width)])
    rows = max(n, len(extras))
    fig, axes = _pairs(rows, (10, 5))
    for j in range(rows):
        if j < n:
            axes[j][0].plot(t, tk["adc"][:, j], lw=0.6)
            axes[j][0].set_ylabel(f"pot{j + 1} (counts)")
            axes[j][0].set_title(labels[j], fontsize=8, loc="left")
        else:
            axes[j][0].set_visible(False)
        if j < len(extras):
            axes[j][1].plot(t, tk["adc"][:, n + j], lw=0.6)
            axes[j][1].set_ylabel(f"{extras[j]} ({'bit' if extras[j] == 'deadman' else 'counts'})")
        else:
            axes[j][1].set_visible(False)
        for ax in axes[j]:
            ax.grid(alpha=0.3)
    for ax in axes[rows - 1]:
        ax.set_xlabel("simulated time (s)")
    fig.suptitle(f"{title} — raw 12-bit A/D counts sent to the firmware")
    return fig


def currents_figure(log: Log, title: str = "") -> Figure:
    """currents.png: per joint (a row each) the motor current and the joint torques."""
    tk, n = log.ticks, log.n_joints
    t = tk["t"]
    labels = joint_labels(log)
    fig, axes = _pairs(n, (11, 5.5))
    for j in range(n):
        axes[j][0].plot(t, tk["current"][:, j] * 1000, lw=0.6)
        axes[j][0].set_ylabel(f"I{j + 1} (mA)")
        axes[j][1].plot(t, tk["tau_motor"][:, j] * 1000, lw=0.6, label="motor")
        ext = "phantom (J^T f)" if n <= 2 else "fixtures (J^T f)"
        axes[j][1].plot(t, tk["tau_ext"][:, j] * 1000, lw=1.0, label=ext)
        axes[j][1].plot(t, tk["tau_friction"][:, j] * 1000, lw=0.6, alpha=0.7, label="gearbox friction")
        axes[j][1].set_ylabel(f"joint {j + 1} torque (mN.m)" if n <= 2 else f"tau{j + 1} (mN.m)")
        if n > 2:
            axes[j][0].set_title(labels[j], fontsize=8, loc="left")
        for ax in axes[j]:
            ax.grid(alpha=0.3)
    axes[0][1].legend(fontsize=7, loc="upper right")
    for ax in axes[n - 1]:
        ax.set_xlabel("simulated time (s)")
    fig.suptitle(f"{title} — motor currents and joint torques (ground truth)")
    return fig


def adc_figure(log: Log, title: str = "") -> Figure:
    """adc.png: the raw counts sent to the firmware, a row per joint: pot j (left), cur j (right)."""
    tk, n = log.ticks, log.n_joints
    t = tk["t"]
    labels = joint_labels(log)
    fig, axes = _pairs(n, (10, 5))
    for c in range(2 * n):
        j, side = c % n, c // n  # the record's adc: pot1..potN, then cur1..curN
        ax = axes[j][side]
        ax.plot(t, tk["adc"][:, c], lw=0.6)
        ax.set_ylabel(f"{'pot' if side == 0 else 'cur'}{j + 1} (counts)")
        ax.grid(alpha=0.3)
        if n > 2 and side == 0:
            ax.set_title(labels[j], fontsize=8, loc="left")
    for ax in axes[n - 1]:
        ax.set_xlabel("simulated time (s)")
    fig.suptitle(f"{title} — raw 12-bit ADC counts sent to the firmware")
    return fig


def patient_figure(log: Log, title: str = "") -> Figure:
    """patient.png: per joint the true interaction torque and the firmware's estimate, then w."""
    tk, n = log.ticks, log.n_joints
    t = tk["t"]
    labels = joint_labels(log)
    # a signal the run's controller does not report holds the log's default: say so, don't draw it
    controller = str(log.meta.get("controller", ""))
    no_f_hat, no_w = unreported(controller, "f_hat1"), unreported(controller, "w")
    fig, axes = _panels(n + 1, (10, 7) if n <= 2 else (10, 2.0 * (n + 1)))
    for j in range(n):
        axes[j].plot(t, tk["tau_ext"][:, j], lw=1.0, label=f"tau_ext{j + 1} (true, J^T f)")
        if no_f_hat is None:
            axes[j].plot(t, tk["f_hat"][:, j], lw=1.0, label=f"f_hat{j + 1} (firmware estimate)")
        axes[j].set_ylabel(f"joint {j + 1} (N.m)" if n <= 2 else f"{labels[j]} (N.m)")
        axes[j].legend(fontsize=7, loc="upper right")
    if no_f_hat is not None:
        _note(axes[0], no_f_hat.replace("f_hat1", "f_hat", 1))
    w_ax = axes[n]
    if no_w is None:
        w_ax.plot(t, tk["w"], lw=1.0, color="tab:green", label="w (firmware weighting)")
    else:
        _note(w_ax, no_w)
    w_ax.set_ylabel("w")
    w_ax.set_ylim(-0.05, 1.05)
    w_ax.set_xlabel("simulated time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title} — interaction torque and the firmware's weighting w")
    return fig


def link_figure(log: Log, title: str = "") -> Figure:
    """link.png: the link's cumulative counters."""
    tk = log.ticks
    t = tk["t"]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for name in ("link_tx_frames", "link_rx_frames"):
        axes[0].plot(t, tk[name], lw=1.0, label=name)
    axes[0].set_ylabel("frames (cumulative)")
    axes[0].legend(fontsize=7, loc="lower right")
    for name in ("link_bad_frames", "link_drops", "fw_bad_frames"):
        axes[1].plot(t, tk[name], lw=1.0, label=name)
    axes[1].set_ylabel("count (cumulative)")
    axes[1].set_xlabel("simulated time (s)")
    axes[1].legend(fontsize=7, loc="upper left")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title} — link counters")
    return fig


def write_figures(log: Log, out_dir: Path, title: str = "", faults: list[FaultSpan] | None = None,
                  patient: bool = False, link: bool = False) -> list[Path]:
    """angles.png, duty.png, currents.png, adc.png (an all-torque device: angles.png, dac.png,
    torques.png, adc.png); with ``patient`` also patient.png (tau_ext,
    f_hat and w), with ``link`` link.png (the link's counters). Every one marks the faults'
    onsets and spans (by default the log's time-scheduled faults; rig/hil.py passes every
    fault's measured onset). The joints are the log's (its record's joint count, its profile's
    names): one panel or row per joint, over a shared time axis."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if faults is None:  # the log's own: its time-scheduled faults
        faults = logged_fault_spans(log.meta.get("faults") or [])
    t = log.ticks["t"]
    t_end = float(t[-1]) if len(t) else 0.0
    drawn = [("angles.png", angles_figure), ("duty.png", duty_figure), ("currents.png", currents_figure),
             ("adc.png", adc_figure)]
    if "dac" in (log.ticks.dtype.names or ()):  # an all-torque device: D/A counts, no current sensor
        drawn = [("angles.png", angles_figure), ("dac.png", dac_figure), ("torques.png", torques_figure),
                 ("adc.png", torque_adc_figure)]
    if patient:
        drawn.append(("patient.png", patient_figure))
    if link:
        drawn.append(("link.png", link_figure))
    safe = (t, np.asarray(log.ticks["fw_state"]))
    return [_save(build(log, title), out_dir / name, faults, t_end, safe) for name, build in drawn]


def logged_fault_spans(specs: list[str]) -> list[FaultSpan]:
    """The faults of a log's metadata with a time of their own (``@START``); a fault that waited
    for a condition has no logged onset, so it is not marked."""
    from rig.faults import FaultError, parse_fault

    out: list[FaultSpan] = []
    for i, spec in enumerate(specs):
        if "@" not in str(spec):  # no time of its own: it may have waited for a condition
            continue
        try:
            s = parse_fault(str(spec)).schedule
        except FaultError:
            continue
        out.append((f"fault {i}: {spec}", s.start, s.stop))
    return out


def lay_out(fig: Figure) -> None:
    """Wrap a long title and lay the panels out below it (tight_layout alone lets a tall grid's
    top legend run into the title)."""
    title = fig.get_suptitle()  # a long run title (scenario, controller, fixtures) wraps, not cut off
    if len(title) > 100:
        import textwrap

        fig.suptitle("\n".join(textwrap.wrap(title, 100)))
    lines = fig.get_suptitle().count("\n") + 1 if fig.get_suptitle() else 0
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - (0.25 * lines + 0.1 * bool(lines)) / fig.get_figheight()))


def _save(fig: Figure, path: Path, faults: list[FaultSpan] | None = None, t_end: float = 0.0,
          safe: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
    """Write a run figure; every axis gets the faults (``faults``) and, from ``safe`` = (t,
    fw_state), the firmware's safe state shaded red."""
    if safe is not None:
        for ax in fig.get_axes():
            _safe_spans(ax, *safe)
    if faults:
        axes = fig.get_axes()
        for n, ax in enumerate(axes):
            mark_faults(ax, faults, t_end, legend=n == 0)
        if any(onset is not None for _, onset, _ in faults):
            axes[0].legend(fontsize=7, loc="upper left")
    lay_out(fig)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_realtime_figure(lateness_ns: Any, path: Path, title: str = "") -> Path:
    """Histogram of per-tick lateness (log count), with p50/p99/p99.9 marked."""
    x = np.asarray(lateness_ns, dtype=float) / 1e3
    fig, ax = plt.subplots(figsize=(9, 4))
    bins = np.logspace(-1, np.log10(max(float(x.max()), 10.0)), 80).tolist()
    ax.hist(x, bins=bins, color="tab:blue")
    ax.set_xscale("log")
    ax.set_yscale("log")
    for p, c in ((50, "tab:green"), (99, "tab:orange"), (99.9, "tab:red")):
        v = float(np.percentile(x, p))
        ax.axvline(v, color=c, lw=1, label=f"p{p:g} = {v:.0f} us")
    ax.set_xlabel("lateness of the tick's start after its deadline (us)")
    ax.set_ylabel("ticks")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{title} — real-time pacing at 1 kHz, {len(x)} ticks")
    return _save(fig, path)


def check_figure(path: Path, t: np.ndarray, x: np.ndarray, label: str, unit: str, limit: float,
                 window: tuple[float, float], k: int | None, faults: list[FaultSpan] | None,
                 fw_state: np.ndarray, title: str, passed: bool) -> Path:
    """One assertion: the signal over the whole run with its limit and window (top) and, around
    the decisive tick ``k`` (the peak, the event or the first failure), a zoom (bottom)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5))
    colour = "tab:green" if passed else "tab:red"
    t_end = float(t[-1]) if len(t) else 0.0
    for n, ax in enumerate(axes):
        if n == 1 and k is not None:
            sel = (t >= t[k] - 0.25) & (t <= t[k] + 0.25)
        else:
            sel = np.ones(len(t), dtype=bool)
        ax.plot(t[sel], x[sel], lw=1.1, color="tab:blue", label=label)
        lim = _STATE_NAMES.get(int(limit), f"{limit:g}") if unit == "state" else f"{limit:g} {unit}".rstrip()
        ax.axhline(limit, color=colour, ls="--", lw=1, label=f"limit {lim}")
        lo, hi = window
        a, b = max(lo, float(t[sel][0])), min(hi, float(t[sel][-1]))
        if b > a:
            ax.axvspan(a, b, color="tab:blue", alpha=0.06, lw=0)
        if k is not None:
            ax.plot([t[k]], [x[k]], "o", color=colour, ms=5)
        _safe_spans(ax, t[sel], fw_state[sel])
        mark_faults(ax, faults, t_end, legend=n == 0)
        ax.set_ylabel(f"{label} ({unit})" if unit and unit != "state" else label)
        if unit == "state":
            ax.set_yticks(list(_STATE_NAMES), list(_STATE_NAMES.values()))
        ax.grid(alpha=0.3)
        ax.set_xlim(float(t[sel][0]), float(t[sel][-1]))
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].set_xlabel("simulated time (s)")
    axes[0].set_title("whole run (shaded: the checked window; red: firmware safe)", fontsize=8)
    axes[1].set_title("around the marked tick", fontsize=8)
    import textwrap

    fig.suptitle(textwrap.fill(("PASS: " if passed else "FAIL: ") + title, 150), fontsize=8, color=colour)
    return _save(fig, path)
