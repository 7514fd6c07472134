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
