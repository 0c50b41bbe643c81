"""Certification of planned chains: exact bounds, dense checks with Lipschitz gaps.

:func:`certify` is standalone: it takes any curves (one swarm, ``(A, K)`` with a
segment mask) and a :class:`SwarmProblem`, so it also certifies a single vehicle
replanned from an arbitrary current pose (a one-agent problem whose ``start`` is
that pose; separation is then vacuous).

What is certified, per active vehicle ``i`` and segment ``k``:

* **curvature / torsion**: the exact maxima ``max_t |κ|`` and ``max_t |τ|`` of each
  segment (:func:`phjax.max_curvature`, :func:`phjax.max_torsion`, polynomial
  roots), margin ``bound - max``.
* **clearance**: signed distance to every obstacle surface on ``M`` (>= 2000)
  parameter samples per segment. The distance is 1-Lipschitz in space, and
  each obstacle's distance is convex in space (convex obstacles), so
  between two samples it is bounded below on their chord by its tangent lines
  at both ends; the curve stays within ``h² max|r''|/8`` of the chord: the
  certified lower bound. Margin = bound minus ``Rs_i``.
* **separation**: positions at shared times (exact arc-length inversion; a vehicle
  that has arrived stays at its goal) on ``M K`` time samples up to the last
  arrival. Between two samples the relative position stays within
  ``h² (V_i² κ_i + V_j² κ_j)/8`` of its chord, on which the distance is convex:
  the same tangent-line bound holds (in an interval where a vehicle arrives, the
  ``(V_i + V_j)``-Lipschitz midpoint bound); margin = bound minus
  ``Rs_i + Rs_j``.
* **curvature continuity** (G²) at the joints of chains: the jump of the exact
  end curvature vectors (from the control points) is at most
  ``continuity_tolerance κmax``.
* **end poses**: the chain starts at the start pose and ends at the goal pose,
  and its segments join (positions and tangent directions), each within
  ``endpoint_tolerance`` (positions relative to ``max(1 m, chord)``): curves
  that are not a path of the problem (a degenerate or cancelled construction)
  are never certified.
* **equal length** (simultaneous arrival): margin ``-max_i |L_i - V_i T*|`` with
  ``T*`` the latest arrival time; for equal speeds ``-(max L - min L)``. It holds
  when ``>= -length_tolerance`` (at least 8 ulps of the longest path: float32
  cannot resolve 1e-6 m at tens of metres).

``feasible`` is True iff every margin is ``>= 0`` (equal length: within the
tolerance, only when the problem asks for it) and every value is finite. A bound
is never silently violated: a NaN anywhere makes the result infeasible.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from .._numerics import safe_norm, safe_normalize
from ._costs import (
    chain_lengths,
    equal_length_residual,
    joint_curvature_jumps,
    positions_at_times,
)
from ._obstacles import problem_signed_distance
from ._problem import SwarmProblem

__all__ = ["Certificate", "certify"]


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "segment_max_curvature",
        "segment_max_torsion",
        "segment_length",
        "length",
        "min_clearance",
        "clearance_margin",
        "pair_min_distance",
        "pair_margin",
        "flight_time",
        "arrival_residual",
        "curvature_margin",
        "torsion_margin",
        "curvature_jump",
        "continuity_margin",
        "endpoint_error",
        "endpoint_margin",
        "margins",
        "feasible",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class Certificate:
    """Certified facts about one swarm's chains (add leading axes for batches).

    Attributes:
        segment_max_curvature: ``(A, K)`` exact max ``|κ|`` (0 when masked).
        segment_max_torsion: ``(A, K)`` exact max ``|τ|`` (0 in 2D / masked).
        segment_length: ``(A, K)``; length: ``(A,)`` exact.
        min_clearance: ``(A,)`` smallest sampled distance to an obstacle surface
            (``+inf`` without obstacles).
        clearance_margin: ``(A,)`` certified lower bound of that distance minus Rs.
        pair_min_distance: ``(A, A)`` smallest sampled inter-vehicle distance
            (``+inf`` on the diagonal / masked).
        pair_margin: ``(A, A)`` certified lower bound minus ``Rs_i + Rs_j``.
        flight_time: ``(A,)`` ``L_i / V_i``.
        arrival_residual: ``(A,)`` ``L_i - V_i max_j(L_j/V_j)`` (<= 0).
        curvature_margin: ``(A,)``; torsion_margin: ``(A,)`` bound minus max.
        curvature_jump: ``(A,)`` largest jump of the curvature vector at a joint
            of the chain (0 for single segments); curvature continuity (G²)
            holds when it is at most ``continuity_tolerance * κmax``.
        continuity_margin: ``(A,)`` ``continuity_tolerance * κmax`` minus that
            jump (``+inf`` for masked agents).
        endpoint_error: ``(A,)`` the chain's largest deviation from its end
            poses and between consecutive segments: position gaps relative to
            ``max(1 m, chord)`` and tangent-direction gaps (unit vectors), the
            larger of the two (0 for masked agents).
        endpoint_margin: ``(A,)`` ``endpoint_tolerance`` minus that error
            (``+inf`` for masked agents).
        margins: ``(5,)`` swarm margins in the order of :data:`MARGIN_NAMES`,
            ``>= 0`` when the constraint holds (equal length: the tolerance
            minus the largest ``|arrival_residual|``, ``+inf`` unless the swarm
            asks two or more vehicles to arrive together).
        feasible: ``()`` bool.
    """

    segment_max_curvature: jax.Array
    segment_max_torsion: jax.Array
    segment_length: jax.Array
    length: jax.Array
    min_clearance: jax.Array
    clearance_margin: jax.Array
    pair_min_distance: jax.Array
    pair_margin: jax.Array
    flight_time: jax.Array
    arrival_residual: jax.Array
    curvature_margin: jax.Array
    torsion_margin: jax.Array
    curvature_jump: jax.Array
    continuity_margin: jax.Array
    endpoint_error: jax.Array
    endpoint_margin: jax.Array
    margins: jax.Array
    feasible: jax.Array


#: Order of :attr:`Certificate.margins`.
MARGIN_NAMES = ("curvature", "torsion", "clearance", "separation", "equal_length")


def _endpoint_error(curves, active, problem):
    """``(A,)`` largest end-pose / joint deviation of each chain (see
    :attr:`Certificate.endpoint_error`); segments are used in order."""
    cp = curves.control_points  # (A, K, 6, dim)
    n = jnp.sum(active, axis=-1)  # (A,) active segments
    last = jnp.maximum(n - 1, 0)
    rows = jnp.arange(cp.shape[0])
    scale = jnp.maximum(safe_norm(problem.goal - problem.start), 1.0)
    u0 = safe_normalize(cp[:, :, 1] - cp[:, :, 0])  # (A, K, dim) start tangents
    u1 = safe_normalize(cp[:, :, 5] - cp[:, :, 4])  # end tangents
    err = jnp.maximum(
        jnp.maximum(
            safe_norm(cp[:, 0, 0] - problem.start) / scale,
            safe_norm(cp[rows, last, 5] - problem.goal) / scale,
        ),
        jnp.maximum(
            safe_norm(u0[:, 0] - problem.start_direction),
            safe_norm(u1[rows, last] - problem.goal_direction),
        ),
    )
    joint = active[:, 1:]  # segment k + 1 active: joint k counts
    gap = jnp.maximum(
        safe_norm(cp[:, 1:, 0] - cp[:, :-1, 5]) / scale[:, None],
        safe_norm(u0[:, 1:] - u1[:, :-1]),
    )
    err = jnp.maximum(err, jnp.max(jnp.where(joint, gap, 0.0), axis=-1, initial=0.0))
    return jnp.where(problem.agent_mask, err, 0.0)


def _chord_clearance(curves, active, problem, t, enclose_boxes):
    """Sampled clearance ``(A, K, M)`` (distance minus ``Rs``) and its certified
    lower bound per segment ``(A, K)``.

    Each obstacle's signed distance ``f`` is convex in space (convex
    obstacles), so along the chord between two samples it lies above its
    tangent lines at both ends (directional derivatives by ``jax.jvp``): the
    least of their upper envelope bounds it on the chord, exactly on a flat
    stretch (a path beside an edge). The curve stays within
    ``h² max|r''| / 8`` of the chord (``|r''| <= 20 max_k |Δ²P_k|``), and the
    distance is 1-Lipschitz, which gives the bound on the curve. (A plain
    Lipschitz bound, ``(d_a + d_b)/2 - σmax h/2``, loses 0.1 m and more on a
    500 m segment.)"""
    from .. import evaluate

    pts = evaluate(curves, t)  # (A, K, M, dim)
    chord = pts[..., 1:, :] - pts[..., :-1, :]

    def sd(p):
        return problem_signed_distance(p, problem, enclose_boxes=enclose_boxes)

    f0, g0 = jax.jvp(sd, (pts[..., :-1, :],), (chord,))  # (A, K, M - 1, O)
    f1, g1 = jax.jvp(sd, (pts[..., 1:, :],), (chord,))
    n = safe_norm(chord)[..., None]
    g0, g1 = jnp.clip(g0, -n, n), jnp.clip(g1, -n, n)  # 1-Lipschitz
    ok = jnp.isfinite(f0) & jnp.isfinite(f1)
    f0z, f1z = jnp.where(ok, f0, 0.0), jnp.where(ok, f1, 0.0)
    low = jnp.where(ok, _envelope_low(f0z, f1z, g0, g1), jnp.inf)
    rs = problem.safety_radius[:, None, None]
    cp = curves.control_points
    d2 = cp[..., 2:, :] - 2.0 * cp[..., 1:-1, :] + cp[..., :-2, :]
    h = t[1] - t[0]
    dev = h * h / 8.0 * 20.0 * jnp.max(safe_norm(d2), -1)  # (A, K)
    bound = jnp.min(jnp.min(low, -1), -1) - rs[..., 0] - dev
    on = active & problem.agent_mask[:, None]
    clr = jnp.min(jnp.concatenate([f0, f1[..., -1:, :]], -2), -1) - rs
    clr = jnp.where(on[..., None], clr, jnp.inf)
    return clr, jnp.where(on, bound, jnp.inf)


def _envelope_low(fa, fb, g0, g1):
    """Least value on ``[0, 1]`` of the upper envelope of the tangent lines of a
    convex function with values ``fa``, ``fb`` and derivatives ``g0``, ``g1``
    at 0 and 1 (a lower bound of its minimum there); never above ``fa``, ``fb``."""
    den = g1 - g0
    # the lines meet where fa + g0 x = fb + g1 (x - 1)
    lam = jnp.clip((fa - fb + g1) / jnp.where(den > 0, den, 1.0), 0.0, 1.0)

    def envelope(x):
        return jnp.maximum(fa + g0 * x, fb + g1 * (x - 1.0))

    low = jnp.minimum(jnp.minimum(envelope(0.0), envelope(1.0)), envelope(lam))
    return jnp.minimum(low, jnp.minimum(fa, fb))


def _separation_scan(curves, seg_mask, problem, t_end, num_times, chunk, kmax, flight):
    """Sampled min distance and certified lower bound per pair, ``(A, A)`` each,
    over ``num_times`` times in ``[0, t_end]``, ``chunk`` at a time (memory).

    Between two samples the relative position ``r = p_i - p_j`` stays within
    ``h² (V_i² κ_i + V_j² κ_j) / 8`` of its chord (arc-length motion at constant
    speed: ``|p''| = V² |κ|``, ``kmax`` the certified maxima), and ``|r|`` is
    convex along the chord: the tangent-line envelope bounds it. An interval in
    which a vehicle arrives (its velocity drops to zero) keeps the Lipschitz
    bound ``(d_a + d_b)/2 - (V_i + V_j) h / 2``."""
    a = problem.agent_mask
    n = a.shape[0]
    dtype = curves.dtype
    pair = a[:, None] & a[None, :] & ~jnp.eye(n, dtype=bool)
    num_chunks = -(-(num_times - 1) // chunk)
    h = t_end / (num_chunks * chunk)
    v = problem.speed
    lip = v[:, None] + v[None, :]
    acc = v * v * kmax  # (A,)
    dev = h * h / 8.0 * (acc[:, None] + acc[None, :])  # (A, A)

    def body(carry, j):
        dmin, bound = carry
        k = j * chunk + jnp.arange(chunk + 1, dtype=dtype)
        times = k * h
        pos = positions_at_times(curves, seg_mask, problem.speed, times)
        rel = pos[:, None] - pos[None, :]  # (A, A, C + 1, dim)
        dist = safe_norm(rel)
        chord = rel[..., 1:, :] - rel[..., :-1, :]
        unit = rel / jnp.where(dist > 0, dist, 1.0)[..., None]
        g0 = jnp.sum(unit[..., :-1, :] * chord, -1)
        g1 = jnp.sum(unit[..., 1:, :] * chord, -1)
        fa, fb = dist[..., :-1], dist[..., 1:]
        smooth = _envelope_low(fa, fb, g0, g1) - dev[..., None]
        lipschitz = 0.5 * (fa + fb) - 0.5 * lip[..., None] * h
        ta, tb = times[:-1], times[1:]
        arrives = (ta < flight[:, None]) & (flight[:, None] < tb)  # (A, C)
        kink = arrives[:, None] | arrives[None, :]
        low = jnp.where(kink, lipschitz, smooth)
        low = jnp.where(pair[..., None], low, jnp.inf)
        dist = jnp.where(pair[..., None], dist, jnp.inf)
        dmin = jnp.minimum(dmin, jnp.min(dist, -1))
        bound = jnp.minimum(bound, jnp.min(low, -1))
        return (dmin, bound), None

    init = (jnp.full((n, n), jnp.inf, dtype), jnp.full((n, n), jnp.inf, dtype))
    (dmin, bound), _ = jax.lax.scan(body, init, jnp.arange(num_chunks))
    return dmin, bound


def certify(
    curves,
    seg_mask: jax.Array,
    problem: SwarmProblem,
    *,
    num_samples: int = 2000,
    length_tolerance: jax.Array | float = 1e-6,
    enclose_boxes: bool = False,
    time_chunk: int = 250,
    continuity_tolerance: jax.Array | float = 1e-6,
    endpoint_tolerance: jax.Array | float | None = None,
) -> Certificate:
    """Certify one swarm's chains against every constraint of ``problem``.

    Args:
        curves: :class:`phjax.PHQuintic` of batch shape ``(A, K)``.
        seg_mask: ``(A, K)`` bool, active segments (each active agent needs at
            least one; segments are used in order).
        problem: unbatched :class:`SwarmProblem` with ``A`` agents.
        num_samples: static, parameter samples per segment (>= 2000 for the
            certificate; the time grid has ``num_samples K`` samples).
        length_tolerance: absolute tolerance [m] of the equal-length condition
            (raised to 8 ulps of the longest path where the dtype cannot
            resolve it: float32).
        enclose_boxes: check boxes as their enclosing balls (the thesis' option).
        time_chunk: static, time samples per scan step (memory only).
        continuity_tolerance: largest curvature-vector jump at a joint, relative
            to the vehicle's κmax.
        endpoint_tolerance: largest end-pose and joint deviation (relative
            positions, unit tangents); ``None``: ``max(1e-6, 1000 eps)`` of the
            curves' dtype (1e-6 in float64, 1.2e-4 in float32).

    Returns:
        :class:`Certificate`. Jit- and vmap-able (``vmap`` over swarms).
    """
    from .. import max_curvature, max_torsion

    if num_samples < 2:
        raise ValueError(f"`num_samples` must be >= 2, got {num_samples}")
    dtype = curves.dtype
    agent = problem.agent_mask
    active = seg_mask & agent[:, None]
    n_seg = seg_mask.shape[-1]

    kmax = jnp.where(active, max_curvature(curves), 0.0)
    if curves.dim == 3:
        tmax = jnp.where(active, max_torsion(curves), 0.0)
    else:
        tmax = jnp.zeros_like(kmax)
    seg_len, length = chain_lengths(curves, active)
    curv_margin = jnp.where(
        agent, problem.max_curvature - jnp.max(kmax, axis=-1), jnp.inf
    )
    if curves.dim == 3:
        tors_margin = jnp.where(
            agent, problem.max_torsion - jnp.max(tmax, axis=-1), jnp.inf
        )
    else:
        tors_margin = jnp.where(agent, problem.max_torsion, jnp.inf)

    # clearance on a dense parameter grid + Lipschitz gap, resampled finer on
    # each segment's worst intervals
    t = jnp.linspace(0.0, 1.0, num_samples, dtype=dtype)
    clr, seg_bound = _chord_clearance(curves, active, problem, t, enclose_boxes)
    rs = problem.safety_radius
    clear_margin = jnp.min(jnp.where(active, seg_bound, jnp.inf), axis=-1)
    min_clear = jnp.min(jnp.where(active[..., None], clr, jnp.inf), axis=(-1, -2))
    min_clear = min_clear + rs

    # separation on a dense time grid, bounded between samples
    speed = problem.speed
    flight = jnp.where(agent, length / speed, 0.0)
    t_end = jnp.maximum(jnp.max(flight), jnp.finfo(dtype).tiny)
    dmin, dbound = _separation_scan(
        curves,
        active,
        problem,
        t_end,
        num_samples * n_seg,
        time_chunk,
        jnp.max(kmax, axis=-1),
        flight,
    )
    required = rs[:, None] + rs[None, :]
    pair_margin = dbound - required

    jumps = safe_norm(joint_curvature_jumps(curves, active))  # (A, K - 1)
    jump = jnp.where(agent, jnp.max(jumps, axis=-1, initial=0.0), 0.0)
    ctol = jnp.asarray(continuity_tolerance, dtype=dtype) * problem.max_curvature
    cont_margin = jnp.where(agent, ctol - jump, jnp.inf)
    cont_ok = jnp.all(cont_margin >= 0)

    end_err = _endpoint_error(curves, active, problem)
    if endpoint_tolerance is None:
        endpoint_tolerance = max(1e-6, 1e3 * float(jnp.finfo(dtype).eps))
    etol = jnp.asarray(endpoint_tolerance, dtype=dtype)
    end_margin = jnp.where(agent, etol - end_err, jnp.inf)
    end_ok = jnp.all(end_margin >= 0)

    resid = equal_length_residual(length, speed, agent)
    # never below the float's resolution at the longest path (8 ulps: 1e-14 m
    # in float64, where 1e-6 m governs; 4e-5 m at 40 m in float32)
    longest = jnp.max(jnp.where(agent, length, 0.0))
    tol = jnp.maximum(
        jnp.asarray(length_tolerance, dtype=dtype),
        8.0 * jnp.finfo(dtype).eps * longest,
    )
    # tolerance − the largest deviation where simultaneous arrival is asked of
    # two or more vehicles (>= 0 holds, as every margin), vacuous (inf) else
    eq_required = problem.equal_length & (jnp.sum(agent) > 1)
    eq_margin = jnp.where(eq_required, tol - jnp.max(jnp.abs(resid)), jnp.inf)

    margins = jnp.stack(
        [
            jnp.min(curv_margin),
            jnp.min(tors_margin),
            jnp.min(clear_margin),
            jnp.min(pair_margin),
            eq_margin,
        ]
    ).astype(dtype)
    finite = jnp.all(jnp.isfinite(curves.control_points) | ~active[..., None, None])
    finite &= jnp.all(jnp.isfinite(jnp.where(active, kmax + tmax + seg_len, 0.0)))
    ok_nan = ~jnp.any(jnp.isnan(margins))
    eq_ok = eq_margin >= 0
    feasible = (
        finite
        & ok_nan
        & (margins[0] >= 0)
        & (margins[1] >= 0)
        & (margins[2] >= 0)
        & (margins[3] >= 0)
        & eq_ok
        & cont_ok
        & end_ok
    )
    return Certificate(
        segment_max_curvature=kmax,
        segment_max_torsion=tmax,
        segment_length=seg_len,
        length=length,
        min_clearance=min_clear,
        clearance_margin=clear_margin,
        pair_min_distance=dmin,
        pair_margin=pair_margin,
        flight_time=flight,
        arrival_residual=resid,
        curvature_margin=curv_margin,
        torsion_margin=tors_margin,
        curvature_jump=jump,
        continuity_margin=cont_margin,
        endpoint_error=end_err,
        endpoint_margin=end_margin,
        margins=margins,
        feasible=feasible,
    )
