"""Fixtures: forces applied to the plant from outside (phantoms, patients).

A fixture returns the world force it applies at a point of a link; the
plant applies it and turns it into the ground-truth joint torque J^T f.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from virtual_device.profile import Profile, ProfileError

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
    """The spring of [GV2019] Section 6 under the head phantom, through an eyelet on the base.

    The spring is attached to the bottom of the phantom (``local_point`` on the head
    link), runs through an eyelet at ``guide`` (world) and is clamped below it; how
    far it was pulled through sets its stretch at the neutral posture, the
    ``pretension`` s0. At the attachment's position p the force is

        f = -T (p - g)/|p - g|,   T = k (s0 + |p - g| - L_n)^+

    with L_n = |p_n - g| the span at neutral: a coil spring pulls, it does not push.
    With the eyelet above the q1 axis and below the attachment, tilting either joint
    lengthens the span and the force's moment points back to neutral
    (docs/phantom.md derives it and tabulates the torque).
    """

    def __init__(self, stiffness: float, pretension: float, guide: Vec3, local_point: Vec3,
                 neutral_point: Vec3, link: str = "head") -> None:
        if stiffness < 0:
            raise ValueError(f"spring stiffness must be >= 0 N/m, got {stiffness}")
        if pretension < 0:
            raise ValueError(f"spring pretension must be >= 0 m, got {pretension}")
        self.stiffness = stiffness
        self.pretension = pretension
        self.guide = guide
        self.local_point = local_point
        self.link = link
        self.neutral_span = math.dist(neutral_point, guide)
        if self.neutral_span == 0.0:
            raise ValueError("spring eyelet (guide) must not coincide with the attachment at neutral")

    @classmethod
    def from_profile(cls, profile: Profile, stiffness: float | None = None, pretension: float | None = None,
                     guide: Vec3 | None = None, attachment: Vec3 | None = None) -> SpringPhantom:
        """The profile's spring, any field overridden (a scenario's fixture table)."""
        a = attachment if attachment is not None else _vec3(profile.vector("phantom.attachment", 3))
        h2 = profile.number("geometry.q2_axis_height", positive=True)
        return cls(
            stiffness if stiffness is not None else profile.number("phantom.stiffness", min_value=0.0),
            pretension if pretension is not None else profile.number("phantom.pretension", min_value=0.0),
            guide if guide is not None else _vec3(profile.vector("phantom.guide", 3)),
            a, (a[0], a[1], a[2] + h2))

    def tension(self, point_world: Vec3) -> float:
        return self.stiffness * max(0.0, self.pretension + math.dist(point_world, self.guide)
                                    - self.neutral_span)

    def force(self, point_world: Vec3, t: float) -> Vec3:
        g = self.guide
        dx, dy, dz = point_world[0] - g[0], point_world[1] - g[1], point_world[2] - g[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        tension = self.tension(point_world)
        if tension <= 0.0 or d == 0.0:
            return (0.0, 0.0, 0.0)
        s = -tension / d
        return (s * dx, s * dy, s * dz)


def _vec3(v: tuple[float, ...]) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


class PatientPush(Fixture):
    """The resisting patient of [GV2019] (eq. 1: f_ext = K_st (q_s - q)), switched
    on and off with the shapes of [GV2019] Fig. 8-9.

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


@dataclass(frozen=True)
class Waveform:
    """The time course of a scripted patient force, its shape in [-1, 1] (times in s from
    ``start``): ``step`` 1 for ``duration``; ``ramp`` 0 -> 1 over ``rise`` then held for
    ``duration``; ``push`` rise, ``hold``, ``fall`` ([GV2019] Fig. 8-9); ``hold_release``
    the same with an instant release; ``tremor`` sin(2 pi frequency t) for ``duration``;
    ``spasm`` a burst of ``count`` half-sine pulses of ``width`` every ``period``; ``ou`` a
    seeded Ornstein-Uhlenbeck process of time constant ``tau`` and unit variance for
    ``duration`` (dx = -x/tau dt + sqrt(2/tau) dW, exact discretisation)."""

    profile: str
    start: float = 0.0
    duration: float = math.inf
    rise: float = 1.0
    hold: float = 5.0
    fall: float = 0.1
    frequency: float = 5.0
    count: int = 3
    period: float = 0.5
    width: float = 0.15
    tau: float = 0.5

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"patient force profile {self.profile!r}: expected one of {', '.join(PROFILES)}")

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Waveform:
        """From a scenario's fixture table (unknown keys ignored: they belong to the force)."""
        names = set(cls.__dataclass_fields__)
        kw = {k: v for k, v in params.items() if k in names}
        if "count" in kw:
            kw["count"] = int(kw["count"])
        return cls(**kw)


class PatientForce(Fixture):
    """A scripted patient force at a point of the head: f(t) = amplitude * shape(t) * direction,
    the shape a ``Waveform``; ``dt`` the step the Ornstein-Uhlenbeck shape advances by."""

    def __init__(self, waveform: Waveform, amplitude: float, direction: Vec3, local_point: Vec3, *,
                 seed: int = 0, dt: float = 1e-3, link: str = "head") -> None:
        norm = math.sqrt(sum(c * c for c in direction))
        if norm == 0.0:
            raise ValueError("patient force direction must not be the zero vector")
        self.waveform = waveform
        self.profile = waveform.profile
        self.amplitude = amplitude
        self.direction = (direction[0] / norm, direction[1] / norm, direction[2] / norm)
        self.local_point = local_point
        self.link = link
        self.dt = dt
        self._rng = np.random.default_rng(seed)
        self._x = 0.0
        self._t_ou = waveform.start

    def shape(self, t: float) -> float:
        w = self.waveform
        u = t - w.start
        if u < 0.0:
            return 0.0
        p = w.profile
        if p in ("push", "hold_release"):
            fall = 1e-9 if p == "hold_release" else w.fall
            if u < w.rise:
                return u / w.rise
            u -= w.rise
            if u < w.hold:
                return 1.0
            return max(0.0, 1.0 - (u - w.hold) / fall)
        if u >= w.duration:
            return 0.0
        if p == "step":
            return 1.0
        if p == "ramp":
            return min(1.0, u / w.rise)
        if p == "tremor":
            return math.sin(2.0 * math.pi * w.frequency * u)
        if p == "spasm":
            n = int(u // w.period)
            v = u - n * w.period
            return math.sin(math.pi * v / w.width) if n < w.count and v < w.width else 0.0
        # Ornstein-Uhlenbeck, advanced in dt steps up to t (called once per tick)
        a = math.exp(-self.dt / w.tau)
        while self._t_ou < t:
            self._x = a * self._x + math.sqrt(1.0 - a * a) * float(self._rng.standard_normal())
            self._t_ou += self.dt
        return self._x

    def force(self, point_world: Vec3, t: float) -> Vec3:
        s = self.amplitude * self.shape(t)
        d = self.direction
        return (s * d[0], s * d[1], s * d[2])


def head_centre(profile: Profile) -> Vec3:
    """The phantom's centre in the head link frame (where patient forces act by default)."""
    return (0.0, 0.0, profile.number("geometry.head_com_height") - profile.number("geometry.q2_axis_height"))


def build_fixture(kind: str, params: dict[str, Any], profile: Profile, seed: int, dt: float) -> Fixture:
    """One fixture from a scenario's table (rig/scenario.py FIXTURE_TYPES), defaults from the profile.

    The spring phantom and the patient are the orthosis's (its head, its neck): a device with its
    own URDF (``device.urdf``) is refused them in one line; pushes and forces act there on the end
    effector's link at the ``attachment`` the scenario gives."""
    if profile.urdf is not None:
        return _file_device_fixture(kind, params, profile, seed, dt)
    if kind == "spring_phantom":
        return SpringPhantom.from_profile(profile, params.get("stiffness"), params.get("pretension"),
                                          params.get("guide"), params.get("attachment"))
    if kind == "patient_push":
        return PatientPush(stiffness=params["stiffness"], start=params["start"], rise=params["rise"],
                           hold=params["hold"], fall=params["fall"],
                           local_point=params.get("attachment", head_centre(profile)))
    if kind == "patient_force":
        # ``link``: the plant's link the force acts on (the head by default; rig/safety.py pushes
        # the exoskeleton's "hand", at the F/T sensor's handle); the attachment in its frame
        point = params["attachment"] if "attachment" in params else head_centre(profile)
        return PatientForce(Waveform.from_params(params), params["amplitude"],
                            params.get("direction", (0.0, 1.0, 0.0)), point, seed=seed, dt=dt,
                            link=str(params.get("link", "head")))
    if kind == "patient":
        return Patient(HeadSegment.from_profile(profile, params.get("body_mass")), Neck.from_profile(profile),
                       str(params.get("posture", "holding")), float(params.get("start", 0.0)))
    raise ValueError(f"fixture type {kind!r}: expected spring_phantom, patient_push, patient_force "
                     "or patient")


def _file_device_fixture(kind: str, params: dict[str, Any], profile: Profile, seed: int,
                         dt: float) -> Fixture:
    from sim.urdf import end_effector_link

    if kind in ("spring_phantom", "patient"):
        raise ProfileError(f"{profile.path}: a {kind} fixture is the cervical orthosis's (its head "
                           f"phantom and neck); device {profile.name} has none: use patient_push or "
                           f"patient_force with an attachment")
    if "attachment" not in params:
        raise ProfileError(f"{profile.path}: a {kind} on device {profile.name} needs an attachment: the "
                           f"point (m) in the frame of its end-effector link {end_effector_link(profile)!r}")
    link = end_effector_link(profile)
    if kind == "patient_push":
        return PatientPush(stiffness=params["stiffness"], start=params["start"], rise=params["rise"],
                           hold=params["hold"], fall=params["fall"], local_point=params["attachment"],
                           link=link)
    if kind == "patient_force":
        return PatientForce(Waveform.from_params(params), params["amplitude"],
                            params.get("direction", (0.0, 1.0, 0.0)), params["attachment"], seed=seed,
                            dt=dt, link=link)
    raise ValueError(f"fixture type {kind!r}: expected patient_push or patient_force")


@dataclass(frozen=True)
class HeadSegment:
    """A rigid body carried by the head link (the patient's head in the head holder)."""

    mass: float  # kg
    com: Vec3  # m, in the head link frame (at the q2 axis)
    inertia: Vec3  # kg.m^2 about the CoM: about x (lateral bending), y (flexion), z (axial)

    @classmethod
    def from_profile(cls, profile: Profile, body_mass: float | None = None) -> HeadSegment:
        """de Leva's head (vertex to C7) for a body mass: the C7 end on the q1 axis."""
        p = "patient"
        bm = body_mass if body_mass is not None else profile.number(f"{p}.body_mass", positive=True)
        m = bm * profile.number(f"{p}.head_mass_fraction", positive=True)
        length = profile.number(f"{p}.head_length", positive=True)
        above_c7 = length * (1.0 - profile.number(f"{p}.head_com_fraction", positive=True))
        rs, rt, rl = (r * length for r in profile.vector(f"{p}.head_gyration", 3))
        h2 = profile.number("geometry.q2_axis_height", positive=True)
        return cls(m, (0.0, 0.0, above_c7 - h2), (m * rs * rs, m * rt * rt, m * rl * rl))


POSTURES = ("relaxed", "holding", "resisting")


@dataclass(frozen=True)
class Neck:
    """The patient's neck about the orthosis's two axes (per joint: lateral, flexion)."""

    stiffness: tuple[float, float]  # N.m/rad, passive
    damping: tuple[float, float]  # N.m.s/rad, passive
    active_stiffness: tuple[float, float]  # N.m/rad, a resisting patient's co-contraction
    active_damping: tuple[float, float]

    @classmethod
    def from_profile(cls, profile: Profile) -> Neck:
        def pair(key: str) -> tuple[float, float]:
            v = profile.vector(f"patient.{key}", 2)
            return (v[0], v[1])

        return cls(pair("neck_stiffness"), pair("neck_damping"), pair("active_stiffness"),
                   pair("active_damping"))


class Patient(Fixture):
    """A patient in the orthosis: the head's mass (added to the head link), the neck's
    passive stiffness and damping about neutral, and the patient's postural control:

    - ``relaxed``: the muscles are off; the passive neck alone acts, and it is softer
      than the head's gravity (m g h), so a relaxed head falls unless the device holds it;
    - ``holding``: the patient carries the head's weight (the torque -g_head(q)) and
      lets the orthosis guide it against the passive neck;
    - ``resisting``: holding, and co-contracting toward neutral (active stiffness and
      damping on top of the passive ones).

    Joint torques, not a Cartesian force: ``joint_torque`` gives what the neck applies;
    the interaction torque the orthosis feels (the plant's ``tau_ext``) is that plus the
    head's gravity torque, which the plant's own gravity applies to the head's mass.
    """

    def __init__(self, head: HeadSegment, neck: Neck, posture: str, start: float = 0.0,
                 link: str = "head") -> None:
        if posture not in POSTURES:
            raise ValueError(f"patient posture {posture!r}: expected one of {', '.join(POSTURES)}")
        self.head = head
        self.neck = neck
        self.posture = posture
        self.start = start
        self.local_point = head.com
        self.link = link

    def force(self, point_world: Vec3, t: float) -> Vec3:
        return (0.0, 0.0, 0.0)

    def joint_torque(self, q: tuple[float, ...], dq: tuple[float, ...],
                     gravity: tuple[float, ...], t: float) -> tuple[float, float]:
        """The neck's torque on the head (N.m per joint); ``gravity`` the head's gravity torque."""
        n = self.neck
        out = [-n.stiffness[j] * q[j] - n.damping[j] * dq[j] for j in (0, 1)]
        if self.posture != "relaxed" and t >= self.start:
            for j in (0, 1):
                out[j] -= gravity[j]
                if self.posture == "resisting":
                    out[j] -= n.active_stiffness[j] * q[j] + n.active_damping[j] * dq[j]
        return (out[0], out[1])
