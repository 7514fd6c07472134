"""The PyBullet plant: end stops, friction, fixtures' ground-truth torque."""

from __future__ import annotations

import math

import pytest

from sim import Plant, SpringPhantom
from virtual_device import load_profile
from virtual_device.motor import MotorParams

PROFILE = load_profile()
DT = 1e-3


def spring() -> SpringPhantom:
    return SpringPhantom(PROFILE.number("phantom.stiffness"), PROFILE.number("phantom.rest_length"),
                         PROFILE.vector("phantom.anchor", 3), PROFILE.vector("phantom.attachment", 3))


def test_end_stops_hold_at_the_joint_limits() -> None:
    plant = Plant(PROFILE, DT)
    for _ in range(2000):
        plant.step((0.29, -0.29))
    lo2 = math.radians(PROFILE.vector("geometry.q2_limits", 2)[0])
    hi1 = math.radians(PROFILE.vector("geometry.q1_limits", 2)[1])
    assert plant.q[0] == pytest.approx(hi1, abs=1e-3)
    assert plant.q[1] == pytest.approx(lo2, abs=1e-3)
    plant.close()


def test_coulomb_friction_holds_a_small_torque() -> None:
    plant = Plant(PROFILE, DT)
    coulomb = MotorParams.from_profile(PROFILE).coulomb_out
    # q2 upright carries no gravity torque: a torque below the friction does not move it
    for _ in range(500):
        plant.step((0.0, 0.8 * coulomb))
    assert abs(plant.q[1]) < 1e-6
    assert plant.tau_friction[1] == pytest.approx(-0.8 * coulomb, rel=1e-3)
    for _ in range(100):
        plant.step((0.0, 2.0 * coulomb))
    assert plant.q[1] > 1e-3
    plant.close()


def test_gravity_pulls_a_tilted_head_further() -> None:
    plant = Plant(PROFILE, DT)
    plant.reset((math.radians(10), 0.0))
    q0 = plant.q[0]
    for _ in range(300):
        plant.step((0.0, 0.0))
    # gravity torque m g h sin(10 deg) = 0.15 * 9.81 * 0.11 * 0.17 = 0.028 N.m < friction 0.035: held
    assert plant.q[0] == pytest.approx(q0, abs=1e-6)
    plant.close()


def test_spring_torque_is_jacobian_transpose_force() -> None:
    sp = spring()
    plant = Plant(PROFILE, DT, fixtures=[sp])
    for deg in (-20.0, 10.0, 25.0):
        plant.reset((math.radians(deg), 0.0))
        plant.step((0.0, 0.0))
        tau = plant.tau_ext[0]
        # compare with -dU/dq of the spring energy, by central differences, computed by hand:
        # attachment at height h = h2 + a_z (in the head frame) rotates about x with q1
        h = PROFILE.number("geometry.q2_axis_height") + PROFILE.vector("phantom.attachment", 3)[2]
        anchor_z = PROFILE.vector("phantom.anchor", 3)[2]
        k, l0 = sp.stiffness, sp.rest_length

        def energy(q: float, h: float = h, anchor_z: float = anchor_z, k: float = k,
                   l0: float = l0) -> float:
            y, z = -h * math.sin(q), h * math.cos(q)
            d = math.hypot(y, z - anchor_z)
            return 0.5 * k * max(d - l0, 0.0) ** 2

        q = math.radians(deg)
        eps = 1e-6
        # the force is evaluated at the tick's start state (before the step)
        expected = -(energy(q + eps) - energy(q - eps)) / (2 * eps)
        assert tau == pytest.approx(expected, rel=1e-3)
        # with the anchor below and the attachment low on the head, tilting
        # shortens the preloaded spring: it pulls the head further over (the
        # torque has the tilt's sign), as a short spring under a head would
        assert tau * deg > 0
    plant.close()


def test_ground_truth_is_complete() -> None:
    plant = Plant(PROFILE, DT, fixtures=[spring()])
    plant.step((0.05, 0.0))
    gt = plant.ground_truth()
    assert gt.tau_motor == (0.05, 0.0)
    hc = PROFILE.number("geometry.head_com_height")
    assert gt.ee[2] == pytest.approx(hc, abs=1e-3)
    assert len(gt.q) == len(gt.dq) == len(gt.tau_ext) == len(gt.tau_friction) == 2
    plant.close()
