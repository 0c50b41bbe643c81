"""Cramér-Rao bounds (SPEC §4; test vector T5, planning costs, posterior CRB)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from perception_helpers import crlb_oracle, line_geometry, spread_geometry, unit

from phjax.perception import (
    a_optimality,
    constant_velocity_model,
    d_optimality,
    fisher_information,
    kalman_filter,
    posterior_crb,
    triangulate,
    triangulation_crlb,
)


def two_views(gamma, r=300.0):
    h = 0.5 * gamma
    q = np.array([100.0, 200.0, 0.0])
    c = q - r * np.array([[np.sin(-h), -np.cos(-h), 0.0], [np.sin(h), -np.cos(h), 0.0]])
    return q, c


# ------------------------------------------------------------------------- T5
def test_t5_two_view_closed_form():
    """SPEC §4.2: two cameras at 300 m, 50 m apart, 2 mrad, 1 m -> 9.9642 m."""
    q, c = line_geometry(2, 300.0, height=0.0, target=np.zeros(3))
    c[:, 1] = -np.sqrt(300.0**2 - 25.0**2)
    gamma = np.arccos(np.dot(unit(q - c[0]), unit(q - c[1])))
    assert np.rad2deg(gamma) == pytest.approx(9.5604, abs=5e-5)
    C = np.asarray(triangulation_crlb(q, c, position_sigma=1.0, bearing_sigma=2e-3))
    s2 = 1.0 + 300.0**2 * 0.002**2
    assert s2 == pytest.approx(1.36)
    want = np.sqrt(s2) * np.sqrt(0.5 + 2.0 / np.sin(gamma) ** 2)
    assert np.sqrt(np.trace(C)) == pytest.approx(want, rel=1e-9)
    assert round(float(np.sqrt(np.trace(C))), 4) == 9.9642
    ev = np.sort(np.linalg.eigvalsh(C))
    np.testing.assert_allclose(ev, np.sort([s2 / 2, s2 / (1 + np.cos(gamma)),
                                            s2 / (1 - np.cos(gamma))]), rtol=1e-9)


@pytest.mark.parametrize("deg", [90.0, 30.0, 9.56, 2.0, 0.5])
def test_t5_kappa_and_bound_vs_parallax(deg):
    g = np.deg2rad(deg)
    q, c = two_views(g)
    res = triangulate(c, unit(q - c))
    assert float(res.condition) == pytest.approx(2 / (1 - np.cos(g)), rel=1e-9)
    C = np.asarray(triangulation_crlb(q, c, position_sigma=0.5, bearing_sigma=1e-3))
    s = np.sqrt(0.25 + 300.0**2 * 1e-6)
    assert np.sqrt(np.trace(C)) == pytest.approx(s * np.sqrt(0.5 + 2 / np.sin(g) ** 2),
                                                 rel=1e-9)
    # depth std along the bisector: σ⊥ / (√2 sin(γ/2))
    b = unit(q - c.mean(0))
    assert np.sqrt(b @ C @ b) == pytest.approx(s / (np.sqrt(2) * np.sin(g / 2)), rel=1e-9)


# --------------------------------------------------------- general-n oracle
@pytest.mark.parametrize("n", [2, 3, 5])
def test_fisher_matches_dense_schur_complement(n):
    rng = np.random.default_rng(n)
    q, c = spread_geometry(n, rng.uniform(100, 300, 6), rng.uniform(-0.2, 0.2, (6, 2)))
    Fq, C = crlb_oracle(q, c, 1.5, 3e-3)
    np.testing.assert_allclose(np.asarray(fisher_information(
        q, c, position_sigma=1.5, bearing_sigma=3e-3)), Fq, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(np.asarray(triangulation_crlb(
        q, c, position_sigma=1.5, bearing_sigma=3e-3)), C, rtol=1e-9)
    assert float(a_optimality(q, c, position_sigma=1.5, bearing_sigma=3e-3)) == \
        pytest.approx(np.trace(C), rel=1e-9)
    assert float(d_optimality(q, c, position_sigma=1.5, bearing_sigma=3e-3)) == \
        pytest.approx(-np.linalg.slogdet(Fq)[1], rel=1e-9)


def test_per_camera_sigmas_and_mask():
    q, c = line_geometry(4, 200.0)
    sp = np.array([0.5, 1.0, 2.0, 9.0])
    sb = np.array([1e-3, 2e-3, 5e-3, 9.0])
    m = np.array([1, 1, 1, 0], bool)
    got = np.asarray(triangulation_crlb(q, c, position_sigma=sp, bearing_sigma=sb, mask=m))
    r = np.linalg.norm(q - c, axis=-1)
    d = unit(q - c)
    F = sum((np.eye(3) - np.outer(d[i], d[i])) / (sp[i] ** 2 + r[i] ** 2 * sb[i] ** 2)
            for i in range(3))
    np.testing.assert_allclose(got, np.linalg.inv(F), rtol=1e-9)


def test_singular_and_masked_bounds_are_finite_with_finite_gradients():
    q, c = line_geometry(3, 200.0)
    cases = [np.array([1, 0, 0], bool), np.zeros(3, bool), np.ones(3, bool)]
    cpar = np.stack([c[0], c[0] + 50 * unit(c[0] - q), c[2]])  # two collinear views
    grad = jax.jit(jax.grad(lambda cc, m: a_optimality(
        q, cc, position_sigma=1.0, bearing_sigma=2e-3, mask=m)))
    for cc, m in [(c, cases[0]), (c, cases[1]), (cpar, np.array([1, 1, 0], bool))]:
        C = np.asarray(triangulation_crlb(q, cc, position_sigma=1.0, bearing_sigma=2e-3,
                                          mask=m))
        assert np.isfinite(C).all() and np.trace(C) > 1e6  # unobservable: huge
        assert np.isfinite(np.asarray(grad(cc, m))).all()
    # target at a camera centre contributes nothing, no NaN
    F = fisher_information(c[0], c, position_sigma=1.0, bearing_sigma=2e-3)
    assert np.isfinite(np.asarray(F)).all()


def test_planning_cost_gradients_match_finite_differences():
    q, c = line_geometry(3, 200.0)
    c = c + np.random.default_rng(0).normal(size=c.shape) * 10
    for cost in (a_optimality, d_optimality):
        f = jax.jit(lambda cc, cost=cost: cost(q, cc, position_sigma=1.0,
                                                bearing_sigma=2e-3))
        g = np.asarray(jax.jit(jax.grad(f))(c))
        h = 1e-3
        fd = np.zeros_like(c)
        for i in range(3):
            for j in range(3):
                e = np.zeros_like(c)
                e[i, j] = h
                fd[i, j] = (f(c + e) - f(c - e)) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8 * np.abs(fd).max())


def test_crlb_batched_float32_and_jit():
    q, c = line_geometry(3, 200.0)
    qs = q + np.random.default_rng(1).normal(size=(5, 3)) * 20
    C = triangulation_crlb(qs, c, position_sigma=1.0, bearing_sigma=2e-3)
    loop = [triangulation_crlb(x, c, position_sigma=1.0, bearing_sigma=2e-3) for x in qs]
    # batched / compiled code may sum in another order: a few ulps times the
    # condition number of the inverted information, relative to |C|
    tol = (16 * np.finfo(np.float64).eps * np.linalg.cond(np.asarray(C))
           * np.max(np.abs(np.asarray(C)), axis=(-1, -2)))[:, None, None]
    tol = np.broadcast_to(tol, np.shape(C))
    np.testing.assert_array_less(np.abs(np.asarray(C) - np.stack(loop)), tol)
    Cj = jax.jit(lambda a, b: triangulation_crlb(a, b, position_sigma=1.0,
                                                 bearing_sigma=2e-3))(qs, c)
    np.testing.assert_array_less(np.abs(np.asarray(Cj) - np.asarray(C)), tol)
    C32 = triangulation_crlb(qs.astype(np.float32), c.astype(np.float32),
                             position_sigma=1.0, bearing_sigma=2e-3)
    assert C32.dtype == np.float32
    np.testing.assert_allclose(np.asarray(C32), np.asarray(C), rtol=2e-3)


def test_no_retrace_for_new_sigmas():
    traces = []

    @jax.jit
    def f(cc, sp, sb):
        traces.append(1)
        return triangulation_crlb(jnp.zeros(3), cc, position_sigma=sp, bearing_sigma=sb)

    _, c = line_geometry(3, 200.0, target=np.zeros(3))
    f(c, 1.0, 2e-3)
    f(c + 3, 0.5, 5e-3)
    assert len(traces) == 1


# ---------------------------------------------------------------- posterior CRB
def test_posterior_crb_equals_filter_covariance_and_handles_missing_steps():
    T = 40
    F, Q = constant_velocity_model(0.1, accel_sigma=0.3, kind="dwna")
    q, c = line_geometry(3, 200.0)
    qs = q + np.arange(T)[:, None] * [0.5, 0.2, 0.0]
    Fq = np.array(fisher_information(qs, c, position_sigma=1.0, bearing_sigma=2e-3))
    Fq[5:9] = 0.0  # target out of view
    mask = np.ones(T, bool)
    mask[20] = False
    P0 = np.eye(6) * 25.0
    got = np.asarray(posterior_crb(P0, Fq, transition=F, process_cov=Q, mask=mask))
    # oracle: KF covariance recursion with R_k = F_q⁻¹ on the observed steps
    obs = mask & (np.abs(Fq).sum((-1, -2)) > 0)
    R = np.where(obs[:, None, None], np.linalg.inv(np.where(obs[:, None, None], Fq,
                                                            np.eye(3))), np.eye(3))
    kf = kalman_filter(np.zeros(6), P0, np.zeros((T, 3)), R, transition=F, process_cov=Q,
                       mask=obs)
    np.testing.assert_allclose(got, np.asarray(kf.covs), rtol=1e-8, atol=1e-12)
    tr = np.trace(got[:, :3, :3], axis1=-2, axis2=-1)
    assert np.all(np.diff(tr[4:9]) > 0)  # grows while unobserved


def test_validation_messages():
    q, c = line_geometry(3, 200.0)
    with pytest.raises(ValueError, match=r"`position_sigma` must be non-negative"):
        triangulation_crlb(q, c, position_sigma=-1.0, bearing_sigma=1e-3)
    with pytest.raises(ValueError, match=r"`centers` must have shape \(\.\.\., n, 3\)"):
        triangulation_crlb(q, c[:, :2], position_sigma=1.0, bearing_sigma=1e-3)
    with pytest.raises(ValueError, match=r"`target` must be finite"):
        triangulation_crlb(q * np.nan, c, position_sigma=1.0, bearing_sigma=1e-3)
    with pytest.raises(ValueError, match=r"`mask` must have shape \(\.\.\., 3\)"):
        fisher_information(q, c, position_sigma=1.0, bearing_sigma=1e-3,
                           mask=np.ones(4, bool))
