"""Closed-form 3x3 symmetric linear algebra written out elementwise.

Tiny matrices are a poor fit for batched ``jnp.linalg`` calls on CPU; writing the
Cholesky factorisation, triangular solves and inverse out entry by entry lets XLA
fuse a whole triangulation into a few loops over the batch.

A symmetric 3x3 matrix is a tuple ``(xx, xy, xz, yy, yz, zz)`` of arrays of one
common batch shape ("sym6"); a lower Cholesky factor is
``(l11, l21, l31, l22, l32, l33)``; a 3-vector is a tuple of three arrays.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def sym_from_matrix(m: jax.Array) -> tuple:
    """``(..., 3, 3)`` symmetric matrix -> sym6 tuple (upper triangle)."""
    return (m[..., 0, 0], m[..., 0, 1], m[..., 0, 2], m[..., 1, 1], m[..., 1, 2],
            m[..., 2, 2])


def sym_to_matrix(a: tuple) -> jax.Array:
    """sym6 tuple -> ``(..., 3, 3)`` matrix."""
    xx, xy, xz, yy, yz, zz = a
    return jnp.stack(
        [jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1),
         jnp.stack([xz, yz, zz], -1)], -2)


def sym_trace(a: tuple) -> jax.Array:
    return a[0] + a[3] + a[5]


def sym_add_diag(a: tuple, d) -> tuple:
    xx, xy, xz, yy, yz, zz = a
    return (xx + d, xy, xz, yy + d, yz, zz + d)


def sym_where(cond, a: tuple, b: tuple) -> tuple:
    return tuple(jnp.where(cond, x, y) for x, y in zip(a, b, strict=True))


def sym_det(a: tuple) -> jax.Array:
    xx, xy, xz, yy, yz, zz = a
    return xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz)


def cholesky(a: tuple, floor) -> tuple:
    """Lower Cholesky factor; pivots are clamped at ``floor`` (> 0) so it is finite."""
    xx, xy, xz, yy, yz, zz = a
    l11 = jnp.sqrt(jnp.maximum(xx, floor))
    l21 = xy / l11
    l31 = xz / l11
    l22 = jnp.sqrt(jnp.maximum(yy - l21 * l21, floor))
    l32 = (yz - l31 * l21) / l22
    l33 = jnp.sqrt(jnp.maximum(zz - l31 * l31 - l32 * l32, floor))
    return (l11, l21, l31, l22, l32, l33)


def cho_solve(L: tuple, b: tuple) -> tuple:
    """Solve ``L Lᵀ x = b`` by forward and back substitution."""
    l11, l21, l31, l22, l32, l33 = L
    b1, b2, b3 = b
    y1 = b1 / l11
    y2 = (b2 - l21 * y1) / l22
    y3 = (b3 - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    return (x1, x2, x3)


def cho_inverse(L: tuple) -> tuple:
    """``(L Lᵀ)⁻¹`` as sym6, via the triangular inverse ``N = L⁻¹`` (``A⁻¹ = Nᵀ N``)."""
    l11, l21, l31, l22, l32, l33 = L
    n11 = 1.0 / l11
    n22 = 1.0 / l22
    n33 = 1.0 / l33
    n21 = -l21 * n11 * n22
    n32 = -l32 * n22 * n33
    n31 = -(l31 * n11 + l32 * n21) * n33
    return (n11 * n11 + n21 * n21 + n31 * n31, n21 * n22 + n31 * n32, n31 * n33,
            n22 * n22 + n32 * n32, n32 * n33, n33 * n33)


def cho_logdet(L: tuple) -> jax.Array:
    return 2.0 * (jnp.log(L[0]) + jnp.log(L[3]) + jnp.log(L[5]))


def sym_sandwich(n: tuple, m: tuple) -> tuple:
    """``N M N`` for symmetric ``N``, ``M`` (result symmetric, sym6)."""
    N = ((n[0], n[1], n[2]), (n[1], n[3], n[4]), (n[2], n[4], n[5]))
    M = ((m[0], m[1], m[2]), (m[1], m[3], m[4]), (m[2], m[4], m[5]))
    T = [[N[i][0] * M[0][j] + N[i][1] * M[1][j] + N[i][2] * M[2][j] for j in range(3)]
         for i in range(3)]

    def e(i, j):
        return T[i][0] * N[0][j] + T[i][1] * N[1][j] + T[i][2] * N[2][j]

    return (e(0, 0), e(0, 1), e(0, 2), e(1, 1), e(1, 2), e(2, 2))


def sym_eig_extremes(a: tuple) -> tuple[jax.Array, jax.Array]:
    """Smallest and largest eigenvalue of a symmetric 3x3 (trigonometric method).

    Smith (1961). Accurate to ~eps·|A| except near a repeated eigenvalue pair,
    where the arccos costs ~sqrt(eps)·|A|. Not meant to be differentiated.
    """
    xx, xy, xz, yy, yz, zz = a
    q = (xx + yy + zz) / 3.0
    p1 = xy * xy + xz * xz + yz * yz
    ax, ay, az = xx - q, yy - q, zz - q
    p2 = ax * ax + ay * ay + az * az + 2.0 * p1
    p = jnp.sqrt(p2 / 6.0)
    ok = p > 0
    ps = jnp.where(ok, p, 1.0)
    b = (ax / ps, xy / ps, xz / ps, ay / ps, yz / ps, az / ps)
    r = jnp.clip(sym_det(b) / 2.0, -1.0, 1.0)
    phi = jnp.arccos(r) / 3.0
    lmax = q + 2.0 * p * jnp.cos(phi)
    lmin = q + 2.0 * p * jnp.cos(phi + 2.0 * math.pi / 3.0)
    return jnp.where(ok, lmin, q), jnp.where(ok, lmax, q)
