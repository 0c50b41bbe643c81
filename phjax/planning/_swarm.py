"""Swarm planning by batched gradient optimisation, then exact certification.

Entry points
------------
* :func:`plan_swarm` ``(scenario, *, method="gradient", config=None)`` ->
  :class:`PlanResult` for one :class:`~phjax.planning.Scenario` (or a
  :class:`SwarmProblem`, with ``names=``).
* :func:`plan_swarms` ``(scenarios, *, method=..., config=None)`` -> list of
  :class:`PlanResult`: **the batched entry point**. All swarms (padded to common
  agent/obstacle capacities with masks) are solved by one jitted, ``vmap``-ped
  call, sharded over ``jax.devices()`` along the swarm axis. Also accepts an
  already batched :class:`SwarmProblem` (leading axis = swarm).
* For many independent single-vehicle planar problems (e.g. the Dubins
  benchmark): build one-vehicle scenarios (or one batched ``SwarmProblem`` with
  ``A = 1``, ``equal_length = False``) and call :func:`plan_swarms` once; each
  result's ``length`` is certified (``feasible`` tells whether
  ``|κ| <= κmax`` held). :func:`plan_problems` returns the raw batched arrays
  without building per-swarm result objects.

Method ``"gradient"`` (default). Decision variables per vehicle: log
end-derivative magnitudes (one per end, chord units), spatial free angles
``(Δ1, Δ2)`` per segment, the planar branch (the minimum-energy one of the four
at the current iterate; the choice carries no gradient) and, for chains, the
intermediate poses (position, heading/climb, magnitude). Objective: bending energy
and length plus penalties (curvature/torsion excess over slightly reduced bounds,
clearance and separation below the required distance plus a slack, the
equal-arrival residual) whose weight grows geometrically over the ``num_steps``
Adam steps (penalty continuation) inside one ``lax.scan``. ``num_restarts``
seeded initialisations run side by side (vmap); the best (feasible on the
sampled checks first, then lowest cost) is kept, lengths are equalised exactly by
a few Newton steps on a common log-gain shift, and the result is certified
(:func:`phjax.planning._certify.certify`). Swarms that fail with single segments
are re-solved with ``max_segments`` segments for the offending vehicles
(intermediate poses, initialised by splitting the single-segment solution).

Method ``"thesis"``: the thesis' iterative baseline (:mod:`._thesis`), certified by
the same certifier.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._numerics import safe_norm
from ._certify import MARGIN_NAMES, Certificate, certify
from ._chain import (
    ChainParams,
    build_chain,
    chain_params_from_curve,
    segment_mask,
)
from ._costs import (
    chain_lengths,
    equal_length_residual,
    sampled_geometry,
    separation_distances,
)
from ._obstacles import problem_signed_distance
from ._problem import SwarmProblem

__all__ = [
    "PlanConfig",
    "PlanResult",
    "plan_problems",
    "plan_swarm",
    "plan_swarms",
    "save_result",
]

_DATA = [
    "learning_rate",
    "energy_weight",
    "length_weight",
    "penalty_start",
    "penalty_end",
    "curvature_slack",
    "clearance_slack",
    "separation_slack",
    "length_tolerance",
    "init_gain",
    "init_spread",
    "seed",
]
_META = [
    "num_steps",
    "num_restarts",
    "num_samples",
    "num_time_samples",
    "energy_nodes",
    "max_segments",
    "certify_samples",
    "polish_steps",
    "enclose_boxes",
]


@functools.partial(
    jax.tree_util.register_dataclass, data_fields=_DATA, meta_fields=_META
)
@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Solver settings. Floats are data (a new value never recompiles); the ints
    that shape arrays or loops are static.

    Attributes:
        num_steps: Adam steps per stage (static).
        num_restarts: seeded initialisations per swarm, solved side by side (static).
        num_samples: parameter samples per segment for the sampled costs (static).
        num_time_samples: time samples per segment for the separation cost (static).
        energy_nodes: Gauss–Legendre nodes of the energy cost (static).
        max_segments: most segments per vehicle when a single one fails; 1
            disables intermediate poses (static). ``None``: the scenario's
            ``options.max_segments`` (3 by default).
        certify_samples: samples per segment of the certificate (>= 2000, static).
        polish_steps: Newton steps of the final length equalisation (static).
        enclose_boxes: treat boxes as their enclosing balls (static).
        learning_rate: Adam step size (in log-gain / chord units).
        energy_weight: weight of ``Σ E · chord``.
        length_weight: weight of ``Σ L / chord``.
        penalty_start, penalty_end: penalty weight at the first and last step
            (geometric continuation).
        curvature_slack: relative slack; costs use ``(1 - slack) κmax`` (and τmax).
        clearance_slack: extra distance [m] demanded by the clearance cost.
        separation_slack: extra distance [m] demanded by the separation cost.
        length_tolerance: equal-length tolerance of the certificate [m].
        init_gain: initial end-derivative magnitude (chord units).
        init_spread: spread of the restarts' log-gains.
        seed: seed of the restarts' random perturbations.
    """

    num_steps: int = 400
    num_restarts: int = 6
    num_samples: int = 48
    num_time_samples: int = 48
    energy_nodes: int = 24
    max_segments: int | None = None
    certify_samples: int = 2000
    polish_steps: int = 8
    enclose_boxes: bool = False
    learning_rate: float | jax.Array = 0.05
    energy_weight: float | jax.Array = 0.005
    length_weight: float | jax.Array = 1.0
    penalty_start: float | jax.Array = 1.0e3
    penalty_end: float | jax.Array = 1.0e6
    curvature_slack: float | jax.Array = 0.03
    clearance_slack: float | jax.Array = 0.1
    separation_slack: float | jax.Array = 0.2
    length_tolerance: float | jax.Array = 1.0e-6
    init_gain: float | jax.Array = 1.2
    init_spread: float | jax.Array = 0.35
    seed: int | jax.Array = 0

    def __post_init__(self):
        if not isinstance(self.num_steps, int) or self.num_steps < 1:
            raise ValueError(f"`num_steps` must be an int >= 1, got {self.num_steps!r}")
        if not isinstance(self.num_restarts, int) or self.num_restarts < 1:
            raise ValueError(
                f"`num_restarts` must be an int >= 1, got {self.num_restarts!r}"
            )
        if self.max_segments is not None and (
            not isinstance(self.max_segments, int) or self.max_segments < 1
        ):
            raise ValueError(
                f"`max_segments` must be None or an int >= 1, got {self.max_segments!r}"
            )
        if not isinstance(self.certify_samples, int) or self.certify_samples < 2:
            raise ValueError(
                f"`certify_samples` must be an int >= 2, got {self.certify_samples!r}"
            )
        for name in ("num_samples", "num_time_samples", "energy_nodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 2:
                raise ValueError(f"`{name}` must be an int >= 2, got {v!r}")

    def data(self, dtype) -> PlanConfig:
        """Copy with the data fields as arrays of ``dtype`` (seed as int32)."""
        kw = {}
        for name in _DATA:
            v = getattr(self, name)
            kw[name] = jnp.asarray(v, dtype=jnp.int32 if name == "seed" else dtype)
        return dataclasses.replace(self, **kw)


# --------------------------------------------------------------------------- kernel


def _vehicle_chains(params, problem, n_seg, branch=None):
    """Chains of all agents of one swarm: curves (A, K), branch (A, K)."""
    if branch is None:
        f = lambda p, a, b, c, d, n: build_chain(p, a, b, c, d, n)  # noqa: E731
        return jax.vmap(f)(
            params,
            problem.start,
            problem.start_direction,
            problem.goal,
            problem.goal_direction,
            n_seg,
        )
    return jax.vmap(build_chain)(
        params,
        problem.start,
        problem.start_direction,
        problem.goal,
        problem.goal_direction,
        n_seg,
        branch,
    )


def _chord_scale(problem):
    chord = safe_norm(problem.goal - problem.start)
    a = problem.agent_mask
    return jnp.sum(jnp.where(a, chord, 0.0)) / jnp.maximum(jnp.sum(a), 1)


def _physical(params: ChainParams, problem) -> ChainParams:
    """Node positions are optimised in chord units relative to the start."""
    scale = jax.lax.stop_gradient(_chord_scale(problem))
    return dataclasses.replace(
        params,
        node_position=problem.start[:, None, :] + scale * params.node_position,
    )


def _normalised(params: ChainParams, problem) -> ChainParams:
    scale = _chord_scale(problem)
    return dataclasses.replace(
        params, node_position=(params.node_position - problem.start[:, None, :]) / scale
    )


def _terms(params, problem, n_seg, cfg: PlanConfig, branch=None, return_parts=False):
    """Cost terms of one swarm. Returns (objective parts, curves, branch, segm)."""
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
        jnp.isfinite(clr), jax.nn.relu(cfg.clearance_slack - clr) / scale, 0.0
    )
    pen_clear = jnp.sum(pc**2, axis=(-1, -2))
    flight = jnp.where(agent, length / problem.speed, 0.0)
    t_end = jax.lax.stop_gradient(jnp.max(flight))
    times = jnp.linspace(0.0, 1.0, cfg.num_time_samples * k_max, dtype=dtype) * t_end
    dist, req = separation_distances(curves, segm, problem, times)
    ps = jnp.where(
        jnp.isfinite(dist),
        jax.nn.relu(req[..., None] + cfg.separation_slack - dist) / scale,
        0.0,
    )
    pen_sep = 0.5 * jnp.sum(ps**2)
    resid = equal_length_residual(length, problem.speed, agent)
    pen_eq = jnp.where(problem.equal_length, jnp.sum((resid / scale) ** 2), 0.0)
    cost = (
        cfg.energy_weight * jnp.sum(jnp.where(agent, energy, 0.0)) * scale
        + cfg.length_weight * jnp.sum(jnp.where(agent, length, 0.0)) / scale
    )
    parts = jnp.stack(
        [
            jnp.sum(jnp.where(agent, ck, 0.0)),
            jnp.sum(jnp.where(agent, tk, 0.0)),
            jnp.sum(pen_clear),
            pen_sep,
        ]
    )
    viol = jnp.sum(parts)
    if return_parts:
        return cost, viol, pen_eq, curves, branch, segm, parts
    return cost, viol, pen_eq, curves, branch, segm


def _loss(params, problem, n_seg, cfg, weight, branch):
    cost, viol, pen_eq, *_ = _terms(params, problem, n_seg, cfg, branch)
    return cost + weight * (viol + pen_eq)


def _clip_params(p: ChainParams) -> ChainParams:
    return dataclasses.replace(
        p,
        log_gains=jnp.clip(p.log_gains, -3.0, 2.5),
        node_log_magnitude=jnp.clip(p.node_log_magnitude, -3.0, 2.5),
    )


def _optimise(params, problem, n_seg, cfg: PlanConfig):
    """Adam with geometric penalty continuation, ``lax.scan`` over steps."""
    sched = optax.cosine_decay_schedule(cfg.learning_rate, cfg.num_steps, alpha=0.05)
    opt = optax.adam(sched)
    state = opt.init(params)
    n = cfg.num_steps
    frac = jnp.arange(n, dtype=cfg.learning_rate.dtype) / max(n - 1, 1)
    weights = cfg.penalty_start * (cfg.penalty_end / cfg.penalty_start) ** frac
    grad = jax.grad(_loss)
    # the planar branch is the minimum-energy one at the start of each quarter
    # of the run (frozen in between: no discontinuous switches inside a phase)
    quarters = 4
    per = -(-n // quarters)
    weights = jnp.pad(weights, (0, per * quarters - n), mode="edge").reshape(
        quarters, per
    )

    def phase(carry, ws):
        p, s = carry
        _, branch = _vehicle_chains(_physical(p, problem), problem, n_seg)
        (p, s), _ = jax.lax.scan(lambda c, w: step(c, w, branch), (p, s), ws)
        return (p, s), None

    def step(carry, w, branch):
        p, s = carry
        g = grad(p, problem, n_seg, cfg, w, branch)
        g = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, s = opt.update(g, s, p)
        p = _clip_params(optax.apply_updates(p, upd))
        return (p, s), None

    (params, _), _ = jax.lax.scan(phase, (params, state), weights)
    return params


def _shift_magnitudes(p: ChainParams, c) -> ChainParams:
    return dataclasses.replace(
        p,
        log_gains=p.log_gains + c[:, None],
        node_log_magnitude=p.node_log_magnitude + c[:, None],
    )


def _polish_lengths(params, problem, n_seg, branch, cfg: PlanConfig):
    """Equalise flight times exactly: per vehicle, a common shift ``c >= 0`` of all
    its log magnitudes with ``L_i(c) = V_i T*`` (``T*`` the latest arrival): the
    first ``c`` of a grid on ``[0, 0.8]`` reaching the target, then bisection
    (branch fixed; shorter paths only grow, by small shifts). Vehicles that cannot
    reach the target keep ``c = 0`` (the certificate then reports it)."""
    k_max = params.free_angles.shape[-2]
    agent = problem.agent_mask
    segm = segment_mask(n_seg, k_max) & agent[:, None]

    def lengths(c):
        p = _physical(_shift_magnitudes(params, c), problem)
        curves, _ = _vehicle_chains(p, problem, n_seg, branch)
        return chain_lengths(curves, segm)[1]

    dtype = problem.speed.dtype
    l0 = lengths(jnp.zeros_like(problem.speed))
    flight = jnp.where(agent, l0 / problem.speed, -jnp.inf)
    target = problem.speed * jnp.max(flight)
    grid = jnp.linspace(0.0, 0.8, 17, dtype=dtype)
    lg = jax.vmap(lambda c: lengths(jnp.full_like(problem.speed, c)))(grid)  # (G, A)
    reach = lg >= target[None, :]
    j = jnp.argmax(reach, axis=0)  # first index reaching (0 if none or already)
    found = jnp.any(reach, axis=0) & (j > 0) & agent & problem.equal_length
    lo = jnp.where(found, grid[jnp.maximum(j - 1, 0)], 0.0)
    hi = jnp.where(found, grid[j], 0.0)

    def body(_, carry):
        lo_, hi_ = carry
        mid = 0.5 * (lo_ + hi_)
        short = lengths(mid) < target
        return jnp.where(short, mid, lo_), jnp.where(short, hi_, mid)

    lo, hi = jax.lax.fori_loop(0, 4 * cfg.polish_steps, body, (lo, hi))
    c = jnp.where(found, hi, 0.0)
    return _shift_magnitudes(params, c)


def _screen_candidates(problem, cfg: PlanConfig):
    """Per-vehicle grid screening of single segments (forward only).

    Every vehicle tries a log grid of (start, goal) gains (and, in 3D, a grid of
    free angles); each candidate is scored by its own constraints on a few
    samples (curvature/torsion excess, clearance) and its length and energy.

    Returns:
        ``(log_gains (A, G, 2), angles (A, G, 2), order (A, G))``: the
        candidates and their ranking, best first.
    """
    from .. import PHQuintic, spatial_hermite
    from ._chain import min_energy_branch, planar_preimage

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
        angb = jnp.broadcast_to(ang[None], (a, ncand, 2))
        curves = spatial_hermite(p0, d0, p1, dd, angles=(angb[..., 0], angb[..., 1]))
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

    def one(curve, start, goal, lg, n, o, fa):
        p = chain_params_from_curve(curve, start, goal, lg, n, k_max, o)
        return dataclasses.replace(p, free_angles=jnp.broadcast_to(fa[:1], (k_max, 2)))

    p = jax.vmap(one)(
        curves1,
        problem.start,
        problem.goal,
        params1.log_gains,
        n_seg,
        off,
        params1.free_angles,
    )
    return _normalised(p, problem)


def _finish(params, problem, n_seg, cfg):
    """Score of one restart's final iterate: (cost, violation, equal-length
    residual penalty, planar branch)."""
    cost, viol, pen_eq, curves, branch, segm = _terms(params, problem, n_seg, cfg)
    return cost, viol, pen_eq, branch


def _solve_one(problem: SwarmProblem, n_seg, cfg: PlanConfig, k_max: int, init=None):
    """Solve one swarm (all restarts), polish, certify. ``init``: optional
    ``(curves1, params1)`` single-segment solution to split (stage 2)."""
    restarts = jnp.arange(cfg.num_restarts)
    screen = _screen_candidates(problem, cfg) if init is None else None

    def run(r):
        if init is None:
            p0 = _initial_params(problem, k_max, cfg, r, screen)
        else:
            p0 = _split_params(init[0], init[1], problem, n_seg, k_max, cfg, r)
        p = _optimise(p0, problem, n_seg, cfg)
        cost, viol, pen_eq, branch = _finish(p, problem, n_seg, cfg)
        return p, cost, viol, pen_eq, branch

    params, cost, viol, pen_eq, branch = jax.vmap(run)(restarts)
    tiny = 1e-9
    # hard constraints first (sampled), then the equal-arrival residual (the
    # polish removes small ones), then cost
    # (a residual beyond ~3% of the chord counts as a violation: too big to polish)
    hard = viol + jax.nn.relu(pen_eq - 1e-3)
    score = cost + 1e3 * pen_eq + jnp.where(hard < tiny, 0.0, 1e6 * (1.0 + hard))
    score = jnp.where(jnp.isfinite(score), score, jnp.inf)
    best = jnp.argmin(score)
    take = lambda x: x[best]  # noqa: E731
    params = jax.tree_util.tree_map(take, params)
    branch = branch[best]
    params = _polish_lengths(params, problem, n_seg, branch, cfg)
    curves, branch = _vehicle_chains(_physical(params, problem), problem, n_seg, branch)
    segm = segment_mask(n_seg, k_max) & problem.agent_mask[:, None]
    cert = certify(
        curves,
        segm,
        problem,
        num_samples=cfg.certify_samples,
        length_tolerance=cfg.length_tolerance,
        enclose_boxes=cfg.enclose_boxes,
    )
    return curves, segm, params, cert


def _batched_solver(k_max: int, staged: bool):
    def solve(problems, n_seg, cfg, init=None):
        if staged:
            f = lambda p, n, i: _solve_one(p, n, cfg, k_max, i)  # noqa: E731
            return jax.vmap(f)(problems, n_seg, init)
        f = lambda p, n: _solve_one(p, n, cfg, k_max)  # noqa: E731
        return jax.vmap(f)(problems, n_seg)

    return jax.jit(solve)


_COMPILED: dict = {}  # compile cache keyed by shapes/dtypes/static settings


def _compiled(name: str, fn_factory, args):
    leaves, treedef = jax.tree_util.tree_flatten(args)
    key = (
        name,
        str(treedef),
        tuple(
            (
                np.shape(x),
                np.asarray(x).dtype.str if not hasattr(x, "dtype") else str(x.dtype),
            )
            for x in leaves
        ),
        tuple(str(getattr(x, "sharding", "")) for x in leaves),
    )
    hit = _COMPILED.get(key)
    if hit is not None:
        return hit, 0.0
    t0 = time.perf_counter()
    exe = fn_factory().lower(*args).compile()
    dt = time.perf_counter() - t0
    if len(_COMPILED) > 32:
        _COMPILED.clear()
    _COMPILED[key] = exe
    return exe, dt


# ------------------------------------------------------------------------ sharding


def _num_devices(devices=None) -> int:
    return len(jax.devices() if devices is None else devices)


def _pad_batch(tree, n_pad: int):
    if n_pad == 0:
        return tree
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], n_pad, axis=0)], axis=0), tree
    )


def _shard(tree, devices=None):
    """Place a batch (leading axis) over all devices with a NamedSharding."""
    devs = jax.devices() if devices is None else list(devices)
    if len(devs) == 1:
        return jax.tree_util.tree_map(lambda x: jax.device_put(x, devs[0]), tree)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(devs), ("swarm",))
    spec = NamedSharding(mesh, PartitionSpec("swarm"))
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, spec), tree)


def _replicate(tree, devices=None):
    devs = jax.devices() if devices is None else list(devices)
    if len(devs) == 1:
        return jax.tree_util.tree_map(lambda x: jax.device_put(x, devs[0]), tree)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(devs), ("swarm",))
    spec = NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, spec), tree)


# ------------------------------------------------------------------------ results


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """A planned, certified swarm (host-side NumPy values).

    Attributes:
        scenario: scenario name.
        dimension: 2 or 3.
        method: ``"gradient"`` or ``"thesis"``.
        names: vehicle names ``(n,)`` (padding dropped).
        curves: :class:`phjax.PHQuintic` of batch shape ``(n, K)``.
        segment_mask: ``(n, K)`` bool, the segments in use.
        length, bending_energy, max_curvature, max_torsion, min_clearance:
            ``(n,)`` per vehicle (exact length, accurate energy, exact maxima,
            smallest sampled distance to an obstacle surface, ``inf`` if none).
        shape: per vehicle ``"C"``, ``"S"``, ``"SS"`` (planar single segment) or
            None.
        min_separation: smallest sampled distance between two vehicles.
        pair_min_distance: ``(n, n)`` sampled minimum distances (``inf`` diagonal).
        margins: ``{"curvature", "torsion", "clearance", "separation",
            "equal_length"}`` -> float; positive when the constraint holds.
        feasible: every constraint certified.
        violations: ``"constraint: vehicle(s) margin m"`` for each violated one.
        iterations: optimiser steps taken (all stages; thesis: search evaluations).
        timing: ``{"compile": s, "solve": s}``.
        certificate: the raw :class:`Certificate` (NumPy leaves).
    """

    scenario: str
    dimension: int
    method: str
    names: tuple[str, ...]
    curves: object
    segment_mask: np.ndarray
    length: np.ndarray
    bending_energy: np.ndarray
    max_curvature: np.ndarray
    max_torsion: np.ndarray
    min_clearance: np.ndarray
    shape: tuple
    min_separation: float
    pair_min_distance: np.ndarray
    margins: dict
    feasible: bool
    violations: tuple[str, ...]
    iterations: int
    timing: dict
    certificate: Certificate | None = None

    def to_dict(self) -> dict:
        """The ``result.json`` structure (contract keys plus ``violations`` and
        ``iterations``). Non-finite numbers (e.g. clearance without obstacles)
        are written as ``null``."""
        veh = []
        cp = np.asarray(self.curves.control_points)
        for i, name in enumerate(self.names):
            segs = [
                {"control_points": cp[i, k].tolist()}
                for k in range(cp.shape[1])
                if self.segment_mask[i, k]
            ]
            veh.append(
                {
                    "name": name,
                    "segments": segs,
                    "length": _num(self.length[i]),
                    "bending_energy": _num(self.bending_energy[i]),
                    "max_curvature": _num(self.max_curvature[i]),
                    "max_torsion": _num(self.max_torsion[i]),
                    "min_clearance": _num(self.min_clearance[i]),
                    "shape": self.shape[i],
                }
            )
        return {
            "scenario": self.scenario,
            "dimension": int(self.dimension),
            "method": self.method,
            "feasible": bool(self.feasible),
            "vehicles": veh,
            "min_separation": _num(self.min_separation),
            "margins": {k: _num(self.margins[k]) for k in MARGIN_NAMES},
            "timing_s": {k: float(self.timing[k]) for k in ("compile", "solve")},
            "violations": list(self.violations),
            "iterations": int(self.iterations),
        }


def _num(x):
    x = float(x)
    return x if np.isfinite(x) else None


def save_result(result: PlanResult, path) -> str:
    """Write ``result.to_dict()`` as JSON atomically (temp file + rename).

    Args:
        result: a :class:`PlanResult`.
        path: the file (e.g. ``out/result.json``); parent folders are created.

    Returns:
        The path written, as a string.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    text = json.dumps(result.to_dict(), indent=2, allow_nan=False)
    fd, tmp = tempfile.mkstemp(prefix=".result-", suffix=".json", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text + "\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _violations(cert, names, eq_required: bool, tol: float) -> list[str]:
    out = []
    n = len(names)
    for label, m in (
        ("curvature", cert.curvature_margin),
        ("torsion", cert.torsion_margin),
        ("clearance", cert.clearance_margin),
    ):
        for i in range(n):
            if not (m[i] >= 0):
                out.append(f"{label}: {names[i]} margin {float(m[i]):.6g}")
    pm = cert.pair_margin
    for i in range(n):
        for j in range(i + 1, n):
            if not (pm[i, j] >= 0):
                out.append(
                    f"separation: {names[i]}-{names[j]} margin {float(pm[i, j]):.6g}"
                )
    if eq_required:
        r = cert.arrival_residual[:n]
        if not (np.max(np.abs(r)) <= tol):
            worst = int(np.argmax(np.abs(r)))
            out.append(
                f"equal_length: {names[worst]} margin {-float(np.max(np.abs(r))):.6g}"
            )
    return out


def _result_from_arrays(
    b, arrays, eq_flags, names, scen_name, dim, method, iterations, timing, tol
) -> PlanResult:
    from .. import PHQuintic, bending_energy, classify_shape

    curves_b, segm_b, cert_b = arrays
    n = len(names)
    take = lambda x: np.asarray(x[b])  # noqa: E731
    cert = jax.tree_util.tree_map(take, cert_b)
    cp = np.asarray(curves_b.control_points[b][:n])
    pre = np.asarray(curves_b.preimage[b][:n])
    segm = np.asarray(segm_b[b][:n])
    curves = PHQuintic(cp, pre)
    energy_seg = np.asarray(
        bending_energy(PHQuintic(jnp.asarray(cp), jnp.asarray(pre)))
    )
    energy = np.sum(np.where(segm, energy_seg, 0.0), axis=-1)
    kmax = np.max(np.where(segm, cert.segment_max_curvature[:n], 0.0), axis=-1)
    tmax = np.max(np.where(segm, cert.segment_max_torsion[:n], 0.0), axis=-1)
    shapes: list = [None] * n
    if dim == 2:
        info = classify_shape(PHQuintic(jnp.asarray(cp[:, 0]), jnp.asarray(pre[:, 0])))
        kinds = np.asarray(info.kind)
        for i in range(n):
            if segm[i].sum() == 1:
                shapes[i] = ("C", "S", "SS")[int(kinds[i])]
    pair = np.asarray(cert.pair_min_distance[:n, :n])
    min_sep = float(np.min(pair)) if n > 1 else float("inf")
    margins = {k: float(v) for k, v in zip(MARGIN_NAMES, cert.margins, strict=True)}
    eq_req = bool(eq_flags[b])
    viol = _violations(cert, names, eq_req, tol)
    feasible = bool(cert.feasible) and not viol
    return PlanResult(
        scenario=scen_name,
        dimension=dim,
        method=method,
        names=tuple(names),
        curves=curves,
        segment_mask=segm,
        length=np.asarray(cert.length[:n]),
        bending_energy=energy,
        max_curvature=kmax,
        max_torsion=tmax,
        min_clearance=np.asarray(cert.min_clearance[:n]),
        shape=tuple(shapes),
        min_separation=min_sep,
        pair_min_distance=pair,
        margins=margins,
        feasible=feasible,
        violations=tuple(viol),
        iterations=int(iterations),
        timing=dict(timing),
        certificate=cert,
    )


# ------------------------------------------------------------------------ planning


def _as_problems(scenarios, names):
    """(batched SwarmProblem, names per swarm, scenario names, dim, max_segments)."""
    from ._scenario import Scenario, stack_problems

    if isinstance(scenarios, SwarmProblem):
        prob = scenarios
        if prob.start.ndim == 2:
            prob = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], prob)
        nb = prob.start.shape[0]
        mask = np.asarray(prob.agent_mask)
        if names is None:
            names = [
                [f"UAV{i + 1}" for i in range(int(mask[b].sum()))] for b in range(nb)
            ]
        elif names and isinstance(names[0], str):
            names = [list(names)] * nb
        return prob, [list(n) for n in names], ["problem"] * nb, prob.dim, None, None
    scenarios = list(scenarios)
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise TypeError(
                f"`scenarios[{i}]` must be a Scenario, got {type(s).__name__}"
            )
    prob = stack_problems(scenarios)
    names = [list(s.vehicle_names) for s in scenarios]
    segs = max(s.options.max_segments for s in scenarios)
    enclose = any(s.options.enclosing_ball for s in scenarios)
    return (
        prob,
        names,
        [s.name for s in scenarios],
        scenarios[0].dimension,
        segs,
        enclose,
    )


def plan_problems(
    problems: SwarmProblem, *, method="gradient", config=None, devices=None
):
    """Plan a batched :class:`SwarmProblem` and return raw arrays (no results).

    Args:
        problems: leading axis = swarm.
        method: ``"gradient"`` or ``"thesis"``.
        config: :class:`PlanConfig` (``max_segments=None`` means 1 here unless
            set).
        devices: devices to shard the swarm axis over (default ``jax.devices()``).

    Returns:
        dict with ``curves`` (PHQuintic ``(N, A, K)``), ``segment_mask``
        ``(N, A, K)``, ``certificate`` (batched :class:`Certificate`),
        ``iterations``, ``timing``.
    """
    config = PlanConfig() if config is None else config
    if problems.start.ndim == 2:
        problems = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], problems)
    return _plan_arrays(problems, method, config, config.max_segments or 1, devices)


def _plan_arrays(
    prob: SwarmProblem, method: str, config: PlanConfig, k_max: int, devices=None
):
    if method not in ("gradient", "thesis"):
        raise ValueError(f"`method` must be 'gradient' or 'thesis', got {method!r}")
    dtype = prob.start.dtype
    cfg = config.data(dtype)
    nb = prob.start.shape[0]
    ndev = _num_devices(devices)
    n_pad = (-nb) % ndev
    probp = _shard(_pad_batch(prob, n_pad), devices)
    cfg_r = _replicate(cfg, devices)
    a = prob.start.shape[1]
    compile_s = 0.0
    solve_s = 0.0
    if method == "thesis":
        from ._thesis import thesis_solver

        args = (probp, cfg_r)
        exe, dt = _compiled(("thesis", a), lambda: thesis_solver(), args)
        compile_s += dt
        t0 = time.perf_counter()
        curves, segm, cert = jax.block_until_ready(exe(*args))
        solve_s += time.perf_counter() - t0
        iters = 0
        return _unpadded(curves, segm, cert, nb, iters, compile_s, solve_s)
    n1 = _shard(jnp.ones((nb + n_pad, a), dtype=jnp.int32), devices)
    args = (probp, n1, cfg_r)
    exe, dt = _compiled(("grad1",), lambda: _batched_solver(1, False), args)
    compile_s += dt
    t0 = time.perf_counter()
    curves, segm, params, cert = jax.block_until_ready(exe(*args))
    solve_s += time.perf_counter() - t0
    iters = config.num_steps
    feas = np.asarray(cert.feasible)[:nb]
    if k_max > 1 and not feas.all():
        # stage 2: chains for the offending vehicles of the failing swarms
        bad = np.flatnonzero(~feas)
        c_np = jax.tree_util.tree_map(np.asarray, cert)
        agent = np.asarray(prob.agent_mask)
        nseg = np.ones((len(bad), a), dtype=np.int32)
        for r, b in enumerate(bad):
            off = (
                (c_np.curvature_margin[b] < 0)
                | (c_np.torsion_margin[b] < 0)
                | (c_np.clearance_margin[b] < 0)
                | np.any(c_np.pair_margin[b] < 0, axis=-1)
            ) & agent[b]
            if not off.any():
                off = agent[b]
            nseg[r] = np.where(off, k_max, 1)
        sub = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)[bad]), prob)
        init = (
            jax.tree_util.tree_map(lambda x: np.asarray(x)[bad][:, :, 0], curves),
            jax.tree_util.tree_map(lambda x: np.asarray(x)[bad], params),
        )
        m = len(bad)
        pad2 = (-m) % ndev
        sub_p = _shard(_pad_batch(sub, pad2), devices)
        init_p = _shard(
            _pad_batch(jax.tree_util.tree_map(jnp.asarray, init), pad2), devices
        )
        nseg_p = _shard(_pad_batch(jnp.asarray(nseg), pad2), devices)
        args2 = (sub_p, nseg_p, cfg_r, init_p)
        exe2, dt2 = _compiled(
            ("grad2", k_max), lambda: _batched_solver(k_max, True), args2
        )
        compile_s += dt2
        t0 = time.perf_counter()
        curves2, segm2, _, cert2 = jax.block_until_ready(exe2(*args2))
        solve_s += time.perf_counter() - t0
        iters += config.num_steps
        cut = lambda x: np.asarray(x)[:m]  # noqa: E731
        curves2 = jax.tree_util.tree_map(cut, curves2)
        segm2 = cut(segm2)
        cert2 = jax.tree_util.tree_map(cut, cert2)
        feas2 = np.asarray(cert2.feasible)
        # merge: pad stage-1 arrays to K = k_max, take stage 2 where it is better
        curves_np = jax.tree_util.tree_map(lambda x: np.asarray(x)[:nb], curves)
        def pad_k(x):
            return np.concatenate([x, np.repeat(x[:, :, -1:], k_max - 1, axis=2)], 2)

        cp = pad_k(curves_np.control_points)
        pre = pad_k(curves_np.preimage)
        sm = np.concatenate(
            [np.asarray(segm)[:nb], np.zeros((nb, a, k_max - 1), bool)], axis=2
        )
        cert_np = jax.tree_util.tree_map(lambda x: np.array(x)[:nb], cert)
        seg_fields = ("segment_max_curvature", "segment_max_torsion", "segment_length")
        cert_np = dataclasses.replace(
            cert_np,
            **{
                f: np.concatenate(
                    [getattr(cert_np, f), np.zeros((nb, a, k_max - 1))], axis=2
                )
                for f in seg_fields
            },
        )
        for r, b in enumerate(bad):
            better = feas2[r] or (
                np.min(np.asarray(cert2.margins[r][:4]))
                > np.min(np.asarray(cert_np.margins[b][:4]))
            )
            if better:
                cp[b] = np.asarray(curves2.control_points[r])
                pre[b] = np.asarray(curves2.preimage[r])
                sm[b] = np.asarray(segm2[r])
                for f in dataclasses.fields(Certificate):
                    getattr(cert_np, f.name)[b] = np.asarray(getattr(cert2, f.name)[r])
        from .. import PHQuintic

        return dict(
            curves=PHQuintic(cp, pre),
            segment_mask=sm,
            certificate=cert_np,
            iterations=iters,
            timing={"compile": compile_s, "solve": solve_s},
        )
    return _unpadded(curves, segm, cert, nb, iters, compile_s, solve_s)


def _unpadded(curves, segm, cert, nb, iters, compile_s, solve_s) -> dict:
    """The raw batched result with the sharding padding (rows >= nb) removed."""
    cut = lambda x: x[:nb]  # noqa: E731
    return dict(
        curves=jax.tree_util.tree_map(cut, curves),
        segment_mask=segm[:nb],
        certificate=jax.tree_util.tree_map(cut, cert),
        iterations=iters,
        timing={"compile": compile_s, "solve": solve_s},
    )


def plan_swarms(
    scenarios, *, method: str = "gradient", config: PlanConfig | None = None, names=None
) -> list[PlanResult]:
    """Plan many swarms in one jitted, vmapped (and device-sharded) call.

    Args:
        scenarios: a sequence of :class:`~phjax.planning.Scenario` (same
            dimension), or a batched :class:`SwarmProblem` (leading swarm axis;
            an unbatched one is treated as a batch of one).
        method: ``"gradient"`` (default) or ``"thesis"``.
        config: :class:`PlanConfig`; ``None`` for the defaults. Its
            ``max_segments=None`` takes the scenarios' ``options.max_segments``.
        names: vehicle names when passing a :class:`SwarmProblem` (one list for
            all swarms or one per swarm).

    Returns:
        One :class:`PlanResult` per swarm, in order. ``timing`` is the batch's
        (shared by all results).

    Raises:
        ValueError: unknown method; TypeError: wrong input type.
    """
    config = PlanConfig() if config is None else config
    prob, names, scen_names, dim, segs, enclose = _as_problems(scenarios, names)
    # (options.enclosing_ball: Scenario.to_problem already replaced the boxes)
    k_max = config.max_segments or segs or 1
    out = _plan_arrays(prob, method, config, k_max)
    arrays = (out["curves"], out["segment_mask"], out["certificate"])
    eq_flags = np.asarray(prob.equal_length)
    tol = float(config.length_tolerance)
    return [
        _result_from_arrays(
            b,
            arrays,
            eq_flags,
            names[b],
            scen_names[b],
            dim,
            method,
            out["iterations"],
            out["timing"],
            tol,
        )
        for b in range(len(names))
    ]


def plan_swarm(
    scenario, *, method: str = "gradient", config: PlanConfig | None = None, names=None
) -> PlanResult:
    """Plan one swarm: :func:`plan_swarms` on a batch of one.

    Args:
        scenario: a :class:`~phjax.planning.Scenario`, or an unbatched
            :class:`SwarmProblem` (then ``names`` optionally names the vehicles).
        method: ``"gradient"`` or ``"thesis"``.
        config: :class:`PlanConfig` or None.

    Returns:
        :class:`PlanResult`; ``feasible`` False (with ``violations``) when some
        constraint could not be certified.
    """
    if isinstance(scenario, SwarmProblem):
        if scenario.start.ndim != 2:
            raise ValueError(
                "`scenario` must be one unbatched SwarmProblem (start (A, dim)), got "
                f"start shape {tuple(scenario.start.shape)}; use plan_swarms"
            )
        return plan_swarms(scenario, method=method, config=config, names=names)[0]
    return plan_swarms([scenario], method=method, config=config)[0]
