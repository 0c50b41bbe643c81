"""Swarm visibility predicates and smooth swarm penalties (SPEC §1.5-§1.6).

Per-camera visibilities ``(..., camera)`` come from :func:`in_field_of_view`
(bool or soft probabilities); ``mask`` marks the UAVs that exist (padding).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from .._numerics import safe_norm
from .._validate import as_checked_array
from ._checks import float_dtype


def _masked(visible, mask):
    v = jnp.asarray(visible)
    if mask is None:
        return v
    m = jnp.asarray(mask).astype(bool)
    return jnp.where(m, v, jnp.zeros((), v.dtype))


def coverage_count(visible, *, mask=None) -> jax.Array:
    """Number (bool input) or expected number (soft input) of UAVs seeing the target.

    Args:
        visible: ``(..., camera)`` bool or probabilities.
        mask: ``(..., camera)`` valid UAVs.

    Returns:
        ``(...)`` float count (the soft count ``Σ_i p_i``).
    """
    v = _masked(visible, mask)
    dt = float_dtype(v)
    return jnp.sum(v.astype(dt), axis=-1)


def seen_by_at_least(visible, k: int, *, mask=None) -> jax.Array:
    """Hard k-coverage: at least ``k`` UAVs see the target (``(...)`` bool)."""
    v = _masked(jnp.asarray(visible).astype(bool), mask)
    return jnp.sum(v.astype(jnp.int32), axis=-1) >= k


def seen_by_any(visible, *, mask=None) -> jax.Array:
    """Target in the union of the FOVs (thesis constraint 4, corrected).

    Bool input -> ``any``; probabilities -> ``p_any = 1 − Π_i (1 − p_i)``.
    """
    v = jnp.asarray(visible)
    if v.dtype == bool:
        return jnp.any(_masked(v, mask), axis=-1)
    return 1.0 - jnp.prod(1.0 - _masked(v, mask), axis=-1)


def coverage_probability(prob, k: int, *, mask=None) -> jax.Array:
    """``P(at least k of the independent views succeed)`` (Poisson binomial).

    Computed by a ``lax.scan`` over cameras carrying the distribution of the count
    truncated at ``k`` (bucket ``k`` means ``≥ k``); differentiable, no division.

    Args:
        prob: ``(..., camera)`` per-camera visibility probabilities.
        k: static integer ``≥ 1`` (2 for a triangulated fix, 1 for coasting).
        mask: ``(..., camera)`` valid UAVs.

    Returns:
        ``(...)`` probability.

    Raises:
        ValueError: if ``k < 1``.
    """
    if int(k) != k or k < 1:
        raise ValueError(f"`k` must be a positive integer, got {k}")
    p = _masked(jnp.asarray(prob), mask)
    dt = float_dtype(p)
    p = p.astype(dt)
    dist0 = jnp.zeros(p.shape[:-1] + (k + 1,), dt).at[..., 0].set(1.0)

    def step(dist, pi):
        pi = pi[..., None]
        shifted = jnp.concatenate([jnp.zeros_like(dist[..., :1]), dist[..., :-1]], -1)
        new = dist * (1.0 - pi) + shifted * pi
        new = new.at[..., k].add(dist[..., k] * pi[..., 0])  # >= k stays >= k
        return new, None

    dist, _ = lax.scan(step, dist0, jnp.moveaxis(p, -1, 0))
    return dist[..., k]


def coverage_penalty(prob, k, *, mask=None, tau=0.1) -> jax.Array:
    """Smooth k-coverage penalty ``softplus((k − Σ_i p_i)/τ)`` (``(...)``)."""
    return jax.nn.softplus((k - coverage_count(prob, mask=mask)) / tau)


def _pair_distances(centers, mask):
    centers = as_checked_array("centers", centers, (None, 3))
    dt = float_dtype(centers)
    c = jnp.asarray(centers, dt)
    diff = c[..., :, None, :] - c[..., None, :, :]
    dist = safe_norm(diff)
    n = c.shape[-2]
    pair = jnp.triu(jnp.ones((n, n), bool), 1)
    if mask is not None:
        m = jnp.asarray(mask).astype(bool)
        pair = pair & m[..., :, None] & m[..., None, :]
    return dist, pair


def comm_range_penalty(centers, *, comm_range, mask=None, tau=1.0) -> jax.Array:
    """``Σ_{i<j} softplus((|c_i − c_j| − R_c)/τ)`` over valid pairs (SPEC §1.6).

    Args:
        centers: ``(..., agent, 3)`` positions [m].
        comm_range: ``R_c`` [m], ``(...)``.
        mask: ``(..., agent)`` valid UAVs.
        tau: softness [m].

    Returns:
        ``(...)`` penalty; finite gradients also for coincident UAVs.
    """
    dist, pair = _pair_distances(centers, mask)
    rc = jnp.asarray(comm_range, dist.dtype)[..., None, None]
    g = jax.nn.softplus((dist - rc) / tau)
    return jnp.sum(jnp.where(pair, g, 0.0), axis=(-1, -2))


def separation_penalty(centers, *, safety_radius, mask=None, tau=1.0) -> jax.Array:
    """``Σ_{i<j} softplus((2 R_s − |c_i − c_j|)/τ)`` over valid pairs (SPEC §1.6)."""
    dist, pair = _pair_distances(centers, mask)
    rs = jnp.asarray(safety_radius, dist.dtype)[..., None, None]
    g = jax.nn.softplus((2 * rs - dist) / tau)
    return jnp.sum(jnp.where(pair, g, 0.0), axis=(-1, -2))


def comm_range_ok(centers, *, comm_range, mask=None) -> jax.Array:
    """All valid pairs within ``R_c`` (``(...)`` bool)."""
    dist, pair = _pair_distances(centers, mask)
    rc = jnp.asarray(comm_range, dist.dtype)[..., None, None]
    return jnp.all(~pair | (dist <= rc), axis=(-1, -2))


def separation_ok(centers, *, safety_radius, mask=None) -> jax.Array:
    """All valid pairs at least ``2 R_s`` apart (``(...)`` bool)."""
    dist, pair = _pair_distances(centers, mask)
    rs = jnp.asarray(safety_radius, dist.dtype)[..., None, None]
    return jnp.all(~pair | (dist >= 2 * rs), axis=(-1, -2))
