"""Dubins shortest paths: published cases, an independent geometric oracle,
end-pose integration of every word, invariances, dtype and batching."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phjax.planning._dubins import (
    _WORD_TURNS,
    DUBINS_WORDS,
    dubins_shortest_path,
    dubins_word_lengths,
    sample_dubins,
)

TWO_PI = 2 * np.pi


def random_pairs(n, seed, box=20.0):
    rng = np.random.default_rng(seed)
    s = np.c_[rng.uniform(-box, box, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    g = np.c_[rng.uniform(-box, box, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    return s, g, rng.uniform(0.5, 5.0, n)


# ---------------------------------------------------------------- the oracle


def _mod(x):
    m = np.mod(x, TWO_PI)
    return 0.0 if m > TWO_PI - 1e-9 else m


def _normal(theta, turn):
    """Unit vector from the vehicle to the centre of its turning circle."""
    return turn * np.array([-np.sin(theta), np.cos(theta)])


def _arc(h_from, h_to, turn):
    return _mod(h_to - h_from) if turn > 0 else _mod(h_from - h_to)


def oracle_words(start, goal, rho):
    """Lengths of every geometric candidate per word, by circles and tangents.

    An independent construction (tangent lines between turning circles and the
    middle circle tangent to both for CCC), NumPy float64. Returns a list of six
    lists of candidate lengths (empty when the word does not exist).
    """
    p0, t0 = np.asarray(start[:2]), start[2]
    p1, t1 = np.asarray(goal[:2]), goal[2]
    out = []
    for a, b, c in _WORD_TURNS:
        c0 = p0 + rho * _normal(t0, a)
        c1 = p1 + rho * _normal(t1, c)
        v = c1 - c0
        dist = np.linalg.norm(v)
        phi = np.arctan2(v[1], v[0])
        cands = []
        if b == 0:  # CSC
            if a == c:
                psi, ell = phi, dist
            else:
                if dist < 2 * rho:
                    out.append(cands)
                    continue
                ell = np.sqrt(max(dist**2 - 4 * rho**2, 0.0))
                psi = phi + a * np.arctan2(2 * rho, ell)
            cands.append(rho * (_arc(t0, psi, a) + _arc(psi, t1, c)) + ell)
        elif dist <= 4 * rho:  # CCC, both middle circles
            m = (c0 + c1) / 2
            h = np.sqrt(max(4 * rho**2 - dist**2 / 4, 0.0))
            n = np.array([-v[1], v[0]]) / max(dist, 1e-300)
            for sgn in (1.0, -1.0):
                cm = m + sgn * h * n if dist > 0 else c0 + 2 * rho * np.array([1.0, 0])
                q0, q1 = (c0 + cm) / 2, (cm + c1) / 2
                # heading on a circle of turn a: position angle + a * pi / 2
                ang0 = np.arctan2(*(q0 - c0)[::-1])
                ang1 = np.arctan2(*(q1 - c1)[::-1])
                h0, h1 = ang0 + a * np.pi / 2, ang1 + c * np.pi / 2
                cands.append(
                    rho * (_arc(t0, h0, a) + _arc(h0, h1, b) + _arc(h1, t1, c))
                )
        out.append(cands)
    return out


def integrate(start, word, pieces, rho, n=2000):
    """End pose after flying ``pieces`` of ``word`` (midpoint rule per piece)."""
    x, y, th = start
    for turn, ell in zip(_WORD_TURNS[word], pieces, strict=True):
        h = ell / n
        mids = th + turn * (np.arange(n) + 0.5) * h / rho
        x, y = x + h * np.cos(mids).sum(), y + h * np.sin(mids).sum()
        th = th + turn * ell / rho
    return np.array([x, y, th])


def ang_diff(a, b):
    return abs((a - b + np.pi) % TWO_PI - np.pi)


# ------------------------------------------------------------------- tests


def test_published_and_analytic_cases():
    cases = [
        # Dubins.jl / A. Walker's dubins test: (0,0,0) -> (5,0,3), rho 1: 8.2725
        ((0, 0, 0), (5, 0, 3), 1.0, 8.272519324952054, {"RSL"}),
        # straight line
        ((0, 0, 0), (4, 0, 0), 1.0, 4.0, {"LSL", "RSR"}),
        (
            (1, 2, 0.7),
            (1 + 6 * np.cos(0.7), 2 + 6 * np.sin(0.7), 0.7),
            2.0,
            6.0,
            {"LSL", "RSR"},
        ),
        # quarter turn left and a U-turn: single arcs
        ((0, 0, 0), (2, 2, np.pi / 2), 2.0, np.pi, {"LSL", "LSR", "LRL"}),
        ((0, 0, 0), (0, 2, np.pi), 1.0, np.pi, {"LSL", "LSR", "LRL"}),
        # reverse the heading on the spot: pi/3 + 5 pi/3 + pi/3 (CCC)
        ((0, 0, 0), (0, 0, np.pi), 1.0, 7 * np.pi / 3, {"RLR", "LRL"}),
        # identical poses: zero length
        ((3, -1, 2.0), (3, -1, 2.0), 1.5, 0.0, set(DUBINS_WORDS)),
    ]
    for start, goal, rho, length, words in cases:
        p = dubins_shortest_path(jnp.array(start, float), jnp.array(goal, float), rho)
        assert float(p.length) == pytest.approx(length, abs=1e-9), (start, goal)
        assert DUBINS_WORDS[int(p.word)] in words, (start, goal)


def test_word_lengths_match_independent_geometry():
    s, g, rho = random_pairs(400, seed=0)
    got = np.asarray(dubins_word_lengths(s, g, rho))
    best = np.asarray(dubins_shortest_path(s, g, rho).length)
    for i in range(len(s)):
        cands = oracle_words(s[i], g[i], rho[i])
        for w in range(6):
            if not cands[w]:
                assert np.isinf(got[i, w]), (i, DUBINS_WORDS[w])
                continue
            err = min(abs(got[i, w] - c) for c in cands[w])
            assert err < 1e-8 * (1 + got[i, w]), (
                i,
                DUBINS_WORDS[w],
                got[i, w],
                cands[w],
            )
        # the optimum over every geometric candidate (both CCC branches) is ours
        assert best[i] == pytest.approx(min(min(c) for c in cands if c), rel=1e-10)


@pytest.mark.parametrize("word", range(6))
def test_every_word_reaches_the_goal_pose(word):
    s, g, rho = random_pairs(300, seed=10 + word)
    path_len = np.asarray(dubins_word_lengths(s, g, rho))
    from phjax.planning._dubins import _word_lengths_one

    _, pieces = jax.jit(jax.vmap(_word_lengths_one))(s, g, rho)
    pieces = np.asarray(pieces)
    checked = 0
    for i in np.flatnonzero(np.isfinite(path_len[:, word]))[:40]:
        end = integrate(s[i], word, pieces[i, word], rho[i])
        assert np.hypot(*(end[:2] - g[i, :2])) < 1e-6 * (1 + path_len[i, word])
        assert ang_diff(end[2], g[i, 2]) < 1e-9
        assert np.sum(pieces[i, word]) * 1 == pytest.approx(path_len[i, word])
        checked += 1
    assert checked >= 20  # every word exists for many random pairs


def test_sampler_starts_and_ends_at_the_poses_with_unit_speed():
    s, g, rho = random_pairs(64, seed=3)
    path = dubins_shortest_path(s, g, rho)
    pts = np.asarray(sample_dubins(path, 801))
    assert pts.shape == (64, 801, 3)
    np.testing.assert_allclose(pts[:, 0], s, atol=1e-12)
    np.testing.assert_allclose(pts[:, -1, :2], g[:, :2], atol=1e-9)
    assert np.all(ang_diff(pts[:, -1, 2], g[:, 2]) < 1e-9)
    # chord lengths between samples never exceed the arc spacing, and sum to ~length
    step = np.linalg.norm(np.diff(pts[..., :2], axis=1), axis=-1)
    spacing = np.asarray(path.length)[:, None] / 800
    assert np.all(step <= spacing * (1 + 1e-9) + 1e-12)
    np.testing.assert_allclose(step.sum(-1), np.asarray(path.length), rtol=1e-4)
    # the sampled curvature never exceeds 1 / rho
    dth = np.abs(np.diff(pts[..., 2], axis=1))
    assert np.all(dth <= spacing / rho[:, None] * (1 + 1e-9) + 1e-12)


def test_optimal_ccc_paths_have_the_dubins_properties():
    """Dubins 1957: an optimal CCC path has its middle arc longer than pi rho, and
    CCC paths only exist when the chord is below 4 rho (plus the circle offsets)."""
    s, g, rho = random_pairs(2000, seed=4, box=8.0)
    p = dubins_shortest_path(s, g, rho)
    word, seg = np.asarray(p.word), np.asarray(p.segments)
    ccc = word >= 4
    assert ccc.sum() > 100 and (~ccc).sum() > 100
    assert np.all(seg[ccc, 1] > np.pi * rho[ccc])
    d = np.linalg.norm(g[:, :2] - s[:, :2], axis=-1) / rho
    assert np.all(d[ccc] < 6.0)  # centres within 4 rho, each 1 rho from its pose
    # and no CSC word is shorter than the chosen CCC one
    lengths = np.asarray(dubins_word_lengths(s, g, rho))
    assert np.all(lengths[ccc, :4].min(-1) >= np.asarray(p.length)[ccc])


def test_invariances():
    s, g, rho = random_pairs(300, seed=5)
    base = np.asarray(dubins_shortest_path(s, g, rho).length)
    # rigid motion
    a, t = 0.9, np.array([3.0, -7.0])
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    def move(q):
        return np.c_[q[:, :2] @ rot.T + t, q[:, 2] + a]

    moved = np.asarray(dubins_shortest_path(move(s), move(g), rho).length)
    np.testing.assert_allclose(moved, base, rtol=1e-10, atol=1e-10)
    # headings modulo 2 pi
    shifted = np.asarray(
        dubins_shortest_path(s + [0, 0, TWO_PI], g - [0, 0, 2 * TWO_PI], rho).length
    )
    np.testing.assert_allclose(shifted, base, rtol=1e-10, atol=1e-10)
    # mirror y -> -y swaps L and R (LSL<->RSR, LSR<->RSL, RLR<->LRL)
    mir = np.asarray(dubins_word_lengths(s * [1, -1, -1], g * [1, -1, -1], rho))
    orig = np.asarray(dubins_word_lengths(s, g, rho))
    np.testing.assert_allclose(mir, orig[:, [3, 2, 1, 0, 5, 4]], rtol=1e-9, atol=1e-9)
    # time reversal: fly back from the goal with flipped headings
    rev = np.asarray(
        dubins_shortest_path(g + [0, 0, np.pi], s + [0, 0, np.pi], rho).length
    )
    np.testing.assert_allclose(rev, base, rtol=1e-9, atol=1e-9)
    # scaling: length(c x, c rho) = c length(x, rho)
    scaled = np.asarray(
        dubins_shortest_path(s * [2.5, 2.5, 1], g * [2.5, 2.5, 1], 2.5 * rho).length
    )
    np.testing.assert_allclose(scaled, 2.5 * base, rtol=1e-10)
    # a lower bound: never shorter than the chord, and exactly it when aligned
    assert np.all(base >= np.linalg.norm(g[:, :2] - s[:, :2], axis=-1) - 1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dtype_preserved(dtype):
    s, g, rho = random_pairs(50, seed=6)
    s, g, rho = (x.astype(dtype) for x in (s, g, rho))
    p = dubins_shortest_path(s, g, rho)
    assert p.length.dtype == dtype and p.word.dtype == np.int32
    assert sample_dubins(p, 5).dtype == dtype
    ref = dubins_shortest_path(s.astype(np.float64), g.astype(np.float64), rho)
    tol = 2e-4 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(p.length, ref.length, rtol=tol, atol=tol)


def test_batch_shapes_broadcasting_and_jit():
    s, g, rho = random_pairs(50, seed=6)
    p = dubins_shortest_path(s, g, rho)
    # batch shape (2, 25) and a shared start and radius broadcast
    p2 = dubins_shortest_path(s.reshape(2, 25, 3), g.reshape(2, 25, 3), rho[0])
    assert p2.length.shape == (2, 25) and p2.word.shape == (2, 25)
    ref = dubins_shortest_path(s, g, rho[0])
    np.testing.assert_array_equal(p2.length.reshape(-1), ref.length)
    one = dubins_shortest_path(s[0], g, rho)
    assert one.length.shape == (50,)
    np.testing.assert_allclose(
        one.length[7], dubins_shortest_path(s[0], g[7], rho[7]).length, rtol=1e-14
    )
    jitted = jax.jit(dubins_shortest_path)(s, g, rho)
    np.testing.assert_array_equal(jitted.word, p.word)
    np.testing.assert_allclose(jitted.length, p.length, rtol=1e-14)


def test_input_validation():
    with pytest.raises(ValueError, match=r"`start` must have shape \(\.\.\., 3\)"):
        dubins_shortest_path(np.zeros(2), np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="`turning_radius` must be positive"):
        dubins_shortest_path(np.zeros(3), np.ones(3), 0.0)
    with pytest.raises(ValueError, match="`goal` must be finite"):
        dubins_shortest_path(np.zeros(3), np.array([1.0, math.nan, 0.0]), 1.0)
    with pytest.raises(ValueError, match="`num` must be at least 2"):
        sample_dubins(dubins_shortest_path(np.zeros(3), np.ones(3), 1.0), 1)
