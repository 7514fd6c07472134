"""URDF of the 2-DOF orthosis, built from the device profile's numbers.

Frames: world z up, x antero-posterior (forward), y left. q1 (frontal
plane, lateral bending) turns about x at the neck base (origin); q2
(sagittal plane, flexion/extension) about y, ``q2_axis_height`` above it.
The head link carries the phantom (solid sphere) and the head holder.
Reflected rotor inertia N^2 J_rotor is added on each joint's own axis.
"""

from __future__ import annotations

import math

from virtual_device.motor import MotorParams
from virtual_device.profile import Profile


def _inertial(mass: float, z: float, ixx: float, iyy: float, izz: float) -> str:
    return (
        f'<inertial><origin xyz="0 0 {z:.6g}"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>'
    )


def nominal_model(profile: Profile) -> dict[str, float]:
    """The firmware's nominal model (firmware/core/model.h) from the same numbers:
    diagonal inertia at q = 0 about each axis (kg.m^2), gravity coefficients
    (N.m) with g1 = sin q1 (G1_A + G1_B cos q2), g2 = G1_B cos q1 sin q2,
    and the gearbox's Coulomb friction at the joint (N.m)."""
    g = "geometry"
    h2 = profile.number(f"{g}.q2_axis_height", positive=True)
    hc = profile.number(f"{g}.head_com_height", positive=True)
    mf = profile.number(f"{g}.frame_mass", positive=True)
    zf = profile.number(f"{g}.frame_com_height")
    mh = profile.number(f"{g}.head_mass", positive=True)
    r = profile.number(f"{g}.head_radius", positive=True)
    motor = MotorParams.from_profile(profile)
    i_frame = mf * h2**2 / 12.0
    i_head = 0.4 * mh * r**2
    grav = 9.81
    return {
        "MODEL_M1": i_frame + motor.reflected_inertia + mf * zf**2 + i_head + mh * hc**2,
        "MODEL_M2": i_head + motor.reflected_inertia + mh * (hc - h2) ** 2,
        "MODEL_G1_A": grav * (mh * h2 + mf * zf),
        "MODEL_G1_B": grav * mh * (hc - h2),
        "MODEL_FRIC_B": 0.0,
        "MODEL_FRIC_C": motor.coulomb_out,
    }


def build_urdf(profile: Profile) -> str:
    g = "geometry"
    h2 = profile.number(f"{g}.q2_axis_height", positive=True)
    hc = profile.number(f"{g}.head_com_height", positive=True)
    mf = profile.number(f"{g}.frame_mass", positive=True)
    zf = profile.number(f"{g}.frame_com_height")
    mh = profile.number(f"{g}.head_mass", positive=True)
    r = profile.number(f"{g}.head_radius", positive=True)
    lo1, hi1 = (math.radians(v) for v in profile.vector(f"{g}.q1_limits", 2))
    lo2, hi2 = (math.radians(v) for v in profile.vector(f"{g}.q2_limits", 2))
    j_refl = MotorParams.from_profile(profile).reflected_inertia
    i_frame = mf * h2**2 / 12.0  # thin ring segment, [E]
    i_head = 0.4 * mh * r**2  # solid sphere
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
    {_inertial(mh, hc - h2, i_head, i_head + j_refl, i_head)}
  </link>
</robot>
"""
