"""The physics of the rig: PyBullet, and nothing outside this package calls it."""

from sim.fixtures import Fixture, PatientForce, PatientPush, SpringPhantom
from sim.plant import GroundTruth, Plant

__all__ = ["Fixture", "GroundTruth", "PatientForce", "PatientPush", "Plant", "SpringPhantom"]
