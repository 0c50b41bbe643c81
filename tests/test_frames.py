"""Tests for phjax.geometry._frames: Frenet, ERF, exact RMF, double reflection, chains.

Oracles: generic Frenet formulas from the control points (NumPy), the closed-form
RMF angle of SPEC_PH §9.5 (NumPy roots, cross-checked with scipy quad), and the
double reflection method (independent construction, O(h^4)).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from phjax.geometry._curve import PHQuintic, evaluate, sample_uniform
from phjax.geometry._frames import (
    chain_rmf_frames,
    double_reflection_frames,
    erf_frames,
    frenet_frames,
    rmf_frames,
    uniform_rmf_frames,
)
from phjax.geometry._hermite import spatial_hermite
from phjax.geometry._quaternion import qconj, qmul

# --------------------------------------------------------------------------
# fixtures and oracles


def _quat_preimage(pre):
    pre = np.asarray(pre, dtype=float)
    if pre.shape[-1] == 4:
        return pre
    u, v = pre[..., 0], pre[..., 1]
    z = np.zeros_like(u)
    return np.stack([u, z, z, v], axis=-1)


def _power_polys(pre):
    """Quaternion preimage (3, 4) -> list of 4 numpy Polynomials (u, v, p, q)."""
    a0, a1, a2 = _quat_preimage(pre)
    coef = np.stack([a0, -2 * a0 + 2 * a1, a0 - 2 * a1 + a2])  # t^0, t^1, t^2
    return [np.polynomial.Polynomial(coef[:, j]) for j in range(4)]


def twist_oracle(pre, t):
    """``int_0^t 2 X_i / sigma`` in closed form (SPEC_PH §9.5), NumPy float64."""
    u, v, p, q = _power_polys(pre)
    xi = u * v.deriv() - u.deriv() * v - p * q.deriv() + p.deriv() * q
    sigma = u * u + v * v + p * p + q * q
    roots = sigma.roots()
    res = 2 * xi(roots) / sigma.deriv()(roots)
    t = np.asarray(t, dtype=float)[..., None]
    return np.real(np.sum(res * (np.log(t - roots) - np.log(-roots)), axis=-1))


def twist_quad(pre, t):
    """Same integral by adaptive scipy quadrature (oracle for the oracle)."""
    u, v, p, q = _power_polys(pre)
    xi = u * v.deriv() - u.deriv() * v - p * q.deriv() + p.deriv() * q
    sigma = u * u + v * v + p * p + q * q
    return np.array(
        [
            integrate.quad(
                lambda s: 2 * xi(s) / sigma(s),
                0,
                ti,
                epsabs=1e-15,
                epsrel=1e-14,
                limit=200,
            )[0]
            for ti in np.atleast_1d(t)
        ]
    )


def generic_frenet(control_points, t):
    """Frenet [t n b] from the control points by the textbook formulas (NumPy)."""
    cp = np.asarray(control_points, dtype=float)
    if cp.shape[-1] == 2:
        cp = np.concatenate([cp, np.zeros(cp.shape[:-1] + (1,))], axis=-1)
    t = np.asarray(t, dtype=float)[:, None]
    d1 = 5 * np.diff(cp, axis=0)
    d2 = 4 * np.diff(d1, axis=0)
    b4 = [math.comb(4, k) * (1 - t) ** (4 - k) * t**k for k in range(5)]
    b3 = [math.comb(3, k) * (1 - t) ** (3 - k) * t**k for k in range(4)]
    r1 = sum(b * d for b, d in zip(b4, d1, strict=True))
    r2 = sum(b * d for b, d in zip(b3, d2, strict=True))
    tan = r1 / np.linalg.norm(r1, axis=-1, keepdims=True)
    b = np.cross(r1, r2)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    n = np.cross(b, tan)
    return np.stack([tan, n, b], axis=-1)


def random_spatial(rng, batch=()):
    pre = rng.normal(size=batch + (3, 4))
    pre[..., 1, :] += pre[..., 0, :]  # keep sigma away from 0 most of the time
    pre[..., 2, :] += pre[..., 1, :]
    p0 = rng.normal(size=batch + (3,))
    return PHQuintic.from_preimage(jnp.asarray(p0), jnp.asarray(pre))


def planar_s_curve(dtype=np.float64):
    """w0 = 1, w1 = 1 + 0.3i, w2 = 1 - 0.3i: N(t) = 0.6 - 1.8 t, inflection at 1/3."""
    pre = np.array([[1.0, 0.0], [1.0, 0.3], [1.0, -0.3]], dtype=dtype)
    return PHQuintic.from_preimage(jnp.zeros(2, dtype), jnp.asarray(pre))


def spatial_inflection_curve(t_star=0.4):
    """Non-planar PH quintic with an exact inflection at ``t_star``.

    ``A(t*) = Q``, ``A'(t*) = Q (s + l i)`` so ``vec(A* A') = |Q|^2 (0, l, 0, 0)``
    has no j, k part (``rho = 0``); ``A''`` generic makes the curve non-planar.
    """
    q = np.array([0.9, 0.2, -0.3, 0.4])
    d = np.asarray(qmul(jnp.asarray(q), jnp.array([0.3, 0.7, 0.0, 0.0])))
    c = np.array([0.2, -0.5, 1.1, 0.6])  # A'' (constant)

    def a_at(s):
        return q + d * (s - t_star) + 0.5 * c * (s - t_star) ** 2

    da0 = d - c * t_star
    a0, a2 = a_at(0.0), a_at(1.0)
    a1 = a0 + 0.5 * da0
    return PHQuintic.from_preimage(jnp.zeros(3), jnp.asarray(np.stack([a0, a1, a2])))


def c1_chain(rng, k=3):
    """A C^1 chain of K spatial PH quintics (batch (K,)), re-gauged at each join."""
    pres, p0s = [], []
    p0 = np.zeros(3)
    a_prev = None
    for _ in range(k):
        pre = rng.normal(size=(3, 4))
        pre[1] += pre[0]
        pre[2] += pre[1]
        if a_prev is not None:
            phi = rng.uniform(-np.pi, np.pi)  # A -> A e^{i phi} keeps A i A*
            pre[0] = np.asarray(
                qmul(
                    jnp.asarray(a_prev), jnp.array([np.cos(phi), np.sin(phi), 0.0, 0.0])
                )
            )
        c = PHQuintic.from_preimage(jnp.asarray(p0), jnp.asarray(pre))
        pres.append(pre)
        p0s.append(p0)
        p0 = np.asarray(c.end)
        a_prev = pre[2]
    return PHQuintic.from_preimage(
        jnp.asarray(np.stack(p0s)), jnp.asarray(np.stack(pres))
    )


def orthonormality_error(f):
    f = np.asarray(f, dtype=float)
    gram = np.einsum("...ji,...jk->...ik", f, f)
    return np.abs(gram - np.eye(3)).max(), np.abs(np.linalg.det(f) - 1).max()


def e2dot_e3(curve, t):
    """``e2'(t) . e3(t)`` via jax.jacfwd wrt t, and ``|e2'|``."""
    frames_of_t = lambda tt: rmf_frames(curve, tt)  # noqa: E731
    jac = jax.jacfwd(frames_of_t)(t)  # (*B, M, 3, 3, M)
    de = jnp.einsum("...mijm->...mij", jac)
    f = frames_of_t(t)
    dot = jnp.sum(de[..., :, 1] * f[..., :, 2], -1)
    return dot, jnp.linalg.norm(de[..., :, 1], axis=-1)


T9 = np.linspace(0.0, 1.0, 9)

# --------------------------------------------------------------------------
# Euler–Rodrigues frame and basic frame properties


def test_erf_is_rotation_with_tangent_first_column():
    c = random_spatial(np.random.default_rng(1), (4,))
    f = erf_frames(c, T9)
    assert f.shape == (4, 9, 3, 3)
    assert max(orthonormality_error(f)) < 1e-13
    d1 = np.asarray(evaluate(c, T9, derivative=1))
    np.testing.assert_allclose(
        f[..., 0], d1 / np.linalg.norm(d1, axis=-1, keepdims=True), atol=1e-14
    )
    # f2, f3 against the quaternion sandwich A j A*, A k A* (qmul oracle)
    pre = np.asarray(c.preimage)
    s = T9[:, None]
    a = (
        pre[:, None, 0] * (1 - s) ** 2
        + 2 * pre[:, None, 1] * s * (1 - s)
        + pre[:, None, 2] * s**2
    )
    a = jnp.asarray(a)
    for col, unit in ((1, [0, 0, 1, 0]), (2, [0, 0, 0, 1])):
        e = jnp.broadcast_to(jnp.asarray(unit, dtype=a.dtype), a.shape)
        want = qmul(qmul(a, e), qconj(a))[..., 1:] / jnp.sum(a * a, -1, keepdims=True)
        np.testing.assert_allclose(f[..., col], want, atol=1e-14)


@pytest.mark.parametrize("kind", ["spatial", "planar"])
def test_rmf_orthonormal_right_handed(kind):
    rng = np.random.default_rng(2)
    if kind == "spatial":
        c = random_spatial(rng, (3,))
    else:
        pre = rng.normal(size=(3, 3, 2))
        c = PHQuintic.from_preimage(jnp.zeros((3, 2)), jnp.asarray(pre))
    f = rmf_frames(c, jnp.linspace(0, 1, 33))
    assert f.shape == (3, 33, 3, 3)
    gram_err, det_err = orthonormality_error(f)
    assert gram_err < 1e-13 and det_err < 1e-13
    d1 = np.asarray(evaluate(c, jnp.linspace(0, 1, 33), derivative=1))
    if kind == "planar":
        d1 = np.concatenate([d1, np.zeros(d1.shape[:-1] + (1,))], axis=-1)
    np.testing.assert_allclose(
        f[..., 0], d1 / np.linalg.norm(d1, axis=-1, keepdims=True), atol=1e-14
    )


def test_planar_rmf_is_t_jt_z():
    c = planar_s_curve()
    t = jnp.linspace(0, 1, 11)
    f = np.asarray(rmf_frames(c, t))
    tan = f[..., 0]
    jt = np.stack([-tan[:, 1], tan[:, 0], np.zeros(11)], -1)
    np.testing.assert_allclose(tan[:, 2], 0, atol=1e-15)
    np.testing.assert_allclose(f[..., 1], jt, atol=1e-15)
    np.testing.assert_allclose(f[..., 2], np.tile([0.0, 0.0, 1.0], (11, 1)), atol=1e-15)
    # a given initial normal (-J t) rotates the whole frame by pi
    g = np.asarray(rmf_frames(c, t, initial_normal=-jt[0]))
    np.testing.assert_allclose(g[..., 1], -jt, atol=1e-14)


# --------------------------------------------------------------------------
# rotation-minimising property and angle accuracy


def test_rmf_angle_matches_closed_form():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 41)
    worst = 0.0
    for _ in range(20):
        c = random_spatial(rng)
        _, theta = rmf_frames(c, t, theta0=0.0, return_angle=True)
        want = -twist_oracle(np.asarray(c.preimage), t)
        worst = max(worst, np.abs(np.asarray(theta) - want).max())
    assert worst < 1e-13
    # the closed-form oracle itself agrees with adaptive quadrature
    pre = np.asarray(random_spatial(rng).preimage)
    np.testing.assert_allclose(
        twist_oracle(pre, t[::8]), twist_quad(pre, t[::8]), atol=1e-12
    )


def test_rmf_no_tangential_angular_velocity():
    rng = np.random.default_rng(4)
    c = random_spatial(rng, (3,))
    t = jnp.linspace(0, 1, 9)
    dot, speed = e2dot_e3(c, t)
    assert np.all(np.abs(dot) <= 1e-10 * (1 + speed))
    # the ERF itself is not rotation-minimising (so the test can fail)
    jac = jax.jacfwd(lambda tt: erf_frames(c, tt))(t)
    de = jnp.einsum("bmijm->bmij", jac)
    f = erf_frames(c, t)
    assert np.abs(jnp.sum(de[..., :, 1] * f[..., :, 2], -1)).max() > 1e-3


def test_rmf_matches_double_reflection_fourth_order():
    c = random_spatial(np.random.default_rng(5))
    errs = []
    for m in (41, 81, 161, 321):
        t = jnp.linspace(0, 1, m)
        f = rmf_frames(c, t)
        x, tan = evaluate(c, t), evaluate(c, t, derivative=1)
        d = double_reflection_frames(x, tan, f[0, :, 1])
        errs.append(float(jnp.abs(d - f).max()))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert errs[-1] < 1e-8
    assert np.all((ratios > 12) & (ratios < 20)), (errs, ratios)


def test_double_reflection_exact_on_helix_invariants():
    # circular helix: RMF rotates relative to Frenet at rate -tau per arc length
    s = jnp.linspace(0, 4.0, 801)
    a, b = 1.0, 0.5
    c = math.sqrt(a * a + b * b)
    x = jnp.stack([a * jnp.cos(s / c), a * jnp.sin(s / c), b * s / c], -1)
    tan = jnp.stack([-a * jnp.sin(s / c), a * jnp.cos(s / c), b + 0 * s], -1) / c
    n = jnp.stack([-jnp.cos(s / c), -jnp.sin(s / c), 0 * s], -1)
    bn = jnp.cross(tan, n)
    f = double_reflection_frames(x, tan, n[0])
    tau = b / c**2
    ang = jnp.arctan2(jnp.sum(f[..., 1] * bn, -1), jnp.sum(f[..., 1] * n, -1))
    np.testing.assert_allclose(ang, -tau * s, atol=1e-9)
    assert max(orthonormality_error(f)) < 1e-12


# --------------------------------------------------------------------------
# initial frame


def test_default_initial_frame_is_camera_friendly():
    c = random_spatial(np.random.default_rng(6), (5,))
    f = np.asarray(rmf_frames(c, jnp.array([0.0, 0.5])))[:, 0]
    tan, e2, e3 = f[..., 0], f[..., 1], f[..., 2]
    np.testing.assert_allclose(e2[:, 2], 0, atol=1e-14)  # horizontal
    left = np.cross([0.0, 0.0, 1.0], tan)
    assert np.all(np.sum(e2 * left, -1) > 0)  # left of the tangent
    assert np.all(e3[:, 2] >= 0)  # up
    np.testing.assert_allclose(e3, np.cross(tan, e2), atol=1e-14)


def test_initial_normal_and_theta0():
    c = random_spatial(np.random.default_rng(7))
    t = jnp.linspace(0, 1, 5)
    normal = np.array([0.3, -1.0, 2.0])
    f = np.asarray(rmf_frames(c, t, initial_normal=normal))
    tan0 = f[0, :, 0]
    want = normal - (normal @ tan0) * tan0
    np.testing.assert_allclose(f[0, :, 1], want / np.linalg.norm(want), atol=1e-14)
    # theta0 is the angle from the ERF f2(0): the same frame once theta0 is known
    f0 = np.asarray(erf_frames(c, jnp.array([0.0])))[0]
    th = math.atan2(f[0, :, 1] @ f0[:, 2], f[0, :, 1] @ f0[:, 1])
    np.testing.assert_allclose(rmf_frames(c, t, theta0=th), f, atol=1e-14)
    # a constant rotation of the initial frame rotates every frame by the same angle
    g = np.asarray(rmf_frames(c, t, theta0=th + 0.7))
    cosang = np.sum(g[..., 1] * f[..., 1], -1)
    np.testing.assert_allclose(cosang, math.cos(0.7), atol=1e-14)


def test_vertical_start_tangent_falls_back_to_erf():
    # A0 = (1, 0, 1, 0)/sqrt2 rotates x to -z... pick A0 with A0 i A0* = +z
    a0 = np.array([1.0, 0.0, -1.0, 0.0]) / math.sqrt(2)  # rotation -90 deg about y
    pre = np.stack([a0, a0 + [0.1, 0.2, 0.0, 0.3], a0 + [0.2, 0.0, 0.1, 0.0]])
    c = PHQuintic.from_preimage(jnp.zeros(3), jnp.asarray(pre))
    np.testing.assert_allclose(
        evaluate(c, jnp.array([0.0]), derivative=1)[0, :2], 0, atol=1e-15
    )
    f = rmf_frames(c, jnp.linspace(0, 1, 5))
    assert np.all(np.isfinite(f))
    np.testing.assert_allclose(f[0], erf_frames(c, jnp.array([0.0]))[0], atol=1e-15)
    g = jax.grad(
        lambda p: rmf_frames(
            PHQuintic.from_preimage(jnp.zeros(3), p), jnp.array([0.0, 1.0])
        ).sum()
    )(jnp.asarray(pre))
    assert np.all(np.isfinite(g))


# --------------------------------------------------------------------------
# Frenet frames and inflections


def test_frenet_matches_generic_formulas():
    rng = np.random.default_rng(8)
    t = np.linspace(0.0, 1.0, 13)
    for c in [random_spatial(rng) for _ in range(4)] + [
        PHQuintic.from_preimage(jnp.zeros(2), jnp.asarray(rng.normal(size=(3, 2))))
    ]:
        f, singular = frenet_frames(c, t)
        assert not np.any(singular)
        np.testing.assert_allclose(f, generic_frenet(c.control_points, t), atol=1e-12)


def test_frenet_flips_at_planar_inflection_rmf_does_not():
    c = planar_s_curve()
    t_star, dt = 1.0 / 3.0, 1e-4
    t = jnp.array([t_star - dt, t_star, t_star + dt])
    fr, singular = frenet_frames(c, t)
    rm = rmf_frames(c, t)
    assert singular.tolist() == [False, True, False]
    assert float(fr[0, :, 1] @ fr[2, :, 1]) < -0.999999
    assert float(fr[0, :, 2] @ fr[2, :, 2]) < -0.999999  # b = +z -> -z
    assert float(rm[0, :, 1] @ rm[2, :, 1]) > 0.999999
    np.testing.assert_allclose(np.abs(fr[[0, 2], 2, 2]), 1.0, atol=1e-14)


def test_frenet_flips_at_spatial_inflection_rmf_does_not():
    c = spatial_inflection_curve(0.4)
    # it is a genuine space curve (torsion-free curves would be planar)
    cp = np.asarray(c.control_points)
    assert np.linalg.svd(cp - cp.mean(0), compute_uv=False)[-1] > 1e-2
    t = jnp.array([0.4 - 1e-3, 0.4, 0.4 + 1e-3])
    fr, singular = frenet_frames(c, t)
    assert singular.tolist() == [False, True, False]
    assert float(fr[0, :, 1] @ fr[2, :, 1]) < -0.99
    rm = rmf_frames(c, t)
    assert float(rm[0, :, 1] @ rm[2, :, 1]) > 0.999999
    assert max(orthonormality_error(fr)) < 1e-13


def test_frenet_singular_on_straight_line_and_finite_gradients():
    # straight segment with varying speed: A(t) = a(t) A0
    a0 = np.array([0.8, 0.1, -0.2, 0.3])
    straight = np.stack([a0, 1.5 * a0, 0.7 * a0])
    fr, singular = frenet_frames(
        PHQuintic.from_preimage(jnp.zeros(3), jnp.asarray(straight)), T9
    )
    assert np.all(singular)
    assert np.all(np.isfinite(fr)) and max(orthonormality_error(fr)) < 1e-13

    # one compiled gradient through frames evaluated exactly at inflections (planar
    # t = 1/3, spatial t = 0.4) and along the straight line, wrt preimages and t
    planar = planar_s_curve().preimage
    spatial = jnp.stack([spatial_inflection_curve(0.4).preimage, jnp.asarray(straight)])
    t = jnp.array([0.0, 1.0 / 3.0, 0.4, 1.0])

    @jax.jit
    @functools.partial(jax.grad, argnums=(0, 1, 2))
    def grads(pp, ps, tt):
        cp_ = PHQuintic.from_preimage(jnp.zeros(2), pp)
        cs_ = PHQuintic.from_preimage(jnp.zeros((2, 3)), ps)
        total = 0.0
        for c_ in (cp_, cs_):
            total = total + frenet_frames(c_, tt)[0].sum() + rmf_frames(c_, tt).sum()
        return total

    for g in grads(planar, spatial, t):
        assert np.all(np.isfinite(g))
    _, sing = frenet_frames(PHQuintic.from_preimage(jnp.zeros((2, 3)), spatial), t)
    assert sing.tolist() == [[False, False, True, False], [True] * 4]


# --------------------------------------------------------------------------
# chains


def test_chain_continuous_at_joins_and_rotation_minimising():
    chain = c1_chain(np.random.default_rng(9), k=4)
    t = jnp.linspace(0, 1, 161)
    f = chain_rmf_frames(chain, t)
    assert f.shape == (4, 161, 3, 3)
    np.testing.assert_allclose(f[1:, 0], f[:-1, -1], atol=1e-13)
    # per-segment independent RMFs are *not* continuous (the test can fail)
    g = rmf_frames(chain, t)
    assert np.abs(g[1:, 0] - g[:-1, -1]).max() > 1e-2
    # the whole chain equals double reflection over the concatenated samples
    x = evaluate(chain, t).reshape(-1, 3)
    tan = evaluate(chain, t, derivative=1).reshape(-1, 3)
    d = double_reflection_frames(x, tan, f[0, 0, :, 1]).reshape(4, 161, 3, 3)
    assert float(jnp.abs(d - f).max()) < 1e-7
    # first segment equals the single-curve RMF with the same default start
    np.testing.assert_allclose(f[0], rmf_frames(chain[0], t), atol=1e-15)


def test_chain_mask_skips_segments():
    rng = np.random.default_rng(10)
    chain = c1_chain(rng, k=2)
    t = jnp.linspace(0, 1, 7)
    want = chain_rmf_frames(chain, t)
    junk = np.zeros((1, 3, 4))  # sigma = 0: would give NaN without the mask
    pre = jnp.concatenate([chain.preimage[:1], jnp.asarray(junk), chain.preimage[1:]])
    cp = jnp.concatenate(
        [chain.control_points[:1], jnp.zeros((1, 6, 3)), chain.control_points[1:]]
    )
    padded = PHQuintic(cp, pre)
    mask = jnp.array([True, False, True])
    got = chain_rmf_frames(padded, t, mask=mask)
    np.testing.assert_allclose(got[jnp.array([0, 2])], want, atol=1e-14)
    np.testing.assert_array_equal(got[1], 0)

    def loss(p):
        return chain_rmf_frames(PHQuintic(cp, p), t, mask=mask).sum()

    assert np.all(np.isfinite(jax.jit(jax.grad(loss))(pre)))
    # leading masked segment: the first valid segment gets the default start
    got2 = chain_rmf_frames(
        padded[jnp.array([1, 0, 2])], t, mask=jnp.array([False, True, True])
    )
    np.testing.assert_allclose(got2[1:], want, atol=1e-14)


def test_chain_batched_and_uniform_arc_length():
    rng = np.random.default_rng(11)
    chains = [c1_chain(rng, k=3) for _ in range(2)]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *chains)
    assert batch.batch_shape == (2, 3)
    t = jnp.linspace(0, 1, 6)
    f = chain_rmf_frames(batch, t, initial_normal=jnp.array([0.0, 0.0, 1.0]))
    for i, ch in enumerate(chains):
        np.testing.assert_allclose(
            f[i],
            chain_rmf_frames(ch, t, initial_normal=jnp.array([0.0, 0.0, 1.0])),
            atol=1e-15,
        )
    # per-segment uniform arc-length samples
    _, tu = sample_uniform(batch, 6, return_params=True)
    fu = chain_rmf_frames(batch, tu)
    np.testing.assert_allclose(fu[:, 1:, 0], fu[:, :-1, -1], atol=1e-13)


def test_uniform_rmf_frames():
    c = random_spatial(np.random.default_rng(12), (2,))
    pts, f, t = uniform_rmf_frames(c, 9)
    assert pts.shape == (2, 9, 3) and f.shape == (2, 9, 3, 3) and t.shape == (2, 9)
    seg = np.linalg.norm(np.diff(np.asarray(pts), axis=1), axis=-1)
    assert np.all(seg.std(-1) / seg.mean(-1) < 0.05)  # roughly uniform chords
    np.testing.assert_allclose(f, rmf_frames(c, t), atol=1e-15)


# --------------------------------------------------------------------------
# transformations, dtype, batching


def test_jit_equals_eager_and_vmap_equals_loop():
    c = random_spatial(np.random.default_rng(13), (4,))
    t = jnp.linspace(0, 1, 7)
    eager = rmf_frames(c, t)
    np.testing.assert_allclose(jax.jit(rmf_frames)(c, t), eager, atol=1e-15)
    loop = np.stack([np.asarray(rmf_frames(c[i], t)) for i in range(4)])
    np.testing.assert_allclose(eager, loop, atol=1e-15)
    vm = jax.vmap(lambda ci: rmf_frames(ci, t))(c)
    np.testing.assert_allclose(vm, loop, atol=1e-15)
    fe, se = frenet_frames(c, t)
    fj, sj = jax.jit(frenet_frames)(c, t)
    np.testing.assert_allclose(fj, fe, atol=1e-15)
    np.testing.assert_array_equal(sj, se)
    x, tan = evaluate(c, t), evaluate(c, t, derivative=1)
    r0 = eager[:, 0, :, 1]
    dr = double_reflection_frames(x, tan, r0)
    np.testing.assert_allclose(
        jax.jit(double_reflection_frames)(x, tan, r0), dr, atol=1e-15
    )
    dl = np.stack(
        [np.asarray(double_reflection_frames(x[i], tan[i], r0[i])) for i in range(4)]
    )
    np.testing.assert_allclose(dr, dl, atol=1e-15)
    chain = c1_chain(np.random.default_rng(14), 3)
    np.testing.assert_allclose(
        jax.jit(chain_rmf_frames)(chain, t), chain_rmf_frames(chain, t), atol=1e-15
    )


def test_per_curve_parameters():
    c = random_spatial(np.random.default_rng(15), (3,))
    t = jnp.asarray(np.random.default_rng(16).uniform(size=(3, 5)))
    f = rmf_frames(c, t)
    for i in range(3):
        np.testing.assert_allclose(f[i], rmf_frames(c[i], t[i]), atol=1e-15)


def test_no_retrace_for_new_theta0():
    traces = []

    @jax.jit
    def f(curve, t, th):
        traces.append(1)
        return rmf_frames(curve, t, theta0=th)

    c = random_spatial(np.random.default_rng(17))
    t = jnp.linspace(0, 1, 4)
    f(c, t, jnp.asarray(0.1))
    f(c, t, jnp.asarray(-2.0))
    assert len(traces) == 1


def test_float32_dtype_and_accuracy():
    c64 = random_spatial(np.random.default_rng(18), (2,))
    c32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), c64)
    t32 = jnp.linspace(0, 1, 9, dtype=jnp.float32)
    f32 = rmf_frames(c32, t32)
    fr32, _ = frenet_frames(c32, t32)
    assert f32.dtype == jnp.float32 and fr32.dtype == jnp.float32
    assert erf_frames(c32, t32).dtype == jnp.float32
    assert chain_rmf_frames(c32, t32).dtype == jnp.float32
    # float64 parameters do not promote a float32 curve
    assert rmf_frames(c32, jnp.linspace(0, 1, 9)).dtype == jnp.float32
    np.testing.assert_allclose(f32, rmf_frames(c64, t32.astype(jnp.float64)), atol=2e-5)
    x = evaluate(c32, t32)
    dr = double_reflection_frames(x, evaluate(c32, t32, derivative=1), f32[:, 0, :, 1])
    assert dr.dtype == jnp.float32
    assert orthonormality_error(f32)[0] < 1e-5


# --------------------------------------------------------------------------
# hypothesis: random spatial Hermite interpolants


_rmf_jit = jax.jit(lambda c, t: rmf_frames(c, t))
_e2dot_jit = jax.jit(e2dot_e3)
_T_H = jnp.linspace(0.0, 1.0, 9)


def _unit(theta, phi):
    sp = math.sin(phi)
    return np.array([sp * math.cos(theta), sp * math.sin(theta), math.cos(phi)])


@settings(deadline=None, max_examples=200)
@given(
    p1=st.tuples(*[st.floats(-3, 3)] * 3).filter(lambda p: np.linalg.norm(p) > 0.5),
    h0=st.tuples(st.floats(-math.pi, math.pi), st.floats(0.05, math.pi - 0.05)),
    h1=st.tuples(st.floats(-math.pi, math.pi), st.floats(0.05, math.pi - 0.05)),
    gains=st.tuples(st.floats(0.3, 3.0), st.floats(0.3, 3.0)),
    angles=st.tuples(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi)),
)
def test_hermite_rmf_orthonormal_and_rotation_minimising(p1, h0, h1, gains, angles):
    p1 = np.asarray(p1)
    chord = np.linalg.norm(p1)
    d0 = gains[0] * chord * _unit(*h0)
    d1 = gains[1] * chord * _unit(*h1)
    c = spatial_hermite(
        jnp.zeros(3), jnp.asarray(d0), jnp.asarray(p1), jnp.asarray(d1), angles=angles
    )
    f = _rmf_jit(c, _T_H)
    gram_err, det_err = orthonormality_error(f)
    assert gram_err < 1e-13 and det_err < 1e-13
    d0_got = np.asarray(f[0, :, 0])
    np.testing.assert_allclose(d0_got, d0 / np.linalg.norm(d0), atol=1e-12)
    dot, speed = _e2dot_jit(c, _T_H)
    assert np.all(np.abs(np.asarray(dot)) <= 1e-10 * (1 + np.asarray(speed)))


# --------------------------------------------------------------------------
# validation


def test_validation_errors():
    c = random_spatial(np.random.default_rng(19))
    with pytest.raises(ValueError, match=r"`t` must be finite, got nan at batch index \[2\]"):
        rmf_frames(c, jnp.array([0.0, 0.5, jnp.nan]))
    with pytest.raises(ValueError, match=r"`t` must lie in \[0, 1\], got 1.5"):
        frenet_frames(c, jnp.array([0.0, 1.5]))
    with pytest.raises(ValueError, match=r"`t` must be an array of shape \(M,\)"):
        rmf_frames(c, 0.5)
    with pytest.raises(ValueError, match=r"`t` must have shape \(M,\) or \(\*batch"):
        rmf_frames(random_spatial(np.random.default_rng(0), (3,)), jnp.zeros((2, 4)))
    with pytest.raises(TypeError, match="`curve` must be a PHQuintic"):
        rmf_frames(np.zeros((3, 4)), jnp.array([0.0]))
    with pytest.raises(ValueError, match="at most one of `theta0` and `initial_"):
        rmf_frames(c, jnp.array([0.0]), theta0=0.0, initial_normal=jnp.ones(3))
    with pytest.raises(ValueError, match=r"`initial_normal` must have shape \(\.\.\."):
        rmf_frames(c, jnp.array([0.0]), initial_normal=jnp.ones(2))
    with pytest.raises(ValueError, match="`theta0` must be finite"):
        rmf_frames(c, jnp.array([0.0]), theta0=jnp.inf)
    with pytest.raises(ValueError, match="`nodes` must be an int >= 1"):
        rmf_frames(c, jnp.array([0.0]), nodes=0)
    with pytest.raises(ValueError, match=r"`points` must have shape \(\.\.\., n, 3\)"):
        double_reflection_frames(jnp.zeros((4, 2)), jnp.ones((4, 2)), jnp.ones(2))
    with pytest.raises(ValueError, match="`tangents` must have the same number"):
        double_reflection_frames(jnp.zeros((4, 3)), jnp.ones((5, 3)), jnp.ones(3))
    with pytest.raises(ValueError, match=r"`tangents` must be non-zero vectors.*\[1\]"):
        double_reflection_frames(
            jnp.zeros((3, 3)),
            jnp.array([[1.0, 0, 0], [0, 0, 0], [1, 0, 0]]),
            jnp.ones(3),
        )
    with pytest.raises(ValueError, match="`r0` must be finite"):
        double_reflection_frames(
            jnp.zeros((2, 3)), jnp.ones((2, 3)), jnp.array([jnp.nan, 0, 0])
        )
    with pytest.raises(ValueError, match="`curves` must have a segment axis"):
        chain_rmf_frames(c, jnp.array([0.0]))
    chain = c1_chain(np.random.default_rng(1), 2)
    with pytest.raises(ValueError, match=r"`mask` must have shape \(\.\.\., 2\)"):
        chain_rmf_frames(chain, jnp.array([0.0]), mask=jnp.ones(3, bool))
    bad = PHQuintic(c.control_points, c.preimage.at[1, 2].set(jnp.nan))
    with pytest.raises(ValueError, match="`curve.preimage` must be finite"):
        rmf_frames(bad, jnp.array([0.0]))
