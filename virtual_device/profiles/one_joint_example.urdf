<?xml version="1.0"?>
<!-- The one-joint example device (one_joint_example.toml): a pendulum on a revolute joint.
     Written from the profile's [pendulum] numbers, all [E]: mass 0.10 kg, CoM 0.08 m below the
     axis, a thin rod of 0.16 m (m L^2/12 = 2.1333e-4 kg.m^2 about its centre; about its own long
     axis, a 12 mm bar's m r^2/2 ~ 2e-6). Axis +y: positive q swings the bar toward -x.
     The limits are the profile's geometry.q1_limits (+-60 deg); the motor's reflected inertia
     N^2 J is added by the plant (sim/plant.py), not here. -->
<robot name="one_joint_example">
  <link name="base">
    <inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="swing" type="revolute">
    <parent link="base"/><child link="bar"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.04719755" upper="1.04719755" effort="10" velocity="100"/>
  </joint>
  <link name="bar">
    <inertial>
      <origin xyz="0 0 -0.08"/><mass value="0.1"/>
      <inertia ixx="2.1333333e-4" iyy="2.1333333e-4" izz="2e-6" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
</robot>
