"""Sensor and actuator models of the emulated device (no physics engine here)."""

from virtual_device.device import VirtualDevice
from virtual_device.profile import DEFAULT_PROFILE, Profile, ProfileError, load_profile

__all__ = ["DEFAULT_PROFILE", "Profile", "ProfileError", "VirtualDevice", "load_profile"]
