"""Bernstein toolkit and quaternions against NumPy and closed forms."""

from math import comb

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from phjax.geometry import _bernstein as B
from phjax.geometry import _quaternion as Q

coeffs = arrays(np.float64, (6, 2), elements=st.floats(-10, 10))
quats = arrays(np.float64, (4,), elements=st.floats(-3, 3))


def np_bezier(c, t):
    n = len(c) - 1
    return sum(comb(n, k) * (1 - t[:, None]) ** (n - k) * t[:, None] ** k * c[k]
               for k in range(n + 1))


T = np.linspace(0.0, 1.0, 17)


@settings(deadline=None, max_examples=60)
@given(c=coeffs)
def test_eval_power_and_casteljau_agree(c):
    want = np_bezier(c, T)
    np.testing.assert_allclose(B.bernstein_eval(jnp.asarray(c), T), want, atol=1e-11)
    a = B.to_power(jnp.asarray(c))
    np.testing.assert_allclose(B.horner(a, T), want, atol=1e-10)
    np.testing.assert_allclose(B.from_power(a), c, atol=1e-11)
    val, left, right = B.de_casteljau_split(jnp.asarray(c), 0.3)
    np.testing.assert_allclose(val, np_bezier(c, np.array([0.3]))[0], atol=1e-11)
    # left polygon on [0, 0.3] and right polygon on [0.3, 1] reproduce the curve
    np.testing.assert_allclose(np_bezier(np.asarray(left), T), np_bezier(c, 0.3 * T),
                               atol=1e-10)
    np.testing.assert_allclose(np_bezier(np.asarray(right), T),
                               np_bezier(c, 0.3 + 0.7 * T), atol=1e-10)


@settings(deadline=None, max_examples=60)
@given(c=coeffs, d=arrays(np.float64, (3, 2), elements=st.floats(-10, 10)))
def test_derivative_integral_product_elevation(c, d):
    h = 1e-6
    der = B.bernstein_derivative(jnp.asarray(c))
    fd = (np_bezier(c, T[1:-1] + h) - np_bezier(c, T[1:-1] - h)) / (2 * h)
    np.testing.assert_allclose(np_bezier(np.asarray(der), T[1:-1]), fd, atol=1e-6)
    integ = B.bernstein_integral(jnp.asarray(c), initial=2.0)
    np.testing.assert_allclose(B.bernstein_derivative(integ), c, atol=1e-11)
    np.testing.assert_allclose(integ[0], 2.0)
    prod = B.bernstein_product(jnp.asarray(c), jnp.asarray(d))
    np.testing.assert_allclose(np_bezier(np.asarray(prod), T),
                               np_bezier(c, T) * np_bezier(d, T), atol=1e-9)
    el = B.degree_elevate(jnp.asarray(c), 2)
    assert el.shape == (8, 2)
    np.testing.assert_allclose(np_bezier(np.asarray(el), T), np_bezier(c, T), atol=1e-11)


def test_power_matrix_row_t4_is_corrected():
    # SPEC_PH §1.6: the thesis' eq 2.58 prints +20 in row t^4.
    np.testing.assert_array_equal(B.power_matrix(5)[4], [5, -20, 30, -20, 5, 0])


def np_qmul(a, b):
    a0, av = a[0], a[1:]
    b0, bv = b[0], b[1:]
    return np.concatenate([[a0 * b0 - av @ bv], a0 * bv + b0 * av + np.cross(av, bv)])


@settings(deadline=None, max_examples=60)
@given(a=quats, b=quats, v=arrays(np.float64, (3,), elements=st.floats(-3, 3)))
def test_quaternion_algebra(a, b, v):
    np.testing.assert_allclose(Q.qmul(a, b), np_qmul(a, b), atol=1e-12)
    np.testing.assert_allclose(Q.qconj(Q.qmul(a, b)),
                               Q.qmul(Q.qconj(b), Q.qconj(a)), atol=1e-12)
    i = np.array([0.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(Q.q_i_conj(a, b),
                               np_qmul(np_qmul(a, i), Q.qconj(jnp.asarray(b)))[1:],
                               atol=1e-12)
    n = np.linalg.norm(a)
    if n > 1e-3:
        u = a / n
        r = Q.qrotate(u, v)
        np.testing.assert_allclose(np.linalg.norm(r), np.linalg.norm(v), atol=1e-11)
        np.testing.assert_allclose(Q.qscale_rotate(a, v), n * n * np.asarray(r),
                                   atol=1e-9)


def test_quaternion_units():
    one, i, j, k = np.eye(4)
    for x, y, z in ((i, j, k), (j, k, i), (k, i, j)):
        np.testing.assert_array_equal(Q.qmul(x, y), z)
        np.testing.assert_array_equal(Q.qmul(y, x), -z)
    np.testing.assert_array_equal(Q.qmul(i, i), -one)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_bernstein_dtype_preserved(dtype):
    c = jnp.ones((6, 2), dtype=dtype)
    assert B.bernstein_eval(c, jnp.linspace(0, 1, 3, dtype=dtype)).dtype == dtype
    assert B.to_power(c).dtype == dtype
