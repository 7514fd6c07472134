"""URDF of the device: the 2-DOF orthosis's gimbal built from the profile's numbers, or the
file a profile names (``device.urdf``), whose revolute joints, in order, are the device's.

Frames: world z up, x antero-posterior (forward), y left. q1 (frontal
plane, lateral bending) turns about x at the neck base (origin); q2
(sagittal plane, flexion/extension) about y, ``q2_axis_height`` above it.
The head link carries the phantom (solid sphere) and the head holder.
Reflected rotor inertia N^2 J_rotor is added on each joint's own axis.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from sim.fixtures import HeadSegment
from virtual_device.motor import MotorParams
from virtual_device.profile import Profile, ProfileError

#: the generated gimbal's joints (the orthosis); any other device names a URDF file
GIMBAL_JOINTS = 2
#: URDF joint types that turn about an axis (a device joint); "fixed" joints are structure
ROTARY = ("revolute", "continuous")


def _inertial(mass: float, z: float, ixx: float, iyy: float, izz: float) -> str:
    return (
        f'<inertial><origin xyz="0 0 {z:.6g}"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>'
    )


@dataclass(frozen=True)
class Gimbal:
    """The profile's geometry, with the derived inertias (URDF and firmware model agree)."""

    h2: float  # q2 axis above q1 (m)
    hc: float  # head centre above q1 (m)
    mf: float  # frame mass (kg)
    zf: float  # frame centre of mass above q1 (m)
    mh: float  # head mass (kg)
    r: float  # head radius (m)
    j_refl: float  # reflected rotor inertia N^2 J (kg.m^2)

    @classmethod
    def from_profile(cls, profile: Profile) -> Gimbal:
        g = "geometry"
        return cls(
            h2=profile.number(f"{g}.q2_axis_height", positive=True),
            hc=profile.number(f"{g}.head_com_height", positive=True),
            mf=profile.number(f"{g}.frame_mass", positive=True),
            zf=profile.number(f"{g}.frame_com_height"),
            mh=profile.number(f"{g}.head_mass", positive=True),
            r=profile.number(f"{g}.head_radius", positive=True),
            j_refl=MotorParams.from_profile(profile).reflected_inertia,
        )

    @property
    def i_frame(self) -> float:
        return self.mf * self.h2**2 / 12.0  # thin ring segment, [E]

    @property
    def i_head(self) -> float:
        return 0.4 * self.mh * self.r**2  # solid sphere


def nominal_model(profile: Profile) -> dict[str, float]:
    """The firmware's nominal model (firmware/core/model.h) from the same numbers:
    diagonal inertia at q = 0 about each axis (kg.m^2), gravity coefficients
    (N.m) with g1 = sin q1 (G1_A + G1_B cos q2), g2 = G1_B cos q1 sin q2,
    and the gearbox's Coulomb friction at the joint (N.m).

    A device with its own URDF file: MODEL_M{j} the mass matrix's diagonal at q = 0 (the
    reflected rotor inertias included, as the plant has them), G1_A the gravity torque on
    joint 1 with q1 at 90 deg and the others at 0 (m g l for a pendulum, whose g1 = G1_A sin q1
    is then exact), G1_B = 0: the firmware's gravity model is the gimbal's, exact for one joint."""
    if profile.urdf is not None:
        return _file_model(profile)
    gb = Gimbal.from_profile(profile)
    grav = 9.81
    return {
        "MODEL_M1": gb.i_frame + gb.j_refl + gb.mf * gb.zf**2 + gb.i_head + gb.mh * gb.hc**2,
        "MODEL_M2": gb.i_head + gb.j_refl + gb.mh * (gb.hc - gb.h2) ** 2,
        "MODEL_G1_A": grav * (gb.mh * gb.h2 + gb.mf * gb.zf),
        "MODEL_G1_B": grav * gb.mh * (gb.hc - gb.h2),
        "MODEL_FRIC_B": 0.0,
        "MODEL_FRIC_C": MotorParams.from_profile(profile).coulomb_out,
    }


def _head_inertial(gb: Gimbal, payload: HeadSegment | None) -> str:
    """The head link: the phantom (solid sphere) with the reflected rotor inertia of q2,
    plus a payload on the link's z axis (parallel-axis theorem about the joint CoM)."""
    z_h = gb.hc - gb.h2
    if payload is None:
        return _inertial(gb.mh, z_h, gb.i_head, gb.i_head + gb.j_refl, gb.i_head)
    if payload.com[0] != 0.0 or payload.com[1] != 0.0:
        raise ValueError("the head payload's centre of mass must lie on the head link's z axis")
    mp, z_p = payload.mass, payload.com[2]
    m = gb.mh + mp
    z = (gb.mh * z_h + mp * z_p) / m
    shift = gb.mh * (z_h - z) ** 2 + mp * (z_p - z) ** 2
    ixx = gb.i_head + payload.inertia[0] + shift
    iyy = gb.i_head + gb.j_refl + payload.inertia[1] + shift
    izz = gb.i_head + payload.inertia[2]
    return _inertial(m, z, ixx, iyy, izz)


def build_urdf(profile: Profile, payload: HeadSegment | None = None) -> str:
    gb = Gimbal.from_profile(profile)
    h2, mf, zf = gb.h2, gb.mf, gb.zf
    lo1, hi1 = (math.radians(v) for v in profile.vector("geometry.q1_limits", 2))
    lo2, hi2 = (math.radians(v) for v in profile.vector("geometry.q2_limits", 2))
    j_refl, i_frame = gb.j_refl, gb.i_frame
    # the frame turns about x only: keep its tensor physical (ixx <= iyy + izz)
    i_side = max(i_frame, 0.5 * (i_frame + j_refl))
    return f"""<?xml version="1.0"?>
<robot name="cervical_orthosis">
  <link name="collar">
    <inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="frontal" type="revolute">
    <parent link="collar"/><child link="frame"/>
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="{lo1:.9g}" upper="{hi1:.9g}" effort="10" velocity="100"/>
  </joint>
  <link name="frame">
    {_inertial(mf, zf, i_frame + j_refl, i_side, i_side)}
  </link>
  <joint name="sagittal" type="revolute">
    <parent link="frame"/><child link="head"/>
    <origin xyz="0 0 {h2:.6g}"/><axis xyz="0 1 0"/>
    <limit lower="{lo2:.9g}" upper="{hi2:.9g}" effort="10" velocity="100"/>
  </joint>
  <link name="head">
    {_head_inertial(gb, payload)}
  </link>
</robot>
"""


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    limits: tuple[float, float] | None  # rad, revolute only


def urdf_joints(path: Path) -> list[UrdfJoint]:
    """The joints of a URDF file, in file order. ProfileError names the file on a bad one."""
    try:
        root = ET.parse(path).getroot()
    except OSError as err:
        raise ProfileError(f"{path}: cannot read the URDF: {err.strerror}") from None
    except ET.ParseError as err:
        raise ProfileError(f"{path}: not a URDF (XML: {err})") from None
    if root.tag != "robot":
        raise ProfileError(f"{path}: not a URDF: the root element is <{root.tag}>, expected <robot>")
    out = []
    for el in root.findall("joint"):
        name, kind = el.get("name", ""), el.get("type", "")
        parent, child = el.find("parent"), el.find("child")
        lim = el.find("limit")
        limits = None
        if kind == "revolute":
            try:
                limits = (float(lim.get("lower", "0")), float(lim.get("upper", "0"))) if lim is not None \
                    else (0.0, 0.0)
            except ValueError:
                raise ProfileError(f"{path}: joint {name!r}: <limit> lower/upper are not numbers") from None
        out.append(UrdfJoint(name, kind, parent.get("link", "") if parent is not None else "",
                             child.get("link", "") if child is not None else "", limits))
    return out


def device_joints(profile: Profile) -> list[UrdfJoint]:
    """The URDF joints that are the device's joints (the rotary ones, in order), checked against
    ``device.joints`` and the end stops ``geometry.q{j}_limits``. One ProfileError line."""
    names = profile.joints
    path = profile.urdf
    if path is None:
        if len(names) != GIMBAL_JOINTS:
            raise ProfileError(f"{profile.path}: device.joints: {len(names)} joints, but without device.urdf "
                               f"the plant generates the orthosis's {GIMBAL_JOINTS}-joint gimbal; name the "
                               f"device's URDF file in device.urdf")
        return []
    if not path.is_file():
        raise ProfileError(f"{profile.path}: device.urdf: no file {path}")
    joints = urdf_joints(path)
    for jt in joints:
        if jt.type not in (*ROTARY, "fixed"):
            raise ProfileError(f"{path}: joint {jt.name!r} is {jt.type}; the device's joints are revolute "
                               f"(fixed joints may join its structure)")
    rotary = [jt for jt in joints if jt.type in ROTARY]
    got = [jt.name for jt in rotary]
    if got != names:
        raise ProfileError(f"{path}: revolute joints {got} do not match device.joints {names} of "
                           f"{profile.path.name} (same names, same order)")
    for j, jt in enumerate(rotary, start=1):
        key = f"geometry.q{j}_limits"
        lo, hi = (math.radians(v) for v in profile.vector(key, 2))
        if jt.type != "revolute" or jt.limits is None or \
                abs(jt.limits[0] - lo) > 1e-6 or abs(jt.limits[1] - hi) > 1e-6:
            have = (f"[{jt.limits[0]:.6g}, {jt.limits[1]:.6g}] rad" if jt.limits else f"none ({jt.type})")
            raise ProfileError(f"{path}: joint {jt.name!r}: limits {have} differ from {key} "
                               f"{list(profile.vector(key, 2))} deg = [{lo:.6g}, {hi:.6g}] rad; the end "
                               f"stops are the profile's, give the URDF the same")
    return rotary


def end_effector_link(profile: Profile) -> str:
    """The link whose CoM the plant reports as the end effector: the orthosis's head, or the
    child link of the device's last joint in its URDF file."""
    if profile.urdf is None:
        return "head"
    return device_joints(profile)[-1].child


def mass_and_reach(profile: Profile) -> tuple[float, float]:
    """(moving mass in kg, reach in m) of the device, what the simulation's limits scale with
    (rig/scenario.py sim_limits): the orthosis's head and frame and the head's CoM height; for a
    URDF file, every link's mass but the base's, and the sum of the joint offsets and the last
    link's CoM offset (a bound on any CoM's distance from the first axis)."""
    if profile.urdf is None:
        m = profile.number("geometry.head_mass", positive=True) + profile.number("geometry.frame_mass",
                                                                                 min_value=0)
        return m, profile.number("geometry.head_com_height", positive=True)
    path = profile.urdf
    device_joints(profile)
    root = ET.parse(path).getroot()
    children = {el.find("child").get("link") for el in root.findall("joint")}  # type: ignore[union-attr]
    mass = reach = 0.0
    try:
        for link in root.findall("link"):
            if link.get("name") not in children:
                continue
            mel = link.find("inertial/mass")
            mass += float(mel.get("value", "0")) if mel is not None else 0.0
            o = link.find("inertial/origin")
            if o is not None:
                reach = max(reach, math.hypot(*(float(x) for x in o.get("xyz", "0 0 0").split())))
        for el in root.findall("joint")[1:]:
            o = el.find("origin")
            if o is not None:
                reach += math.hypot(*(float(x) for x in o.get("xyz", "0 0 0").split()))
    except ValueError:
        raise ProfileError(f"{path}: a link's <mass value> or an <origin xyz> is not a number") from None
    if mass <= 0.0 or reach <= 0.0:
        raise ProfileError(f"{path}: the moving links have no mass or no extent (mass {mass:g} kg, "
                           f"reach {reach:g} m); give each link an <inertial>")
    return mass, reach


def _file_model(profile: Profile) -> dict[str, float]:
    import pybullet as pb

    from sim.plant import Plant

    plant = Plant(profile, 1e-3)
    try:
        n = len(plant.joints)
        zeros = [0.0] * n
        cid = plant._cid
        mm = pb.calculateMassMatrix(plant.body, zeros, physicsClientId=cid)
        q = [math.pi / 2] + [0.0] * (n - 1)
        g = pb.calculateInverseDynamics(plant.body, q, zeros, zeros, physicsClientId=cid)
        out = {f"MODEL_M{j + 1}": float(mm[j][j]) for j in range(n)}
        out.update(MODEL_G1_A=-float(g[0]), MODEL_G1_B=0.0, MODEL_FRIC_B=0.0,
                   MODEL_FRIC_C=MotorParams.from_profile(profile.for_joint(0)).coulomb_out)
        return out
    finally:
        plant.close()
