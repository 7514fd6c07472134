"""Fixtures: forces applied to the plant from outside (phantoms, patients).

A fixture returns the world force it applies at a point of a link; the
plant applies it and turns it into the ground-truth joint torque J^T f.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

Vec3 = tuple[float, float, float]


class Fixture(ABC):
    """Something that pushes on a link of the plant."""

    #: link name the force acts on, and the point in that link's frame
    link: str
    local_point: Vec3

    @abstractmethod
    def force(self, point_world: Vec3, t: float) -> Vec3:
        """World-frame force (N) at ``point_world`` (m) at time ``t`` (s)."""


class SpringPhantom(Fixture):
    """The spring of seed-1 Section 6 under the head phantom.

    f = -k (|p - a| - L0)^+ (p - a)/|p - a|: a coil spring pulls, it does not push.
    """

    def __init__(self, stiffness: float, rest_length: float, anchor: Vec3,
                 local_point: Vec3, link: str = "head") -> None:
        if stiffness < 0:
            raise ValueError(f"spring stiffness must be >= 0 N/m, got {stiffness}")
        if rest_length < 0:
            raise ValueError(f"spring rest length must be >= 0 m, got {rest_length}")
        self.stiffness = stiffness
        self.rest_length = rest_length
        self.anchor = anchor
        self.local_point = local_point
        self.link = link

    def force(self, point_world: Vec3, t: float) -> Vec3:
        dx = point_world[0] - self.anchor[0]
        dy = point_world[1] - self.anchor[1]
        dz = point_world[2] - self.anchor[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        stretch = d - self.rest_length
        if stretch <= 0.0 or d == 0.0:
            return (0.0, 0.0, 0.0)
        s = -self.stiffness * stretch / d
        return (s * dx, s * dy, s * dz)


class PatientPush(Fixture):
    """The resisting patient of seed-1 (eq. 1: f_ext = K_st (q_s - q)), switched
    on and off with the shapes of seed-1 Fig. 8-9.

    Cartesian form at a point of the head: f = a(t) K_st (p_s - p), with p_s
    the point's position when the push begins (the patient resists being
    moved further) and a(t) rising linearly from 0 to 1 over ``rise`` s from
    ``start``, held for ``hold`` s, released to 0 over ``fall`` s. A gradual
    push has a rise of seconds, a fast one of a tenth of a second.
    """

    def __init__(self, stiffness: float, start: float, rise: float, hold: float, fall: float,
                 local_point: Vec3, link: str = "head") -> None:
        for name, v in (("stiffness", stiffness), ("start", start), ("hold", hold)):
            if v < 0:
                raise ValueError(f"patient push {name} must be >= 0, got {v}")
        for name, v in (("rise", rise), ("fall", fall)):
            if v <= 0:
                raise ValueError(f"patient push {name} must be > 0 s, got {v}")
        self.stiffness = stiffness
        self.start = start
        self.rise = rise
        self.hold = hold
        self.fall = fall
        self.local_point = local_point
        self.link = link
        self.rest: Vec3 | None = None

    def activation(self, t: float) -> float:
        """a(t) in [0, 1]."""
        u = t - self.start
        if u <= 0.0:
            return 0.0
        if u < self.rise:
            return u / self.rise
        u -= self.rise
        if u < self.hold:
            return 1.0
        u -= self.hold
        return max(0.0, 1.0 - u / self.fall)

    @property
    def end(self) -> float:
        return self.start + self.rise + self.hold + self.fall

    def force(self, point_world: Vec3, t: float) -> Vec3:
        a = self.activation(t)
        if a == 0.0:
            if t <= self.start:
                self.rest = None
            return (0.0, 0.0, 0.0)
        if self.rest is None:
            self.rest = point_world
        k = a * self.stiffness
        return (k * (self.rest[0] - point_world[0]), k * (self.rest[1] - point_world[1]),
                k * (self.rest[2] - point_world[2]))


PROFILES = ("step", "ramp", "push", "hold_release", "tremor", "spasm", "ou")


class PatientForce(Fixture):
    """A scripted patient force at a point of the head: f(t) = amplitude * shape(t) * direction.

    Shapes (times in s from ``start``): ``step`` 1 for ``duration``; ``ramp``
    0 -> 1 over ``rise`` then held for ``duration``; ``push`` rise, ``hold``,
    ``fall`` (seed-1 Fig. 8-9); ``hold_release`` the same with an instant
    release; ``tremor`` sin(2 pi frequency t) for ``duration``; ``spasm`` a burst
    of ``count`` half-sine pulses of ``width`` every ``period``; ``ou`` a seeded
    Ornstein-Uhlenbeck process of time constant ``tau`` and unit variance for
    ``duration`` (dx = -x/tau dt + sqrt(2/tau) dW, exact discretisation).
    """

    def __init__(self, profile: str, amplitude: float, direction: Vec3, local_point: Vec3, *,
                 start: float = 0.0, duration: float = math.inf, rise: float = 1.0, hold: float = 5.0,
                 fall: float = 0.1, frequency: float = 5.0, count: int = 3, period: float = 0.5,
                 width: float = 0.15, tau: float = 0.5, seed: int = 0, dt: float = 1e-3,
                 link: str = "head") -> None:
        if profile not in PROFILES:
            raise ValueError(f"patient force profile {profile!r}: expected one of {', '.join(PROFILES)}")
        norm = math.sqrt(sum(c * c for c in direction))
        if norm == 0.0:
            raise ValueError("patient force direction must not be the zero vector")
        self.profile = profile
        self.amplitude = amplitude
        self.direction = (direction[0] / norm, direction[1] / norm, direction[2] / norm)
        self.local_point = local_point
        self.link = link
        self.start, self.duration, self.rise, self.hold, self.fall = start, duration, rise, hold, fall
        self.frequency, self.count, self.period, self.width = frequency, count, period, width
        self.tau, self.dt = tau, dt
        self._rng = np.random.default_rng(seed)
        self._x = 0.0
        self._t_ou = start

    def shape(self, t: float) -> float:
        u = t - self.start
        if u < 0.0:
            return 0.0
        p = self.profile
        if p in ("push", "hold_release"):
            fall = 1e-9 if p == "hold_release" else self.fall
            if u < self.rise:
                return u / self.rise
            u -= self.rise
            if u < self.hold:
                return 1.0
            return max(0.0, 1.0 - (u - self.hold) / fall)
        if u >= self.duration:
            return 0.0
        if p == "step":
            return 1.0
        if p == "ramp":
            return min(1.0, u / self.rise)
        if p == "tremor":
            return math.sin(2.0 * math.pi * self.frequency * u)
        if p == "spasm":
            n = int(u // self.period)
            v = u - n * self.period
            return math.sin(math.pi * v / self.width) if n < self.count and v < self.width else 0.0
        # Ornstein-Uhlenbeck, advanced in dt steps up to t (called once per tick)
        a = math.exp(-self.dt / self.tau)
        while self._t_ou < t:
            self._x = a * self._x + math.sqrt(1.0 - a * a) * float(self._rng.standard_normal())
            self._t_ou += self.dt
        return self._x

    def force(self, point_world: Vec3, t: float) -> Vec3:
        s = self.amplitude * self.shape(t)
        d = self.direction
        return (s * d[0], s * d[1], s * d[2])
