"""Pop-up obstacle description and the conflict test (thesis §6.4.1, eqs 6.2–6.13).

The first view of an obstacle gives its two extreme visible points ``p1, p2`` (the
angular extremes seen from the camera). The thesis assumes a square behind them,
eqs 6.2–6.5 for a viewer looking along ``+y``::

    x3 = x2, y3 = y2 + (x2 - x1), x4 = x1, y4 = y1 + (x2 - x1)

(eq 6.5, ``y4``, is missing from the printed text; it follows from the square).
Here the square is built for any viewing direction: the depth direction ``n`` is
the unit normal of ``p1 p2`` pointing away from the viewer, ``p3 = p2 + w n``,
``p4 = p1 + w n`` with ``w = |p2 - p1|`` (this reduces to eqs 6.2–6.5 when the
viewer looks along ``+y``). Centre (eqs 6.6–6.7) is the square's centre, the
enclosing circle has radius ``r_d`` = half the diagonal (eq 6.8, which prints
``sqrt((x2 - x1)^2 + (y4 - y1)^2) / 2``), the no-fly circle ``R_d = r_d + R``
(eq 6.11, ``R`` the safety radius). In 3D the vertical extent is that of the
visible points and the ball encloses the resulting box.

Planning uses the conservative axis-aligned box that contains the square (it is
the square itself when the view is axis-aligned) or, on request, the enclosing
ball; later views grow the description (thesis fig 6.18) by the union of boxes.

In 3D the camera sees only what lies inside its image: a pop-up whose surface
goes on past the image's top edge (``open_above``: with a camera tilted down,
the usual case for an obstacle at or above the flight altitude) has an unseen
top. Its description is then assumed to rise above the camera as far
as its lowest visible point lies below it, plus the visible width ``w`` (the
depth the thesis' square assumes): top ``2 z_c - z_lo + w`` or the highest
visible point if higher, instead of stopping at the highest visible point,
which would describe a sphere at the flight altitude as a thin slab below the
path. Past the bottom edge (``open_below``: a tall wall or tower seen by a
level camera) the same holds downwards: bottom ``2 z_c - z_hi - w``. A
planner then never climbs over or dives under a part it did not see.

Axis names: ``point`` (visible points), ``dim``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_div, safe_norm

__all__ = [
    "ObstacleDescription",
    "classify_remaining",
    "describe_obstacle",
    "path_clearance",
]


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "extreme_points",
        "corners",
        "center",
        "radius",
        "lo",
        "hi",
        "valid",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ObstacleDescription:
    """The thesis' square / enclosing-circle description of one seen obstacle.

    Attributes:
        extreme_points: ``(2, dim)`` the extreme visible points ``p1, p2``.
        corners: ``(4, 2)`` the assumed square's corners ``p1, p2, p3, p4`` (xy).
        center: ``(dim,)`` centre of the square (eqs 6.6–6.7; 3D: of the box).
        radius: ``()`` enclosing circle/sphere radius ``r_d`` (eq 6.8).
        lo, hi: ``(dim,)`` axis-aligned box containing the square.
        valid: ``()`` bool, at least two points were visible.
    """

    extreme_points: jax.Array
    corners: jax.Array
    center: jax.Array
    radius: jax.Array
    lo: jax.Array
    hi: jax.Array
    valid: jax.Array

    def outer_radius(self, safety_radius) -> jax.Array:
        """``R_d = r_d + R`` (eq 6.11)."""
        return self.radius + safety_radius

    def as_obstacle(self, *, model: str = "box"):
        """The description as a :class:`phjax.Obstacle` (``"box"`` or ``"ball"``)."""
        from ..planning import Obstacle

        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        if model == "box":
            return Obstacle("box", min=tuple(lo), max=tuple(hi))
        if model == "ball":
            kind = "circle" if lo.shape[-1] == 2 else "sphere"
            return Obstacle(
                kind,
                center=tuple(np.asarray(self.center, float)),
                radius=float(self.radius),
            )
        raise ValueError(f"`model` must be 'box' or 'ball', got {model!r}")


def describe_obstacle(
    points, viewer, *, mask=None, open_above=False, open_below=False
) -> ObstacleDescription:
    """Describe an obstacle from its visible points (thesis eqs 6.2–6.13).

    The extreme visible points are the pair of visible points with the largest
    and smallest bearing (in the xy plane) seen from ``viewer``; the square is
    built behind them, away from the viewer (module docstring).

    Args:
        points: ``(N, dim)`` visible points of the obstacle [m] (measured).
        viewer: ``(dim,)`` camera centre [m].
        mask: optional ``(N,)`` bool, which points were visible (default all).
        open_above: 3D: the obstacle touches the image's top edge (its top is
            not seen); the description then rises to ``2 z_c - z_lo + w``
            (module docstring). Ignored in 2D.
        open_below: 3D: it touches the image's bottom edge; the description
            then reaches down to ``2 z_c - z_hi - w``. Ignored in 2D.

    Returns:
        :class:`ObstacleDescription`; ``valid`` False with fewer than 2 visible
        points (then the fields describe a degenerate square at the points'
        mean). Jit- and vmap-able (no value-dependent shapes).

    Examples:
        >>> import jax.numpy as jnp
        >>> d = describe_obstacle(jnp.array([[10.0, 17.0], [20.0, 17.0]]),
        ...                       jnp.array([14.0, 6.0]))
        >>> [round(float(x), 4) for x in d.center], round(float(d.radius), 4)
        ([15.0, 22.0], 7.0711)
    """
    points = jnp.asarray(points)
    if not jnp.issubdtype(points.dtype, jnp.floating):
        points = points.astype(jnp.result_type(float))
    viewer = jnp.asarray(viewer, dtype=points.dtype)
    if points.ndim != 2 or points.shape[-1] not in (2, 3):
        raise ValueError(
            f"`points` must have shape (N, 2) or (N, 3), got {tuple(points.shape)}"
        )
    if viewer.shape != points.shape[-1:]:
        raise ValueError(
            f"`viewer` must have shape {points.shape[-1:]}, got {tuple(viewer.shape)}"
        )
    m = (
        jnp.ones(points.shape[:1], bool)
        if mask is None
        else jnp.asarray(mask, dtype=bool)
    )
    if m.shape != points.shape[:1]:
        raise ValueError(
            f"`mask` must have shape {points.shape[:1]}, got {tuple(m.shape)}"
        )
    return _describe(points, viewer, m, jnp.asarray(open_above, dtype=bool),
                     jnp.asarray(open_below, dtype=bool))


@jax.jit
def _describe(points, viewer, mask, open_above, open_below) -> ObstacleDescription:
    dtype = points.dtype
    rel = points[:, :2] - viewer[:2]
    n_vis = jnp.sum(mask)
    mean = jnp.sum(jnp.where(mask[:, None], points, 0.0), 0) / jnp.maximum(n_vis, 1)
    # bearings relative to the direction of the visible points' mean: no wrap
    ref = mean[:2] - viewer[:2]
    ang = jnp.arctan2(
        ref[0] * rel[:, 1] - ref[1] * rel[:, 0], ref[0] * rel[:, 0] + ref[1] * rel[:, 1]
    )
    # p1 the leftmost point as seen from the viewer (largest bearing), p2 the
    # rightmost: for a viewer looking along +y, x1 < x2 as in eqs 6.2-6.5
    i1 = jnp.argmax(jnp.where(mask, ang, -jnp.inf))
    i2 = jnp.argmin(jnp.where(mask, ang, jnp.inf))
    p1, p2 = points[i1], points[i2]
    e = p2[:2] - p1[:2]
    w = safe_norm(e)
    nrm = safe_div(jnp.stack([-e[1], e[0]]), w)
    away = jnp.sign(jnp.dot(nrm, 0.5 * (p1[:2] + p2[:2]) - viewer[:2]))
    nrm = nrm * jnp.where(away == 0, 1.0, away)
    q1, q2 = p1[:2], p2[:2]
    corners = jnp.stack([q1, q2, q2 + w * nrm, q1 + w * nrm])
    lo2, hi2 = jnp.min(corners, 0), jnp.max(corners, 0)
    if points.shape[-1] == 3:
        z = jnp.where(mask, points[:, 2], jnp.nan)
        zlo, zhi = jnp.nanmin(z), jnp.nanmax(z)
        # the visible part mirrored about the camera's altitude, plus w
        top, bottom = 2.0 * viewer[2] - zlo + w, 2.0 * viewer[2] - zhi - w
        zlo, zhi = (jnp.where(open_below, jnp.minimum(zlo, bottom), zlo),
                    jnp.where(open_above, jnp.maximum(zhi, top), zhi))
        lo = jnp.concatenate([lo2, zlo[None]])
        hi = jnp.concatenate([hi2, zhi[None]])
        center = 0.5 * (lo + hi)
        radius = 0.5 * safe_norm(hi - lo)
    else:
        lo, hi = lo2, hi2
        center = jnp.mean(corners, 0)
        radius = 0.5 * w * jnp.sqrt(jnp.asarray(2.0, dtype))
    valid = (n_vis >= 2) & (w > 0)
    return ObstacleDescription(
        extreme_points=jnp.stack([p1, p2]),
        corners=corners,
        center=center,
        radius=radius,
        lo=lo,
        hi=hi,
        valid=valid,
    )


@functools.partial(jax.jit, static_argnames="num_samples")
def path_clearance(curves, seg_mask, obstacle_lo, obstacle_hi, *, num_samples=400):
    """Smallest distance of chains to axis-aligned boxes (the conflict test).

    A replan is needed when it is below the safety radius (thesis: the path and
    the outer circle eq 6.12–6.13 intersect).

    Args:
        curves: :class:`phjax.PHQuintic` of batch ``(..., K)``.
        seg_mask: ``(..., K)`` bool, active segments.
        obstacle_lo, obstacle_hi: ``(O, dim)`` box corners.
        num_samples: static samples per segment.

    Returns:
        ``(..., O)`` sampled minimum signed distance (``+inf`` without segments).
    """
    from .. import evaluate
    from ..planning._obstacles import box_signed_distance

    t = jnp.linspace(0.0, 1.0, num_samples, dtype=curves.dtype)
    pts = evaluate(curves, t)  # (..., K, M, dim)
    d = box_signed_distance(pts[..., None, :], obstacle_lo, obstacle_hi)
    d = jnp.where(seg_mask[..., None, None], d, jnp.inf)
    return jnp.min(d, axis=(-3, -2))


def classify_remaining(curve, point):
    """S/C class of a planar segment and where an obstacle meets it (thesis §6.3).

    Args:
        curve: unbatched planar :class:`phjax.PHQuintic`.
        point: ``(2,)`` the obstacle centre.

    Returns:
        ``(kind, t_inflection, t_nearest)``: shape code (0 C, 1 S, 2 SS, as
        :func:`phjax.classify_shape`), the first inflection parameter (0 for C)
        and the parameter of the sampled point nearest to ``point``. The thesis'
        method is meant for S paths met near their inflection.
    """
    from .. import classify_shape, evaluate

    info = classify_shape(curve)
    t = jnp.linspace(0.0, 1.0, 201, dtype=curve.dtype)
    d = safe_norm(evaluate(curve, t) - point)
    return info.kind, info.inflections[..., 0], t[jnp.argmin(d)]
