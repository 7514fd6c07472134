"""Python reference of the firmware's sigmoid therapy planner.

[GV2019] eq. 14-18 in the closed form of docs/controllers.md: between
waypoints (t_k, z0) and (t_k+1, zf), with u = (t - t_k)/(t_k+1 - t_k),

    s(t) = z0 + (zf - z0) (sig(a(u - 1/2)) - sig(-a/2)) / (sig(a/2) - sig(-a/2))

held constant before the first and after the last waypoint. Mirrors
firmware/core/traj.c (tested back to back).
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any


def _sig(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


class SigmoidTrajectory:
    """Waypoints (t_s, q1_rad, ..., qN_rad), N joints (every waypoint the same N), and steepness
    ``a``; ``shape = "cosine"`` gives half-cosine segments instead (a sinusoid between its
    extrema)."""

    def __init__(self, waypoints: Sequence[Sequence[float]], steepness: float = 10.0,
                 shape: str = "sigmoid") -> None:
        if shape not in ("sigmoid", "cosine"):
            raise ValueError(f"trajectory shape must be 'sigmoid' or 'cosine', got {shape!r}")
        self.shape = shape
        if not waypoints:
            raise ValueError("a trajectory needs at least one waypoint")
        widths = {len(w) for w in waypoints}
        if len(widths) != 1 or min(widths) < 2:
            raise ValueError(f"waypoints are (t, q1, ..., qN) with one N for all, got lengths "
                             f"{sorted(widths)}")
        ts = [w[0] for w in waypoints]
        if any(b <= a for a, b in itertools.pairwise(ts)):
            raise ValueError("waypoint times must be strictly increasing")
        if steepness <= 0:
            raise ValueError(f"steepness must be > 0, got {steepness}")
        self.waypoints = [tuple(float(x) for x in w) for w in waypoints]
        #: the number of joints
        self.n = len(self.waypoints[0]) - 1
        self._js = range(1, self.n + 1)
        self._zero = (0.0,) * self.n
        # w0 + (w1 - w0) frac per joint, straight-line for this N (once a tick in the record)
        ns: dict[str, Any] = {}
        exec("def mix(w0, w1, frac):\n    return ("
             + "".join(f"w0[{j}] + (w1[{j}] - w0[{j}]) * frac, " for j in self._js) + ")\n", ns)
        self._mix: Callable[[tuple[float, ...], tuple[float, ...], float], tuple[float, ...]] = ns["mix"]
        self.times = ts
        self.a = float(steepness)
        self._lo = _sig(-0.5 * self.a)
        self._span = _sig(0.5 * self.a) - self._lo

    def __call__(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """((q1..qN), (dq1..dqN)) at time t (rad, rad/s)."""
        wps = self.waypoints
        js = self._js
        if t <= self.times[0]:
            return wps[0][1:], self._zero
        k = bisect.bisect_right(self.times, t) - 1
        if k >= len(wps) - 1:
            return wps[-1][1:], self._zero
        w0, w1 = wps[k], wps[k + 1]
        period = w1[0] - w0[0]
        u = (t - w0[0]) / period
        d = [w1[j] - w0[j] for j in js]
        if self.shape == "cosine":
            frac = 0.5 * (1.0 - math.cos(math.pi * u))
            rate = 0.5 * math.pi * math.sin(math.pi * u) / period
        else:
            s = _sig(self.a * (u - 0.5))
            frac = (s - self._lo) / self._span
            rate = s * (1.0 - s) * self.a / (self._span * period)
        return (tuple(w0[j] + dj * frac for j, dj in zip(js, d, strict=True)),
                tuple(dj * rate for dj in d))

    def position(self, t: float) -> tuple[float, ...]:
        """(q1..qN) at time t: ``self(t)[0]`` without the rates, the same floats (the tick
        record's reference, once a tick)."""
        wps = self.waypoints
        if t <= self.times[0]:
            return wps[0][1:]
        k = bisect.bisect_right(self.times, t) - 1
        if k >= len(wps) - 1:
            return wps[-1][1:]
        w0, w1 = wps[k], wps[k + 1]
        u = (t - w0[0]) / (w1[0] - w0[0])
        if self.shape == "cosine":
            frac = 0.5 * (1.0 - math.cos(math.pi * u))
        else:
            frac = (1.0 / (1.0 + math.exp(-(self.a * (u - 0.5)))) - self._lo) / self._span
        return self._mix(w0, w1, frac)
