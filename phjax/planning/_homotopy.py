"""Obstacle-aware chain starts: detours beside the obstacles a chord meets.

Every other initialisation of the solver is obstacle-unaware (screened end
gains, random offsets across the chord, Dubins paths), so all restarts can start
in the same homotopy class, e.g. a vehicle squeezed between an obstacle and its
neighbour when the free side is on the other side of the obstacle. This module
builds chain parameters whose intermediate nodes pass *beside* the obstacles
that a vehicle's straight chord conflicts with, on a side chosen per obstacle:
restarts enumerate side patterns, so they start in different homotopy classes.

For one swarm (unbatched, fixed shapes, no Python loop over vehicles):

* conflicts ``(A, O)``: obstacles within ``2 Rs`` of the chord (sampled);
* per conflict the candidate sides (``±e2`` in 2D, ``±e2, ±e3`` in 3D, ``e2``
  horizontal across the chord) with the offset each needs, from the obstacle's
  support function ``h(u) = u·c + r`` (ball) or ``u·c + Σ|u_i| h_i`` (box):
  ``h(u) - u·start + 2 Rs``; the *preferred* side is the one needing least;
* pattern ``p``: 0 all preferred; ``1 <= p <= S`` flips the ``p``-th conflict of
  the swarm (vehicle-major order, ``S`` conflicts of chained vehicles) to the
  opposite side; ``S + 1`` flips all; beyond, seeded random flips;
* the ``n - 1`` intermediate nodes are shared out among a vehicle's conflicts
  in their order along the chord (one node: beside the obstacle's centre; more:
  spread from its entry to its exit, padded by ``2 Rs``), headed along the
  chord, with derivative magnitudes the adjacent legs' lengths.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._numerics import safe_norm
from ._chain import ChainParams, angles_of_direction
from ._obstacles import enclosing_ball, problem_signed_distance
from ._problem import OBSTACLE_BOX

__all__ = ["chord_frame", "chord_conflicts", "detour_params"]


def chord_frame(problem):
    """Unit chord ``e1`` and two unit directions across it ``(A, dim)`` each
    (2D: ``e2`` the left normal, ``e3 = 0``; 3D: ``e2`` horizontal, ``e3 = e1 ×
    e2``; a vertical chord takes ``e2 = x``)."""
    chord = problem.goal - problem.start
    e1 = chord / jnp.maximum(safe_norm(chord), 1e-30)[:, None]
    if problem.start.shape[-1] == 2:
        e2 = jnp.stack([-e1[:, 1], e1[:, 0]], -1)
        return e1, e2, jnp.zeros_like(e2)
    z = jnp.zeros_like(e1[:, 0])
    h = jnp.stack([-e1[:, 1], e1[:, 0], z], -1)
    hn = safe_norm(h)
    ok = hn > 1e-6
    e2 = jnp.where(
        ok[:, None],
        h / jnp.maximum(hn, 1e-30)[:, None],
        jnp.asarray([1.0, 0.0, 0.0], e1.dtype),
    )
    e3 = jnp.cross(e1, e2)
    return e1, e2, e3


def chord_conflicts(problem, *, enclose_boxes: bool = False, samples: int = 33):
    """``(A, O)`` bool: obstacles closer than ``2 Rs`` to a vehicle's straight
    chord (sampled at ``samples`` points), for real vehicles and obstacles."""
    t = jnp.linspace(0.0, 1.0, samples, dtype=problem.start.dtype)
    pts = problem.start[:, None] + t[:, None] * (problem.goal - problem.start)[:, None]
    d = jnp.min(problem_signed_distance(pts, problem, enclose_boxes=enclose_boxes), 1)
    near = d < 2.0 * problem.safety_radius[:, None]
    return near & problem.obstacle_mask[None, :] & problem.agent_mask[:, None]


def _support(u, problem, enclose_boxes: bool):
    """Support function of every obstacle in directions ``u`` ``(A, dim)``:
    ``(A, O)`` the largest ``u·x`` over the obstacle."""
    centre = problem.obstacle_center
    radius = problem.obstacle_radius
    half = 0.5 * (problem.obstacle_hi - problem.obstacle_lo)
    box = problem.obstacle_kind == OBSTACLE_BOX
    if enclose_boxes:
        c_b, r_b = enclosing_ball(problem.obstacle_lo, problem.obstacle_hi)
        centre = jnp.where(box[:, None], c_b, centre)
        radius = jnp.where(box, r_b, radius)
        box = jnp.zeros_like(box)
    uc = jnp.einsum("ad,od->ao", u, centre)
    ext = jnp.where(box[None], jnp.einsum("ad,od->ao", jnp.abs(u), half), radius[None])
    return uc + ext


def _point_segment_distance(x, p0, p1):
    """Distance from points ``x`` ``(..., dim)`` to the segment ``p0 p1``."""
    d = p1 - p0
    t = jnp.clip(jnp.sum((x - p0) * d, -1) / jnp.maximum(jnp.sum(d * d), 1e-30), 0, 1)
    return safe_norm(x - p0 - t[..., None] * d)


def detour_params(
    problem, n_seg, k_max: int, pattern, active, seed, *, enclose_boxes=False
):
    """Chain parameters through detour nodes for one swarm (physical units).

    Args:
        problem: unbatched :class:`SwarmProblem`.
        n_seg: ``(A,)`` int, segments per vehicle (``n - 1`` detour nodes).
        k_max: static segment capacity.
        pattern: ``()`` int, the side pattern (module docstring).
        active: ``(A,)`` bool, vehicles whose conflicts count (chained ones).
        seed: ``()`` int, seed of the random patterns.
        enclose_boxes: boxes as their enclosing balls (the solver's option).

    Returns:
        ``(params, has)``: :class:`ChainParams` ``(A, ...)`` with node positions
        in metres (the solver normalises them), and ``(A,)`` bool, the active
        vehicles with at least one conflict and a node (``n >= 2``).
    """
    a, dim = problem.start.shape
    dtype = problem.start.dtype
    o = problem.obstacle_kind.shape[0]
    rs = problem.safety_radius
    conf = (
        chord_conflicts(problem, enclose_boxes=enclose_boxes) & active[:, None]
    )  # (A, O)
    e1, e2, e3 = chord_frame(problem)
    dirs = [e2, -e2] if dim == 2 else [e2, -e2, e3, -e3]
    dirs = jnp.stack(dirs, 1)  # (A, D, dim)
    nd = dirs.shape[1]
    lead = jnp.sum(dirs * problem.start[:, None], -1)  # (A, D)
    sup = jax.vmap(
        lambda u: _support(u, problem, enclose_boxes), in_axes=1, out_axes=1
    )(dirs)
    need = sup - lead[..., None] + 2.0 * rs[:, None, None]  # (A, D, O)
    need = jnp.maximum(need, 2.0 * rs[:, None, None])
    chord = safe_norm(problem.goal - problem.start)
    lead1 = jnp.sum(e1 * problem.start, -1)[:, None]
    s_hi = _support(e1, problem, enclose_boxes) - lead1
    s_lo = -_support(-e1, problem, enclose_boxes) - lead1
    s_mid = 0.5 * (s_lo + s_hi)
    # neighbour-aware preference: a side whose move across (from the chord to
    # the detour node) comes near another vehicle's chord costs half a chord
    base = (
        problem.start[:, None]
        + jnp.clip(s_mid, 0.0, chord[:, None])[..., None] * e1[:, None]
    )  # (A, O, dim)
    u = jnp.linspace(0.0, 1.0, 9, dtype=dtype)
    walk = (
        base[:, None, :, None]
        + (u[:, None] * need[..., None, None]) * dirs[:, :, None, None, :]
    )  # (A, D, O, U, dim)
    crowd = jax.vmap(lambda p0, p1: _point_segment_distance(walk, p0, p1), out_axes=-1)(
        problem.start, problem.goal
    )  # (A, D, O, U, B)
    reach = rs[:, None] + rs[None, :]  # (A, B)
    other = (
        problem.agent_mask[None, :]
        & problem.agent_mask[:, None]
        & ~jnp.eye(a, dtype=bool)
    )
    close = jnp.any(crowd < 2.0 * reach[:, None, None, None, :], axis=-2)
    blocked = jnp.sum(close & other[:, None, None, :], -1)  # (A, D, O)
    pref = jnp.argmin(need + 0.5 * chord[:, None, None] * blocked, axis=1)  # (A, O)
    opp = pref ^ 1  # the opposite direction (pairs ±u are adjacent)
    # side pattern: which conflicts leave their preferred side
    slot = jnp.cumsum(conf.reshape(-1)).reshape(a, o) - 1
    total = jnp.sum(conf)
    key = jax.random.fold_in(jax.random.PRNGKey(seed + 15485863), pattern)
    rnd = jax.random.bernoulli(key, 0.5, (a, o))
    flip = jnp.where(
        pattern <= total,
        (pattern >= 1) & (slot == pattern - 1),
        (pattern == total + 1) | rnd,
    )
    side = jnp.where(flip, opp, pref)  # (A, O)
    onehot = jax.nn.one_hot(side, nd, dtype=dtype)  # (A, O, D)
    off = jnp.sum(jnp.moveaxis(need, 1, 2) * onehot, -1)  # (A, O)
    sdir = jnp.einsum("aod,adx->aox", onehot, dirs)  # (A, O, dim)
    # along-chord extent of each obstacle, padded
    pad = 2.0 * rs[:, None]
    s_lo, s_hi = s_lo - pad, s_hi + pad
    # order of the conflicts along the chord
    smid_c = jnp.where(conf, s_mid, jnp.inf)
    idx_o = jnp.arange(o)
    before = (smid_c[:, None, :] < smid_c[:, :, None]) | (
        (smid_c[:, None, :] == smid_c[:, :, None])
        & (idx_o[None, None, :] < idx_o[None, :, None])
    )
    rank = jnp.sum(before & conf[:, None, :], -1)  # (A, O)
    count = jnp.sum(conf, -1)  # (A,)
    m = jnp.maximum(n_seg - 1, 0)  # nodes per vehicle
    j = jnp.arange(k_max - 1)
    mf = jnp.maximum(m, 1)[:, None]
    cnt = jnp.maximum(count, 1)[:, None]
    q = (j[None] * cnt) // mf  # (A, J) conflict rank of node j
    used = j[None] < m[:, None]
    same = (q[:, :, None] == q[:, None, :]) & used[:, None, :]
    n_q = jnp.sum(same, -1)  # nodes sharing the conflict
    i_q = jnp.sum(same & (j[None, None, :] < j[None, :, None]), -1)
    sel = (conf[:, None, :] & (rank[:, None, :] == q[:, :, None])).astype(dtype)
    pick = lambda x: jnp.sum(sel * x[:, None, :], -1)  # noqa: E731  (A, J)
    lo_j, hi_j, mid_j, off_j = pick(s_lo), pick(s_hi), pick(s_mid), pick(off)
    dir_j = jnp.einsum("ajo,aox->ajx", sel, sdir)
    frac = i_q.astype(dtype) / jnp.maximum(n_q - 1, 1).astype(dtype)
    s_j = jnp.where(n_q > 1, lo_j + (hi_j - lo_j) * frac, mid_j)
    s_j = jnp.clip(s_j, 0.1 * chord[:, None], 0.9 * chord[:, None])
    pos = (
        problem.start[:, None] + s_j[..., None] * e1[:, None] + off_j[..., None] * dir_j
    )  # (A, J, dim)
    # derivative magnitudes: the adjacent legs' lengths, in units of chord / n
    nodes = jnp.concatenate([problem.start[:, None], pos, problem.goal[:, None]], 1)
    last = jnp.clip(m, 0, k_max - 1)
    nodes = jnp.where(
        (jnp.arange(k_max + 1)[None, :, None] > last[:, None, None]),
        problem.goal[:, None],
        nodes,
    )
    leg = safe_norm(jnp.diff(nodes, axis=1))  # (A, K)
    unit = (chord / jnp.maximum(n_seg, 1).astype(dtype))[:, None]
    lg = lambda x: jnp.clip(jnp.log(jnp.maximum(x / unit, 1e-3)), -3.0, 2.5)  # noqa: E731
    node_mag = lg(0.5 * (leg[:, :-1] + leg[:, 1:]))  # (A, K - 1) nodes 1..K-1
    first = jnp.take_along_axis(leg, jnp.zeros((a, 1), jnp.int32), 1)
    final = jnp.take_along_axis(leg, last[:, None], 1)
    params = ChainParams(
        log_gains=jnp.concatenate([lg(first), lg(final)], -1),
        node_position=pos,
        node_angles=jnp.broadcast_to(
            angles_of_direction(e1)[:, None], (a, k_max - 1, dim - 1)
        ),
        node_log_magnitude=node_mag,
        free_angles=jnp.zeros((a, k_max, 2), dtype=dtype),
    )
    has = active & (count > 0) & (m > 0)
    return params, has
