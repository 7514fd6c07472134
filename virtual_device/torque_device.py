"""The device description a profile implies (``device_spec``), and the emulated device of the
torque-drive class (``TorqueDevice``: the [FSMC-exo] exoskeleton's).

SENSOR order (the contract with firmware_link's catalogue): pot1..potN (bipolar A/D counts),
then for a device with an F/T sensor fx fy fz tx ty tz (its A/D counts), then for a device with
a dead-man button its bit (1 = pressed). COMMAND per joint: dac{j} (D/A counts, offset binary,
2048 = 0 V) and enable{j} (the servo-on line).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from virtual_device.drives import (
    AnglePot,
    AnglePotParams,
    BipolarAdc,
    Dac,
    DeadmanButton,
    FtParams,
    FtSensor,
    TorqueDrive,
    torque_drive_from_profile,
)
from virtual_device.noise import NoiseSource
from virtual_device.profile import Profile, ProfileError

#: a joint's ``drive`` value -> its hardware class
TORQUE_DRIVES = ("servo", "bldc")

Wrench = tuple[float, float, float, float, float, float]
ZERO_WRENCH: Wrench = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class DeviceSpecData(NamedTuple):
    """``DeviceSpec``-shaped (firmware_link's): the joint count, each joint's class ("pwm" or
    "torque"), and the device-level extras."""

    n_joints: int
    drives: tuple[str, ...]
    ft_sensor: bool
    deadman: bool


def _has_section(profile: Profile, section: str) -> bool:
    return isinstance(profile.data.get(section), dict) and bool(profile.data[section])


def joint_drive(profile: Profile, j: int) -> str:
    """Joint j's (0-based) ``drive`` as written in the profile ("servo", "bldc"), or "" when it
    has none (the orthosis's PWM class)."""
    name = profile.joints[j]
    entry = profile.data.get(name, {}).get("drive") if isinstance(profile.data.get(name), dict) else None
    if entry is None:
        return ""
    return str(profile[f"{name}.drive"])


def device_spec(profile: Profile) -> DeviceSpecData:
    """The device description from the profile: a joint whose ``drive`` is "servo", or "bldc"
    with ``wrist_motor.command`` = "torque", is a "torque" joint; no ``drive``: "pwm";
    ``[ft_sensor]`` and ``[deadman]`` present: True."""
    drives = []
    for j, name in enumerate(profile.joints):
        d = joint_drive(profile, j)
        if d == "":
            drives.append("pwm")
        elif d == "servo":
            drives.append("torque")
        elif d == "bldc":
            cmd = str(profile["wrist_motor.command"])
            if cmd != "torque":
                raise ProfileError(f"{profile.path}: wrist_motor.command: joint {name} (drive bldc) needs "
                                   f"an analog torque command (\"torque\"); a {cmd!r} BLDC drive has no "
                                   f"hardware class yet")
            drives.append("torque")
        else:
            raise ProfileError(f"{profile.path}: {name}.drive: expected one of {', '.join(TORQUE_DRIVES)} "
                               f"(or no drive: the PWM H-bridge class), got {d!r}")
    return DeviceSpecData(len(drives), tuple(drives), _has_section(profile, "ft_sensor"),
                          _has_section(profile, "deadman"))


class TorqueDevice:
    """Everything between the firmware's card registers and the joints of a torque-class device.

    Parameters
    ----------
    profile
        The device profile; every joint a torque joint (``device_spec``).
    dt
        Step (s), the rig's tick.
    seed
        Seeds every noise source (one independent stream per pot and F/T axis).
    wrench_source
        Called by ``sample`` when no wrench is passed: the handle's wrench (N, N.m, the F/T
        sensor's frame), e.g. the exoskeleton plant's ``handle_wrench``.
    cable
        "rigid": the servo joints' chain is its efficiency only; "compliant": each servo joint's
        Bowden cable is a spring between the joint and the drive side, which carries the
        rotor's reflected inertia (``virtual_device.drives.BowdenCable``).
    """

    def __init__(self, profile: Profile, dt: float, seed: int,
                 wrench_source: Callable[[], Sequence[float]] | None = None, cable: str = "rigid") -> None:
        spec = device_spec(profile)
        if any(d != "torque" for d in spec.drives):
            mixed = [n for n, d in zip(profile.joints, spec.drives, strict=True) if d != "torque"]
            raise ProfileError(f"{profile.path}: device.joints: TorqueDevice emulates torque-class joints "
                               f"only; {', '.join(mixed)} have no servo/bldc drive (a mixed device is "
                               f"not modelled yet; an all-PWM one is VirtualDevice's)")
        self.profile = profile
        self.spec = spec
        self.dt = dt
        n = spec.n_joints
        self.adc = BipolarAdc.from_profile(profile, "adc")
        self.dac = Dac.from_profile(profile, "dac")
        streams = np.random.SeedSequence(seed).spawn(n + 6)
        self.drives: list[TorqueDrive] = []
        self.pots: list[AnglePot] = []
        for j in range(n):
            v = profile.for_joint(j)
            self.drives.append(torque_drive_from_profile(v, joint_drive(profile, j), dt, cable))
            pp = AnglePotParams.from_profile(v)
            self.pots.append(AnglePot(pp, self.adc, NoiseSource(streams[j], pp.noise)))
        self.ft: FtSensor | None = None
        if spec.ft_sensor:
            fp = FtParams.from_profile(profile)
            sig = (fp.force_noise,) * 3 + (fp.torque_noise,) * 3
            self.ft = FtSensor(fp, self.adc, [NoiseSource(streams[n + i], s) for i, s in enumerate(sig)])
        self.deadman = DeadmanButton(True) if spec.deadman else None
        self.wrench_source = wrench_source
        self._vmax = self.dac.volts(self.dac.full_scale)
        #: the joint torques (N.m) of the last ``actuate``
        self.tau: tuple[float, ...] = (0.0,) * n
        self._compile_sample()

    @property
    def n(self) -> int:
        return self.spec.n_joints

    def set_deadman(self, pressed: bool) -> None:
        if self.deadman is None:
            raise ProfileError(f"{self.profile.path}: the device has no [deadman] button")
        self.deadman.pressed = pressed

    def _compile_sample(self) -> None:
        """``sample`` straight-line over the pots (once a tick on the loop's path): the same
        arithmetic as ``AnglePot.counts`` and ``BipolarAdc.counts``, its constants bound once."""
        adc = self.adc
        ns: dict[str, Any] = {"floor": math.floor, "DEG": 180.0 / math.pi, "LO": adc.lo,
                              "INV": 1.0 / adc.lsb, "TOP": adc.full_scale, "slow": self._sample_extras}
        lines = ["def sample(q, wrench=None):"]
        for j, pot in enumerate(self.pots):
            p = pot.params
            ns[f"pot{j}"], ns[f"noise{j}"] = pot, pot._noise
            ns[f"C{j}"], ns[f"T{j}"] = p.centre, p.travel
            ns[f"E{j}"], ns[f"B{j}"] = p.excitation, 4.0 * p.linearity
            lines += [f"    x = (q[{j}] * DEG + pot{j}.offset_deg + C{j}) / T{j}",
                      "    x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)",
                      f"    c = floor((E{j} * (x + B{j} * x * (1.0 - x)) + noise{j}() - LO) * INV + 0.5)",
                      f"    c{j} = 0 if c < 0 else (TOP if c > TOP else c)"]
        pots = "".join(f"c{j}, " for j in range(len(self.pots)))
        if self.ft is None and self.deadman is None:
            lines.append(f"    return ({pots})")
        else:
            lines.append(f"    return ({pots}) + slow(wrench)")
        exec("\n".join(lines) + "\n", ns)
        self._sample: Callable[..., tuple[int, ...]] = ns["sample"]

    def _sample_extras(self, wrench: Sequence[float] | None) -> tuple[int, ...]:
        out: list[int] = []
        if self.ft is not None:
            if wrench is None:
                wrench = self.wrench_source() if self.wrench_source is not None else ZERO_WRENCH
            out.extend(self.ft.counts(tuple(wrench)))
        if self.deadman is not None:
            out.append(self.deadman.bit())
        return tuple(out)

    def sample(self, q: Sequence[float], wrench: Sequence[float] | None = None) -> tuple[int, ...]:
        """The SENSOR's raw values after tick and status: pot1..potN, then (F/T) fx fy fz tx ty
        tz, then (dead-man) its bit. ``wrench``: the handle's (N, N.m, sensor frame); None reads
        ``wrench_source`` (or zero without one)."""
        return self._sample(q, wrench)

    def sample_slow(self, q: Sequence[float], wrench: Sequence[float] | None = None) -> tuple[int, ...]:
        """``sample`` through the models' own methods (the reference the compiled one matches)."""
        return tuple(pot.counts(a) for pot, a in zip(self.pots, q, strict=True)) + self._sample_extras(wrench)

    def actuate(self, dac: Sequence[int], enable: Sequence[bool],
                omega: Sequence[float]) -> tuple[float, ...]:
        """The COMMAND's per-joint D/A counts and servo-on lines over one step, at the joint
        speeds ``omega`` (rad/s): the joint torques (N.m) at the step's end."""
        volts = self.dac.volts
        self.tau = tuple(d.step(volts(c), bool(e), w)
                         for d, c, e, w in zip(self.drives, dac, enable, omega, strict=True))
        return self.tau

    def status_bits(self) -> int:
        """SENSOR.status: no DIAG pins on this class (0)."""
        return 0

    def firmware_calibration(self) -> dict[str, float]:
        """The PARAMs of the handshake (nominal: the models' transfer functions): per joint
        POT{j}_ZERO_COUNTS, POT{j}_DEG_PER_COUNT, TQ{j}_NM_PER_VOLT (joint torque per D/A volt,
        the whole chain driving), TQ{j}_MAX_NM (the chain's peak at the joint: the drive's clip
        or the D/A's top code, whichever is lower); DAC_ZERO_COUNTS, DAC_VOLTS_PER_COUNT; with
        an F/T sensor FT_ZERO_COUNTS, FT_N_PER_COUNT, FT_NM_PER_COUNT, INTERACTION_LIMIT_N,
        INTERACTION_MS; with a dead-man button DEADMAN_MS."""
        out: dict[str, float] = {}
        for j, (pot, drive) in enumerate(zip(self.pots, self.drives, strict=True), start=1):
            zero, per = pot.calibration()
            out[f"POT{j}_ZERO_COUNTS"] = zero
            out[f"POT{j}_DEG_PER_COUNT"] = per
            out[f"TQ{j}_NM_PER_VOLT"] = drive.nm_per_volt_at_joint
            out[f"TQ{j}_MAX_NM"] = drive.max_at_joint(self._vmax)
        out["DAC_ZERO_COUNTS"] = self.dac.zero_counts
        out["DAC_VOLTS_PER_COUNT"] = self.dac.volts_per_count
        p = self.profile
        if self.ft is not None:
            zero, n_per, nm_per = self.ft.calibration()
            out["FT_ZERO_COUNTS"] = zero
            out["FT_N_PER_COUNT"] = n_per
            out["FT_NM_PER_COUNT"] = nm_per
            out["INTERACTION_LIMIT_N"] = p.number("firmware.interaction_limit", positive=True)
            out["INTERACTION_MS"] = p.number("firmware.interaction_time", min_value=0.0)
        if self.deadman is not None:
            out["DEADMAN_MS"] = p.number("deadman.debounce", min_value=0.0)
        return out
