"""The device side for N joints (issue 15): profiles with any joint count, their URDF files,
the virtual device and the plant for them; the one-joint example and a 3-joint synthetic device."""

from __future__ import annotations

import math
import re
import subprocess
from pathlib import Path

import pybullet as pb
import pytest

from firmware_link.catalogue import PROTOCOL_VERSION, Catalogue
from rig.errors import FirmwareBuildError, ScenarioError
from rig.presets import preset_params
from rig.scenario import ControllerConfig, check_angles, check_profile, check_runnable, sim_limits
from rig.trajectory import SigmoidTrajectory
from sim import Plant
from sim.fixtures import build_fixture
from sim.urdf import mass_and_reach, nominal_model
from virtual_device import ProfileError, VirtualDevice, load_profile
from virtual_device.motor import MotorParams
from virtual_device.noise import NoiseSource
from virtual_device.profile import PROFILE_DIR, Profile, check_joints, profile_from_text
from virtual_device.sensors import AdcParams, Potentiometer, PotParams

DT = 1e-3
G = 9.81
EXAMPLE = PROFILE_DIR / "one_joint_example.toml"


def pendulum_numbers(prof: Profile) -> tuple[float, float, float]:
    """(m, l, L) as the profile states them ([pendulum], all [E])."""
    return (prof.number("pendulum.mass"), prof.number("pendulum.com_distance"),
            prof.number("pendulum.length"))


# -- the one-joint example ---------------------------------------------------------------------
def test_the_one_joint_example_loads_and_checks() -> None:
    prof = load_profile("one_joint_example")
    assert prof.joints == ["swing"] and prof.n_joints == 1
    assert prof.urdf == EXAMPLE.with_suffix(".urdf")
    assert prof.status == "loop"  # the 1-joint firmware and catalogue run it (tests/test_own_device.py)
    check_joints(prof)
    check_profile("one_joint_example", prof)  # the loop's profile checks, URDF included
    assert all(p.source.strip() for p in prof.params.values())
    assert all(prof.params[k].source.startswith("[E]") for k in prof.params if k.startswith("pendulum."))


def test_a_scenario_on_the_model_only_example_is_refused_in_one_line(tmp_path: Path) -> None:
    for suffix in (".toml", ".urdf"):
        (tmp_path / f"one_joint_example{suffix}").write_text(EXAMPLE.with_suffix(suffix).read_text())
    model = tmp_path / "one_joint_example.toml"
    model.write_text(model.read_text().replace('urdf = "', 'status = "model"\nurdf = "', 1))
    with pytest.raises(ScenarioError) as err:
        check_runnable("--profile", load_profile(model))
    assert "\n" not in str(err.value)
    assert 'one_joint_example (one-joint example (pendulum)) is a model only (device.status = "model"' \
        in str(err.value)


def test_the_pendulum_gravity_torque_is_m_g_l_sin_q() -> None:
    prof = load_profile("one_joint_example")
    m, lc, length = pendulum_numbers(prof)
    plant = Plant(prof, DT)
    try:
        assert plant.n == 1 and len(plant.q) == 1
        n2j = MotorParams.from_profile(prof).reflected_inertia
        inertia = m * lc**2 + m * length**2 / 12 + n2j  # about the axis, the rotor's included
        plant.set_friction_scale(0, 0.0)  # no Coulomb friction: the pendulum swings free
        for deg in (-50.0, -20.0, 5.0, 30.0, 55.0):
            q = math.radians(deg)
            hand = -m * G * lc * math.sin(q)  # what gravity applies: it pulls the bar back down
            held = pb.calculateInverseDynamics(plant.body, [q], [0.0], [0.0], physicsClientId=plant._cid)
            assert -held[0] == pytest.approx(hand, abs=1e-6)
            # the plant's own step: from rest, one tick of gravity alone gives dq = dt g(q) / I
            plant.reset((q,))
            plant.step((0.0,))
            assert plant.dq[0] * inertia / DT == pytest.approx(hand, abs=1e-6)
            assert plant.tau_ext == (0.0,)
        plant.reset((math.radians(30.0),))
        plant.step((0.0,))
        ee = plant.ground_truth().ee  # the bar's centre of mass, swung toward -x
        assert ee[0] == pytest.approx(-lc * math.sin(plant.q[0]), abs=1e-4)
        assert ee[2] == pytest.approx(-lc * math.cos(plant.q[0]), abs=1e-4)
    finally:
        plant.close()


def test_the_firmware_model_of_the_pendulum() -> None:
    prof = load_profile("one_joint_example")
    m, lc, length = pendulum_numbers(prof)
    model = nominal_model(prof)
    n2j = MotorParams.from_profile(prof).reflected_inertia
    assert model["MODEL_M1"] == pytest.approx(m * lc**2 + m * length**2 / 12 + n2j, rel=1e-8)
    assert "MODEL_M2" not in model
    # firmware/core/model.h: g1 = sin q1 (G1_A + G1_B cos q2), what gravity applies
    assert model["MODEL_G1_A"] == pytest.approx(-m * G * lc, rel=1e-9)
    assert model["MODEL_G1_B"] == 0.0
    assert mass_and_reach(prof) == pytest.approx((m, lc))


def test_the_example_device_samples_one_pot_and_one_current() -> None:
    prof = load_profile("one_joint_example")
    dev = VirtualDevice(prof, DT, seed=3)
    quiet = Potentiometer(PotParams.from_profile(prof), AdcParams.from_profile(prof), NoiseSource(0, 0.0))
    counts = dev.sample((math.radians(20.0),))
    assert len(counts) == 2
    assert abs(counts[0] - quiet.counts(math.radians(20.0))) <= 2  # noise of half an LSB rms
    cal = dev.firmware_calibration()
    assert {"POT1_ZERO_COUNTS", "CUR1_AMPS_PER_COUNT", "Q1_MIN_DEG", "Q1_MAX_DEG"} <= set(cal)
    assert not [k for k in cal if re.search(r"[A-Z]2_|2$", k)]
    assert (cal["Q1_MIN_DEG"], cal["Q1_MAX_DEG"]) == (-55.0, 55.0)
    assert dev.status_bits() == 0
    dev.joints[0].bridge.fault = True
    assert dev.status_bits() == 1


def test_the_example_closes_a_loop_through_device_and_plant() -> None:
    """Drive the pendulum open loop through the H-bridge and the motor: positive duty swings it to
    +q, the current channel sees the motor's current, and it settles where the motor's torque
    meets gravity."""
    prof = load_profile("one_joint_example")
    dev = VirtualDevice(prof, DT, seed=1)
    plant = Plant(prof, DT)
    try:
        zero_cur = dev.sample(plant.q)[1]
        for _ in range(1500):
            tau = dev.actuate((0.2,), (True,), plant.dq)
            plant.step(tau)
        adc = dev.sample(plant.q)
        assert 0.1 < plant.q[0] < math.radians(60.0)
        assert abs(plant.dq[0]) < 1e-3  # at rest: the stall torque holds the bar against gravity
        m, lc, _ = pendulum_numbers(prof)
        hold = m * G * lc * math.sin(plant.q[0])
        assert hold < dev.motor_params.kt_out * 12.0 * 0.2 / dev.motor_params.resistance
        assert adc[1] > zero_cur + 5  # the stall current, about 0.15 A at 0.1 V/A
    finally:
        plant.close()


# -- a 3-joint synthetic device ----------------------------------------------------------------
LINKS = ((0.20, 0.05, 0.10), (0.12, 0.04, 0.08), (0.05, 0.03, 0.06))  # (mass, CoM, length)


def chain_urdf(names: tuple[str, ...] = ("a", "b", "c"), limits: float = 90.0,
               kinds: tuple[str, ...] = ("revolute",) * 3) -> str:
    out = ['<?xml version="1.0"?>\n<robot name="chain">',
           '<link name="base"><inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0" '
           'ixz="0" iyz="0"/></inertial></link>']
    parent, drop = "base", 0.0
    lim = math.radians(limits)
    for (m, c, length), name, kind in zip(LINKS, names, kinds, strict=True):
        i = m * length**2 / 12
        out.append(f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="l{name}"/>'
                   f'<origin xyz="0 0 {-drop}"/><axis xyz="0 1 0"/>'
                   f'<limit lower="{-lim:.9f}" upper="{lim:.9f}" effort="10" velocity="100"/></joint>')
        out.append(f'<link name="l{name}"><inertial><origin xyz="0 0 {-c}"/><mass value="{m}"/>'
                   f'<inertia ixx="{i}" iyy="{i}" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>')
        parent, drop = f"l{name}", length
    out.append("</robot>\n")
    return "\n".join(out)


def three_joint_text(joints: str = '["a", "b", "c"]', urdf: str = "chain.urdf", n_limits: int = 3,
                     n_soft: int = 3, extra: str = "") -> str:
    text = EXAMPLE.read_text()
    text = re.sub(r'joints = \["swing"\].*\n', f"joints = {joints}\n", text)
    text = text.replace('urdf = "one_joint_example.urdf"', f'urdf = "{urdf}"')
    text = text.replace('status = "model"', 'status = "loop"')
    lim = "".join(f'q{j}_limits = {{ value = [-90.0, 90.0], unit = "deg", source = "[E] test" }}\n'
                  for j in range(1, n_limits + 1))
    text = re.sub(r"q1_limits = .*\n", lim, text)
    soft = "".join(f'q{j}_soft_limits = {{ value = [-80.0, 80.0], unit = "deg", source = "[E] test" }}\n'
                   for j in range(1, n_soft + 1))
    text = re.sub(r"q1_soft_limits = .*\n", soft, text)
    return text + extra


@pytest.fixture
def chain(tmp_path: Path) -> Profile:
    (tmp_path / "chain.urdf").write_text(chain_urdf())
    (tmp_path / "chain.toml").write_text(three_joint_text())
    return load_profile(tmp_path / "chain.toml")


def chain_gravity(q: tuple[float, ...]) -> list[float]:
    """What gravity applies about each joint of the planar chain (all axes y, hanging at q = 0):
    tau_i = g sum_{k >= i} m_k (x_k - x_i), x the horizontal position of CoM k and of joint i,
    a bar at absolute angle theta pointing to (-sin theta, -cos theta)."""
    theta, x_joint, x_com, x = 0.0, [], [], 0.0
    for (_, c, length), qj in zip(LINKS, q, strict=True):
        theta += qj
        x_joint.append(x)
        x_com.append(x - c * math.sin(theta))
        x -= length * math.sin(theta)
    return [G * sum(LINKS[k][0] * (x_com[k] - x_joint[i]) for k in range(i, 3)) for i in range(3)]


def test_a_three_joint_device_steps_and_samples(chain: Profile) -> None:
    check_profile("chain", chain)
    plant = Plant(chain, DT)
    try:
        assert plant.n == 3
        q = (math.radians(20.0), math.radians(-35.0), math.radians(50.0))
        held = pb.calculateInverseDynamics(plant.body, list(q), [0.0] * 3, [0.0] * 3,
                                           physicsClientId=plant._cid)
        for got, hand in zip(held, chain_gravity(q), strict=True):
            assert -got == pytest.approx(hand, abs=1e-6)
        plant.reset(q)
        dev = VirtualDevice(chain, DT, seed=0)
        for _ in range(50):
            plant.step(dev.actuate((0.1, -0.1, 0.0), (True, True, False), plant.dq))
        assert len(plant.q) == len(plant.dq) == len(plant.tau_friction) == 3
        adc = dev.sample(plant.q)
        assert len(adc) == 6  # pot1..pot3, cur1..cur3
        zero = round(dev.firmware_calibration()["CUR3_ZERO_COUNTS"])
        assert abs(adc[5] - zero) <= 6  # joint 3 disabled: no current, 4 sigma of the sensor's noise
        dev.joints[2].bridge.fault = True
        assert dev.status_bits() == 0b100
        cal = dev.firmware_calibration()
        assert {f"POT{j}_ZERO_COUNTS" for j in (1, 2, 3)} <= set(cal)
        assert (cal["Q3_MIN_DEG"], cal["Q3_MAX_DEG"]) == (-80.0, 80.0)
        model = nominal_model(chain)
        assert [k for k in model if k.startswith("MODEL_M")] == ["MODEL_M1", "MODEL_M2", "MODEL_M3"]
    finally:
        plant.close()


def test_a_lock_holds_its_own_joint_of_three(chain: Profile) -> None:
    plant = Plant(chain, DT)
    try:
        plant.set_locked(1, True)
        for _ in range(200):
            plant.step((0.2, 0.2, 0.0))
        assert plant.q[1] == pytest.approx(0.0, abs=1e-3)  # held by the lock's 1000 N.m motor
        assert plant.q[0] > 0.1
    finally:
        plant.close()


def test_per_joint_overrides_of_a_shared_section(tmp_path: Path) -> None:
    (tmp_path / "chain.urdf").write_text(chain_urdf())
    extra = ('\n[motor.b]\nfriction = { value = 0.5e-3, unit = "N.m", source = "[E] a stiffer gearbox" }\n'
             '\n[potentiometer.c]\nnoise = { value = 0.0, unit = "V", source = "[E] a quiet pot" }\n')
    (tmp_path / "chain.toml").write_text(three_joint_text(extra=extra))
    prof = load_profile(tmp_path / "chain.toml")
    assert prof.for_joint(1).number("motor.friction") == 0.5e-3
    assert prof.for_joint(0).number("motor.friction") == prof.number("motor.friction") == 0.253e-3
    plant = Plant(prof, DT)
    try:
        c = [gl.coulomb for gl in plant.joint_losses]
        assert c[1] == pytest.approx(c[0] * 0.5e-3 / 0.253e-3) and c[2] == c[0]
    finally:
        plant.close()
    dev = VirtualDevice(prof, DT, seed=0)
    assert dev.joints[2].pot.params.noise == 0.0 and dev.joints[0].pot.params.noise > 0.0
    dev.firmware_calibration()  # mechanical overrides only: one motor model for the firmware
    bad = three_joint_text(extra='\n[motor.c]\nresistance = { value = 8.0, unit = "ohm", '
                                 'source = "[E] x" }\n')
    (tmp_path / "bad.toml").write_text(bad)
    with pytest.raises(ProfileError, match=r"motor\.c\.resistance: joint 3's motor differs from joint 1's"):
        VirtualDevice(load_profile(tmp_path / "bad.toml"), DT, 0).firmware_calibration()
    with pytest.raises(ProfileError, match=r"motor\.d: expected .* per-joint table \[motor\.JOINT\]"):
        profile_from_text(three_joint_text(extra="\n[motor.d]\nratio = 3\n"), tmp_path / "x.toml")


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n_limits": 2}, r"geometry\.q3_limits: missing; device\.joints names 3 joints \(a, b, c\): give "
                      r"geometry\.q1_limits \.\. q3_limits"),
    ({"n_limits": 4}, r"geometry\.q4_limits: device\.joints names 3 joints \(a, b, c\), there is no such "
                      r"joint"),
    ({"n_soft": 2}, r"firmware\.q3_soft_limits: missing; device\.joints names 3 joints"),
    ({"joints": '["a", "b", "a"]'}, r"device\.joints: joint 'a' named twice"),
])
def test_the_joint_count_is_checked_against_the_per_joint_numbers(tmp_path: Path, kwargs: dict[str, object],
                                                                  message: str) -> None:
    prof = profile_from_text(three_joint_text(**kwargs), tmp_path / "p.toml")  # type: ignore[arg-type]
    with pytest.raises(ProfileError, match=message) as err:
        check_joints(prof)
    assert "\n" not in str(err.value)
    with pytest.raises(ScenarioError, match=message):
        check_profile("--profile", prof)


@pytest.mark.parametrize(("urdf", "message"), [
    (chain_urdf(("a", "c", "b")), r"revolute joints \['a', 'c', 'b'\] do not match device\.joints "
                                  r"\['a', 'b', 'c'\]"),
    (chain_urdf(limits=80.0), r"joint 'a': limits \[-1\.39626, 1\.39626\] rad differ from "
                              r"geometry\.q1_limits"),
    (chain_urdf(kinds=("revolute", "prismatic", "revolute")), r"joint 'b' is prismatic; the device's joints "
                                                              r"are revolute"),
    ("<robot><joint", r"not a URDF \(XML: "),
    (None, r"device\.urdf: no file .*chain\.urdf"),
])
def test_a_urdf_that_does_not_fit_the_profile_is_refused_in_one_line(tmp_path: Path, urdf: str | None,
                                                                     message: str) -> None:
    if urdf is not None:
        (tmp_path / "chain.urdf").write_text(urdf)
    prof = profile_from_text(three_joint_text(), tmp_path / "p.toml")
    with pytest.raises(ProfileError, match=message) as err:
        Plant(prof, DT)
    assert "\n" not in str(err.value)
    with pytest.raises(ScenarioError, match=message):
        check_profile("--profile", prof)


def test_without_a_urdf_file_only_the_orthosis_gimbal_is_generated(tmp_path: Path) -> None:
    text = three_joint_text().replace('urdf = "chain.urdf"\n', "")
    with pytest.raises(ProfileError, match=r"device\.joints: 3 joints, but without device\.urdf the plant "
                                           r"generates the orthosis's 2-joint gimbal"):
        Plant(profile_from_text(text, tmp_path / "p.toml"), DT)


def test_the_orthosis_fixtures_refuse_another_device(chain: Profile) -> None:
    for kind in ("spring_phantom", "patient"):
        with pytest.raises(ProfileError, match=f"a {kind} fixture is the cervical orthosis's"):
            build_fixture(kind, {}, chain, 0, DT)
    push = {"stiffness": 50.0, "start": 0.0, "rise": 0.1, "hold": 1.0, "fall": 0.1}
    with pytest.raises(ProfileError, match=r"needs an attachment: the point \(m\) in the frame of its "
                                           r"end-effector link 'lc'"):
        build_fixture("patient_push", push, chain, 0, DT)
    force = {"profile": "step", "amplitude": 0.5, "direction": (1.0, 0.0, 0.0),
             "attachment": (0.0, 0.0, -0.03)}
    fx = build_fixture("patient_force", force, chain, 0, DT)
    plant = Plant(chain, DT, fixtures=[fx])
    try:
        plant.step((0.0, 0.0, 0.0))
        # 0.5 N along +x at the last link's point, 0.03 m below joint c (joints b, c at 0.10 and
        # 0.18 m below joint a): J^T f about +y is r_z f_x
        assert plant.tau_ext == pytest.approx((-0.21 * 0.5, -0.11 * 0.5, -0.03 * 0.5), abs=1e-9)
    finally:
        plant.close()
    assert sim_limits(chain, 1000)["stiffness"] == pytest.approx(sum(m for m, _, _ in LINKS) * 1e6)


# -- the rig's side: angles, presets, trajectory, the firmware build ---------------------------
def test_waypoints_and_initial_angles_have_one_angle_per_joint(chain: Profile) -> None:
    check_angles("s.toml", chain, (0.0, 10.0, -10.0), [(0.0, 0.0, 0.0, 0.0), (1.0, 30.0, -30.0, 80.0)])
    with pytest.raises(ScenarioError, match=r"therapy\.waypoints\[1\]: 2 angles, but .* has 3 joints: "
                                            r"\[t_s, q1_deg, q2_deg, q3_deg\]"):
        check_angles("s.toml", chain, (0.0, 0.0, 0.0), [(0.0, 0.0, 0.0, 0.0), (1.0, 3.0, 3.0)])
    with pytest.raises(ScenarioError, match=r"initial\.q_deg: 2 angles, but .* has 3 joints"):
        check_angles("s.toml", chain, (0.0, 0.0), [(0.0, 0.0, 0.0, 0.0)])
    with pytest.raises(ScenarioError, match=r"outside the joint range, q1 -90\.\.90, q2 -90\.\.90, "
                                            r"q3 -90\.\.90"):
        check_angles("s.toml", chain, (0.0, 0.0, 95.0), [(0.0, 0.0, 0.0, 0.0)])


def test_presets_for_n_joints() -> None:
    one = preset_params("PID", "tuned", 1)
    assert (one["KP1"], one["KI1"], one["KD1"]) == (4.0, 20.0, 0.08) and "KP2" not in one
    three = preset_params("FSMC", "tuned", 3)
    assert [three[f"FSMC_DELTA{j}"] for j in (1, 2, 3)] == [0.02] * 3
    assert preset_params("ASMC", "tuned", 2) == preset_params("ASMC", "tuned")
    with pytest.raises(ValueError, match=r"preset ASMC/paper gives ASMC_KTR0_1, ASMC_KTR0_2 = 50, 55 for the "
                                         r"orthosis's 2 joints; a 3-joint device needs its own: set "
                                         r"ASMC_KTR0_1, ASMC_KTR0_2, ASMC_KTR0_3 in controller\.params"):
        preset_params("ASMC", "paper", 3)
    given = {f"{p}{j}": 1.0 for p in ("ASMC_KTR0_", "ASMC_KC0_", "ASMC_ADAPT_M") for j in (1, 2, 3)}
    ctl = ControllerConfig(name="ASMC", preset="paper", params=given)
    assert ctl.firmware_params(3)["ASMC_KTR0_3"] == 1.0
    with pytest.raises(ScenarioError, match=r"controller\.preset: preset ASMC/paper"):
        ControllerConfig(name="ASMC", preset="paper").firmware_params(1)


def test_an_n_joint_trajectory_is_each_joint_on_its_own() -> None:
    wps = [(0.0, 0.0, 0.1, -0.2), (1.0, 0.5, -0.1, 0.3), (2.5, -0.2, 0.0, 0.0)]
    three = SigmoidTrajectory(wps, 8.0)
    singles = [SigmoidTrajectory([(w[0], w[j]) for w in wps], 8.0) for j in (1, 2, 3)]
    for t in (-1.0, 0.0, 0.3, 0.99, 1.7, 3.0):
        q, dq = three(t)
        assert q == three.position(t)
        for j, one in enumerate(singles):
            assert (q[j], dq[j]) == (one(t)[0][0], one(t)[1][0])
    with pytest.raises(ValueError, match="one N for all"):
        SigmoidTrajectory([(0.0, 1.0), (1.0, 1.0, 2.0)])


def test_a_device_of_n_joints_builds_the_nj_firmware(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from rig import processes, targets

    ran: list[list[str]] = []
    make_builds = {"yes": True}

    def fake_run(cmd: list[str], **_: object) -> subprocess.CompletedProcess[str]:
        ran.append(cmd)
        nj = next((a[3:] for a in cmd if a.startswith("NJ=")), None)
        if nj is not None and make_builds["yes"]:  # what firmware/Makefile NJ=<n> puts out
            out = tmp_path / "build" / f"{'qemu' if 'qemu' in cmd else 'host'}-nj{nj}"
            out.mkdir(parents=True, exist_ok=True)
            (out / "orthosis").touch()
            (out / "orthosis.elf").touch()
            (out / "libfwcore.so").touch()
        return subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(subprocess, "run", fake_run)
    monkeypatch.setattr(processes, "FIRMWARE_DIR", tmp_path)
    build = tmp_path / "build"
    assert processes.build_firmware("host", n_joints=3) == build / "host-nj3" / "orthosis"
    assert "NJ=3" in ran[-1]
    assert processes.resolve_firmware("inproc", 1) == build / "host-nj1" / "libfwcore.so"
    assert processes.build_firmware("host") == build / "host" / "orthosis"
    assert not any(a.startswith("NJ=") for a in ran[-1])
    # the ARM build takes the device as the host build does: make qemu NJ=3 into build/qemu-nj3
    monkeypatch.setattr(targets, "missing_tools", lambda need_compiler=True: [])
    assert processes.build_firmware("qemu", n_joints=3) == build / "qemu-nj3" / "orthosis.elf"
    assert ran[-1][-4:] == ["qemu", "NJ=3", "-j2", "-s"]
    assert processes.build_firmware("qemu") == build / "qemu" / "orthosis.elf"
    assert not any(a.startswith("NJ=") for a in ran[-1])
    make_builds["yes"] = False  # a Makefile that ignores NJ: said so, not a missing file later
    with pytest.raises(FirmwareBuildError, match=r"NJ=5 -j2 -s built no .*host-nj5/orthosis: this firmware "
                                                 r"tree has no 5-joint build"):
        processes.build_firmware("host", n_joints=5)


# -- with the generated catalogue (firmware_link.devicecat) ------------------------------------
def test_what_the_handshake_sends_an_n_joint_device_is_in_its_catalogue(chain: Profile) -> None:
    from firmware_link.catalogue import catalogue_for_joints
    from rig.presets import PRESETS

    for prof in (load_profile("one_joint_example"), chain):
        n = prof.n_joints
        names = set(VirtualDevice(prof, DT, 0).firmware_calibration()) | set(nominal_model(prof))
        for controller, presets in PRESETS.items():
            for preset in presets:
                try:
                    names |= set(preset_params(controller, preset, n))
                except ValueError:  # a preset with gains that differ per joint: refused, tested above
                    continue
        known = set(catalogue_for_joints(n).choices("PARAM", "param_id"))
        assert names <= known, sorted(names - known)
        assert {f"Q{n}_MIN_DEG", f"POT{n}_ZERO_COUNTS", f"KP{n}", f"MODEL_M{n}"} <= names
        assert f"KP{n + 1}" not in names


class _Firmware:
    """A link whose far end answers the handshake as the firmware does and keeps what it got."""

    def __init__(self, cat: Catalogue) -> None:
        self.cat = cat
        self.url = "fake://"
        self.sent: list[tuple[int, bytes]] = []
        self.inbox: list[tuple[int, bytes]] = []

    def send(self, frame_id: int, payload: bytes) -> None:
        cat = self.cat
        self.sent.append((frame_id, payload))
        if frame_id == cat["HELLO"].frame_id:
            self.inbox.append((cat["IDENT"].frame_id, cat.encode_physical("IDENT", {
                "protocol_version": PROTOCOL_VERSION, "fw_major": 1, "fw_minor": 0, "fw_patch": 0,
                "max_waypoints": 64, "controllers": 0, "capabilities": 0})))
        elif frame_id == cat["CONFIG"].frame_id:
            n = sum(1 for i, _ in self.sent if i == cat["PARAM"].frame_id)
            self.inbox.append((cat["CONFIG_ACK"].frame_id, cat.encode_physical("CONFIG_ACK", {
                "result": 0, "controller": 0, "control_period_ticks": 1, "params_received": n,
                "bad_param_id": 0xFFFF, "bad_waypoint": 0xFF, "reserved": 0})))

    def recv(self, timeout: float) -> list[tuple[int, bytes]]:
        out, self.inbox = self.inbox, []
        return out


def test_the_handshake_sends_waypoints_of_n_angles() -> None:
    from firmware_link.catalogue import catalogue_for_joints
    from rig.errors import HandshakeError
    from rig.handshake import LinkConfig, handshake

    cat = catalogue_for_joints(3)
    link = _Firmware(cat)
    cfg = LinkConfig(controller="PID", control_period_ticks=1, link_timeout_ms=50, bad_frame_limit=10)
    wps = [(0.0, 0.0, 0.1, -0.2), (1.5, 0.3, -0.4, 0.5)]
    handshake(link, cat, cfg, {"KP3": 2.0}, wps, timeout=1.0)  # type: ignore[arg-type]
    got = [cat.decode_physical(i, p) for i, p in link.sent if i == cat["WAYPOINT"].frame_id]
    assert [g["index"] for g in got] == [0, 1]
    for g, w in zip(got, wps, strict=True):
        assert [g["t"], g["q1"], g["q2"], g["q3"]] == pytest.approx(list(w), abs=1e-3)
    params = [cat.decode_physical(i, p) for i, p in link.sent if i == cat["PARAM"].frame_id]
    assert [(p["param_id"], p["value"]) for p in params] == [(512, 2.0)]  # KP3: devicecat's id
    with pytest.raises(HandshakeError, match="waypoint 1 has 2 angles, waypoint 0 3: one per joint"):
        handshake(_Firmware(cat), cat, cfg, {}, [(0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0)],  # type: ignore[arg-type]
                  timeout=1.0)


def test_a_scenario_for_a_device_of_another_joint_count_loads_against_its_profile(tmp_path: Path) -> None:
    from rig.scenario import apply_overrides, load_scenario

    for suffix in (".toml", ".urdf"):
        (tmp_path / f"ex{suffix}").write_text(EXAMPLE.with_suffix(suffix).read_text())
    text = (tmp_path / "ex.toml").read_text().replace('status = "model"', 'status = "loop"')
    (tmp_path / "ex.toml").write_text(text.replace("one_joint_example.urdf", "ex.urdf"))
    scenario = tmp_path / "swing.toml"
    scenario.write_text('[scenario]\nname = "swing"\nduration = 2.0\n\n[therapy]\n'
                        'waypoints = [[0.0, 0.0], [1.0, 30.0], [2.0, 0.0]]\n\n[initial]\nq_deg = [-5.0]\n'
                        '\n[controller]\nname = "PID"\nparams = { KP1 = 2.0 }\n')
    with pytest.raises(ScenarioError, match=r"therapy\.waypoints: expected a list of 1 to 64 waypoints "
                                            r"\[t_s, q1_deg, q2_deg\]"):
        load_scenario(scenario)  # against the file's profile, the orthosis
    sc = apply_overrides(load_scenario(scenario, profile=tmp_path / "ex.toml"), profile=tmp_path / "ex.toml")
    assert sc.waypoints == [(0.0, 0.0), (1.0, 30.0), (2.0, 0.0)] and sc.initial_q_deg == (-5.0,)
    assert sc.controller.firmware_params(1)["KP1"] == 2.0
    bad = scenario.read_text().replace("KP1 = 2.0", "KP2 = 2.0")
    scenario.write_text(bad)
    with pytest.raises(ScenarioError, match=r"controller\.params\.KP2: unknown firmware parameter"):
        load_scenario(scenario, profile=tmp_path / "ex.toml")  # the 1-joint catalogue has no KP2
    ok = scenario.read_text().replace("KP2 = 2.0", "KP1 = 2.0")
    scenario.write_text(ok)
    assert load_scenario(scenario, profile=EXAMPLE).initial_q_deg == (-5.0,)  # the bundled example
