"""Pololu VNH5019 H-bridge, averaged over the 20 kHz PWM period.

Signed duty in [-1, 1] -> terminal voltage ``duty * supply`` while enabled
and healthy; with EN low or a fault latched, the outputs are high-impedance
and the motor is disconnected (no current, no back-EMF braking).
Assumes continuous conduction (the 0.1 ms electrical time constant is
twice the 50 us PWM period).
"""

from __future__ import annotations

from dataclasses import dataclass

from virtual_device.profile import Profile


@dataclass(frozen=True)
class HBridgeParams:
    supply: float  # V
    sense: float  # V/A at the current-sense pin

    @classmethod
    def from_profile(cls, p: Profile) -> HBridgeParams:
        return cls(p.number("hbridge.supply", positive=True), p.number("hbridge.sense", positive=True))


class HBridge:
    """One bridge. ``fault`` pulls EN/DIAG low (the firmware reads it as DIAG)."""

    __slots__ = ("fault", "params", "supply")

    def __init__(self, params: HBridgeParams) -> None:
        self.params = params
        self.supply = params.supply
        self.fault = False

    def output(self, duty: float, enable: bool) -> tuple[float, bool]:
        """(terminal voltage in V, connected) for one step."""
        if not enable or self.fault:
            return 0.0, False
        if duty > 1.0:
            duty = 1.0
        elif duty < -1.0:
            duty = -1.0
        return duty * self.supply, True

    @property
    def diag(self) -> bool:
        """True while the DIAG pin is asserted."""
        return self.fault

    def sense_voltage(self, current: float, connected: bool) -> float:
        """The VNH5019's own current-sense output (valid only while driving)."""
        return self.params.sense * abs(current) if connected else 0.0
