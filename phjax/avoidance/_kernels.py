"""Jitted replanning kernels: the three methods and the shared certificate.

Every kernel takes one :class:`~phjax.avoidance._problem.ReplanCase` and returns a
chain of ``K = 2`` PH quintic segments (the curvature method uses one, the second
masked) with its certificate; ``jax.vmap`` lifts them over cases (the batch
benchmark) and ``jax.jit`` compiles each once per capacity and dtype.

* ``curvature`` (thesis figs 6.1–6.6, 6.31–6.32): the single remaining segment,
  its end-derivative gains searched on a grid for clearance (the "curvature
  manipulation"); the curvature bound is not imposed (as in the thesis).
* ``thesis`` (§6.4): the intermediate position of eqs 6.22–6.23, its heading
  from the half-plane rule of §6.4.2.2 on a grid, two minimum-energy PH
  quintics (C¹ at neither join: each has unit chord gains, as in chapter 2),
  both 'C'-shaped (planar), then the gains of the first increased step by step
  ("iterative curvature increase", §6.4.3) until both are clear.
* ``gradient``: the intermediate pose (position, heading, climb, derivative
  magnitudes, spatial free angles) from several initialisations in one batch,
  solved by :func:`phjax.planning._auglag.minimize_constrained` (energy and
  length subject to sampled clearance, curvature, torsion, climb, separation,
  G² at the start and at the join), a Gauss–Newton projection of the G²
  equalities, then the exact certificate; the best certified candidate wins.
  The default runs a quick pass first (every initialisation takes 3
  Levenberg–Marquardt steps, the 2 of least penalised cost finish) and the
  full solve of every initialisation only when the quick pass does not certify
  (:func:`pass_configs`).

Nearby obstacles (box gap below ``4 Rs``) form a cluster: the baselines treat
a cluster as one box; the gradient method also tries the corridors between
obstacles (one initialisation per pair) and reports which route won.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .._numerics import safe_div, safe_norm, safe_normalize
from ..planning._chain import (
    ChainParams,
    angles_of_direction,
    min_energy_branch,
    planar_preimage,
    traced_chain,
)
from ..planning._costs import (
    end_curvature_vectors,
    joint_curvature_jumps,
    positions_at_times,
    sampled_geometry,
)
from ..planning._obstacles import box_signed_distance

__all__ = ["GradientConfig", "ROUTE_NAMES", "replan_kernel"]

K = 3  # segment capacity of a replanned chain (gradient: a lead-in + 2)
#: labels of the gradient initialisations (and the baselines' routes)
ROUTE_NAMES = (
    "thesis-pose",
    "left",
    "right",
    "left-wide",
    "right-wide",
    "direct",
    "over",
    "under",
    "corridor",
    "single-segment",
    "thesis",
    "dubins",
)
_CORRIDOR = ROUTE_NAMES.index("corridor")
_DUBINS = ROUTE_NAMES.index("dubins")
#: turning radius of the Dubins guide, in units of 1/κmax (room for the PH
#: quintics' curvature to exceed the arcs' before the solve tightens them)
DUBINS_RADIUS = 1.2
#: the aimed lead-in node's place on the segment from the current position to
#: an initialisation's node (0.3–0.5 measured alike on batches (b) and (c))
LEAD_FRACTION = 0.4
#: routes whose initialisations also get the aimed lead-in (sideways, over/under)
_AIMED = tuple(ROUTE_NAMES.index(r) for r in (
    "left", "right", "left-wide", "right-wide", "over", "under"))


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "length_weight",
        "clearance_slack",
        "curvature_slack",
        "penalty_start",
        "penalty_end",
        "al",
        "quick",
    ],
    meta_fields=[
        "num_samples",
        "certify_samples",
        "solver",
        "num_steps",
        "top",
        "num_starts",
        "screen_steps",
    ],
)
@dataclasses.dataclass(frozen=True)
class GradientConfig:
    """Settings of the gradient replan (floats are data; ints static).

    Attributes:
        length_weight: weight of ``L / chord`` against ``E chord`` (energy).
        clearance_slack: demanded clearance ``Rs (1 + slack)`` in the solve.
        curvature_slack: demanded ``|κ| <= κmax (1 - slack)`` on samples.
        penalty_start, penalty_end: the penalty continuation of the
            ``"lm"`` solver (geometric over ``num_steps``).
        al: :class:`phjax.planning._auglag.ALConfig` for ``solver="auglag"``
            (None: replanning defaults).
        num_samples: Gauss–Legendre samples per segment in the solve (static).
        certify_samples: samples per segment of the certificate (static, >= 2000).
        solver: ``"lm"`` (default: penalty-continuation Levenberg–Marquardt,
            fixed ``num_steps``, a small graph) or ``"auglag"``
            (:func:`phjax.planning._auglag.minimize_constrained`, L-BFGS inner
            solves: far slower to compile and run here, see the README).
        num_steps: LM iterations (static).
        top: candidates certified exactly, best solve objectives first, the
            first that certifies wins (static).
        num_starts: initialisations kept after screening (static, ``"lm"``;
            at least the number of initialisations: no screening).
        screen_steps: LM steps every initialisation takes before the
            ``num_starts`` of least penalised cost are kept (static).
        quick: the first pass (``"auto"``: :func:`quick_config`, a screened
            solve: 2 of the initialisations after 3 LM steps, 12 samples, 32
            steps); when its best candidate does not certify, this config's own
            full solve runs (its compile happens at the first such case). None:
            the full solve only. Both passes end in the same exact certificate.
    """

    length_weight: float | jax.Array = 1.0
    clearance_slack: float | jax.Array = 0.03
    curvature_slack: float | jax.Array = 0.02
    penalty_start: float | jax.Array = 10.0
    penalty_end: float | jax.Array = 1e6
    al: object = None
    quick: object = "auto"
    num_samples: int = 24
    certify_samples: int = 2000
    solver: str = "lm"
    num_steps: int = 40
    top: int = 3
    num_starts: int = 64
    screen_steps: int = 8

    def __post_init__(self):
        if isinstance(self.quick, str):
            if self.quick != "auto":
                raise ValueError(
                    f"`quick` must be 'auto', None or a GradientConfig, got "
                    f"{self.quick!r}"
                )
            # the quick pass solves the same problem: it takes this config's
            # weights and slacks (data), only its sizes are its own
            object.__setattr__(self, "quick", dataclasses.replace(
                quick_config(), **{k: getattr(self, k) for k in _SHARED_FIELDS}))
        elif self.quick is not None and not isinstance(self.quick, GradientConfig):
            raise ValueError(
                f"`quick` must be 'auto', None or a GradientConfig, got "
                f"{type(self.quick).__name__}"
            )


#: the problem's weights and slacks, shared by a config and its quick pass
_SHARED_FIELDS = ("length_weight", "clearance_slack", "curvature_slack",
                  "penalty_start", "penalty_end")


def quick_config() -> GradientConfig:
    """The fast first pass of the default :class:`GradientConfig` (no
    ``quick`` of its own): every initialisation takes 3 LM steps, the 2 of
    least penalised cost take the other 29, 12 Gauss–Legendre samples per
    segment, the best 2 are certified."""
    return GradientConfig(
        quick=None, num_samples=12, num_steps=32, top=2, num_starts=2, screen_steps=3
    )


def _al_default():
    from ..planning._auglag import ALConfig

    return ALConfig(
        outer_steps=8,
        inner_steps=30,
        memory_size=6,
        linesearch_steps=8,
        tolerance=1e-5,
        inner_tolerance=1e-8,
        penalty_init=10.0,
    )


# ---------------------------------------------------------------- geometry


def _segment(p0, d0, p1, d1, *, spatial_angles=None):
    """Minimum-energy planar interpolant / spatial one with given free angles."""
    from .. import PHQuintic, spatial_hermite

    if p0.shape[-1] == 2:
        b = min_energy_branch(*(jax.lax.stop_gradient(x) for x in (p0, d0, p1, d1)))
        s2 = jnp.where(b < 2, 1.0, -1.0).astype(p0.dtype)
        s1 = jnp.where(b % 2 == 0, 1.0, -1.0).astype(p0.dtype)
        return PHQuintic.from_preimage(p0, planar_preimage(p0, d0, p1, d1, s1, s2))
    if spatial_angles is None:
        z = jnp.zeros(p0.shape[:-1], p0.dtype)
        spatial_angles = (z, z)
    return spatial_hermite(p0, d0, p1, d1, angles=spatial_angles)


def _stack(*segs):
    """Stack segments into a chain of capacity ``K`` (padding repeats the last)."""
    segs = segs + (segs[-1],) * (K - len(segs))
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x, axis=-3), *segs)


def _merged_box(case):
    """The primary obstacle's cluster as one box (obstacles closer than 4 Rs)."""
    lo, hi, m = case.obstacle_lo, case.obstacle_hi, case.obstacle_mask
    p = case.primary
    gap = safe_norm(
        jnp.maximum(jnp.maximum(lo - hi[p], lo[p] - hi), 0.0)
    )  # box-box distance
    near = m & (gap < 4.0 * case.safety_radius)
    near = near.at[p].set(m[p])
    big = jnp.asarray(1e9, lo.dtype)
    mlo = jnp.min(jnp.where(near[:, None], lo, big), 0)
    mhi = jnp.max(jnp.where(near[:, None], hi, -big), 0)
    return mlo, mhi


def _box_distance(pts, lo, hi, mask):
    d = box_signed_distance(pts[..., None, :], lo, hi)
    return jnp.min(jnp.where(mask, d, jnp.inf), -1)


def _clearance(pts, case, merged=False):
    d = _box_distance(pts, case.obstacle_lo, case.obstacle_hi, case.obstacle_mask)
    if merged:
        mlo, mhi = _merged_box(case)
        d = jnp.minimum(d, box_signed_distance(pts, mlo, mhi))
    return d


def _gl(n, dtype):
    x, w = np.polynomial.legendre.leggauss(n)
    return jnp.asarray(0.5 * (x + 1), dtype), jnp.asarray(0.5 * w, dtype)


# ---------------------------------------------------------------- certificate


def _swarm_problem(case):
    from ..planning._problem import OBSTACLE_BOX, SwarmProblem

    one = lambda x: jnp.asarray(x)[None]  # noqa: E731
    o = case.obstacle_lo.shape[0]
    return SwarmProblem(
        start=one(case.start),
        goal=one(case.goal),
        start_direction=one(case.start_direction),
        goal_direction=one(case.goal_direction),
        max_curvature=one(case.max_curvature),
        max_torsion=one(case.max_torsion),
        safety_radius=one(case.safety_radius),
        speed=one(case.speed),
        agent_mask=jnp.ones((1,), bool),
        obstacle_kind=jnp.full((o,), OBSTACLE_BOX, jnp.int32),
        obstacle_center=0.5 * (case.obstacle_lo + case.obstacle_hi),
        obstacle_radius=jnp.zeros((o,), case.start.dtype),
        obstacle_lo=case.obstacle_lo,
        obstacle_hi=case.obstacle_hi,
        obstacle_mask=case.obstacle_mask,
        equal_length=jnp.asarray(False),
    )


#: names of :func:`certify_chain`'s margins, in order
MARGIN_NAMES = (
    "curvature",
    "torsion",
    "clearance",
    "climb",
    "separation",
    "continuity",
    "start_curvature",
)


def banked_torsion(curves, max_curvature, t):
    """Torsion where the vehicle banks, ``|τ| min(1, |κ|/κmax)``, at parameters
    ``t`` ``(T,)`` of each curve: shape ``curves.batch_shape + (T,)``.

    The 3D replan's torsion measure: the exact ``max |τ|`` is undefined at
    inflections and unbounded near them (nearly straight pieces, where the
    bank angle is ~0 and the osculating plane's turning is not flown); the
    weight ``|κ|/κmax`` is the fraction of the largest bank.
    """
    _, kap, tau, _ = sampled_geometry(curves, t)
    return jnp.abs(tau) * jnp.minimum(1.0, kap / max_curvature)


def separation_lower_bound(pos, case):
    """Lower bounds ``(N, T - 1)`` on the distance to each other vehicle over
    each interval between the sample times ``case.times`` (own positions
    ``pos`` ``(T, dim)`` there, the others' ``case.others``).

    First order, always: the distance moves at most ``(V + V_j) h`` per
    interval. Second order, where the other's speed and acceleration bound
    are known: the relative position ``e = p - q_j`` has ``|e''| <= A =
    V² κmax + V_j² κmax_j`` while both fly, so it stays within ``A h² / 8`` of
    the chord between its samples, whose distance from the origin is exact;
    an arrival inside the interval (the vehicle stops at its goal: a velocity
    jump) adds at most ``V h - |chord|`` for the vehicle whose sampled chord
    is short of ``V h`` (0 for one held there throughout). The larger bound
    is kept.
    """
    e = pos[None] - case.others  # (N, T, dim)
    dist = safe_norm(e)
    h = jnp.diff(case.times)  # (T - 1,)
    known = jnp.isfinite(case.others_speed) & jnp.isfinite(case.others_accel)
    chord_o = safe_norm(jnp.diff(case.others, axis=1))  # (N, T - 1)
    vmax_est = safe_div(jnp.max(chord_o, axis=1), jnp.max(h, initial=0.0))
    v_o = jnp.where(known, case.others_speed, vmax_est)  # (N,)
    first = 0.5 * (dist[:, 1:] + dist[:, :-1]) - 0.5 * (case.speed + v_o)[:, None] * h
    a, d = e[:, :-1], jnp.diff(e, axis=1)
    frac = jnp.clip(safe_div(-jnp.sum(a * d, -1), jnp.sum(d * d, -1)), 0.0, 1.0)
    to_chord = safe_norm(a + frac[..., None] * d)  # origin to the chord of e

    def stop(v, chord):  # the velocity jump of an arrival inside the interval
        return jnp.where(chord > 0, jax.nn.relu(v * h - chord), 0.0)

    chord_p = safe_norm(jnp.diff(pos, axis=0))  # (T - 1,)
    acc = case.speed**2 * case.max_curvature + jnp.where(known, case.others_accel, 0.0)
    second = to_chord - (
        acc[:, None] * h**2 / 8.0
        + stop(case.speed, chord_p)[None]
        + stop(jnp.where(known, v_o, 0.0)[:, None], chord_o)
    )
    return jnp.where(known[:, None], jnp.maximum(first, second), first)


def certify_chain(curves, seg_mask, case, num_samples=2000):
    """Certify one replanned chain: the planner's exact certificate
    (:func:`phjax.planning.certify`: exact curvature maximum, Lipschitz
    clearance bound, G² joins and end poses; in 3D the torsion is checked
    where the vehicle banks, ``|τ| min(1, |κ|/κmax) <= τmax`` on dense samples,
    because the exact max ``|τ|`` is unbounded near inflections) plus the
    start-curvature match, the climb angle (dense samples) and separation
    from the other vehicles (their positions at ``case.times``; Lipschitz
    bound in time).

    Returns:
        ``(margins (7,) in the order of MARGIN_NAMES, energy, length)``.
    """
    from .. import evaluate
    from ..planning._certify import certify
    from ..planning._costs import bending_energy_fixed

    dtype = case.start.dtype
    cert = certify(
        jax.tree_util.tree_map(lambda x: x[None], curves),
        seg_mask[None],
        _swarm_problem(case),
        num_samples=num_samples,
    )
    k0, _ = end_curvature_vectors(curves)
    start_jump = safe_norm(k0[0] - case.start_curvature)
    tol = 1e-6 * case.max_curvature
    t = jnp.linspace(0.0, 1.0, num_samples, dtype=dtype)
    if case.dim == 3:
        u = safe_normalize(evaluate(curves, t, derivative=1))
        climb = jnp.max(jnp.where(seg_mask[:, None], jnp.abs(u[..., 2]), 0.0))
        climb_margin = case.sin_climb - climb
        wt = banked_torsion(curves, case.max_curvature, t)
        wt = jnp.max(jnp.where(seg_mask[:, None], wt, 0.0))
        torsion_margin = case.max_torsion - wt
    else:
        climb_margin = jnp.asarray(jnp.inf, dtype)
        torsion_margin = cert.torsion_margin[0]
    if case.others.shape[0]:
        tt = case.times
        pos = positions_at_times(
            jax.tree_util.tree_map(lambda x: x[None], curves),
            seg_mask[None],
            case.speed[None],
            tt,
        )[0]
        need = case.safety_radius + case.others_radius
        bound = separation_lower_bound(pos, case)  # (N, T - 1)
        sep = jnp.min(
            jnp.where(case.others_mask[:, None], bound - need[:, None], jnp.inf),
            initial=jnp.inf,
        )
    else:
        sep = jnp.asarray(jnp.inf, dtype)
    # G² joins; a chain off its poses (never built so) is not certified either
    ok_ends = cert.endpoint_margin[0] >= 0
    cont = jnp.where(ok_ends, cert.continuity_margin[0], -jnp.inf)
    margins = jnp.stack(
        [
            cert.curvature_margin[0],
            torsion_margin,
            cert.clearance_margin[0],
            climb_margin,
            sep,
            cont,
            tol - start_jump,
        ]
    ).astype(dtype)
    energy = jnp.sum(jnp.where(seg_mask, bending_energy_fixed(curves, 64), 0.0))
    return margins, energy, cert.length[0]


def _feasible(margins):
    ok = jnp.all(margins >= 0) & ~jnp.any(jnp.isnan(margins))
    ok_g1 = jnp.all(margins[:5] >= 0) & ~jnp.any(jnp.isnan(margins[:5]))
    return ok, ok_g1


# ---------------------------------------------------------------- curvature


def _curvature_kernel(case, num_gains=24):
    from .. import arc_length, evaluate
    from ..planning._costs import bending_energy_fixed

    dtype = case.start.dtype
    chord = safe_norm(case.goal - case.start)
    g = jnp.exp(jnp.linspace(jnp.log(0.25), jnp.log(6.0), num_gains, dtype=dtype))
    g0, g1 = (x.ravel() for x in jnp.meshgrid(g, g, indexing="ij"))
    d0 = (g0 * chord)[:, None] * case.start_direction
    d1 = (g1 * chord)[:, None] * case.goal_direction
    n = g0.shape[0]
    p0 = jnp.broadcast_to(case.start, (n, case.dim))
    p1 = jnp.broadcast_to(case.goal, (n, case.dim))
    curves = _segment(p0, d0, p1, d1)
    t = jnp.linspace(0.0, 1.0, 100, dtype=dtype)
    clr = jnp.min(_clearance(evaluate(curves, t), case, merged=True), -1)
    clear = clr >= case.safety_radius
    e = bending_energy_fixed(curves, 32)
    e = jnp.where(jnp.isfinite(e), e, jnp.inf)
    viol = jax.nn.relu(case.safety_radius - clr)
    best = jnp.where(
        jnp.any(clear), jnp.argmin(jnp.where(clear, e, jnp.inf)), jnp.argmin(viol)
    )
    one = jax.tree_util.tree_map(lambda x: x[best], curves)
    del arc_length
    chain = _stack(one)
    return chain, jnp.arange(K) < 1, jnp.asarray(n, jnp.int32), 9


# ---------------------------------------------------------------- thesis


def _thesis_pose(case):
    """Eqs 6.22–6.23 (cluster as one box, its enclosing circle/sphere)."""
    mlo, mhi = _merged_box(case)
    c = 0.5 * (mlo + mhi)
    r_d = 0.5 * safe_norm(mhi - mlo)
    big_r = r_d + case.safety_radius  # eq 6.11
    d = safe_norm(c - case.start)  # eq 6.18
    iwp = c + safe_div(big_r, d) * (c - case.start)
    h0 = jnp.arctan2(case.start_direction[1], case.start_direction[0])
    lo = jnp.where(jnp.cos(h0) >= 0, 0.5 * jnp.pi, -0.5 * jnp.pi)  # §6.4.2.2
    return iwp, lo


def _heading_dir(theta, dim):
    u = jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    if dim == 3:
        u = jnp.concatenate([u, jnp.zeros_like(u[..., :1])], -1)
    return u


def _thesis_kernel(case, num_headings=16, num_scales=12):
    from .. import classify_shape, evaluate

    dtype = case.start.dtype
    dim = case.dim
    iwp, lo = _thesis_pose(case)
    theta = lo + (jnp.arange(num_headings, dtype=dtype) + 0.5) * jnp.pi / num_headings
    u = _heading_dir(theta, dim)  # (H, dim)
    s = jnp.exp(jnp.linspace(0.0, jnp.log(4.0), num_scales, dtype=dtype))
    c1 = safe_norm(iwp - case.start)
    c2 = safe_norm(case.goal - iwp)
    hh, ss = theta.shape[0], s.shape[0]
    shp = (hh, ss, dim)
    sc = s[None, :, None]
    p0 = jnp.broadcast_to(case.start, shp)
    d0 = jnp.broadcast_to(sc * c1 * case.start_direction, shp)
    p1 = jnp.broadcast_to(iwp, shp)
    d1 = jnp.broadcast_to(sc * c1 * u[:, None, :], shp)
    first = _segment(p0, d0, p1, d1)  # (H, S)
    second = _segment(
        jnp.broadcast_to(iwp, (hh, dim)),
        c2 * u,
        jnp.broadcast_to(case.goal, (hh, dim)),
        jnp.broadcast_to(c2 * case.goal_direction, (hh, dim)),
    )  # (H,)
    t = jnp.linspace(0.0, 1.0, 100, dtype=dtype)
    clr1 = jnp.min(_clearance(evaluate(first, t), case, merged=True), -1)
    clr2 = jnp.min(_clearance(evaluate(second, t), case, merged=True), -1)
    _, k1, _, e1 = sampled_geometry(first, t)
    _, k2, _, e2 = sampled_geometry(second, t)
    ok1 = (clr1 >= case.safety_radius) & (jnp.max(k1, -1) <= case.max_curvature)
    ok2 = (clr2 >= case.safety_radius) & (jnp.max(k2, -1) <= case.max_curvature)
    if dim == 2:
        ok1 &= classify_shape(first).kind == 0
        ok2 &= classify_shape(second).kind == 0
    ok = ok1 & ok2[:, None]
    from ..planning._costs import bending_energy_fixed

    energy = bending_energy_fixed(first, 32) + bending_energy_fixed(second, 32)[:, None]
    energy = jnp.where(jnp.isfinite(energy), energy, jnp.inf)
    # per heading: the first scale (curvature increase) that clears
    idx = jnp.arange(ss)
    first_ok = jnp.min(jnp.where(ok, idx, ss), -1)  # (H,)
    found = first_ok < ss
    e_at = jnp.take_along_axis(energy, jnp.minimum(first_ok, ss - 1)[:, None], -1)[:, 0]
    viol = jax.nn.relu(case.safety_radius - jnp.minimum(clr1, clr2[:, None]))
    viol = viol + jax.nn.relu(jnp.max(k1, -1) / case.max_curvature - 1.0)
    h_best = jnp.where(
        jnp.any(found),
        jnp.argmin(jnp.where(found, e_at, jnp.inf)),
        jnp.argmin(jnp.min(viol, -1)),
    )
    s_best = jnp.where(jnp.any(found), first_ok[h_best], jnp.argmin(viol[h_best]))
    a = jax.tree_util.tree_map(lambda x: x[h_best, s_best], first)
    b = jax.tree_util.tree_map(lambda x: x[h_best], second)
    iters = (s_best + 1).astype(jnp.int32)
    return _stack(a, b), jnp.arange(K) < 2, iters, ROUTE_NAMES.index("thesis")


# ---------------------------------------------------------------- gradient


def _params_from_x(x, case):
    """The :class:`ChainParams` of the solve's variables (free angles zero
    where ``x`` has none)."""
    chord = safe_norm(case.goal - case.start)
    return ChainParams(
        log_gains=x["lg"],
        node_position=case.start + chord * x["pos"],
        node_angles=x["ang"],
        node_log_magnitude=x["logm"],
        free_angles=x["free"] if "free" in x else jnp.zeros((K, 2), chord.dtype),
    )


def _chain_from_x(x, case, branch=None):
    return traced_chain(
        _params_from_x(x, case),
        case.start,
        case.start_direction,
        case.goal,
        case.goal_direction,
        jnp.asarray(K),
        branch,
    )


def _dubins_guide(case):
    """Lead-in and node poses on the horizontal Dubins path from the current
    pose to the goal (radius ``DUBINS_RADIUS / κmax``): the lead-in halfway
    along its first piece, the node halfway along its second; height (3D)
    linear in arc length. The guide for goals behind the vehicle, where the
    chord-based initialisations start a U-turn from a straight lead-in.

    Returns ``(lead, lead_direction, node, node_direction)``, each ``(dim,)``."""
    from ..planning._dubins import _WORD_TURNS, _advance, _shortest_one

    sg = jax.lax.stop_gradient
    st, gl = sg(case.start), sg(case.goal)
    u0, u1 = sg(case.start_direction), sg(case.goal_direction)
    dtype = st.dtype
    h0 = jnp.arctan2(u0[1], u0[0])  # inputs held constant: no gradient
    h1 = jnp.arctan2(u1[1], u1[0])
    rho = DUBINS_RADIUS / sg(case.max_curvature)
    pose0 = jnp.stack([st[0], st[1], h0])
    pieces, word = _shortest_one(pose0, jnp.stack([gl[0], gl[1], h1]), rho)
    pieces = jnp.where(jnp.isfinite(pieces), pieces, 0.0)
    turns = jnp.asarray(_WORD_TURNS)[word]
    lead = _advance(pose0, turns[0], 0.5 * pieces[0], rho)
    p1 = _advance(pose0, turns[0], pieces[0], rho)
    node = _advance(p1, turns[1], 0.5 * pieces[1], rho)
    total = jnp.sum(pieces)
    climb = safe_div(gl[2:] - st[2:], total)  # (dim - 2,): empty in 2D

    def lift(pose, s):
        xyz = jnp.concatenate([pose[:2], st[2:] + s * (gl[2:] - st[2:])])
        d = jnp.concatenate([jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])]), climb])
        return xyz.astype(dtype), safe_normalize(d).astype(dtype)

    frac_lead = safe_div(0.5 * pieces[0], total)
    frac_node = safe_div(pieces[0] + 0.5 * pieces[1], total)
    (a, da), (b, db) = lift(lead, frac_lead), lift(node, frac_node)
    return a, da, b, db


def _initial_points(case):
    """``(B, dim)`` node positions, ``(B, dim)`` node directions, ``(B,)`` route
    codes, ``(B,)`` validity (corridors need two real obstacles), and the
    lead-in nodes' positions and directions ``(B, dim)``: straight ahead
    along the current heading, plus for the sideways and over/under nodes a
    copy whose lead-in lies on the way to the node, aimed at it (the Dubins
    guide has its own)."""
    dim = case.dim
    dtype = case.start.dtype
    lo, hi, m = case.obstacle_lo, case.obstacle_hi, case.obstacle_mask
    p = case.primary
    mlo, mhi = _merged_box(case)
    c = 0.5 * (mlo + mhi)
    r = 0.5 * safe_norm(mhi - mlo)
    chord_v = case.goal - case.start
    chord_u = safe_normalize(chord_v)
    n2 = safe_normalize(jnp.stack([-chord_v[1], chord_v[0]]))
    nrm = jnp.concatenate([n2, jnp.zeros((dim - 2,), dtype)])
    # the obstacle centre projected on the chord, offset sideways
    s = jnp.clip(jnp.dot(c - case.start, chord_u), 0.15, 0.85 * safe_norm(chord_v))
    base = case.start + s * chord_u
    off = jnp.dot(c - base, nrm)
    rs = case.safety_radius
    iwp, lo_h = _thesis_pose(case)
    h_mid = lo_h + 0.5 * jnp.pi
    pts = [iwp]
    dirs = [safe_normalize(case.goal - iwp)]
    codes = [0]
    for sign, wide, code in ((1, 1.0, 1), (-1, 1.0, 2), (1, 1.6, 3), (-1, 1.6, 4)):
        q = base + (off + sign * wide * (r + 1.5 * rs)) * nrm
        pts.append(q)
        dirs.append(chord_u)
        codes.append(code)
    pts.append(case.start + 0.5 * chord_v)
    dirs.append(chord_u)
    codes.append(5)
    if dim == 3:
        ez = jnp.array([0.0, 0.0, 1.0], dtype)
        half = 0.5 * (mhi[2] - mlo[2])
        for sign, code in ((1, 6), (-1, 7)):
            q = base.at[2].set(c[2] + sign * (half + 1.5 * rs))
            pts.append(q)
            dirs.append(safe_normalize(chord_u + 0.0 * ez))
            codes.append(code)
    del h_mid
    valid = [jnp.asarray(True)] * len(pts)
    o = lo.shape[0]
    centers = 0.5 * (lo + hi)
    for i in range(o):
        for j in range(i + 1, o):
            pts.append(0.5 * (centers[i] + centers[j]))
            dirs.append(chord_u)
            codes.append(_CORRIDOR)
            valid.append(m[i] & m[j])
    del p
    # two lead-in rules: straight ahead along the current heading (it keeps
    # the current curvature's turn), and for the sideways and over/under
    # nodes also one on the way to the node, aimed at it (the first segment
    # turns towards the avoidance point). With the straight lead-in alone a
    # pop-up dead ahead of a straight leg leaves the middle segment an S with
    # large curvature jumps at both joins, and the solve fails or loops
    # (README, batch (c)); with the aimed one alone a replan from a curving
    # flight is longer (avoid-table-6-1 in flight: 42.2 m against 38.7 m).
    leads = [case.start + 0.2 * safe_norm(q - case.start) * case.start_direction
             for q in pts]
    lead_dirs = [case.start_direction] * len(pts)
    for i in [i for i, c in enumerate(codes) if c in _AIMED]:
        pts.append(pts[i])
        dirs.append(dirs[i])
        codes.append(codes[i])
        valid.append(valid[i])
        leads.append(case.start + LEAD_FRACTION * (pts[i] - case.start))
        lead_dirs.append(safe_normalize(pts[i] - case.start))
    a, da, b, db = _dubins_guide(case)
    pts.append(b)
    dirs.append(db)
    codes.append(_DUBINS)
    valid.append(jnp.asarray(True))
    leads.append(a)
    lead_dirs.append(da)
    pts = jnp.stack(pts)
    valid = jnp.stack(valid)
    pts = jnp.where(valid[:, None], pts, case.start + 0.5 * chord_v)
    return (
        pts,
        jnp.stack(dirs),
        jnp.asarray(codes, jnp.int32),
        valid,
        jnp.stack(leads),
        jnp.stack(lead_dirs),
    )


def _x0(case, point, direction, lead, lead_direction):
    """Initial variables: the lead-in node ``lead`` with tangent
    ``lead_direction`` (it absorbs the G² start condition), then the avoidance
    node ``point`` with tangent ``direction``."""
    chord = safe_norm(case.goal - case.start)
    unit = chord / K  # the chain's magnitude unit L0
    m0 = safe_norm(lead - case.start) / unit
    m1 = safe_norm(point - lead) / unit
    m2 = safe_norm(case.goal - point) / unit
    clip = lambda v: jnp.log(jnp.clip(v, 0.05, 20.0))  # noqa: E731
    x = {
        "pos": (jnp.stack([lead, point]) - case.start) / chord,
        "ang": jnp.stack(
            [angles_of_direction(lead_direction), angles_of_direction(direction)]
        ),
        "logm": clip(jnp.stack([0.5 * (m0 + m1), 0.5 * (m1 + m2)])),
        "lg": clip(jnp.stack([m0, m2])),
    }
    if case.dim == 3:
        # free angles (the chain's convention) of the minimum-energy
        # interpolants of the initial chain (planar data then give planar,
        # torsion-free segments)
        from .. import spatial_hermite
        from ..planning._chain import (
            segment_endpoints,
            spatial_chain_angles,
            spatial_segment_roots,
        )

        params = _params_from_x(x, case)
        ends = [
            jax.lax.stop_gradient(e)
            for e in segment_endpoints(
                params,
                case.start,
                case.start_direction,
                case.goal,
                case.goal_direction,
                jnp.asarray(K),
            )
        ]
        roots = spatial_segment_roots(
            params, case.start_direction, case.goal_direction, jnp.asarray(K)
        )
        x["free"] = spatial_chain_angles(spatial_hermite(*ends).preimage, roots)
    return x


def _constraint_fns(case, cfg, branch):
    """Objective, inequalities (``<= 0``) and equalities of the gradient solve.

    Energy by Gauss–Legendre; constraints on ``2 num_samples`` uniform samples
    per segment. The clearance demand adds the sag between samples,
    ``(σ h / 2)^2 / (2 Rs)`` (a chord of length ``σ h`` passing a corner), so
    that the dense certificate passes.
    """
    from .. import arc_length, evaluate

    dtype = case.start.dtype
    tg, wg = _gl(cfg.num_samples, dtype)
    mc = 2 * cfg.num_samples
    tc = jnp.linspace(0.0, 1.0, mc, dtype=dtype)
    hc = 1.0 / (mc - 1)
    chord = safe_norm(case.goal - case.start)
    rs = case.safety_radius
    scale = jnp.maximum(rs, 0.02 * chord)
    kmax = case.max_curvature * (1.0 - cfg.curvature_slack)
    allseg = jnp.ones((1, K), bool)

    def terms(x):
        """``(objective, inequality, equality)`` from one chain evaluation."""
        curves = _chain_from_x(x, case, branch)[0]
        _, _, _, dens = sampled_geometry(curves, tg)
        energy = jnp.sum(dens * wg)
        length = jnp.sum(arc_length(curves))
        f = energy * chord + cfg.length_weight * length / chord
        pts, kap, tau, _ = sampled_geometry(curves, tc)
        d1 = evaluate(curves, tc, derivative=1)
        sig = safe_norm(d1)
        sag = (0.5 * sig * hc) ** 2 / (2.0 * rs)
        clr = _clearance(pts, case)
        out = [
            ((1.0 + cfg.clearance_slack) * rs + sag - clr).ravel() / scale,
            (kap / kmax - 1.0).ravel(),
        ]
        if case.dim == 3:
            tmax = case.max_torsion * (1.0 - cfg.curvature_slack)
            # robust (bounded growth) form: torsion is huge near inflections
            wt = jnp.abs(tau) * jnp.minimum(1.0, kap / case.max_curvature)
            xt = jax.nn.relu(wt / tmax - 1.0)
            out.append((xt / (1.0 + xt)).ravel())
            u = safe_div(d1, sig[..., None])
            out.append((jnp.abs(u[..., 2]) - 0.98 * case.sin_climb).ravel())
        if case.others.shape[0]:
            pos = positions_at_times(
                jax.tree_util.tree_map(lambda a: a[None], curves),
                allseg,
                case.speed[None],
                case.times,
            )[0]
            # room for the certificate's second-order bound between samples
            acc = case.speed**2 * case.max_curvature + jnp.where(
                jnp.isfinite(case.others_accel), case.others_accel, 0.0
            )
            h = jnp.max(jnp.diff(case.times), initial=0.0)
            need = 1.05 * (rs + case.others_radius) + acc * h**2 / 8.0
            dist = safe_norm(pos[None] - case.others)
            g = jnp.where(case.others_mask[:, None], need[:, None] - dist, -1.0)
            out.append(g.ravel() / scale)
        k0, _ = end_curvature_vectors(curves)
        jump = joint_curvature_jumps(
            jax.tree_util.tree_map(lambda a: a[None], curves), allseg
        )[0]
        h = jnp.concatenate([(k0[0] - case.start_curvature), jump.ravel()]) * chord
        return f, jnp.concatenate(out), h

    def objective(x):
        return terms(x)[0]

    def inequality(x):
        return terms(x)[1]

    def equality(x):
        return terms(x)[2]

    return objective, inequality, equality, terms


def _project_equalities(x, equality, steps=6):
    """Gauss–Newton minimum-norm steps onto ``equality(x) = 0``."""
    z, unravel = ravel_pytree(x)
    h = lambda y: equality(unravel(y))  # noqa: E731
    eye_eps = 1e-12 if jnp.finfo(z.dtype).eps < 1e-10 else 1e-6

    def body(_, y):
        r = h(y)
        jac = jax.jacfwd(h)(y)
        a = jac @ jac.T + eye_eps * jnp.eye(r.shape[0], dtype=y.dtype)
        step = jac.T @ jnp.linalg.solve(a, r)
        y2 = y - step
        return jnp.where(jnp.all(jnp.isfinite(y2)), y2, y)

    return unravel(jax.lax.fori_loop(0, steps, body, z))


def _lm_schedule(cfg, dtype):
    """The penalty continuation ``ρ_0 .. ρ_{num_steps - 1}`` (geometric) and the
    damping floor (float32: a smaller final penalty and a larger floor keep
    ``JᵀJ`` solvable)."""
    single = jnp.finfo(dtype).eps > 1e-10
    p_end = jnp.minimum(cfg.penalty_end, 1e4) if single else cfg.penalty_end
    lam_min = 1e-4 if single else 1e-9
    rhos = jnp.exp(
        jnp.linspace(jnp.log(cfg.penalty_start), jnp.log(p_end), cfg.num_steps)
    ).astype(dtype)
    return rhos, lam_min


def _lm_residual(terms, unravel):
    def resid(z, rho):
        f, g, h = terms(unravel(z))
        sr = jnp.sqrt(rho)
        return jnp.concatenate(
            [jnp.sqrt(jnp.maximum(f, 0.0))[None], sr * jax.nn.relu(g), sr * h]
        )

    def cost(z, rho):
        r = resid(z, rho)
        c = jnp.sum(r * r)
        return jnp.where(jnp.isfinite(c), c, jnp.inf)

    return resid, cost


def _lm_steps(terms, unravel, z0, lam0, rhos, lam_min):
    """Levenberg–Marquardt on ``[sqrt(objective), sqrt(ρ) relu(g), sqrt(ρ) h]``,
    one step per ``ρ`` of ``rhos``; each step tries two dampings at once and
    keeps the best decrease. Returns ``(z, λ)``."""
    resid, cost = _lm_residual(terms, unravel)
    dtype = z0.dtype
    n = z0.shape[0]
    damp = jnp.asarray([0.2, 5.0], dtype)

    def step(carry, rho):
        z, lam = carry
        r = resid(z, rho)
        jac = jax.jacfwd(resid)(z, rho)
        jtj = jac.T @ jac
        grad = jac.T @ r
        c0 = jnp.sum(r * r)

        def trial(mult):
            a = jtj + (lam * mult) * (
                jnp.diag(jnp.diag(jtj)) + 1e-9 * jnp.eye(n, dtype=dtype)
            )
            dz = -jnp.linalg.solve(a, grad)
            dz = jnp.where(jnp.all(jnp.isfinite(dz)), dz, 0.0)
            return z + dz, cost(z + dz, rho)

        zs, cs = jax.vmap(trial)(damp)
        i = jnp.argmin(cs)
        better = cs[i] < c0
        z2 = jnp.where(better, zs[i], z)
        lam2 = jnp.where(better, lam * damp[i] * 0.5, lam * 10.0)
        lam2 = jnp.clip(lam2, lam_min, 1e9)
        return (z2, lam2), None

    (z, lam), _ = jax.lax.scan(step, (z0, lam0), rhos)
    return z, lam


def _lm_solve(terms, x0, cfg):
    """Penalty-continuation Levenberg–Marquardt (all ``num_steps`` steps on one
    initialisation; the kernel itself screens, see :func:`_gradient_kernel`)."""
    z0, unravel = ravel_pytree(x0)
    rhos, lam_min = _lm_schedule(cfg, z0.dtype)
    z, _ = _lm_steps(terms, unravel, z0, jnp.asarray(1e-2, z0.dtype), rhos, lam_min)
    return unravel(z), jnp.asarray(cfg.num_steps, jnp.int32)


def _gradient_kernel(case, cfg: GradientConfig):
    """Several initialisations, screened: every one takes the first
    ``screen_steps`` LM steps of the penalty continuation, the ``num_starts``
    of least penalised cost then take the remaining steps (``solver="lm"``);
    the ``top`` best by sampled feasibility and objective go to the certificate.
    ``solver="auglag"`` solves every initialisation fully."""
    pts, dirs, codes, valid, leads, lead_dirs = _initial_points(case)
    x0 = jax.vmap(lambda p, d, a, da: _x0(case, p, d, a, da))(pts, dirs, leads,
                                                               lead_dirs)
    branches = jax.vmap(lambda x: _chain_from_x(x, case)[1])(x0)
    n_init = codes.shape[0]

    def fns(branch):
        return _constraint_fns(case, cfg, branch)

    def finish(xs, branch):
        _, _, eq, terms = fns(branch)
        xs = _project_equalities(xs, eq)
        curves, _ = _chain_from_x(xs, case, branch)
        f, g, _ = terms(xs)
        return curves, jnp.max(jax.nn.relu(g)), f

    if cfg.solver == "auglag":
        from ..planning._auglag import minimize_constrained

        al = _al_default() if cfg.al is None else cfg.al

        def solve_al(x, branch):
            obj, ineq, eq, _ = fns(branch)
            res = minimize_constrained(obj, x, inequality=ineq, equality=eq, config=al)
            return res.x, res.iterations

        xs, iters = jax.vmap(solve_al)(x0, branches)
        total_iters = jnp.sum(iters)
        keep = jnp.arange(n_init)
    elif cfg.solver == "lm":
        z0 = jax.vmap(lambda x: ravel_pytree(x)[0])(x0)
        unravel = ravel_pytree(jax.tree_util.tree_map(lambda a: a[0], x0))[1]
        dtype = z0.dtype
        rhos, lam_min = _lm_schedule(cfg, dtype)
        n_screen = max(1, min(cfg.screen_steps, cfg.num_steps))
        n_keep = max(1, min(cfg.num_starts, n_init))
        lam0 = jnp.full((n_init,), 1e-2, dtype)

        def run(z, lam, branch, rr):
            return _lm_steps(fns(branch)[3], unravel, z, lam, rr, lam_min)

        if n_keep < n_init:
            z1, lam1 = jax.vmap(lambda z, lm, b: run(z, lm, b, rhos[:n_screen]))(
                z0, lam0, branches
            )
            rho_s = rhos[n_screen - 1]
            c1 = jax.vmap(lambda z, b: _lm_residual(fns(b)[3], unravel)[1](z, rho_s))(
                z1, branches
            )
            c1 = jnp.where(valid & jnp.isfinite(c1), c1, jnp.inf)
            keep = jnp.argsort(c1)[:n_keep]
            rest = rhos[n_screen:]
            total_iters = n_init * n_screen + n_keep * rest.shape[0]
        else:
            z1, lam1, keep, rest = z0, lam0, jnp.arange(n_init), rhos
            total_iters = n_init * cfg.num_steps
        take = lambda a: a[keep]  # noqa: E731
        z2, _ = jax.vmap(lambda z, lm, b: run(z, lm, b, rest))(
            take(z1), take(lam1), take(branches)
        )
        xs = jax.vmap(unravel)(z2)
        branches, codes, valid = take(branches), take(codes), take(valid)
    else:
        raise ValueError(f"`solver` must be 'lm' or 'auglag', got {cfg.solver!r}")
    curves, viol, score = jax.vmap(finish)(xs, branches)
    viol = jnp.where(valid & jnp.isfinite(viol), viol, jnp.inf)
    score = jnp.where(jnp.isfinite(score), score, jnp.inf)
    # rank: sampled-feasible first (by objective), then by violation
    rank_key = jnp.where(viol <= 1e-6, score, 1e6 + viol)
    top = min(cfg.top, rank_key.shape[0])
    order = jnp.argsort(rank_key)[:top]
    picked = jax.tree_util.tree_map(lambda a: a[order], curves)
    return (
        picked,
        jnp.ones((top, K), bool),
        jnp.asarray(total_iters, jnp.int32),
        codes[order],
        jnp.isfinite(rank_key[order]),
    )


def propose(case, cfg: GradientConfig, method: str):
    """Candidate chains of one method, best first: ``(curves (C, K), masks (C, K),
    iterations, routes (C,), usable (C,))`` with ``C = cfg.top``."""
    if method == "gradient":
        return _gradient_kernel(case, cfg)
    if method == "thesis":
        chain, segm, iters, route = _thesis_kernel(case)
    elif method == "curvature":
        chain, segm, iters, route = _curvature_kernel(case)
    else:
        raise ValueError(
            f"`method` must be 'curvature', 'thesis' or 'gradient', got {method!r}"
        )
    c = cfg.top
    rep = lambda a: jnp.broadcast_to(a, (c,) + a.shape)  # noqa: E731
    return (
        jax.tree_util.tree_map(rep, chain),
        rep(segm),
        jnp.asarray(iters, jnp.int32),
        jnp.full((c,), route, jnp.int32),
        jnp.arange(c) < 1,
    )


def certify_candidates(curves, masks, usable, case, num_samples: int = 2000):
    """Certify candidates ``(C, K)`` in order and pick the first feasible one
    (else the least violating): dict of the chosen chain, its margins and the
    count of certified candidates among those checked. The candidates come
    best first, so the loop stops at the first that certifies (unbatched: the
    rest are never certified; under ``vmap`` until every case has one)."""
    c = masks.shape[0]
    dtype = case.start.dtype

    def check(i):
        pick = jax.tree_util.tree_map(lambda a: a[i], curves)
        return certify_chain(pick, masks[i], case, num_samples)

    def cond(state):
        i, found = state[0], state[1]
        return (i < c) & ~found

    def body(state):
        i, _, margins, energy, length = state
        m, e, ln = check(i)
        ok = _feasible(m)[0] & usable[i]
        return (
            i + 1,
            ok,
            margins.at[i].set(m),
            energy.at[i].set(e),
            length.at[i].set(ln),
        )

    init = (
        jnp.asarray(0, jnp.int32),
        jnp.asarray(False),
        jnp.full((c, len(MARGIN_NAMES)), -jnp.inf, dtype),
        jnp.full((c,), jnp.inf, dtype),
        jnp.full((c,), jnp.inf, dtype),
    )
    n_checked, _, margins, energy, length = jax.lax.while_loop(cond, body, init)
    checked = jnp.arange(c) < n_checked
    ok = jax.vmap(lambda m: _feasible(m)[0])(margins) & usable & checked
    cviol = jnp.sum(jax.nn.relu(-jnp.where(jnp.isfinite(margins), margins, -1e9)), -1)
    cviol = jnp.where(usable & checked, cviol, jnp.inf)
    best = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmin(cviol))
    take = lambda a: a[best]  # noqa: E731
    return {
        "curves": jax.tree_util.tree_map(take, curves),
        "segment_mask": masks[best],
        "margins": margins[best],
        "energy": energy[best],
        "length": length[best],
        "best": best.astype(jnp.int32),
        "certified_candidates": jnp.sum(ok).astype(jnp.int32),
    }


def full_config(cfg: GradientConfig) -> GradientConfig:
    """``cfg`` without its quick first pass."""
    return dataclasses.replace(cfg, quick=None)


def replan_kernel(case, cfg: GradientConfig, method: str):
    """One replan pass (unbatched; ``jax.vmap`` over cases, ``jax.jit`` the
    caller) with exactly ``cfg``'s settings (``cfg.quick`` is not looked at: the
    callers escalate, :func:`phjax.avoidance.replan_avoidance`): :func:`propose`
    then :func:`certify_candidates`, plus ``iterations``, ``route`` (index into
    :data:`ROUTE_NAMES`) and the chosen chain's exact per-segment
    ``segment_length``, ``segment_energy`` (accurate graded rule) and
    ``segment_max_curvature`` (masked segments excluded by the caller)."""
    from .. import arc_length, bending_energy, max_curvature

    curves, masks, iters, routes, usable = propose(case, cfg, method)
    out = certify_candidates(curves, masks, usable, case, cfg.certify_samples)
    out["iterations"] = iters
    out["route"] = routes[out["best"]]
    chosen = out["curves"]
    out["segment_length"] = arc_length(chosen)
    out["segment_energy"] = bending_energy(chosen)
    out["segment_max_curvature"] = max_curvature(chosen)
    return out


def pass_configs(cfg: GradientConfig, method: str) -> tuple:
    """The passes of a replan, in order: the quick pass then the full solve
    (gradient with ``cfg.quick``), else ``cfg`` alone. A later pass runs only
    when the earlier one did not certify."""
    if method == "gradient" and cfg.quick is not None:
        return (cfg.quick, full_config(cfg))
    return (full_config(cfg),)
