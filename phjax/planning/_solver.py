"""The gradient solver's kernel: costs, penalty continuation, restarts, polish.

Everything here is batched natively over a leading swarm axis ``N`` (and the
restart axis ``R`` inside the optimiser): the loops (``lax.scan`` over Adam
steps, bisection and projection loops) sit *outside* the ``vmap``-ped per-swarm
functions, so each loop body is traced and batched once (vmapping a loop
re-batches its body at every level, which dominated the compile time).

Entry point: :func:`batched_solver` ``(k_max, staged)`` -> a jitted
``solve(problems, n_seg, cfg[, init]) -> (curves, segm, params)``; the result is
certified separately (:data:`batched_certify`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._numerics import safe_norm
from ._auglag import ALConfig, minimize_constrained
from ._certify import certify
from ._chain import (
    ChainParams,
    chain_params_from_curve,
    segment_mask,
    spatial_split_angles,
    traced_chain,
)
from ._config import PlanConfig
from ._costs import (
    chain_lengths,
    equal_length_residual,
    joint_curvature_jumps,
    sampled_geometry,
    separation_distances,
)
from ._homotopy import detour_params
from ._obstacles import problem_signed_distance
from ._problem import SwarmProblem
from ._project import project_equalities

__all__ = ["batched_certify", "batched_solver"]


def _vehicle_chains(params, problem, n_seg, branch=None):
    """Chains of all agents of one swarm: curves (A, K), branch (A, K)
    (``branch=None``: the minimum-energy planar branch per segment)."""
    args = (
        params,
        problem.start,
        problem.start_direction,
        problem.goal,
        problem.goal_direction,
        n_seg,
    )
    return jax.vmap(traced_chain)(*args, *(() if branch is None else (branch,)))


def _chord_scale(problem):
    """Each vehicle's length unit ``(A,)``: its chord (1 for padding). Per
    vehicle, so that a vehicle's problem does not depend on the others'."""
    chord = safe_norm(problem.goal - problem.start)
    return jnp.where(problem.agent_mask, jnp.maximum(chord, 1e-9), 1.0)


def _pair_scale(scale):
    """Length unit of a pair ``(A, A)``: the mean of the two vehicles'."""
    return 0.5 * (scale[:, None] + scale[None, :])


def _physical(params: ChainParams, problem) -> ChainParams:
    """Node positions are optimised in chord units relative to the start."""
    scale = jax.lax.stop_gradient(_chord_scale(problem))
    return dataclasses.replace(
        params,
        node_position=problem.start[:, None, :]
        + scale[:, None, None] * params.node_position,
    )


def _normalised(params: ChainParams, problem) -> ChainParams:
    scale = _chord_scale(problem)[:, None, None]
    return dataclasses.replace(
        params, node_position=(params.node_position - problem.start[:, None, :]) / scale
    )


def _vehicle_cost(energy, length, scale, cfg):
    """``w_E E_i c_i + w_L L_i / c_i`` per vehicle, ``c_i`` the vehicle's chord."""
    return cfg.energy_weight * energy * scale + cfg.length_weight * length / scale


def _vehicle_terms(params, problem, n_seg, cfg: PlanConfig, branch=None):
    """Cost terms of one swarm per vehicle: ``(cost, violation, equal-length
    penalty, curvature-jump penalty)``, each ``(A,)`` (0 for padding); the
    violation sums the inequality penalties (curvature, torsion, clearance and
    half of each separation pair's)."""
    curves, branch = _vehicle_chains(_physical(params, problem), problem, n_seg, branch)
    dtype = curves.dtype
    k_max = params.free_angles.shape[-2]
    agent = problem.agent_mask
    segm = segment_mask(n_seg, k_max) & agent[:, None]
    scale = jax.lax.stop_gradient(_chord_scale(problem))
    x, w = np.polynomial.legendre.leggauss(cfg.num_samples)
    t = jnp.asarray(np.concatenate([[0.0], 0.5 * (x + 1.0), [1.0]]), dtype=dtype)
    w = jnp.asarray(np.concatenate([[0.0], 0.5 * w, [0.0]]), dtype=dtype)
    pts, kappa, tau, dens = sampled_geometry(curves, t)  # (A, K, M[, dim])
    energy = jnp.sum(jnp.where(segm, jnp.sum(dens * w, -1), 0.0), -1)
    _, length = chain_lengths(curves, segm)
    kscale = 1.0 - cfg.curvature_slack
    m = t.shape[0]
    kx = jax.nn.relu(kappa / (problem.max_curvature * kscale)[:, None, None] - 1.0)
    ck = jnp.sum(jnp.where(segm[..., None], kx**2, 0.0), axis=(-1, -2)) / m
    if problem.start.shape[-1] == 3:
        tx = jax.nn.relu(
            jnp.abs(tau) / (problem.max_torsion * kscale)[:, None, None] - 1.0
        )
        tk = jnp.sum(jnp.where(segm[..., None], tx**2 / (1 + tx), 0.0), (-1, -2)) / m
    else:
        tk = jnp.zeros_like(ck)
    d_obs = problem_signed_distance(pts, problem, enclose_boxes=cfg.enclose_boxes)
    clr = jnp.min(d_obs, axis=-1) - problem.safety_radius[:, None, None]
    clr = jnp.where(segm[..., None], clr, jnp.inf)
    pc = jnp.where(
        jnp.isfinite(clr),
        jax.nn.relu(cfg.clearance_slack - clr) / scale[:, None, None],
        0.0,
    )
    pen_clear = jnp.sum(pc**2, axis=(-1, -2))
    flight = jnp.where(agent, length / problem.speed, 0.0)
    t_end = jax.lax.stop_gradient(jnp.max(flight))
    times = jnp.linspace(0.0, 1.0, cfg.num_time_samples * k_max, dtype=dtype) * t_end
    dist, req = separation_distances(curves, segm, problem, times)
    ps = jnp.where(
        jnp.isfinite(dist),
        jax.nn.relu(req[..., None] + cfg.separation_slack - dist)
        / _pair_scale(scale)[..., None],
        0.0,
    )
    pen_sep = 0.5 * jnp.sum(ps**2, axis=(-1, -2))
    # curvature continuity (G²) at the joints of chains, relative to κmax
    jumps = joint_curvature_jumps(curves, segm) / problem.max_curvature[:, None, None]
    pen_g2 = cfg.continuity_weight * jnp.sum(jumps**2, axis=(-1, -2))
    resid = equal_length_residual(length, problem.speed, agent)
    pen_eq = jnp.where(problem.equal_length, (resid / scale) ** 2, 0.0)
    per = _vehicle_cost(energy, length, scale, cfg)
    viol = ck + tk + pen_clear + pen_sep
    # the joints' curvature continuity is an equality, like equal arrival: the
    # final projection removes small residuals, so it is returned (and ranked)
    # apart from the inequalities
    return tuple(jnp.where(agent, x, 0.0) for x in (per, viol, pen_eq, pen_g2))


def _terms(params, problem, n_seg, cfg: PlanConfig, branch=None):
    """:func:`_vehicle_terms` summed over the swarm: four ``()`` terms."""
    return tuple(
        jnp.sum(x) for x in _vehicle_terms(params, problem, n_seg, cfg, branch)
    )


def _rank_score(cost, viol, pen_eq, pen_g2):
    """Restart ranking (lower is better): hard constraints first (sampled),
    then the equal-arrival residual (the polish removes small ones), then cost.
    A residual beyond ~3% of the chord, or a joint's curvature jump beyond ~1%
    of κmax, counts as a violation (too big to polish or project)."""
    hard = viol + jax.nn.relu(pen_eq - 1e-3) + jax.nn.relu(pen_g2 - 1e-4)
    score = cost + 1e3 * pen_eq + jnp.where(hard < 1e-9, 0.0, 1e6 * (1.0 + hard))
    return jnp.where(jnp.isfinite(score), score, jnp.inf)


def _independent(params, problems, n_seg, branch):
    """``(N, A)`` bool: vehicles that cannot interact with any other — not
    coupled by equal arrival, and the union over restarts of their control
    polygons' bounding boxes (which contain the curves) stays farther than the
    sum of safety radii from every other vehicle's."""

    def boxes(p, q, k, b):
        curves, _ = _vehicle_chains(_physical(p, q), q, k, b)
        k_max = p.free_angles.shape[-2]
        on = segment_mask(k, k_max)[:, :, None, None]
        cp = curves.control_points  # (A, K, 6, dim)
        lo = jnp.min(jnp.where(on, cp, jnp.inf), axis=(1, 2))
        hi = jnp.max(jnp.where(on, cp, -jnp.inf), axis=(1, 2))
        return lo, hi

    lo, hi = jax.vmap(jax.vmap(boxes, (0, None, None, 0)))(
        params, problems, n_seg, branch
    )  # (N, R, A, dim)
    lo, hi = jnp.min(lo, axis=1), jnp.max(hi, axis=1)
    rs = problems.safety_radius
    gap = jnp.maximum(lo[:, :, None] - hi[:, None, :], lo[:, None, :] - hi[:, :, None])
    apart = jnp.max(gap, axis=-1) > rs[:, :, None] + rs[:, None, :]  # (N, A, A)
    agent = problems.agent_mask
    pair = agent[:, :, None] & agent[:, None, :]
    eye = jnp.eye(agent.shape[-1], dtype=bool)
    alone = jnp.all(apart | ~pair | eye, axis=-1)
    coupled = problems.equal_length[:, None] & (jnp.sum(agent, -1) > 1)[:, None]
    return alone & ~coupled & agent


def _loss(params, problem, n_seg, cfg, weight, branch):
    cost, viol, pen_eq, pen_g2 = _terms(params, problem, n_seg, cfg, branch)
    # the joints' curvature-jump penalty ramps in with the continuation (from
    # (start/end)^3 of the others' weight to all of it): matching curvatures
    # early locks a chain into its initial shape before it is short and
    # feasible; the final projection removes what is left
    ramp = (weight / cfg.penalty_end) ** 3
    return cost + weight * (viol + pen_eq + ramp * pen_g2), (cost, viol, pen_eq, pen_g2)


def _clip_params(p: ChainParams) -> ChainParams:
    return dataclasses.replace(
        p,
        log_gains=jnp.clip(p.log_gains, -3.0, 2.5),
        node_log_magnitude=jnp.clip(p.node_log_magnitude, -3.0, 2.5),
    )


def _flatten_restarts(params, problems, n_seg):
    """``(N, R, ...)`` params and ``(N, ...)`` problems -> one ``N R`` batch axis
    (one vmap level instead of two: each level re-traces everything beneath)."""
    nr = params.log_gains.shape[:2]
    flat = jax.tree_util.tree_map(
        lambda x: x.reshape((nr[0] * nr[1],) + x.shape[2:]), params
    )
    rep = jax.tree_util.tree_map(
        lambda x: jnp.repeat(x, nr[1], axis=0), (problems, n_seg)
    )
    return flat, rep[0], rep[1], nr


def _optimise(params, problems, n_seg, cfg: PlanConfig, lr_scale=None):
    """Adam with geometric penalty continuation over a batch of swarms.

    Args:
        params: :class:`ChainParams` with leading axes ``(N, R)`` (swarm, restart).
        problems: batched :class:`SwarmProblem` ``(N, ...)``; n_seg: ``(N, A)``.
        lr_scale: optional ``(N, R)`` factor on each restart's step size.

    Returns:
        ``(params, (cost, violation, equal-length penalty), branch)``: the final
        iterates, the cost terms at the last step ``(N, R)`` each (for ranking
        restarts) and the planar branches of the last phase ``(N, R, A, K)``.
    """
    sched = optax.cosine_decay_schedule(cfg.learning_rate, cfg.num_steps, alpha=0.05)
    opt = optax.adam(sched)  # elementwise: one optimiser for the whole batch
    n = cfg.num_steps
    dtype = cfg.learning_rate.dtype
    frac = jnp.arange(n, dtype=dtype) / max(n - 1, 1)
    weights = cfg.penalty_start * (cfg.penalty_end / cfg.penalty_start) ** frac
    grad1 = jax.grad(_loss, has_aux=True)
    params, problems, n_seg, nr = _flatten_restarts(params, problems, n_seg)
    scale = None if lr_scale is None else lr_scale.reshape(-1).astype(dtype)
    state = opt.init(params)
    grad = jax.vmap(lambda p, q, k, w, b: grad1(p, q, k, cfg, w, b), (0, 0, 0, None, 0))
    chains = jax.vmap(lambda p, q, k: _vehicle_chains(_physical(p, q), q, k)[1])
    # the planar branch is the minimum-energy one at the start of each quarter
    # of the run (frozen in between: no discontinuous switches inside a phase)
    quarters = 4
    per = -(-n // quarters)
    weights = jnp.pad(weights, (0, per * quarters - n), mode="edge").reshape(
        quarters, per
    )
    zero = jnp.zeros(nr[0] * nr[1], dtype=dtype)

    def phase(carry, ws):
        p, s, _, _ = carry
        branch = chains(p, problems, n_seg)
        (p, s, terms), _ = jax.lax.scan(
            lambda c, w: step(c, w, branch), (p, s, (zero,) * 4), ws
        )
        return (p, s, terms, branch), None

    def step(carry, w, branch):
        p, s, _ = carry
        g, terms = grad(p, problems, n_seg, w, branch)
        g = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, s = opt.update(g, s, p)
        if scale is not None:  # Adam's step is linear in the learning rate
            upd = jax.tree_util.tree_map(
                lambda u: u * scale.reshape((-1,) + (1,) * (u.ndim - 1)), upd
            )
        p = _clip_params(optax.apply_updates(p, upd))
        return (p, s, terms), None

    branch0 = chains(params, problems, n_seg)
    init = (params, state, (zero,) * 4, branch0)
    (params, _, terms, branch), _ = jax.lax.scan(phase, init, weights)
    params, terms, branch = jax.tree_util.tree_map(
        lambda x: x.reshape(nr + x.shape[1:]), (params, terms, branch)
    )
    return params, terms, branch


def _shift_magnitudes(p: ChainParams, c) -> ChainParams:
    return dataclasses.replace(
        p,
        log_gains=p.log_gains + c[:, None],
        node_log_magnitude=p.node_log_magnitude + c[:, None],
    )


def _polish_lengths(params, problems, n_seg, branch, cfg: PlanConfig):
    """Equalise flight times exactly (batch ``(N, A, ...)``): per vehicle, a
    common shift ``c >= 0`` of all its log magnitudes with ``L_i(c) = V_i T*``
    (``T*`` the latest arrival): the first ``c`` of a grid on ``[0, 0.8]``
    reaching the target, then bisection (branch fixed; shorter paths only grow,
    by small shifts). Vehicles that cannot reach the target keep ``c = 0`` (the
    certificate then reports it)."""
    k_max = params.free_angles.shape[-2]

    def lengths_one(p, q, k, b, c):
        curves, _ = _vehicle_chains(_physical(_shift_magnitudes(p, c), q), q, k, b)
        segm = segment_mask(k, k_max) & q.agent_mask[:, None]
        return chain_lengths(curves, segm)[1]

    lengths = jax.vmap(lengths_one)
    agent = problems.agent_mask
    speed = problems.speed
    dtype = speed.dtype
    l0 = lengths(params, problems, n_seg, branch, jnp.zeros_like(speed))
    flight = jnp.where(agent, l0 / speed, -jnp.inf)
    target = speed * jnp.max(flight, axis=-1, keepdims=True)
    grid = jnp.linspace(0.0, 0.8, 17, dtype=dtype)
    lg = jax.vmap(
        lambda c: lengths(params, problems, n_seg, branch, jnp.full_like(speed, c))
    )(grid)  # (G, N, A)
    reach = lg >= target[None]
    j = jnp.argmax(reach, axis=0)  # first index reaching (0 if none or already)
    found = jnp.any(reach, axis=0) & (j > 0) & agent & problems.equal_length[:, None]
    lo = jnp.where(found, grid[jnp.maximum(j - 1, 0)], 0.0)
    hi = jnp.where(found, grid[j], 0.0)

    def body(_, carry):
        lo_, hi_ = carry
        mid = 0.5 * (lo_ + hi_)
        short = lengths(params, problems, n_seg, branch, mid) < target
        return jnp.where(short, mid, lo_), jnp.where(short, hi_, mid)

    lo, hi = jax.lax.fori_loop(0, 4 * cfg.polish_steps, body, (lo, hi))
    c = jnp.where(found, hi, 0.0)
    return jax.vmap(_shift_magnitudes)(params, c)


def _screen_candidates(problem, cfg: PlanConfig):
    """Per-vehicle grid screening of single segments (forward only).

    Every vehicle tries a log grid of (start, goal) gains (and, in 3D, a grid of
    free angles); each candidate is scored by its own constraints on a few
    samples (curvature/torsion excess, clearance) and its length and energy.

    Returns:
        ``(log_gains (A, G, 2), angles (A, G, 2), order (A, G))``: the
        candidates and their ranking, best first.
    """
    from .. import PHQuintic
    from ._chain import (
        min_energy_branch,
        planar_preimage,
        spatial_chain_preimage,
        spatial_direction_roots,
    )

    a, dim = problem.start.shape
    dtype = problem.start.dtype
    ng = 7 if dim == 2 else 5
    g = jnp.linspace(jnp.log(0.35), jnp.log(3.5), ng, dtype=dtype)
    g0, g1 = jnp.meshgrid(g, g, indexing="ij")
    lg = jnp.stack([g0.ravel(), g1.ravel()], -1)  # (Gg, 2)
    if dim == 3:
        na = 6
        ang1 = jnp.linspace(-jnp.pi, jnp.pi, na, endpoint=False, dtype=dtype)
        d1, d2 = jnp.meshgrid(ang1, ang1, indexing="ij")
        ang = jnp.stack([d1.ravel(), d2.ravel()], -1)  # (Ga, 2)
        lg = jnp.repeat(lg, ang.shape[0], axis=0)
        ang = jnp.tile(ang, (ng * ng, 1))
    else:
        ang = jnp.zeros_like(lg)
    ncand = lg.shape[0]
    chord = safe_norm(problem.goal - problem.start)  # (A,)
    p0 = jnp.broadcast_to(problem.start[:, None], (a, ncand, dim))
    p1 = jnp.broadcast_to(problem.goal[:, None], (a, ncand, dim))
    d0 = (chord[:, None, None] * jnp.exp(lg[None, :, :1])) * problem.start_direction[
        :, None
    ]
    dd = (chord[:, None, None] * jnp.exp(lg[None, :, 1:])) * problem.goal_direction[
        :, None
    ]
    if dim == 2:
        br = min_energy_branch(p0, d0, p1, dd, nodes=16)
        s2 = jnp.where(br < 2, 1.0, -1.0).astype(dtype)
        s1 = jnp.where(br % 2 == 0, 1.0, -1.0).astype(dtype)
        curves = PHQuintic.from_preimage(p0, planar_preimage(p0, d0, p1, dd, s1, s2))
    else:
        # the chain's convention (the stage-1 chain rebuilds these angles)
        angb = jnp.broadcast_to(ang[None], (a, ncand, 2))
        roots = tuple(
            jnp.broadcast_to(spatial_direction_roots(u)[:, None], (a, ncand, 4))
            for u in (problem.start_direction, problem.goal_direction)
        )
        pre = spatial_chain_preimage(p0, d0, p1, dd, angb[..., 0], angb[..., 1], roots)
        curves = PHQuintic.from_preimage(p0, pre)
    x, w = np.polynomial.legendre.leggauss(16)
    t = jnp.asarray(np.concatenate([[0.0], 0.5 * (x + 1.0), [1.0]]), dtype=dtype)
    w = jnp.asarray(np.concatenate([[0.0], 0.5 * w, [0.0]]), dtype=dtype)
    pts, kappa, tau, dens = sampled_geometry(curves, t)
    energy = jnp.sum(dens * w, -1)
    from .. import arc_length

    length = arc_length(curves)
    kx = jnp.max(kappa, -1) / (problem.max_curvature[:, None] * 0.97) - 1.0
    v = jax.nn.relu(kx)
    if dim == 3:
        tx = jnp.max(jnp.abs(tau), -1) / (problem.max_torsion[:, None] * 0.97) - 1.0
        v = v + jax.nn.relu(tx)
    d_obs = problem_signed_distance(pts, problem, enclose_boxes=cfg.enclose_boxes)
    clr = jnp.min(d_obs, axis=(-1, -2)) - problem.safety_radius[:, None]
    v = v + jax.nn.relu(cfg.clearance_slack + 0.2 - clr) / chord[:, None]
    score = (
        length / chord[:, None] + cfg.energy_weight * energy * chord[:, None] + 1e3 * v
    )
    score = jnp.where(jnp.isfinite(score), score, jnp.inf)
    order = jnp.argsort(score, axis=-1)
    return (
        jnp.broadcast_to(lg, (a, ncand, 2)),
        jnp.broadcast_to(ang, (a, ncand, 2)),
        order,
    )


def _initial_params(problem, k_max: int, cfg: PlanConfig, restart: jax.Array, screen):
    """Single-segment initial parameters for one restart: each vehicle's
    ``restart``-th best screened candidate (plus seeded noise beyond the grid)."""
    a, dim = problem.start.shape
    dtype = problem.start.dtype
    lg, ang, order = screen
    ncand = order.shape[-1]
    rank = restart % ncand
    pick = order[:, rank]  # (A,)
    base = jnp.take_along_axis(lg, pick[:, None, None], axis=1)[:, 0]
    ang0 = jnp.take_along_axis(ang, pick[:, None, None], axis=1)[:, 0]
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), restart)
    k1, k2 = jax.random.split(key)
    noisy = restart >= ncand
    base = base + jnp.where(noisy, cfg.init_spread, 0.0) * jax.random.normal(
        k1, base.shape, dtype
    )
    ang0 = ang0 + jnp.where(noisy, 0.3, 0.0) * jax.random.normal(k2, ang0.shape, dtype)
    free = jnp.broadcast_to(ang0[:, None, :], (a, k_max, 2))
    return ChainParams(
        log_gains=base,
        node_position=jnp.zeros((a, k_max - 1, dim), dtype=dtype),
        node_angles=jnp.zeros((a, k_max - 1, dim - 1), dtype=dtype),
        node_log_magnitude=jnp.zeros((a, k_max - 1), dtype=dtype),
        free_angles=free,
    )


def _split_params(curves1, params1, problem, n_seg, k_max, cfg, restart):
    """Chain parameters (capacity ``k_max``) splitting single-segment solutions."""
    a, dim = problem.start.shape
    dtype = problem.start.dtype
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 7919), restart)
    # restart offsets perpendicular to the chord, in a frame built from the data
    chord = problem.goal - problem.start
    length = safe_norm(chord)[:, None]
    e1 = chord / jnp.maximum(length, 1e-30)
    if dim == 2:
        perp = jnp.stack([-e1[:, 1], e1[:, 0]], axis=-1)[:, None, :]
        z = jax.random.normal(key, (a, k_max - 1, 1), dtype=dtype)
        off = z * perp
    else:
        ref = (
            problem.start_direction
            - jnp.sum(problem.start_direction * e1, -1)[:, None] * e1
        )
        alt = jnp.stack([-e1[:, 1], e1[:, 0], jnp.zeros_like(e1[:, 0])], -1)
        ok = safe_norm(ref) > 1e-6
        ref = jnp.where(
            ok[:, None],
            ref,
            alt
            + jnp.where(
                (safe_norm(alt) > 1e-6)[:, None],
                0.0,
                jnp.asarray([0.0, 0.0, 1.0], dtype),
            ),
        )
        e2 = ref / jnp.maximum(safe_norm(ref), 1e-30)[:, None]
        e3 = jnp.cross(e1, e2)
        z = jax.random.normal(key, (a, k_max - 1, 2), dtype=dtype)
        off = z[..., :1] * e2[:, None] + z[..., 1:] * e3[:, None]
    scale = jnp.where(restart == 0, 0.0, 0.15) * length[:, None]
    off = off * scale

    def one(curve, start, goal, sdir, gdir, lg, n, o):
        p = chain_params_from_curve(curve, start, goal, lg, n, k_max, o)
        if dim == 2:
            return p
        # the sub-curves' own free angles: restart 0 starts on the segment
        free = spatial_split_angles(curve, p, sdir, gdir, n)
        return dataclasses.replace(p, free_angles=free)

    p = jax.vmap(one)(
        curves1,
        problem.start,
        problem.goal,
        problem.start_direction,
        problem.goal_direction,
        params1.log_gains,
        n_seg,
        off,
    )
    return _normalised(p, problem)


def _dubins_params(problem, n_seg, k_max: int, restart, cfg: PlanConfig):
    """Planar chain parameters along each vehicle's Dubins path (stage 2).

    The intermediate nodes are the poses at arc lengths ``L j / n`` of the
    shortest Dubins path for a turning radius a little wider than ``1 / κmax``
    (the PH chain must also be curvature-continuous): ``1.1``, ``1.25`` and
    ``1.4 / κmax`` for restarts 0, 2 and 4 (then repeating, with seeded offsets
    across the path from restart 6), with node and end derivative magnitudes
    ``L / n`` (one piece's length), so each segment starts as an interpolant of
    one ``n``-th of the Dubins path: the right topology for length minimisation.
    """
    from ._dubins import _sample_one, _shortest_one

    a, dim = problem.start.shape
    dtype = problem.start.dtype
    widen = 1.1 + 0.15 * ((restart // 2) % 3)  # restarts 0, 2, 4: 1.1, 1.25, 1.4
    rho = widen / problem.max_curvature
    head0 = jnp.arctan2(problem.start_direction[:, 1], problem.start_direction[:, 0])
    head1 = jnp.arctan2(problem.goal_direction[:, 1], problem.goal_direction[:, 0])
    st = jnp.concatenate([problem.start, head0[:, None]], -1)
    gl = jnp.concatenate([problem.goal, head1[:, None]], -1)

    def one(st_, gl_, r_, n_):
        seg, word = _shortest_one(st_, gl_, r_)
        total = jnp.sum(seg)
        frac = jnp.arange(1, k_max, dtype=dtype) / jnp.maximum(n_, 1).astype(dtype)
        poses = _sample_one(st_, seg, word, r_, total * jnp.clip(frac, 0.0, 1.0))
        return poses, total

    poses, total = jax.vmap(one)(st, gl, rho, n_seg)
    chord = jnp.maximum(safe_norm(problem.goal - problem.start), 1e-9)
    lg = jnp.log(jnp.clip(total / chord, 1e-3, 10.0))
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 104729), restart)
    normal = jnp.stack([-jnp.sin(poses[..., 2]), jnp.cos(poses[..., 2])], -1)
    z = jax.random.normal(key, poses.shape[:-1] + (1,), dtype=dtype)
    # restarts from 6 get offsets across the path; the others a tiny one that
    # breaks the symmetry of straight paths (whose length has zero gradient
    # across them: a straight vehicle could not lengthen to equal arrival)
    off = jnp.where(restart >= 6, 0.1, 1e-3) * chord[:, None, None] * z * normal
    p = ChainParams(
        log_gains=jnp.stack([lg, lg], -1),
        node_position=poses[..., :2] + off,
        node_angles=poses[..., 2:3],
        node_log_magnitude=jnp.broadcast_to(lg[:, None], (a, k_max - 1)),
        free_angles=jnp.zeros((a, k_max, 2), dtype=dtype),
    )
    return _normalised(p, problem)


def _stage2_params(curves1, params1, problem, n_seg, k_max, cfg, restart):
    """Stage-2 initial parameters: at even restarts from 2, chained vehicles
    whose chord conflicts with obstacles start on a detour beside them (side
    pattern ``restart // 2 - 1``, :mod:`._homotopy`: the restarts start in
    different homotopy classes); at the other even restarts the chained
    vehicles of planar swarms start on their Dubins path; odd restarts (and
    single-segment vehicles, and 3D apart from the detours) split the
    single-segment solution (restart 0 exactly)."""
    split = _split_params(curves1, params1, problem, n_seg, k_max, cfg, restart)
    even = restart % 2 == 0

    def pick(use, x, y):
        return jax.tree_util.tree_map(
            lambda u, v: jnp.where(use.reshape(use.shape + (1,) * (u.ndim - 1)), u, v),
            x,
            y,
        )

    out = split
    if problem.start.shape[-1] == 2:
        dub = _dubins_params(problem, n_seg, k_max, restart, cfg)
        out = pick((n_seg > 1) & even, dub, split)
    det, has = detour_params(
        problem,
        n_seg,
        k_max,
        restart // 2 - 1,
        n_seg > 1,
        cfg.seed,
        enclose_boxes=cfg.enclose_boxes,
    )
    return pick(has & even & (restart >= 2), _normalised(det, problem), out)


def _constraints(params, problem, n_seg, cfg: PlanConfig, branch, t_extra=None):
    """Objective and constraint arrays of one swarm for the constrained solve.

    Returns:
        ``(cost (), g (n_g,), h (n_h,))``: the solver's cost; inequalities
        ``g <= 0`` per sample (curvature and torsion excess over the bounds
        tightened by ``refine_curvature_slack``, clearance and separation short
        of the required distance plus ``refine_*_slack``, relative to the chord
        scale) and equalities ``h = 0`` (equal arrival, curvature jumps at the
        joints). Masked entries are constant (``-1`` or ``0``). ``t_extra``
        ``(A, K, E)``: more parameters per segment where curvature and torsion
        are bounded too (near their exact maximisers: torsion spikes between
        uniform samples).
    """
    curves, _ = _vehicle_chains(_physical(params, problem), problem, n_seg, branch)
    dtype = curves.dtype
    k_max = params.free_angles.shape[-2]
    agent = problem.agent_mask
    segm = segment_mask(n_seg, k_max) & agent[:, None]
    scale = jax.lax.stop_gradient(_chord_scale(problem))
    m = cfg.refine_samples
    x, w = np.polynomial.legendre.leggauss(cfg.energy_nodes)
    tq = jnp.asarray(np.concatenate([np.linspace(0.0, 1.0, m), 0.5 * (x + 1.0)]), dtype)
    wq = jnp.asarray(np.concatenate([np.zeros(m), 0.5 * w]), dtype)
    pts, kappa, tau, dens = sampled_geometry(curves, tq)
    energy = jnp.sum(jnp.where(segm, jnp.sum(dens * wq, -1), 0.0), -1)
    _, length = chain_lengths(curves, segm)
    pts, kappa, tau = pts[..., :m, :], kappa[..., :m], tau[..., :m]
    on = segm[..., None]
    if t_extra is not None:
        _, k_e, tau_e, _ = sampled_geometry(curves, t_extra)
        kappa = jnp.concatenate([kappa, k_e], -1)
        tau = jnp.concatenate([tau, tau_e], -1)
    kscale = 1.0 - cfg.refine_curvature_slack
    gk = kappa / (problem.max_curvature * kscale)[:, None, None] - 1.0
    parts = [jnp.where(on, gk, -1.0).reshape(-1)]
    if problem.start.shape[-1] == 3:
        gt = jnp.abs(tau) / (problem.max_torsion * kscale)[:, None, None] - 1.0
        parts.append(jnp.where(on, gt, -1.0).reshape(-1))
    d_obs = problem_signed_distance(pts, problem, enclose_boxes=cfg.enclose_boxes)
    clr = jnp.min(d_obs, axis=-1) - problem.safety_radius[:, None, None]
    gc = (cfg.refine_clearance_slack - clr) / scale[:, None, None]
    parts.append(jnp.where(on & jnp.isfinite(clr), gc, -1.0).reshape(-1))
    a = agent.shape[0]
    if a > 1:
        flight = jnp.where(agent, length / problem.speed, 0.0)
        times = jnp.linspace(0.0, 1.0, cfg.refine_samples, dtype=dtype) * jnp.max(
            flight
        )
        dist, req = separation_distances(curves, segm, problem, times)
        iu = np.triu_indices(a, 1)
        d_p, r_p = dist[iu], req[iu]
        gs = (r_p[:, None] + cfg.refine_separation_slack - d_p) / _pair_scale(scale)[
            iu
        ][:, None]
        parts.append(jnp.where(jnp.isfinite(d_p), gs, -1.0).reshape(-1))
    g = jnp.concatenate(parts)
    resid = equal_length_residual(length, problem.speed, agent)
    h_eq = jnp.where(problem.equal_length, resid / scale, 0.0)
    jumps = joint_curvature_jumps(curves, segm) / problem.max_curvature[:, None, None]
    h = jnp.concatenate([h_eq, jumps.reshape(-1)]) if k_max > 1 else h_eq
    cost = jnp.sum(jnp.where(agent, _vehicle_cost(energy, length, scale, cfg), 0.0))
    return cost, g, h


def _maximiser_samples(params, problem, n_seg, branch):
    """``(A, K, E)`` parameters around each segment's exact maximisers of
    ``|κ|`` (and ``|τ|`` in 3D) at ``params``: ``t* + {0, ±0.005, ±0.02}``."""
    from .. import max_curvature, max_torsion

    curves, _ = _vehicle_chains(_physical(params, problem), problem, n_seg, branch)
    _, tk = max_curvature(curves, return_param=True)
    stars = [tk]
    if problem.start.shape[-1] == 3:
        stars.append(max_torsion(curves, return_param=True)[1])
    offs = jnp.asarray([0.0, -0.005, 0.005, -0.02, 0.02], dtype=tk.dtype)
    t = jnp.concatenate([ts[..., None] + offs for ts in stars], -1)
    return jnp.clip(t, 0.0, 1.0)


#: the constrained solve's largest penalty in float32 (float64: ALConfig's
#: 1e9). Grown further, the merit function's rounding outgrows the line
#: search's Armijo decrease (thesis-2d: a value of 119 rose by 1.7e-3 along the
#: steepest descent at a step of 1.7e-6), the L-BFGS solves stop after a few
#: iterations, and level 0 ended 7 % over a curvature bound; with 1e3 it
#: certifies (1e4 still left a pair 0.13 m short)
F32_PENALTY_MAX = 1e3


def _refine(params, problems, n_seg, branch, cfg: PlanConfig):
    """Constrained solve (augmented Lagrangian, L-BFGS inside) from the penalty
    solver's iterate, per swarm ``(N, A, ...)``: drives every sampled violation
    of the tightened constraints below ``refine_tolerance``; each swarm stops at
    its own tolerance (in float32 with the penalty capped at
    :data:`F32_PENALTY_MAX`). Returns the parameters and the final violation
    ``(N,)``."""
    dtype = jax.tree_util.tree_leaves(params)[0].dtype
    low = {"penalty_max": F32_PENALTY_MAX} if jnp.finfo(dtype).bits < 64 else {}
    al = ALConfig(
        outer_steps=cfg.refine_outer_steps,
        inner_steps=cfg.refine_inner_steps,
        tolerance=cfg.refine_tolerance,
        **low,
    )

    def one(p, q, k, b):
        t_extra = jax.lax.stop_gradient(_maximiser_samples(p, q, k, b))

        def fgh(x):
            return _constraints(x, q, k, cfg, b, t_extra)

        r = minimize_constrained(fgh, p, config=al, has_constraints=True)
        # keep the start where the solve made it worse (never a NaN iterate)
        v0 = r.initial_violation
        better = jnp.isfinite(r.max_violation) & (
            (r.max_violation <= v0) | (r.max_violation <= cfg.refine_tolerance)
        )
        out = jax.tree_util.tree_map(lambda x, y: jnp.where(better, x, y), r.x, p)
        return out, jnp.where(better, r.max_violation, v0), r.iterations

    return jax.vmap(one)(params, problems, n_seg, branch)


def _solve(
    problems: SwarmProblem, n_seg, cfg: PlanConfig, k_max: int, init=None, chain=None
):
    """Solve a batch of swarms (all restarts), refine, polish and project.

    Both stages share this one compiled function when ``init`` is given: stage 1
    calls it with ``chain`` all False (single-segment starts from the screened
    candidates; ``n_seg`` ones), stage 2 with ``chain`` True for the swarms whose
    vehicles are re-planned as chains from the stage-1 solutions ``init``.

    Args:
        problems: batched :class:`SwarmProblem` ``(N, ...)``; n_seg: ``(N, A)``.
        init: optional ``(curves1 (N, A), params1 (N, A, ...))`` single-segment
            solutions to split into chains (stage 2).
        chain: ``(N,)`` bool, which swarms start from ``init`` (with ``init``).

    Returns:
        ``(curves (N, A, K), segm (N, A, K), params (N, A, ...))``.
    """
    restarts = jnp.arange(cfg.num_restarts)
    screen = jax.vmap(lambda q: _screen_candidates(q, cfg))(problems)

    def fresh(q, sc):
        return jax.vmap(lambda r: _initial_params(q, k_max, cfg, r, sc))(restarts)

    p0 = jax.vmap(fresh)(problems, screen)
    lr_scale = None
    if init is not None:

        def split(q, k, c1, p1):
            return jax.vmap(lambda r: _stage2_params(c1, p1, q, k, k_max, cfg, r))(
                restarts
            )

        p2 = jax.vmap(split)(problems, n_seg, init[0], init[1])
        p0 = jax.tree_util.tree_map(
            lambda a, b: jnp.where(chain.reshape((-1,) + (1,) * (a.ndim - 1)), b, a),
            p0,
            p2,
        )
        if problems.start.shape[-1] == 2:
            # the Dubins-initialised chain restarts (even) take the chain
            # stage's smaller steps: they start near the optimum's topology; the
            # split ones keep the stage-1 step size (obstacle swarms need the
            # larger moves)
            dub = (restarts % 2 == 0)[None, :] & chain[:, None]
            ratio = cfg.chain_learning_rate / cfg.learning_rate
            lr_scale = 1.0 + dub.astype(problems.start.dtype) * (ratio - 1.0)
    params, _, branch = _optimise(p0, problems, n_seg, cfg, lr_scale)
    # restart selection: per swarm, except for vehicles that cannot interact
    # with any other (their own best restart: a vehicle's plan does not depend
    # on unrelated vehicles sharing its scenario)
    veh = jax.vmap(
        jax.vmap(lambda p, q, k, b: _vehicle_terms(p, q, k, cfg, b), (0, None, None, 0))
    )(params, problems, n_seg, branch)  # 4 x (N, R, A)
    swarm_score = _rank_score(*(jnp.sum(x, -1) for x in veh))  # (N, R)
    own_score = _rank_score(*veh)  # (N, R, A)
    best = jnp.argmin(swarm_score, axis=1)  # (N,)
    own = jnp.argmin(own_score, axis=1)  # (N, A)
    alone = _independent(params, problems, n_seg, branch)
    rows = jnp.arange(own.shape[0])[:, None]
    cols = jnp.arange(own.shape[1])[None, :]

    def take(pick):
        return (
            jax.tree_util.tree_map(lambda x: x[rows, pick, cols], params),
            branch[rows, pick, cols],
        )

    first = take(jnp.where(alone, own, best[:, None]))  # (N, A)
    if cfg.refine_outer_steps > 0 and cfg.num_restarts > 1:
        # the constrained solve also refines a second candidate, the best
        # restart of the other initialisation family (even restarts from 2:
        # the detours / widened Dubins paths; the rest): the best-ranked
        # iterate of the penalty stage can sit in a homotopy class with no
        # feasible point nearby (e.g. squeezed between an obstacle and a
        # neighbour); the second is kept where the first misses the tolerance
        # and the second violates less
        fam = (restarts % 2 == 0) & (restarts >= 2)  # (R,)
        s2 = jnp.where(fam[None, :] != fam[best][:, None], swarm_score, jnp.inf)
        o2 = jnp.where(fam[None, :, None] != fam[own][:, None, :], own_score, jnp.inf)
        second = take(
            jnp.where(alone, jnp.argmin(o2, axis=1), jnp.argmin(s2, axis=1)[:, None])
        )
        both = jax.tree_util.tree_map(
            lambda x, y: jnp.concatenate([x, y], 0), first, second
        )
        q2, k2 = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, x], 0), (problems, n_seg)
        )
        out, viol, _ = _refine(both[0], q2, k2, both[1], cfg)
        n = own.shape[0]
        viol = jnp.nan_to_num(viol, nan=jnp.inf).reshape(2, n)
        use2 = (viol[0] > cfg.refine_tolerance) & (viol[1] < viol[0])  # (N,)
        params, branch = jax.tree_util.tree_map(
            lambda x: jnp.where(use2.reshape((n,) + (1,) * (x.ndim - 1)), x[n:], x[:n]),
            (out, both[1]),
        )
    elif cfg.refine_outer_steps > 0:
        params, branch = first
        params, _, _ = _refine(params, problems, n_seg, branch, cfg)
    else:
        params, branch = first
    params = _polish_lengths(params, problems, n_seg, branch, cfg)
    if k_max > 1:  # single segments have no joints; the polish equalised lengths
        scale = jax.lax.stop_gradient(jax.vmap(_chord_scale)(problems))  # (N, A)
        params = project_equalities(
            params, problems, n_seg, branch, scale, cfg.projection_steps
        )

    def final(p, q, k, b):
        curves, _ = _vehicle_chains(_physical(p, q), q, k, b)
        return curves, segment_mask(k, k_max) & q.agent_mask[:, None]

    curves, segm = jax.vmap(final)(params, problems, n_seg, branch)
    return curves, segm, params


def _certify_one(curves, segm, problem, cfg: PlanConfig):
    return certify(
        curves,
        segm,
        problem,
        num_samples=cfg.certify_samples,
        length_tolerance=cfg.length_tolerance,
        enclose_boxes=cfg.enclose_boxes,
        continuity_tolerance=cfg.continuity_tolerance,
    )


#: ``jit(vmap(certify))`` over a leading swarm axis (one compile per shape, shared
#: by both stages and both methods).
batched_certify = jax.jit(jax.vmap(_certify_one, in_axes=(0, 0, 0, None)))


def batched_solver(k_max: int, staged: bool):
    """``jit`` of :func:`_solve` with capacity ``k_max``; ``staged`` takes the
    single-segment solutions to split and the ``(N,)`` chain flags as fourth
    and fifth arguments (both stages then share one compile)."""
    if staged:
        return jax.jit(
            lambda q, k, cfg, init, chain: _solve(q, k, cfg, k_max, init, chain)
        )
    return jax.jit(lambda q, k, cfg: _solve(q, k, cfg, k_max))
