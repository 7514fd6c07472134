"""The rig: loop, clock, processes, recorder, metrics and CLI."""

from rig.errors import RigError, ScenarioError
from rig.loop import Run, RunResult
from rig.recorder import read_log
from rig.scenario import load_scenario

__all__ = ["RigError", "Run", "RunResult", "ScenarioError", "load_scenario", "read_log"]
