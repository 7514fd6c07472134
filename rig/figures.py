"""PNG figures of a run, from its log (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rig.recorder import Log

JOINTS = ("q1 frontal", "q2 sagittal")


def _safe_spans(ax: Axes, t: np.ndarray, state: np.ndarray) -> None:
    safe = state == 2
    if not safe.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate(([0], safe.astype(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="tab:red", alpha=0.12, lw=0)


def write_figures(log: Log, out_dir: Path, title: str = "") -> list[Path]:
    """angles.png, duty.png, currents.png, adc.png; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tk = log.ticks
    t = tk["t"]
    paths = []

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for j in range(2):
        ax = axes[j]
        ax.plot(t, np.degrees(tk["q_ref"][:, j]), "k--", lw=1, label="reference (rig)")
        ax.plot(t, np.degrees(tk["q_d"][:, j]), color="tab:orange", lw=1, label="q_d (firmware)")
        ax.plot(t, np.degrees(tk["q"][:, j]), color="tab:blue", lw=1.2, label="q (ground truth)")
        ax.set_ylabel(f"{JOINTS[j]} (deg)")
        _safe_spans(ax, t, tk["fw_state"])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    err = np.degrees(tk["q"] - tk["q_ref"])
    axes[2].plot(t, err[:, 0], label="e1")
    axes[2].plot(t, err[:, 1], label="e2")
    axes[2].set_ylabel("error (deg)")
    axes[2].set_xlabel("simulated time (s)")
    axes[2].legend(fontsize=8)
    axes[2].grid(alpha=0.3)
    fig.suptitle(f"{title} — joint angles (red: firmware in safe state)")
    paths.append(_save(fig, out_dir / "angles.png"))

    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for j in range(2):
        axes[j].plot(t, tk["duty"][:, j], lw=0.8)
        axes[j].set_ylabel(f"duty {j + 1}")
        axes[j].grid(alpha=0.3)
        _safe_spans(axes[j], t, tk["fw_state"])
    axes[1].set_xlabel("simulated time (s)")
    fig.suptitle(f"{title} — PWM duty applied")
    paths.append(_save(fig, out_dir / "duty.png"))

    fig, axes = plt.subplots(2, 2, figsize=(11, 5.5), sharex=True)
    for j in range(2):
        axes[j][0].plot(t, tk["current"][:, j] * 1000, lw=0.6)
        axes[j][0].set_ylabel(f"I{j + 1} (mA)")
        axes[j][1].plot(t, tk["tau_motor"][:, j] * 1000, lw=0.6, label="motor")
        axes[j][1].plot(t, tk["tau_ext"][:, j] * 1000, lw=1.0, label="phantom (J^T f)")
        axes[j][1].plot(t, tk["tau_friction"][:, j] * 1000, lw=0.6, alpha=0.7, label="gearbox friction")
        axes[j][1].set_ylabel(f"joint {j + 1} torque (mN.m)")
        for ax in axes[j]:
            ax.grid(alpha=0.3)
    axes[0][1].legend(fontsize=7, loc="upper right")
    for ax in axes[1]:
        ax.set_xlabel("simulated time (s)")
    fig.suptitle(f"{title} — motor currents and joint torques (ground truth)")
    paths.append(_save(fig, out_dir / "currents.png"))

    fig, axes = plt.subplots(2, 2, figsize=(10, 5), sharex=True)
    names = ("pot1", "pot2", "cur1", "cur2")
    for c in range(4):
        ax = axes[c % 2][c // 2]
        ax.plot(t, tk["adc"][:, c], lw=0.6)
        ax.set_ylabel(f"{names[c]} (counts)")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("simulated time (s)")
    fig.suptitle(f"{title} — raw 12-bit ADC counts sent to the firmware")
    paths.append(_save(fig, out_dir / "adc.png"))
    return paths


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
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
