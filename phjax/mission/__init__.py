"""The integrated mission (thesis fig 1.2): plan, avoid pop-ups, track, resume."""

from ._certify import certify_mission
from ._config import MissionConfig, parse_mission
from ._run import MissionResult, run_mission

__all__ = ["MissionConfig", "MissionResult", "certify_mission", "parse_mission",
           "run_mission"]
