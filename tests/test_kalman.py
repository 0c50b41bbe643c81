"""Constant-velocity Kalman filter and RTS smoother (SPEC §3; T8-T12)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from filterpy.kalman import rts_smoother as fp_rts
from perception_helpers import cv_truth, unit

from phjax.perception import (
    KalmanFilterResult,
    chi2_band,
    chi2_quantile,
    constant_velocity_model,
    init_from_fix,
    init_two_point,
    kalman_filter,
    kalman_predict,
    kalman_update,
    nees,
    nis,
    rts_smoother,
    triangulate,
)


def random_problem(rng, T=30, per_step=True):
    dts = rng.uniform(0.05, 0.3, T) if per_step else np.full(T, 0.1)
    F, Q = constant_velocity_model(dts, accel_psd=np.array([0.5, 0.8, 0.05]))
    A = rng.normal(size=(T, 3, 3))
    R = A @ A.transpose(0, 2, 1) + 0.5 * np.eye(3)
    z = np.cumsum(rng.normal(size=(T, 3)), 0)
    mask = rng.uniform(size=T) > 0.25
    x0 = rng.normal(size=6)
    B = rng.normal(size=(6, 6))
    P0 = B @ B.T + np.eye(6)
    return x0, P0, z, R, np.asarray(F), np.asarray(Q), mask


def filterpy_run(x0, P0, z, R, F, Q, mask):
    kf = KalmanFilter(6, 3)
    kf.x, kf.P, kf.H = x0.copy(), P0.copy(), np.eye(3, 6)
    xs, Ps = [], []
    for k in range(len(z)):
        kf.predict(F=F[k], Q=Q[k])
        if mask[k]:
            kf.update(z[k], R=R[k])
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    return np.array(xs), np.array(Ps)


# ------------------------------------------------------------------ the model
def test_cv_model_cwna_dwna():
    F, Q = constant_velocity_model(0.2, accel_psd=1.5)
    want_F = np.eye(6)
    want_F[:3, 3:] = 0.2 * np.eye(3)
    np.testing.assert_array_equal(np.asarray(F), want_F)
    # Van Loan: Q = ∫ e^{Aτ} G q Gᵀ e^{Aτ}ᵀ dτ (independent oracle)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    G = np.zeros((6, 6))
    G[3:, 3:] = 1.5 * np.eye(3)
    M = scipy.linalg.expm(np.block([[-A, G], [np.zeros((6, 6)), A.T]]) * 0.2)
    want_Q = M[6:, 6:].T @ M[:6, 6:]
    np.testing.assert_allclose(np.asarray(Q), want_Q, rtol=1e-12, atol=1e-15)
    assert np.linalg.eigvalsh(np.asarray(Q)).min() > 0  # full rank
    _, Qd = constant_velocity_model(0.2, accel_sigma=0.3, kind="dwna")
    q1 = Q_discrete_white_noise(dim=2, dt=0.2, var=0.09)
    perm = np.array([0, 3, 1, 4, 2, 5])  # filterpy blocks per axis: [x vx y vy z vz]
    np.testing.assert_allclose(np.asarray(Qd)[np.ix_(perm, perm)],
                               scipy.linalg.block_diag(q1, q1, q1), rtol=1e-14)
    Fb, Qb = constant_velocity_model(np.array([0.1, 0.2]), accel_psd=1.0)
    assert Fb.shape == (2, 6, 6) and Qb.shape == (2, 6, 6)


# --------------------------------------------------------- T8 / T11 vs filterpy
def test_t8_t11_filter_and_smoother_match_filterpy():
    rng = np.random.default_rng(0)
    x0, P0, z, R, F, Q, mask = random_problem(rng)
    z_nan = np.where(mask[:, None], z, np.nan)  # masked steps hold NaN
    res = kalman_filter(x0, P0, z_nan, R, transition=F, process_cov=Q, mask=mask)
    xs, Ps = filterpy_run(x0, P0, z, R, F, Q, mask)
    np.testing.assert_allclose(np.asarray(res.means), xs, atol=1e-10, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(res.covs), Ps, atol=1e-10, rtol=1e-10)
    sm = rts_smoother(res, transition=F, process_cov=Q)
    # filterpy's Fs[k] propagates k -> k+1, i.e. our transition[k + 1]
    Fs = np.concatenate([F[1:], F[-1:]])
    Qs = np.concatenate([Q[1:], Q[-1:]])
    xs_s, Ps_s, _, _ = fp_rts(xs, Ps, Fs, Qs)
    np.testing.assert_allclose(np.asarray(sm.means), xs_s, atol=1e-10, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(sm.covs), Ps_s, atol=1e-10, rtol=1e-10)
    # float32: same inputs, documented tolerance 1e-4 (relative to the scale)
    r32 = kalman_filter(*(a.astype(np.float32) for a in (x0, P0, z, R)),
                        transition=F.astype(np.float32), process_cov=Q.astype(np.float32),
                        mask=mask)
    assert r32.means.dtype == np.float32 and r32.log_likelihood.dtype == np.float32
    np.testing.assert_allclose(np.asarray(r32.means), xs, rtol=1e-4,
                               atol=1e-4 * np.abs(xs).max())
    np.testing.assert_allclose(np.asarray(r32.covs), Ps, rtol=1e-4,
                               atol=1e-4 * np.abs(Ps).max())


def test_log_likelihood_matches_joint_gaussian_oracle():
    rng = np.random.default_rng(1)
    x0, P0, z, R, F, Q, mask = random_problem(rng, T=8)
    res = kalman_filter(x0, P0, z, R, transition=F, process_cov=Q, mask=mask)
    # brute-force joint Gaussian of the observed z_k (independent oracle)
    T = len(z)
    mean, cov = [], np.zeros((T, T, 6, 6))
    m, P = x0, P0
    Phi = [None] * T
    for k in range(T):
        m = F[k] @ m
        mean.append(m)
    # Cov(x_j, x_k) for j <= k: Φ(k, j) Cov(x_j)
    covs = []
    P = P0
    for k in range(T):
        P = F[k] @ P @ F[k].T + Q[k]
        covs.append(P)
    for k in range(T):
        for j in range(k + 1):
            Phi_kj = np.eye(6)
            for i in range(j + 1, k + 1):
                Phi_kj = F[i] @ Phi_kj
            cov[k, j] = Phi_kj @ covs[j]
            cov[j, k] = cov[k, j].T
    del Phi
    idx = np.flatnonzero(mask)
    Czz = np.block([[cov[a, b][:3, :3] + (R[a] if a == b else 0) for b in idx]
                    for a in idx])
    mz = np.concatenate([mean[a][:3] for a in idx])
    want = scipy.stats.multivariate_normal(mz, Czz).logpdf(np.concatenate(z[idx]))
    assert float(res.log_likelihood) == pytest.approx(want, rel=1e-11)
    np.testing.assert_array_equal(np.asarray(res.log_likelihoods)[~mask], 0.0)


# --------------------------------------------------------------- T9 masking
def test_t9_masked_update_is_bit_exact_and_nan_safe():
    rng = np.random.default_rng(2)
    x0, P0, z, R, F, Q, _ = random_problem(rng, T=2)
    xp, Pp = kalman_predict(jnp.asarray(x0), jnp.asarray(P0), F[0], Q[0])
    for bad_z, bad_R in [(np.full(3, np.nan), np.full((3, 3), np.nan)),
                         (np.full(3, 1e300), -np.eye(3)), (z[0], R[0])]:
        x, P, nu, S, ll = kalman_update(xp, Pp, bad_z, bad_R, mask=False)
        assert np.array_equal(np.asarray(x), np.asarray(xp))
        assert np.array_equal(np.asarray(P), np.asarray(Pp))
        assert float(ll) == 0.0 and np.isfinite(np.asarray(S)).all()
    x1, P1, *_ = kalman_update(xp, Pp, z[0], R[0], mask=True)
    assert not np.array_equal(np.asarray(x1), np.asarray(xp))


def test_t9_t12_gradients_finite_with_masked_nan_and_match_fd():
    rng = np.random.default_rng(3)
    x0, P0, z, R, _, _, mask = random_problem(rng, T=25)
    z = np.where(mask[:, None], z, np.nan)

    @jax.jit
    def loglik(log_q, zz):
        F, Q = constant_velocity_model(0.1, accel_psd=jnp.exp(log_q))
        return kalman_filter(x0, P0, zz, R, transition=F, process_cov=Q,
                             mask=mask).log_likelihood

    g, gz = jax.grad(loglik, argnums=(0, 1))(jnp.asarray([0.1, -0.3, 0.5]), z)
    assert np.isfinite(np.asarray(g)).all()
    assert np.isfinite(np.asarray(gz)).all() and np.all(np.asarray(gz)[~mask] == 0)
    lq = np.array([0.1, -0.3, 0.5])
    h = 1e-5
    fd = np.array([(loglik(lq + h * e, z) - loglik(lq - h * e, z)) / (2 * h)
                   for e in np.eye(3)])
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-5)
    assert np.abs(fd).max() > 1e-2


# ------------------------------------------------------- T10 consistency chain
def test_t10_consistency_chain():
    """SPEC §3.6 reference run: 50 runs x 300 steps, two orbiting UAVs."""
    runs, steps, dt = 50, 300, 0.1
    rng = np.random.default_rng(12345)
    x_init = np.array([0.0, 0.0, 0.0, 4.0, 2.0, 0.0])
    truth = cv_truth(rng, runs, steps, dt, 0.3, x_init)
    tt = np.arange(steps) * dt
    theta = 20.0 / 150.0 * tt
    orbit = np.stack([np.stack([150 * np.cos(theta + a), 150 * np.sin(theta + a),
                                np.full(steps, 100.0)], -1) for a in (0, np.pi / 2)], 1)
    centers = truth[:, :, None, :3] * [1, 1, 0] + orbit  # (runs, steps, 2, 3)
    d = unit(truth[:, :, None, :3] - centers)
    proj = np.eye(3) - d[..., :, None] * d[..., None, :]
    d_hat = unit(d + 2e-3 * np.einsum("...ij,...j->...i", proj,
                                      rng.standard_normal(d.shape)))
    c_hat = centers + rng.standard_normal(centers.shape)
    fix = triangulate(c_hat, d_hat, position_sigma=1.0, bearing_sigma=2e-3)
    mask = np.asarray(fix.valid) & (rng.uniform(size=(runs, steps)) > 0.2)
    F, Q = constant_velocity_model(dt, accel_sigma=0.3, kind="dwna")
    P0 = np.diag([4.0, 4, 4, 1, 1, 1])
    x0 = x_init + rng.standard_normal((runs, 6)) @ np.sqrt(P0)
    res = kalman_filter(x0, P0, fix.estimate, fix.covariance, transition=F,
                        process_cov=Q, mask=mask)
    e = np.asarray(nees(truth, res.means, res.covs))  # (runs, steps)
    s = np.asarray(nis(res.innovations, res.innovation_covs))
    avg_nees = e.mean()
    avg_nis = s[mask].mean()
    lo, hi = chi2_band(6, runs)
    inside = np.mean((e.mean(0) >= lo) & (e.mean(0) <= hi))
    assert 5.7 <= avg_nees <= 6.3, avg_nees
    assert 2.85 <= avg_nis <= 3.15, avg_nis
    assert inside >= 0.90, inside
    meas_rmse = np.sqrt(np.mean(np.sum((np.asarray(fix.estimate) - truth[..., :3]) ** 2,
                                       -1)[mask]))
    pred = np.sqrt(np.mean(np.trace(np.asarray(fix.covariance), axis1=-2,
                                    axis2=-1)[mask]))
    assert abs(meas_rmse / pred - 1) < 0.05, (meas_rmse, pred)


# ------------------------------------------------------ batching, jit, dtype
def test_batched_vmap_jit_and_no_retrace():
    rng = np.random.default_rng(4)
    probs = [random_problem(rng, T=15, per_step=False) for _ in range(3)]
    x0, P0, z, R, F, Q, mask = (np.stack(a) for a in zip(*probs, strict=True))
    F, Q = F[0, 0], Q[0, 0]  # shared model
    batched = kalman_filter(x0, P0, z, R, transition=F, process_cov=Q, mask=mask)
    assert isinstance(batched, KalmanFilterResult) and batched.means.shape == (3, 15, 6)
    for i in range(3):
        one = kalman_filter(x0[i], P0[i], z[i], R[i], transition=F, process_cov=Q,
                            mask=mask[i])
        np.testing.assert_allclose(np.asarray(batched.covs[i]), np.asarray(one.covs),
                                   rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(np.asarray(batched.log_likelihood[i]),
                                   np.asarray(one.log_likelihood), rtol=1e-13)
    traces = []

    def f(a, b, c, d, m):
        traces.append(1)
        return kalman_filter(a, b, c, d, transition=F, process_cov=Q, mask=m)

    fj = jax.jit(f)
    vm = jax.vmap(f)(x0, P0, z, R, mask)
    jt = fj(x0, P0, z, R, mask)
    np.testing.assert_allclose(np.asarray(vm.means), np.asarray(batched.means), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(jt.means), np.asarray(batched.means), rtol=1e-13)
    n = len(traces)
    fj(x0 + 1, P0 * 2, z * 3, R * 4, ~mask)
    assert len(traces) == n
    # per-step model with a leading batch axis
    Fs = np.broadcast_to(F, (3, 15, 6, 6))
    per = kalman_filter(x0, P0, z, R, transition=Fs, process_cov=np.broadcast_to(Q, Fs.shape),
                        mask=mask)
    np.testing.assert_allclose(np.asarray(per.means), np.asarray(batched.means), rtol=1e-13)


def test_nees_nis_band_and_init_helpers():
    rng = np.random.default_rng(5)
    B = rng.normal(size=(6, 6))
    P = B @ B.T + np.eye(6)
    e = rng.normal(size=6)
    assert float(nees(e, np.zeros(6), P)) == pytest.approx(e @ np.linalg.solve(P, e))
    assert float(nis(e[:3], P[:3, :3])) == pytest.approx(
        e[:3] @ np.linalg.solve(P[:3, :3], e[:3]))
    for (dof, M), want in {(6, 10): (4.05, 8.33), (6, 50): (5.08, 7.00),
                           (6, 100): (5.34, 6.70), (3, 10): (1.68, 4.70),
                           (3, 50): (2.36, 3.72)}.items():
        lo, hi = chi2_band(dof, M)
        assert (round(lo, 2), round(hi, 2)) == want
        assert lo == pytest.approx(scipy.stats.chi2.ppf(0.025, dof * M) / M, rel=1e-12)
    for k, want in zip((2, 3, 4), (6.63, 11.34, 15.09), strict=True):  # SPEC §2.2 gates
        assert round(chi2_quantile(0.99, 2 * k - 3), 2) == want
    R0, R1 = np.diag([1.0, 2, 3]), np.diag([2.0, 1, 1])
    x, P = init_from_fix(np.ones(3), R0, velocity_sigma=5.0)
    np.testing.assert_array_equal(np.asarray(x), [1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(P), scipy.linalg.block_diag(R0, 25 * np.eye(3)))
    x, P = init_two_point(np.zeros(3), R0, np.ones(3), R1, 0.5)
    np.testing.assert_allclose(np.asarray(x), [1, 1, 1, 2, 2, 2])
    np.testing.assert_allclose(np.asarray(P), np.block([[R1, R1 / 0.5],
                                                       [R1 / 0.5, (R0 + R1) / 0.25]]))


def test_validation_messages():
    rng = np.random.default_rng(6)
    x0, P0, z, R, F, Q, mask = random_problem(rng, T=5, per_step=False)
    kw = {"transition": F[0], "process_cov": Q[0]}
    with pytest.raises(ValueError, match=r"`P0` must be a symmetric positive definite "
                                         r"6x6 covariance, got one that is not positive"):
        kalman_filter(x0, -P0, z, R, **kw)
    with pytest.raises(ValueError, match=r"`measurement_covs` must have shape "
                                         r"\(\.\.\., 5, 3, 3\), got \(4, 3, 3\)"):
        kalman_filter(x0, P0, z, R[:4], **kw)
    z_bad = z.copy()
    z_bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"`measurements` must be finite, got nan at "
                                         r"index \[2, 1\]"):
        kalman_filter(x0, P0, z_bad, R, **kw)
    R_bad = R.copy()
    R_bad[3] = -np.eye(3)
    with pytest.raises(ValueError, match=r"`measurement_covs` .* at batch index \[3\]"):
        kalman_filter(x0, P0, z, R_bad, **kw)
    kalman_filter(x0, P0, z_bad, R_bad, mask=np.array([1, 1, 0, 0, 1], bool), **kw)
    with pytest.raises(ValueError, match=r"`process_cov` must be symmetric positive semi"):
        kalman_filter(x0, P0, z, R, transition=F[0], process_cov=-Q[0])
    with pytest.raises(ValueError, match=r"`transition` must have shape \(6, 6\) or "
                                         r"\(\.\.\., 5, 6, 6\)"):
        kalman_filter(x0, P0, z, R, transition=F[:3], process_cov=Q[0])
    with pytest.raises(ValueError, match=r"`accel_sigma` is required for kind='dwna'"):
        constant_velocity_model(0.1, accel_psd=1.0, kind="dwna")
    with pytest.raises(ValueError, match=r"`dt` must be positive, got 0.0"):
        constant_velocity_model(0.0, accel_psd=1.0)
