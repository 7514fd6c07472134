"""The upper-limb exoskeleton of [FSMC-exo] with its wearer's arm, in PyBullet.

Standalone: built from ``virtual_device/profiles/upper_limb_exoskeleton.toml`` and not yet
wired into the rig's loop (issue 15, a later step). docs/exoskeleton.md has the model, its
sources and the derivation of the gravity balance.

Frames: world z up, x forward, y to the subject's left; the right arm hangs along -z from the
shoulder centre (the origin) in the zero pose. Seven revolute joints in series: three at the
shoulder centre, two at the elbow centre, two at the wrist centre. Every link frame has the
world's orientation in the zero pose and its origin at its joint's centre, so a joint's axis
and a link's centre of mass are written in zero-pose world coordinates.

The body is de Leva 1996 (J Biomech 29:1223-1230, Tables 1 and 4) scaled to the subject; the
exoskeleton's links add their masses on the same long axes. The plant steps at the profile's
1 ms with torque control: PyBullet's default velocity motors are disabled (zero force), every
damping is zero, and the URDF's limits are the mechanical end stops.

Gravity balance (the paper's auxiliary links and zero-free-length springs): a spring per
balanced segment from a point ``a`` above its proximal joint to a point ``r`` along it. With
the segment's first moment M (its own mass and everything distal, about the proximal joint) the
gravity potential is g M (u . z) for the segment's direction u, the spring's is
k (a^2 + r^2 - 2 a r u . z) / 2, so k a r = M g cancels gravity in every pose. A real spring
has a free length l0 and a mis-set stiffness (1 + e) k: its torque is (1 + e)(1 - l0/|s|) times
the ideal one, |s| the spring's length.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pybullet as pb

from sim.fixtures import Fixture, Patient
from sim.plant import Plant
from virtual_device.profile import Profile, ProfileError

GRAVITY = 9.81
Vec = npt.NDArray[np.float64]
SITES = ("shoulder", "elbow", "wrist")
SEGMENTS = ("upper_arm", "forearm", "hand")
DRIVES = ("servo", "bldc")


@dataclass(frozen=True)
class Joint:
    name: str
    site: str  # shoulder, elbow or wrist
    axis: tuple[float, float, float]  # unit vector, zero-pose world frame
    lower: float  # rad
    upper: float  # rad
    drive: str  # servo or bldc


@dataclass(frozen=True)
class Link:
    """The body a joint moves (its child): the wearer's segment and/or exoskeleton parts."""

    name: str
    segment: str  # the body segment whose long axis carries the link's CoM
    mass: float  # kg
    com: float  # m, along the segment's axis from its proximal joint centre (down in the zero pose)
    inertia: tuple[float, float, float]  # kg.m^2 about the CoM, link axes (x fwd, y left, z up)


@dataclass(frozen=True)
class Spring:
    """A zero-free-length balancer of one segment: anchor ``a`` above the proximal joint centre,
    attachment ``r`` along the segment; ``k`` as set, ``free_length`` the real spring's."""

    segment: str
    anchor: float  # a (m)
    attachment: float  # r (m)
    k: float  # N/m as set
    k_ideal: float  # N/m: M g / (a r)
    free_length: float  # m


@dataclass(frozen=True)
class HumanSegment:
    name: str
    mass: float
    length: float
    com: float
    gyration: tuple[float, float, float]  # radii (m) about the link's x, y, z axes


def _vec3(profile: Profile, key: str) -> tuple[float, float, float]:
    x, y, z = profile.vector(key, 3)
    return (x, y, z)


def human_segments(profile: Profile) -> dict[str, HumanSegment]:
    """The wearer's upper arm, forearm and hand from de Leva 1996 (masses from the body mass,
    lengths scaled by stature from Table 1's male means)."""
    body = profile.number("subject.body_mass", positive=True)
    scale = profile.number("subject.stature", positive=True) / profile.number(
        "anthropometry.reference_stature", positive=True)
    out: dict[str, HumanSegment] = {}
    for seg in SEGMENTS:
        a = f"anthropometry.{seg}"
        length = profile.number(f"{a}_length", positive=True) * scale
        frac = profile.number(f"{a}_com_fraction", positive=True)
        sag, trans, longi = profile.vector(f"{a}_gyration", 3)
        # de Leva's axes are those of the anatomical position (palm forward); here the forearm
        # and hand are in mid pronation (palm toward the trunk), so their sagittal and transverse
        # axes are the link's y and x
        rx, ry = (sag, trans) if seg == "upper_arm" else (trans, sag)
        out[seg] = HumanSegment(seg, body * profile.number(f"{a}_mass_fraction", positive=True),
                                length, frac * length, (rx * length, ry * length, longi * length))
    return out


def _combine(parts: Sequence[tuple[float, float, tuple[float, float, float]]]
             ) -> tuple[float, float, tuple[float, float, float]]:
    """(mass, com along the axis, inertia about the com) of parts on one long axis."""
    m = sum(p[0] for p in parts)
    c = sum(p[0] * p[1] for p in parts) / m
    shift = sum(p[0] * (p[1] - c) ** 2 for p in parts)
    ixx = sum(p[2][0] for p in parts) + shift
    iyy = sum(p[2][1] for p in parts) + shift
    izz = sum(p[2][2] for p in parts)
    return m, c, (ixx, iyy, izz)


def _rod(m: float, length: float, radius: float) -> tuple[float, float, tuple[float, float, float]]:
    """A thin tube bar of the segment's length, CoM at mid segment ([E] profile exo_links)."""
    t = m * length**2 / 12.0
    return (m, 0.5 * length, (t, t, m * radius**2))


def _lump(m: float, at: float, radius: float) -> tuple[float, float, tuple[float, float, float]]:
    """A housing at a joint centre: a solid sphere of the bars' radius ([E])."""
    i = 0.4 * m * radius**2
    return (m, at, (i, i, i))


def _human(h: HumanSegment) -> tuple[float, float, tuple[float, float, float]]:
    return (h.mass, h.com, (h.mass * h.gyration[0] ** 2, h.mass * h.gyration[1] ** 2,
                            h.mass * h.gyration[2] ** 2))


@dataclass(frozen=True)
class ExoModel:
    """Kinematics, mass distribution and balance of arm + exoskeleton, from the profile."""

    joints: tuple[Joint, ...]
    links: tuple[Link, ...]  # links[i] is moved by joints[i]
    lengths: dict[str, float]  # upper_arm, forearm, hand (m)
    human: dict[str, HumanSegment]
    springs: tuple[Spring, ...]
    stiffness_error: float

    @classmethod
    def from_profile(cls, profile: Profile) -> ExoModel:
        names = profile.joints
        if len(names) != 7:
            raise ProfileError(f"{profile.path}: device.joints: the exoskeleton model has 7 joints "
                               f"(3 shoulder, 2 elbow, 2 wrist), got {len(names)}")
        joints = []
        for n in names:
            site = str(profile[f"{n}.site"])
            if site not in SITES:
                raise ProfileError(f"{profile.path}: {n}.site: expected one of {', '.join(SITES)}, "
                                   f"got {site!r}")
            axis = _vec3(profile, f"{n}.axis")
            norm = math.sqrt(sum(a * a for a in axis))
            if abs(norm - 1.0) > 1e-9:
                raise ProfileError(f"{profile.path}: {n}.axis: expected a unit vector, |axis| = {norm:g}")
            lo, hi = profile.vector(f"{n}.limits", 2)
            if not lo < hi:
                raise ProfileError(f"{profile.path}: {n}.limits: expected [lower, upper] with "
                                   f"lower < upper, got [{lo}, {hi}]")
            drive = str(profile[f"{n}.drive"])
            if drive not in DRIVES:
                raise ProfileError(f"{profile.path}: {n}.drive: expected one of {', '.join(DRIVES)}, "
                                   f"got {drive!r}")
            joints.append(Joint(n, site, axis, math.radians(lo), math.radians(hi), drive))
        sites = [j.site for j in joints]
        if sites != ["shoulder"] * 3 + ["elbow"] * 2 + ["wrist"] * 2:
            raise ProfileError(f"{profile.path}: <joint>.site: expected 3 shoulder, 2 elbow and "
                               f"2 wrist joints in that order, got {sites}")
        human = human_segments(profile)
        lengths = {s: human[s].length for s in SEGMENTS}
        e = "exo_links"
        rad = profile.number(f"{e}.link_radius", positive=True)

        def mass(key: str) -> float:
            return profile.number(f"{e}.{key}", positive=True)

        lu, lf = lengths["upper_arm"], lengths["forearm"]
        parts: list[tuple[str, str, list[tuple[float, float, tuple[float, float, float]]]]] = [
            ("shoulder_ring", "upper_arm", [_lump(0.5 * mass("shoulder_mass"), 0.0, rad)]),
            ("shoulder_yoke", "upper_arm", [_lump(0.5 * mass("shoulder_mass"), 0.0, rad)]),
            ("upper_arm", "upper_arm", [_human(human["upper_arm"]), _rod(mass("upper_arm_mass"), lu, rad),
                                        _lump(mass("elbow_mass"), lu, rad)]),
            ("forearm_bar", "forearm", [_rod(mass("forearm_mass"), lf, rad)]),
            ("forearm", "forearm", [_human(human["forearm"]), _lump(mass("wrist_mass"), lf, rad)]),
            ("wrist_cross", "hand", [_lump(mass("wrist_cross_mass"), 0.0, rad)]),
            ("hand", "hand", [_human(human["hand"]),
                              _lump(mass("hand_mass"), human["hand"].com, rad)]),
        ]
        links = tuple(Link(n, seg, *_combine(p)) for n, seg, p in parts)
        b = "balance"
        balanced = profile["balance.segments"]
        if not isinstance(balanced, list) or not all(s in SEGMENTS for s in balanced):
            raise ProfileError(f"{profile.path}: balance.segments: expected a list of "
                               f"{', '.join(SEGMENTS)}, got {balanced!r}")
        err = profile.number(f"{b}.stiffness_error", min_value=-0.99)
        l0 = profile.number(f"{b}.free_length", min_value=0.0)
        model = cls(tuple(joints), links, lengths, human, (), err)
        springs = []
        for seg in balanced:
            a = profile.number(f"{b}.{seg}_anchor", positive=True)
            r = profile.number(f"{b}.{seg}_attachment", positive=True)
            if abs(a - r) <= l0:
                raise ProfileError(f"{profile.path}: balance.{seg}_anchor: |a - r| = {abs(a - r):g} m "
                                   f"must exceed the free length {l0:g} m (the spring would go slack)")
            k = model.first_moment(seg) * GRAVITY / (a * r)
            springs.append(Spring(seg, a, r, (1.0 + err) * k, k, l0))
        return cls(tuple(joints), links, lengths, human, tuple(springs), err)

    # -- mass distribution -------------------------------------------------------------------
    @property
    def total_mass(self) -> float:
        return sum(link.mass for link in self.links)

    def first_moment(self, segment: str) -> float:
        """M (kg.m): the segment's links about its proximal joint centre, plus every distal
        link's mass at the segment's distal end."""
        order = SEGMENTS.index(segment)
        own = sum(link.mass * link.com for link in self.links if link.segment == segment)
        distal = sum(link.mass for link in self.links if SEGMENTS.index(link.segment) > order)
        return own + distal * (self.lengths[segment] if order < 2 else 0.0)

    # -- kinematics --------------------------------------------------------------------------
    def site_offset(self, site: str) -> Vec:
        """Zero-pose position of a joint centre (m)."""
        down = {"shoulder": 0.0, "elbow": self.lengths["upper_arm"],
                "wrist": self.lengths["upper_arm"] + self.lengths["forearm"]}[site]
        return np.array([0.0, 0.0, -down])

    def frames(self, q: Sequence[float]) -> tuple[list[Vec], list[Vec], list[npt.NDArray[np.float64]]]:
        """(joint centres, world joint axes, link rotations) at q."""
        if len(q) != len(self.joints):
            raise ValueError(f"expected {len(self.joints)} joint angles, got {len(q)}")
        rot = np.eye(3)
        pos = np.zeros(3)
        prev = self.site_offset("shoulder")
        centres, axes, rots = [], [], []
        for j, qj in zip(self.joints, q, strict=True):
            here = self.site_offset(j.site)
            pos = pos + rot @ (here - prev)
            prev = here
            axis = rot @ np.array(j.axis)
            centres.append(pos)
            axes.append(axis)
            rot = rot @ _rotation(np.array(j.axis), qj)
            rots.append(rot)
        return centres, axes, rots

    def coms(self, q: Sequence[float]) -> list[Vec]:
        centres, _, rots = self.frames(q)
        return [c + r @ np.array([0.0, 0.0, -link.com])
                for c, r, link in zip(centres, rots, self.links, strict=True)]

    def directions(self, q: Sequence[float]) -> dict[str, Vec]:
        """Each segment's unit direction, proximal to distal (down in the zero pose)."""
        return self._directions(self.frames(q)[2])

    def _directions(self, rots: list[npt.NDArray[np.float64]]) -> dict[str, Vec]:
        last = {s: max(i for i, link in enumerate(self.links) if link.segment == s) for s in SEGMENTS}
        return {s: rots[i] @ np.array([0.0, 0.0, -1.0]) for s, i in last.items()}

    # -- gravity and balance -----------------------------------------------------------------
    def gravity_torque(self, q: Sequence[float]) -> Vec:
        """G(q) = dV/dq (N.m): the joint torques that hold the arm still against gravity (what
        inverse dynamics at rest returns), from every link's CoM."""
        centres, axes, _ = self.frames(q)
        com = self.coms(q)
        z = np.array([0.0, 0.0, 1.0])
        out = np.zeros(len(self.joints))
        for j in range(len(self.joints)):
            for i in range(j, len(self.links)):
                out[j] += self.links[i].mass * GRAVITY * float(z @ np.cross(axes[j], com[i] - centres[j]))
        return out

    def _segment_torque(self, axes: list[Vec], u: Vec, segment: str, scale: float) -> Vec:
        """scale * z . (axis_j x u) over the joints proximal to the segment (zero elsewhere)."""
        order = SEGMENTS.index(segment)
        out = np.zeros(len(self.joints))
        for j, joint in enumerate(self.joints):
            if SITES.index(joint.site) <= order:
                ax = axes[j]
                out[j] = scale * float(ax[0] * u[1] - ax[1] * u[0])  # z . (axis x u)
        return out

    @staticmethod
    def _length(spring: Spring, c: float) -> float:
        a, r = spring.anchor, spring.attachment
        return math.sqrt(max(a * a + r * r - 2.0 * a * r * c, 0.0))

    def spring_length(self, q: Sequence[float], spring: Spring) -> float:
        """|s| (m): anchor a above the proximal joint centre to the attachment r along the segment."""
        return self._length(spring, float(self.directions(q)[spring.segment][2]))

    def balance_torque(self, q: Sequence[float], *, ideal: bool = False) -> Vec:
        """The springs' torques on the joints (N.m, same sign convention as gravity_torque: the
        ideal balance of a segment returns exactly its share of G). ``ideal``: zero free length
        and the ideal stiffness; otherwise the profile's free length and stiffness error."""
        _, axes, rots = self.frames(q)
        dirs = self._directions(rots)
        out = np.zeros(len(self.joints))
        for s in self.springs:
            u = dirs[s.segment]
            a, r = s.anchor, s.attachment
            if ideal:
                scale = s.k_ideal * a * r
            else:
                length = self._length(s, float(u[2]))
                tension = s.k * max(length - s.free_length, 0.0)
                # T a r / |s|: the spring's moment per unit z . (axis x u); |s| >= |a - r| > l0
                scale = tension * a * r / length
            out += self._segment_torque(axes, u, s.segment, scale)
        return out

    def balance_error_fraction(self, q: Sequence[float], spring: Spring) -> float:
        """1 - tau_real / tau_ideal of one spring: -e + (1 + e) l0 / |s| (docs/exoskeleton.md)."""
        return 1.0 - (1.0 + self.stiffness_error) * (1.0 - spring.free_length / self.spring_length(q, spring))

    def unbalanced_torque(self, q: Sequence[float]) -> Vec:
        """The gravity torque of the segments without a spring (the hand, with the profile's
        balance): what the ideal balance leaves to the motors."""
        _, axes, rots = self.frames(q)
        dirs = self._directions(rots)
        balanced = {s.segment for s in self.springs}
        out = np.zeros(len(self.joints))
        for seg in SEGMENTS:
            if seg not in balanced:
                out += self._segment_torque(axes, dirs[seg], seg, self.first_moment(seg) * GRAVITY)
        return out

    def potential_energy(self, q: Sequence[float], *, springs: str | None = None) -> float:
        """Gravity's potential energy (J, zero at the shoulder's height), plus the springs'
        (``springs`` "real" or "ideal", as in ``balance_torque``)."""
        v = sum(link.mass * GRAVITY * float(c[2]) for link, c in zip(self.links, self.coms(q), strict=True))
        for s in self.springs if springs is not None else ():
            length = self.spring_length(q, s)
            if springs == "ideal":
                v += 0.5 * s.k_ideal * length * length
            else:
                x = max(length - s.free_length, 0.0)
                v += 0.5 * s.k * x * x
        return v


def _rotation(axis: Vec, angle: float) -> npt.NDArray[np.float64]:
    """Rodrigues' rotation matrix about a unit axis."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    out: npt.NDArray[np.float64] = np.eye(3) + s * k + (1.0 - c) * (k @ k)
    return out


# -- the drives ------------------------------------------------------------------------------
@dataclass(frozen=True)
class DriveLimits:
    """Torque a joint's drive can give at the joint (N.m), losses included."""

    rated: float
    peak: float


def bowden_efficiency(profile: Profile) -> float:
    """Capstan law over the housing's total bend: exp(-mu theta)."""
    return math.exp(-profile.number("bowden.friction_coefficient", min_value=0.0)
                    * profile.number("bowden.wrap_angle", min_value=0.0))


def bowden_stiffness(profile: Profile) -> float:
    """Torsional stiffness of a preloaded pull-pull cable pair at the joint (N.m/rad):
    2 r^2 E A / (L (1 + housing)), A = pi d^2 / 4."""
    b = "bowden"
    r = profile.number(f"{b}.pulley_radius", positive=True)
    d = profile.number(f"{b}.cable_diameter", positive=True)
    area = math.pi * d * d / 4.0
    return (2.0 * r * r * profile.number(f"{b}.cable_modulus", positive=True) * area
            / (profile.number(f"{b}.cable_length", positive=True)
               * (1.0 + profile.number(f"{b}.housing_compliance", min_value=0.0))))


def drive_limits(profile: Profile, joint: Joint) -> DriveLimits:
    """Servo joints: motor torque x 40 x gearhead efficiency x cable efficiency; wrist joints:
    the JGA25's output torques."""
    if joint.drive == "servo":
        k = (profile.number("gearhead.ratio", positive=True)
             * profile.number("gearhead.efficiency", positive=True) * bowden_efficiency(profile))
        return DriveLimits(k * profile.number("servo.rated_torque", positive=True),
                           k * profile.number("servo.peak_torque", positive=True))
    return DriveLimits(profile.number("wrist_motor.rated_torque", positive=True),
                       profile.number("wrist_motor.stall_torque", positive=True))


# -- URDF and the PyBullet plant -------------------------------------------------------------
def build_urdf(model: ExoModel, profile: Profile | None = None) -> str:
    """URDF of the arm with the exoskeleton: one link per joint (the joint's child), link
    frames at the joint centres with the world's orientation in the zero pose. ``effort`` is
    the drive's peak torque when a profile is given (documentation only: PyBullet's torque
    control does not clip at it)."""
    def inertial(link: Link) -> str:
        ixx, iyy, izz = link.inertia
        return (f'<inertial><origin xyz="0 0 {-link.com:.9g}"/><mass value="{link.mass:.9g}"/>'
                f'<inertia ixx="{ixx:.9g}" iyy="{iyy:.9g}" izz="{izz:.9g}" ixy="0" ixz="0" iyz="0"/>'
                f'</inertial>')

    parts = ['<?xml version="1.0"?>', '<robot name="upper_limb_exoskeleton">',
             '  <link name="stand"><inertial><mass value="0"/>'
             '<inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial></link>']
    parent, prev = "stand", model.site_offset("shoulder")
    for joint, link in zip(model.joints, model.links, strict=True):
        here = model.site_offset(joint.site)
        dx, dy, dz = (here - prev).tolist()
        prev = here
        effort = drive_limits(profile, joint).peak if profile is not None else 1000.0
        ax, ay, az = joint.axis
        parts += [
            f'  <joint name="{joint.name}" type="revolute">',
            f'    <parent link="{parent}"/><child link="{link.name}"/>',
            f'    <origin xyz="{dx:.9g} {dy:.9g} {dz:.9g}"/><axis xyz="{ax:g} {ay:g} {az:g}"/>',
            f'    <limit lower="{joint.lower:.9g}" upper="{joint.upper:.9g}" effort="{effort:.6g}" '
            f'velocity="100"/>',
            '    <dynamics damping="0" friction="0"/>',
            '  </joint>',
            f'  <link name="{link.name}">{inertial(link)}</link>',
        ]
        parent = link.name
    parts.append("</robot>\n")
    return "\n".join(parts)


def load_exoskeleton(model: ExoModel, profile: Profile, dt: float, gravity: bool = True,
                     gui: bool = False) -> tuple[int, int]:
    """A PyBullet client holding the model's URDF (fixed base, the URDF's inertias), its gravity
    and time step: (client id, body id)."""
    cid = pb.connect(pb.GUI if gui else pb.DIRECT)
    if cid < 0:
        raise RuntimeError("PyBullet could not connect" + (" (GUI needs a display)" if gui else ""))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "exoskeleton.urdf"
            path.write_text(build_urdf(model, profile))
            body = pb.loadURDF(str(path), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                               physicsClientId=cid)
        pb.setGravity(0, 0, -GRAVITY if gravity else 0.0, physicsClientId=cid)
        pb.setTimeStep(dt, physicsClientId=cid)
    except BaseException:
        pb.disconnect(physicsClientId=cid)  # no client left behind by a model that fails to load
        raise
    return cid, body


class ExoPlant:
    """PyBullet DIRECT model of arm + exoskeleton with torque control at every joint.

    ``balance``: "real" (the profile's springs, free length and stiffness error), "ideal"
    (zero-free-length, ideal stiffness) or None (no springs). The springs' torques are
    computed from the state at the start of each step (explicit, at 1 kHz).
    """

    def __init__(self, profile: Profile, *, dt: float | None = None, balance: str | None = "real",
                 gravity: bool = True) -> None:
        if balance not in ("real", "ideal", None):
            raise ValueError(f"balance: expected 'real', 'ideal' or None, got {balance!r}")
        self.model = ExoModel.from_profile(profile)
        self.dt = dt if dt is not None else profile.number("loop.period", positive=True)
        self.balance = balance
        self._cid, self.body = load_exoskeleton(self.model, profile, self.dt, gravity)
        cid = self._cid
        self.n = pb.getNumJoints(self.body, physicsClientId=cid)
        self.joints = list(range(self.n))
        self.names = [pb.getJointInfo(self.body, j, physicsClientId=cid)[1].decode() for j in self.joints]
        for j in [-1, *self.joints]:
            pb.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              physicsClientId=cid)
        # torque control: the default velocity motors would hold every joint (their force to 0)
        pb.setJointMotorControlArray(self.body, self.joints, pb.VELOCITY_CONTROL,
                                     targetVelocities=[0.0] * self.n, forces=[0.0] * self.n,
                                     physicsClientId=cid)
        self.t = 0.0
        self._read()

    def _read(self) -> None:
        s = pb.getJointStates(self.body, self.joints, physicsClientId=self._cid)
        self.q = tuple(x[0] for x in s)
        self.qd = tuple(x[1] for x in s)

    def reset(self, q: Sequence[float], qd: Sequence[float] | None = None) -> None:
        for j, v, w in zip(self.joints, q, qd if qd is not None else [0.0] * self.n, strict=True):
            pb.resetJointState(self.body, j, v, w, physicsClientId=self._cid)
        self.t = 0.0
        self._read()

    def spring_torque(self) -> Vec:
        if self.balance is None:
            return np.zeros(self.n)
        return self.model.balance_torque(self.q, ideal=self.balance == "ideal")

    def step(self, tau: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Apply the joint torques ``tau`` (N.m, at the joints) and the springs' for one step;
        return (q, qd) at its end."""
        if len(tau) != self.n:
            raise ValueError(f"expected {self.n} joint torques, got {len(tau)}")
        applied = (np.asarray(tau, dtype=float) + self.spring_torque()).tolist()
        pb.setJointMotorControlArray(self.body, self.joints, pb.TORQUE_CONTROL, forces=applied,
                                     physicsClientId=self._cid)
        pb.stepSimulation(physicsClientId=self._cid)
        self.t += self.dt
        self._read()
        return self.q, self.qd

    def inverse_dynamics(self, q: Sequence[float], qd: Sequence[float] | None = None,
                         qdd: Sequence[float] | None = None) -> Vec:
        zeros = [0.0] * self.n
        tau = pb.calculateInverseDynamics(self.body, list(q), list(qd or zeros), list(qdd or zeros),
                                          physicsClientId=self._cid)
        return np.asarray(tau, dtype=float)

    def kinetic_energy(self) -> float:
        m = np.asarray(pb.calculateMassMatrix(self.body, list(self.q), physicsClientId=self._cid))
        v = np.asarray(self.qd)
        return 0.5 * float(v @ m @ v)

    def energy(self) -> float:
        """Kinetic + gravity's potential + the springs' (when they are on), J."""
        return self.kinetic_energy() + self.model.potential_energy(self.q, springs=self.balance)

    def link_masses(self) -> list[float]:
        return [float(pb.getDynamicsInfo(self.body, j, physicsClientId=self._cid)[0]) for j in self.joints]

    def joint_limits(self) -> list[tuple[float, float]]:
        out = []
        for j in self.joints:
            info = pb.getJointInfo(self.body, j, physicsClientId=self._cid)
            out.append((float(info[8]), float(info[9])))
        return out

    def joint_types(self) -> list[int]:
        return [int(pb.getJointInfo(self.body, j, physicsClientId=self._cid)[2]) for j in self.joints]

    def close(self) -> None:
        if self._cid >= 0:
            pb.disconnect(physicsClientId=self._cid)
            self._cid = -1


# -- the rig's plant interface -----------------------------------------------------------------
class ExoskeletonPlant(Plant):
    """The exoskeleton with the interface the rig's loop uses (sim/plant.py ``Plant``): ``q``,
    ``dq``, ``tau_ext``, ``tau_friction``, ``ee``, ``step(tau)``, ``reset``, ``add_fixture``,
    ``ground_truth``, ``close``, ``set_locked``; ``Plant(profile, dt, ...)`` builds one for a
    profile of the torque-drive class (sim/plant.py).

    ``step(tau)`` takes the joint torques the drives give (N.m at the joints, after the chain's
    efficiency: ``TorqueDevice.actuate``) and adds the gravity balance's springs (the profile's
    real springs, from the state at the step's start). The plant has no joint friction of its
    own: the chain's losses are the device's transmission efficiency, so ``tau_friction`` is
    zero. ``ee`` is the handle (the F/T sensor's origin: the hand's CoM, where the palm grips
    it [E]); ``handle_wrench`` the fixtures' wrench on the hand link in the sensor's frame
    (the hand link's axes), the moments about the handle: what the Nano25 reads.
    """

    q: tuple[float, ...]
    dq: tuple[float, ...]
    tau_friction: tuple[float, ...]

    def __init__(self, profile: Profile, dt: float, gui: bool = False,
                 fixtures: list[Fixture] | None = None, balance: str | None = "real") -> None:
        if balance not in ("real", "ideal", None):
            raise ValueError(f"balance: expected 'real', 'ideal' or None, got {balance!r}")
        self._cid = -1
        if any(isinstance(f, Patient) for f in fixtures or []):
            raise ProfileError(f"{profile.path}: a patient fixture is the orthosis's (a head in its head "
                               f"holder); device {profile.name} has none")
        self.model = ExoModel.from_profile(profile)
        self.dt = dt
        self.balance = balance
        self._cid, self.body = load_exoskeleton(self.model, profile, dt, gui=gui)
        cid = self._cid
        self.n = pb.getNumJoints(self.body, physicsClientId=cid)
        self.joints = list(range(self.n))
        self.link_index = {pb.getJointInfo(self.body, j, physicsClientId=cid)[12].decode(): j
                           for j in self.joints}
        for j in [-1, *self.joints]:
            pb.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              physicsClientId=cid)
        self._zero_tau = (0.0,) * self.n
        self._zeros = [0.0] * self.n
        self._locked = [False] * self.n
        self._apply_locks()
        self.head = self.link_index["hand"]
        self._handle = (0.0, 0.0, -self.model.links[self.head].com)
        self._axes = [j.axis for j in self.model.joints]
        # the springs: (segment's last link, a, r, k, l0, the joints proximal to it)
        last = {s: max(i for i, link in enumerate(self.model.links) if link.segment == s) for s in SEGMENTS}
        self._springs = []
        for s in self.model.springs if balance is not None else ():
            order = SEGMENTS.index(s.segment)
            prox = [j for j, jt in enumerate(self.model.joints) if SITES.index(jt.site) <= order]
            k, l0 = (s.k_ideal, 0.0) if balance == "ideal" else (s.k, s.free_length)
            self._springs.append((last[s.segment], s.anchor, s.attachment, k, l0, prox))
        self._balanced = sorted({j for sp in self._springs for j in sp[5]})
        self._rot_links = sorted({*self._balanced, *(sp[0] for sp in self._springs), self.head})
        self.fixtures: list[tuple[Fixture, int]] = []
        for f in fixtures or []:
            self.add_fixture(f)
        self.t = 0.0
        self.tau_friction = self._zero_tau
        self.ee: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.handle_wrench: tuple[float, ...] = (0.0,) * 6
        self._tau_ext = self._zero_tau
        self._tau_motor = self._zero_tau
        self._tau_spring = self._zero_tau
        self._read()

    # the orthosis's Plant compiles its tick code; this one is plain Python over its 7 joints
    def _read(self) -> None:
        s = pb.getJointStates(self.body, self.joints, physicsClientId=self._cid)
        self.q = tuple(x[0] for x in s)
        self.dq = tuple(x[1] for x in s)

    def _apply_locks(self) -> None:
        pb.setJointMotorControlArray(self.body, self.joints, pb.VELOCITY_CONTROL,
                                     targetVelocities=self._zeros,
                                     forces=[1e3 if lk else 0.0 for lk in self._locked],
                                     physicsClientId=self._cid)

    def add_fixture(self, fixture: Fixture) -> None:
        if isinstance(fixture, Patient):
            raise ValueError("a patient fixture is the orthosis's; the exoskeleton has none")
        super().add_fixture(fixture)

    def _start_of_step(self) -> tuple[float, ...]:
        """The springs' torques, ``ee``, the fixtures' J^T f and the handle's wrench at the
        current state; returns the springs' torques."""
        cid, body = self._cid, self.body
        ls = pb.getLinkStates(body, self.joints, computeForwardKinematics=1, physicsClientId=cid)
        mat = pb.getMatrixFromQuaternion
        rots = {i: mat(ls[i][5]) for i in self._rot_links}
        hand = ls[self.head]
        hp, _ = pb.multiplyTransforms(hand[4], hand[5], self._handle, (0, 0, 0, 1))
        self.ee = (hp[0], hp[1], hp[2])
        n = self.n
        tau = [0.0] * n
        if self._springs:
            # each balanced joint's world axis (x, y): R_link axis (its own rotation keeps it)
            ax = {}
            for j in self._balanced:
                r, (x, y, z) = rots[j], self._axes[j]
                ax[j] = (r[0] * x + r[1] * y + r[2] * z, r[3] * x + r[4] * y + r[5] * z)
            for link, a, rr, k, l0, prox in self._springs:
                r = rots[link]
                ux, uy, uz = -r[2], -r[5], -r[8]  # the segment's direction: the link's -z
                length = math.sqrt(max(a * a + rr * rr - 2.0 * a * rr * uz, 0.0))
                scale = k * max(length - l0, 0.0) * a * rr / length
                for j in prox:
                    axj = ax[j]
                    tau[j] += scale * (axj[0] * uy - axj[1] * ux)
        ext = [0.0] * n
        wrench = [0.0] * 6
        if self.fixtures:
            qs = list(self.q)
            for fx, link in self.fixtures:
                s = ls[link]
                p, _ = pb.multiplyTransforms(s[4], s[5], fx.local_point, (0, 0, 0, 1))
                f = fx.force(p, self.t)
                if f == (0.0, 0.0, 0.0):
                    continue
                pb.applyExternalForce(body, link, f, p, pb.WORLD_FRAME, physicsClientId=cid)
                jl, _ = pb.calculateJacobian(body, link, fx.local_point, qs, self._zeros, self._zeros,
                                             physicsClientId=cid)
                for j in range(n):
                    ext[j] += jl[0][j] * f[0] + jl[1][j] * f[1] + jl[2][j] * f[2]
                if link == self.head:
                    r = rots[link]  # the hand's rotation (always computed)
                    d = (p[0] - hp[0], p[1] - hp[1], p[2] - hp[2])
                    m = (d[1] * f[2] - d[2] * f[1], d[2] * f[0] - d[0] * f[2], d[0] * f[1] - d[1] * f[0])
                    for i, v in enumerate((f, m)):  # R^T v: the sensor's (the hand link's) axes
                        for c in range(3):
                            wrench[3 * i + c] += r[c] * v[0] + r[3 + c] * v[1] + r[6 + c] * v[2]
        self._tau_ext = tuple(ext)
        self.handle_wrench = tuple(wrench)
        return tuple(tau)

    def step(self, tau: tuple[float, ...]) -> None:
        """Apply the drives' joint torques ``tau`` (N.m) with the springs' and the fixtures'
        forces for one step. Afterwards ``q``, ``dq`` are those at the step's end; ``tau_ext``,
        ``ee`` and ``handle_wrench`` those at its start (the tick's state)."""
        spring = self._tau_spring = self._start_of_step()
        self._tau_motor = tau
        pb.setJointMotorControlArray(self.body, self.joints, pb.TORQUE_CONTROL,
                                     forces=[t + s for t, s in zip(tau, spring, strict=True)],
                                     physicsClientId=self._cid)
        pb.stepSimulation(physicsClientId=self._cid)
        self.t += self.dt
        self._read()

    def reset(self, q: tuple[float, ...], dq: tuple[float, ...] | None = None) -> None:
        super().reset(q, dq)
        self._tau_spring = self._start_of_step()

    @property
    def spring_torque(self) -> tuple[float, ...]:
        """The springs' torques (N.m) the last step applied."""
        return self._tau_spring

    def set_locked(self, j: int, locked: bool) -> None:
        """Lock joint j where it is (a seized gearhead or a jammed cable)."""
        self._locked[j] = locked
        self._apply_locks()

    def set_friction_scale(self, j: int, k: float) -> None:
        raise ProfileError("the exoskeleton's plant has no joint friction of its own (the chain's losses "
                           "are the device's transmission efficiency, virtual_device/drives.py): a "
                           "friction fault has no target on it yet")

    def set_backlash(self, j: int, gap_rad: float) -> None:
        raise ProfileError("the exoskeleton's plant models no gear backlash yet (its Bowden cables are "
                           "preloaded: docs/exoskeleton.md): a backlash fault has no target on it yet")
