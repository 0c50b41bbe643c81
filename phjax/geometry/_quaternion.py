"""Quaternions stored as ``(..., 4)`` arrays ``(a0, a1, a2, a3)``, scalar first.

Rules ``i^2 = j^2 = k^2 = ijk = -1`` (SPEC_PH §0). A 3-vector ``v`` is the pure
quaternion ``(0, v)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def qmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product ``a b``; shapes ``(..., 4)`` broadcast."""
    a0, a1, a2, a3 = jnp.moveaxis(a, -1, 0)
    b0, b1, b2, b3 = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
        ],
        axis=-1,
    )


def qconj(a: jax.Array) -> jax.Array:
    """Conjugate ``a* = (a0, -a1, -a2, -a3)``."""
    return a * jnp.asarray([1, -1, -1, -1], dtype=a.dtype)


def qvec(a: jax.Array) -> jax.Array:
    """Vector part ``(a1, a2, a3)``."""
    return a[..., 1:]


def qpure(v: jax.Array) -> jax.Array:
    """The pure quaternion ``(0, v)`` of a 3-vector."""
    return jnp.concatenate([jnp.zeros_like(v[..., :1]), v], axis=-1)


def q_i_conj(a: jax.Array, b: jax.Array) -> jax.Array:
    """``vec(a i b*)``, shape ``(..., 3)``; ``q_i_conj(A, A) = A i A*``.

    Componentwise (SPEC_PH §5.1): ``vec(a i b*)`` for ``a = (u, v, p, q)``.
    """
    u, v, p, q = jnp.moveaxis(a, -1, 0)
    x, y, z, w = jnp.moveaxis(b, -1, 0)
    # a i = (-v, u, q, -p); (a i) b* vector part:
    return jnp.stack(
        [
            u * x + v * y - p * z - q * w,
            u * w + q * x + v * z + p * y,
            q * y - p * x + v * w - u * z,
        ],
        axis=-1,
    )


def qrotate(q: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate 3-vectors ``v`` by unit quaternions ``q``: ``vec(q v q*)``."""
    return qvec(qmul(qmul(q, qpure(v)), qconj(q)))


def qscale_rotate(a: jax.Array, v: jax.Array) -> jax.Array:
    """``vec(a v a*)`` for any (not necessarily unit) ``a``: rotation times ``|a|^2``."""
    return qvec(qmul(qmul(a, qpure(v)), qconj(a)))
