"""The physics of the rig: PyBullet, and nothing outside this package calls it."""

from sim.fixtures import Fixture, SpringPhantom
from sim.plant import GroundTruth, Plant

__all__ = ["Fixture", "GroundTruth", "Plant", "SpringPhantom"]
