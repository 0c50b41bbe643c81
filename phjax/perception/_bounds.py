"""Cramér-Rao bounds for cooperative bearing-only localisation (SPEC §4).

Camera centres are nuisance parameters observed by GPS; eliminating them gives the
isotropic Fisher information ``F_q = Σ_i m_i (I − d_i d_iᵀ)/(σ_p² + r_i² σ_b²)``
(§4.2). The bound ``F_q⁻¹`` is computed by a closed-form 3x3 Cholesky of
``F_q + δ I`` with ``δ = 16 eps tr F_q + δ_abs`` (``δ_abs`` = 1e-15 m⁻² in float64,
1e-8 m⁻² in float32): a singular ``F_q`` (fewer than two views, parallel rays)
therefore gives a large finite variance ``≈ 1/δ`` along the unobservable
direction instead of inf/NaN, and the bound stays differentiable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .._numerics import safe_norm
from .._validate import as_checked_array, check_shape
from . import _linalg3 as la
from ._checks import float_dtype
from ._kalman import _check_model, _sym, _time_major
from ._triangulation import _normal_equations


def _fisher_sym(target, centers, position_sigma, bearing_sigma, mask):
    as_checked_array("target", target, (3,))
    as_checked_array("centers", centers, (None, 3))
    sp = as_checked_array("position_sigma", position_sigma, nonnegative=True)
    sb = as_checked_array("bearing_sigma", bearing_sigma, nonnegative=True)
    n = np.shape(centers)[-2]
    if mask is not None and (np.ndim(mask) < 1 or np.shape(mask)[-1] != n):
        raise ValueError(f"`mask` must have shape (..., {n}), got {np.shape(mask)}")
    dt = float_dtype(target, centers, sp, sb)
    rel = jnp.asarray(target, dt)[..., None, :] - jnp.asarray(centers, dt)
    r = safe_norm(rel)
    ok = r > 0
    if mask is not None:
        ok = ok & jnp.asarray(mask).astype(bool)
    rs = jnp.where(ok, r, 1.0)
    d = tuple(jnp.where(ok, rel[..., i] / rs, 0.0) for i in range(3))
    var = jnp.asarray(sp, dt) ** 2 + r * r * jnp.asarray(sb, dt) ** 2
    w = jnp.where(ok, 1.0 / jnp.where(ok, jnp.maximum(var, float(np.finfo(dt).tiny)), 1.0), 0.0)
    A, _ = _normal_equations(w, d, (jnp.zeros_like(r),) * 3)
    return A


def fisher_information(target, centers, *, position_sigma, bearing_sigma, mask=None):
    """Fisher information ``F_q`` of the target position (SPEC §4.2).

    Args:
        target: true target position (..., 3) [m].
        centers: true camera centres (..., camera, 3) [m].
        position_sigma: GPS std σ_p [m], scalar or (..., camera).
        bearing_sigma: bearing std σ_b [rad], scalar or (..., camera).
        mask: (..., camera) valid views.

    Returns:
        ``F_q`` (..., 3, 3) [m⁻²]; a view at the target contributes nothing.
    """
    return la.sym_to_matrix(_fisher_sym(target, centers, position_sigma, bearing_sigma,
                                        mask))


def _reg_chol(A):
    dt = A[0].dtype
    eps = float(jnp.finfo(dt).eps)
    delta = 16.0 * eps * la.sym_trace(A) + (1e-15 if dt == jnp.float64 else 1e-8)
    return la.cholesky(la.sym_add_diag(A, delta), float(np.sqrt(np.finfo(dt).tiny)))


def triangulation_crlb(target, centers, *, position_sigma, bearing_sigma, mask=None):
    """Cramér-Rao bound ``F_q⁻¹`` on the triangulated position (SPEC §4.2).

    ``RMSE ≥ sqrt(tr F_q⁻¹)``. Regularised as described in the module docstring:
    finite (huge along the unobservable direction) when ``F_q`` is singular.

    Args:
        target, centers, position_sigma, bearing_sigma, mask: as in
            :func:`fisher_information`.

    Returns:
        Covariance bound (..., 3, 3) [m²].

    Examples:
        >>> c = np.array([[-25.0, 0, 0], [25.0, 0, 0]])
        >>> q = np.array([0.0, np.sqrt(300.0**2 - 25.0**2), 0])
        >>> C = triangulation_crlb(q, c, position_sigma=1.0, bearing_sigma=2e-3)
        >>> print(round(float(np.sqrt(np.trace(C))), 4))
        9.9642
    """
    A = _fisher_sym(target, centers, position_sigma, bearing_sigma, mask)
    return la.sym_to_matrix(la.cho_inverse(_reg_chol(A)))


def a_optimality(target, centers, *, position_sigma, bearing_sigma, mask=None):
    """A-optimality planning cost ``tr F_q⁻¹`` [m²] (SPEC §4.5), smooth in centres."""
    A = _fisher_sym(target, centers, position_sigma, bearing_sigma, mask)
    return la.sym_trace(la.cho_inverse(_reg_chol(A)))


def d_optimality(target, centers, *, position_sigma, bearing_sigma, mask=None):
    """D-optimality planning cost ``−log det F_q`` (SPEC §4.5), regularised."""
    A = _fisher_sym(target, centers, position_sigma, bearing_sigma, mask)
    return -la.cho_logdet(_reg_chol(A))


@jax.jit
def _pcrb(P0, Fq, ms, F, Q):
    dt = P0.dtype
    eye6 = jnp.eye(6, dtype=dt)

    def step(P, inp):
        fq, m, Fk, Qk = inp
        Pp = _sym(Fk @ P @ jnp.swapaxes(Fk, -1, -2) + Qk)
        fq = jnp.where(m[..., None, None], fq, 0.0)
        # P = (P⁻⁻¹ + Hᵀ F_q H)⁻¹ = (I + P⁻ Hᵀ F_q H)⁻¹ P⁻  (no inverse of F_q)
        M = eye6 + jnp.concatenate(
            [Pp[..., :, :3] @ fq, jnp.zeros(Pp.shape[:-1] + (3,), dt)], -1)
        Pn = _sym(jnp.linalg.solve(M, Pp))
        return Pn, Pn

    _, out = lax.scan(step, P0, (Fq, ms, F, Q))
    return out


def posterior_crb(P0, fisher, *, transition, process_cov, mask=None):
    """Tracking-level posterior CRB for the CV model (SPEC §4.3), a ``lax.scan``.

    ``J_k = (Q + F J_{k−1}⁻¹ Fᵀ)⁻¹ + Hᵀ F_q,k H`` (Tichavský et al. 1998), computed
    in covariance form ``P_k = (I + P⁻_k Hᵀ F_q,k H)⁻¹ P⁻_k`` so that missing steps
    (``F_q = 0`` or ``mask = 0``) and singular ``F_q`` need no inverse of ``F_q``.
    Same step convention as :func:`kalman_filter` (predict, then update).

    Args:
        P0: prior covariance ``J_{-1}⁻¹`` (..., 6, 6).
        fisher: per-step ``F_q,k`` (..., T, 3, 3) from :func:`fisher_information`
            at the true geometry.
        transition, process_cov: (6, 6) or (..., T, 6, 6).
        mask: (..., T) steps with a fix.

    Returns:
        Bound covariances ``J_k⁻¹`` (..., T, 6, 6); compare
        ``RMSE_k / sqrt(tr J_k⁻¹[:3, :3])``.
    """
    check_shape("P0", P0, (6, 6))
    check_shape("fisher", fisher, (None, 3, 3))
    T = np.shape(fisher)[-3]
    _check_model("transition", transition, T)
    _check_model("process_cov", process_cov, T)
    dt = float_dtype(P0, fisher, transition, process_cov)
    P0, Fq, F, Q = (jnp.asarray(a, dt) for a in (P0, fisher, transition, process_cov))
    m = jnp.ones((T,), bool) if mask is None else jnp.asarray(mask).astype(bool)
    batch = tuple(jnp.broadcast_shapes(
        P0.shape[:-2], Fq.shape[:-3], m.shape[:-1],
        F.shape[:-3] if F.ndim > 2 else (), Q.shape[:-3] if Q.ndim > 2 else ()))
    P0 = jnp.broadcast_to(P0, batch + (6, 6))
    Fq = _time_major(Fq, T, batch, (3, 3))
    ms = _time_major(m, T, batch, ())
    F = _time_major(F if F.ndim > 2 else jnp.broadcast_to(F, (T, 6, 6)), T, batch,
                    (6, 6))
    Q = _time_major(Q if Q.ndim > 2 else jnp.broadcast_to(Q, (T, 6, 6)), T, batch,
                    (6, 6))
    return jnp.moveaxis(_pcrb(P0, Fq, ms, F, Q), 0, -3)
