"""Swarm planning costs: each a pure, jit-able function of one swarm's chains.

Every function takes the curves of one swarm as a :class:`phjax.PHQuintic` of
batch shape ``(A, K)`` (agent, segment) with a ``(A, K)`` bool segment mask
(see :mod:`phjax.planning._chain`), plus the unbatched :class:`SwarmProblem`
where needed; lift over swarms with ``jax.vmap``. Masked segments and agents
never contribute.

Timing model (separation). All vehicles leave together at time 0 and fly at
their constant airspeeds ``V_i``; at time ``t`` vehicle ``i`` is at arc length
``s_i = V_i t`` along its chain, found by exact arc-length inversion
(:func:`phjax.param_at_arc_length`). ``s_i`` is clipped to the chain length
``L_i``: **a vehicle that arrives early stays at its goal** (it is still an
obstacle for the others), so separation is checked up to the last arrival.

Curvature and torsion on samples use the generic formulas
``κ = |r' × r''| / |r'|^3`` and ``τ = (r' × r'')·r''' / |r' × r''|^2`` on the
exact derivatives; the certifier uses the exact maxima instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_div, safe_norm
from ._obstacles import problem_signed_distance
from ._problem import SwarmProblem

__all__ = [
    "bending_energy_fixed",
    "chain_lengths",
    "clearance_distances",
    "curvature_excess",
    "end_curvature_vectors",
    "equal_length_residual",
    "joint_curvature_jumps",
    "positions_at_times",
    "sampled_curvature",
    "sampled_torsion",
    "sampled_geometry",
    "separation_distances",
    "swarm_bending_energy",
    "torsion_excess",
]


def _cross_z(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a × b`` as a vector in 3D and its z-component ``(..., 1)`` in 2D."""
    if a.shape[-1] == 2:
        return (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])[..., None]
    return jnp.cross(a, b)


def _derivatives(curves, t: jax.Array, orders=(1, 2)):
    from .. import evaluate

    return [evaluate(curves, t, derivative=k) for k in orders]


def sampled_curvature(curves, t: jax.Array) -> jax.Array:
    """Unsigned curvature ``|κ|`` at parameters ``t`` ``(M,)``: ``(*B, M)``."""
    d1, d2 = _derivatives(curves, t)
    num = safe_norm(_cross_z(d1, d2))
    sig = safe_norm(d1)
    return safe_div(num, sig**3)


def sampled_torsion(curves, t: jax.Array) -> jax.Array:
    """Torsion at parameters ``t`` ``(M,)``: ``(*B, M)`` (zeros for planar curves).

    Zero where ``r' × r''`` vanishes (inflection), where torsion is undefined.
    """
    if curves.dim == 2:
        return jnp.zeros(curves.batch_shape + t.shape, dtype=curves.dtype)
    d1, d2, d3 = _derivatives(curves, t, (1, 2, 3))
    c = jnp.cross(d1, d2)
    return safe_div(jnp.sum(c * d3, axis=-1), jnp.sum(c * c, axis=-1))


def sampled_geometry(curves, t: jax.Array):
    """Points, ``|κ|``, ``τ`` and ``|r' × r''|^2 / σ^5`` at parameters ``t`` ``(M,)``
    from one evaluation of the derivatives (the solver's fused inner loop).

    Returns:
        ``(points (*B, M, dim), kappa (*B, M), tau (*B, M), energy_density (*B, M))``
        with ``∫ energy_density dt`` the bending energy; ``tau`` is zero in 2D.
    """
    from .. import evaluate

    pts = evaluate(curves, t)
    d1 = evaluate(curves, t, derivative=1)
    d2 = evaluate(curves, t, derivative=2)
    c = _cross_z(d1, d2)
    c2 = jnp.sum(c * c, axis=-1)
    sig2 = jnp.sum(d1 * d1, axis=-1)
    sig = jnp.sqrt(jnp.maximum(sig2, 0.0))
    kappa = safe_div(jnp.sqrt(jnp.maximum(c2, 0.0)), sig2 * sig)
    dens = safe_div(c2, sig2 * sig2 * sig)
    if curves.dim == 2:
        tau = jnp.zeros_like(kappa)
    else:
        d3 = evaluate(curves, t, derivative=3)
        tau = safe_div(jnp.sum(c * d3, axis=-1), c2)
    return pts, kappa, tau, dens


def end_curvature_vectors(curves) -> tuple[jax.Array, jax.Array]:
    """Curvature vectors at ``t = 0`` and ``t = 1`` from the control points.

    Planar: the signed curvature ``(r' × r'') / |r'|^3`` as ``(*B, 1)``; spatial:
    ``κ N = ((r' × r'') × r') / |r'|^4`` as ``(*B, 3)``. With ``r'(0) = 5 ΔP_0``,
    ``r''(0) = 20 Δ²P_0`` (and the mirror at ``t = 1``) these are exact.

    Returns:
        ``(k_start, k_end)``, each ``(*B, 1)`` (2D) or ``(*B, 3)`` (3D).
    """
    cp = curves.control_points
    ends = (
        (
            5.0 * (cp[..., 1, :] - cp[..., 0, :]),
            20.0 * (cp[..., 2, :] - 2.0 * cp[..., 1, :] + cp[..., 0, :]),
        ),
        (
            5.0 * (cp[..., 5, :] - cp[..., 4, :]),
            20.0 * (cp[..., 5, :] - 2.0 * cp[..., 4, :] + cp[..., 3, :]),
        ),
    )
    out = []
    for d1, d2 in ends:
        sig2 = jnp.sum(d1 * d1, axis=-1, keepdims=True)
        if curves.dim == 2:
            out.append(safe_div(_cross_z(d1, d2), sig2 * jnp.sqrt(sig2)))
        else:
            out.append(safe_div(jnp.cross(jnp.cross(d1, d2), d1), sig2 * sig2))
    return out[0], out[1]


def joint_curvature_jumps(curves, seg_mask: jax.Array) -> jax.Array:
    """Jumps of the curvature vector at the joints of chains, ``(A, K - 1, c)``.

    ``k_start(segment j + 1) - k_end(segment j)`` (``c = 1`` signed curvature in
    2D, ``c = 3`` the curvature vector in 3D); zero where either segment is
    masked. A chain is curvature-continuous (G²) when they all vanish.
    """
    k0, k1 = end_curvature_vectors(curves)
    joint = seg_mask[..., 1:] & seg_mask[..., :-1]
    return jnp.where(joint[..., None], k0[..., 1:, :] - k1[..., :-1, :], 0.0)


def bending_energy_fixed(curves, nodes: int = 32) -> jax.Array:
    """Bending energy ``∫ κ^2 ds = ∫ |r'×r''|^2 / σ^5 dt`` by ``nodes``-point
    Gauss–Legendre (cheap, differentiable; for inner loops): ``(*B)``."""
    x, w = np.polynomial.legendre.leggauss(int(nodes))
    t = jnp.asarray(0.5 * (x + 1.0), dtype=curves.dtype)
    w = jnp.asarray(0.5 * w, dtype=curves.dtype)
    d1, d2 = _derivatives(curves, t)
    num = jnp.sum(_cross_z(d1, d2) ** 2, axis=-1)
    sig2 = jnp.sum(d1 * d1, axis=-1)
    integrand = safe_div(num, sig2**2 * jnp.sqrt(jnp.maximum(sig2, 0.0)))
    return jnp.sum(integrand * w, axis=-1)


def chain_lengths(curves, seg_mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Exact lengths: per segment ``(A, K)`` (0 when masked) and per chain ``(A,)``."""
    from .. import arc_length

    seg = jnp.where(seg_mask, arc_length(curves), 0.0)
    return seg, jnp.sum(seg, axis=-1)


def swarm_bending_energy(curves, seg_mask: jax.Array, nodes: int = 32) -> jax.Array:
    """Chain bending energy ``(A,)`` (fixed Gauss–Legendre, masked segments 0)."""
    return jnp.sum(jnp.where(seg_mask, bending_energy_fixed(curves, nodes), 0.0), -1)


def curvature_excess(
    curves, seg_mask: jax.Array, max_curvature: jax.Array, t: jax.Array
) -> jax.Array:
    """Mean squared relative curvature excess ``relu(|κ|/κmax - 1)^2`` ``(A,)``.

    Args:
        curves: ``(A, K)``; seg_mask: ``(A, K)``.
        max_curvature: ``(A,)`` bounds (scale them down for a safety slack).
        t: ``(M,)`` sample parameters.
    """
    k = sampled_curvature(curves, t)  # (A, K, M)
    ex = jax.nn.relu(k / max_curvature[:, None, None] - 1.0) ** 2
    return jnp.sum(jnp.where(seg_mask[..., None], ex, 0.0), axis=(-1, -2)) / t.shape[0]


def torsion_excess(
    curves, seg_mask: jax.Array, max_torsion: jax.Array, t: jax.Array
) -> jax.Array:
    """Mean robust relative torsion excess ``(A,)`` (zeros in 2D).

    ``x^2 / (1 + x)`` with ``x = relu(|τ|/τmax - 1)``: quadratic near the bound,
    linear for the huge values torsion takes near inflections.
    """
    if curves.dim == 2:
        return jnp.zeros(seg_mask.shape[:-1], dtype=curves.dtype)
    tau = jnp.abs(sampled_torsion(curves, t))
    x = jax.nn.relu(tau / max_torsion[:, None, None] - 1.0)
    ex = x**2 / (1.0 + x)
    return jnp.sum(jnp.where(seg_mask[..., None], ex, 0.0), axis=(-1, -2)) / t.shape[0]


def clearance_distances(
    curves,
    seg_mask: jax.Array,
    problem: SwarmProblem,
    t: jax.Array,
    *,
    enclose_boxes: bool = False,
) -> jax.Array:
    """Clearance ``distance to the nearest obstacle surface - Rs``: ``(A, K, M)``.

    ``+inf`` on masked segments, for masked agents and with no obstacles.
    """
    from .. import evaluate

    pts = evaluate(curves, t)  # (A, K, M, dim)
    d = problem_signed_distance(pts, problem, enclose_boxes=enclose_boxes)
    d = jnp.min(d, axis=-1) - problem.safety_radius[:, None, None]
    ok = seg_mask & problem.agent_mask[:, None]
    return jnp.where(ok[..., None], d, jnp.inf)


def positions_at_times(
    curves, seg_mask: jax.Array, speed: jax.Array, times: jax.Array
) -> jax.Array:
    """Positions at shared times by exact arc-length inversion: ``(A, T, dim)``.

    Vehicle ``i`` is at arc length ``clip(V_i t, 0, L_i)`` of its chain (after its
    arrival it stays at its goal).

    Args:
        curves: ``(A, K)``; seg_mask: ``(A, K)``.
        speed: ``(A,)`` airspeeds.
        times: ``(T,)`` or ``(A, T)``.
    """
    from .. import evaluate, param_at_arc_length

    seg_len, total = chain_lengths(curves, seg_mask)
    cum = jnp.concatenate([jnp.zeros_like(seg_len[:, :1]), jnp.cumsum(seg_len, -1)], -1)
    s = jnp.clip(speed[:, None] * times, 0.0, total[:, None])  # (A, T)
    local = jnp.clip(s[:, None, :] - cum[:, :-1, None], 0.0, seg_len[..., None])
    tpar = param_at_arc_length(curves, local)  # (A, K, T)
    pts = evaluate(curves, tpar)  # (A, K, T, dim)
    n_active = jnp.sum(seg_mask, axis=-1)
    idx = jnp.sum(s[:, None, :] > cum[:, 1:, None], axis=1)  # (A, T)
    idx = jnp.clip(idx, 0, jnp.maximum(n_active - 1, 0)[:, None])
    return jnp.take_along_axis(pts, idx[:, None, :, None], axis=1)[:, 0]


def separation_distances(
    curves, seg_mask: jax.Array, problem: SwarmProblem, times: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Pairwise distances over time and their required minimum.

    Returns:
        ``(dist (A, A, T), required (A, A))`` with ``required = Rs_i + Rs_j``;
        the diagonal and pairs with a masked agent have ``dist = +inf``.
    """
    pos = positions_at_times(curves, seg_mask, problem.speed, times)
    diff = pos[:, None] - pos[None, :]
    dist = safe_norm(diff)
    a = problem.agent_mask
    pair = a[:, None] & a[None, :] & ~jnp.eye(a.shape[0], dtype=bool)
    dist = jnp.where(pair[..., None], dist, jnp.inf)
    rs = problem.safety_radius
    return dist, rs[:, None] + rs[None, :]


def equal_length_residual(
    lengths: jax.Array, speed: jax.Array, agent_mask: jax.Array
) -> jax.Array:
    """Simultaneous-arrival residual ``L_i - V_i max_j (L_j / V_j)`` ``(A,)``.

    Non-positive; zero for the slowest vehicle and for masked agents. With equal
    airspeeds it is ``L_i - max_j L_j`` (shorter paths must grow).
    """
    flight = jnp.where(agent_mask, lengths / speed, -jnp.inf)
    target = jnp.max(flight)
    return jnp.where(agent_mask, lengths - speed * target, 0.0)
