"""Fixtures: forces applied to the plant from outside (phantoms, patients).

A fixture returns the world force it applies at a point of a link; the
plant applies it and turns it into the ground-truth joint torque J^T f.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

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
