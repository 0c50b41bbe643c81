"""The thesis' iterative planner as a baseline (``method="thesis"``).

Thesis chapters 2–3 (as corrected by SPEC_PH §11), per vehicle, one PH quintic:

1. the minimum-bending-energy interpolant of the poses (planar: the best of the
   four branches; spatial: the thesis' free angles ``(Δ1, Δ2) = (0, 0)``), with
   end derivatives ``k_i · chord · (unit tangent)``, one scalar gain per end (the
   thesis' per-axis gains bend the headings, SPEC_PH §11);
2. "adjust the gains until curvature and torsion hold": since ``max|κ|`` is not
   monotone in the gains, a search over a log-spaced grid of gain pairs for the
   exact ``max|κ| <= κmax`` (and ``max|τ| <= τmax``), keeping the shortest;
3. "amend for obstacles": the same search also demands clearance ``>= Rs`` on a
   sampled path (if nothing qualifies, the least violating pair is kept);
4. "equalise lengths": each shorter vehicle raises both gains by a common factor
   until its length reaches the longest flight (the first feasible factor on a
   grid beyond the target, then bisection on the length).

Separation is only checked (by the certifier), as in the thesis. The whole search
is one array program (``vmap`` over swarms, agents and gains).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._numerics import safe_norm
from ..geometry._differential import tie_break
from ._costs import bending_energy_fixed, clearance_distances

__all__ = ["thesis_solver", "thesis_swarm"]

_NUM_GAINS = 20
_NUM_SCALES = 48
_GAIN_RANGE = (0.2, 5.0)
_BISECT = 40


def _curves_for_gain(problem, gain0, gain1):
    """Interpolants of all agents for per-end gains ``(A, G)`` each -> ``(A, G)``."""
    from .. import planar_hermite, spatial_hermite

    chord = safe_norm(problem.goal - problem.start)[:, None, None]
    d0 = gain0[..., None] * chord * problem.start_direction[:, None, :]
    d1 = gain1[..., None] * chord * problem.goal_direction[:, None, :]
    p0 = jnp.broadcast_to(problem.start[:, None, :], d0.shape)
    p1 = jnp.broadcast_to(problem.goal[:, None, :], d1.shape)
    if problem.start.shape[-1] == 2:
        cands = planar_hermite(p0, d0, p1, d1)  # (4, A, G)
        e = bending_energy_fixed(cands, 32) + tie_break(cands.preimage)
        e = jnp.where(jnp.isfinite(e), e, jnp.inf)
        best = jnp.argmin(e, axis=0)
        sel = lambda x: jnp.take_along_axis(  # noqa: E731
            x, best[None, ..., None, None], axis=0
        )[0]
        return jax.tree_util.tree_map(sel, cands)
    zero = jnp.zeros(gain0.shape, dtype=gain0.dtype)
    return spatial_hermite(p0, d0, p1, d1, angles=(zero, zero))


def _feasible(problem, curves, cfg):
    """Exact curvature/torsion bounds and sampled clearance per candidate."""
    from .. import max_curvature, max_torsion

    kmax = max_curvature(curves)
    ok = (kmax <= problem.max_curvature[:, None]) & jnp.isfinite(kmax)
    if problem.start.shape[-1] == 3:
        ok &= max_torsion(curves) <= problem.max_torsion[:, None]
    t = jnp.linspace(0.0, 1.0, 200, dtype=problem.start.dtype)
    segm = jnp.broadcast_to(problem.agent_mask[:, None], kmax.shape)
    clr = clearance_distances(curves, segm, problem, t, enclose_boxes=cfg.enclose_boxes)
    ok &= jnp.min(clr, axis=-1) >= 0.02
    viol = jax.nn.relu(kmax / problem.max_curvature[:, None] - 1.0) + jax.nn.relu(
        0.02 - jnp.min(clr, axis=-1)
    )
    return ok, jnp.where(jnp.isfinite(viol), viol, jnp.inf)


def thesis_swarm(problem, cfg):
    """The baseline for one (unbatched) swarm: ``(curves (A, 1), segm)`` (certified
    by the caller)."""
    from .. import arc_length

    dtype = problem.start.dtype
    a = problem.start.shape[0]
    agent = problem.agent_mask
    lo, hi = _GAIN_RANGE
    g = jnp.exp(jnp.linspace(jnp.log(lo), jnp.log(hi), _NUM_GAINS, dtype=dtype))
    g0, g1 = jnp.meshgrid(g, g, indexing="ij")
    g0 = jnp.broadcast_to(g0.ravel(), (a, g0.size))
    g1 = jnp.broadcast_to(g1.ravel(), (a, g1.size))
    curves = _curves_for_gain(problem, g0, g1)  # (A, G*G)
    ok, viol = _feasible(problem, curves, cfg)
    lengths = arc_length(curves)
    # steps 2-3: the shortest candidate meeting the bounds and clearing obstacles
    score = jnp.where(ok, lengths, jnp.inf)
    best = jnp.where(
        jnp.any(ok, axis=-1), jnp.argmin(score, axis=-1), jnp.argmin(viol, axis=-1)
    )
    k0 = jnp.take_along_axis(g0, best[:, None], -1)[:, 0]
    k1 = jnp.take_along_axis(g1, best[:, None], -1)[:, 0]
    l_sel = jnp.take_along_axis(lengths, best[:, None], -1)[:, 0]
    # step 4: raise both gains by a common factor until the length reaches the
    # longest flight (first feasible factor on a grid, then bisection)
    flight = jnp.where(agent, l_sel / problem.speed, -jnp.inf)
    target = problem.speed * jnp.max(flight)
    f = jnp.exp(jnp.linspace(0.0, jnp.log(6.0), _NUM_SCALES, dtype=dtype))
    fc = _curves_for_gain(problem, k0[:, None] * f, k1[:, None] * f)  # (A, F)
    f_ok, _ = _feasible(problem, fc, cfg)
    f_len = arc_length(fc)
    idx = jnp.arange(_NUM_SCALES)
    big = _NUM_SCALES + 1
    reach = f_ok & (f_len >= target[:, None])
    j = jnp.min(jnp.where(reach, idx, big), axis=-1)
    found = (j < big) & (j > 0) & problem.equal_length & (l_sel < target)
    j = jnp.where(found, j, 0)
    lf = jnp.log(f)
    lo_g = jnp.where(found, lf[jnp.maximum(j - 1, 0)], 0.0)
    hi_g = jnp.where(found, lf[j], 0.0)
    # otherwise: the shortest feasible grid pair at least as long as the target,
    # shrunk by a common factor in [0.75, 1] onto the target
    need = problem.equal_length & (l_sel < target) & ~found
    alt_ok = ok & (lengths >= target[:, None])
    alt = jnp.argmin(jnp.where(alt_ok, lengths, jnp.inf), axis=-1)
    use_alt = need & jnp.any(alt_ok, axis=-1)
    k0 = jnp.where(use_alt, jnp.take_along_axis(g0, alt[:, None], -1)[:, 0], k0)
    k1 = jnp.where(use_alt, jnp.take_along_axis(g1, alt[:, None], -1)[:, 0], k1)
    lo_g = jnp.where(use_alt, jnp.log(0.75), lo_g)
    hi_g = jnp.where(use_alt, 0.0, hi_g)
    found = found | use_alt

    def length_at(logf):
        e = jnp.exp(logf)[:, None]
        return arc_length(_curves_for_gain(problem, k0[:, None] * e, k1[:, None] * e))[
            :, 0
        ]

    def body(_, carry):
        lo_, hi_ = carry
        mid = 0.5 * (lo_ + hi_)
        short = length_at(mid) < target
        return jnp.where(short, mid, lo_), jnp.where(short, hi_, mid)

    lo_g, hi_g = jax.lax.fori_loop(0, _BISECT, body, (lo_g, hi_g))
    scale = jnp.exp(jnp.where(found, hi_g, 0.0))[:, None]
    final = _curves_for_gain(problem, k0[:, None] * scale, k1[:, None] * scale)
    return final, agent[:, None]


def thesis_solver():
    """``jit(vmap(thesis_swarm))`` over a leading swarm axis."""
    return jax.jit(jax.vmap(thesis_swarm, in_axes=(0, None)))
