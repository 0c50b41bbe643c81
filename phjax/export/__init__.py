"""Exports of flown paths: timed CSV, QGroundControl .plan, QGC WPL 110, GeoJSON,
and the WGS-84 geodesy (geodetic <-> ECEF <-> local ENU) behind them."""

from ._formats import FORMATS as FORMATS
from ._formats import Trajectory as Trajectory
from ._formats import export_paths as export_paths
from ._formats import geojson as geojson
from ._formats import qgc_plan as qgc_plan
from ._formats import timed_trajectories as timed_trajectories
from ._formats import trajectory_csv as trajectory_csv
from ._formats import waypoints as waypoints
from ._formats import wpl_text as wpl_text
from ._geodesy import WGS84_A as WGS84_A
from ._geodesy import WGS84_B as WGS84_B
from ._geodesy import WGS84_F as WGS84_F
from ._geodesy import ecef_to_enu as ecef_to_enu
from ._geodesy import ecef_to_geodetic as ecef_to_geodetic
from ._geodesy import enu_to_ecef as enu_to_ecef
from ._geodesy import enu_to_geodetic as enu_to_geodetic
from ._geodesy import geodetic_to_ecef as geodetic_to_ecef
from ._geodesy import geodetic_to_enu as geodetic_to_enu
from ._paths import ExportError as ExportError
from ._paths import VehiclePath as VehiclePath
from ._paths import chain_states as chain_states
from ._paths import load_paths as load_paths
from ._paths import sample_paths as sample_paths
from ._preimage import preimage_from_control_points as preimage_from_control_points
