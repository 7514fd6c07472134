"""The torque-drive class's device side (the [FSMC-exo] exoskeleton): each model against a hand
calculation, device_spec, the firmware's calibration, the exoskeleton's Plant holding a pose,
and a 1 s lockstep-like loop sample -> PID on the counts -> actuate -> step."""

from __future__ import annotations

import math
import time

import pybullet as pb
import pytest

from sim import Fixture, Plant
from sim.exoskeleton import ExoskeletonPlant
from virtual_device import TorqueDevice, device_spec, load_profile
from virtual_device.drives import AnglePot, AnglePotParams, BipolarAdc, FtParams, FtSensor
from virtual_device.noise import NoiseSource
from virtual_device.profile import ProfileError

DT = 1e-3
EXO = "upper_limb_exoskeleton"


@pytest.fixture(scope="module")
def profile():
    return load_profile(EXO)


@pytest.fixture
def device(profile):
    return TorqueDevice(profile, DT, seed=7)


# -- device_spec -----------------------------------------------------------------------------
def test_device_spec_exoskeleton_and_orthosis(profile):
    s = device_spec(profile)
    assert (s.n_joints, s.drives, s.ft_sensor, s.deadman) == (7, ("torque",) * 7, True, True)
    o = device_spec(load_profile())
    assert (o.n_joints, o.drives, o.ft_sensor, o.deadman) == (2, ("pwm", "pwm"), False, False)


# -- the A/D and D/A cards -------------------------------------------------------------------
def test_bipolar_adc_offset_binary_round_to_nearest(profile):
    adc = BipolarAdc.from_profile(profile)
    # +-10 V, 12 bit: LSB = 20/4096 = 4.8828125 mV, 0 V = code 2048
    assert adc.lsb == pytest.approx(20.0 / 4096)
    assert adc.counts(0.0) == 2048
    assert adc.counts(1.0) == 2253  # 2048 + 204.8 -> 2252.8 rounds to 2253
    assert adc.counts(0.4 * adc.lsb) == 2048 and adc.counts(0.6 * adc.lsb) == 2049
    assert adc.counts(-10.0) == 0 and adc.counts(10.0) == 4095 and adc.counts(-12.0) == 0


def test_dac_counts_to_volts(device):
    dac = device.dac
    assert dac.volts(2048) == 0.0
    assert dac.volts(2458) == pytest.approx(410 * 20.0 / 4096)  # 2.001953 V
    assert dac.volts(0) == -10.0
    assert dac.volts(4095) == pytest.approx(10.0 - 20.0 / 4096)
    assert dac.volts(5000) == dac.volts(4095) and dac.volts(-3) == -10.0  # the register's 12 bits


# -- the servo chain: D/A counts -> volts -> drive torque -> joint torque --------------------
def test_servo_chain_hand_calculation(device):
    drive = device.drives[2]  # shoulder rotation: SGMAV-04A, 40:1, Bowden
    v = 410 * 20.0 / 4096  # 2458 counts
    t_motor = v / 3.0 * 1.27  # Pn400: 3 V per rated torque 1.27 N.m -> 0.847493 N.m
    eta = 0.85 * 0.73
    # the 1 ms reference lag: the first 1 ms step reaches 1 - e^-1 of the reference
    dac, omega = [2048, 2048, 2458, 2048, 2048, 2048, 2048], [0.0, 0.0, 1.0, 0, 0, 0, 0]
    tau = device.actuate(dac, [True] * 7, omega)
    assert drive.torque == pytest.approx(t_motor * (1.0 - math.exp(-1.0)), rel=1e-12)
    for _ in range(30):  # 30 time constants: settled
        tau = device.actuate(dac, [True] * 7, omega)
    assert tau[2] == pytest.approx(t_motor * 40 * eta, rel=1e-9)  # driving: 21.034 N.m
    assert tau[2] == pytest.approx(21.034, abs=1e-3)
    assert tau[0] == 0.0
    # back-driven (the joint moves against the torque): N T / eta
    assert drive.step(v, True, -1.0) == pytest.approx(t_motor * 40 / eta, rel=1e-9)
    # at rest: the mean of the two
    assert drive.step(v, True, 0.0) == pytest.approx(t_motor * 20 * (eta + 1 / eta), rel=1e-9)
    # servo-off: no torque at once, and the lag starts again from zero
    assert drive.step(v, False, 1.0) == 0.0 and drive.torque == 0.0


def test_servo_clips_at_peak_torque(device):
    drive = device.drives[0]
    # the D/A's top code asks 9.995/3 x 1.27 = 4.231 N.m, under the 4.46 N.m peak
    assert drive.reference_torque(device.dac.volts(4095)) == pytest.approx(9.9951171875 / 3 * 1.27)
    assert drive.reference_torque(12.0) == 4.46 and drive.reference_torque(-12.0) == -4.46


def test_wrist_bldc_driver(device):
    drive = device.drives[5]  # JGA25: 0.1 N.m/V at the output, 2 ms lag, eta 0.6
    for _ in range(60):
        t = drive.step(5.0, True, 1.0)
    assert t == pytest.approx(0.5, rel=1e-9)  # driving: the reference itself
    assert drive.step(5.0, True, -1.0) == pytest.approx(0.5 / 0.6**2, rel=1e-9)  # back-driven: T / eta^2


def test_calibration_from_the_models(device):
    cal = device.firmware_calibration()
    assert cal["TQ1_NM_PER_VOLT"] == pytest.approx(1.27 / 3 * 40 * 0.85 * 0.73)  # 10.507
    assert cal["TQ1_MAX_NM"] == pytest.approx(9.9951171875 / 3 * 1.27 * 40 * 0.85 * 0.73)  # 105.02
    assert cal["TQ6_NM_PER_VOLT"] == pytest.approx(0.1) and cal["TQ7_MAX_NM"] == pytest.approx(0.9995117)
    assert cal["DAC_ZERO_COUNTS"] == 2048 and cal["DAC_VOLTS_PER_COUNT"] == pytest.approx(20 / 4096)
    # the pot's zero: 10 V x (0.5 + 4 x 0.005 x 0.25) = 5.05 V -> 2048 + 5.05/LSB = 3082.24
    assert cal["POT4_ZERO_COUNTS"] == pytest.approx(3082.24)
    assert cal["POT4_DEG_PER_COUNT"] == pytest.approx(345.0 / 10.0 * 20 / 4096)  # 0.16846
    assert cal["FT_ZERO_COUNTS"] == 2048
    assert cal["FT_N_PER_COUNT"] == pytest.approx(125.0 / 10.0 * 20 / 4096)  # 0.0610 N
    assert cal["FT_NM_PER_COUNT"] == pytest.approx(3.0 / 10.0 * 20 / 4096)  # 1.46 mN.m
    assert cal["INTERACTION_LIMIT_N"] == 40.0 and cal["DEADMAN_MS"] == 10.0
    n = 7
    expected = {f"{k}{j}_{s}" for j in range(1, n + 1) for k, s in
                (("POT", "ZERO_COUNTS"), ("POT", "DEG_PER_COUNT"), ("TQ", "NM_PER_VOLT"), ("TQ", "MAX_NM"))}
    expected |= {"DAC_ZERO_COUNTS", "DAC_VOLTS_PER_COUNT", "FT_ZERO_COUNTS", "FT_N_PER_COUNT",
                 "FT_NM_PER_COUNT", "INTERACTION_LIMIT_N", "INTERACTION_MS", "DEADMAN_MS"}
    assert set(cal) == expected


# -- the potentiometer on the bipolar A/D ----------------------------------------------------
def test_pot_angle_to_counts_and_back(profile, device):
    pot = AnglePot(AnglePotParams.from_profile(profile), device.adc, NoiseSource(0, 0.0))
    # 30 deg: x = 202.5/345 = 0.586957; V = 10 (x + 0.02 x (1 - x)) = 5.918053 V
    # counts = floor((5.918053 + 10) / 4.8828125 mV + 0.5) = floor(3260.02 + 0.5) = 3260
    assert pot.voltage(math.radians(30.0)) == pytest.approx(5.918053, abs=1e-6)
    assert pot.counts(math.radians(30.0)) == 3260
    zero, per = pot.calibration()
    back = (3260 - zero) * per  # 29.944 deg: the firmware's linear reading, bow and LSB included
    assert back == pytest.approx(29.944, abs=1e-3)
    assert abs(back - 30.0) < per  # within a count
    # the wiper's stops: beyond the travel the rails (0 V = 2048, 10 V = 4095)
    assert pot.counts(math.radians(-200.0)) == 2048 and pot.counts(math.radians(200.0)) == 4095


# -- the Nano25 ------------------------------------------------------------------------------
def test_ft_counts_for_a_known_wrench(profile, device):
    ft = FtSensor(FtParams.from_profile(profile), device.adc, [NoiseSource(0, 0.0) for _ in range(6)])
    # forces: 10 V per 125 N; torques: 10 V per 3 N.m; then the A/D (2048 + V / 4.8828 mV)
    #   fx 10 N -> 0.8 V -> 2211.84 -> 2212;  fy -20 N -> -1.6 V -> 1720.32 -> 1720
    #   fz 30 N -> 2.4 V -> 2539.52 -> 2540;  tx 0.5 N.m -> 1.6667 V -> 2389.33 -> 2389
    #   ty 0 -> 2048;                          tz -1 N.m -> -3.3333 V -> 1365.33 -> 1365
    assert ft.counts((10.0, -20.0, 30.0, 0.5, 0.0, -1.0)) == (2212, 1720, 2540, 2389, 2048, 1365)
    assert ft.counts((200.0, -200.0, 0.0, 5.0, 0.0, 0.0))[:4] == (4095, 0, 2048, 4095)  # +-10 V rails


class Push(Fixture):
    """A constant world force at a point of the hand."""

    def __init__(self, f, local_point, link="hand"):
        self.f, self.local_point, self.link = f, local_point, link

    def force(self, point_world, t):
        return self.f


def test_ft_reads_the_handle_force_from_the_plant(profile):
    plant = Plant(profile, DT)
    try:
        handle = (0.0, 0.0, -plant.model.links[plant.head].com)
        plant.add_fixture(Push((4.0, -3.0, 2.0), handle))
        plant.add_fixture(Push((0.0, 5.0, 0.0), (0.0, 0.0, handle[2] - 0.02)))  # 2 cm below the handle
        plant.reset((0.0,) * 7)
        plant.step((0.0,) * 7)
        w = plant.handle_wrench
        # zero pose: the hand's axes are the world's; moment of 5 N (+y) 2 cm below (-z): d x f
        # = (0, 0, -0.02) x (0, 5, 0) = (0.1, 0, 0)
        assert w == pytest.approx((4.0, 2.0, 2.0, 0.1, 0.0, 0.0), abs=1e-6)  # PyBullet's float32 frames
        device = TorqueDevice(profile, DT, seed=3, wrench_source=lambda: plant.handle_wrench)
        device.ft._noise = [NoiseSource(0, 0.0) for _ in range(6)]
        counts = device.sample(plant.q)[7:13]
        # 4 N -> 0.32 V -> 2113.5 -> 2114 (ties up); 2 N -> 0.16 V -> 2080.77 -> 2081;
        # 0.1 N.m -> 0.333 V -> 2116.27 -> 2116
        assert counts == (2114, 2081, 2081, 2116, 2048, 2048)
        # tau_ext: J^T f of both pushes
        assert len(plant.tau_ext) == 7 and any(abs(t) > 0.1 for t in plant.tau_ext)
    finally:
        plant.close()


# -- the dead-man ----------------------------------------------------------------------------
def test_deadman_bit(device):
    assert len(device.sample((0.0,) * 7)) == 7 + 6 + 1
    assert device.sample((0.0,) * 7)[-1] == 1  # pressed at power-up of the session
    device.set_deadman(False)
    assert device.sample((0.0,) * 7)[-1] == 0
    device.set_deadman(True)
    assert device.sample((0.0,) * 7)[-1] == 1


def test_orthosis_profile_is_refused_by_torque_device():
    with pytest.raises(ProfileError, match="torque-class joints only"):
        TorqueDevice(load_profile(), DT, seed=0)


# -- the exoskeleton's Plant -----------------------------------------------------------------
Q0 = (0.3, 0.4, 0.2, 0.8, 0.3, 0.2, 0.1)


def test_plant_dispatches_and_holds_a_pose_with_its_gravity_model(profile):
    plant = Plant(profile, DT)
    try:
        assert isinstance(plant, ExoskeletonPlant) and plant.n == 7
        assert type(Plant(load_profile(), DT)) is Plant
        m = plant.model
        tau = tuple((m.gravity_torque(Q0) - m.balance_torque(Q0)).tolist())
        # the model's holding torque against PyBullet's inverse dynamics at rest, springs off
        ident = pb.calculateInverseDynamics(plant.body, list(Q0), [0.0] * 7, [0.0] * 7,
                                            physicsClientId=plant._cid)
        err = max(abs(a - (b - s)) for a, b, s in zip(tau, ident, m.balance_torque(Q0), strict=True))
        assert err < 1e-5  # measured 2e-8 N.m
        plant.reset(Q0)
        assert plant.spring_torque == pytest.approx(tuple(m.balance_torque(Q0)), abs=1e-5)
        for _ in range(1000):  # 1 s at 1 kHz, open loop
            plant.step(tau)
        drift = max(abs(math.degrees(a - b)) for a, b in zip(plant.q, Q0, strict=True))
        # an open-loop hold of an unstable equilibrium: measured 0.38 deg after 1 s (pronation,
        # the lightest joint, 1.7e-3 kg.m^2), 0.05 deg on the shoulder
        assert drift < 1.0
        gt = plant.ground_truth()
        assert gt.tau_motor == tau and gt.tau_friction == (0.0,) * 7 and len(gt.ee) == 3
    finally:
        plant.close()


def test_plant_locked_joint_and_refused_faults(profile):
    plant = Plant(profile, DT)
    try:
        plant.reset(Q0)
        plant.set_locked(3, True)
        for _ in range(300):
            plant.step((0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0))
        assert abs(plant.q[3] - Q0[3]) < 1e-3
        with pytest.raises(ProfileError, match="no joint friction"):
            plant.set_friction_scale(0, 3.0)
        with pytest.raises(ProfileError, match="no gear backlash"):
            plant.set_backlash(0, 0.01)
    finally:
        plant.close()


def _pid_loop(profile, seconds=1.0):
    """sample -> PID on the pot counts (with the model's holding torque at the target as a
    feedforward) -> D/A counts -> actuate -> step, at 1 kHz."""
    plant = Plant(profile, DT)
    device = TorqueDevice(profile, DT, seed=11, wrench_source=lambda: plant.handle_wrench)
    cal = device.firmware_calibration()
    n = 7
    zero = [cal[f"POT{j}_ZERO_COUNTS"] for j in range(1, n + 1)]
    rad = [math.radians(cal[f"POT{j}_DEG_PER_COUNT"]) for j in range(1, n + 1)]
    k_v = [1.0 / (cal[f"TQ{j}_NM_PER_VOLT"] * cal["DAC_VOLTS_PER_COUNT"]) for j in range(1, n + 1)]
    t_max = [cal[f"TQ{j}_MAX_NM"] for j in range(1, n + 1)]
    # per joint: inertia about its axis at Q0 (kg.m^2) -> PD at 25 rad/s, zeta 0.9, plus I
    inertia = (0.53, 0.52, 0.067, 0.12, 0.0017, 0.0032, 0.0036)
    wn = 25.0
    kp = [i * wn * wn for i in inertia]
    kd = [2 * 0.9 * i * wn for i in inertia]
    ki = [k * 2.0 for k in kp]
    # the holding torque at the target from the plant's own model (gravity minus the springs)
    ff = (plant.model.gravity_torque(Q0) - plant.model.balance_torque(Q0)).tolist()
    start = tuple(a + math.radians(5.0) * (-1) ** j for j, a in enumerate(Q0))
    plant.reset(start)
    integ = [0.0] * n
    prev = None
    dfilt = [0.0] * n
    alpha = 1.0 - math.exp(-DT / 5e-3)  # 5 ms derivative filter
    steps = round(seconds / DT)
    enable = (True,) * n
    t0 = time.process_time()
    for _ in range(steps):
        raw = device.sample(plant.q)
        q = [(raw[j] - zero[j]) * rad[j] for j in range(n)]
        if prev is None:
            prev = q
        dac = []
        for j in range(n):
            e = Q0[j] - q[j]
            integ[j] += e * DT
            dfilt[j] += alpha * ((q[j] - prev[j]) / DT - dfilt[j])
            tau = ff[j] + kp[j] * e + ki[j] * integ[j] - kd[j] * dfilt[j]
            tau = max(-t_max[j], min(t_max[j], tau))
            dac.append(max(0, min(4095, round(2048 + tau * k_v[j]))))
        prev = q
        plant.step(device.actuate(dac, enable, plant.dq))
    us = (time.process_time() - t0) / steps * 1e6  # process CPU time, as rig bench
    err = [math.degrees(a - b) for a, b in zip(plant.q, Q0, strict=True)]
    plant.close()
    return us, err


def test_lockstep_like_pid_loop_holds_and_is_fast(profile):
    us, err = _pid_loop(profile)
    # started 5 deg off on every joint: within 1 deg after 1 s (the pot's LSB is 0.168 deg)
    assert max(abs(e) for e in err) < 1.0, err
    # the whole rig's goal is <= 200 us a tick (5x real time); plant + device measured 75-90 us
    # on this 2-core machine under load; the bound here only catches a gross regression
    assert us < 400.0, us


# -- the Bowden cable's compliance (cable="compliant") ---------------------------------------
def test_cable_spring_halves_beyond_the_preload(profile):
    dev = TorqueDevice(profile, DT, seed=0, cable="compliant")
    c = dev.drives[0].cable
    assert dev.drives[5].cable is None  # the wrist's gearmotors have no cable
    k = 2 * 0.04**2 * 1e11 * math.pi * 3e-3**2 / 4 / (1.2 * 2)  # 942.5 N.m/rad
    assert c.params.stiffness == pytest.approx(k, rel=1e-3)
    assert c.params.preload_torque == pytest.approx(2 * 100.0 * 0.04)  # 8 N.m
    assert c.params.inertia == pytest.approx(40**2 * 0.4e-4)  # N^2 J = 0.064 kg.m^2
    assert c.spring(4.0 / k) == pytest.approx(4.0, rel=1e-3)
    assert c.spring(16.0 / k) == pytest.approx(8.0 + 0.5 * 8.0, rel=1e-3)  # one cable slack
    assert c.spring(-16.0 / k) == pytest.approx(-12.0, rel=1e-3)


def test_cable_drive_side_mode_frequency_and_decay(profile):
    """The servo off and the joint held: the drive side rings on the cable at
    sqrt(k / N^2 J) / 2 pi = 19.3 Hz, decaying at the damping ratio 0.05."""
    dev = TorqueDevice(profile, DT, seed=0, cable="compliant")
    d = dev.drives[0]
    d.cable.deflection = 4.0 / d.cable.params.stiffness  # 4 N.m, inside the preload
    out = [d.step(0.0, False, 0.0) for _ in range(1000)]
    ups = [i for i in range(1, len(out)) if out[i - 1] < 0.0 <= out[i]]
    f = (len(ups) - 1) / ((ups[-1] - ups[0]) * DT)
    f0 = math.sqrt(942.5 / 0.064) / (2 * math.pi)
    assert f == pytest.approx(f0 * math.sqrt(1 - 0.05**2), rel=0.03)  # measured 19.2 Hz
    # the peaks one period apart: exp(-2 pi zeta / sqrt(1 - zeta^2)) = 0.730
    period = round(1.0 / (f * DT))
    peaks = [max(out[ups[i]:ups[i] + period]) for i in (2, 3)]
    assert peaks[1] / peaks[0] == pytest.approx(0.730, abs=0.03)


def test_compiled_sample_matches_the_models(profile):
    """The straight-line sample against the models' own methods, same seeds, over poses that
    reach both wiper stops, with a pot's mounting offset and the dead-man released."""
    import random
    fast, slow = TorqueDevice(profile, DT, seed=5), TorqueDevice(profile, DT, seed=5)
    rng = random.Random(2)
    for k in range(300):
        q = [rng.uniform(-3.3, 3.3) for _ in range(7)]
        w = [rng.uniform(-150, 150) for _ in range(3)] + [rng.uniform(-4, 4) for _ in range(3)]
        if k == 100:
            for d in (fast, slow):
                d.pots[2].offset_deg = 7.5
                d.set_deadman(False)
        assert fast.sample(q, w) == slow.sample_slow(q, w)
