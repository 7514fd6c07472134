"""Run metrics, computed from the log's arrays (definitions in docs/metrics.md).

Tracking (per joint, degrees): e = q - q_ref with q the ground-truth angle
and q_ref the therapy trajectory;
    RMSE = sqrt(mean(e^2)),  max_err = max |e|.
Control energy (per joint, J): E = sum |V i| dt, the electrical energy the
H-bridge delivers to the motor; on an all-torque device (no current sensor, the record's
``dac``): E = sum |tau_motor dq| dt, the drive's mechanical energy at the joint.
Chattering of the duty u (per joint; an all-torque device: u = (dac - 2048) / 2048, the D/A's
reference over its half scale), at the tick dt:
    total variation per second  TV = sum |u[k+1] - u[k]| / T
    RMS of du/dt                 sqrt(mean(((u[k+1] - u[k]) / dt)^2))
    HF power fraction            share of the power of (u - mean u) above 10 Hz

Every per-joint metric is a list with one value per joint of the run's device, in joint order
(joint j at index j-1), for any joint count: the tick array's columns say how many.
"""

from __future__ import annotations

from typing import Any

import numpy as np

HF_CUTOFF_HZ = 10.0


def tracking(q: np.ndarray, q_ref: np.ndarray) -> dict[str, list[float]]:
    e = np.degrees(q - q_ref)
    return {
        "rmse_deg": [float(np.sqrt(np.mean(e[:, j] ** 2))) for j in range(e.shape[1])],
        "max_err_deg": [float(np.max(np.abs(e[:, j]))) for j in range(e.shape[1])],
    }


def chattering(u: np.ndarray, dt: float, cutoff_hz: float = HF_CUTOFF_HZ) -> dict[str, list[float]]:
    du = np.diff(u, axis=0)
    duration = len(u) * dt
    tv = [float(np.sum(np.abs(du[:, j])) / duration) for j in range(u.shape[1])]
    rms = [float(np.sqrt(np.mean((du[:, j] / dt) ** 2))) if len(du) else 0.0 for j in range(u.shape[1])]
    hf = []
    freqs = np.fft.rfftfreq(len(u), dt)
    for j in range(u.shape[1]):
        spec = np.abs(np.fft.rfft(u[:, j] - np.mean(u[:, j]))) ** 2
        total = float(np.sum(spec))
        hf.append(float(np.sum(spec[freqs > cutoff_hz]) / total) if total > 0 else 0.0)
    return {"chattering_tv_per_s": tv, "chattering_rms_dudt": rms, "chattering_hf_fraction": hf}


def compute_metrics(ticks: np.ndarray, dt: float) -> dict[str, Any]:
    """Every metric of a run from its tick array (any joint count: rig.recorder.tick_layout(n).dtype)."""
    if len(ticks) == 0:
        return {"rmse_deg": None, "max_err_deg": None, "energy_j": None}
    out: dict[str, Any] = {}
    out.update(tracking(ticks["q"], ticks["q_ref"]))
    names = ticks.dtype.names or ()
    if "duty" in names:
        power = np.abs(ticks["voltage"] * ticks["current"])
        u = ticks["duty"]
    else:  # an all-torque device (dac, no current sensor): the joint's mechanical power, and the
        # D/A's torque reference as a fraction of its half scale (2048 = 0 V)
        power = np.abs(ticks["tau_motor"] * ticks["dq"])
        u = (ticks["dac"].astype(np.float64) - 2048.0) / 2048.0
    out["energy_j"] = [float(np.sum(power[:, j]) * dt) for j in range(power.shape[1])]
    out.update(chattering(u, dt))
    safe = ticks["fw_state"] == 2
    out["safe_ticks"] = int(np.sum(safe))
    return out
