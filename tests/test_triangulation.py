"""Multi-view triangulation (SPEC §2; test vectors T3, T4, T6, T7, T12)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from perception_helpers import (
    OFFSET,
    line_geometry,
    look_at_frame,
    noisy_views,
    spread_geometry,
    unit,
)

from phjax.perception import (
    PinholeCamera,
    Triangulation,
    camera_pose_from_frame,
    pixel_to_bearing,
    project,
    triangulate,
    triangulation_crlb,
    triangulation_loss,
    two_view_triangulate,
)

tri_jit = jax.jit(triangulate)


def rays_at_angle(gamma, rng_m=300.0, target=OFFSET):
    """Two cameras at range ``rng_m`` seeing ``target`` with parallax ``gamma``."""
    h = 0.5 * gamma
    dirs = np.array([[np.sin(-h), -np.cos(-h), 0.0], [np.sin(h), -np.cos(h), 0.0]])
    c = target - rng_m * dirs
    return c, unit(target - c)


# ------------------------------------------------------------- T3 / T4 noise-free
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_t3_two_view_closed_form_equals_least_squares(dtype):
    rng = np.random.default_rng(0)
    q = OFFSET + rng.normal(size=(50, 3)) * 20
    c = OFFSET + rng.normal(size=(50, 2, 3)) * 150
    d = unit(q[:, None] - c + rng.normal(size=(50, 2, 3)) * 3.0)  # skew rays
    mid, l1, l2, gap = two_view_triangulate(c[:, 0].astype(dtype), d[:, 0].astype(dtype),
                                            c[:, 1].astype(dtype), d[:, 1].astype(dtype))
    res = triangulate(c.astype(dtype), d.astype(dtype))
    assert res.estimate.dtype == dtype and mid.dtype == dtype
    tol = 1e-9 if dtype == np.float64 else 1e-4 * 30  # f32: 1e-4 m at |c−c̄|~1e2
    np.testing.assert_allclose(np.asarray(res.estimate), np.asarray(mid), atol=tol)
    assert np.median(np.asarray(gap)) > 1.0  # genuinely skew rays
    # closest points: the gap is perpendicular to both rays (f64 oracle)
    mid64, l1, l2, _ = two_view_triangulate(c[:, 0], d[:, 0], c[:, 1], d[:, 1])
    diff = (c[:, 0] + np.asarray(l1)[:, None] * d[:, 0]) - (
        c[:, 1] + np.asarray(l2)[:, None] * d[:, 1])
    np.testing.assert_allclose(np.sum(diff * d[:, 0], -1), 0, atol=1e-9)
    np.testing.assert_allclose(np.sum(diff * d[:, 1], -1), 0, atol=1e-9)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_t4_noise_free_views_recover_target(dtype):
    """n = 2, 3, 4 views in one padded, masked batch."""
    rng = np.random.default_rng(7)
    qs, cs, ms = [], [], []
    for n in (2, 3, 4, 2, 3, 4):
        q, c = spread_geometry(n, rng.uniform(80, 300, 6), rng.uniform(-0.2, 0.2, (6, 2)),
                               target=np.array([500.0, -300.0, 20.0]))
        qs.append(q)
        cs.append(np.concatenate([c, np.zeros((4 - n, 3))]))
        ms.append(np.arange(4) < n)
    q, c, m = np.array(qs), np.array(cs), np.array(ms)
    d = unit(q[:, None] - c + 1e-3 * ~m[..., None])
    for sig in ({}, {"position_sigma": 1.0, "bearing_sigma": 2e-3}):
        res = triangulate(c.astype(dtype), d.astype(dtype), mask=m, **sig)
        assert res.estimate.dtype == dtype and res.covariance.dtype == dtype
        np.testing.assert_allclose(np.asarray(res.estimate), q,
                                   atol=1e-9 if dtype == np.float64 else 1e-4 * 1.5)
        assert np.all(res.valid) and np.all(res.cheirality) and not np.any(res.warning)
        want = np.where(m, np.linalg.norm(q[:, None] - c, axis=-1), 0)
        np.testing.assert_allclose(np.asarray(res.ranges), want,
                                   rtol=1e-12 if dtype == np.float64 else 1e-5)
        np.testing.assert_array_equal(np.asarray(res.num_views), m.sum(-1))


def test_t4_cheirality_negative_case_rejected():
    q, c = line_geometry(3, 200.0)
    d = unit(q - c)
    d[1] = -d[1]  # same line, pointing away from the target
    res = triangulate(c, d, position_sigma=1.0, bearing_sigma=1e-3)
    np.testing.assert_allclose(np.asarray(res.estimate), q, atol=1e-9)
    assert not bool(res.cheirality) and not bool(res.valid)
    assert float(res.ranges[1]) < 0


# ------------------------------------------------------------------- round trip
def _round_trip_case(n, seed):
    rng = np.random.default_rng(seed)
    target = rng.uniform(-2000, 2000, 3) * [1, 1, 0.01]
    _, c = spread_geometry(n, rng.uniform(50, 400, 6), rng.uniform(-0.3, 0.3, (6, 2)),
                           target=target)
    aim = target + rng.normal(size=(n, 3)) * 5
    frames = np.stack([look_at_frame(c[i], aim[i], rng.uniform(-3, 3)) for i in range(n)])
    pad = lambda a, fill: np.concatenate([a, np.broadcast_to(fill, (6 - n,) + a.shape[1:])])  # noqa: E731
    fx, fy, sk = rng.uniform(500, 2000), rng.uniform(500, 2000), rng.uniform(-2, 2)
    return (target, pad(c, 0.0), pad(frames, np.eye(3)), pad(rng.uniform(-0.3, 0.3, n), 0.0),
            np.arange(6) < n, (fx, fy, sk))


@jax.jit
def _round_trip(target, c, frames, tilt, mask, K):
    cam = PinholeCamera(K=K, width=jnp.asarray(1280.0), height=jnp.asarray(720.0),
                        z_min=jnp.asarray(0.01), max_range=jnp.asarray(jnp.inf))
    R = camera_pose_from_frame(frames, tilt)
    uv, _, ok = project(cam, R, c, target)
    d = pixel_to_bearing(cam, R, uv)
    return triangulate(c, d, mask=mask), jnp.all(ok | ~mask)


@settings(deadline=None, max_examples=200)
@given(n=st.integers(2, 6), seed=st.integers(0, 2**31 - 1))
def test_round_trip_project_bearing_triangulate(n, seed):
    target, c, frames, tilt, mask, (fx, fy, sk) = _round_trip_case(n, seed)
    K = np.array([[fx, sk, 640.0], [0, fy, 360.0], [0, 0, 1]])
    res, ok = _round_trip(target, c, frames, tilt, mask, K)
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(res.estimate), target, atol=1e-9)
    assert bool(res.valid) and int(res.num_views) == n


# ---------------------------------------------------------------- T6 Monte Carlo
GEOMETRIES = [  # (views, range m, sigma_b rad, sigma_p m)
    (2, 100.0, 1e-3, 0.5), (2, 300.0, 5e-3, 2.0), (2, 200.0, 5e-3, 0.5),
    (3, 200.0, 1e-3, 2.0), (3, 300.0, 5e-3, 0.5), (4, 100.0, 5e-3, 2.0),
    (4, 300.0, 1e-3, 0.5), (4, 200.0, 1e-3, 2.0),
]


@pytest.fixture(scope="module")
def monte_carlo():
    trials, nmax = 10_000, 4
    rng = np.random.default_rng(20240601)
    C = np.zeros((len(GEOMETRIES), trials, nmax, 3))
    D = np.zeros_like(C)
    M = np.zeros((len(GEOMETRIES), 1, nmax), bool)
    SP = np.zeros((len(GEOMETRIES), 1, 1))
    SB = np.zeros_like(SP)
    Q, bound = [], []
    for g, (n, r, sb, sp) in enumerate(GEOMETRIES):
        q, c = line_geometry(n, r)
        ch, dh = noisy_views(rng, q, c, sp, sb, trials)
        C[g, :, :n], D[g, :, :n], M[g, 0, :n] = ch, dh, True
        D[g, :, n:] = np.nan  # padding holds garbage
        SP[g], SB[g] = sp, sb
        Q.append(q)
        bound.append(np.asarray(triangulation_crlb(q, c, position_sigma=sp,
                                                   bearing_sigma=sb)))
    res = triangulate(C, D, mask=M, position_sigma=SP, bearing_sigma=SB)
    return res, np.array(Q), np.array(bound)


def test_t6_rmse_matches_crlb_and_predicted_covariance(monte_carlo):
    res, Q, bound = monte_carlo
    err = np.asarray(res.estimate) - Q[:, None]
    assert np.isfinite(err).all()
    rmse = np.sqrt(np.mean(np.sum(err**2, -1), -1))
    ratio = rmse / np.sqrt(np.trace(bound, axis1=-2, axis2=-1))
    assert np.all((ratio > 0.97) & (ratio < 1.03)), ratio
    pred = np.mean(np.trace(np.asarray(res.covariance), axis1=-2, axis2=-1), -1)
    emp = np.mean(np.sum(err**2, -1), -1)
    assert np.all(np.abs(pred / emp - 1) < 0.07), pred / emp


def test_t6_chi2_statistic_and_gate_rate(monte_carlo):
    res, _, _ = monte_carlo
    dof = np.array([2 * g[0] - 3 for g in GEOMETRIES])
    chi2 = np.asarray(res.chi2)
    np.testing.assert_allclose(chi2.mean(-1) / dof, 1.0, atol=0.06)
    valid = np.asarray(res.valid).mean(-1)
    assert np.all((valid > 0.98) & (valid < 0.9995)), valid  # ~1 % rejected
    np.testing.assert_array_equal(np.asarray(res.num_views)[:, 0], [g[0] for g in
                                                                  GEOMETRIES])


def test_chi2_gate_rejects_gross_outlier():
    q, c = line_geometry(4, 200.0)
    d = unit(q - c)
    good = triangulate(c, d, position_sigma=1.0, bearing_sigma=1e-3)
    d = d.copy()  # jax may alias the NumPy buffer until `good` is computed (async)
    d[2] = unit(d[2] + [0.0, 0.0, 0.05])  # 50 mrad attitude error on one UAV
    bad = triangulate(c, d, position_sigma=1.0, bearing_sigma=1e-3)
    assert bool(good.valid) and not bool(bad.valid) and bool(bad.cheirality)
    assert float(bad.chi2) > 2 * 15.09  # 99 % gate for 5 dof


# ------------------------------------------------------------- T7 degenerate sweep
def test_t7_condition_gates():
    gammas = np.deg2rad([90, 30, 10, 5, 3.6, 2.0, 1.5, 1.1, 0.5, 0.1, 1e-4, 0.0])
    c, d = jax.vmap(lambda g: (g, g))(gammas)  # placeholder to keep shapes explicit
    c = np.stack([rays_at_angle(g)[0] for g in gammas])
    d = np.stack([rays_at_angle(g)[1] for g in gammas])
    res = triangulate(c, d, position_sigma=1.0, bearing_sigma=2e-3)
    kappa = np.asarray(res.condition)
    want = 1 / np.sin(gammas[:-1] / 2) ** 2  # = 2/(1 − cos γ) without cancellation
    np.testing.assert_allclose(kappa[:-1], want, rtol=1e-9)
    assert np.isfinite(kappa).all() and kappa[-1] >= 1e15
    valid, warn = np.asarray(res.valid), np.asarray(res.warning)
    np.testing.assert_array_equal(valid, kappa <= 1e4)
    np.testing.assert_array_equal(warn, (kappa > 1e3) & (kappa <= 1e4))
    assert warn.sum() == 3  # 2.0°, 1.5°, 1.1°
    assert np.isfinite(np.asarray(res.estimate)).all()
    assert np.isfinite(np.asarray(res.covariance)).all()
    # table of SPEC §2.4 and custom thresholds (arrays: no recompile)
    np.testing.assert_allclose(kappa[[0, 1, 2, 3]], [2, 14.9, 132, 526], rtol=4e-3)
    res2 = triangulate(c, d, kappa_warn=10.0, kappa_reject=100.0)
    np.testing.assert_array_equal(np.asarray(res2.valid), kappa <= 100)


def test_general_n_condition_matches_numpy():
    rng = np.random.default_rng(5)
    d = unit(rng.normal(size=(200, 4, 3)) + [0, 0, 3])
    c = rng.normal(size=(200, 4, 3)) * 100
    res = triangulate(c, d)
    A = 4 * np.eye(3) - np.einsum("bni,bnj->bij", d, d)
    ev = np.linalg.eigvalsh(A)
    np.testing.assert_allclose(np.asarray(res.condition), ev[:, -1] / ev[:, 0], rtol=1e-8)


# ----------------------------------------------------------- masks and degenerate
def test_masked_and_insufficient_views_are_finite():
    q, c = line_geometry(4, 150.0)
    d = unit(q - c)
    c2, d2 = c.copy(), d.copy()
    c2[3], d2[3] = np.nan, np.inf
    m = np.array([1, 1, 1, 0], bool)
    full = triangulate(c[:3], d[:3], position_sigma=1.0, bearing_sigma=1e-3)
    masked = triangulate(c2, d2, mask=m, position_sigma=1.0, bearing_sigma=1e-3)
    np.testing.assert_allclose(np.asarray(masked.estimate), np.asarray(full.estimate),
                               atol=1e-9)
    np.testing.assert_allclose(np.asarray(masked.covariance),
                               np.asarray(full.covariance), rtol=1e-9)
    assert float(masked.ranges[3]) == 0.0
    for mk in ([1, 0, 0, 0], [0, 0, 0, 0]):
        r = triangulate(c2, d2, mask=np.array(mk, bool), position_sigma=1.0,
                        bearing_sigma=1e-3)
        leaves = jax.tree_util.tree_leaves(r)
        assert all(np.isfinite(np.asarray(x, float)).all() for x in leaves)
        assert not bool(r.valid) and int(r.num_views) == sum(mk)


def _trace_cov(centers, target, mask, sigma=True):
    d = (target - centers) / jnp.linalg.norm(target - jnp.where(
        mask[:, None], centers, 0.0) + 1e-300, axis=-1, keepdims=True)
    kw = {"position_sigma": 1.0, "bearing_sigma": 2e-3} if sigma else {}
    res = triangulate(centers, d, mask=mask, **kw)
    return jnp.trace(res.covariance) + jnp.sum(res.estimate)


grad_tr = jax.jit(jax.grad(_trace_cov), static_argnames="sigma")


def test_gradients_finite_near_parallel_and_masked():
    for g in (np.deg2rad(0.5), 1e-7, 0.0):
        c, _ = rays_at_angle(g)
        cm = np.concatenate([c, np.full((1, 3), np.nan)])
        m = np.array([1, 1, 0], bool)
        gr = np.asarray(grad_tr(jnp.asarray(cm), OFFSET, m))
        assert np.isfinite(gr).all(), (g, gr)
        assert np.all(gr[2] == 0)
    q, c = line_geometry(3, 200.0)
    gl = jax.jit(jax.grad(triangulation_loss, argnums=(0, 1, 2)))(
        q + 1.0, c, np.concatenate([unit(q - c)[:2], np.zeros((1, 3))]),
        mask=np.array([1, 1, 0], bool))
    assert all(np.isfinite(np.asarray(x)).all() for x in gl)


def test_t12_grad_trace_cov_matches_central_differences():
    q, c = line_geometry(3, 200.0)
    c = c + np.random.default_rng(1).normal(size=c.shape) * 10
    m = np.ones(3, bool)
    g = np.asarray(grad_tr(jnp.asarray(c), q, m))
    f = jax.jit(_trace_cov)
    h = 1e-4
    fd = np.zeros_like(c)
    for i in range(3):
        for j in range(3):
            e = np.zeros_like(c)
            e[i, j] = h
            fd[i, j] = (f(c + e, q, m) - f(c - e, q, m)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    assert np.abs(g).max() > 1e-3  # non-trivial dependence


def test_loss_minimised_at_estimate_and_matches_definition():
    rng = np.random.default_rng(2)
    q, c = line_geometry(4, 200.0)
    ch, dh = noisy_views(rng, q, c, 1.0, 2e-3, 1)
    w = rng.uniform(0.5, 2, 4)
    res = triangulate(ch[0], dh[0])
    g = jax.grad(triangulation_loss)(res.estimate, ch[0], dh[0])
    np.testing.assert_allclose(np.asarray(g), 0, atol=1e-9)
    x = q + 3.0
    rel = x - ch[0]
    want = np.sum(w * np.sum((rel - np.sum(rel * dh[0], -1, keepdims=True) * dh[0]) ** 2,
                             -1))
    got = float(triangulation_loss(x, ch[0], 7 * dh[0], weights=w))
    assert got == pytest.approx(want, rel=1e-12)


# ------------------------------------------------ jit, vmap, dtype, retracing
def test_jit_vmap_eager_and_float32():
    rng = np.random.default_rng(4)
    q, c = line_geometry(3, 250.0)
    ch, dh = noisy_views(rng, q, c, 1.0, 2e-3, 6)
    eager = triangulate(ch, dh, position_sigma=1.0, bearing_sigma=2e-3)
    jitted = tri_jit(ch, dh, position_sigma=1.0, bearing_sigma=2e-3)
    vm = jax.vmap(lambda a, b: triangulate(a, b, position_sigma=1.0,
                                           bearing_sigma=2e-3))(ch, dh)
    loop = [triangulate(a, b, position_sigma=1.0, bearing_sigma=2e-3)
            for a, b in zip(ch, dh, strict=True)]
    # compiled, batched and eager code may sum in another order: allow a few
    # ulps scaled by the problem's condition number, relative to each
    # quantity's magnitude (measured: <= 2 eps cond on the covariance)
    cond = float(np.max(np.asarray(eager.condition)))
    for field in ("estimate", "covariance", "chi2", "condition"):
        e = np.asarray(getattr(eager, field))
        atol = 16 * np.finfo(np.float64).eps * cond * np.max(np.abs(e))
        for got in (getattr(jitted, field), getattr(vm, field),
                    np.stack([getattr(x, field) for x in loop])):
            np.testing.assert_allclose(np.asarray(got), e, rtol=0, atol=atol)
    r32 = triangulate(ch.astype(np.float32), dh.astype(np.float32),
                      position_sigma=np.float32(1.0), bearing_sigma=np.float32(2e-3))
    for leaf in (r32.estimate, r32.covariance, r32.chi2, r32.condition, r32.ranges):
        assert leaf.dtype == np.float32
    np.testing.assert_allclose(np.asarray(r32.estimate), np.asarray(eager.estimate),
                               atol=2e-3)
    np.testing.assert_allclose(np.asarray(r32.covariance), np.asarray(eager.covariance),
                               rtol=1e-3, atol=1e-5)
    assert isinstance(eager, Triangulation)


def test_no_retrace_for_new_values():
    traces = []

    @jax.jit
    def f(c, d, sp, sb, kr):
        traces.append(1)
        return triangulate(c, d, position_sigma=sp, bearing_sigma=sb, kappa_reject=kr)

    q, c = line_geometry(3, 200.0)
    f(c, unit(q - c), 1.0, 2e-3, 1e4)
    f(c + 1, unit(q - c - 1), 2.0, 1e-3, 5e3)
    assert len(traces) == 1


# ------------------------------------------------------------------- bad input
def test_validation_messages():
    q, c = line_geometry(3, 200.0)
    d = unit(q - c)
    with pytest.raises(ValueError, match=r"`bearings` must have shape \(\.\.\., 3, 3\)"):
        triangulate(c, d[:2])
    with pytest.raises(ValueError, match=r"`centers` must have shape \(\.\.\., n, 3\)"):
        triangulate(c[:, :2], d)
    with pytest.raises(ValueError, match=r"`mask` must have shape \(\.\.\., 3\), got \(2,\)"):
        triangulate(c, d, mask=np.ones(2, bool))
    c_bad = c.copy()
    c_bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"`centers` must be finite, got nan at index \[1, 2\]"):
        triangulate(c_bad, d)
    triangulate(c_bad, d, mask=np.array([1, 0, 1], bool))  # masked NaN is fine
    d_bad = d.copy()
    d_bad[0] = 0
    with pytest.raises(ValueError, match=r"`bearings` must be non-zero vectors.*\[0\]"):
        triangulate(c, d_bad)
    with pytest.raises(ValueError, match=r"`bearing_sigma` must be non-negative, got -0.1"):
        triangulate(c, d, bearing_sigma=-0.1)
    with pytest.raises(ValueError, match=r"`position_sigma` must be a scalar or have shape"):
        triangulate(c, d, position_sigma=np.ones(2))
