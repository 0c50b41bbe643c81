"""Reactive pop-up obstacle avoidance (thesis chapter 6): describe, conflict, replan."""

from ._describe import ObstacleDescription as ObstacleDescription
from ._describe import classify_remaining as classify_remaining
from ._describe import describe_obstacle as describe_obstacle
from ._describe import path_clearance as path_clearance
from ._kernels import GradientConfig as GradientConfig
from ._problem import AvoidanceLimits as AvoidanceLimits
from ._problem import FlightState as FlightState
from ._replan import BatchReplanResult as BatchReplanResult
from ._replan import ReplanResult as ReplanResult
from ._replan import avoidance_cost as avoidance_cost
from ._replan import replan_avoidance as replan_avoidance
from ._replan import replan_avoidance_batch as replan_avoidance_batch
from ._simulate import FlightResult as FlightResult
from ._simulate import Popup as Popup
from ._simulate import hermite_plan as hermite_plan
from ._simulate import parse_popups as parse_popups
from ._simulate import simulate_flight as simulate_flight
from ._simulate import split_segment as split_segment
