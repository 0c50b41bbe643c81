"""Swarm path planning: scenarios, the batched gradient planner, certification."""

from ._certify import Certificate as Certificate
from ._certify import certify as certify
from ._chain import ChainParams as ChainParams
from ._dubins import DUBINS_WORDS as DUBINS_WORDS
from ._dubins import DubinsPath as DubinsPath
from ._dubins import dubins_shortest_path as dubins_shortest_path
from ._dubins import sample_dubins as sample_dubins
from ._problem import SwarmProblem as SwarmProblem
from ._scenario import Obstacle as Obstacle
from ._scenario import Pose as Pose
from ._scenario import Scenario as Scenario
from ._scenario import ScenarioError as ScenarioError
from ._scenario import ScenarioOptions as ScenarioOptions
from ._scenario import Vehicle as Vehicle
from ._scenario import builtin_scenario as builtin_scenario
from ._scenario import list_builtin_scenarios as list_builtin_scenarios
from ._scenario import load_scenario as load_scenario
from ._scenario import stack_problems as stack_problems
from ._swarm import PlanConfig as PlanConfig
from ._swarm import PlanResult as PlanResult
from ._swarm import plan_problems as plan_problems
from ._swarm import plan_swarm as plan_swarm
from ._swarm import plan_swarms as plan_swarms
from ._swarm import save_result as save_result
