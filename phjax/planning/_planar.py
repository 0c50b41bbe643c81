"""Coplanar 3D swarms planned in their plane: one more candidate plan.

A 3D swarm whose vehicles all start and end in one horizontal plane ``z = z0``
with horizontal tangents (UAVs at one altitude) has planar plans: a planar PH
chain at ``z0`` is a spatial PH chain with zero torsion, and two vehicles at
one altitude are as far apart as their horizontal positions. The 3D solve can
miss them (its starts cross at a crowd's centre and it resolves the conflicts
with loops: 4 vehicles swapping across a 40 m circle were not certified, 8 were
certified at twice the chord), where the planar solver certifies near the
chord. This module builds that planar problem and lifts its plan back to 3D
exactly; the caller certifies the lift with the 3D certificate and keeps it
where it is certified and cheaper.

Obstacles are cut by the plane conservatively, for the swarm's largest safety
radius ``Rs``: a ball of radius ``r`` whose centre is ``dz`` off the plane
becomes a circle of radius ``sqrt((r + Rs)^2 - dz^2) - Rs`` (a point of the
plane at ``Rs`` from that circle is at ``Rs`` from the ball), and is dropped
where ``|dz| >= r + Rs``; a box keeps its rectangle where the plane passes
within ``Rs`` of it (its planar clearance then bounds the 3D one from below),
and is dropped otherwise.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._problem import OBSTACLE_BALL, SwarmProblem

__all__ = ["coplanar_rows", "lift_curves", "planar_problem"]


def coplanar_rows(prob: SwarmProblem) -> tuple[np.ndarray, np.ndarray]:
    """The 3D swarms whose active vehicles' start and goal poses lie in one
    horizontal plane with horizontal tangents: ``(rows, z0)``."""
    if prob.start.shape[-1] != 3:
        return np.zeros(0, int), np.zeros(0)
    m = np.asarray(prob.agent_mask)
    st, gl = np.asarray(prob.start), np.asarray(prob.goal)
    sd, gd = np.asarray(prob.start_direction), np.asarray(prob.goal_direction)
    z0 = st[np.arange(m.shape[0]), np.argmax(m, -1), 2]
    ends = np.where(m[..., None], np.concatenate([st, gl], -1), 0.0)
    tol = 1e-9 * (1.0 + np.max(np.abs(ends), axis=(-1, -2)))[:, None]
    flat = (
        (np.abs(st[..., 2] - z0[:, None]) <= tol)
        & (np.abs(gl[..., 2] - z0[:, None]) <= tol)
        & (np.abs(sd[..., 2]) <= 1e-9)
        & (np.abs(gd[..., 2]) <= 1e-9)
    )
    rows = np.flatnonzero(np.all(flat | ~m, -1) & m.any(-1))
    return rows, z0[rows]


def _unit_xy(d: np.ndarray) -> np.ndarray:
    xy = d[..., :2]
    n = np.linalg.norm(xy, axis=-1, keepdims=True)
    return np.where(n > 0, xy / np.where(n > 0, n, 1.0), np.array([1.0, 0.0]))


def planar_problem(prob: SwarmProblem, rows: np.ndarray, z0: np.ndarray):
    """The planar :class:`SwarmProblem` of the swarms ``rows`` (each in its
    plane ``z = z0``), obstacles cut by the plane (module docstring)."""
    take = lambda x: np.asarray(x)[rows]  # noqa: E731
    m = take(prob.agent_mask)
    rs = np.max(np.where(m, take(prob.safety_radius), 0.0), -1)[:, None]
    kind, c, r = take(prob.obstacle_kind), take(prob.obstacle_center), take(
        prob.obstacle_radius
    )
    lo, hi = take(prob.obstacle_lo), take(prob.obstacle_hi)
    ball = kind == OBSTACLE_BALL
    reach = (r + rs) ** 2 - (c[..., 2] - z0[:, None]) ** 2
    r2 = np.maximum(np.sqrt(np.maximum(reach, 0.0)) - rs, 1e-6 * (1.0 + r))
    gap = np.maximum(lo[..., 2] - z0[:, None], 0.0) + np.maximum(
        z0[:, None] - hi[..., 2], 0.0
    )
    meets = np.where(ball, reach > 0.0, gap < rs)
    c2 = c[..., :2]
    dtype = np.asarray(prob.start).dtype
    arrays = dict(
        start=take(prob.start)[..., :2],
        goal=take(prob.goal)[..., :2],
        start_direction=_unit_xy(take(prob.start_direction)),
        goal_direction=_unit_xy(take(prob.goal_direction)),
        max_curvature=take(prob.max_curvature),
        max_torsion=take(prob.max_torsion),
        safety_radius=take(prob.safety_radius),
        speed=take(prob.speed),
        agent_mask=m,
        obstacle_kind=kind,
        obstacle_center=c2,
        obstacle_radius=np.where(ball, r2, 0.0),
        obstacle_lo=np.where(ball[..., None], c2 - r2[..., None], lo[..., :2]),
        obstacle_hi=np.where(ball[..., None], c2 + r2[..., None], hi[..., :2]),
        obstacle_mask=take(prob.obstacle_mask) & meets,
        equal_length=take(prob.equal_length),
    )
    cast = lambda v: jnp.asarray(v, dtype if np.asarray(v).dtype.kind == "f" else None)  # noqa: E731
    return SwarmProblem(**{k: cast(v) for k, v in arrays.items()})


def lift_curves(control_points, preimage, z0: np.ndarray):
    """Planar chains ``(N, A, K, 6, 2)`` / ``(N, A, K, 3, 2)`` at heights
    ``z0`` ``(N,)``: spatial control points ``(x, y, z0)`` and the quaternion
    preimage ``(u, 0, 0, v)`` of ``w = u + i v`` (its ``A i A*`` is
    ``(u² - v², 2uv, 0)``, the planar hodograph ``w²``): the same curves."""
    cp, pre = np.asarray(control_points), np.asarray(preimage)
    z = np.broadcast_to(
        np.asarray(z0, cp.dtype).reshape((-1,) + (1,) * (cp.ndim - 1)),
        cp.shape[:-1] + (1,),
    )
    zero = np.zeros_like(pre[..., :1])
    return (
        np.concatenate([cp, z], -1),
        np.concatenate([pre[..., :1], zero, zero, pre[..., 1:]], -1),
    )
