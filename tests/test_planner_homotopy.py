"""Obstacle-aware detour starts (phjax.planning._homotopy) against NumPy geometry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phjax.planning import Obstacle, Pose, Scenario, Vehicle
from phjax.planning._homotopy import chord_conflicts, detour_params
from phjax.planning._scenario import ScenarioOptions

BOX1 = ((90.0, -45.0), (130.0, -5.0))
BOX2 = ((230.0, 15.0), (270.0, 60.0))


def _squeeze(dtype=jnp.float64):
    """Three vehicles abreast, 20 m apart; UAV1's chord crosses box 1, UAV3's
    box 2; the gap between box 1 and UAV2 is too narrow (the free side is
    below box 1)."""
    vs = tuple(
        Vehicle(
            f"UAV{i + 1}",
            Pose.from_heading((0.0, y), 0.0),
            Pose.from_heading((400.0, y), 0.0),
            0.1,
            float("inf"),
            2.0,
            12.0,
        )
        for i, y in enumerate((-20.0, 0.0, 20.0))
    )
    obs = tuple(Obstacle("box", min=lo, max=hi) for lo, hi in (BOX1, BOX2))
    sc = Scenario("squeeze", 2, vs, obs, ScenarioOptions())
    prob = sc.to_problem()
    return jax.tree_util.tree_map(
        lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x,
        prob,
    )


def _box_distance(p, lo, hi):
    """NumPy signed distance from points ``(..., dim)`` to a box."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    q = np.abs(p - 0.5 * (lo + hi)) - 0.5 * (hi - lo)
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


@pytest.fixture(scope="module")
def squeeze():
    return _squeeze()


def _detours_eager(prob, pattern, k_max=3):
    a = prob.start.shape[0]
    n_seg = jnp.full((a,), k_max, jnp.int32)
    return detour_params(prob, n_seg, k_max, pattern, jnp.ones(a, bool), 0)


_detours = jax.jit(_detours_eager)  # one compile per problem shape


def test_conflicts_match_dense_numpy_distance(squeeze):
    conf = np.asarray(chord_conflicts(squeeze))
    t = np.linspace(0, 1, 4001)[:, None]
    for i, y in enumerate((-20.0, 0.0, 20.0)):
        line = np.stack([400 * t[:, 0], np.full(t.shape[0], y)], -1)
        for o, (lo, hi) in enumerate((BOX1, BOX2)):
            dense = _box_distance(line, lo, hi).min()
            assert conf[i, o] == (dense < 4.0), (i, o, dense)
    assert conf.tolist() == [[True, False], [False, False], [False, True]]


def test_side_patterns_enumerate_homotopy_classes(squeeze):
    """Pattern 0 takes the neighbour-aware preferred sides (UAV1 below box 1:
    above, the gap to UAV2 is too narrow; UAV3 below box 2, the nearer side);
    pattern 1 flips the swarm's first conflict, 2 the second, 3 all."""
    below = {}
    for p in range(4):
        params, has = _detours(squeeze, p)
        assert np.asarray(has).tolist() == [True, False, True]
        pos = np.asarray(params.node_position)
        # both nodes of a vehicle beside its obstacle, >= 2 Rs from its surface
        for i, (lo, hi) in ((0, BOX1), (2, BOX2)):
            d = _box_distance(pos[i], lo, hi)
            assert np.all(d >= 4.0 - 1e-9), (p, i, d)
            assert np.all((pos[i, :, 0] > lo[0] - 10) & (pos[i, :, 0] < hi[0] + 10))
        below[p] = (
            bool(np.all(pos[0, :, 1] < BOX1[0][1])),
            bool(np.all(pos[2, :, 1] < BOX2[0][1])),
        )
        assert np.all(np.isfinite(np.asarray(params.node_log_magnitude)))
    assert below == {
        0: (True, True),
        1: (False, True),
        2: (True, False),
        3: (False, False),
    }


def test_jit_vmap_float32(squeeze):
    eager = [_detours_eager(squeeze, 1)[0].node_position]
    batched = jax.jit(jax.vmap(lambda p: _detours(squeeze, p)[0].node_position))(
        jnp.arange(1, 2)
    )
    np.testing.assert_allclose(
        np.asarray(batched), np.asarray(eager), rtol=1e-12, atol=1e-9
    )
    p32, _ = _detours(_squeeze(jnp.float32), 1)
    assert p32.node_position.dtype == jnp.float32
    np.testing.assert_allclose(
        np.asarray(p32.node_position), np.asarray(eager[0]), rtol=1e-5, atol=1e-3
    )


def test_spatial_sphere_sides_are_opposite():
    """3D: a sphere centred on the chord; the preferred side and its flip are
    mirror images through the chord, each >= 2 Rs outside the sphere."""
    v = Vehicle(
        "A",
        Pose.from_heading((0.0, 0.0, 0.0), 0.0, 0.0),
        Pose.from_heading((100.0, 0.0, 10.0), 0.0, 0.0),
        0.2,
        0.2,
        1.0,
        10.0,
    )
    c, r = np.array([50.0, 0.0, 5.0]), 8.0  # on the chord
    ball = Obstacle("sphere", center=tuple(c), radius=r)
    sc = Scenario("ball", 3, (v,), (ball,), ScenarioOptions())
    prob = sc.to_problem()
    pos = [np.asarray(_detours(prob, p)[0].node_position[0]) for p in (0, 1)]
    for x in pos:
        assert np.all(np.linalg.norm(x - c, axis=-1) >= r + 2.0 - 1e-9)
    # mirror images: the midpoints lie on the chord line
    mid = 0.5 * (pos[0] + pos[1])
    e1 = np.array([100.0, 0.0, 10.0]) / np.linalg.norm([100.0, 0.0, 10.0])
    off = mid - (mid @ e1)[:, None] * e1
    np.testing.assert_allclose(off, 0.0, atol=1e-9)
