"""Small numerical helpers shared by every kernel: dtypes, epsilons, safe maths.

The ``safe_*`` functions use the double-``where`` trick so that both values and
gradients stay finite at degenerate inputs (zero vectors, zero denominators).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def default_float() -> np.dtype:
    """The float dtype JAX uses for Python floats right now (f64 when x64 is on)."""
    return np.dtype(jnp.result_type(float))


def as_float(x) -> jax.Array:
    """``x`` as a JAX float array; ints become the default float dtype."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def eps_for(dtype) -> float:
    """Machine epsilon of ``dtype``."""
    return float(jnp.finfo(dtype).eps)


def tiny_for(dtype) -> float:
    """A small positive number safe to divide by in ``dtype`` (~sqrt of tiny)."""
    return float(np.sqrt(jnp.finfo(dtype).tiny))


def safe_div(num: jax.Array, den: jax.Array, fill=0.0) -> jax.Array:
    """``num / den`` with ``fill`` where ``den == 0``; finite gradients there."""
    ok = den != 0
    den_safe = jnp.where(ok, den, jnp.ones_like(den))
    return jnp.where(ok, num / den_safe, jnp.asarray(fill, dtype=num.dtype))


def safe_sqrt(x: jax.Array) -> jax.Array:
    """``sqrt(max(x, 0))`` with a zero (not infinite) gradient at 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, jnp.ones_like(x))), 0.0)


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    """Euclidean norm with a zero gradient (not NaN) at the zero vector."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    return safe_sqrt(sq)


def safe_normalize(x: jax.Array, axis: int = -1) -> jax.Array:
    """``x / |x|``; the zero vector maps to zero with finite gradients."""
    n = safe_norm(x, axis=axis, keepdims=True)
    return safe_div(x, n)


def tied(carry, ref: jax.Array):
    """``carry`` with the same values, each leaf made data-dependent on the
    scalar ``ref`` (through a ``where`` whose branches are equal).

    For a loop's initial carry inside a ``vmap``-ped function: with ``ref``
    batched, every carry is batched from the start, so the loop's batching rule
    batches its body once instead of re-batching it until the set of batched
    carries stops changing (nested loops multiply those passes; tracing time
    only, the compiled program computes the same values).
    """
    tie = jnp.isnan(ref)
    return jax.tree_util.tree_map(lambda x: jnp.where(tie, x, x), carry)
