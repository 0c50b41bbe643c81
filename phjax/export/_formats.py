"""Export formats: timed CSV, QGroundControl ``.plan``, ``QGC WPL 110``, GeoJSON.

Local coordinates are the planner's metres, read as east-north-up (x east,
y north, z up) around a declared home ``(lat°, lon°, alt m)``; they are converted
to WGS-84 exactly (:mod:`phjax.export._geodesy`). The home altitude is taken as
the height above the WGS-84 ellipsoid; mission items use altitudes relative to
home (MAVLink frame 3, ``GLOBAL_RELATIVE_ALT``), so the ellipsoid/AMSL offset
cancels. 2D paths fly at ``z = 0`` (home altitude); ``altitude`` adds a height
above home to every path point in the geodetic formats.

- CSV (:func:`trajectory_csv`): ``t,x,y,z,vx,vy,vz,heading,climb,curvature,
  torsion``: SI units, local frame (``z = 0`` for 2D), ``heading`` in degrees
  from +x (east) counter-clockwise (phjax's convention, not a compass
  bearing), ``climb`` in degrees above the horizontal, curvature [1/m] signed in
  2D (positive = left turn), torsion [1/m] (0 in 2D). Rows every ``dt`` seconds
  from 0 plus the arrival time; the vehicle is at exact arc length ``V t``.
- ``.plan`` (:func:`qgc_plan`): QGroundControl's documented JSON (fileType
  "Plan", version 1; mission version 2 with SimpleItems NAV_WAYPOINT (16),
  frame 3; empty geoFence and rallyPoints, version 2); waypoints every
  ``spacing`` metres of arc length, start and end included; optional first
  item NAV_TAKEOFF (22) to the first waypoint's altitude.
- ``.waypoints`` (:func:`wpl_text`): ``QGC WPL 110``: tab-separated ``seq current
  frame command p1 p2 p3 p4 lat lon alt autocontinue``, home at index 0 (frame 0,
  absolute altitude), then the same items as the ``.plan``.
- GeoJSON (:func:`geojson`): RFC 7946 FeatureCollection, one LineString per
  vehicle with ``[lon, lat, h]`` positions (h above the ellipsoid), properties
  ``name, length_m, duration_s, speed_mps`` and a ``bbox``. A path crossing the
  antimeridian is cut there into a MultiLineString (RFC 7946 §3.1.9), and a
  ``bbox`` that spans it has west > east (§5.2).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import re

import numpy as np

from .._io import atomic_write_text
from ._geodesy import enu_to_geodetic
from ._paths import ExportError, VehiclePath, sample_paths

__all__ = [
    "FORMATS",
    "Trajectory",
    "export_paths",
    "geojson",
    "output_names",
    "qgc_plan",
    "speed_changes",
    "timed_trajectories",
    "trajectory_csv",
    "waypoints",
    "wpl_text",
]

FORMATS = ("csv", "plan", "wpl", "geojson")
CSV_COLUMNS = (
    "t", "x", "y", "z", "vx", "vy", "vz", "heading", "climb", "curvature", "torsion"
)  # fmt: skip
MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_CHANGE_SPEED = 16, 22, 178
MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_MISSION = 0, 3, 2
FIRMWARE = {"px4": 12, "ardupilot": 3, "generic": 0}  # MAV_AUTOPILOT
MAV_TYPE_FIXED_WING = 1


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A vehicle's timed trajectory at constant airspeed (NumPy arrays).

    Attributes:
        name: vehicle name.
        speed: airspeed [m/s].
        length: exact path length [m].
        t: ``(time,)`` [s], from 0 to ``length / speed``.
        position: ``(time, 3)`` local x, y, z [m] (z = 0 for 2D paths).
        velocity: ``(time, 3)`` [m/s], ``speed`` times the unit tangent.
        heading: ``(time,)`` [rad] from +x counter-clockwise.
        climb: ``(time,)`` [rad] above the horizontal.
        curvature: ``(time,)`` [1/m], signed in 2D.
        torsion: ``(time,)`` [1/m], 0 in 2D.
    """

    name: str
    speed: float
    length: float
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    climb: np.ndarray
    curvature: np.ndarray
    torsion: np.ndarray


def _positive(field, value) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ExportError(field, "", f"must be a positive number, got {value!r}")
    return float(value)


def _need_speed(p: VehiclePath) -> float:
    if p.speed is None:
        raise ExportError(
            p.name, "speed", "not in the input file; pass speed= (CLI: --speed MPS)"
        )
    return p.speed


def _grid(total: float, step: float) -> np.ndarray:
    """``0, step, 2 step, ...`` and ``total`` (no near-duplicate at the end)."""
    n = int(math.floor(total / step * (1 + 1e-12)))
    g = np.arange(n + 1) * step
    if total - g[-1] > 1e-9 * max(total, 1.0):
        g = np.append(g, total)
    else:
        g[-1] = total
    return g


def _to3(x: np.ndarray) -> np.ndarray:
    if x.shape[-1] == 3:
        return x
    return np.concatenate([x, np.zeros(x.shape[:-1] + (1,), dtype=x.dtype)], axis=-1)


def timed_trajectories(paths, *, dt: float = 0.1) -> tuple[Trajectory, ...]:
    """Time-parametrised trajectories at each vehicle's constant airspeed.

    Args:
        paths: :class:`VehiclePath` sequence (each with a speed).
        dt: time step [s]; the arrival time is always the last row.

    Returns:
        One :class:`Trajectory` per vehicle.

    Raises:
        ExportError: non-positive ``dt``, a vehicle without speed.
    """
    dt = _positive("dt", dt)
    speeds = [_need_speed(p) for p in paths]
    times = [_grid(p.duration, dt) for p in paths]
    # at one airspeed s = V t; with a speed profile, piecewise so
    s_list = [p.arc_at_time(t) for p, t in zip(paths, times, strict=True)]
    states = sample_paths(paths, s_list)
    out = []
    for p, t, v, s, st in zip(paths, times, speeds, s_list, states, strict=True):
        tan = _to3(st["tangent"])
        out.append(
            Trajectory(
                name=p.name,
                speed=v,
                length=p.length,
                t=t,
                position=_to3(st["position"]),
                velocity=p.speed_at_arc(s)[:, None] * tan,
                heading=np.arctan2(tan[:, 1], tan[:, 0]),
                climb=np.arctan2(tan[:, 2], np.hypot(tan[:, 0], tan[:, 1])),
                curvature=st["curvature"],
                torsion=st["torsion"],
            )
        )
    return tuple(out)


def trajectory_csv(traj: Trajectory) -> str:
    """The CSV text of one trajectory (header + one row per time; degrees for
    heading and climb)."""
    cols = np.column_stack(
        [
            traj.t,
            traj.position,
            traj.velocity,
            np.degrees(traj.heading),
            np.degrees(traj.climb),
            traj.curvature,
            traj.torsion,
        ]
    )
    buf = io.StringIO()
    buf.write(",".join(CSV_COLUMNS) + "\n")
    np.savetxt(buf, cols, delimiter=",", fmt="%.12g")
    return buf.getvalue()


def _home_rad(home) -> np.ndarray:
    h = np.asarray(home, dtype=float)
    if h.shape != (3,) or not np.all(np.isfinite(h)):
        raise ExportError("home", "", f"must be (lat°, lon°, alt m), got {home!r}")
    if not (-90 <= h[0] <= 90 and -180 <= h[1] <= 360):
        raise ExportError(
            "home",
            "",
            f"latitude must lie in [-90, 90] and longitude in "
            f"[-180, 360] degrees, got {h[0]:g}, {h[1]:g}",
        )
    return np.array([np.radians(h[0]), np.radians(h[1]), h[2]])


def waypoints(paths, home, *, spacing: float = 5.0, altitude: float = 0.0):
    """Geodetic points every ``spacing`` metres of arc length (ends included).

    Args:
        paths: :class:`VehiclePath` sequence.
        home: ``(lat°, lon°, alt m)``; local x, y, z are east, north, up there.
        spacing: arc-length spacing [m].
        altitude: height [m] above home added to every point.

    Returns:
        Per vehicle ``(s, lla)``: arc lengths ``(point,)`` and ``(point, 3)``
        latitude°, longitude° (in [-180, 180)), height above home [m].
    """
    spacing = _positive("spacing", spacing)
    if not math.isfinite(altitude):
        raise ExportError("altitude", "", f"must be finite, got {altitude!r}")
    home_r = _home_rad(home)
    s_list = [_grid(p.length, spacing) for p in paths]
    states = sample_paths(paths, s_list)
    out = []
    for s, st in zip(s_list, states, strict=True):
        enu = _to3(np.asarray(st["position"], dtype=float)) + [0.0, 0.0, altitude]
        lla = enu_to_geodetic(enu, home_r)
        lon = (np.degrees(lla[:, 1]) + 180.0) % 360.0 - 180.0
        pts = np.column_stack([np.degrees(lla[:, 0]), lon, lla[:, 2] - home_r[2]])
        # 1e-10 degree (11 µm) and 1 µm: below the exactness of the conversion's
        # use, and no round-off noise such as 9.3e-10 m in the files
        out.append(
            (s, np.column_stack([np.round(pts[:, :2], 10), np.round(pts[:, 2], 6)]))
        )
    return out


def speed_changes(path: VehiclePath, s: np.ndarray) -> list[tuple[int, float]]:
    """``(waypoint index, airspeed)`` where ``path``'s speed profile changes:
    the new speed is commanded before the first waypoint (arc lengths ``s``) at
    or past the change (none for one airspeed)."""
    if not path.profile:
        return []
    out = []
    for s0, v in path.profile[1:]:
        j = int(np.searchsorted(s, s0 - 1e-9, side="left"))
        if s0 < path.length and j < len(s):  # a change at the end flies nowhere
            out.append((j, float(v)))
    return out


def _items(lla: np.ndarray, takeoff: bool, changes=()) -> list[tuple[int, list]]:
    """``(command, params[7])`` per mission item; NaN yaw = unchanged.
    ``changes``: ``(waypoint index, airspeed)`` for DO_CHANGE_SPEED items."""
    items = []
    if takeoff:
        lat, lon, alt = lla[0]
        items.append((MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, math.nan, lat, lon, alt]))
    at = dict(changes)
    for j, (lat, lon, alt) in enumerate(lla):
        if j in at:  # airspeed (type 0), no throttle change (-1)
            items.append((MAV_CMD_DO_CHANGE_SPEED, [0.0, at[j], -1.0, 0.0, 0.0, 0.0,
                                                    0.0]))
        items.append((MAV_CMD_NAV_WAYPOINT, [0.0, 0.0, 0.0, math.nan, lat, lon, alt]))
    return items


def qgc_plan(
    lla: np.ndarray,
    home,
    *,
    cruise_speed: float,
    firmware: str = "px4",
    takeoff: bool = False,
    changes=(),
) -> dict:
    """A QGroundControl ``.plan`` document (a JSON-able dict).

    Args:
        lla: ``(point, 3)`` latitude°, longitude°, height above home [m].
        home: ``(lat°, lon°, alt m)``, the planned home position.
        cruise_speed: [m/s].
        firmware: ``"px4"`` (MAV_AUTOPILOT 12), ``"ardupilot"`` (3), ``"generic"``.
        takeoff: start with a NAV_TAKEOFF item to the first waypoint's altitude.
        changes: ``(waypoint index, airspeed)``: a DO_CHANGE_SPEED item before
            those waypoints (:func:`speed_changes`).

    Returns:
        ``{"fileType": "Plan", "version": 1, ...}`` as QGroundControl writes it.
    """
    if firmware not in FIRMWARE:
        raise ExportError(
            "firmware", "", f"must be one of {sorted(FIRMWARE)}, got {firmware!r}"
        )
    items = []
    for j, (cmd, params) in enumerate(_items(lla, takeoff, changes)):
        if cmd == MAV_CMD_DO_CHANGE_SPEED:  # not a position: no altitude keys
            items.append({"autoContinue": True, "command": cmd, "doJumpId": j + 1,
                          "frame": MAV_FRAME_MISSION,
                          "params": [float(x) for x in params],
                          "type": "SimpleItem"})
            continue
        items.append(
            {
                "AMSLAltAboveTerrain": None,
                "Altitude": float(params[6]),
                "AltitudeMode": 1,
                "autoContinue": True,
                "command": cmd,
                "doJumpId": j + 1,
                "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
                "params": [None if math.isnan(x) else float(x) for x in params],
                "type": "SimpleItem",
            }
        )
    h = np.asarray(home, dtype=float)
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": float(cruise_speed),
            "firmwareType": FIRMWARE[firmware],
            "hoverSpeed": 5,
            "items": items,
            "plannedHomePosition": [float(h[0]), float(h[1]), float(h[2])],
            "vehicleType": MAV_TYPE_FIXED_WING,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def wpl_text(lla: np.ndarray, home, *, takeoff: bool = False, changes=()) -> str:
    """A MAVLink ``QGC WPL 110`` waypoint file (home first, then the items;
    ``changes`` as :func:`qgc_plan`'s)."""
    h = np.asarray(home, dtype=float)

    def row(seq, current, frame, cmd, params):
        # NaN (yaw unchanged) is written 0: fixed-wing firmware ignores it there
        p = "\t".join(f"{0.0 if math.isnan(x) else x:.8f}" for x in params[:4])
        lat, lon, alt = params[4:]
        return (
            f"{seq}\t{current}\t{frame}\t{cmd}\t{p}\t{lat:.10f}\t{lon:.10f}\t"
            f"{alt:.6f}\t1"
        )

    lines = ["QGC WPL 110"]
    lines.append(row(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, [0, 0, 0, 0, *h]))
    for j, (cmd, params) in enumerate(_items(lla, takeoff, changes)):
        frame = (MAV_FRAME_MISSION if cmd == MAV_CMD_DO_CHANGE_SPEED
                 else MAV_FRAME_GLOBAL_RELATIVE_ALT)
        lines.append(row(j + 1, 0, frame, cmd, params))
    return "\n".join(lines) + "\n"


def _cut_at_antimeridian(coords):
    """``[lon, lat, h]`` polyline ``(P, 3)`` cut where a step crosses the
    antimeridian (a longitude jump over 180°): parts ending and starting at
    lon = ±180 with the crossing's latitude and height interpolated linearly in
    unwrapped longitude (RFC 7946 §3.1.9). Returns a list of ``(P_k, 3)``."""
    coords = np.array(coords, dtype=float)
    lon = coords[:, 0]
    # a point on the meridian (normalised to -180) goes with its predecessor
    prev = np.concatenate([lon[1:2], lon[:-1]]) if len(lon) > 1 else lon
    coords[:, 0] = lon = np.where((lon == -180.0) & (prev > 0.0), 180.0, lon)
    jumps = np.flatnonzero(np.abs(np.diff(lon)) > 180.0)
    if not len(jumps):
        return [coords]
    a, b = coords[jumps], coords[jumps + 1]
    east = b[:, 0] < a[:, 0]  # 179.9 -> -179.9: eastward over the meridian
    edge = np.where(east, 180.0, -180.0)
    f = (edge - a[:, 0]) / (b[:, 0] + np.where(east, 360.0, -360.0) - a[:, 0])
    mid = a[:, 1:] + f[:, None] * (b[:, 1:] - a[:, 1:])
    cut = np.column_stack([edge, np.round(mid[:, 0], 10), np.round(mid[:, 1], 6)])
    parts = []
    for k, piece in enumerate(np.split(coords, jumps + 1)):  # one per crossing
        if k > 0 and piece[0, 0] != -edge[k - 1]:
            piece = np.vstack([cut[k - 1] * [-1.0, 1.0, 1.0], piece])
        if k < len(jumps) and piece[-1, 0] != edge[k]:
            piece = np.vstack([piece, cut[k]])
        parts.append(piece)
    return parts


def _lon_extent(lon):
    """``(west, east)`` of the shortest arc of longitudes holding ``lon``: the
    complement of the largest gap between them (west > east across the
    antimeridian, RFC 7946 §5.2)."""
    u = np.unique(np.where(np.asarray(lon) == 180.0, -180.0, lon))
    if len(u) == 1:
        return float(u[0]), float(u[0])
    gaps = np.diff(np.append(u, u[0] + 360.0))
    k = int(np.argmax(gaps))
    if k == len(u) - 1:  # the largest gap is the one over the antimeridian
        lon = np.asarray(lon)
        return float(lon.min()), float(lon.max())
    return float(u[k + 1]), float(u[k])


def geojson(paths, home, *, spacing: float = 5.0, altitude: float = 0.0) -> dict:
    """An RFC 7946 FeatureCollection: one LineString per vehicle.

    Positions are ``[lon°, lat°, h]`` with ``h`` the height above the WGS-84
    ellipsoid (home altitude + height above home), every ``spacing`` metres.
    Properties: ``name``, ``length_m``, ``duration_s`` and ``speed_mps`` (null
    without a speed). A ``bbox`` ``[w, s, h_min, e, n, h_max]`` is included.
    A path crossing the antimeridian is a MultiLineString cut there (§3.1.9),
    and a bbox spanning it has ``w > e`` (§5.2).
    """
    h0 = float(np.asarray(home, dtype=float)[2]) if np.size(home) == 3 else 0.0
    features, allpts = [], []
    for p, (_, lla) in zip(
        paths, waypoints(paths, home, spacing=spacing, altitude=altitude), strict=True
    ):
        parts = _cut_at_antimeridian(
            np.column_stack([lla[:, 1], lla[:, 0], lla[:, 2] + h0]))
        allpts.extend(parts)
        geometry = (
            {"type": "LineString", "coordinates": parts[0].tolist()}
            if len(parts) == 1
            else {"type": "MultiLineString", "coordinates": [q.tolist() for q in parts]}
        )
        features.append(
            {
                "type": "Feature",
                "geometry": geometry,
                "properties": {
                    "name": p.name,
                    "length_m": p.length,
                    "duration_s": None if p.speed is None else p.duration,
                    "speed_mps": p.speed,
                    **({} if not p.profile else {"speed_profile": [
                        {"from_m": a, "speed": v} for a, v in p.profile]}),
                },
            }
        )
    allp = np.concatenate(allpts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    west, east = _lon_extent(allp[:, 0])
    bbox = [west, float(lo[1]), float(lo[2]), east, float(hi[1]), float(hi[2])]
    return {"type": "FeatureCollection", "bbox": bbox, "features": features}


def _file_stem(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip(".") or "vehicle"


def output_names(paths, fmt: str) -> list[str]:
    """File names :func:`export_paths` writes for ``fmt``."""
    if fmt not in FORMATS:
        raise ExportError(
            "format", "", f"must be one of {', '.join(FORMATS)}, got {fmt!r}"
        )
    if fmt == "geojson":
        return ["paths.geojson"]
    ext = {"csv": ".csv", "plan": ".plan", "wpl": ".waypoints"}[fmt]
    names = [_file_stem(p.name) + ext for p in paths]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ExportError(
                paths[i].name,
                "name",
                f"gives the same file name {n!r} as another vehicle",
            )
    return names


def export_paths(
    paths,
    fmt: str,
    out,
    *,
    home=None,
    dt: float = 0.1,
    spacing: float = 5.0,
    altitude: float = 0.0,
    takeoff: bool = False,
    firmware: str = "px4",
) -> list[str]:
    """Write ``paths`` in format ``fmt`` into folder ``out`` (atomically).

    Files: ``<vehicle>.csv``, ``<vehicle>.plan``, ``<vehicle>.waypoints`` or
    ``paths.geojson`` (vehicle names with characters other than letters, digits,
    ``_ . -`` have them replaced by ``_``). Existing files are overwritten: the
    CLI checks the folder first. ``home`` (``(lat°, lon°, alt m)``) is required
    for every format but ``csv``.

    Returns:
        The paths written.
    """
    names = output_names(paths, fmt)
    if fmt != "csv" and home is None:
        raise ExportError("home", "", f"is required for format {fmt!r}")
    os.makedirs(out, exist_ok=True)
    files = [os.path.join(os.fspath(out), n) for n in names]
    if fmt == "csv":
        texts = [trajectory_csv(tr) for tr in timed_trajectories(paths, dt=dt)]
    elif fmt == "geojson":
        doc = geojson(paths, home, spacing=spacing, altitude=altitude)
        texts = [json.dumps(doc, allow_nan=False) + "\n"]  # compact: long lines
    else:
        wps = waypoints(paths, home, spacing=spacing, altitude=altitude)
        if fmt == "plan":
            texts = [
                json.dumps(
                    qgc_plan(
                        lla,
                        home,
                        cruise_speed=_need_speed(p),
                        firmware=firmware,
                        takeoff=takeoff,
                        changes=speed_changes(p, s),
                    ),
                    indent=4,
                    allow_nan=False,
                )
                + "\n"
                for p, (s, lla) in zip(paths, wps, strict=True)
            ]
        else:
            texts = [
                wpl_text(lla, home, takeoff=takeoff, changes=speed_changes(p, s))
                for p, (s, lla) in zip(paths, wps, strict=True)
            ]
    for f, text in zip(files, texts, strict=True):
        atomic_write_text(f, text)
    return files
