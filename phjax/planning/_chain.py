"""Chains of PH quintics through intermediate poses (fixed capacity + mask).

A vehicle's path is a chain of at most ``K`` PH quintic segments (``K`` static).
It uses ``n <= K`` of them (``n`` data, per vehicle): nodes ``0..n`` are the start
pose, ``n - 1`` intermediate poses and the goal pose; segment ``k`` is the Hermite
interpolant from node ``k`` to node ``k + 1``, so the chain is C¹ in the chained
parameter (end derivative of segment ``k`` = start derivative of segment
``k + 1``, the same vector). Curvature continuity (G²) at the joints is not
built in: the solver penalises the jumps (:func:`._costs.joint_curvature_jumps`)
and projects them to zero (:mod:`._project`), and the certificate checks them.

Node derivative vectors are ``d_j = L0 exp(g_j) u_j`` with ``u_j`` a unit
direction (heading, climb for intermediate nodes; the poses' directions at the
ends) and ``L0 = |goal - start| / n`` the magnitude unit (the chord of one
segment for a straight split), so ``g = 0`` is "one chord per segment".

Inactive segments ``k >= n`` are dummies: straight unit-speed segments of length
``L0`` leaving the goal along the goal direction (finite values and gradients);
every cost and check masks them with :func:`segment_mask`.

Axis names: ``segment`` (K), ``dim``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from .._numerics import safe_norm, safe_normalize

__all__ = [
    "ChainParams",
    "build_chain",
    "chain_params_from_curve",
    "direction_of_angles",
    "angles_of_direction",
    "segment_mask",
    "segment_endpoints",
    "segment_roots",
    "spatial_chain_angles",
    "spatial_chain_preimage",
    "spatial_direction_roots",
    "spatial_node_roots",
    "spatial_segment_roots",
    "spatial_split_angles",
]


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "log_gains",
        "node_position",
        "node_angles",
        "node_log_magnitude",
        "free_angles",
    ],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ChainParams:
    """Continuous decision variables of one vehicle's chain (add leading axes to batch).

    Attributes:
        log_gains: ``(2,)`` log end-derivative magnitudes at start and goal, in
            units of ``L0``.
        node_position: ``(K - 1, dim)`` intermediate positions.
        node_angles: ``(K - 1, dim - 1)`` heading (and climb) of the intermediate
            tangents [rad]: heading from +x in xy, climb above the xy plane.
        node_log_magnitude: ``(K - 1,)`` log derivative magnitudes at the
            intermediate nodes (units of ``L0``).
        free_angles: ``(K, 2)`` spatial free angles ``(Δ1, Δ2)`` per segment
            (unused in 2D).
    """

    log_gains: jax.Array
    node_position: jax.Array
    node_angles: jax.Array
    node_log_magnitude: jax.Array
    free_angles: jax.Array

    @property
    def max_segments(self) -> int:
        return self.free_angles.shape[-2]


#: Bound on the log end-derivative magnitudes (units of ``L0``) a chain uses.
LOG_MAGNITUDE_LIMIT = 8.0


def direction_of_angles(angles: jax.Array) -> jax.Array:
    """Unit vectors from ``(..., 1)`` heading or ``(..., 2)`` (heading, climb)."""
    h = angles[..., 0]
    if angles.shape[-1] == 1:
        return jnp.stack([jnp.cos(h), jnp.sin(h)], axis=-1)
    c = angles[..., 1]
    return jnp.stack(
        [jnp.cos(c) * jnp.cos(h), jnp.cos(c) * jnp.sin(h), jnp.sin(c)], axis=-1
    )


def angles_of_direction(u: jax.Array) -> jax.Array:
    """Inverse of :func:`direction_of_angles`: ``(..., dim)`` -> ``(..., dim - 1)``."""
    h = jnp.arctan2(u[..., 1], u[..., 0])
    if u.shape[-1] == 2:
        return h[..., None]
    c = jnp.arctan2(u[..., 2], safe_norm(u[..., :2]))
    return jnp.stack([h, c], axis=-1)


def segment_mask(num_segments: jax.Array, max_segments: int) -> jax.Array:
    """``(..., K)`` bool: segment ``k`` is active iff ``k < num_segments``."""
    return jnp.arange(max_segments) < jnp.asarray(num_segments)[..., None]


def magnitude_unit(start, goal, num_segments) -> jax.Array:
    """``L0 = |goal - start| / n``, ``(...)``."""
    n = jnp.asarray(num_segments).astype(start.dtype)
    return safe_norm(goal - start) / jnp.maximum(n, 1.0)


def segment_endpoints(
    params: ChainParams,
    start: jax.Array,
    start_direction: jax.Array,
    goal: jax.Array,
    goal_direction: jax.Array,
    num_segments: jax.Array,
):
    """Hermite data of every segment of one vehicle's chain.

    Args:
        params: unbatched :class:`ChainParams` with capacity ``K``.
        start, start_direction, goal, goal_direction: ``(dim,)`` (unit directions).
        num_segments: ``()`` int in ``[1, K]``.

    Returns:
        ``(p0, d0, p1, d1)``, each ``(K, dim)``.
    """
    k_max = params.max_segments
    dtype = start.dtype
    n = jnp.asarray(num_segments)
    unit = jax.lax.stop_gradient(magnitude_unit(start, goal, n))
    j = jnp.arange(k_max + 1)  # node index
    inner_pos = jnp.concatenate([start[None], params.node_position, goal[None]], 0)
    inner_dir = jnp.concatenate(
        [
            start_direction[None],
            direction_of_angles(params.node_angles),
            goal_direction[None],
        ],
        0,
    )
    inner_mag = jnp.concatenate(
        [
            params.log_gains[:1],
            params.node_log_magnitude,
            params.log_gains[1:],
        ],
        0,
    )
    # node j < n: inner node j (row j of the arrays above, the goal row is K);
    # node j == n: the goal; node j > n: dummy straight continuation.
    idx = jnp.minimum(j, k_max)
    is_goal = j == n
    after = j > n
    dummy_pos = goal + ((j - n).astype(dtype) * unit)[:, None] * goal_direction
    pos = jnp.where(is_goal[:, None], goal, inner_pos[idx])
    pos = jnp.where(after[:, None], dummy_pos, pos)
    direc = jnp.where((is_goal | after)[:, None], goal_direction, inner_dir[idx])
    logm = jnp.where(is_goal, params.log_gains[1], inner_mag[idx])
    logm = jnp.where(after, 0.0, logm)
    # the goal's end derivative belongs to segment n - 1 only; a dummy segment
    # starts at the goal with unit magnitude (straight, unit speed in L0).
    # clipped: past e^8 L0 the Hermite solution cancels catastrophically (at
    # e^50 its end is off by 1e8 m, at e^710 it overflows to a degenerate curve)
    mag_end = unit * jnp.exp(jnp.clip(logm, -LOG_MAGNITUDE_LIMIT, LOG_MAGNITUDE_LIMIT))
    mag_start = jnp.where(is_goal | after, unit, mag_end)
    d_start = mag_start[:, None] * direc
    d_end = mag_end[:, None] * direc
    return pos[:-1], d_start[:-1], pos[1:], d_end[1:]


def build_chain(
    params: ChainParams,
    start: jax.Array,
    start_direction: jax.Array,
    goal: jax.Array,
    goal_direction: jax.Array,
    num_segments: jax.Array,
    branch: jax.Array | None = None,
):
    """The chain's PH quintic segments for one vehicle.

    Planar segments are one of the four Hermite interpolants: ``branch`` (``(K,)``
    int in 0..3, canonical order of :func:`phjax.planar_hermite`) or, when
    ``None``, the minimum-bending-energy one per segment (32-node energy; the
    selection carries no gradient). Spatial segments are the members
    ``params.free_angles`` of the two-parameter family, in the chain's own
    angle convention (:func:`spatial_chain_preimage`).

    Args:
        params: unbatched :class:`ChainParams`.
        start, start_direction, goal, goal_direction: ``(dim,)``.
        num_segments: ``()`` int.
        branch: optional ``(K,)`` int (planar only).

    Returns:
        ``(curves, branch)``: a :class:`phjax.PHQuintic` of batch shape ``(K,)``
        and the planar branch used (``(K,)`` int; zeros in 3D).
    """
    from .. import PHQuintic

    p0, d0, p1, d1 = segment_endpoints(
        params, start, start_direction, goal, goal_direction, num_segments
    )
    k_max = params.max_segments
    if start.shape[-1] == 2:
        roots = segment_roots(params, start_direction, goal_direction, num_segments)
        if branch is None:
            branch = min_energy_branch(
                *(jax.lax.stop_gradient(x) for x in (p0, d0, p1, d1)),
                roots=jax.lax.stop_gradient(roots),
            )
        s2 = jnp.where(branch < 2, 1.0, -1.0).astype(p0.dtype)
        s1 = jnp.where(branch % 2 == 0, 1.0, -1.0).astype(p0.dtype)
        pre = planar_preimage(p0, d0, p1, d1, s1, s2, roots=roots)
        return PHQuintic.from_preimage(p0, pre), branch
    roots = spatial_segment_roots(params, start_direction, goal_direction, num_segments)
    ang = params.free_angles
    pre = spatial_chain_preimage(p0, d0, p1, d1, ang[:, 0], ang[:, 1], roots)
    return PHQuintic.from_preimage(p0, pre), jnp.zeros((k_max,), dtype=jnp.int32)


#: :func:`build_chain` traced once per argument shapes. The solver builds chains
#: in many places (cost terms, ranking, the constrained solve, polish,
#: projection, the final curves), most under ``vmap`` and ``grad``; XLA inlines
#: a nested ``jit``, so the compiled program is the same and only the tracing
#: is shared.
traced_chain = jax.jit(build_chain)


def planar_preimage(p0, d0, p1, d1, s1, s2, roots=None) -> jax.Array:
    """Preimage ``(*B, 3, 2)`` of the planar Hermite interpolant with root signs
    ``s1`` (on the square root in ``w1``) and ``s2`` (on ``w2``), SPEC_PH §4.2.
    One candidate only (a small graph to differentiate).

    The square roots are chosen so that the preimage is a continuous function
    of the data wherever the optimiser moves it (the principal root jumps
    where its argument crosses the negative real axis, and the interpolant of
    a fixed ``(s1, s2)`` then jumps to another of the four: an optimiser or a
    Newton projection stalls against that wall):

    * ``w0``, ``w2``: ``sqrt|d| u`` with ``roots = (u0, u1)`` ``(*B, 2)`` unit
      roots of the end directions (:func:`segment_roots`: half angles of the
      chain's node headings, continuous in the heading); ``None``: principal
      roots of ``d0``, ``d1`` (fixed data);
    * the root of ``c = 120 Δp - 15 (d0 + d1) + 10 w0 w2`` is taken relative to
      the unit root ``u`` of ``w0 + w2``: ``u sqrt(c / u^2)``, whose cut is
      fixed to the segment (where ``c / (w0 + w2)^2`` is negative: end
      derivatives several chords long), not to the world's ``-x`` axis, so
      rotating the problem rotates the solution.

    ``(s1, s2) = (+1, +1)`` is the interpolant that tends to the straight
    segment for aligned data; the labels of the four are relative to these
    roots (the chain's :func:`min_energy_branch` uses the same).
    """
    from ..geometry._curve import _cmul
    from ..geometry._hermite import csqrt

    if roots is None:
        w0, r2 = csqrt(d0), csqrt(d1)
    else:
        w0 = jnp.sqrt(safe_norm(d0))[..., None] * roots[0]
        r2 = jnp.sqrt(safe_norm(d1))[..., None] * roots[1]
    w2 = s2[..., None] * r2
    c = 120 * (p1 - p0) - 15 * (d0 + d1) + 10 * _cmul(w0, w2)
    # the root of c relative to the unit root of w0 + w2 (the preimage of the
    # mean end direction; w0 where that vanishes): for aligned data
    # c / (w0 + w2)^2 is positive (25 for a straight segment), and its cut
    # (the ray where it is negative) is reached only by end derivatives of
    # about six chords and more, where every interpolant loops
    r = w0 + w2
    r_norm = safe_norm(r)[..., None]
    w0_norm = jnp.sqrt(safe_norm(d0))[..., None]
    usable = r_norm > 1e-3 * w0_norm
    u = jnp.where(
        usable,
        r / jnp.where(usable, r_norm, 1.0),
        w0 / jnp.maximum(w0_norm, jnp.finfo(d0.dtype).tiny),
    )
    conj_u2 = _cmul(u, u) * jnp.asarray([1.0, -1.0], dtype=d0.dtype)
    root_c = _cmul(u, csqrt(_cmul(c, conj_u2)))
    w1 = -0.75 * (w0 + w2) + 0.25 * s1[..., None] * root_c
    w0, w1, w2 = jnp.broadcast_arrays(w0, w1, w2)
    return jnp.stack([w0, w1, w2], axis=-2)


def _node_roots(start_root, inner, goal_root, num_segments):
    """Per-segment ``(u0, u1)`` from the start's, the ``K - 1`` intermediate
    nodes' and the goal's roots (nodes ``j >= n`` take the goal's)."""
    k_max = inner.shape[0] + 1
    n = jnp.asarray(num_segments)
    nodes = jnp.concatenate([start_root[None], inner, goal_root[None]], 0)
    j = jnp.arange(k_max + 1)
    root = jnp.where((j >= n)[:, None], nodes[k_max], nodes[jnp.minimum(j, k_max)])
    return root[:-1], root[1:]


def segment_roots(params: ChainParams, start_direction, goal_direction, num_segments):
    """Unit square roots of every planar segment's end directions, ``(u0, u1)``
    each ``(K, 2)`` (``u^2`` is the direction as a complex number).

    The intermediate nodes' roots are the half angles of their headings,
    ``(cos θ/2, sin θ/2)``: continuous in ``θ`` for every value (the principal
    root of ``(cos θ, sin θ)`` jumps at ``θ = ±π``). A heading from
    :func:`angles_of_direction` (in ``(-π, π]``) gives the principal root, so
    a chain built from a curve starts on that curve's labels. The start and
    goal use the principal roots of their (fixed) directions.
    """
    from ..geometry._hermite import csqrt

    half = 0.5 * params.node_angles[..., 0]
    inner = jnp.stack([jnp.cos(half), jnp.sin(half)], axis=-1)
    return _node_roots(
        csqrt(start_direction), inner, csqrt(goal_direction), num_segments
    )


def spatial_node_roots(angles: jax.Array) -> jax.Array:
    """Unit quaternion roots ``Q`` (``Q i Q* = u``) of the directions of
    ``(..., 2)`` (heading, climb) angles, ``(..., 4)``: smooth in the angles
    everywhere.

    ``Q = q_z(h) q_y(-c) i`` (rotate ``+x`` up by the climb, then about ``z``
    by the heading; the trailing ``i`` makes ``Q`` equal to the base
    ``spatial_preimage(u, 0) / sqrt|u|`` for level directions away from
    ``-x``). The base of :func:`phjax.geometry._hermite.spatial_preimage`
    measures its angle ``β`` about the world's ``x`` axis, undefined on the
    ``-x`` ray: near a heading of ``π`` its member ``φ`` turns as fast as
    ``β``, and a chain parametrised by it would jump there.
    """
    from ..geometry._quaternion import qmul

    h = 0.5 * angles[..., 0]
    c = 0.5 * angles[..., 1]
    zero = jnp.zeros_like(h)
    qz = jnp.stack([jnp.cos(h), zero, zero, jnp.sin(h)], axis=-1)
    qy = jnp.stack([jnp.cos(c), zero, -jnp.sin(c), zero], axis=-1)
    i = jnp.asarray([0.0, 1.0, 0.0, 0.0], dtype=angles.dtype)
    return qmul(qmul(qz, qy), i)


def spatial_direction_roots(u: jax.Array) -> jax.Array:
    """:func:`spatial_node_roots` of unit directions ``(..., 3)``: the start's
    and goal's roots, so that rotating a problem about ``z`` rotates every
    root with it (``spatial_preimage``'s base depends on the world's ``x``
    axis)."""
    return spatial_node_roots(angles_of_direction(u))


def spatial_segment_roots(
    params: ChainParams, start_direction, goal_direction, num_segments
):
    """Unit quaternion roots of every spatial segment's end directions,
    ``(u0, u1)`` each ``(K, 4)``: :func:`spatial_node_roots` of the
    intermediate nodes' angles (continuous in them) and of the (fixed) start
    and goal directions' angles."""
    return _node_roots(
        spatial_direction_roots(start_direction),
        spatial_node_roots(params.node_angles),
        spatial_direction_roots(goal_direction),
        num_segments,
    )


def _expi(phi):
    """The unit quaternions ``exp(i φ) = (cos φ, sin φ, 0, 0)``."""
    z = jnp.zeros_like(phi)
    return jnp.stack([jnp.cos(phi), jnp.sin(phi), z, z], axis=-1)


def _phase(q):
    """``φ`` of quaternions ``|q| exp(i φ)`` (their ``j``, ``k`` parts vanish)."""
    return jnp.arctan2(q[..., 1], q[..., 0])


def _middle_frame(u0, u1):
    """Unit quaternion ``F`` with ``F i F* ∝`` the mean end direction of unit
    roots ``u0``, ``u1``: the unit ``(u0 + u1) i*`` (``u0 i*`` where
    ``u0 + u1`` vanishes: ``u1 = -u0``, a segment turning a full circle).
    Independent of ``Δ2`` on purpose: a frame from ``A0 + A2`` flips sign
    where ``Δ2`` crosses ``π`` (``A2 = -A0`` for aligned data), and with it
    the root of ``c``."""
    from ..geometry._quaternion import qmul

    r = u0 + u1
    r_norm = safe_norm(r)[..., None]
    usable = r_norm > 1e-3
    u = jnp.where(usable, r / jnp.where(usable, r_norm, 1.0), u0)
    i_conj = jnp.asarray([0.0, -1.0, 0.0, 0.0], dtype=u0.dtype)
    return qmul(u, i_conj)


def spatial_chain_preimage(p0, d0, p1, d1, delta1, delta2, roots) -> jax.Array:
    """Preimage ``(*B, 3, 4)`` of the spatial Hermite interpolant ``(Δ1, Δ2)``
    (SPEC_PH §5.3) in the chain's convention, continuous in the data:

    * ``A0 = sqrt|d0| u0``, ``A2 = sqrt|d1| u1 exp(i Δ2)`` with ``roots =
      (u0, u1)`` (:func:`spatial_segment_roots`);
    * the root of ``c = 120 Δp - 15 (d0 + d1) + 10 vec(A0 i A2*)`` is
      ``F spatial_preimage(F* c F, Δ1)`` with ``F`` the frame of the roots'
      mean direction (:func:`_middle_frame`): ``c`` is near ``F``'s ``+x`` for
      all but looping data, far from the base's cut (its ``-x`` ray), and
      rotating the segment's data rotates the solution;
    * ``A1 = -3/4 (A0 + A2) + 1/4 root(c)``.

    For straight data along ``+x`` (``F = 1``) this is
    :func:`phjax.geometry._hermite.spatial_preimage_for_angles`.
    """
    from ..geometry._hermite import spatial_preimage
    from ..geometry._quaternion import q_i_conj, qconj, qmul, qrotate

    u0, u1 = roots
    a0 = jnp.sqrt(safe_norm(d0))[..., None] * u0
    a2 = jnp.sqrt(safe_norm(d1))[..., None] * qmul(u1, _expi(delta2))
    c = 120 * (p1 - p0) - 15 * (d0 + d1) + 10 * q_i_conj(a0, a2)
    f = _middle_frame(u0, u1)
    b = qmul(f, spatial_preimage(qrotate(qconj(f), c), delta1))
    a1 = -0.75 * (a0 + a2) + 0.25 * b
    a0, a1, a2 = jnp.broadcast_arrays(a0, a1, a2)
    return jnp.stack([a0, a1, a2], axis=-2)


def spatial_chain_angles(preimage: jax.Array, roots) -> jax.Array:
    """Inverse of :func:`spatial_chain_preimage`: the ``(*B, 2)`` angles
    ``(Δ1, Δ2)`` of spatial PH quintics with preimages ``(*B, 3, 4)`` whose end
    tangents are the roots' directions (``u0 i u0*`` and ``u1 i u1*``)."""
    from ..geometry._hermite import spatial_preimage
    from ..geometry._quaternion import q_i_conj, qconj, qmul, qrotate

    u0, u1 = roots
    # the preimage's global phase: A0 = sqrt|d0| u0 exp(i φ0); remove it
    turn = _expi(-_phase(qmul(qconj(u0), preimage[..., 0, :])))
    a0, a1, a2 = (qmul(preimage[..., j, :], turn) for j in range(3))
    delta2 = _phase(qmul(qconj(u1), a2))
    b = 4.0 * a1 + 3.0 * (a0 + a2)  # the root of c
    f = _middle_frame(u0, u1)
    b_local = qmul(qconj(f), b)
    base = spatial_preimage(qrotate(qconj(f), q_i_conj(b, b)), 0.0)
    delta1 = _phase(qmul(qconj(base), b_local))
    return jnp.stack([delta1, delta2], axis=-1)


def min_energy_branch(p0, d0, p1, d1, nodes: int = 24, roots=None) -> jax.Array:
    """Index (0..3: ``s2 = +1`` for ``b < 2``, ``s1 = +1`` for even ``b``, as in
    :func:`planar_preimage`) of the minimum-energy
    planar interpolant, ``(*B)`` int (fixed Gauss–Legendre energy with the
    :func:`phjax.geometry._differential.tie_break`; no gradient);
    ``roots`` as in :func:`planar_preimage`."""
    from .. import PHQuintic
    from ..geometry._differential import tie_break
    from ._costs import bending_energy_fixed

    b = jnp.arange(4)
    shape = (4,) + (1,) * (p0.ndim - 1)
    s2 = jnp.where(b < 2, 1.0, -1.0).astype(p0.dtype).reshape(shape)
    s1 = jnp.where(b % 2 == 0, 1.0, -1.0).astype(p0.dtype).reshape(shape)
    rt = None if roots is None else tuple(r[None] for r in roots)
    pre = planar_preimage(p0[None], d0[None], p1[None], d1[None], s1, s2, roots=rt)
    e = bending_energy_fixed(PHQuintic.from_preimage(p0[None], pre), nodes)
    e = e + tie_break(pre)  # collinear data: no rounding ties
    e = jnp.where(jnp.isfinite(e), e, jnp.inf)
    return jnp.argmin(e, axis=0).astype(jnp.int32)


def chain_params_from_curve(
    curve,
    start: jax.Array,
    goal: jax.Array,
    log_gains: jax.Array,
    num_segments: jax.Array,
    max_segments: int,
    offset: jax.Array | None = None,
) -> ChainParams:
    """Initial chain parameters that split one segment ``curve`` at ``t = j/n``.

    The intermediate nodes are the curve's points and unit tangents at
    ``t = j / n`` (``j = 1..n-1``) and magnitudes ``|r'(t)| / n`` (the derivative
    of the sub-curve in its own parameter), so the chain starts close to the
    single-segment path. Nodes ``j >= n`` are filled in the same way (unused).

    Args:
        curve: unbatched :class:`phjax.PHQuintic` (one segment).
        start, goal: ``(dim,)``.
        log_gains: ``(2,)`` the single segment's log gains in chord units.
        num_segments: ``()`` int ``n``.
        max_segments: static ``K``.
        offset: optional ``(K - 1, dim)`` displacement added to the node
            positions (restart diversity).

    Returns:
        :class:`ChainParams` with capacity ``K`` (free angles zero).
    """
    from .. import evaluate

    dtype = start.dtype
    n = jnp.maximum(jnp.asarray(num_segments), 1).astype(dtype)
    j = jnp.arange(1, max_segments, dtype=dtype)
    t = jnp.clip(j / n, 0.0, 1.0)
    pts = evaluate(curve, t)
    der = evaluate(curve, t, derivative=1)
    chord = safe_norm(goal - start)
    unit = chord / n
    mag = safe_norm(der) / n
    if offset is not None:
        pts = pts + offset
    return ChainParams(
        log_gains=jnp.asarray(log_gains, dtype=dtype),
        node_position=pts,
        node_angles=angles_of_direction(safe_normalize(der)),
        node_log_magnitude=jnp.log(jnp.maximum(mag / unit, 1e-3)),
        free_angles=jnp.zeros((max_segments, 2), dtype=dtype),
    )


def spatial_split_angles(
    curve, params: ChainParams, start_direction, goal_direction, num_segments
) -> jax.Array:
    """Free angles ``(K, 2)`` that make the chain ``params`` (from
    :func:`chain_params_from_curve` without offsets) reproduce the spatial
    segment ``curve`` split at ``t = j / n``: the angles
    (:func:`spatial_chain_angles`) of the sub-curves, whose preimages are
    ``sqrt(b - a)`` times the blossoms ``A[a, a], A[a, b], A[b, b]`` of the
    curve's preimage on ``[a, b]``. Zero on inactive segments."""
    k_max = params.max_segments
    dtype = start_direction.dtype
    n = jnp.maximum(jnp.asarray(num_segments), 1)
    k = jnp.arange(k_max)
    a = jnp.clip(k / n, 0.0, 1.0).astype(dtype)
    b = jnp.clip((k + 1) / n, 0.0, 1.0).astype(dtype)
    w = curve.preimage  # (3, 4)

    def blossom(u, v):
        return (
            (1 - u) * (1 - v) * w[0]
            + ((1 - u) * v + u * (1 - v)) * w[1]
            + u * v * w[2]
        )

    def sub(u, v):
        return jnp.stack([blossom(u, u), blossom(u, v), blossom(v, v)])

    pre = jax.vmap(sub)(a, b) * jnp.sqrt(b - a)[:, None, None]
    roots = spatial_segment_roots(params, start_direction, goal_direction, n)
    ang = spatial_chain_angles(pre, roots)
    return jnp.where((k < n)[:, None], ang, 0.0)
