"""Signed distances from points to known obstacles (balls and axis-aligned boxes).

Two obstacle shapes are honoured with their exact geometry (SwarmProblem codes
:data:`~phjax.planning._problem.OBSTACLE_BALL` and ``OBSTACLE_BOX``):

* ball (circle in 2D, sphere in 3D): ``d(p) = |p - c| - r``;
* axis-aligned box with corners ``lo <= hi``: with ``q = |p - m| - h`` (``m`` the
  centre, ``h`` the half extents), ``d(p) = |max(q, 0)| + min(max_k q_k, 0)``
  (exact Euclidean distance outside, minus the depth inside).

Both are 1-Lipschitz in ``p``, which the certifier relies on. Gradients are finite
everywhere (double-``where`` norms), including at a ball's centre and on the
box's faces, edges and corners. :func:`enclosing_ball` gives the thesis'
conservative enclosing circle/sphere of a box; :func:`smooth_signed_distance`
is a smooth (log-sum-exp) under-estimate used by the optimisation costs.

Masked (padding) obstacles have distance ``+inf``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._numerics import safe_norm
from ._problem import OBSTACLE_BALL, OBSTACLE_BOX, SwarmProblem

__all__ = [
    "ball_signed_distance",
    "box_signed_distance",
    "enclosing_ball",
    "obstacle_signed_distance",
    "problem_signed_distance",
    "smooth_signed_distance",
]


def ball_signed_distance(
    point: jax.Array, center: jax.Array, radius: jax.Array
) -> jax.Array:
    """Signed distance from points to balls: ``|p - c| - r``.

    Args:
        point: ``(..., dim)``.
        center: ``(..., dim)`` (broadcasts against ``point``).
        radius: ``(...)``.

    Returns:
        ``(...)``, negative inside, in the dtype of ``point``. Gradient finite at
        ``p = c`` (zero there).

    Examples:
        >>> import jax.numpy as jnp
        >>> float(ball_signed_distance(jnp.array([3.0, 4.0]), jnp.zeros(2), 1.0))
        4.0
    """
    return safe_norm(point - center) - radius


def box_signed_distance(point: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Exact signed distance from points to axis-aligned boxes ``[lo, hi]``.

    Args:
        point: ``(..., dim)``.
        lo: min corners ``(..., dim)``.
        hi: max corners ``(..., dim)``.

    Returns:
        ``(...)``: Euclidean distance outside, minus the distance to the nearest
        face inside; 1-Lipschitz, finite gradients everywhere.

    Examples:
        >>> import jax.numpy as jnp
        >>> lo, hi = jnp.zeros(2), jnp.ones(2)
        >>> round(float(box_signed_distance(jnp.array([4.0, 5.0]), lo, hi)), 6)
        5.0
        >>> round(float(box_signed_distance(jnp.array([0.5, 0.25]), lo, hi)), 6)
        -0.25
    """
    mid = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    q = jnp.abs(point - mid) - half
    outside = safe_norm(jnp.maximum(q, 0.0))
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


def enclosing_ball(lo: jax.Array, hi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The thesis' conservative enclosing circle/sphere of a box.

    Args:
        lo: ``(..., dim)``; hi: ``(..., dim)``.

    Returns:
        ``(center (..., dim), radius (...))``: centre of the box and half its
        diagonal, so the ball contains the box.
    """
    return 0.5 * (lo + hi), 0.5 * safe_norm(hi - lo)


def obstacle_signed_distance(
    point: jax.Array,
    kind: jax.Array,
    center: jax.Array,
    radius: jax.Array,
    lo: jax.Array,
    hi: jax.Array,
    mask: jax.Array,
    *,
    enclose_boxes: bool = False,
) -> jax.Array:
    """Signed distance from every point to every obstacle.

    Args:
        point: ``(..., dim)``.
        kind: ``(O,)`` int codes (ball 0, box 1).
        center: ``(O, dim)``; radius: ``(O,)``; lo, hi: ``(O, dim)``.
        mask: ``(O,)`` bool, False for padding.
        enclose_boxes: replace each box by its enclosing ball (thesis' option).

    Returns:
        ``(..., O)``; ``+inf`` for masked obstacles.
    """
    p = point[..., None, :]
    if enclose_boxes:
        c_box, r_box = enclosing_ball(lo, hi)
        is_ball = kind == OBSTACLE_BALL
        center = jnp.where(is_ball[:, None], center, c_box)
        radius = jnp.where(is_ball, radius, r_box)
        d = ball_signed_distance(p, center, radius)
    else:
        d_ball = ball_signed_distance(p, center, radius)
        d_box = box_signed_distance(p, lo, hi)
        d = jnp.where(kind == OBSTACLE_BOX, d_box, d_ball)
    return jnp.where(mask, d, jnp.asarray(jnp.inf, dtype=d.dtype))


def problem_signed_distance(
    point: jax.Array, problem: SwarmProblem, *, enclose_boxes: bool = False
) -> jax.Array:
    """:func:`obstacle_signed_distance` with the obstacles of one (unbatched) swarm.

    Args:
        point: ``(..., dim)``.
        problem: a :class:`SwarmProblem` without batch axes.
        enclose_boxes: see :func:`obstacle_signed_distance`.

    Returns:
        ``(..., O)``.
    """
    return obstacle_signed_distance(
        point,
        problem.obstacle_kind,
        problem.obstacle_center,
        problem.obstacle_radius,
        problem.obstacle_lo,
        problem.obstacle_hi,
        problem.obstacle_mask,
        enclose_boxes=enclose_boxes,
    )


def smooth_signed_distance(
    point: jax.Array,
    kind: jax.Array,
    center: jax.Array,
    radius: jax.Array,
    lo: jax.Array,
    hi: jax.Array,
    mask: jax.Array,
    sharpness: jax.Array | float = 10.0,
    *,
    enclose_boxes: bool = False,
) -> jax.Array:
    """Signed distance with a smooth inside part (for optimisation costs).

    Outside a box the exact Euclidean distance is kept (smooth away from the box);
    inside, the ``max`` over the ``2 dim`` face planes is replaced by
    ``logsumexp(k planes)/k`` with ``sharpness`` ``k`` (per length unit), which
    exceeds the exact value by at most ``log(2 dim)/k`` and has a gradient that
    does not jump between faces. Balls are exact.

    Args:
        point, kind, center, radius, lo, hi, mask: as in
            :func:`obstacle_signed_distance`.
        sharpness: ``()`` positive, inverse length scale of the smoothing.
        enclose_boxes: see :func:`obstacle_signed_distance`.

    Returns:
        ``(..., O)``; ``+inf`` for masked obstacles.
    """
    if enclose_boxes:
        return obstacle_signed_distance(
            point, kind, center, radius, lo, hi, mask, enclose_boxes=True
        )
    p = point[..., None, :]
    k = jnp.asarray(sharpness, dtype=point.dtype)
    d_ball = ball_signed_distance(p, center, radius)
    mid = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    q = jnp.abs(p - mid) - half
    outside = safe_norm(jnp.maximum(q, 0.0))
    # Soft max over faces via logsumexp over +-(p - mid) - half (2 dim planes).
    planes = jnp.concatenate([(p - mid) - half, -(p - mid) - half], axis=-1)
    soft = jax.nn.logsumexp(k * planes, axis=-1) / k
    inside = jnp.minimum(soft, 0.0)
    d_box = jnp.where(jnp.max(q, axis=-1) > 0, outside, inside)
    d = jnp.where(kind == OBSTACLE_BOX, d_box, d_ball)
    return jnp.where(mask, d, jnp.asarray(jnp.inf, dtype=d.dtype))
