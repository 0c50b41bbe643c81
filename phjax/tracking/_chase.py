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
(:func:`phjax.select_min_energy`'s criterion). End curvatures come exactly
from the preimage, ``κ(0) = 4 Im(w̄0 w1)/|w0|⁴`` (the values of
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
from ..geometry._differential import energy_fixed
from ..geometry._hermite import csqrt

__all__ = ["flown_pieces", "g2_extension", "heading_vector", "plan_end", "plan_pose",
           "segment_lengths"]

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
    energy = energy_fixed(jnp.stack(pres), 16)
    k = jax.lax.stop_gradient(jnp.argmin(energy))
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
        x_new = jnp.clip(x + dx, lo, hi)
        better = jnp.sum(residual(x_new) ** 2) <= jnp.sum(r**2)
        return jnp.where(better, x_new, jnp.clip(x + 0.25 * dx, lo, hi)), None

    x0 = jnp.concatenate([jnp.log(lam_nominal), jnp.zeros(3, dt)])
    # magnitudes within a factor e of nominal, the intermediate pose within one
    # nominal length and 60 degrees: no cusps, no runaway loops
    lo = x0 - jnp.asarray([1.0, 1.0, 1.0, 1.0, 1.0, 1.05], dt)
    hi = x0 + jnp.asarray([1.0, 1.0, 1.0, 1.0, 1.0, 1.05], dt)
    x, _ = jax.lax.scan(step, x0, None, length=iters)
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
