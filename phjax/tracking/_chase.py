"""Chasing extensions: two planar PH quintics joined G² to the current path.

The UAVs fly at constant altitude (thesis §7: "kept at different constant
heights"), so every chasing path is a planar PH quintic in the horizontal plane
``z = altitude`` and its torsion vanishes identically.

**The G² join.** A planar PH quintic Hermite interpolant (SPEC_PH §4.2) matches
positions and end derivatives ``d0 = λ0 h(ψ0)``, ``d1 = λ1 h(ψ1)``; the end
curvatures then follow from the magnitudes ``λ``. One extension is two segments
``A: (p, ψ) -> (m, ψm)`` and ``B: (m, ψm) -> (e, ψe)`` sharing the intermediate
pose, with magnitudes ``(λ0, λ1, λ2)`` (``λ1`` shared, so the joint is C¹).
Curvature continuity needs two equations,

    κ_A(0) = κ_current          (join to the path flown so far)
    κ_A(1) = κ_B(0)             (join at the intermediate pose),

solved for ``log λ`` by damped minimum-norm Gauss–Newton (Levenberg–Marquardt)
steps from the nominal magnitudes, the branch of each segment (the sign pair of
the four planar interpolants) fixed at the nominal by minimum bending energy
(:func:`phjax.select_min_energy`'s criterion, with its tie-break for collinear
data: the rule's segment B always is). End curvatures come exactly from the
preimage, ``κ(0) = 4 Im(w̄0 w1)/|w0|⁴`` (the values of
:func:`phjax.planning._costs.end_curvature_vectors`, at a smaller compile).
The remaining curvature jump (the residual) is returned and reported.

**Flight.** A UAV flies its plan at constant airspeed: its position after a
time ``τ`` is the plan point at the exact arc length ``V τ`` (inverted by
:func:`phjax.param_at_arc_length`'s safeguarded Newton, across the segment
boundary). The flown pieces are the plan's segments cut between parameters by
blossoming the quadratic preimage (``sqrt(tb − ta) [w(ta,ta), w(ta,tb), w(tb,tb)]``),
which are again PH quintics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._numerics import safe_div, safe_sqrt
from ..geometry._curve import (
    _cmul,
    _invert,
    control_points_from_preimage,
    speed_coefficients,
)
from ..geometry._differential import ranking_energy
from ..geometry._hermite import csqrt

__all__ = ["flown_pieces", "g2_extension", "heading_vector", "plan_end", "plan_points",
           "plan_pose", "segment_lengths"]

_SIGNS = ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))


def safe_atan2(y, x):
    """``atan2(y, x)`` with finite gradients at the origin (double where; 0 there)."""
    zero = (x == 0) & (y == 0)
    return jnp.where(zero, 0.0, jnp.arctan2(jnp.where(zero, 0.0, y),
                                            jnp.where(zero, 1.0, x)))


def heading_vector(psi):
    """Unit horizontal vector ``(cos ψ, sin ψ)``, shape ``(*B, 2)``."""
    return jnp.stack([jnp.cos(psi), jnp.sin(psi)], -1)


def _cdot(a, b):
    """Real part of ``conj(a) b`` for complex numbers as real pairs."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _preimage(p0, sq0, p1, sq1, lam0, lam1, s2, s1, root_ref):
    """Preimage ``(3, 2)``: ``w0 = sqrt(λ0) sqrt(h0)``, ``w2 = s2 sqrt(λ1) sqrt(h1)``.

    ``sq0``, ``sq1`` are the complex square roots of the unit end tangents; the
    root in ``w1`` is taken on the side of ``root_ref`` (continuity in ``λ``).
    """
    w0 = safe_sqrt(lam0)[..., None] * sq0
    w2 = s2 * safe_sqrt(lam1)[..., None] * sq1
    d0 = lam0[..., None] * _cmul(sq0, sq0)
    d1 = lam1[..., None] * _cmul(sq1, sq1)
    c = 120.0 * (p1 - p0) - 15.0 * (d0 + d1) + 10.0 * _cmul(w0, w2)
    root = csqrt(c)
    flip = jnp.where(_cdot(root_ref, root) < 0, -1.0, 1.0)
    w1 = -0.75 * (w0 + w2) + 0.25 * s1 * flip[..., None] * root
    return jnp.stack([w0, w1, w2], -2)


def _rotate_sqrt(sq, dpsi):
    """``sqrt(h(ψ + δ))`` from ``sqrt(h(ψ))``: a rotation by ``δ/2``."""
    return _cmul(sq, heading_vector(0.5 * dpsi))


def _branch(p0, sq0, p1, sq1, lam0, lam1):
    """Minimum-energy sign pair ``(s2, s1)`` and its reference root at the nominal."""
    pres, roots = [], []
    for s2, s1 in _SIGNS:
        w0 = safe_sqrt(lam0)[..., None] * sq0
        w2 = s2 * safe_sqrt(lam1)[..., None] * sq1
        d0 = lam0[..., None] * _cmul(sq0, sq0)
        d1 = lam1[..., None] * _cmul(sq1, sq1)
        c = 120.0 * (p1 - p0) - 15.0 * (d0 + d1) + 10.0 * _cmul(w0, w2)
        root = csqrt(c)
        pres.append(jnp.stack([w0, -0.75 * (w0 + w2) + 0.25 * s1 * root, w2], -2))
        roots.append(root)
    # collinear data (the rule's segment B: its end lies along the intermediate
    # heading) make all four straight, of energy 0 up to rounding; the ranking
    # energy's tie-break picks the uniformly parametrised one. Mirror-symmetric
    # data give exactly tied scores; a relative bias breaks the tie the same
    # way under any perturbation, so the choice is locally constant
    energy = ranking_energy(jnp.stack(pres), 16)
    bias = 1.0 + 1e-9 * jnp.arange(4, dtype=energy.dtype)
    k = jax.lax.stop_gradient(jnp.argmin(energy * bias))
    signs = jnp.asarray(_SIGNS, p0.dtype)[k]
    root = jax.lax.stop_gradient(jnp.stack(roots)[k])
    return signs[0], signs[1], root


def _end_curvatures(pre):
    """Signed end curvatures from the preimage: ``κ(0) = 4 Im(w̄0 w1)/|w0|⁴``,
    ``κ(1) = 4 Im(w̄1 w2)/|w2|⁴`` (``r' = w²``, ``r'' = 2 w w'``); equal to
    :func:`phjax.planning._costs.end_curvature_vectors` of the control points."""
    w0, w1, w2 = pre[..., 0, :], pre[..., 1, :], pre[..., 2, :]

    def im(a, b):
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

    n0 = jnp.sum(w0 * w0, -1)
    n2 = jnp.sum(w2 * w2, -1)
    return safe_div(4.0 * im(w0, w1), n0 * n0), safe_div(4.0 * im(w1, w2), n2 * n2)


def g2_extension(p, psi, kappa, mid, psi_mid, end, psi_end, lam_nominal, *, iters=8,
                 damping=1e-3, move_mid=1.0):
    """Two planar PH quintics ``(p, ψ) -> (m, ψm) -> (e, ψe)``, curvature continuous.

    Args:
        p: current position ``(2,)``; psi: heading [rad] ``()``; kappa: signed
            curvature of the path flown so far at ``p`` [1/m] ``()``.
        mid, end: intermediate and end points ``(2,)``; psi_mid, psi_end: their
            headings ``()``.
        lam_nominal: nominal derivative magnitudes ``(3,)`` (start, intermediate,
            end) [m], positive: the Gauss–Newton start point.
        iters: Gauss–Newton steps (static).
        damping: Levenberg–Marquardt damping of the dimensionless residual.

    Returns:
        ``(preimage (2, 3, 2), starts (2, 2), jumps (2,))``: segment preimages
        and start points, and the remaining curvature jumps ``κ_A(0) − κ`` and
        ``κ_B(0) − κ_A(1)`` [1/m]. Degenerate (coincident) points give finite
        values; the caller keeps points apart.
    """
    dt = p.dtype
    sq = csqrt(heading_vector(jnp.stack([psi, psi_mid, psi_end])))  # (3, 2)
    lam_nominal = jnp.maximum(lam_nominal, jnp.asarray(1e-3, dt))
    sA = _branch(p, sq[0], mid, sq[1], lam_nominal[0], lam_nominal[1])
    sB = _branch(mid, sq[1], end, sq[2], lam_nominal[1], lam_nominal[2])
    scale = jnp.mean(lam_nominal)
    move = jnp.asarray(move_mid, dt)

    # decision variables: log magnitudes (3), the intermediate point's offset in
    # units of the nominal scale (2) and its heading offset (1); minimum-norm
    # steps keep the intermediate pose as close to the requested one as G² allows
    def build(x):
        lam = jnp.exp(x[:3])
        m = mid + scale * x[3:5] * move
        pm = jnp.where(move > 0, x[5], 0.0)
        sq_m = _rotate_sqrt(sq[1], pm)
        pa = _preimage(p, sq[0], m, sq_m, lam[0], lam[1], *sA)
        pb = _preimage(m, sq_m, end, sq[2], lam[1], lam[2], *sB)
        return pa, pb, m

    def residual(x):
        pa, pb, m = build(x)
        ka0, ka1 = _end_curvatures(pa)
        kb0, _ = _end_curvatures(pb)
        return jnp.stack([ka0 - kappa, kb0 - ka1]) * scale

    def step(x, _):
        r = residual(x)
        J = jax.jacfwd(residual)(x)  # (2, 6)
        JJ = J @ J.T + damping * jnp.eye(2, dtype=dt)
        dx = -J.T @ jnp.linalg.solve(JJ, r)
        dx = dx * jnp.minimum(1.0, 0.5 / jnp.maximum(jnp.max(jnp.abs(dx)), 1e-30))
        # no accept/reject test: the iteration map stays continuous in the
        # data (piecewise smooth through the step limit and the box), so the
        # closed loop is differentiable and finite differences agree
        return jnp.clip(x + dx, lo, hi), None

    x0 = jnp.concatenate([jnp.log(lam_nominal), jnp.zeros(3, dt)])
    # magnitudes within a factor e of nominal, the intermediate pose within one
    # nominal length and 60 degrees: no cusps, no runaway loops
    lo = x0 - jnp.asarray([1.0, 1.0, 1.0, 1.0, 1.0, 1.05], dt)
    hi = x0 + jnp.asarray([1.0, 1.0, 1.0, 1.0, 1.0, 1.05], dt)
    x = jax.lax.scan(step, x0, None, length=iters)[0] if iters > 0 else x0
    jumps = residual(x) / scale
    pa, pb, m = build(x)
    return jnp.stack([pa, pb]), jnp.stack([p, m]), jumps


def _eval_w(pre, t):
    w0, w1, w2 = pre[0], pre[1], pre[2]
    u = 1.0 - t
    w = u * u * w0 + 2.0 * u * t * w1 + t * t * w2
    dw = 2.0 * (u * (w1 - w0) + t * (w2 - w1))
    return w, dw


def _cut(pre, ta, tb):
    """Preimage of the piece ``[ta, tb]`` reparametrised to ``[0, 1]`` (blossoms).

    ``r(ta + (tb − ta) u)`` has hodograph ``(tb − ta) w(ta + (tb − ta) u)²``; the
    quadratic's Bernstein coefficients on the interval are its blossom values
    ``w(ta, ta)``, ``w(ta, tb)``, ``w(tb, tb)``.
    """
    w0, w1, w2 = pre[0], pre[1], pre[2]

    def blossom(a, b):
        return (1 - a) * (1 - b) * w0 + ((1 - a) * b + a * (1 - b)) * w1 + a * b * w2

    sub = jnp.stack([blossom(ta, ta), blossom(ta, tb), blossom(tb, tb)])
    return safe_sqrt(tb - ta) * sub


def _point(p0, pre, t):
    """Position ``(2,)`` of one segment at ``t``."""
    zero = jnp.zeros_like(t)
    return control_points_from_preimage(p0, _cut(pre, zero, t))[5]


def _heading_curvature(pre, t):
    w, dw = _eval_w(pre, t)
    r1 = _cmul(w, w)
    n2 = jnp.sum(w * w)
    kappa = safe_div(2.0 * (w[0] * dw[1] - w[1] * dw[0]), n2 * n2)
    return safe_atan2(r1[1], r1[0]), kappa


def straight_plan(p, psi, length):
    """A two-segment straight plan of total ``length`` from ``(p, ψ)`` (κ = 0)."""
    w = jnp.sqrt(0.5 * length)[..., None] * heading_vector(0.5 * psi)
    pre = jnp.stack([w, w, w], -2)
    h = heading_vector(psi)
    starts = jnp.stack([p, p + 0.5 * length[..., None] * h], -2)
    return jnp.stack([pre, pre], -3), starts


def segment_lengths(pre):
    """Exact arc lengths of segments ``(*B, 3, 2) -> (*B)``."""
    return jnp.mean(speed_coefficients(pre), -1)


def _params(pre, s):
    """Per-segment parameters at plan arc length ``s`` (clipped into each segment)."""
    L = segment_lengths(pre)
    sig = speed_coefficients(pre)
    sa = jnp.clip(s, 0.0, L[0])
    sb = jnp.clip(s - L[0], 0.0, L[1])
    return _invert(sig[0], sa[None])[0], _invert(sig[1], sb[None])[0], L


def plan_pose(pre, starts, s):
    """Position ``(2,)``, heading and signed curvature at arc length ``s`` of a
    two-segment plan (``pre (2, 3, 2)``, ``starts (2, 2)``)."""
    ta, tb, L = _params(pre, s)
    in_b = s > L[0]
    pa = _point(starts[0], pre[0], ta)
    pb = _point(starts[1], pre[1], tb)
    ha, ka = _heading_curvature(pre[0], ta)
    hb, kb = _heading_curvature(pre[1], tb)
    return (jnp.where(in_b, pb, pa), jnp.where(in_b, hb, ha), jnp.where(in_b, kb, ka))


def plan_points(pre, starts, s):
    """Positions ``(S, 2)`` at arc lengths ``s`` ``(S,)`` of a two-segment plan
    (clipped to the plan)."""
    return jax.vmap(lambda x: plan_pose(pre, starts, x)[0])(s)


def plan_end(pre, starts):
    """End pose ``(position (2,), heading, curvature)`` of a two-segment plan."""
    one = jnp.ones((), pre.dtype)
    h, k = _heading_curvature(pre[1], one)
    return control_points_from_preimage(starts[1], pre[1])[5], h, k


def flown_pieces(pre, starts, s0, s1):
    """The plan between arc lengths ``s0 <= s1`` as two pieces (one per segment).

    Returns:
        ``(pieces (2, 3, 2), piece_starts (2, 2), mask (2,))``; a piece of zero
        length is masked.
    """
    ta0, tb0, L = _params(pre, s0)
    ta1, tb1, _ = _params(pre, s1)
    pieces = jnp.stack([_cut(pre[0], ta0, ta1), _cut(pre[1], tb0, tb1)])
    ps = jnp.stack([_point(starts[0], pre[0], ta0), _point(starts[1], pre[1], tb0)])
    mask = jnp.stack([ta1 > ta0, tb1 > tb0])
    return pieces, ps, mask


# ----------------------------------------------------------------------------
# exact G² chaining, the relaxing fallback, arc primitives, curvature checks


def _im(a, b):
    """``Im(conj(a) b)`` for complex numbers as real pairs."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def fix_start_curvature(pre, kappa):
    """Segment preimage ``(3, 2)`` with ``w1`` moved along ``i w0`` so that its
    start curvature ``4 Im(w̄0 w1)/|w0|⁴`` equals ``kappa`` exactly.

    Start point and tangent are untouched (``w0`` is), the end tangent too
    (``w2``); the end point and end curvature move with the correction.
    """
    w0, w1, w2 = pre[0], pre[1], pre[2]
    n0 = jnp.sum(w0 * w0)
    s = safe_div(0.25 * kappa * n0 * n0 - _im(w0, w1), n0)
    w1 = w1 + s * jnp.stack([-w0[1], w0[0]])
    return jnp.stack([w0, w1, w2])


def g2_chain(p, pre, kappa):
    """A two-segment plan made exactly G² at its start and at its joint.

    Segment A's start curvature is set to ``kappa`` (:func:`fix_start_curvature`),
    segment B is moved to start where A now ends and its start curvature set
    to A's end curvature. Whatever ``pre`` ``(2, 3, 2)`` came from (a converged
    or unconverged Gauss–Newton solve, a nominal guess), the result is G² at
    ``p`` and at the joint by construction; only its shape (and so its
    curvature bound) depends on how close to G² ``pre`` already was.

    Returns:
        ``(preimage (2, 3, 2), starts (2, 2))``.
    """
    pa = fix_start_curvature(pre[0], kappa)
    m = control_points_from_preimage(p, pa)[5]
    _, ka1 = _end_curvatures(pa)
    pb = fix_start_curvature(pre[1], ka1)
    return jnp.stack([pa, pb]), jnp.stack([p, m])


def _relax_segment(sq, kappa, length):
    """Preimage ``w(t) = √λ ŵ (1 + i c t)`` with ``c = κ0 λ / 2``: the curvature
    ``κ(t) = κ0 / (1 + c² t²)²`` relaxes monotonically from ``κ0`` (never above
    ``|κ0|``); length ``λ (1 + c²/3) = length`` (Newton on the cubic in ``λ``)."""
    k2 = kappa * kappa
    flat = k2 * length * length < 1e-12
    big = jnp.cbrt(12.0 * length / jnp.where(flat, 1.0, k2))
    lam = jnp.where(flat, length, jnp.minimum(length, big))  # both >= the root
    for _ in range(6):  # increasing convex cubic: Newton from above converges
        f = lam + kappa * kappa * lam**3 / 12.0 - length
        lam = lam - f / (1.0 + 0.25 * kappa * kappa * lam * lam)
    c = 0.5 * kappa * lam
    w0 = jnp.sqrt(lam) * sq
    iw0 = jnp.stack([-w0[1], w0[0]])
    return jnp.stack([w0, w0 + 0.5 * c * iw0, w0 + c * iw0])


def relax_plan(p, psi, kappa, length):
    """The fallback plan: two relaxing segments of ``length`` each from
    ``(p, ψ, κ)``; exactly G² at ``p`` and at its joint and ``|κ| <= |κ0|``
    everywhere, so it is feasible whenever the current pose is."""
    sq = csqrt(heading_vector(psi))
    pa = _relax_segment(sq, kappa, length)
    _, ka1 = _end_curvatures(pa)
    w2 = pa[2]
    sq_b = safe_div(w2, jnp.sqrt(jnp.sum(w2 * w2)))
    pb = _relax_segment(sq_b, ka1, length)
    m = control_points_from_preimage(p, pa)[5]
    return jnp.stack([pa, pb]), jnp.stack([p, m])


def _arc_end(p, psi, c, length):
    """End pose of the arc of curvature ``c`` and ``length`` from ``(p, ψ)``."""
    half = 0.5 * c * length
    small = jnp.abs(half) < 1e-6
    hs = jnp.where(small, 1.0, half)
    sinc = jnp.where(small, 1.0 - half * half / 6.0, jnp.sin(hs) / hs)
    return p + length * sinc * heading_vector(psi + half), psi + 2.0 * half


def arc_plan(p, psi, kappa, c, len_a, len_b):
    """A turn primitive: segment A eases from ``κ`` towards ``c`` (the Hermite
    interpolant of the arc of curvature ``(κ + c)/2`` over ``len_a``), segment
    B holds ``c`` over ``len_b``; near-arc branch, nominal magnitudes = arc
    lengths, then made exactly G² by :func:`g2_chain`."""
    sq0 = csqrt(heading_vector(psi))
    m, psim = _arc_end(p, psi, 0.5 * (kappa + c), len_a)
    e, psie = _arc_end(m, psim, c, len_b)
    sq1 = _rotate_sqrt(sq0, psim - psi)  # continuous square roots: no branch search
    sq2 = _rotate_sqrt(sq1, psie - psim)
    la, lb = jnp.asarray(len_a, p.dtype), jnp.asarray(len_b, p.dtype)
    one = jnp.ones((), p.dtype)

    def seg(p0, s0, p1, s1, lam0, lam1):
        ref = jax.lax.stop_gradient(safe_sqrt(lam0) * s0 + safe_sqrt(lam1) * s1)
        return _preimage(p0, s0, p1, s1, lam0, lam1, one, one, ref)

    pre = jnp.stack([seg(p, sq0, m, sq1, la, la), seg(m, sq1, e, sq2, lb, lb)])
    return g2_chain(p, pre, kappa)


def _kappa_at(pre, t):
    w, dw = _eval_w(pre, t)
    n2 = jnp.sum(w * w, -1)
    return safe_div(2.0 * _im(w, dw), n2 * n2)


def checked_max_curvature(pre, nodes: int = 33):
    """``max |κ|`` of a segment ``(3, 2)`` for screening: a grid of ``nodes``
    parameters refined by the vertex of the parabola through the best node and
    its neighbours (no gradient).

    A dense sample, used with a relative margin below ``κ_max``; the exact
    certificate (polynomial roots, :func:`phjax.max_curvature`) is taken on the
    flown pieces afterwards.
    """
    pre = jax.lax.stop_gradient(pre)
    ts = jnp.linspace(0.0, 1.0, nodes, dtype=pre.dtype)
    k = jnp.abs(_kappa_at(pre, ts[:, None]))
    i = jnp.clip(jnp.argmax(k), 1, nodes - 2)
    km, k0, kp = k[i - 1], k[i], k[i + 1]
    den = km - 2.0 * k0 + kp
    h = 1.0 / (nodes - 1)
    off = jnp.clip(safe_div(0.5 * (km - kp), den), -1.0, 1.0)
    tv = jnp.clip(ts[i] + off * h, 0.0, 1.0)
    kv = jnp.abs(_kappa_at(pre, tv))
    return jnp.maximum(jnp.max(k), kv)
