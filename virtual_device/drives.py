"""The torque-drive class's hardware (the [FSMC-exo] exoskeleton's): a bipolar A/D card
(PCL-818), a D/A card (PCL-726), a servo drive in torque mode (SGMAV-04A + SERVOPACK) with its
40:1 gearhead and Bowden cable, the wrist's BLDC driver (JGA25), the WDJ22A potentiometer on the
bipolar A/D, the ATI Nano25 F/T sensor's analog outputs and the dead-man input.

Plain objects, no physics engine: docs/exoskeleton.md ("The drive chain") has the equations and
the sources, the profile (virtual_device/profiles/upper_limb_exoskeleton.toml) the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from virtual_device.noise import NoiseSource
from virtual_device.profile import Profile, ProfileError
from virtual_device.sensors import wiper

#: the Nano25's six analog channels, in the SENSOR message's order
FT_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")


@dataclass(frozen=True)
class BipolarAdc:
    """A bipolar A/D card (PCL-818): ``bits`` over [lo, hi] volts, offset binary (code
    2^(bits-1) = 0 V for a symmetric range), rounded to the nearest code (the orthosis's
    ADC's mid-tread transfer, IEEE Std 1241) and clamped to 0 .. 2^bits - 1."""

    bits: int
    lo: float
    hi: float

    @classmethod
    def from_profile(cls, p: Profile, section: str = "adc") -> BipolarAdc:
        bits = int(p.number(f"{section}.bits", positive=True))
        lo, hi = p.vector(f"{section}.range", 2)
        if not lo < hi:
            raise ProfileError(f"{p.path}: {section}.range: expected [low, high] volts with low < high, "
                               f"got [{lo}, {hi}]")
        return cls(bits, lo, hi)

    @property
    def lsb(self) -> float:
        """Volts per code: (hi - lo) / 2^bits (4.8828 mV for +-10 V, 12 bit)."""
        return (self.hi - self.lo) / (1 << self.bits)

    @property
    def full_scale(self) -> int:
        return (1 << self.bits) - 1

    @property
    def zero_counts(self) -> float:
        """The (real-valued) code of 0 V: 2048 for +-10 V, 12 bit."""
        return -self.lo / self.lsb

    def counts(self, volts: float) -> int:
        c = math.floor((volts - self.lo) / self.lsb + 0.5)
        return 0 if c < 0 else (self.full_scale if c > self.full_scale else c)

    def volts(self, counts: float) -> float:
        """The inverse (a code's centre): lo + counts LSB."""
        return self.lo + counts * self.lsb


@dataclass(frozen=True)
class Dac:
    """A D/A card (PCL-726): ``bits`` codes over [lo, hi] volts, offset binary; code c gives
    lo + c (hi - lo) / 2^bits (2048 = 0 V, 4095 = +9.995 V, 0 = -10 V). Codes outside
    0 .. 2^bits - 1 are clamped (the register holds ``bits`` bits)."""

    bits: int
    lo: float
    hi: float

    @classmethod
    def from_profile(cls, p: Profile, section: str = "dac") -> Dac:
        a = BipolarAdc.from_profile(p, section)
        return cls(a.bits, a.lo, a.hi)

    @property
    def volts_per_count(self) -> float:
        return (self.hi - self.lo) / (1 << self.bits)

    @property
    def zero_counts(self) -> float:
        return -self.lo / self.volts_per_count

    @property
    def full_scale(self) -> int:
        return (1 << self.bits) - 1

    def volts(self, counts: float) -> float:
        c = int(counts)
        c = 0 if c < 0 else (self.full_scale if c > self.full_scale else c)
        return self.lo + c * self.volts_per_count


def _lag_factor(dt: float, tau: float) -> float:
    """1 - exp(-dt/tau): a first-order lag's exact step over dt (1 for tau = 0)."""
    return 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)


@dataclass(frozen=True)
class TransmissionParams:
    """A reduction ``ratio`` and its efficiency ``eta`` (the same each way: the gearhead's times
    the cable's capstan efficiency), blended through zero speed over ``blend_speed``."""

    ratio: float
    eta: float
    blend_speed: float  # rad/s at the joint


class Transmission:
    """Drive torque (N.m at the motor shaft) -> joint torque (N.m).

    Driving (the torque along the joint's motion) the joint gets N eta T; back-driven (the joint
    moves against it: the load drives the motor) it takes N T / eta to hold the motor's torque.
    At rest the friction may take any value between; the factor is blended linearly from
    N eta (driving at |w| >= w_b) through their mean at w = 0 to N / eta (back-driven at
    |w| >= w_b), w_b = ``blend_speed`` [E], so a joint near rest does not chatter between
    the two.
    """

    __slots__ = ("_back", "_fwd", "_mid", "_wb", "params")

    def __init__(self, params: TransmissionParams) -> None:
        self.params = params
        self._fwd = params.ratio * params.eta
        self._back = params.ratio / params.eta
        self._mid = 0.5 * (self._fwd + self._back)
        self._wb = params.blend_speed

    def joint_torque(self, t_motor: float, omega: float) -> float:
        if t_motor == 0.0:
            return 0.0
        p = omega / self._wb if t_motor > 0.0 else -omega / self._wb  # > 0: driving
        if p >= 1.0:
            return self._fwd * t_motor
        if p <= -1.0:
            return self._back * t_motor
        return (self._mid + (self._fwd - self._mid) * p) * t_motor


@dataclass(frozen=True)
class CableParams:
    """A preloaded pull-pull Bowden cable pair between the gearhead's output and the joint:
    ``stiffness`` N.m/rad at the joint while both cables are taut, half of it once one goes slack
    (beyond ``preload_torque`` = 2 T0 r); ``inertia`` the drive side's (the rotor's N^2 J, kg.m^2
    at the joint's side of the gearhead), ``damping`` N.m.s/rad across the cable."""

    stiffness: float
    preload_torque: float
    inertia: float
    damping: float


class BowdenCable:
    """The cable's compliance: the drive side (its inertia, turned by the gearhead's torque) and
    the joint connected by the cable's spring; integrated with the joint speed the plant gives
    (semi-implicit Euler at the tick: the drive side's speed first, then the deflection).

    ``torque(omega)``: the cable's torque on the joint at the step's start; ``advance(t_gear,
    omega, dt)`` moves the drive side over the step."""

    __slots__ = ("deflection", "params", "speed")

    def __init__(self, params: CableParams) -> None:
        self.params = params
        self.deflection = 0.0  # rad: drive-side angle minus the joint's
        self.speed = 0.0  # rad/s: the drive side's

    def spring(self, d: float) -> float:
        p = self.params
        t = p.stiffness * d
        if -p.preload_torque <= t <= p.preload_torque:
            return t
        extra = 0.5 * (t - p.preload_torque if t > 0.0 else t + p.preload_torque)
        return (p.preload_torque if t > 0.0 else -p.preload_torque) + extra

    def torque(self, omega: float) -> float:
        return self.spring(self.deflection) + self.params.damping * (self.speed - omega)

    def advance(self, t_gear: float, t_cable: float, omega: float, dt: float) -> None:
        self.speed += dt * (t_gear - t_cable) / self.params.inertia
        self.deflection += dt * (self.speed - omega)


def cable_from_profile(p: Profile) -> CableParams:
    """The servo joints' cable: the profile's [D] stiffness, 2 T0 r, the rotor's N^2 J and a
    damping ratio across the drive side's mode."""
    b = "bowden"
    k = p.number(f"{b}.torsional_stiffness", positive=True)
    n = p.number("gearhead.ratio", positive=True)
    inertia = n * n * p.number("servo.rotor_inertia", positive=True)
    zeta = p.number(f"{b}.damping_ratio", min_value=0.0)
    preload = 2.0 * p.number(f"{b}.preload", min_value=0.0) * p.number(f"{b}.pulley_radius", positive=True)
    return CableParams(k, preload, inertia, 2.0 * zeta * math.sqrt(k * inertia))


@dataclass(frozen=True)
class TorqueDriveParams:
    """A drive commanded by an analog torque reference: ``gain`` volts per ``unit`` N.m (the
    SERVOPACK's Pn400: 3 V per rated torque), clipped at ``peak`` N.m, reached through a
    first-order lag ``lag`` s; torque at the motor shaft for a servo, at the output for the
    wrist's driver (its ratio then 1 and its gearbox in ``peak`` and ``unit``)."""

    kind: str  # "servo" or "bldc"
    nm_per_volt: float  # drive torque per reference volt (N.m/V)
    peak: float  # N.m, drive side
    lag: float  # s


class TorqueDrive:
    """One torque-class joint's drive and transmission: reference volts + servo-on -> joint
    torque. Servo-off (enable False) base-blocks the drive: the torque is 0 at once and the lag's
    state is cleared (the SERVOPACK's base block; docs/exoskeleton.md)."""

    __slots__ = ("_dt", "_k", "cable", "params", "torque", "transmission")

    def __init__(self, params: TorqueDriveParams, transmission: Transmission, dt: float,
                 cable: BowdenCable | None = None) -> None:
        self.params = params
        self.transmission = transmission
        self._k = _lag_factor(dt, params.lag)
        self._dt = dt
        #: the compliant cable (None: a rigid transmission)
        self.cable = cable
        #: the drive's torque (N.m, drive side) after the last step
        self.torque = 0.0

    def reference_torque(self, volts: float) -> float:
        """The drive-side torque a reference asks, clipped at the peak."""
        p = self.params
        t = volts * p.nm_per_volt
        return p.peak if t > p.peak else (-p.peak if t < -p.peak else t)

    def step(self, volts: float, enable: bool, omega: float) -> float:
        """One step: the joint torque (N.m) at the step's end, for the joint speed ``omega``."""
        if not enable:
            self.torque = 0.0
        else:
            self.torque += self._k * (self.reference_torque(volts) - self.torque)
        c = self.cable
        if c is None:
            return self.transmission.joint_torque(self.torque, omega) if enable else 0.0
        # compliant: the gearhead (and the capstan's loss) turns the drive side, at its speed;
        # the joint gets the cable's torque; servo-off leaves the rotor free on the cable
        t_cable = c.torque(omega)
        t_gear = self.transmission.joint_torque(self.torque, c.speed) if enable else 0.0
        c.advance(t_gear, t_cable, omega, self._dt)
        return t_cable

    @property
    def nm_per_volt_at_joint(self) -> float:
        """The chain's gain when driving: joint torque per reference volt (TQ{j}_NM_PER_VOLT)."""
        return self.params.nm_per_volt * self.transmission._fwd

    def max_at_joint(self, v_max: float) -> float:
        """The chain's peak at the joint when driving: the drive's clip or the reference's
        ``v_max``, whichever is lower, through the transmission (TQ{j}_MAX_NM)."""
        return min(self.params.peak, v_max * self.params.nm_per_volt) * self.transmission._fwd


def torque_drive_from_profile(p: Profile, kind: str, dt: float, cable: str = "rigid") -> TorqueDrive:
    """A servo joint (SGMAV-04A + gearhead + Bowden cable) or a wrist joint (JGA25 BLDC driver,
    torque reference at its output) from the profile's sections. ``cable``: "rigid" (the
    chain's efficiency only) or "compliant" (a servo joint's cable as ``BowdenCable``, with the
    rotor's inertia on the drive side)."""
    if cable not in ("rigid", "compliant"):
        raise ValueError(f"cable: expected 'rigid' or 'compliant', got {cable!r}")
    if kind == "servo":
        rated = p.number("servo.rated_torque", positive=True)
        params = TorqueDriveParams(
            "servo", rated / p.number("servo.torque_reference_gain", positive=True),
            p.number("servo.peak_torque", positive=True), p.number("servo.current_loop_lag", min_value=0.0))
        eta = p.number("gearhead.efficiency", positive=True) * p.number("bowden.efficiency", positive=True)
        if eta > 1.0:
            raise ProfileError(f"{p.path}: gearhead.efficiency x bowden.efficiency = {eta:g} exceeds 1")
        trans = TransmissionParams(p.number("gearhead.ratio", positive=True), eta,
                                   p.number("bowden.blend_speed", positive=True))
    elif kind == "bldc":
        w = "wrist_motor"
        if str(p[f"{w}.command"]) != "torque":
            raise ProfileError(f"{p.path}: {w}.command: the torque-drive class needs \"torque\", "
                               f"got {p[f'{w}.command']!r}")
        params = TorqueDriveParams(
            "bldc", p.number(f"{w}.torque_reference_gain", positive=True),
            p.number(f"{w}.stall_torque", positive=True), p.number(f"{w}.current_loop_lag", min_value=0.0))
        # the driver's reference is the output torque; the gearbox's loss is in the reference
        # gain when driving; back-driven it takes T/eta^2 of the nominal (driving eta, back eta)
        eta = p.number(f"{w}.efficiency", positive=True)
        trans = TransmissionParams(1.0 / eta, eta, p.number(f"{w}.blend_speed", positive=True))
    else:
        raise ProfileError(f"{p.path}: drive {kind!r}: expected \"servo\" or \"bldc\"")
    compliant = BowdenCable(cable_from_profile(p)) if cable == "compliant" and kind == "servo" else None
    return TorqueDrive(params, Transmission(trans), dt, compliant)


@dataclass(frozen=True)
class AnglePotParams:
    """WDJ22A on the bipolar A/D: ``excitation`` volts over ``travel`` deg of electrical travel,
    the joint's zero at ``centre`` deg of travel, a bow of ``linearity`` of full scale at mid
    travel, ``noise`` V rms at the A/D."""

    travel: float
    centre: float
    excitation: float
    linearity: float
    noise: float

    @classmethod
    def from_profile(cls, p: Profile) -> AnglePotParams:
        s = "potentiometer"
        return cls(p.number(f"{s}.electrical_travel", positive=True), p.number(f"{s}.centre"),
                   p.number(f"{s}.excitation", positive=True), p.number(f"{s}.linearity", min_value=0.0),
                   p.number(f"{s}.noise", min_value=0.0))


class AnglePot:
    """Joint angle (rad) -> wiper voltage -> bipolar A/D counts.

    x = (deg + centre) / travel clamped to [0, 1]; V = excitation (x + 4 nl x (1 - x)) + noise.
    """

    __slots__ = ("_adc", "_noise", "offset_deg", "params")

    def __init__(self, params: AnglePotParams, adc: BipolarAdc, noise: NoiseSource) -> None:
        self.params = params
        self._adc = adc
        self._noise = noise
        self.offset_deg = 0.0  # mounting offset (a fault or a miscalibration)

    def voltage(self, angle_rad: float) -> float:
        p = self.params
        return p.excitation * wiper(angle_rad, self.offset_deg, p.centre, p.travel, p.linearity)

    def counts(self, angle_rad: float) -> int:
        return self._adc.counts(self.voltage(angle_rad) + self._noise())

    def calibration(self) -> tuple[float, float]:
        """(zero counts, deg per count): the noiseless reading at 0 deg (real-valued), and the
        nominal slope travel / excitation x LSB."""
        return (self._adc.zero_counts + self.voltage(0.0) / self._adc.lsb,
                self.params.travel / self.params.excitation * self._adc.lsb)


@dataclass(frozen=True)
class FtParams:
    """The Nano25's analog outputs: ``force_range`` N and ``torque_range`` N.m give
    ``full_scale`` V (each axis, both signs); noise rms in N and N.m."""

    force_range: float
    torque_range: float
    full_scale: float
    force_noise: float
    torque_noise: float

    @classmethod
    def from_profile(cls, p: Profile) -> FtParams:
        s = "ft_sensor"
        return cls(p.number(f"{s}.analog_force_range", positive=True),
                   p.number(f"{s}.torque_range", positive=True),
                   p.number(f"{s}.analog_full_scale", positive=True), p.number(f"{s}.noise", min_value=0.0),
                   p.number(f"{s}.torque_noise", min_value=0.0))


class FtSensor:
    """A wrench (N, N.m in the sensor's frame) -> six bipolar A/D counts (fx fy fz tx ty tz).
    Each axis's output saturates at +-full scale (the interface's analog rails)."""

    __slots__ = ("_adc", "_fk", "_noise", "_tk", "_vmax", "params")

    def __init__(self, params: FtParams, adc: BipolarAdc, noises: list[NoiseSource]) -> None:
        if len(noises) != 6:
            raise ValueError("the F/T sensor takes 6 noise sources (fx fy fz tx ty tz)")
        self.params = params
        self._adc = adc
        self._noise = noises
        self._fk = params.full_scale / params.force_range
        self._tk = params.full_scale / params.torque_range
        self._vmax = params.full_scale

    def volts(self, wrench: tuple[float, ...]) -> tuple[float, ...]:
        out = []
        for i, (w, n) in enumerate(zip(wrench, self._noise, strict=True)):
            v = (w + n()) * (self._fk if i < 3 else self._tk)
            out.append(self._vmax if v > self._vmax else (-self._vmax if v < -self._vmax else v))
        return tuple(out)

    def counts(self, wrench: tuple[float, ...]) -> tuple[int, ...]:
        c = self._adc.counts
        return tuple(c(v) for v in self.volts(wrench))

    def calibration(self) -> tuple[float, float, float]:
        """(zero counts, N per count, N.m per count)."""
        return (self._adc.zero_counts, self._adc.lsb / self._fk, self._adc.lsb / self._tk)


class DeadmanButton:
    """The dead-man input: 1 while pressed (a normally open button read high when pressed, so a
    broken wire reads released). ``pressed`` is the button's state (a fault target later)."""

    __slots__ = ("pressed",)

    def __init__(self, pressed: bool = True) -> None:
        self.pressed = pressed

    def bit(self) -> int:
        return 1 if self.pressed else 0
