"""Constant-velocity Kalman filter, RTS smoother and consistency tests (SPEC §3).

State ``x = [p; v]`` (6), position fixes ``z = H x + v`` with ``H = [I₃ 0]`` and a
time-varying ``R_k`` (the triangulation covariance). Each step predicts and then
updates (``x0, P0`` are the estimate *before* the first prediction, as in
filterpy's ``predict(); update(z)`` loop); the update uses the Joseph form with
3x3 Cholesky solves and is branch-free under a mask (SPEC §3.4).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .._validate import as_checked_array, check_shape, is_concrete
from . import _linalg3 as la
from ._checks import check_covariance, check_finite_masked, float_dtype


def _sym(P):
    return 0.5 * (P + jnp.swapaxes(P, -1, -2))


def constant_velocity_model(dt, *, accel_psd=None, accel_sigma=None, kind="cwna"):
    """Transition ``F`` and process noise ``Q`` of the 3-D CV model (SPEC §3.1).

    ``F = [[I, Δt I], [0, I]]``; CWNA (default, full rank):
    ``Q = q̃ [[Δt³/3, Δt²/2], [Δt²/2, Δt]] ⊗ I₃``; DWNA (``kind="dwna"``, rank 3,
    filterpy's ``Q_discrete_white_noise``): ``Q = σ_a² [[Δt⁴/4, Δt³/2], [Δt³/2, Δt²]] ⊗ I₃``.

    Args:
        dt: step ``Δt`` [s], shape ``(...)``, > 0.
        accel_psd: CWNA intensity ``q̃`` [m²/s³], scalar or per-axis ``(..., 3)``.
        accel_sigma: DWNA acceleration std ``σ_a`` [m/s²], scalar or ``(..., 3)``.
        kind: ``"cwna"`` or ``"dwna"``.

    Returns:
        ``(F, Q)``, each ``(..., 6, 6)``.

    Raises:
        ValueError: on an unknown ``kind``, a missing/negative intensity or a
            non-positive ``dt``.

    Examples:
        >>> F, Q = constant_velocity_model(0.5, accel_psd=2.0)
        >>> print(float(F[0, 3]), round(float(Q[0, 0]), 6), float(Q[3, 3]))
        0.5 0.083333 1.0
    """
    if kind not in ("cwna", "dwna"):
        raise ValueError(f"`kind` must be 'cwna' or 'dwna', got {kind!r}")
    name = "accel_psd" if kind == "cwna" else "accel_sigma"
    q = accel_psd if kind == "cwna" else accel_sigma
    if q is None:
        raise ValueError(f"`{name}` is required for kind={kind!r}")
    dt = as_checked_array("dt", dt, positive=True)
    q = as_checked_array(name, q, nonnegative=True)
    dtype = float_dtype(dt, q)
    dt = jnp.asarray(dt, dtype)
    q = jnp.asarray(q, dtype)
    qa = q if (q.ndim and q.shape[-1] == 3) else q[..., None]
    if kind == "cwna":
        a, b, c = dt**3 / 3, dt**2 / 2, dt
        qa = qa
    else:
        a, b, c = dt**4 / 4, dt**3 / 2, dt**2
        qa = qa**2
    eye = jnp.eye(3, dtype=dtype)
    diag = qa[..., :, None] * eye  # (..., 3, 3)
    blk = lambda s: s[..., None, None] * diag  # noqa: E731
    Q = jnp.concatenate([jnp.concatenate([blk(a), blk(b)], -1),
                         jnp.concatenate([blk(b), blk(c)], -1)], -2)
    z = jnp.zeros(dt.shape + (3, 3), dtype)
    i3 = jnp.broadcast_to(eye, dt.shape + (3, 3))
    F = jnp.concatenate([jnp.concatenate([i3, dt[..., None, None] * eye], -1),
                         jnp.concatenate([z, i3], -1)], -2)
    F = jnp.broadcast_to(F, jnp.broadcast_shapes(F.shape, Q.shape))
    return F, jnp.broadcast_to(Q, F.shape)


def kalman_predict(mean, cov, transition, process_cov):
    """``x⁻ = F x``, ``P⁻ = sym(F P Fᵀ + Q)`` (batched over ``...``)."""
    x = jnp.einsum("...ij,...j->...i", transition, mean)
    P = _sym(transition @ cov @ jnp.swapaxes(transition, -1, -2) + process_cov)
    return x, P


def _chol_rows(L, rows):
    """Solve ``S X = rows`` for X (3, k) with the sym Cholesky ``L`` of S."""
    Lx = tuple(li[..., None] for li in L)
    return la.cho_solve(Lx, rows)


def kalman_update(mean, cov, measurement, measurement_cov, *, mask=None):
    """Joseph-form position update with Cholesky solves (SPEC §3.3-§3.4).

    Branch-free under ``mask``: a masked step returns ``(x⁻, P⁻)`` bit-exactly
    and a zero log-likelihood, whatever (even NaN) the masked measurement holds.

    Args:
        mean: ``x⁻`` (..., 6).
        cov: ``P⁻`` (..., 6, 6).
        measurement: ``z`` (..., 3).
        measurement_cov: ``R`` (..., 3, 3).
        mask: (...) bool; default all true.

    Returns:
        ``(mean, cov, innovation (..., 3), innovation_cov (..., 3, 3),
        log_likelihood (...))``; for masked steps the innovation is 0 and
        ``S = H P⁻ Hᵀ + I``.
    """
    dt = mean.dtype
    m = jnp.ones(mean.shape[:-1], bool) if mask is None else jnp.asarray(mask, bool)
    hx = mean[..., :3]
    z = jnp.where(m[..., None], measurement, hx)
    R = jnp.where(m[..., None, None], measurement_cov, jnp.eye(3, dtype=dt))
    S = _sym(cov[..., :3, :3] + R)
    L = la.cholesky(la.sym_from_matrix(S), float(jnp.finfo(dt).tiny))
    Kt = jnp.stack(_chol_rows(L, (cov[..., 0, :], cov[..., 1, :], cov[..., 2, :])), -2)
    K = jnp.swapaxes(Kt, -1, -2)  # (..., 6, 3)
    nu = z - hx
    x = mean + jnp.einsum("...ij,...j->...i", K, nu)
    IKH = jnp.eye(6, dtype=dt) - jnp.concatenate([K, jnp.zeros_like(K)], -1)
    P = IKH @ cov @ jnp.swapaxes(IKH, -1, -2) + K @ R @ Kt
    P = _sym(P)
    y = _forward(L, (nu[..., 0], nu[..., 1], nu[..., 2]))
    maha = y[0] ** 2 + y[1] ** 2 + y[2] ** 2
    ll = -0.5 * (maha + la.cho_logdet(L) + 3.0 * math.log(2.0 * math.pi))
    x = jnp.where(m[..., None], x, mean)
    P = jnp.where(m[..., None, None], P, cov)
    return x, P, nu, S, jnp.where(m, ll, 0.0)


def _forward(L, b):
    l11, l21, l31, l22, l32, l33 = L
    y1 = b[0] / l11
    y2 = (b[1] - l21 * y1) / l22
    y3 = (b[2] - l31 * y1 - l32 * y2) / l33
    return y1, y2, y3


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["means", "covs", "predicted_means", "predicted_covs", "innovations",
                 "innovation_covs", "log_likelihoods", "log_likelihood", "mask"],
    meta_fields=[])
@dataclasses.dataclass(frozen=True)
class KalmanFilterResult:
    """Output of :func:`kalman_filter`; batch axes ``(...)``, time axis ``T``.

    means, covs: (..., T, 6), (..., T, 6, 6) filtered ``x_k``, ``P_k``.
    predicted_means, predicted_covs: (..., T, 6), (..., T, 6, 6) ``x⁻_k``, ``P⁻_k``.
    innovations, innovation_covs: (..., T, 3), (..., T, 3, 3) ``ν_k``, ``S_k``.
    log_likelihoods: (..., T) per-step ``ℓ_k`` (0 on masked steps).
    log_likelihood: (...) ``Σ_k ℓ_k``.
    mask: (..., T) bool, the steps that were updated.
    """

    means: jax.Array
    covs: jax.Array
    predicted_means: jax.Array
    predicted_covs: jax.Array
    innovations: jax.Array
    innovation_covs: jax.Array
    log_likelihoods: jax.Array
    log_likelihood: jax.Array
    mask: jax.Array


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["means", "covs", "gains"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class SmootherResult:
    """Output of :func:`rts_smoother`: (..., T, 6), (..., T, 6, 6), (..., T, 6, 6)."""

    means: jax.Array
    covs: jax.Array
    gains: jax.Array


def _check_model(name, a, T):
    check_shape(name, a, (6, 6))
    if np.ndim(a) > 2 and np.shape(a)[-3] != T:
        raise ValueError(f"`{name}` must have shape (6, 6) or (..., {T}, 6, 6), got "
                         f"{np.shape(a)}")


def _check_psd(name, a):
    if not is_concrete(a):
        return
    x = np.asarray(a, dtype=np.float64)
    if not np.isfinite(x).all():
        raise ValueError(f"`{name}` must be finite")
    scale = max(np.abs(x).max(), 1e-300)
    sym = np.abs(x - np.swapaxes(x, -1, -2)).max() <= 1e-9 * scale
    if not sym or np.linalg.eigvalsh(0.5 * (x + np.swapaxes(x, -1, -2))).min() < \
            -1e-9 * scale:
        raise ValueError(f"`{name}` must be symmetric positive semi-definite")


def _time_major(a, T, batch, core):
    """Per-step array (..., T, *core) -> (T, *batch, *core)."""
    a = jnp.moveaxis(a, -1 - len(core), 0)
    lead = a.shape[1: a.ndim - len(core)]
    a = a.reshape((T,) + (1,) * (len(batch) - len(lead)) + lead + core)
    return jnp.broadcast_to(a, (T,) + batch + core)


@functools.partial(jax.jit, static_argnames=("shared",))
def _filter(x0, P0, zs, Rs, ms, F, Q, *, shared):
    def step(carry, inp):
        x, P = carry
        if shared:
            z, R, m = inp
            Fk, Qk = F, Q
        else:
            z, R, m, Fk, Qk = inp
        xp, Pp = kalman_predict(x, P, Fk, Qk)
        xf, Pf, nu, S, ll = kalman_update(xp, Pp, z, R, mask=m)
        return (xf, Pf), (xf, Pf, xp, Pp, nu, S, ll)

    inputs = (zs, Rs, ms) if shared else (zs, Rs, ms, F, Q)
    _, out = lax.scan(step, (x0, P0), inputs)
    return out


def _unbatched_model(a):
    """Concrete per-step model (..., T, 6, 6) identical over ``...`` -> (T, 6, 6)."""
    if not is_concrete(a):
        return None
    x = np.asarray(a)
    if x.ndim <= 3:
        return x
    first = x.reshape((-1,) + x.shape[-3:])[0]
    return first if np.array_equal(x, np.broadcast_to(first, x.shape)) else None


def _cv_step_sizes(F):
    """``Δt`` per step if the concrete ``F`` is ``[[I, Δt I], [0, I]]`` at every step.

    ``F`` (6, 6) -> ``Δt`` (); (..., T, 6, 6), the same over ``...`` -> (T,).
    Returns ``None`` (use the general kernel) for traced or other transitions.
    """
    f = _unbatched_model(F)
    if f is None:
        return None
    h = f[..., 0, 3]
    want = np.broadcast_to(np.eye(6, dtype=f.dtype), f.shape).copy()
    want[..., :3, 3:] = h[..., None, None] * np.eye(3, dtype=f.dtype)
    return h if np.array_equal(f, want) else None


_UNROLL = 1  # scan steps per loop iteration (unrolling measured no faster)
_PP = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # sym6 order


def _full3(s):
    """sym6 tuple -> nested 3x3 list (shared entries)."""
    xx, xy, xz, yy, yz, zz = s
    return [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]


@functools.partial(jax.jit, static_argnames=("shared",))
def _filter_cv(x0, P0, zs, Rs, ms, h, Q, *, shared):
    """CV fast path: ``H = [I 0]``, ``F = [[I, Δt I], [0, I]]``, structure of arrays.

    The state is 6 + 21 fields of shape ``(B,)`` (mean, unique covariance entries:
    ``Ppp`` sym6, ``Ppv`` 3x3, ``Pvv`` sym6); predict is closed form per block, the
    Joseph update is written blockwise with ``K = P⁻[:, :3] S⁻¹`` from a 3x3
    Cholesky. Same equations as :func:`kalman_predict`/:func:`kalman_update`.
    x0 (B, 6), P0 (B, 6, 6), zs (T, B, 3), Rs (T, B, 3, 3), ms (T, B), h () or (T,),
    Q (6, 6) or (T, 6, 6).
    """
    dt = x0.dtype
    tiny = float(jnp.finfo(dt).tiny)
    c2pi = 3.0 * math.log(2.0 * math.pi)
    x = tuple(x0[:, i] for i in range(6))
    pp = tuple(P0[:, i, j] for i, j in _PP)
    pv = tuple(tuple(P0[:, i, 3 + j] for j in range(3)) for i in range(3))
    vv = tuple(P0[:, 3 + i, 3 + j] for i, j in _PP)
    zs = jnp.moveaxis(zs, -1, 1)  # (T, 3, B): contiguous rows per step
    Rs = jnp.stack([Rs[..., i, j] for i, j in _PP], 1)  # (T, 6, B)

    def step(carry, inp):
        x, pp, pv, vv = carry
        if shared:
            z, R, m = inp
            hk, Qk = h, Q
        else:
            z, R, m, hk, Qk = inp
        # predict: x⁻ = F x, P⁻ = F P Fᵀ + Q (blockwise)
        xm = tuple(x[i] + hk * x[3 + i] for i in range(3)) + x[3:]
        h2 = hk * hk
        ppm = tuple(pp[k] + hk * (pv[i][j] + pv[j][i]) + h2 * vv[k] + Qk[i, j]
                    for k, (i, j) in enumerate(_PP))
        pvm = tuple(tuple(pv[i][j] + hk * _full3(vv)[i][j] + Qk[i, 3 + j]
                          for j in range(3)) for i in range(3))
        vvm = tuple(vv[k] + Qk[3 + i, 3 + j] for k, (i, j) in enumerate(_PP))
        # update (masked: R = I, z = H x⁻ -> ν = 0)
        Rm = tuple(jnp.where(m, R[k], float(i == j)) for k, (i, j) in enumerate(_PP))
        zm = tuple(jnp.where(m, z[i], xm[i]) for i in range(3))
        S = tuple(a + b for a, b in zip(ppm, Rm, strict=True))
        L = la.cholesky(S, tiny)
        Kt = [_chol_rows_cv(L, col) for col in (
            [ppm[0], ppm[1], ppm[2]], [ppm[1], ppm[3], ppm[4]], [ppm[2], ppm[4], ppm[5]],
            [pvm[0][0], pvm[1][0], pvm[2][0]], [pvm[0][1], pvm[1][1], pvm[2][1]],
            [pvm[0][2], pvm[1][2], pvm[2][2]])]  # Kt[j] = row j of K
        nu = tuple(zm[i] - xm[i] for i in range(3))
        xu = tuple(xm[j] + Kt[j][0] * nu[0] + Kt[j][1] * nu[1] + Kt[j][2] * nu[2]
                   for j in range(6))
        Kp, Kv = Kt[:3], Kt[3:]
        Pp, Pv, Rf = _full3(ppm), pvm, _full3(Rm)
        A = [[float(i == k) - Kp[i][k] for k in range(3)] for i in range(3)]
        mm = lambda a, b, i, j: a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j]  # noqa: E731
        mt = lambda a, b, i, j: a[i][0] * b[j][0] + a[i][1] * b[j][1] + a[i][2] * b[j][2]  # noqa: E731
        X = [[mm(A, Pp, i, j) for j in range(3)] for i in range(3)]
        Y = [[mm(A, Pv, i, j) for j in range(3)] for i in range(3)]
        KpR = [[mm(Kp, Rf, i, j) for j in range(3)] for i in range(3)]
        KvR = [[mm(Kv, Rf, i, j) for j in range(3)] for i in range(3)]
        Pvt = [[Pv[j][i] for j in range(3)] for i in range(3)]
        Z = [[Pvt[i][j] - mm(Kv, Pp, i, j) for j in range(3)] for i in range(3)]
        ppu = tuple(mt(X, A, i, j) + mt(KpR, Kp, i, j) for i, j in _PP)
        pvu = tuple(tuple(Y[i][j] - mt(X, Kv, i, j) + mt(KpR, Kv, i, j)
                          for j in range(3)) for i in range(3))
        vvu = tuple(_full3(vvm)[i][j] - mm(Kv, Pv, i, j) - mt(Z, Kv, i, j)
                    + mt(KvR, Kv, i, j) for i, j in _PP)
        y = _forward(L, nu)
        maha = y[0] ** 2 + y[1] ** 2 + y[2] ** 2
        ll = jnp.where(m, -0.5 * (maha + la.cho_logdet(L) + c2pi), 0.0)
        sel = lambda a, b: jnp.where(m, a, b)  # noqa: E731
        xf = tuple(map(sel, xu, xm))
        ppf = tuple(map(sel, ppu, ppm))
        pvf = tuple(tuple(map(sel, a, b)) for a, b in zip(pvu, pvm, strict=True))
        vvf = tuple(map(sel, vvu, vvm))
        return (xf, ppf, pvf, vvf), (xf, ppf, pvf, vvf, xm, ppm, pvm, vvm, nu, S, ll)

    inputs = (zs, Rs, ms) if shared else (zs, Rs, ms, h, Q)
    _, out = lax.scan(step, (x, pp, pv, vv), inputs, unroll=_UNROLL)
    xf, ppf, pvf, vvf, xm, ppm, pvm, vvm, nu, S, ll = out

    def cov6(pp, pv, vv):  # -> (T, B, 6, 6)
        P, V = _full3(pp), _full3(vv)
        rows = [[P[i][j] for j in range(3)] + [pv[i][j] for j in range(3)]
                for i in range(3)]
        rows += [[pv[j][i] for j in range(3)] + [V[i][j] for j in range(3)]
                 for i in range(3)]
        return jnp.stack([jnp.stack(r, -1) for r in rows], -2)

    return (jnp.stack(xf, -1), cov6(ppf, pvf, vvf), jnp.stack(xm, -1),
            cov6(ppm, pvm, vvm), jnp.stack(nu, -1), la.sym_to_matrix(S), ll)


def _chol_rows_cv(L, b):
    """Solve ``L Lᵀ y = b`` (3-vector of fields) with reciprocal pivots."""
    return la.cho_solve(L, tuple(b))


def kalman_filter(x0, P0, measurements, measurement_covs, *, transition, process_cov,
                  mask=None) -> KalmanFilterResult:
    """Run the CV Kalman filter over time with ``lax.scan`` (SPEC §3.3-§3.4).

    Args:
        x0: state before the first prediction (..., 6).
        P0: its covariance (..., 6, 6), SPD.
        measurements: position fixes (..., T, 3); masked steps may hold NaN.
        measurement_covs: ``R_k`` (..., T, 3, 3), SPD where not masked.
        transition: ``F`` (6, 6) shared or (..., T, 6, 6) per step (``F_k`` maps
            step k−1 to k).
        process_cov: ``Q`` (6, 6) or (..., T, 6, 6), PSD.
        mask: (..., T) steps with a valid fix; default all.

    Returns:
        :class:`KalmanFilterResult`.

    Raises:
        ValueError: on mismatched shapes, non-finite unmasked measurements or a
            covariance that is not positive (semi-)definite.

    Examples:
        >>> F, Q = constant_velocity_model(1.0, accel_psd=0.1)
        >>> zs = np.stack([np.arange(5.0), np.zeros(5), np.zeros(5)], -1)
        >>> res = kalman_filter(np.zeros(6), np.eye(6) * 10, zs,
        ...                     np.broadcast_to(np.eye(3), (5, 3, 3)),
        ...                     transition=F, process_cov=Q)
        >>> print(res.means.shape, round(float(res.means[-1, 0]), 3))
        (5, 6) 3.957
    """
    as_checked_array("x0", x0, (6,))
    check_covariance("P0", P0, size=6)
    check_shape("measurements", measurements, (None, 3))
    T = np.shape(measurements)[-2]
    check_shape("measurement_covs", measurement_covs, (T, 3, 3))
    if mask is not None:
        if np.ndim(mask) < 1 or np.shape(mask)[-1] != T:
            raise ValueError(f"`mask` must have shape (..., {T}), got {np.shape(mask)}")
    check_finite_masked("measurements", measurements, mask, 1)
    check_covariance("measurement_covs", measurement_covs, mask=mask, size=3)
    _check_model("transition", transition, T)
    _check_model("process_cov", process_cov, T)
    as_checked_array("transition", transition, (6, 6))
    _check_psd("process_cov", process_cov)
    dt = float_dtype(x0, P0, measurements, measurement_covs, transition, process_cov)
    x0, P0, zs, Rs, F, Q = (jnp.asarray(a, dt) for a in (
        x0, P0, measurements, measurement_covs, transition, process_cov))
    m = jnp.ones((T,), bool) if mask is None else jnp.asarray(mask).astype(bool)
    shared = F.ndim == 2 and Q.ndim == 2
    shapes = [x0.shape[:-1], P0.shape[:-2], zs.shape[:-2], Rs.shape[:-3], m.shape[:-1]]
    if not shared:
        shapes += [F.shape[:-3] if F.ndim > 2 else (), Q.shape[:-3] if Q.ndim > 2 else ()]
    batch = tuple(jnp.broadcast_shapes(*shapes))
    x0 = jnp.broadcast_to(x0, batch + (6,))
    P0 = jnp.broadcast_to(P0, batch + (6, 6))
    zs = _time_major(zs, T, batch, (3,))
    Rs = _time_major(Rs, T, batch, (3, 3))
    ms = _time_major(m, T, batch, ())
    if not shared:
        F = _time_major(F if F.ndim > 2 else jnp.broadcast_to(F, (T, 6, 6)), T, batch,
                        (6, 6))
        Q = _time_major(Q if Q.ndim > 2 else jnp.broadcast_to(Q, (T, 6, 6)), T, batch,
                        (6, 6))
    h = _cv_step_sizes(transition)
    Q_cv = None if h is None else _unbatched_model(process_cov)
    if Q_cv is not None:
        Q = jnp.asarray(Q_cv, dt)
        # CV fast path: structure-of-arrays kernel over a flat batch
        size = math.prod(batch)
        both_shared = h.ndim == 0 and Q.ndim == 2
        hh = jnp.asarray(h, dt) if both_shared else jnp.broadcast_to(
            jnp.asarray(h, dt), (T,))
        QQ = Q if both_shared else jnp.broadcast_to(Q, (T, 6, 6))
        fl = lambda a, core: a.reshape((T, size) + core)  # noqa: E731
        out = _filter_cv(x0.reshape((size, 6)), P0.reshape((size, 6, 6)),
                         fl(zs, (3,)), fl(Rs, (3, 3)), fl(ms, ()), hh, QQ,
                         shared=both_shared)
        out = tuple(a.reshape((T,) + batch + a.shape[2:]) for a in out)
    else:
        out = _filter(x0, P0, zs, Rs, ms, F, Q, shared=shared)
    xf, Pf, xp, Pp, nu, S, ll = out
    tv = lambda a, k: jnp.moveaxis(a, 0, -1 - k)  # noqa: E731
    lls = tv(ll, 0)
    return KalmanFilterResult(
        means=tv(xf, 1), covs=tv(Pf, 2), predicted_means=tv(xp, 1),
        predicted_covs=tv(Pp, 2), innovations=tv(nu, 1), innovation_covs=tv(S, 2),
        log_likelihoods=lls, log_likelihood=jnp.sum(lls, -1), mask=tv(ms, 0))


@jax.jit
def _smooth(xs, Ps, F, Q):
    # xs (T, ..., 6); F, Q (T, ..., 6, 6): element k+1 used for step k
    def step(carry, inp):
        xs_next, Ps_next = carry
        x, P, Fn, Qn = inp
        xp = jnp.einsum("...ij,...j->...i", Fn, x)
        Pp = _sym(Fn @ P @ jnp.swapaxes(Fn, -1, -2) + Qn)
        c = jax.scipy.linalg.cho_factor(Pp, lower=True)
        # G = P Fᵀ Pp⁻¹  <=>  Gᵀ = Pp⁻¹ F P   (Pp, P symmetric)
        G = jnp.swapaxes(jax.scipy.linalg.cho_solve(c, Fn @ P), -1, -2)
        x_s = x + jnp.einsum("...ij,...j->...i", G, xs_next - xp)
        P_s = _sym(P + G @ (Ps_next - Pp) @ jnp.swapaxes(G, -1, -2))
        return (x_s, P_s), (x_s, P_s, G)

    init = (xs[-1], Ps[-1])
    _, (xs_s, Ps_s, G) = lax.scan(step, init, (xs[:-1], Ps[:-1], F[1:], Q[1:]),
                                  reverse=True)
    xs_s = jnp.concatenate([xs_s, xs[-1:]], 0)
    Ps_s = jnp.concatenate([Ps_s, Ps[-1:]], 0)
    G = jnp.concatenate([G, jnp.zeros_like(G[-1:])], 0)
    return xs_s, Ps_s, G


def rts_smoother(filtered: KalmanFilterResult, *, transition, process_cov
                 ) -> SmootherResult:
    """Rauch-Tung-Striebel smoother (SPEC §3.5), a reverse ``lax.scan``.

    ``G_k = P_k F_{k+1}ᵀ (P⁻_{k+1})⁻¹`` (Cholesky solve), ``x^s_k = x_k +
    G_k (x^s_{k+1} − F_{k+1} x_k)``, ``P^s_k = P_k + G_k (P^s_{k+1} − P⁻_{k+1}) G_kᵀ``;
    masked steps need no special case. (filterpy's ``rts_smoother(Fs, Qs)`` indexes
    the model by the *earlier* step: its ``Fs[k]`` is this ``transition[k + 1]``.)

    Args:
        filtered: output of :func:`kalman_filter`.
        transition, process_cov: the model used to filter ((6, 6) or (..., T, 6, 6)).

    Returns:
        :class:`SmootherResult` (gain of the last step is 0).
    """
    xs, Ps = filtered.means, filtered.covs
    T = xs.shape[-2]
    _check_model("transition", transition, T)
    _check_model("process_cov", process_cov, T)
    dt = xs.dtype
    F = jnp.asarray(transition, dt)
    Q = jnp.asarray(process_cov, dt)
    batch = xs.shape[:-2]
    F = _time_major(F if F.ndim > 2 else jnp.broadcast_to(F, (T, 6, 6)), T, batch,
                    (6, 6))
    Q = _time_major(Q if Q.ndim > 2 else jnp.broadcast_to(Q, (T, 6, 6)), T, batch,
                    (6, 6))
    xs_s, Ps_s, G = _smooth(jnp.moveaxis(xs, -2, 0), jnp.moveaxis(Ps, -3, 0), F, Q)
    return SmootherResult(means=jnp.moveaxis(xs_s, 0, -2),
                          covs=jnp.moveaxis(Ps_s, 0, -3), gains=jnp.moveaxis(G, 0, -3))


def _mahalanobis(e, cov):
    L = jnp.linalg.cholesky(cov)
    y = jax.scipy.linalg.solve_triangular(L, e[..., None], lower=True)[..., 0]
    return jnp.sum(y * y, -1)


def nees(truth, estimate, cov) -> jax.Array:
    """Normalised estimation error squared ``(x − x̂)ᵀ P⁻¹ (x − x̂)`` (SPEC §3.6).

    Args:
        truth, estimate: (..., k) states (k = 6 full, 3 position only).
        cov: (..., k, k) SPD covariance of ``estimate``.

    Returns:
        (...) NEES ~ χ²(k) for a consistent filter.
    """
    dt = float_dtype(truth, estimate, cov)
    e = jnp.asarray(truth, dt) - jnp.asarray(estimate, dt)
    return _mahalanobis(e, jnp.asarray(cov, dt))


def nis(innovation, innovation_cov) -> jax.Array:
    """Normalised innovation squared ``νᵀ S⁻¹ ν`` (SPEC §3.6), ~ χ²(3)."""
    dt = float_dtype(innovation, innovation_cov)
    return _mahalanobis(jnp.asarray(innovation, dt), jnp.asarray(innovation_cov, dt))


def init_from_fix(fix, fix_cov, *, velocity_sigma):
    """``x₀ = [q̂₀; 0]``, ``P₀ = blkdiag(R₀, σ_v0² I₃)`` (SPEC §3.2).

    Args:
        fix: first position fix (..., 3).
        fix_cov: its covariance (..., 3, 3).
        velocity_sigma: prior velocity std σ_v0 [m/s] (≈ max target speed), (...).

    Returns:
        ``(x0 (..., 6), P0 (..., 6, 6))``.
    """
    as_checked_array("fix", fix, (3,))
    check_covariance("fix_cov", fix_cov, size=3)
    as_checked_array("velocity_sigma", velocity_sigma, positive=True)
    dt = float_dtype(fix, fix_cov, velocity_sigma)
    q = jnp.asarray(fix, dt)
    R = jnp.asarray(fix_cov, dt)
    sv = jnp.asarray(velocity_sigma, dt)
    batch = jnp.broadcast_shapes(q.shape[:-1], R.shape[:-2], sv.shape)
    R = jnp.broadcast_to(R, batch + (3, 3))
    Pv = (sv**2)[..., None, None] * jnp.eye(3, dtype=dt)
    Pv = jnp.broadcast_to(Pv, batch + (3, 3))
    z = jnp.zeros(batch + (3, 3), dt)
    P0 = jnp.concatenate([jnp.concatenate([R, z], -1), jnp.concatenate([z, Pv], -1)], -2)
    x0 = jnp.concatenate([jnp.broadcast_to(q, batch + (3,)), jnp.zeros(batch + (3,), dt)],
                         -1)
    return x0, P0


def init_two_point(fix0, cov0, fix1, cov1, dt):
    """Two-point differencing at the time of ``fix1`` (SPEC §3.2).

    ``x = [q̂₁; (q̂₁ − q̂₀)/Δt]``, ``P = [[R₁, R₁/Δt], [R₁/Δt, (R₀ + R₁)/Δt²]]``.

    Returns:
        ``(x (..., 6), P (..., 6, 6))``.
    """
    for name, a in (("fix0", fix0), ("fix1", fix1)):
        as_checked_array(name, a, (3,))
    check_covariance("cov0", cov0, size=3)
    check_covariance("cov1", cov1, size=3)
    as_checked_array("dt", dt, positive=True)
    dtype = float_dtype(fix0, cov0, fix1, cov1, dt)
    q0, R0, q1, R1, h = (jnp.asarray(a, dtype) for a in (fix0, cov0, fix1, cov1, dt))
    hh = h[..., None]
    x = jnp.concatenate(jnp.broadcast_arrays(q1, (q1 - q0) / hh), -1)
    h2 = h[..., None, None]
    R0, R1 = jnp.broadcast_arrays(R0, R1)
    P = jnp.concatenate([jnp.concatenate(jnp.broadcast_arrays(R1, R1 / h2), -1),
                         jnp.concatenate(jnp.broadcast_arrays(R1 / h2, (R0 + R1) / h2**2),
                                         -1)], -2)
    return x, P
