"""Sensor and actuator models of the emulated device (no physics engine here)."""

from virtual_device.device import VirtualDevice
from virtual_device.profile import DEFAULT_PROFILE, Profile, ProfileError, load_profile
from virtual_device.torque_device import DeviceSpecData, TorqueDevice, device_spec

__all__ = ["DEFAULT_PROFILE", "DeviceSpecData", "Profile", "ProfileError", "TorqueDevice", "VirtualDevice",
           "device_spec", "load_profile"]
