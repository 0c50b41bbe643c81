"""phjax: cooperative path planning and perception for UAV swarms, in JAX.

Pythagorean-hodograph (PH) quintic paths with exact geometry, batched swarm
planning by gradient optimisation with certification, and cooperative
perception (cameras on path frames, multi-view triangulation, Kalman tracking).
Everything numerical is pure, jit-able, vmap-able and differentiable.
"""

from .geometry import PHCubic as PHCubic
from .geometry import PHQuintic as PHQuintic
from .geometry import ShapeInfo as ShapeInfo
from .geometry import angles_from_direction as angles_from_direction
from .geometry import arc_length as arc_length
from .geometry import bending_energy as bending_energy
from .geometry import classify_shape as classify_shape
from .geometry import curvature as curvature
from .geometry import direction_from_angles as direction_from_angles
from .geometry import evaluate as evaluate
from .geometry import hodograph as hodograph
from .geometry import max_curvature as max_curvature
from .geometry import max_torsion as max_torsion
from .geometry import param_at_arc_length as param_at_arc_length
from .geometry import ph_cubic_hermite as ph_cubic_hermite
from .geometry import planar_hermite as planar_hermite
from .geometry import rotation_index as rotation_index
from .geometry import sample_uniform as sample_uniform
from .geometry import select_min_energy as select_min_energy
from .geometry import spatial_hermite as spatial_hermite
from .geometry import speed as speed
from .geometry import torsion as torsion

# -- perception (frames, cameras, triangulation, filtering) --

# -- planning --

__version__ = "0.1.0"
