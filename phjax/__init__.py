"""phjax: cooperative path planning and perception for UAV swarms, in JAX.

Pythagorean-hodograph (PH) quintic paths with exact geometry, batched swarm
planning by gradient optimisation with certification, and cooperative
perception (cameras on path frames, multi-view triangulation, Kalman tracking).
Everything numerical is pure, jit-able, vmap-able and differentiable.
"""

# -- export (timed CSV, QGC .plan, WPL 110, GeoJSON; WGS-84 geodesy) --
from .export import ExportError as ExportError
from .export import Trajectory as Trajectory
from .export import VehiclePath as VehiclePath
from .export import ecef_to_enu as ecef_to_enu
from .export import ecef_to_geodetic as ecef_to_geodetic
from .export import enu_to_ecef as enu_to_ecef
from .export import enu_to_geodetic as enu_to_geodetic
from .export import export_paths as export_paths
from .export import geodetic_to_ecef as geodetic_to_ecef
from .export import geodetic_to_enu as geodetic_to_enu
from .export import load_paths as load_paths
from .export import preimage_from_control_points as preimage_from_control_points
from .export import timed_trajectories as timed_trajectories
from .geometry import PHCubic as PHCubic
from .geometry import PHQuintic as PHQuintic
from .geometry import ShapeInfo as ShapeInfo
from .geometry import angles_from_direction as angles_from_direction
from .geometry import arc_length as arc_length
from .geometry import bending_energy as bending_energy

# -- frames --
from .geometry import chain_rmf_frames as chain_rmf_frames
from .geometry import classify_shape as classify_shape
from .geometry import curvature as curvature
from .geometry import direction_from_angles as direction_from_angles
from .geometry import double_reflection_frames as double_reflection_frames
from .geometry import erf_frames as erf_frames
from .geometry import evaluate as evaluate
from .geometry import frenet_frames as frenet_frames
from .geometry import hodograph as hodograph
from .geometry import max_curvature as max_curvature
from .geometry import max_torsion as max_torsion
from .geometry import param_at_arc_length as param_at_arc_length
from .geometry import ph_cubic_hermite as ph_cubic_hermite
from .geometry import planar_hermite as planar_hermite
from .geometry import rmf_frames as rmf_frames
from .geometry import rotation_index as rotation_index
from .geometry import sample_uniform as sample_uniform
from .geometry import select_min_energy as select_min_energy
from .geometry import spatial_hermite as spatial_hermite
from .geometry import speed as speed
from .geometry import torsion as torsion
from .geometry import uniform_rmf_frames as uniform_rmf_frames

# -- perception (cameras, triangulation, bounds, filtering) --
from .perception import KalmanFilterResult as KalmanFilterResult
from .perception import PinholeCamera as PinholeCamera
from .perception import SmootherResult as SmootherResult
from .perception import Triangulation as Triangulation
from .perception import a_optimality as a_optimality
from .perception import bearing_covariance as bearing_covariance
from .perception import camera_pose_from_frame as camera_pose_from_frame
from .perception import chi2_band as chi2_band
from .perception import chi2_quantile as chi2_quantile
from .perception import comm_range_ok as comm_range_ok
from .perception import comm_range_penalty as comm_range_penalty
from .perception import constant_velocity_model as constant_velocity_model
from .perception import coverage_count as coverage_count
from .perception import coverage_penalty as coverage_penalty
from .perception import coverage_probability as coverage_probability
from .perception import d_optimality as d_optimality
from .perception import field_of_view as field_of_view
from .perception import fisher_information as fisher_information
from .perception import ground_footprint as ground_footprint
from .perception import in_cone as in_cone
from .perception import in_field_of_view as in_field_of_view
from .perception import init_from_fix as init_from_fix
from .perception import init_two_point as init_two_point
from .perception import intrinsics as intrinsics
from .perception import intrinsics_from_sensor as intrinsics_from_sensor
from .perception import kalman_filter as kalman_filter
from .perception import kalman_predict as kalman_predict
from .perception import kalman_update as kalman_update
from .perception import nees as nees
from .perception import nis as nis
from .perception import pixel_to_bearing as pixel_to_bearing
from .perception import posterior_crb as posterior_crb
from .perception import project as project
from .perception import rts_smoother as rts_smoother
from .perception import seen_by_any as seen_by_any
from .perception import seen_by_at_least as seen_by_at_least
from .perception import separation_ok as separation_ok
from .perception import separation_penalty as separation_penalty
from .perception import triangulate as triangulate
from .perception import triangulation_crlb as triangulation_crlb
from .perception import triangulation_loss as triangulation_loss
from .perception import two_view_triangulate as two_view_triangulate
from .planning import DUBINS_WORDS as DUBINS_WORDS

# -- planning --
from .planning import Certificate as Certificate
from .planning import ChainParams as ChainParams
from .planning import DubinsPath as DubinsPath
from .planning import Obstacle as Obstacle
from .planning import PlanConfig as PlanConfig
from .planning import PlanResult as PlanResult
from .planning import Pose as Pose
from .planning import Scenario as Scenario
from .planning import ScenarioError as ScenarioError
from .planning import ScenarioOptions as ScenarioOptions
from .planning import SwarmProblem as SwarmProblem
from .planning import Vehicle as Vehicle
from .planning import builtin_scenario as builtin_scenario
from .planning import certify as certify
from .planning import dubins_shortest_path as dubins_shortest_path
from .planning import list_builtin_scenarios as list_builtin_scenarios
from .planning import load_scenario as load_scenario
from .planning import plan_problems as plan_problems
from .planning import plan_swarm as plan_swarm
from .planning import plan_swarms as plan_swarms
from .planning import sample_dubins as sample_dubins
from .planning import save_result as save_result
from .planning import stack_problems as stack_problems

# -- pop-up avoidance (thesis chapter 6) --
from .avoidance import AvoidanceLimits as AvoidanceLimits
from .avoidance import FlightState as FlightState
from .avoidance import ObstacleDescription as ObstacleDescription
from .avoidance import avoidance_cost as avoidance_cost
from .avoidance import describe_obstacle as describe_obstacle
from .avoidance import replan_avoidance as replan_avoidance
from .avoidance import simulate_flight as simulate_flight

# -- tracking (thesis ch. 7) --
from .tracking import ChaseParams as ChaseParams
from .tracking import TargetModel as TargetModel
from .tracking import TrackingResult as TrackingResult
from .tracking import simulate_target as simulate_target
from .tracking import track_target as track_target
from .tracking import tune_tracking as tune_tracking

# -- the integrated mission (thesis fig 1.2) --
from .mission import MissionResult as MissionResult
from .mission import run_mission as run_mission

__version__ = "0.1.0"
