"""Multi-view least-squares triangulation with diagnostics (SPEC §2).

The estimator minimises ``Σ_i w_i |P_i (q − c_i)|²`` (Bethke et al. 2007), solved
as ``A q = B`` with ``A = Σ w_i P_i`` after centring on the mean valid camera
centre (§2.6). With noise levels it re-weights once with the CRLB-optimal weights
``w_i = 1/(σ_p² + r̂_i² σ_b²)`` and returns the first-order sandwich covariance
(§2.3). Everything is written out elementwise on ``(..., camera)`` arrays (the
3x3 algebra lives in :mod:`._linalg3`): no SVD, no ``jnp.linalg`` call, no NaN.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import tiny_for
from .._validate import as_checked_array, check_shape, is_concrete
from . import _linalg3 as la
from ._checks import check_finite_masked, check_mask, float_dtype
from ._chi2 import chi2_quantile


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["estimate", "covariance", "condition", "valid", "warning", "chi2",
                 "cheirality", "ranges", "num_views"],
    meta_fields=[])
@dataclasses.dataclass(frozen=True)
class Triangulation:
    """Result of :func:`triangulate`; all leaves share the batch axes ``(...)``.

    estimate: (..., 3) point estimate [m] (finite placeholder when not valid).
    covariance: (..., 3, 3) first-order covariance, symmetrised, floored by
        1e-9 m² (float64) / 1e-6 m² (float32) on the diagonal.
    condition: (...) κ_geo = cond(Σ_i P_i) over valid views (unit weights),
        capped at 1/eps (also the value with fewer than two views).
    valid: (...) bool: ≥ 2 views, κ ≤ κ_reject, cheirality, χ² gate (99 %).
    warning: (...) bool: valid and κ_warn < κ ≤ κ_reject.
    chi2: (...) weighted residual ``Σ_i w_i |P_i (q̂ − c_i)|²`` (~χ²(2n − 3)).
    cheirality: (...) bool, every valid ``λ_i = d_iᵀ(q̂ − c_i) > 0``.
    ranges: (..., camera) ``λ_i`` (0 for masked views).
    num_views: (...) int32 number of valid views.
    """

    estimate: jax.Array
    covariance: jax.Array
    condition: jax.Array
    valid: jax.Array
    warning: jax.Array
    chi2: jax.Array
    cheirality: jax.Array
    ranges: jax.Array
    num_views: jax.Array


def two_view_triangulate(c1, d1, c2, d2):
    """Closest points of two rays (SPEC §2.1, thesis eqs 5.43-5.46 in LS form).

    ``λ_1 = (d_1·b − k d_2·b)/(1 − k²)``, ``λ_2 = (k d_1·b − d_2·b)/(1 − k²)`` with
    ``b = c_2 − c_1``, ``k = d_1·d_2``; the midpoint equals the unit-weight LS
    estimate for two views.

    Args:
        c1, c2: camera centres ``(..., 3)``.
        d1, d2: bearings ``(..., 3)`` (renormalised here).

    Returns:
        ``(midpoint (..., 3), lam1 (...), lam2 (...), gap (...))``. Parallel rays
        (``1 − k² = 0``) give ``λ = 0`` placeholders (midpoint of the centres).

    Examples:
        >>> q, l1, l2, gap = two_view_triangulate(
        ...     np.zeros(3), np.array([1.0, 1, 0]), np.array([2.0, 0, 0]),
        ...     np.array([-1.0, 1, 0]))
        >>> print(np.round(np.asarray(q), 6), round(float(gap), 6))
        [1. 1. 0.] 0.0
    """
    for name, x in (("c1", c1), ("d1", d1), ("c2", c2), ("d2", d2)):
        as_checked_array(name, x, (3,))
    dt = float_dtype(c1, d1, c2, d2)
    c1, d1, c2, d2 = (jnp.asarray(x, dt) for x in (c1, d1, c2, d2))
    d1 = d1 / jnp.linalg.norm(d1, axis=-1, keepdims=True)
    d2 = d2 / jnp.linalg.norm(d2, axis=-1, keepdims=True)
    b = c2 - c1
    k = jnp.sum(d1 * d2, -1)
    # 1 − k² = |d1 × d2|², accurate also for nearly parallel rays
    den = jnp.sum(jnp.cross(d1, d2) ** 2, -1)
    ok = den > 0
    dens = jnp.where(ok, den, 1.0)
    db1, db2 = jnp.sum(d1 * b, -1), jnp.sum(d2 * b, -1)
    lam1 = jnp.where(ok, (db1 - k * db2) / dens, 0.0)
    lam2 = jnp.where(ok, (k * db1 - db2) / dens, 0.0)
    p1 = c1 + lam1[..., None] * d1
    p2 = c2 + lam2[..., None] * d2
    diff = p1 - p2
    g2 = jnp.sum(diff * diff, -1)
    gap = jnp.where(g2 > 0, jnp.sqrt(jnp.where(g2 > 0, g2, 1.0)), 0.0)
    return 0.5 * (p1 + p2), lam1, lam2, gap


def _vsum(x):
    """Sum over the (small, static) camera axis.

    Unrolled for ``n <= 8``: elementwise adds fuse with their producers into one
    loop over the batch, which compiles several times faster on XLA:CPU than a
    chain of tiny reductions and runs faster too.
    """
    n = x.shape[-1]
    if n > 8:
        return jnp.sum(x, -1)
    out = x[..., 0]
    for i in range(1, n):
        out = out + x[..., i]
    return out


def _normal_equations(w, d, u):
    """``A = Σ w_i (I − d_i d_iᵀ)`` (sym6) and ``B = Σ w_i P_i u_i``."""
    dx, dy, dz = d
    ux, uy, uz = u
    wx, wy, wz = w * dx, w * dy, w * dz
    sw = _vsum(w)
    A = (sw - _vsum(wx * dx), -_vsum(wx * dy), -_vsum(wx * dz),
         sw - _vsum(wy * dy), -_vsum(wy * dz), sw - _vsum(wz * dz))
    du = dx * ux + dy * uy + dz * uz
    B = (_vsum(w * ux - wx * du), _vsum(w * uy - wy * du),
         _vsum(w * uz - wz * du))
    return A, B


def _condition(A0, d, nv, n):
    """κ_geo of the unit-weight normal matrix, capped at 1/eps (not differentiated)."""
    dt = A0[0].dtype
    eps = float(jnp.finfo(dt).eps)
    cap = 1.0 / eps
    if n == 2:  # eigenvalues {2, 1 + |k|, 1 − |k|}; 1 − |k| = min|d1 ∓ d2|²/2
        dx, dy, dz = d
        m2 = (dx[..., 0] - dx[..., 1]) ** 2 + (dy[..., 0] - dy[..., 1]) ** 2 + (
            dz[..., 0] - dz[..., 1]) ** 2
        p2 = (dx[..., 0] + dx[..., 1]) ** 2 + (dy[..., 0] + dy[..., 1]) ** 2 + (
            dz[..., 0] + dz[..., 1]) ** 2
        small = jnp.minimum(m2, p2)
        kappa = 4.0 / jnp.maximum(small, 4.0 * eps)
    else:
        lmin, lmax = la.sym_eig_extremes(A0)
        kappa = lmax / jnp.maximum(lmin, lmax * eps)
    kappa = jnp.where(nv >= 2, jnp.minimum(kappa, cap), cap)
    return jax.lax.stop_gradient(kappa)


def _solve(A, B, solvable, enough):
    """Solve ``A q = B``; regularised where degenerate, identity with < 2 views."""
    dt = A[0].dtype
    eps = float(jnp.finfo(dt).eps)
    reg = float(np.sqrt(eps)) * la.sym_trace(A) / 3.0
    A_reg = la.sym_where(solvable, A, la.sym_add_diag(A, reg))
    eye = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)
    A_use = tuple(jnp.where(enough, a, jnp.asarray(e, dt)) for a, e in zip(A_reg, eye))
    L = la.cholesky(A_use, tiny_for(dt))
    return la.cho_solve(L, B), L


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@functools.partial(jax.jit, static_argnames=("weighted",))
def _triangulate(c, d, mask, sp2, sb2, kappa_warn, kappa_reject, *, weighted):
    dt = c.dtype
    n = c.shape[-2]
    eps = float(jnp.finfo(dt).eps)
    mb = mask
    mf = mb.astype(dt)
    d = tuple(jnp.where(mb, d[..., i], float(i == 2)) for i in range(3))
    n2 = _dot(d, d)
    inv = jax.lax.rsqrt(jnp.where(n2 > 0, n2, 1.0))
    d = tuple(x * inv for x in d)
    nv = _vsum(mf)
    cs = tuple(jnp.where(mb, c[..., i], 0.0) for i in range(3))
    cbar = tuple(_vsum(x) / jnp.maximum(nv, 1.0) for x in cs)
    u = tuple(jnp.where(mb, x - cb[..., None], 0.0) for x, cb in zip(cs, cbar))
    enough = nv >= 2

    A, B = _normal_equations(mf, d, u)
    kappa = _condition(A, d, nv, n)
    solvable = enough & (kappa < 1.0 / (64.0 * eps))
    q, L = _solve(A, B, solvable, enough)
    w = mf
    if weighted:
        r = _dot(d, tuple(qi[..., None] - ui for qi, ui in zip(q, u)))
        w = mf / jnp.maximum(sp2 + r * r * sb2, tiny_for(dt))
        A, B = _normal_equations(w, d, u)
        q, L = _solve(A, B, solvable, enough)
    rel = tuple(qi[..., None] - ui for qi, ui in zip(q, u))
    r = jnp.where(mb, _dot(d, rel), 0.0)
    e = tuple(x - r * di for x, di in zip(rel, d))
    chi2 = _vsum(w * _dot(e, e))
    cov = la.cho_inverse(L)
    if weighted:
        v = w * w * (sp2 + r * r * sb2)
        M, _ = _normal_equations(v, d, u)
        cov = la.sym_sandwich(cov, M)
    floor = 1e-9 if dt == jnp.float64 else 1e-6
    cov = la.sym_add_diag(cov, floor)
    cheir = jnp.all(jnp.where(mb, r > 0, True), -1)
    ok = enough & (kappa <= kappa_reject) & cheir
    if weighted and n >= 2:
        table = jnp.asarray([chi2_quantile(0.99, k) for k in range(1, 2 * n - 2)], dt)
        dof = jnp.clip(2 * nv.astype(jnp.int32) - 3, 1, 2 * n - 3)
        ok = ok & (chi2 <= table[dof - 1])
    est = jnp.stack([cb + qi for cb, qi in zip(cbar, q)], -1)
    covm = la.sym_to_matrix(cov)
    finite = jnp.all(jnp.isfinite(est), -1) & jnp.all(jnp.isfinite(covm), (-1, -2))
    ok = ok & finite
    return Triangulation(
        estimate=est, covariance=covm, condition=kappa, valid=ok,
        warning=ok & (kappa > kappa_warn), chi2=chi2, cheirality=cheir, ranges=r,
        num_views=nv.astype(jnp.int32))


def _check_views(centers, bearings, mask):
    check_shape("centers", centers, (None, 3))
    check_shape("bearings", bearings, (None, 3))
    n = np.shape(centers)[-2]
    if np.shape(bearings)[-2] != n:
        raise ValueError(f"`bearings` must have shape (..., {n}, 3) like `centers`, "
                         f"got {np.shape(bearings)}")
    if mask is not None:
        if np.ndim(mask) < 1 or np.shape(mask)[-1] != n:
            raise ValueError(f"`mask` must have shape (..., {n}), got {np.shape(mask)}")
    check_finite_masked("centers", centers, mask, 1)
    check_finite_masked("bearings", bearings, mask, 1)
    if is_concrete(bearings) and (mask is None or is_concrete(mask)):
        nrm = np.linalg.norm(np.asarray(bearings, dtype=np.float64), axis=-1)
        bad = ~(nrm > 0)
        if mask is not None:
            m = np.asarray(mask).astype(bool)
            bad = np.broadcast_to(bad, np.broadcast_shapes(bad.shape, m.shape)) & m
        if bad.any():
            idx = np.argwhere(bad)[0]
            raise ValueError(f"`bearings` must be non-zero vectors, got a zero bearing "
                             f"at index {list(map(int, idx))}")
    return n


def triangulate(centers, bearings, *, mask=None, position_sigma=None,
                bearing_sigma=None, kappa_warn=1e3, kappa_reject=1e4) -> Triangulation:
    """Weighted least-squares ray intersection with covariance and gates (SPEC §2).

    Without noise levels: unit weights, ``covariance = A⁻¹`` (per unit
    perpendicular variance, m² per m²) and no χ² gate. With ``position_sigma``
    and/or ``bearing_sigma``: one re-weighting with ``w_i = 1/(σ_p² + r̂_i² σ_b²)``,
    the sandwich covariance ``A⁻¹[Σ w_i² (σ_p² + r_i² σ_b²) P_i]A⁻¹`` (≈ CRLB) and
    the 99 % χ²(2n − 3) gate. Masked views may hold NaN/garbage.

    Args:
        centers: camera centres ``ĉ_i`` (..., camera, 3) [m].
        bearings: world bearings ``d̂_i`` (..., camera, 3) (renormalised here).
        mask: (..., camera) bool/0-1 valid views; default all valid.
        position_sigma: GPS std per axis σ_p [m], scalar or (..., camera).
        bearing_sigma: bearing std per tangent axis σ_b [rad], scalar or
            (..., camera).
        kappa_warn, kappa_reject: κ_geo thresholds (arrays allowed; no recompile).

    Returns:
        :class:`Triangulation` with batch axes ``(...)``.

    Raises:
        ValueError: on mismatched shapes, non-finite or zero valid inputs, or
            negative sigmas (checked eagerly on concrete values).

    Examples:
        >>> c = np.array([[0.0, 0, 0], [10.0, 0, 0]])
        >>> d = np.array([[0.0, 10, 0], [-10.0, 10, 0]])
        >>> res = triangulate(c, d)
        >>> print(np.round(np.asarray(res.estimate), 6), bool(res.valid))
        [ 0. 10.  0.] True
    """
    n = _check_views(centers, bearings, mask)
    weighted = position_sigma is not None or bearing_sigma is not None
    sp = as_checked_array("position_sigma", 0.0 if position_sigma is None
                          else position_sigma, nonnegative=True)
    sb = as_checked_array("bearing_sigma", 0.0 if bearing_sigma is None
                          else bearing_sigma, nonnegative=True)
    for name, s in (("position_sigma", sp), ("bearing_sigma", sb)):
        if np.ndim(s) and np.shape(s)[-1] not in (1, n):
            raise ValueError(f"`{name}` must be a scalar or have shape (..., {n}), "
                             f"got {np.shape(s)}")
    dt = float_dtype(centers, bearings, sp if position_sigma is not None else None,
                     sb if bearing_sigma is not None else None)
    c = jnp.asarray(centers, dt)
    d = jnp.asarray(bearings, dt)
    m = jnp.ones((n,), bool) if mask is None else jnp.asarray(mask).astype(bool)
    sp2 = jnp.asarray(sp, dt) ** 2
    sb2 = jnp.asarray(sb, dt) ** 2
    batch = jnp.broadcast_shapes(c.shape[:-2], d.shape[:-2], m.shape[:-1],
                                 jnp.shape(sp2)[:-1], jnp.shape(sb2)[:-1])
    check_mask("mask", m, batch + (n,))
    c = jnp.broadcast_to(c, batch + (n, 3))
    d = jnp.broadcast_to(d, batch + (n, 3))
    m = jnp.broadcast_to(m, batch + (n,))
    sp2 = jnp.broadcast_to(sp2, batch + (n,))
    sb2 = jnp.broadcast_to(sb2, batch + (n,))
    return _triangulate(c, d, m, sp2, sb2, jnp.asarray(kappa_warn, dt),
                        jnp.asarray(kappa_reject, dt), weighted=weighted)


def triangulation_loss(point, centers, bearings, *, mask=None, weights=None):
    """Weighted squared ray distances ``Σ_i w_i m_i |P_i (q − c_i)|²`` (SPEC §2.2).

    Args:
        point: candidate ``q`` (..., 3).
        centers, bearings: (..., camera, 3); bearings renormalised safely.
        mask: (..., camera) valid views.
        weights: (..., camera) weights ``w_i`` (default 1).

    Returns:
        ``(...)`` loss [m² × weight]; smooth in all arguments, jit-able.
    """
    as_checked_array("point", point, (3,))
    _check_views(centers, bearings, mask)
    dt = float_dtype(point, centers, bearings, weights)
    q = jnp.asarray(point, dt)[..., None, :]
    c = jnp.asarray(centers, dt)
    d = jnp.asarray(bearings, dt)
    n2 = jnp.sum(d * d, -1, keepdims=True)
    d = d * jax.lax.rsqrt(jnp.where(n2 > 0, n2, 1.0))
    rel = q - c
    e = rel - jnp.sum(rel * d, -1, keepdims=True) * d
    h = jnp.sum(e * e, -1)
    w = jnp.ones((), dt) if weights is None else jnp.asarray(weights, dt)
    h = w * h
    if mask is not None:
        h = jnp.where(jnp.asarray(mask).astype(bool), h, 0.0)
    return jnp.sum(h, -1)
