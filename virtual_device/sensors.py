"""Potentiometer and current sensor as the firmware's 12-bit ADC sees them."""

from __future__ import annotations

import math
from dataclasses import dataclass

from virtual_device.noise import NoiseSource
from virtual_device.profile import Profile


@dataclass(frozen=True)
class AdcParams:
    bits: int
    vref: float

    @classmethod
    def from_profile(cls, p: Profile) -> AdcParams:
        return cls(int(p.number("adc.bits", positive=True)), p.number("adc.vref", positive=True))

    @property
    def full_scale(self) -> int:
        return (1 << self.bits) - 1

    def counts(self, volts: float) -> int:
        """Ideal mid-tread conversion: V / LSB rounded to the nearest code (transitions at
        (k - 1/2) LSB, the ideal transfer function of IEEE Std 1241), clamped to the
        code range. The firmware's calibration (counts - zero) * per, with the zero the
        exact V(0) / LSB, then reads without the half-LSB bias a floor() would give."""
        c = math.floor(volts * (1 << self.bits) / self.vref + 0.5)
        return 0 if c < 0 else (self.full_scale if c > self.full_scale else c)


@dataclass(frozen=True)
class PotParams:
    travel: float  # deg of electrical travel
    centre: float  # deg of travel at joint zero
    nonlinearity: float  # bow amplitude, fraction of full scale
    noise: float  # V rms

    @classmethod
    def from_profile(cls, p: Profile) -> PotParams:
        return cls(
            travel=p.number("potentiometer.travel", positive=True),
            centre=p.number("potentiometer.centre"),
            nonlinearity=p.number("potentiometer.nonlinearity", min_value=0.0),
            noise=p.number("potentiometer.noise", min_value=0.0),
        )


def wiper(angle_rad: float, offset_deg: float, centre: float, travel: float, bow: float) -> float:
    """A single-turn pot's wiper as a fraction of its excitation: x = (deg + offset + centre) /
    travel, clamped to [0, 1] (the wiper stops), with a bow-shaped nonlinearity x + 4 nl x (1 - x),
    zero at both ends and nl of full scale at mid travel."""
    x = (math.degrees(angle_rad) + offset_deg + centre) / travel
    x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
    return x + 4.0 * bow * x * (1.0 - x)


class Potentiometer:
    """Joint angle (rad) -> wiper voltage -> counts.

    x = (angle_deg + centre) / travel, clamped to [0, 1] (the wiper stops);
    V = vref (x + 4 nl x (1 - x)) + noise — a bow-shaped nonlinearity, zero
    at both ends, nl of full scale at mid travel.
    """

    __slots__ = ("_adc", "_noise", "offset_deg", "params")

    def __init__(self, params: PotParams, adc: AdcParams, noise: NoiseSource) -> None:
        self.params = params
        self._adc = adc
        self._noise = noise
        self.offset_deg = 0.0  # mounting offset (a fault or a miscalibration)

    def voltage(self, angle_rad: float) -> float:
        p = self.params
        return self._adc.vref * wiper(angle_rad, self.offset_deg, p.centre, p.travel, p.nonlinearity)

    def counts(self, angle_rad: float) -> int:
        return self._adc.counts(self.voltage(angle_rad) + self._noise())

    def calibration(self) -> tuple[float, float]:
        """(zero counts, deg per count) a bench calibration would find: the
        noiseless reading at 0 deg, and the nominal slope travel / 2^bits."""
        zero = self.voltage(0.0) * (1 << self._adc.bits) / self._adc.vref
        return zero, self.params.travel / (1 << self._adc.bits)


@dataclass(frozen=True)
class CurrentSensorParams:
    sensitivity: float  # V/A
    zero: float  # V at 0 A
    supply: float  # V (output clips at 0 and supply)
    divider: float  # to the ADC pin
    noise: float  # V rms at the sensor output

    @classmethod
    def from_profile(cls, p: Profile) -> CurrentSensorParams:
        return cls(
            sensitivity=p.number("current_sensor.sensitivity", positive=True),
            zero=p.number("current_sensor.zero"),
            supply=p.number("current_sensor.supply", positive=True),
            divider=p.number("current_sensor.divider", positive=True),
            noise=p.number("current_sensor.noise", min_value=0.0),
        )


class CurrentSensor:
    """Motor current (A) -> Hall sensor output (0..5 V) -> divider -> counts."""

    __slots__ = ("_adc", "_noise", "params")

    def __init__(self, params: CurrentSensorParams, adc: AdcParams, noise: NoiseSource) -> None:
        self.params = params
        self._adc = adc
        self._noise = noise

    def counts(self, current: float) -> int:
        p = self.params
        v = p.zero + p.sensitivity * current + self._noise()
        v = 0.0 if v < 0.0 else (p.supply if v > p.supply else v)
        return self._adc.counts(v * p.divider)

    def calibration(self) -> tuple[float, float]:
        """(zero counts, A per count) from the nominal transfer function."""
        p = self.params
        per_volt = (1 << self._adc.bits) / self._adc.vref
        return p.zero * p.divider * per_volt, 1.0 / (p.sensitivity * p.divider * per_volt)
