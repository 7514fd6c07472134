"""Device models against numbers worked by hand (spec/device.md)."""

from __future__ import annotations

import math

import pytest

from virtual_device import VirtualDevice, load_profile
from virtual_device.hbridge import HBridge, HBridgeParams
from virtual_device.motor import GearMotor, MotorParams
from virtual_device.noise import NoiseSource
from virtual_device.sensors import (
    AdcParams,
    CurrentSensor,
    CurrentSensorParams,
    Potentiometer,
    PotParams,
)

PROFILE = load_profile()
DT = 1e-3


def quiet_pot() -> Potentiometer:
    p = PotParams.from_profile(PROFILE)
    return Potentiometer(PotParams(p.travel, p.centre, p.nonlinearity, 0.0), AdcParams(12, 3.3),
                         NoiseSource(0, 0.0))


def quiet_current_sensor() -> CurrentSensor:
    p = CurrentSensorParams.from_profile(PROFILE)
    return CurrentSensor(CurrentSensorParams(p.sensitivity, p.zero, p.supply, p.divider, 0.0),
                         AdcParams(12, 3.3), NoiseSource(0, 0.0))


def test_stall_current_is_075_a_at_12_v() -> None:
    # 12 V / 16 ohm = 0.75 A once the 31 us electrical transient is over
    motor = GearMotor(MotorParams.from_profile(PROFILE), DT)
    bridge = HBridge(HBridgeParams.from_profile(PROFILE))
    for _ in range(5):
        v, connected = bridge.output(1.0, True)
        tau = motor.step(v, connected, 0.0)
    assert motor.current == pytest.approx(0.75, abs=1e-9)
    # stall torque at the output: 0.55 * 248.98 * 3.163e-3 * 0.75 = 0.3249 N.m before the
    # Coulomb friction (0.55 * 248.98 * 0.253e-3 = 0.0346 N.m): 0.290 N.m net, the datasheet's
    assert tau == pytest.approx(0.3249, abs=5e-4)
    assert tau - MotorParams.from_profile(PROFILE).coulomb_out == pytest.approx(0.29, abs=2e-3)


def test_free_run_speed_is_about_130_rpm() -> None:
    """Integrate the unloaded gearmotor (rotor inertia only) from rest at 12 V."""
    mp = MotorParams.from_profile(PROFILE)
    motor = GearMotor(mp, 1e-4)
    inertia = mp.reflected_inertia  # at the output shaft
    omega = 0.0
    for _ in range(200_000):  # 20 s, far beyond the mechanical time constant
        tau = motor.step(12.0, True, omega) - mp.coulomb_out * math.copysign(1.0, omega or 1.0)
        omega += tau / inertia * 1e-4
    rpm = omega * 60 / (2 * math.pi)
    # (12 V - 0.08 A * 16 ohm) / 3.163e-3 V.s/rad / 248.98 = 13.61 rad/s = 130 rpm, at 80 mA
    assert rpm == pytest.approx(130.0, abs=1.0)
    assert motor.current == pytest.approx(0.081, abs=0.002)  # 80 mA Coulomb + 1 mA viscous


def test_rl_circuit_is_discretised_exactly() -> None:
    mp = MotorParams.from_profile(PROFILE)
    motor = GearMotor(mp, DT)
    motor.step(6.0, True, 0.0)
    tau_e = mp.inductance / mp.resistance
    assert motor.current == pytest.approx(6.0 / 16.0 * (1 - math.exp(-DT / tau_e)), rel=1e-12)
    # average over the step of V/R (1 - exp(-t/tau))
    avg = 6.0 / 16.0 * (1 - tau_e / DT * (1 - math.exp(-DT / tau_e)))
    assert motor.current_avg == pytest.approx(avg, rel=1e-12)


def test_back_emf_opposes_motion() -> None:
    motor = GearMotor(MotorParams.from_profile(PROFILE), DT)
    for _ in range(5):
        motor.step(0.0, True, 1.0)  # shorted motor turned at 1 rad/s
    # i = -ke N omega / R = -3.163e-3 * 248.98 / 16 = -49.2 mA: braking
    assert motor.current == pytest.approx(-3.163e-3 * 248.98 / 16.0, rel=1e-6)


def test_hbridge_voltage_enable_and_fault() -> None:
    b = HBridge(HBridgeParams.from_profile(PROFILE))
    assert b.output(0.5, True) == (6.0, True)
    assert b.output(-0.25, True) == (-3.0, True)
    assert b.output(2.0, True) == (12.0, True)  # duty is clamped to +-1
    assert b.output(0.5, False) == (0.0, False)
    assert not b.diag
    b.fault = True
    assert b.output(0.5, True) == (0.0, False)
    assert b.diag
    assert b.sense_voltage(0.5, True) == pytest.approx(0.07)


@pytest.mark.parametrize(
    ("deg", "counts"),
    [
        # x = (deg + 150) / 300; V/Vref = x + 4 * 0.01 * x (1 - x); counts = floor(4096 V/Vref)
        (0.0, 2088),     # x = 0.5:  0.51     * 4096 = 2088.96
        (45.0, 2699),    # x = 0.65: 0.6591   * 4096 = 2699.67
        (-45.0, 1470),   # x = 0.35: 0.3591   * 4096 = 1470.87
        (-150.0, 0),     # x = 0: the bottom rail
        (150.0, 4095),   # x = 1: 4096 clamps to the top code
    ],
)
def test_potentiometer_counts(deg: float, counts: int) -> None:
    pot = quiet_pot()
    assert pot.counts(math.radians(deg)) == counts


def test_potentiometer_calibration_recovers_small_angles() -> None:
    pot = quiet_pot()
    zero, per = pot.calibration()
    assert per == pytest.approx(300 / 4096)
    for deg in (-10.0, -1.0, 0.0, 3.0, 10.0):
        est = (pot.counts(math.radians(deg)) - zero) * per
        assert est == pytest.approx(deg, abs=0.15)  # one count plus the bow's slope


@pytest.mark.parametrize(
    ("amps", "counts"),
    [
        # V_pin = (2.5 + 0.1 I) * 0.66; counts = floor(V_pin * 4096 / 3.3)
        (0.0, 2048),     # 1.65 V
        (0.75, 2109),    # 1.6995 V -> 2109.44
        (-0.5, 2007),    # 1.617 V  -> 2007.04
        (30.0, 4095),    # 5.5 V clips at the 5 V supply -> 3.3 V at the pin
    ],
)
def test_current_sensor_counts(amps: float, counts: int) -> None:
    assert quiet_current_sensor().counts(amps) == counts


def test_current_span_is_about_60_counts() -> None:
    cs = quiet_current_sensor()
    assert cs.counts(0.75) - cs.counts(0.0) in range(58, 64)
    zero, per = cs.calibration()
    assert zero == pytest.approx(2048.0)
    assert per == pytest.approx(0.0122, abs=1e-4)  # 12 mA per count


def test_noise_is_seeded_and_reproducible() -> None:
    a = VirtualDevice(PROFILE, DT, seed=7)
    b = VirtualDevice(PROFILE, DT, seed=7)
    c = VirtualDevice(PROFILE, DT, seed=8)
    qa = [a.sample((0.1, -0.05)) for _ in range(200)]
    assert qa == [b.sample((0.1, -0.05)) for _ in range(200)]
    assert qa != [c.sample((0.1, -0.05)) for _ in range(200)]
    assert len({s[0] for s in qa}) > 1  # the noise is there


def test_firmware_calibration_is_complete() -> None:
    cal = VirtualDevice(PROFILE, DT, seed=0).firmware_calibration()
    assert cal["MOTOR_KT_OUT"] == pytest.approx(0.55 * 248.98 * 3.163e-3)
    assert cal["POT1_DEG_PER_COUNT"] == pytest.approx(300 / 4096)
    assert cal["CUR1_ZERO_COUNTS"] == pytest.approx(2048.0)
