"""The emulated device: per joint an H-bridge, a gearmotor, a potentiometer and
a current sensor, built from one profile. Plain objects, no physics engine.

N joints, from ``device.joints``; each joint's hardware from the shared sections and its
overrides (``Profile.for_joint``). ADC channel order (the SENSOR message): pot1..potN, then
cur1..curN.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from virtual_device.hbridge import HBridge, HBridgeParams, pwm_ripple
from virtual_device.motor import GearMotor, MotorParams
from virtual_device.noise import NoiseSource
from virtual_device.profile import Profile, ProfileError
from virtual_device.sensors import (
    AdcParams,
    CurrentSensor,
    CurrentSensorParams,
    Potentiometer,
    PotParams,
)

CURRENT_SOURCES = ("phidgets", "vnh5019")
PWM_TRIGGERS = ("synchronous", "asynchronous")


@dataclass
class JointHardware:
    bridge: HBridge
    motor: GearMotor
    pot: Potentiometer
    current_sensor: CurrentSensor


class VirtualDevice:
    """Everything between the firmware's pins and the joints.

    Parameters
    ----------
    profile
        The device profile.
    dt
        Step (s), the rig's tick.
    seed
        Seeds every noise source (one independent stream per sensor).
    """

    def __init__(self, profile: Profile, dt: float, seed: int, current_source: str = "phidgets") -> None:
        if current_source not in CURRENT_SOURCES:
            raise ValueError(
                f"current source {current_source!r}: expected one of {', '.join(CURRENT_SOURCES)}")
        self.profile = profile
        self.dt = dt
        #: what feeds the current ADC channels: the Phidgets 20 A sensor in series with the
        #: motor (signed), or the VNH5019's own sense pin (|I| while driving, 0 otherwise)
        self.current_source = current_source
        adc = AdcParams.from_profile(profile)
        self.adc = adc
        n = len(profile.joints)
        views = [profile.for_joint(j) for j in range(n)]
        #: each joint's motor parameters (``motor_params`` is joint 1's)
        self.joint_motor_params = [MotorParams.from_profile(v) for v in views]
        self.motor_params = self.joint_motor_params[0]
        # children are keyed by index: the sensors' streams do not depend on the last one
        streams = np.random.SeedSequence(seed).spawn(2 * n + 1)
        trigger = str(profile["adc.pwm_trigger"])
        if trigger not in PWM_TRIGGERS:
            raise ProfileError(f"{profile.path}: adc.pwm_trigger: expected one of "
                               f"{', '.join(PWM_TRIGGERS)}, got {trigger!r}")
        #: where in the PWM period the ADC samples the current (from the middle of the on-pulse)
        self.pwm_phase = profile.number("adc.pwm_sample_phase")
        self._phase_rng = np.random.default_rng(streams[2 * n]) if trigger == "asynchronous" else None
        self.joints = []
        self._ripples = []
        for j, v in enumerate(views):
            bridge_params = HBridgeParams.from_profile(v)
            pot_params = PotParams.from_profile(v)
            cur_params = CurrentSensorParams.from_profile(v)
            m = self.joint_motor_params[j]
            self._ripples.append((bridge_params.supply, m.resistance, m.inductance,
                                  1.0 / v.number("hbridge.pwm_frequency", positive=True)))
            self.joints.append(JointHardware(
                bridge=HBridge(bridge_params),
                motor=GearMotor(m, dt),
                pot=Potentiometer(pot_params, adc, NoiseSource(streams[2 * j], pot_params.noise)),
                current_sensor=CurrentSensor(
                    cur_params, adc, NoiseSource(streams[2 * j + 1], cur_params.noise)
                ),
            ))
        self._ripple = self._ripples[0]
        self._vnh = current_source == "vnh5019"
        self._compile_sample()

    def actuate(self, duty: Sequence[float], enable: Sequence[bool],
                omega: Sequence[float]) -> tuple[float, ...]:
        """Bridge and motor over one step: joint torques (N.m), Coulomb friction excluded."""
        out = []
        for hw, d, e, w in zip(self.joints, duty, enable, omega, strict=True):
            v, c = hw.bridge.output(d, e)
            out.append(hw.motor.step(v, c, w))
        return tuple(out)

    def ripple(self, voltage: float, phase: float | None = None, joint: int = 0) -> float:
        """The PWM current ripple (A) the ADC sees at a terminal voltage (period-averaged), on
        joint ``joint``'s bridge and motor (0-based)."""
        supply, r, ind, period = self._ripples[joint]
        at = self.pwm_phase if phase is None else phase
        return pwm_ripple(voltage / supply, at, supply, r, ind, period)

    def sample_phase(self) -> float:
        """The PWM phase of this sample: fixed when the PWM triggers the ADC, else uniform."""
        rng = self._phase_rng
        return self.pwm_phase if rng is None else float(rng.random())

    def _compile_sample(self) -> None:
        """``sample`` straight-line over this device's joints (once a tick on the loop's path)."""
        ns: dict[str, Any] = {"sample_phase": self.sample_phase, "ripple": self.ripple,
                              "adc_counts": self.adc.counts}
        js = range(len(self.joints))
        lines = ["def sample(q):", "    phase = sample_phase()"]
        for j, hw in enumerate(self.joints):
            ns[f"m{j}"], ns[f"pot{j}"] = hw.motor, hw.pot.counts
            ns[f"cur{j}"], ns[f"sense{j}"] = hw.current_sensor.counts, hw.bridge.sense_voltage
            count = f"adc_counts(sense{j}(i, i != 0.0))" if self._vnh else f"cur{j}(i)"
            lines += [f"    i = m{j}.current",
                      f"    if i != 0.0 and m{j}.voltage != 0.0:",
                      f"        i += ripple(m{j}.voltage, phase, {j})",
                      f"    c{j} = {count}"]
        pots, curs = "".join(f"pot{j}(q[{j}]), " for j in js), "".join(f"c{j}, " for j in js)
        lines.append(f"    return ({pots}{curs})")
        exec("\n".join(lines) + "\n", ns)
        self._sample: Callable[[Sequence[float]], tuple[int, ...]] = ns["sample"]

    def sample(self, q: Sequence[float]) -> tuple[int, ...]:
        """The 2N ADC channels at this instant: pot1..potN, cur1..curN. The currents are the
        motor model's (period-averaged) current plus the PWM ripple at the sampling phase."""
        return self._sample(q)

    def status_bits(self) -> int:
        """SENSOR.status: bit j set while bridge j's DIAG pin is asserted."""
        bits = 0
        for j, hw in enumerate(self.joints):
            bits |= int(hw.bridge.diag) << j
        return bits

    def firmware_calibration(self) -> dict[str, float]:
        """PARAM values the firmware gets at the handshake: its calibration of
        the sensors and its model of the actuators (nominal, as a bench
        calibration and the datasheets would give them)."""
        out: dict[str, float] = {}
        for j, hw in enumerate(self.joints, start=1):
            zero, per = hw.pot.calibration()
            out[f"POT{j}_ZERO_COUNTS"] = zero
            out[f"POT{j}_DEG_PER_COUNT"] = per
            zero, per = hw.current_sensor.calibration()
            if self.current_source == "vnh5019":  # unsigned: the sign comes from the duty
                zero, per = 0.0, self.adc.vref / (1 << self.adc.bits) / hw.bridge.params.sense
            out[f"CUR{j}_ZERO_COUNTS"] = zero
            out[f"CUR{j}_AMPS_PER_COUNT"] = per
        m = self.motor_params
        for j, mj in enumerate(self.joint_motor_params[1:], start=2):
            for name, a, b in (("resistance", m.resistance, mj.resistance), ("kt", m.kt_out, mj.kt_out),
                               ("ke", m.ke_out, mj.ke_out)):
                if a != b:
                    raise ProfileError(
                        f"{self.profile.path}: motor.{self.profile.joints[j - 1]}.{name}: joint {j}'s "
                        f"motor differs from joint 1's in {name}, but the firmware's motor model "
                        f"(MOTOR_R_OHM, MOTOR_KT_OUT, MOTOR_KE_OUT) is one for every joint; "
                        f"override only its mechanical numbers (friction, inertia, efficiency)")
            if self.joints[j - 1].bridge.supply != self.joints[0].bridge.supply:
                raise ProfileError(f"{self.profile.path}: hbridge.{self.profile.joints[j - 1]}.supply: "
                                   f"one supply (SUPPLY_V) for every joint's bridge")
        out["MOTOR_R_OHM"] = m.resistance
        out["MOTOR_KT_OUT"] = m.kt_out
        out["MOTOR_KE_OUT"] = m.ke_out
        out["SUPPLY_V"] = self.joints[0].bridge.supply
        p = self.profile
        out["TAU_MAX"] = p.number("firmware.tau_max", positive=True)
        out["CURRENT_MAX_A"] = p.number("firmware.current_max", positive=True)
        out["POT_RAIL_MARGIN"] = p.number("firmware.pot_rail_margin", min_value=0.0)
        for j in range(1, len(self.joints) + 1):
            lo, hi = p.vector(f"firmware.q{j}_soft_limits", 2)
            out[f"Q{j}_MIN_DEG"] = lo
            out[f"Q{j}_MAX_DEG"] = hi
        out["OVERCURRENT_A"] = p.number("firmware.overcurrent", positive=True)
        out["OVERCURRENT_MS"] = p.number("firmware.overcurrent_time", positive=True)
        out["INTERACTION_LIMIT_NM"] = p.number("firmware.interaction_limit", positive=True)
        out["INTERACTION_MS"] = p.number("firmware.interaction_time", min_value=0.0)
        return out
