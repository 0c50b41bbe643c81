"""Cooperative target surveillance and tracking (thesis ch. 7): target motion
models, the closed loop as one ``lax.scan``, chasing methods and gradient tuning."""

from ._api import PRESETS as PRESETS
from ._api import TrackingResult as TrackingResult
from ._api import save_tracking_result as save_tracking_result
from ._api import track_target as track_target
from ._api import tune_tracking as tune_tracking
from ._config import TrackingConfig as TrackingConfig
from ._config import obstacle_slices as obstacle_slices
from ._config import parse_tracking as parse_tracking
from ._config import tracking_problem as tracking_problem
from ._loop import METHODS as METHODS
from ._loop import ChaseParams as ChaseParams
from ._loop import TrackingProblem as TrackingProblem
from ._loop import run_episodes as run_episodes
from ._target import MOTION_KINDS as MOTION_KINDS
from ._target import TargetModel as TargetModel
from ._target import simulate_target as simulate_target
