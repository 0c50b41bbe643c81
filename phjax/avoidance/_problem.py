"""Host-side inputs of a replan and their fixed-capacity array form.

:class:`AvoidanceLimits` holds one vehicle's bounds; :class:`FlightState` is the
vehicle's state where the new path starts (position, unit tangent and the
current curvature, so that the join is curvature continuous, G²);
:func:`replan_case` turns poses, obstacles and limits into the registered
pytree :class:`ReplanCase` consumed by the jitted kernels (obstacles padded to a
capacity with a mask, other vehicles' positions on a time grid for separation).

Axis names: ``obstacle`` (O), ``other`` (N other vehicles), ``time`` (T), ``dim``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import default_float

__all__ = ["AvoidanceLimits", "FlightState", "ReplanCase", "replan_case"]


@dataclasses.dataclass(frozen=True)
class AvoidanceLimits:
    """Bounds of the replanning vehicle (host-side configuration).

    Attributes:
        max_curvature: κmax [1/m], > 0.
        safety_radius: Rs [m], > 0: clearance from obstacle surfaces, and
            ``Rs_i + Rs_j`` from other vehicles.
        max_torsion: τmax [1/m] (3D; ``inf`` unbounded).
        max_climb_deg: largest climb/descent angle of the tangent [deg] (3D).
        speed: airspeed V [m/s] (times for separation).
    """

    max_curvature: float
    safety_radius: float = 1.0
    max_torsion: float = math.inf
    max_climb_deg: float = 30.0
    speed: float = 15.0

    def __post_init__(self):
        for name in ("max_curvature", "safety_radius", "max_torsion", "speed"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(
                    f"`limits.{name}` must be a positive number, got {v!r}"
                )
        if not 0.0 < self.max_climb_deg <= 90.0:
            raise ValueError(
                "`limits.max_climb_deg` must lie in (0, 90], got "
                f"{self.max_climb_deg!r}"
            )

    @classmethod
    def from_vehicle(cls, vehicle, *, max_climb_deg: float = 30.0) -> AvoidanceLimits:
        """The limits of a scenario :class:`phjax.Vehicle`."""
        return cls(
            max_curvature=vehicle.max_curvature,
            safety_radius=vehicle.safety_radius,
            max_torsion=vehicle.max_torsion,
            max_climb_deg=max_climb_deg,
            speed=vehicle.speed,
        )


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["position", "direction", "curvature"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class FlightState:
    """Where the new path starts.

    Attributes:
        position: ``(dim,)`` [m].
        direction: ``(dim,)`` unit tangent.
        curvature: the current curvature: ``(1,)`` signed (2D) or the curvature
            vector ``κ N`` ``(3,)`` (3D) [1/m].
    """

    position: jax.Array
    direction: jax.Array
    curvature: jax.Array

    @classmethod
    def from_pose(cls, pose, curvature=None) -> FlightState:
        """From a :class:`phjax.Pose` (``curvature`` None: straight flight)."""
        p = np.asarray(pose.position, float)
        c = 1 if p.shape[0] == 2 else 3
        k = np.zeros(c) if curvature is None else np.asarray(curvature, float)
        return cls(p, np.asarray(pose.direction, float), k.reshape(c))


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "start",
        "start_direction",
        "start_curvature",
        "goal",
        "goal_direction",
        "max_curvature",
        "max_torsion",
        "safety_radius",
        "sin_climb",
        "speed",
        "obstacle_lo",
        "obstacle_hi",
        "obstacle_mask",
        "primary",
        "others",
        "others_mask",
        "others_radius",
        "others_speed",
        "others_accel",
        "times",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ReplanCase:
    """One replanning problem as arrays (add a leading axis to batch).

    Obstacles are axis-aligned boxes (balls enter as their bounding boxes for the
    array form; the certificate sees the exact obstacles). ``primary`` is the
    index of the obstacle that triggered the replan; ``others`` are the other
    vehicles' positions ``(N, T, dim)`` at ``times`` ``(T,)`` after now, with
    their airspeeds ``others_speed`` ``(N,)`` (NaN: unknown) and bounds on their
    accelerations ``others_accel = V_j² κmax_j`` ``(N,)`` (inf: unknown), which
    let the separation certificate bound the distance between samples to second
    order instead of by speed alone.
    """

    start: jax.Array
    start_direction: jax.Array
    start_curvature: jax.Array
    goal: jax.Array
    goal_direction: jax.Array
    max_curvature: jax.Array
    max_torsion: jax.Array
    safety_radius: jax.Array
    sin_climb: jax.Array
    speed: jax.Array
    obstacle_lo: jax.Array
    obstacle_hi: jax.Array
    obstacle_mask: jax.Array
    primary: jax.Array
    others: jax.Array
    others_mask: jax.Array
    others_radius: jax.Array
    others_speed: jax.Array
    others_accel: jax.Array
    times: jax.Array

    @property
    def dim(self) -> int:
        return self.start.shape[-1]


def _obstacle_boxes(obstacles, dim):
    lo, hi = [], []
    for j, ob in enumerate(obstacles):
        if hasattr(ob, "as_obstacle"):
            ob = ob.as_obstacle()
        if ob.dim != dim:
            raise ValueError(
                f"`obstacles[{j}]` must be {dim}D like the poses, got {ob.dim}D"
            )
        if ob.is_ball:
            c, r = np.asarray(ob.center), ob.radius
            lo.append(c - r)
            hi.append(c + r)
        else:
            lo.append(np.asarray(ob.min))
            hi.append(np.asarray(ob.max))
    return lo, hi


def replan_case(
    current,
    goal_pose,
    obstacles,
    limits: AvoidanceLimits,
    *,
    obstacle_capacity: int = 4,
    primary: int | None = None,
    others=None,
    others_radius=None,
    times=None,
    others_speed=None,
    others_max_curvature=None,
    dtype=None,
    host: bool = False,
) -> ReplanCase:
    """Validate the inputs and build the :class:`ReplanCase` (host side, eager).

    Args:
        current: :class:`FlightState` or :class:`phjax.Pose` (straight flight).
        goal_pose: :class:`phjax.Pose` (the mission's goal).
        obstacles: sequence of :class:`phjax.Obstacle` or
            :class:`ObstacleDescription` (known and popped-up), at most
            ``obstacle_capacity``.
        limits: :class:`AvoidanceLimits`.
        obstacle_capacity: O (static shapes: one compile per capacity).
        primary: index of the triggering obstacle (default: the last one).
        others: optional ``(N, T, dim)`` other vehicles' positions at ``times``.
        others_radius: ``(N,)`` their safety radii (default ``limits``').
        times: ``(T,)`` seconds after now (with ``others``).
        others_speed, others_max_curvature: optional ``(N,)`` airspeeds [m/s]
            and curvature bounds [1/m] of the other vehicles (both, or the
            separation certificate falls back to a first-order bound).
        dtype: float dtype (default JAX's default float).
        host: NumPy arrays instead of device arrays (one transfer when the
            case enters a jitted call; the fast path of the replan).

    Raises:
        ValueError: one line naming the argument, the expectation and the input.
    """
    dtype = np.dtype(default_float() if dtype is None else dtype)
    if not isinstance(current, FlightState):
        if not hasattr(current, "direction"):
            raise TypeError(
                f"`current_pose` must be a FlightState or a Pose, got "
                f"{type(current).__name__}"
            )
        current = FlightState.from_pose(current)
    p = np.asarray(current.position, float)
    dim = p.shape[-1]
    if p.shape != (dim,) or dim not in (2, 3):
        raise ValueError(
            f"`current_pose.position` must have shape (2,) or (3,), got {p.shape}"
        )
    u = np.asarray(current.direction, float)
    if u.shape != (dim,) or not np.linalg.norm(u) > 0:
        raise ValueError(
            f"`current_pose.direction` must be a non-zero ({dim},) vector, got {u}"
        )
    k = np.asarray(current.curvature, float).reshape(-1)
    if k.shape != ((1,) if dim == 2 else (3,)):
        raise ValueError(
            f"`current_pose.curvature` must have shape {(1,) if dim == 2 else (3,)}, "
            f"got {k.shape}"
        )
    g = np.asarray(goal_pose.position, float)
    gd = np.asarray(goal_pose.direction, float)
    if g.shape != (dim,):
        raise ValueError(
            f"`goal_pose` must be {dim}D like `current_pose`, got {g.shape}"
        )
    if not np.all(np.isfinite(np.concatenate([p, u, k, g, gd]))):
        raise ValueError("`current_pose` and `goal_pose` must be finite")
    if np.linalg.norm(g - p) <= 1e-9 * max(1.0, np.linalg.norm(p)):
        raise ValueError(
            f"`goal_pose.position` coincides with the current position {p}"
        )
    obstacles = list(obstacles)
    if len(obstacles) > obstacle_capacity:
        raise ValueError(
            f"`obstacles` holds {len(obstacles)} obstacles, more than "
            f"obstacle_capacity={obstacle_capacity}"
        )
    lo, hi = _obstacle_boxes(obstacles, dim)
    n_o = len(lo)
    pad = obstacle_capacity - n_o
    far = np.full(dim, 1e6)
    lo = np.array(lo + [far] * pad, float).reshape(obstacle_capacity, dim)
    hi = np.array(hi + [far + 1.0] * pad, float).reshape(obstacle_capacity, dim)
    mask = np.arange(obstacle_capacity) < n_o
    prim = (n_o - 1 if n_o else 0) if primary is None else int(primary)
    if n_o and not 0 <= prim < n_o:
        raise ValueError(
            f"`primary` must index `obstacles` (0..{n_o - 1}), got {primary}"
        )
    if others is None:
        oth = np.zeros((0, 1, dim))
        times = np.zeros((1,))
        orad = np.zeros((0,))
        ospeed = oacc = np.zeros((0,))
    else:
        oth = np.asarray(others, float)
        if oth.ndim != 3 or oth.shape[-1] != dim:
            raise ValueError(f"`others` must have shape (N, T, {dim}), got {oth.shape}")
        times = np.asarray(times, float)
        if times.shape != oth.shape[1:2]:
            raise ValueError(
                f"`times` must have shape ({oth.shape[1]},), got {times.shape}"
            )
        orad = (
            np.full(oth.shape[0], limits.safety_radius)
            if others_radius is None
            else np.asarray(others_radius, float).reshape(oth.shape[0])
        )
        ospeed = np.full(oth.shape[0], np.nan)
        oacc = np.full(oth.shape[0], np.inf)
        if (others_speed is None) != (others_max_curvature is None):
            raise ValueError(
                "`others_speed` and `others_max_curvature` go together, got "
                f"{others_speed!r} and {others_max_curvature!r}"
            )
        if others_speed is not None:
            for name, x in (("others_speed", others_speed),
                            ("others_max_curvature", others_max_curvature)):
                x = np.asarray(x, float)
                if x.shape != (oth.shape[0],) or not np.all(np.isfinite(x) & (x > 0)):
                    raise ValueError(
                        f"`{name}` must be {oth.shape[0]} positive finite numbers, "
                        f"got {x.tolist() if x.ndim else x!r}"
                    )
            ospeed = np.asarray(others_speed, float)
            oacc = ospeed**2 * np.asarray(others_max_curvature, float)
    xp = np if host else jnp
    a = lambda x, dt=dtype: xp.asarray(x, dtype=dt)  # noqa: E731
    return ReplanCase(
        start=a(p),
        start_direction=a(u / np.linalg.norm(u)),
        start_curvature=a(k),
        goal=a(g),
        goal_direction=a(gd / np.linalg.norm(gd)),
        max_curvature=a(limits.max_curvature),
        max_torsion=a(min(limits.max_torsion, 1e6)),
        safety_radius=a(limits.safety_radius),
        sin_climb=a(math.sin(math.radians(limits.max_climb_deg))),
        speed=a(limits.speed),
        obstacle_lo=a(lo),
        obstacle_hi=a(hi),
        obstacle_mask=xp.asarray(mask),
        primary=xp.asarray(prim, np.int32),
        others=a(oth),
        others_mask=xp.ones(oth.shape[:1], bool),
        others_radius=a(orad),
        others_speed=a(ospeed),
        others_accel=a(oacc),
        times=a(times),
    )
