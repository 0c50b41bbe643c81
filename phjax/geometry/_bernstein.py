"""Bernstein–Bézier toolkit (SPEC_PH §1), batched over leading axes.

Coefficient arrays put the control (Bernstein) axis at ``-2`` and a feature axis
last: ``(*batch, n + 1, d)``. Scalar polynomials use ``d = 1`` or pass ``[..., None]``.
Parameters ``t`` of shape ``(M,)`` are shared by the whole batch.
"""

from __future__ import annotations

from math import comb

import jax
import jax.numpy as jnp
import numpy as np


def _binom_row(n: int) -> np.ndarray:
    return np.array([comb(n, k) for k in range(n + 1)], dtype=np.float64)


def bernstein_basis(n: int, t: jax.Array) -> jax.Array:
    """Bernstein basis ``b_k^n(t) = C(n,k)(1-t)^(n-k) t^k``.

    Args:
        n: degree.
        t: parameters, shape ``(M,)``.

    Returns:
        ``(M, n + 1)`` in the dtype of ``t``.
    """
    t = jnp.asarray(t)[..., None]
    k = np.arange(n + 1)
    c = jnp.asarray(_binom_row(n), dtype=t.dtype)
    return c * t**k * (1 - t) ** (n - k)


def power_matrix(n: int) -> np.ndarray:
    """``M`` with ``a = M P``: Bernstein coefficients to power-basis coefficients.

    ``M[j, k] = C(n, j) C(j, k) (-1)^(j-k)`` for ``k <= j`` (SPEC_PH §1.6).
    """
    m = np.zeros((n + 1, n + 1))
    for j in range(n + 1):
        for k in range(j + 1):
            m[j, k] = comb(n, j) * comb(j, k) * (-1) ** (j - k)
    return m


def to_power(coeffs: jax.Array) -> jax.Array:
    """Bernstein ``(*B, n+1, d)`` to power-basis coefficients ``a_0..a_n``."""
    n = coeffs.shape[-2] - 1
    m = jnp.asarray(power_matrix(n), dtype=coeffs.dtype)
    return jnp.einsum("jk,...kd->...jd", m, coeffs)


def from_power(a: jax.Array) -> jax.Array:
    """Power-basis ``(*B, n+1, d)`` to Bernstein coefficients (inverse of to_power)."""
    n = a.shape[-2] - 1
    minv = np.zeros((n + 1, n + 1))
    for k in range(n + 1):
        for j in range(k + 1):
            minv[k, j] = comb(k, j) / comb(n, j)
    return jnp.einsum("kj,...jd->...kd", jnp.asarray(minv, dtype=a.dtype), a)


def horner(a: jax.Array, t: jax.Array) -> jax.Array:
    """Evaluate power-basis polynomials ``(*B, n+1, d)`` at ``t`` ``(M,)``.

    Returns ``(*B, M, d)``. One fused multiply-add per degree and coordinate.
    """
    t = jnp.asarray(t, dtype=a.dtype)[:, None]
    n = a.shape[-2] - 1
    acc = a[..., n, None, :]
    for j in range(n - 1, -1, -1):
        acc = acc * t + a[..., j, None, :]
    return acc


def bernstein_eval(coeffs: jax.Array, t: jax.Array) -> jax.Array:
    """Evaluate Bernstein polynomials ``(*B, n+1, d)`` at ``t`` ``(M,)`` -> ``(*B, M, d)``.

    Uses the basis matrix (stable for ``t`` in [0, 1], no cancellation).
    """
    n = coeffs.shape[-2] - 1
    basis = bernstein_basis(n, jnp.asarray(t, dtype=coeffs.dtype))
    return jnp.einsum("mk,...kd->...md", basis, coeffs)


def de_casteljau_split(coeffs: jax.Array, t) -> tuple[jax.Array, jax.Array, jax.Array]:
    """de Casteljau at a scalar ``t``: value, left and right control polygons.

    Args:
        coeffs: ``(*B, n+1, d)``.
        t: scalar or ``(*B,)``.

    Returns:
        ``(value (*B, d), left (*B, n+1, d), right (*B, n+1, d))``; ``left`` spans
        ``[0, t]``, ``right`` spans ``[t, 1]``.
    """
    t = jnp.asarray(t, dtype=coeffs.dtype)[..., None, None]
    n = coeffs.shape[-2] - 1
    level = coeffs
    left = [coeffs[..., 0, :]]
    right = [coeffs[..., n, :]]
    for _ in range(n):
        level = (1 - t) * level[..., :-1, :] + t * level[..., 1:, :]
        left.append(level[..., 0, :])
        right.append(level[..., -1, :])
    return level[..., 0, :], jnp.stack(left, axis=-2), jnp.stack(right[::-1], axis=-2)


def bernstein_derivative(coeffs: jax.Array) -> jax.Array:
    """Derivative ``n (P_{k+1} - P_k)`` of degree ``n - 1``: ``(*B, n, d)``."""
    n = coeffs.shape[-2] - 1
    return n * (coeffs[..., 1:, :] - coeffs[..., :-1, :])


def bernstein_integral(coeffs: jax.Array, initial=0.0) -> jax.Array:
    """Antiderivative ``F`` with ``F(0) = initial``: ``(*B, n+2, d)`` (SPEC_PH §1.4)."""
    m = coeffs.shape[-2] - 1
    c = jnp.cumsum(coeffs, axis=-2) / (m + 1)
    init = jnp.broadcast_to(
        jnp.asarray(initial, dtype=coeffs.dtype), coeffs[..., :1, :].shape
    )
    return jnp.concatenate([init, init + c], axis=-2)


def bernstein_product(a: jax.Array, b: jax.Array, op=None) -> jax.Array:
    """Product of Bernstein polynomials of degrees m and n (SPEC_PH §1.5).

    ``e_k = sum_{i+j=k} C(m,i) C(n,j) / C(m+n,k) op(a_i, c_j)``.

    Args:
        a: ``(*B, m+1, ...)``.
        b: ``(*B, n+1, ...)``.
        op: bilinear function of one coefficient of each (default ``a * b``,
            broadcasting the trailing axes); e.g. a quaternion product.

    Returns:
        ``(*B, m+n+1, ...)``.
    """
    op = (lambda x, y: x * y) if op is None else op
    m = a.shape[-2] - 1
    n = b.shape[-2] - 1
    terms = [None] * (m + n + 1)
    for i in range(m + 1):
        for j in range(n + 1):
            w = comb(m, i) * comb(n, j) / comb(m + n, i + j)
            term = w * op(a[..., i, :], b[..., j, :])
            terms[i + j] = term if terms[i + j] is None else terms[i + j] + term
    return jnp.stack(terms, axis=-2)


def degree_elevate(coeffs: jax.Array, times: int = 1) -> jax.Array:
    """Raise the degree by ``times`` without changing the polynomial."""
    for _ in range(times):
        n = coeffs.shape[-2] - 1
        k = np.arange(1, n + 1, dtype=np.float64)[:, None] / (n + 1)
        k = jnp.asarray(k, dtype=coeffs.dtype)
        mid = k * coeffs[..., :-1, :] + (1 - k) * coeffs[..., 1:, :]
        coeffs = jnp.concatenate(
            [coeffs[..., :1, :], mid, coeffs[..., -1:, :]], axis=-2
        )
    return coeffs


def poly_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Product of power-basis polynomials on the last axis: ``(..., m+1) x (..., n+1)``."""
    m = a.shape[-1] - 1
    n = b.shape[-1] - 1
    out = [None] * (m + n + 1)
    for i in range(m + 1):
        for j in range(n + 1):
            term = a[..., i] * b[..., j]
            out[i + j] = term if out[i + j] is None else out[i + j] + term
    return jnp.stack(out, axis=-1)


def poly_der(a: jax.Array) -> jax.Array:
    """Derivative of power-basis polynomials on the last axis."""
    n = a.shape[-1] - 1
    return a[..., 1:] * jnp.arange(1, n + 1, dtype=a.dtype)


def poly_pad(a: jax.Array, degree: int) -> jax.Array:
    """Zero-pad power-basis coefficients (last axis) to ``degree``."""
    extra = degree + 1 - a.shape[-1]
    return jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, extra)]) if extra > 0 else a


def poly_eval(a: jax.Array, t: jax.Array) -> jax.Array:
    """Horner evaluation of power-basis polynomials (last axis) at broadcastable ``t``."""
    n = a.shape[-1] - 1
    acc = a[..., n]
    for j in range(n - 1, -1, -1):
        acc = acc * t + a[..., j]
    return acc


__all__ = [
    "bernstein_basis",
    "bernstein_derivative",
    "bernstein_eval",
    "bernstein_integral",
    "bernstein_product",
    "de_casteljau_split",
    "degree_elevate",
    "from_power",
    "horner",
    "poly_der",
    "poly_eval",
    "poly_mul",
    "power_matrix",
    "to_power",
]
