"""Signed distances to balls and boxes against independent NumPy oracles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phjax.planning._obstacles import (
    ball_signed_distance,
    box_signed_distance,
    enclosing_ball,
    obstacle_signed_distance,
    smooth_signed_distance,
)

_box_sd = jax.jit(box_signed_distance)
_ball_sd = jax.jit(ball_signed_distance)


def box_oracle(p, lo, hi):
    """Distance outside by clamping; inside minus the distance to the nearest face."""
    p, lo, hi = map(np.asarray, (p, lo, hi))
    inside = np.all((p >= lo) & (p <= hi))
    if not inside:
        return float(np.linalg.norm(p - np.clip(p, lo, hi)))
    return -float(np.min(np.minimum(p - lo, hi - p)))


coords = st.floats(-20, 20, allow_nan=False)


@pytest.mark.parametrize("dim", [2, 3])
@settings(deadline=None, max_examples=60)
@given(data=st.data())
def test_box_matches_oracle(data, dim):
    p = np.array(data.draw(st.lists(coords, min_size=dim, max_size=dim)))
    a = np.array(data.draw(st.lists(coords, min_size=dim, max_size=dim)))
    ext = np.array(data.draw(st.lists(st.floats(0.1, 10), min_size=dim, max_size=dim)))
    lo, hi = a, a + ext
    got = float(_box_sd(jnp.asarray(p), jnp.asarray(lo), jnp.asarray(hi)))
    np.testing.assert_allclose(got, box_oracle(p, lo, hi), atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@settings(deadline=None, max_examples=40)
@given(data=st.data())
def test_ball_matches_oracle_and_is_lipschitz(data, dim):
    p = np.array(data.draw(st.lists(coords, min_size=dim, max_size=dim)))
    q = np.array(data.draw(st.lists(coords, min_size=dim, max_size=dim)))
    c = np.array(data.draw(st.lists(coords, min_size=dim, max_size=dim)))
    r = data.draw(st.floats(0.0, 5.0))
    dp = float(_ball_sd(jnp.asarray(p), jnp.asarray(c), r))
    dq = float(_ball_sd(jnp.asarray(q), jnp.asarray(c), r))
    np.testing.assert_allclose(dp, np.linalg.norm(p - c) - r, atol=1e-12)
    assert abs(dp - dq) <= np.linalg.norm(p - q) + 1e-12
    lo, hi = c - r - 1.0, c + r + 0.5
    bp = float(_box_sd(jnp.asarray(p), jnp.asarray(lo), jnp.asarray(hi)))
    bq = float(_box_sd(jnp.asarray(q), jnp.asarray(lo), jnp.asarray(hi)))
    assert abs(bp - bq) <= np.linalg.norm(p - q) + 1e-12


@pytest.mark.parametrize(
    "p",
    [
        [0.5, 0.5],  # centre
        [0.0, 0.3],  # face
        [1.0, 1.0],  # corner
        [0.5, 0.2],  # inside, nearest face unique
        [2.0, 0.5],  # outside
    ],
)
def test_box_gradients_finite_and_unit(p):
    g = jax.grad(box_signed_distance)(jnp.asarray(p), jnp.zeros(2), jnp.ones(2))
    assert np.all(np.isfinite(g))
    # a.e. the gradient of an exact distance is a unit vector
    if p in ([0.5, 0.2], [2.0, 0.5]):
        np.testing.assert_allclose(np.linalg.norm(g), 1.0, rtol=1e-12)


def test_ball_gradient_at_centre_is_finite():
    g = jax.grad(ball_signed_distance)(jnp.zeros(3), jnp.zeros(3), 1.0)
    np.testing.assert_array_equal(g, np.zeros(3))


def test_enclosing_ball_contains_corners():
    lo, hi = jnp.array([5.0, 20.0, 1.0]), jnp.array([8.5, 22.0, 4.0])
    c, r = enclosing_ball(lo, hi)
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T
    d = np.linalg.norm(corners - np.asarray(c), axis=-1)
    np.testing.assert_allclose(d, float(r), rtol=1e-12)  # all corners on the sphere


def _two_obstacles(dtype):
    kind = jnp.array([0, 1], dtype=jnp.int32)
    center = jnp.array([[0.0, 0.0], [5.0, 0.5]], dtype=dtype)
    radius = jnp.array([1.0, 0.0], dtype=dtype)
    lo = jnp.array([[-1.0, -1.0], [4.0, 0.0]], dtype=dtype)
    hi = jnp.array([[1.0, 1.0], [6.0, 1.0]], dtype=dtype)
    return kind, center, radius, lo, hi


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_obstacle_table_mask_and_dtype(dtype):
    kind, center, radius, lo, hi = _two_obstacles(dtype)
    pts = jnp.array([[3.0, 0.0], [5.0, 3.0]], dtype=dtype)
    d = obstacle_signed_distance(
        pts, kind, center, radius, lo, hi, jnp.array([1, 1], bool)
    )
    assert d.dtype == dtype and d.shape == (2, 2)
    want = [[2.0, 1.0], [np.hypot(5, 3) - 1, 2.0]]
    np.testing.assert_allclose(d, want, rtol=1e-6)
    dm = obstacle_signed_distance(
        pts, kind, center, radius, lo, hi, jnp.array([True, False])
    )
    assert np.all(np.isinf(dm[:, 1])) and np.all(dm[:, 1] > 0)
    # enclosing ball of the box: conservative (never larger than the exact distance)
    de = obstacle_signed_distance(
        pts, kind, center, radius, lo, hi, jnp.array([1, 1], bool), enclose_boxes=True
    )
    assert np.all(np.asarray(de[:, 1]) <= np.asarray(d[:, 1]) + 1e-6)


def test_smooth_distance_close_to_exact():
    kind, center, radius, lo, hi = _two_obstacles(jnp.float64)
    mask = jnp.array([True, True])
    key = jax.random.PRNGKey(0)
    pts = jax.random.uniform(key, (500, 2), minval=-2.0, maxval=8.0)
    k = 20.0
    exact = obstacle_signed_distance(pts, kind, center, radius, lo, hi, mask)
    smooth = smooth_signed_distance(pts, kind, center, radius, lo, hi, mask, k)
    gap = np.asarray(smooth - exact)
    assert np.all(gap >= -1e-12)
    assert np.all(gap <= np.log(4.0) / k + 1e-12)
    g = jax.vmap(
        jax.grad(
            lambda p: jnp.sum(
                smooth_signed_distance(p, kind, center, radius, lo, hi, mask, k)
            )
        )
    )(pts)
    assert np.all(np.isfinite(g))
