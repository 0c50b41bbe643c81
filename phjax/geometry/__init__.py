"""PH curves: Bernstein toolkit, quaternions, PH quintics and cubics, exact geometry."""

from ._angles import angles_from_direction as angles_from_direction
from ._angles import direction_from_angles as direction_from_angles
from ._cubic import CubicHermiteResult as CubicHermiteResult
from ._cubic import PHCubic as PHCubic
from ._cubic import ph_cubic_hermite as ph_cubic_hermite
from ._curve import PHQuintic as PHQuintic
from ._curve import arc_length as arc_length
from ._curve import evaluate as evaluate
from ._curve import hodograph as hodograph
from ._curve import param_at_arc_length as param_at_arc_length
from ._curve import sample_uniform as sample_uniform
from ._curve import speed as speed
from ._differential import SHAPE_NAMES as SHAPE_NAMES
from ._differential import ShapeInfo as ShapeInfo
from ._differential import bending_energy as bending_energy
from ._differential import classify_shape as classify_shape
from ._differential import curvature as curvature
from ._differential import max_curvature as max_curvature
from ._differential import max_torsion as max_torsion
from ._differential import rotation_index as rotation_index
from ._differential import torsion as torsion
from ._hermite import planar_hermite as planar_hermite
from ._hermite import spatial_hermite as spatial_hermite
from ._select import select_min_energy as select_min_energy
