"""The orthosis in PyBullet: fixed 1 kHz step, torque control, end stops.

Every PyBullet call passes ``physicsClientId``. The default joint motors
are replaced by velocity motors with target 0 and a force limit: PyBullet's
standard way to get stiction. Their limit and a bias torque carry every loss
of the drivetrain (``GearLosses``, docs/device.md): the no-load Coulomb
friction with its Stribeck breakaway, and the gear train's load-dependent
losses, smaller driving (1 - eta) than back-driven (1/eta_back - 1). The
friction torque recorded is the velocity motor's reaction plus the bias.

N joints (tuples of length N everywhere), from the profile: the orthosis's generated gimbal
(sim/urdf.py), or the URDF file the profile names (``device.urdf``), whose revolute joints, in
order, are the device's joints; each joint's gear losses from its own motor parameters
(``Profile.for_joint``), and on a URDF file the plant adds each motor's reflected rotor
inertia N^2 J on its joint's axis (the gimbal's URDF has it already).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pybullet as pb

from sim.fixtures import Fixture, Patient
from sim.urdf import build_urdf, device_joints, end_effector_link
from virtual_device.motor import MotorParams
from virtual_device.profile import Profile, ProfileError
from virtual_device.torque_device import device_spec


@dataclass
class GroundTruth:
    """Plant state after a step (SI units; never shown to the firmware)."""

    q: tuple[float, ...]
    dq: tuple[float, ...]
    tau_motor: tuple[float, ...]
    tau_ext: tuple[float, ...]
    tau_friction: tuple[float, ...]
    ee: tuple[float, float, float]


@dataclass(frozen=True)
class GearLosses:
    """Friction of one joint's drivetrain, as the range a stiction-capable friction may take.

    For a torque T into the gear train (the motor's, referred to the joint) the
    friction torque lies in [-(c + (1 - eta)|T|), c + (1/eta_back - 1)|T|] along
    sign(T): the gear loses (1 - eta) of T when T drives the joint and takes
    T/eta_back from a load that back-drives it. c is the no-load Coulomb friction
    with a Stribeck breakaway: c(w) = c_run (1 + (r - 1) exp(-(w/w_s)^2)).
    PyBullet's velocity motor gives a symmetric range [-limit, limit], so the
    asymmetry is a bias torque: friction = bias + reaction.
    """

    coulomb: float  # N.m, running no-load Coulomb friction at the joint
    eta: float
    eta_back: float
    stiction_ratio: float
    stribeck_velocity: float  # rad/s

    @classmethod
    def from_params(cls, m: MotorParams) -> GearLosses:
        return cls(m.coulomb_out, m.efficiency, m.efficiency_back, m.stiction_ratio, m.stribeck_velocity)

    def breakaway(self, omega: float, scale: float = 1.0) -> float:
        x = omega / self.stribeck_velocity
        return scale * self.coulomb * (1.0 + (self.stiction_ratio - 1.0) * math.exp(-x * x))

    def limit_and_bias(self, torque: float, omega: float, scale: float = 1.0) -> tuple[float, float]:
        """(velocity-motor force limit, bias torque along T) for this step."""
        a = abs(torque)
        fwd = (1.0 - self.eta) * a
        back = (1.0 / self.eta_back - 1.0) * a if self.eta_back > 0.0 else 1e3
        bias = 0.5 * (back - fwd)
        return self.breakaway(omega, scale) + 0.5 * (fwd + back), (bias if torque >= 0.0 else -bias)


class Plant:
    """PyBullet model of the device.

    Parameters
    ----------
    profile
        Device profile (geometry, limits, friction).
    dt
        Physics step (s); the rig's tick.
    gui
        Open PyBullet's GUI instead of DIRECT.
    """

    #: joint angles (rad), speeds (rad/s) and friction torques (N.m) at the end of the last step
    q: tuple[float, ...]
    dq: tuple[float, ...]
    tau_friction: tuple[float, ...]

    def __new__(cls, profile: Profile, *args: Any, **kwargs: Any) -> Plant:
        """A profile of the torque-drive class (``virtual_device.device_spec``: the [FSMC-exo]
        exoskeleton's) builds ``sim.exoskeleton.ExoskeletonPlant``, with this interface."""
        if cls is Plant and "torque" in device_spec(profile).drives:
            from sim.exoskeleton import ExoskeletonPlant
            return super().__new__(ExoskeletonPlant)
        return super().__new__(cls)

    def __init__(self, profile: Profile, dt: float, gui: bool = False,
                 fixtures: list[Fixture] | None = None) -> None:
        self.dt = dt
        self._cid = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self._cid < 0:
            raise RuntimeError("PyBullet could not connect (GUI needs a display)")
        cid = self._cid
        heads = [f.head for f in fixtures or [] if isinstance(f, Patient)]
        if len(heads) > 1:
            raise ValueError("at most one patient fixture: a plant carries one head")
        try:
            rotary = device_joints(profile)
        except ProfileError:
            self.close()
            raise
        file = profile.urdf
        if file is None:
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "orthosis.urdf"
                path.write_text(build_urdf(profile, heads[0] if heads else None))
                self.body = pb.loadURDF(str(path), useFixedBase=True,
                                        flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        else:
            if heads:
                self.close()
                raise ProfileError(f"{profile.path}: a patient fixture is the orthosis's (a head in its "
                                   f"head holder); device {profile.name} has none")
            self.body = pb.loadURDF(str(file), useFixedBase=True,
                                    flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(dt, physicsClientId=cid)
        every = range(pb.getNumJoints(self.body, physicsClientId=cid))
        self.link_index = {
            pb.getJointInfo(self.body, j, physicsClientId=cid)[12].decode(): j for j in every
        }
        if file is None:
            self.joints = list(every)
        else:
            by_name = {pb.getJointInfo(self.body, j, physicsClientId=cid)[1].decode(): j for j in every}
            self.joints = [by_name[jt.name] for jt in rotary]
        self.n = len(self.joints)
        for j in [-1, *every]:
            pb.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0,
                              jointDamping=0.0, physicsClientId=cid)
        motors = [MotorParams.from_profile(profile.for_joint(j)) for j in range(self.n)]
        if file is not None:
            for j, m in zip(self.joints, motors, strict=True):
                self._add_axis_inertia(j, m.reflected_inertia, file)
        #: each joint's drivetrain losses (``losses`` is joint 1's)
        self.joint_losses = [GearLosses.from_params(m) for m in motors]
        self.losses = self.joint_losses[0]
        self.coulomb = [gl.coulomb for gl in self.joint_losses]
        self._bias = [0.0] * self.n
        self._zeros = [0.0] * self.n
        self._zero_tau = (0.0,) * self.n
        pb.setJointMotorControlArray(self.body, self.joints, pb.VELOCITY_CONTROL,
                                     targetVelocities=[0.0] * self.n, forces=self.coulomb,
                                     physicsClientId=cid)
        self.head = self.link_index[end_effector_link(profile)]
        # mechanical faults: friction scale, locked joints, gear backlash (rig/faults.py)
        self._friction_scale = [1.0] * self.n
        self._locked = [False] * self.n
        self._gap = [0.0] * self.n
        self._gear = [0.0] * self.n  # gear angle relative to the joint, within +-gap/2
        self._gear_speed = [0.0] * self.n
        self._gear_inertia = [m.reflected_inertia for m in motors]
        self.fixtures: list[tuple[Fixture, int]] = []
        for f in fixtures or []:
            self.add_fixture(f)
        self.t = 0.0
        self.ee: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._tau_ext = self._zero_tau
        self._tau_motor = self._zero_tau
        self._neck = self._zero_tau  # a patient's neck torques this step (applied, not through the gears)
        self.dq = self._zero_tau
        self._compile()
        self._read()

    def _add_axis_inertia(self, joint: int, inertia: float, file: Path) -> None:
        """Add ``inertia`` (kg.m^2) to the joint's child link about the joint's axis: the axis
        must be a principal axis of the link's inertial frame (as a URDF's inertias usually are)."""
        cid = self._cid
        info = pb.getDynamicsInfo(self.body, joint, physicsClientId=cid)
        diag, orn = list(info[2]), info[4]
        axis = pb.getJointInfo(self.body, joint, physicsClientId=cid)[13]
        # the axis in the inertial frame: R(orn)^T axis
        rot = pb.getMatrixFromQuaternion(orn)
        local = [sum(rot[3 * r + c] * axis[r] for r in range(3)) for c in range(3)]
        k = max(range(3), key=lambda i: abs(local[i]))
        if abs(abs(local[k]) - 1.0) > 1e-9:
            name = pb.getJointInfo(self.body, joint, physicsClientId=cid)[1].decode()
            raise ProfileError(f"{file}: joint {name!r}: its axis is not a principal axis of its child "
                               f"link's inertial frame, where the motor's reflected inertia is added; "
                               f"rotate the link's <inertial> origin to align one axis with it")
        diag[k] += inertia
        pb.changeDynamics(self.body, joint, localInertiaDiagonal=diag, physicsClientId=cid)

    def add_fixture(self, fixture: Fixture) -> None:
        if fixture.link not in self.link_index:
            raise ValueError(f"fixture link {fixture.link!r} is not a link of the plant "
                             f"({', '.join(self.link_index)})")
        self.fixtures.append((fixture, self.link_index[fixture.link]))

    def _compile(self) -> None:
        """This device's per-tick code, straight-line over its N joints (as rig/tickpath.py
        compiles the loop's): ``_apply_joint_motors``, ``_read``, ``_apply_fixtures`` and
        ``step``'s body."""
        ns: dict[str, Any] = {"pb": pb, "exp": math.exp, "plant": self, "body": self.body,
                              "joints": self.joints, "cid": self._cid, "bias": self._bias,
                              "locked": self._locked, "scale": self._friction_scale, "zeros": self._zeros,
                              "zero": self._zero_tau, "VEL": pb.VELOCITY_CONTROL,
                              "set_motors": pb.setJointMotorControlArray, "states": pb.getJointStates,
                              "TORQUE": pb.TORQUE_CONTROL, "step_sim": pb.stepSimulation, "dt": self.dt,
                              "gap": self._gap, "through": self._through_gears,
                              "fixtures": self.fixtures, "hl": self.head, "Patient": Patient,
                              "link_state": pb.getLinkState, "jacobian": pb.calculateJacobian,
                              "transforms": pb.multiplyTransforms, "external": pb.applyExternalForce,
                              "WORLD": pb.WORLD_FRAME}
        js = range(self.n)
        lines = ["def apply(tau=None):",
                 "    if tau is None:",
                 "        tau = zero",
                 "    dq = plant.dq"]
        for j, gl in enumerate(self.joint_losses):
            # the constants of GearLosses.limit_and_bias, computed once as the loop computed them
            ns[f"FWD{j}"] = 1.0 - gl.eta
            ns[f"BACK{j}"] = 1.0 / gl.eta_back - 1.0 if gl.eta_back > 0.0 else None
            ns[f"EX{j}"] = gl.stiction_ratio - 1.0
            ns[f"WS{j}"] = gl.stribeck_velocity
            ns[f"C{j}"] = gl.coulomb
            back = f"BACK{j} * a" if gl.eta_back > 0.0 else "1e3"
            lines += [f"    t = tau[{j}]",
                      f"    if locked[{j}]:",
                      f"        f{j}, bias[{j}], o{j} = 1e3, 0.0, t",
                      "    else:",
                      "        a = t if t >= 0.0 else -t",
                      f"        fwd = FWD{j} * a",
                      f"        back = {back}",
                      f"        x = dq[{j}] / WS{j}",
                      f"        c = scale[{j}] * C{j} * (1.0 + EX{j} * exp(-x * x))",
                      "        b = 0.5 * (back - fwd)",
                      "        if t < 0.0:",
                      "            b = -b",
                      f"        f{j} = c + 0.5 * (fwd + back)",
                      f"        bias[{j}] = b",
                      f"        o{j} = t + b"]
        lines += [f"    set_motors(body, joints, VEL, targetVelocities=zeros, "
                  f"forces=[{', '.join(f'f{j}' for j in js)}], physicsClientId=cid)",
                  f"    return ({''.join(f'o{j}, ' for j in js)})",
                  "def read():",
                  "    s = states(body, joints, physicsClientId=cid)",
                  f"    plant.q = ({''.join(f's[{j}][0], ' for j in js)})",
                  f"    plant.dq = ({''.join(f's[{j}][1], ' for j in js)})",
                  f"    plant.tau_friction = ({''.join(f's[{j}][3] + bias[{j}], ' for j in js)})",
                  "def apply_fixtures():",
                  "    head = link_state(body, hl, computeForwardKinematics=1, physicsClientId=cid)",
                  "    plant.ee = head[0]",
                  "    if not fixtures:",
                  "        return zero",
                  f"    {' = '.join(f't{j}' for j in js)} = 0.0",
                  "    qs = list(plant.q)",
                  "    plant._neck = zero",
                  "    for fx, link in fixtures:",
                  "        if isinstance(fx, Patient):",
                  "            # the head's weight acts through the plant's gravity; the orthosis feels it",
                  "            jl, _ = jacobian(body, link, fx.head.com, qs, zeros, zeros, "
                  "physicsClientId=cid)",
                  "            w = -9.81 * fx.head.mass",
                  f"            grav = ({''.join(f'jl[2][{j}] * w, ' for j in js)})",
                  "            neck = plant._neck = fx.joint_torque(plant.q, plant.dq, grav, plant.t)",
                  *(f"            t{j} += neck[{j}] + grav[{j}]" for j in js),
                  "            continue",
                  "        ls = head if link == hl else link_state(body, link, computeForwardKinematics=1, "
                  "physicsClientId=cid)",
                  "        p, _ = transforms(ls[4], ls[5], fx.local_point, (0, 0, 0, 1))",
                  "        f = fx.force(p, plant.t)",
                  "        if f == (0.0, 0.0, 0.0):",
                  "            continue",
                  "        external(body, link, f, p, WORLD, physicsClientId=cid)",
                  "        # calculateJacobian takes the point in the link (URDF) frame, as measured",
                  "        # against the analytic x-axis cross product in tests/test_plant.py",
                  "        jl, _ = jacobian(body, link, fx.local_point, qs, zeros, zeros, "
                  "physicsClientId=cid)",
                  *(f"        t{j} += jl[0][{j}] * f[0] + jl[1][{j}] * f[1] + jl[2][{j}] * f[2]" for j in js),
                  f"    return ({''.join(f't{j}, ' for j in js)})",
                  "def step(tau):",
                  "    plant._tau_ext = apply_fixtures()",
                  f"    if {' or '.join(f'gap[{j}]' for j in js)}:",
                  "        tau = through(tau)",
                  "    plant._tau_motor = tau",
                  "    applied = apply(tau)",
                  "    neck = plant._neck",
                  "    if neck != zero:",
                  f"        applied = ({''.join(f'applied[{j}] + neck[{j}], ' for j in js)})",
                  "    set_motors(body, joints, TORQUE, forces=applied, physicsClientId=cid)",
                  "    step_sim(physicsClientId=cid)",
                  "    plant.t += dt",
                  "    read()"]
        exec("\n".join(lines) + "\n", ns)
        #: _apply_joint_motors(tau): set this step's friction range for the drive torques ``tau``
        #: (none: zero); return them with the bias (GearLosses.limit_and_bias, unrolled)
        self._apply_joint_motors: Callable[..., tuple[float, ...]] = ns["apply"]
        #: _read(): q, dq and tau_friction from the physics
        self._read: Callable[[], None] = ns["read"]
        #: _apply_fixtures() -> J^T f of the fixtures at the current state (N.m per joint); also
        #: reads the end effector
        self._apply_fixtures: Callable[[], tuple[float, ...]] = ns["apply_fixtures"]
        #: _step(tau): Plant.step's body
        self._step: Callable[[tuple[float, ...]], None] = ns["step"]

    def set_friction_scale(self, j: int, k: float) -> None:
        """No-load Coulomb friction of joint j times k (a worn or jammed gearbox)."""
        self._friction_scale[j] = k
        self._apply_joint_motors()

    def set_locked(self, j: int, locked: bool) -> None:
        """Lock joint j where it is (a seized gearbox)."""
        self._locked[j] = locked
        self._apply_joint_motors()

    def set_backlash(self, j: int, gap_rad: float) -> None:
        """Total backlash of joint j's gear train (rad); 0 removes it."""
        self._gap[j] = gap_rad
        self._gear[j] = 0.0
        self._gear_speed[j] = 0.0

    def _through_gears(self, tau: tuple[float, ...]) -> tuple[float, ...]:
        """Backlash: the motor turns the gear (its reflected inertia) freely inside the
        gap and drives the joint only at either flank."""
        out = list(tau)
        dt = self.dt
        for j in range(self.n):
            half = 0.5 * self._gap[j]
            if half == 0.0:
                continue
            rel, v = self._gear[j], self._gear_speed[j] + tau[j] / self._gear_inertia[j] * dt
            rel_next = rel + (v - self.dq[j]) * dt
            if (rel_next >= half and tau[j] >= 0.0) or (rel_next <= -half and tau[j] <= 0.0):
                self._gear[j] = half if tau[j] >= 0.0 else -half  # on the flank: torque passes
                self._gear_speed[j] = self.dq[j]
            else:
                self._gear[j] = max(-half, min(half, rel_next))
                self._gear_speed[j] = v
                out[j] = 0.0
        return tuple(out)

    def reset(self, q: tuple[float, ...], dq: tuple[float, ...] | None = None) -> None:
        for j, v, w in zip(self.joints, q, dq if dq is not None else self._zero_tau, strict=True):
            pb.resetJointState(self.body, j, v, w, physicsClientId=self._cid)
        self._read()

    def step(self, tau: tuple[float, ...]) -> None:
        """Apply the motors' torques into the gear trains (N.m at the joints, before the
        gears' losses: ``GearMotor.step``) and the fixtures' forces for one step.

        Afterwards ``q``, ``dq``, ``tau_friction`` are those at the end of the
        step; ``tau_ext`` and ``ee`` those at its start (the tick's state).
        """
        self._step(tau)

    @property
    def tau_ext(self) -> tuple[float, ...]:
        """J^T f of the fixtures over the last step (N.m); with a patient, also its neck's
        torques and its head's gravity torque (what the orthosis has to carry)."""
        return self._tau_ext

    def end_effector(self) -> tuple[float, float, float]:
        """World position of the end effector's centre of mass (m): the orthosis's head phantom,
        or the child link of a URDF file's last device joint."""
        p = pb.getLinkState(self.body, self.head, physicsClientId=self._cid)[0]
        return (p[0], p[1], p[2])

    def ground_truth(self) -> GroundTruth:
        return GroundTruth(self.q, self.dq, self._tau_motor, self._tau_ext,
                           self.tau_friction, self.end_effector())

    def close(self) -> None:
        if self._cid >= 0:
            pb.disconnect(physicsClientId=self._cid)
            self._cid = -1
