"""PH cubics, planar and spatial, and whether a pose pair admits one (SPEC_PH §3, §5.3).

A PH cubic has preimage ``w(t) = w0 (1-t) + w1 t`` (complex or quaternion) and
control points ``P1 = P0 + h0/3``, ``P2 = P1 + h1/3``, ``P3 = P2 + h2/3`` with
``h = (w0^2, w0 w1, w1^2)`` (planar) or ``(A0 i A0*, sym(A0 i A1*), A1 i A1*)``.
Hermite data ``(p0, d0, p1, d1)`` fix ``w0, w1`` up to signs (planar) or a free
angle (spatial), so only two (planar) or a one-parameter ellipse (spatial) of end
points are reachable: general poses have no PH cubic interpolant.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from .._numerics import safe_div, safe_norm
from ._bernstein import bernstein_product
from ._curve import _cmul, _sym_product
from ._hermite import _check_hermite, _float_arrays, csqrt, spatial_preimage
from ._quaternion import qmul, qconj, qvec
from .._validate import is_concrete


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["control_points", "preimage"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class PHCubic:
    """PH cubics: ``control_points`` ``(*batch, 4, dim)``, ``preimage`` ``(*batch, 2, k)``."""

    control_points: jax.Array
    preimage: jax.Array

    @classmethod
    def from_preimage(cls, p0, preimage) -> PHCubic:
        preimage = jnp.asarray(preimage)
        h = bernstein_product(preimage, preimage, op=_sym_product(preimage.shape[-1]))
        p0 = jnp.broadcast_to(jnp.asarray(p0, preimage.dtype), h.shape[:-2] + h.shape[-1:])
        cp = jnp.concatenate(
            [p0[..., None, :], p0[..., None, :] + jnp.cumsum(h, axis=-2) / 3], axis=-2
        )
        return cls(cp, jnp.broadcast_to(preimage, cp.shape[:-2] + preimage.shape[-2:]))


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["exists", "residual", "cubic"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class CubicHermiteResult:
    """Outcome of :func:`ph_cubic_hermite`.

    Attributes:
        exists: ``(*B)`` bool, the pose pair has a PH cubic interpolant (within
            ``rtol`` of the chord).
        residual: ``(*B)`` distance from ``p1`` to the nearest reachable end point.
        cubic: the PH cubic reaching that nearest end point (interpolates when
            ``exists``).
    """

    exists: jax.Array
    residual: jax.Array
    cubic: PHCubic


def ph_cubic_hermite(p0, d0, p1, d1, *, rtol: float = 1e-9) -> CubicHermiteResult:
    """Whether ``(p0, d0, p1, d1)`` has a PH cubic interpolant, and the best cubic.

    Planar: ``w0 = sqrt(d0)``, ``w1 = ±sqrt(d1)`` reach exactly the two end points
    ``p0 + (d0 + w0 w1 + d1)/3``. Spatial: with ``A0 = A(d0; 0)``, ``B1 = A(d1; 0)``
    the reachable end points form the ellipse
    ``p0 + (d0 + d1)/3 + a cos φ + b sin φ``, ``a = vec(A0 i B1*)/3``,
    ``b = vec(A0 B1*)/3`` (SPEC_PH §5.3); the nearest point is found by a fine
    grid over φ plus Newton polishing.

    Args:
        p0, d0, p1, d1: ``(*B, dim)``, dim 2 or 3.
        rtol: tolerance on the residual relative to ``|p1 - p0|``.

    Returns:
        :class:`CubicHermiteResult`.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax.geometry import ph_cubic_hermite
        >>> r = ph_cubic_hermite(jnp.zeros(2), jnp.array([1., 0.]),
        ...                      jnp.array([1., 0.]), jnp.array([1., 0.]))
        >>> bool(r.exists)
        True
        >>> bool(ph_cubic_hermite(jnp.zeros(2), jnp.array([1., 0.]),
        ...                       jnp.array([1., 1.]), jnp.array([1., 0.])).exists)
        False
    """
    dim = jnp.shape(p0)[-1]
    if all(is_concrete(x) for x in (p0, d0, p1, d1)):
        _check_hermite(p0, d0, p1, d1, dim)
    p0, d0, p1, d1 = _float_arrays(p0, d0, p1, d1)
    return _cubic_jit(p0, d0, p1, d1, jnp.asarray(rtol, p0.dtype))


@jax.jit
def _cubic_jit(p0, d0, p1, d1, rtol):
    chord = safe_norm(p1 - p0)
    if p0.shape[-1] == 2:
        w0 = csqrt(d0)
        r1 = csqrt(d1)
        cands = []
        for s in (1.0, -1.0):
            w1 = s * r1
            end = p0 + (d0 + _cmul(w0, w1) + d1) / 3
            cands.append((safe_norm(end - p1), w1))
        use_first = cands[0][0] <= cands[1][0]
        res = jnp.where(use_first, cands[0][0], cands[1][0])
        w1 = jnp.where(use_first[..., None], cands[0][1], cands[1][1])
        w0, w1 = jnp.broadcast_arrays(w0, w1)
        pre = jnp.stack([w0, w1], axis=-2)
    else:
        a0 = spatial_preimage(d0, 0.0)
        b1 = spatial_preimage(d1, 0.0)
        ivec = jnp.asarray([0.0, 1.0, 0.0, 0.0], dtype=p0.dtype)
        a = qvec(qmul(qmul(a0, ivec), qconj(b1))) / 3
        b = qvec(qmul(a0, qconj(b1))) / 3
        q = p1 - p0 - (d0 + d1) / 3
        phis = jnp.linspace(0.0, 2 * jnp.pi, 721, dtype=p0.dtype)[:-1]
        pts = (a[..., None, :] * jnp.cos(phis)[:, None]
               + b[..., None, :] * jnp.sin(phis)[:, None])
        dist2 = jnp.sum((pts - q[..., None, :]) ** 2, axis=-1)
        phi = phis[jnp.argmin(dist2, axis=-1)]
        for _ in range(8):  # Newton on d/dφ |E(φ) - q|^2
            e = a * jnp.cos(phi)[..., None] + b * jnp.sin(phi)[..., None]
            de = -a * jnp.sin(phi)[..., None] + b * jnp.cos(phi)[..., None]
            g = jnp.sum((e - q) * de, axis=-1)
            h = jnp.sum(de * de, axis=-1) - jnp.sum((e - q) * e, axis=-1)
            phi = phi - jnp.where(h > 0, safe_div(g, h), 0.0)
        e = a * jnp.cos(phi)[..., None] + b * jnp.sin(phi)[..., None]
        res = safe_norm(e - q)
        a1 = spatial_preimage(d1, phi)
        a0, a1 = jnp.broadcast_arrays(a0, a1)
        pre = jnp.stack([a0, a1], axis=-2)
    cubic = PHCubic.from_preimage(p0, pre)
    return CubicHermiteResult(res <= rtol * chord, res, cubic)
