"""Hermite interpolation of two poses by PH quintics (SPEC_PH §4.2, §5.2–5.4).

Planar: the four interpolants of ``(p0, d0, p1, d1)`` (Farouki & Neff 1995).
Spatial: the two-parameter family indexed by ``(Δ1, Δ2)`` on the torus
(Farouki, al-Kandari & Sakkalis 2002) with the robust half-angle preimage of
§5.2, which never divides by ``1 + λ`` and stays finite (values and gradients)
for tangents along ``-x``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_div, safe_norm, safe_sqrt
from .._validate import (
    as_checked_array,
    check_distinct_points,
    check_nonzero_vectors,
    is_concrete,
)
from ._curve import PHQuintic, _cmul
from ._quaternion import q_i_conj


def _float_arrays(*xs):
    dtype = jnp.result_type(*[jnp.asarray(x).dtype for x in xs], float)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return [jnp.asarray(x, dtype=dtype) for x in xs]


def _check_hermite(p0, d0, p1, d1, dim: int):
    names = ("p0", "d0", "p1", "d1")
    for n, x in zip(names, (p0, d0, p1, d1), strict=True):
        as_checked_array(n, x, (dim,))
    try:
        np.broadcast_shapes(*(np.shape(x) for x in (p0, d0, p1, d1)))
    except ValueError:
        shapes = [tuple(np.shape(x)) for x in (p0, d0, p1, d1)]
        raise ValueError(
            f"`p0`, `d0`, `p1`, `d1` must have broadcastable batch shapes, got {shapes}"
        ) from None
    check_nonzero_vectors("d0", d0, what="a non-zero end derivative")
    check_nonzero_vectors("d1", d1, what="a non-zero end derivative")
    check_distinct_points("p0", p0, "p1", p1)


# ---------------------------------------------------------------------------
# planar


def csqrt(z: jax.Array) -> jax.Array:
    """Principal complex square root of real pairs without cancellation (§4.2).

    ``sqrt(0) = 0`` with zero (finite) gradient.
    """
    a, b = z[..., 0], z[..., 1]
    r = safe_norm(z)
    x_pos = safe_sqrt(0.5 * (r + a))
    y_neg = safe_sqrt(0.5 * (r - a)) * jnp.where(b < 0, -1.0, 1.0)
    x = jnp.where(a >= 0, x_pos, safe_div(b, 2 * y_neg))
    y = jnp.where(a >= 0, safe_div(b, 2 * x_pos), y_neg)
    return jnp.stack([x, y], axis=-1)


def _planar_preimages(p0, d0, p1, d1):
    """The four preimages ``(4, *B, 3, 2)`` in canonical order (s2, s1)."""
    w0 = csqrt(d0)
    r2 = csqrt(d1)
    out = []
    for s2 in (1.0, -1.0):
        w2 = s2 * r2
        c = 120 * (p1 - p0) - 15 * (d0 + d1) + 10 * _cmul(w0, w2)
        root = csqrt(c)
        for s1 in (1.0, -1.0):
            w1 = -0.75 * (w0 + w2) + 0.25 * s1 * root
            w0b, w1b, w2b = jnp.broadcast_arrays(w0, w1, w2)
            out.append(jnp.stack([w0b, w1b, w2b], axis=-2))
    return jnp.stack(out, axis=0)


def planar_hermite(p0, d0, p1, d1) -> PHQuintic:
    """All four planar PH quintic Hermite interpolants (SPEC_PH §4.2).

    ``r(0) = p0``, ``r'(0) = d0``, ``r(1) = p1``, ``r'(1) = d1``. Canonical order
    on the leading axis: ``w0 = sqrt(d0)``, ``(s2, s1) = (+,+), (+,-), (-,+),
    (-,-)`` with ``w2 = s2 sqrt(d1)`` and ``s1`` the sign of the root in ``w1``;
    the arc length depends only on ``s2``. Pick one with :func:`select_min_energy`.

    Args:
        p0, d0, p1, d1: ``(*B, 2)`` start point, start derivative, end point, end
            derivative (broadcastable).

    Returns:
        :class:`PHQuintic` with batch shape ``(4, *B)``.

    Raises:
        ValueError: non-finite or wrongly shaped input, a zero end derivative,
            or coincident end points (message names the argument and batch index).

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import planar_hermite
        >>> c = planar_hermite(jnp.array([0., 0.]), jnp.array([1., 1.]),
        ...                    jnp.array([2., 0.]), jnp.array([1., -1.]))
        >>> c.control_points.shape
        (4, 6, 2)
    """
    if all(is_concrete(x) for x in (p0, d0, p1, d1)):
        _check_hermite(p0, d0, p1, d1, 2)
    p0, d0, p1, d1 = _float_arrays(p0, d0, p1, d1)
    return _planar_jit(p0, d0, p1, d1)


@jax.jit
def _planar_jit(p0, d0, p1, d1):
    return PHQuintic.from_preimage(p0, _planar_preimages(p0, d0, p1, d1))


# ---------------------------------------------------------------------------
# spatial


def spatial_preimage(d: jax.Array, phi) -> jax.Array:
    """Robust solution ``A(φ)`` of ``A i A* = d`` (SPEC_PH §5.2): ``(*B, 4)``.

    ``A = sqrt|d| (-cos(α/2) sin φ, cos(α/2) cos φ, sin(α/2) cos(φ-β),
    -sin(α/2) sin(φ-β))`` with ``α`` the angle from ``+x`` and
    ``β = atan2(d_z, d_y)``; bounded and exact also on the ``-x`` ray, gradients
    finite (double-where on the hypotenuse).
    """
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    rho = safe_norm(d[..., 1:])
    nrm = safe_norm(d)
    alpha = jnp.arctan2(rho, dx)
    has_yz = rho > 0
    beta = jnp.where(
        has_yz,
        jnp.arctan2(jnp.where(has_yz, dz, 0.0), jnp.where(has_yz, dy, 1.0)),
        0.0,
    )
    phi = jnp.asarray(phi, dtype=d.dtype)
    ca, sa = jnp.cos(alpha / 2), jnp.sin(alpha / 2)
    scale = safe_sqrt(nrm)
    return scale[..., None] * jnp.stack(
        [
            -ca * jnp.sin(phi),
            ca * jnp.cos(phi),
            sa * jnp.cos(phi - beta),
            -sa * jnp.sin(phi - beta),
        ],
        axis=-1,
    )


def spatial_preimage_for_angles(p0, d0, p1, d1, delta1, delta2) -> jax.Array:
    """Preimage ``(A0, A1, A2)`` of the member ``(Δ1, Δ2)``: ``(*B, 3, 4)`` (§5.3)."""
    a0 = spatial_preimage(d0, jnp.zeros_like(delta2))
    a2 = spatial_preimage(d1, delta2)
    c = 120 * (p1 - p0) - 15 * (d0 + d1) + 10 * q_i_conj(a0, a2)
    a1 = -0.75 * (a0 + a2) + 0.25 * spatial_preimage(c, delta1)
    a0, a1, a2 = jnp.broadcast_arrays(a0, a1, a2)
    return jnp.stack([a0, a1, a2], axis=-2)


def spatial_hermite(p0, d0, p1, d1, *, angles=None) -> PHQuintic:
    """Spatial PH quintic Hermite interpolant (SPEC_PH §5.3–5.4).

    Args:
        p0, d0, p1, d1: ``(*B, 3)`` end points and end derivatives.
        angles: ``(Δ1, Δ2)``, scalars or ``(*B)`` arrays, selecting a member of the
            two-parameter family (``(0, 0)`` is the thesis' choice
            ``φ0 = φ1 = φ2``); ``None`` (default) selects the minimum-bending-energy
            member over the torus (batched grid plus Newton refinement), which is
            rotation invariant. The arc length depends only on ``Δ2``.

    Returns:
        :class:`PHQuintic` with batch shape ``*B``.

    Raises:
        ValueError: non-finite or wrongly shaped input, zero end derivatives,
            coincident end points.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import spatial_hermite, evaluate
        >>> c = spatial_hermite(jnp.zeros(3), jnp.array([1., 0., 0.]),
        ...                     jnp.array([1., 1., 1.]), jnp.array([0., 0., 1.]),
        ...                     angles=(0.0, 0.0))
        >>> evaluate(c, jnp.array([1.0])).round(12).tolist()
        [[1.0, 1.0, 1.0]]
    """
    if all(is_concrete(x) for x in (p0, d0, p1, d1)):
        _check_hermite(p0, d0, p1, d1, 3)
    p0, d0, p1, d1 = _float_arrays(p0, d0, p1, d1)
    if angles is None:
        from ._select import min_energy_angles

        delta1, delta2 = min_energy_angles(p0, d0, p1, d1)
    else:
        if len(angles) != 2:
            raise ValueError(f"`angles` must be a pair (Δ1, Δ2), got {angles!r}")
        delta1, delta2 = angles
        for n, a in (("angles[0]", delta1), ("angles[1]", delta2)):
            as_checked_array(n, a, ())
        delta1 = jnp.asarray(delta1, dtype=p0.dtype)
        delta2 = jnp.asarray(delta2, dtype=p0.dtype)
    return _spatial_jit(p0, d0, p1, d1, delta1, delta2)


@jax.jit
def _spatial_jit(p0, d0, p1, d1, delta1, delta2):
    pre = spatial_preimage_for_angles(p0, d0, p1, d1, delta1, delta2)
    return PHQuintic.from_preimage(p0, pre)
