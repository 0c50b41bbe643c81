"""Final projection of a solved swarm onto its equality constraints.

After the penalty solver (and the length polish), two constraints must hold
*exactly*, not just approximately:

* **curvature continuity (G²)** at every joint of a chain: the curvature vector
  (signed curvature in 2D) at the end of segment ``j`` equals the one at the start
  of segment ``j + 1``; the chain is C¹ by construction;
* **equal flight times** when the problem asks for simultaneous arrival:
  ``L_i = V_i T*`` with ``T*`` the latest arrival before the projection.

Per vehicle these are at most ``c (K - 1) + 1`` equations (``c = 1`` in 2D, 3 in
3D) in that vehicle's chain parameters, solved by a few damped minimum-norm
Gauss–Newton (Levenberg–Marquardt) steps: ``Δ = -Jᵀ (J Jᵀ + μ I)⁻¹ r`` with the
Jacobian by forward mode, a step kept only when it lowers ``|r|``. The minimum-
norm step moves the solved path as little as possible, so the inequality
constraints (kept with the solver's slack) survive; the certificate checks all
of them again.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from .._numerics import safe_norm
from ._chain import ChainParams, segment_mask, traced_chain
from ._costs import joint_curvature_jumps

__all__ = ["project_equalities"]


def project_equalities(
    params: ChainParams,
    problems,
    n_seg: jax.Array,
    branch: jax.Array,
    scale: jax.Array,
    num_steps: int,
) -> ChainParams:
    """Project a batch of swarms' chain parameters onto G² joints and equal lengths.

    Args:
        params: normalised :class:`ChainParams` with leading axes ``(N, A)``
            (node positions in units of ``scale`` relative to the start).
        problems: batched :class:`SwarmProblem` ``(N, ...)``.
        n_seg: ``(N, A)`` segments in use; branch: ``(N, A, K)`` planar branches.
        scale: ``(N, A)`` each vehicle's chord scale of the normalisation.
        num_steps: static number of Levenberg–Marquardt steps (the loop runs
            outside the ``vmap`` over swarms and vehicles).

    Returns:
        The projected parameters (same structure).
    """
    if num_steps == 0:
        return params
    k_max = params.free_angles.shape[-2]
    agent = problems.agent_mask
    nb, na = agent.shape
    data = dict(
        start=problems.start,
        start_direction=problems.start_direction,
        goal=problems.goal,
        goal_direction=problems.goal_direction,
        n=n_seg,
        branch=branch,
        agent=agent,
        kmax=problems.max_curvature,
        scale=jnp.broadcast_to(scale, (nb, na)),
        chord=jnp.maximum(safe_norm(problems.goal - problems.start), 1e-30),
        need=agent & problems.equal_length[:, None],
    )
    per_vehicle = lambda f: jax.vmap(jax.vmap(f))  # noqa: E731
    flat = per_vehicle(lambda p: ravel_pytree(p)[0])(params)
    _, unravel = ravel_pytree(jax.tree_util.tree_map(lambda x: x[0, 0], params))

    def chain(theta, d):
        p = unravel(theta)
        p = dataclasses.replace(
            p, node_position=d["start"][None, :] + d["scale"] * p.node_position
        )
        c, _ = traced_chain(
            p,
            d["start"],
            d["start_direction"],
            d["goal"],
            d["goal_direction"],
            d["n"],
            d["branch"],
        )
        return c, segment_mask(d["n"], k_max) & d["agent"]

    def length(theta, d):
        c, segm = chain(theta, d)
        return jnp.sum(jnp.where(segm, _arc_length(c), 0.0))

    lengths = per_vehicle(length)(flat, data)  # (N, A)
    flight = jnp.where(agent, lengths / problems.speed, -jnp.inf)
    data["target"] = problems.speed * jnp.max(flight, axis=-1, keepdims=True)

    def resid(theta, d):
        c, segm = chain(theta, d)
        jumps = joint_curvature_jumps(c, segm) / d["kmax"]
        total = jnp.sum(jnp.where(segm, _arc_length(c), 0.0))
        r_len = jnp.where(d["need"], (total - d["target"]) / d["chord"], 0.0)
        return jnp.concatenate([jumps.ravel(), r_len[None]])

    def norm2(r):
        v = jnp.sum(r * r)
        return jnp.where(jnp.isfinite(v), v, jnp.inf)

    def lm_step(theta, mu, r, d):
        jac = jax.jacfwd(resid)(theta, d)  # (R, P)
        jac = jnp.where(jnp.isfinite(jac), jac, 0.0)
        gram = jac @ jac.T + mu * jnp.eye(jac.shape[0], dtype=jac.dtype)
        cand = theta - jac.T @ jnp.linalg.solve(gram, r)
        r_c = resid(cand, d)
        better = norm2(r_c) < norm2(r)
        return (
            jnp.where(better, cand, theta),
            jnp.where(better, 0.3 * mu, 10.0 * mu),
            jnp.where(better, r_c, r),
        )

    step = per_vehicle(lm_step)
    r0 = per_vehicle(resid)(flat, data)
    mu0 = jnp.full((nb, na), 1e-6, dtype=flat.dtype)
    theta, _, _ = jax.lax.fori_loop(
        0, num_steps, lambda _, c: step(*c, data), (flat, mu0, r0)
    )
    return per_vehicle(unravel)(theta)


def _arc_length(curves):
    from .. import arc_length

    return arc_length(curves)
