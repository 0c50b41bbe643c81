"""Planner costs and chains against independent formulas and closed forms."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phjax
from phjax.planning import SwarmProblem
from phjax.planning._chain import ChainParams, build_chain, segment_mask
from phjax.planning._costs import (
    bending_energy_fixed,
    chain_lengths,
    clearance_distances,
    curvature_excess,
    end_curvature_vectors,
    equal_length_residual,
    joint_curvature_jumps,
    positions_at_times,
    sampled_curvature,
    sampled_geometry,
    sampled_torsion,
    separation_distances,
)


def _problem(start, goal, sdir, gdir, *, speed=None, rs=None, obstacles=None):
    a, dim = np.shape(start)
    speed = np.full(a, 2.0) if speed is None else np.asarray(speed, float)
    rs = np.full(a, 1.0) if rs is None else np.asarray(rs, float)
    if obstacles is None:
        obstacles = dict(kind=[0], center=[[0.0] * dim], radius=[0.0], mask=[False])
    c = np.asarray(obstacles["center"], float)
    r = np.asarray(obstacles["radius"], float)
    return SwarmProblem(
        start=jnp.asarray(start, float),
        goal=jnp.asarray(goal, float),
        start_direction=jnp.asarray(sdir, float),
        goal_direction=jnp.asarray(gdir, float),
        max_curvature=jnp.full(a, 1 / 3),
        max_torsion=jnp.full(a, 1 / 3),
        safety_radius=jnp.asarray(rs),
        speed=jnp.asarray(speed),
        agent_mask=jnp.ones(a, bool),
        obstacle_kind=jnp.asarray(obstacles["kind"], jnp.int32),
        obstacle_center=jnp.asarray(c),
        obstacle_radius=jnp.asarray(r),
        obstacle_lo=jnp.asarray(c - r[:, None]),
        obstacle_hi=jnp.asarray(c + r[:, None]),
        obstacle_mask=jnp.asarray(obstacles["mask"], bool),
        equal_length=jnp.asarray(True),
    )


def _straight_chains(prob, k_max, n_seg):
    """Straight chains along +x split at equal thirds: uniform speed segments."""
    a, dim = prob.start.shape

    def one(start, goal, n):
        nf = n.astype(float)
        j = jnp.arange(1, k_max, dtype=float)
        pos = start + (goal - start) * (j / nf)[:, None]
        p = ChainParams(
            log_gains=jnp.zeros(2),
            node_position=pos,
            node_angles=jnp.zeros((k_max - 1, dim - 1)),
            node_log_magnitude=jnp.zeros(k_max - 1),
            free_angles=jnp.zeros((k_max, 2)),
        )
        d = jnp.zeros(dim).at[0].set(1.0)
        return build_chain(p, start, d, goal, d, n)[0]

    return jax.vmap(one)(prob.start, prob.goal, n_seg)


@jax.jit
def _straight_positions(prob, n, times):
    """Positions, separations and lengths of straight 3-segment-capacity chains
    (jitted: one compile instead of op-by-op dispatch of the chain builder)."""
    curves = _straight_chains(prob, 3, n)
    mask = segment_mask(n, 3)
    pos = positions_at_times(curves, mask, prob.speed, times)
    dist, req = separation_distances(curves, mask, prob, times)
    return pos, dist, req, chain_lengths(curves, mask)[1]


def test_positions_follow_arc_length_and_wait_at_goal():
    prob = _problem(
        [[0.0, 0.0], [0.0, 3.0]],
        [[10.0, 0.0], [6.0, 3.0]],
        [[1.0, 0.0]] * 2,
        [[1.0, 0.0]] * 2,
    )
    n = jnp.array([3, 2])
    times = jnp.linspace(0.0, 6.0, 25)
    pos, dist, req, total = _straight_positions(prob, n, times)
    want0 = np.minimum(2.0 * np.asarray(times), 10.0)
    want1 = np.minimum(2.0 * np.asarray(times), 6.0)
    np.testing.assert_allclose(pos[0, :, 0], want0, atol=1e-10)
    np.testing.assert_allclose(pos[1, :, 0], want1, atol=1e-10)  # waits at goal
    np.testing.assert_allclose(pos[:, :, 1], [[0.0] * 25, [3.0] * 25], atol=1e-10)
    d01 = np.hypot(want0 - want1, 3.0)
    np.testing.assert_allclose(dist[0, 1], d01, atol=1e-10)
    assert np.isinf(dist[0, 0]).all()
    np.testing.assert_allclose(req, 2.0)
    np.testing.assert_allclose(total, [10.0, 6.0], rtol=1e-12)
    r = equal_length_residual(total, prob.speed, prob.agent_mask)
    np.testing.assert_allclose(r, [0.0, -4.0], atol=1e-12)


def test_position_gradients_finite():
    prob = _problem(
        [[0.0, 0.0], [0.0, 3.0]],
        [[10.0, 0.0], [6.0, 3.0]],
        [[1.0, 0.0]] * 2,
        [[1.0, 0.0]] * 2,
    )

    def f(goal):
        p = dataclasses_replace(prob, goal=goal)
        n = jnp.array([2, 1])
        c = _straight_chains(p, 2, n)
        pos = positions_at_times(c, segment_mask(n, 2), p.speed, jnp.linspace(0, 6, 9))
        return jnp.sum(pos**2)

    g = jax.jit(jax.grad(f))(prob.goal)  # one compile, not op-by-op dispatch
    assert np.all(np.isfinite(g)) and np.any(g != 0)


def dataclasses_replace(x, **kw):
    import dataclasses

    return dataclasses.replace(x, **kw)


def _planar_curve():
    c = phjax.planar_hermite(
        jnp.array([0.0, 0.0]),
        jnp.array([8.0, 6.0]),
        jnp.array([10.0, 2.0]),
        jnp.array([6.0, -8.0]),
    )
    return phjax.select_min_energy(c)


def _spatial_curve():
    return phjax.spatial_hermite(
        jnp.array([0.0, 0.0, 0.0]),
        jnp.array([0.9, -5.0, 2.0]) * 3,
        jnp.array([51.0, 18.0, 50.0]),
        jnp.array([3.0, -9.0, -18.0]) * 3,
        angles=(0.3, -0.2),
    )


def test_sampled_curvature_torsion_match_engine():
    t = jnp.linspace(0.0, 1.0, 101)
    c2 = _planar_curve()
    # the costs jitted (as the planner runs them): one compile, not op-by-op
    s_curvature, s_torsion, s_geometry = (
        jax.jit(f) for f in (sampled_curvature, sampled_torsion, sampled_geometry)
    )
    np.testing.assert_allclose(
        s_curvature(c2, t), np.abs(phjax.curvature(c2, t)), rtol=1e-10
    )
    c3 = _spatial_curve()
    np.testing.assert_allclose(s_curvature(c3, t), phjax.curvature(c3, t), rtol=1e-9)
    np.testing.assert_allclose(
        s_torsion(c3, t), phjax.torsion(c3, t), rtol=1e-8, atol=1e-12
    )
    pts, kap, tau, dens = s_geometry(c3, t)
    np.testing.assert_allclose(pts, phjax.evaluate(c3, t), atol=1e-12)
    np.testing.assert_allclose(kap, phjax.curvature(c3, t), rtol=1e-9)


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_fixed_energy_matches_accurate_engine_energy(which):
    c = _planar_curve() if which == "planar" else _spatial_curve()
    fixed = jax.jit(bending_energy_fixed, static_argnums=1)
    np.testing.assert_allclose(fixed(c, 64), phjax.bending_energy(c), rtol=1e-8)


def test_curvature_excess_zero_iff_bound_holds():
    c = _planar_curve()
    curves = jax.tree_util.tree_map(lambda x: x[None, None], c)  # (A=1, K=1)
    mask = jnp.ones((1, 1), bool)
    t = jnp.linspace(0.0, 1.0, 2001)
    kmax = float(phjax.max_curvature(c))
    excess = jax.jit(curvature_excess)  # one compile for both bounds
    assert float(excess(curves, mask, jnp.array([kmax * 1.001]), t)[0]) == 0
    assert float(excess(curves, mask, jnp.array([kmax * 0.9]), t)[0]) > 0


def test_clearance_of_straight_path_past_a_ball():
    prob = _problem(
        [[0.0, 0.0]],
        [[10.0, 0.0]],
        [[1.0, 0.0]],
        [[1.0, 0.0]],
        obstacles=dict(kind=[0], center=[[5.0, 3.0]], radius=[1.5], mask=[True]),
    )
    n = jnp.array([1])

    @jax.jit  # one compile, not op-by-op dispatch of the chain builder
    def clearance(prob, n):
        curves = _straight_chains(prob, 1, n)
        return clearance_distances(
            curves, segment_mask(n, 1), prob, jnp.linspace(0, 1, 101)
        )

    clr = clearance(prob, n)
    np.testing.assert_allclose(jnp.min(clr), 3.0 - 1.5 - 1.0, atol=1e-12)


def _random_chain_params(dim, seed):
    """Random 3-segment chain parameters from (0,..) to (20,..) (unit chord)."""
    rng = np.random.default_rng(seed)
    return ChainParams(
        log_gains=jnp.asarray(rng.normal(0, 0.2, 2)),
        node_position=jnp.asarray(
            [np.full(dim, 7.0), np.full(dim, 13.0)] + rng.normal(0, 1, (2, dim))
        ),
        node_angles=jnp.asarray(rng.normal(0, 0.5, (2, dim - 1))),
        node_log_magnitude=jnp.asarray(rng.normal(0, 0.2, 2)),
        free_angles=jnp.asarray(rng.normal(0, 1, (3, 2))),
    )


#: jitted chain builder: one compile per dimension for every segment count
#: (op-by-op dispatch of the Hermite algebra is far slower than one compile)
_build_chain = jax.jit(build_chain)
_CHAIN = pytest.mark.xdist_group("chain_builder")  # its users share one worker


@_CHAIN
@pytest.mark.parametrize("dim", [2, 3])
def test_chain_is_c1_through_intermediate_poses(dim):
    start, goal = np.zeros(dim), np.full(dim, 20.0)
    sdir = np.eye(dim)[0]
    gdir = np.eye(dim)[1]
    p = _random_chain_params(dim, dim)
    for n in (1, 2, 3):
        curves, _ = _build_chain(
            p,
            jnp.asarray(start),
            jnp.asarray(sdir),
            jnp.asarray(goal),
            jnp.asarray(gdir),
            jnp.asarray(n),
        )
        ends = phjax.evaluate(curves, jnp.array([0.0, 1.0]))  # (K, 2, dim)
        der = phjax.evaluate(curves, jnp.array([0.0, 1.0]), derivative=1)
        assert np.all(np.isfinite(curves.control_points))
        np.testing.assert_allclose(ends[0, 0], start, atol=1e-12)
        np.testing.assert_allclose(ends[n - 1, 1], goal, atol=1e-10)
        for k in range(n - 1):
            np.testing.assert_allclose(ends[k, 1], ends[k + 1, 0], atol=1e-10)
            np.testing.assert_allclose(der[k, 1], der[k + 1, 0], atol=1e-9)
        u0 = der[0, 0] / np.linalg.norm(der[0, 0])
        u1 = der[n - 1, 1] / np.linalg.norm(der[n - 1, 1])
        np.testing.assert_allclose(u0, sdir, atol=1e-12)
        np.testing.assert_allclose(u1, gdir, atol=1e-10)



def _rotate(x, a):
    c, s = np.cos(a), np.sin(a)
    return np.asarray(x) @ np.array([[c, s], [-s, c]])


@_CHAIN
def test_planar_chain_is_continuous_in_the_node_heading_and_rotation_covariant():
    """For a fixed branch label a planar chain is a continuous function of its
    parameters: across a node heading of ±π (where the principal root of the
    node's direction jumps) and under any rotation of the whole problem (the
    root of c is taken relative to the segment's start, not the world's -x
    axis). The middle segment of a 3-segment chain joins two intermediate
    nodes only, so rotating the problem by a rotates it exactly, for every a."""
    start, goal = np.zeros(2), np.array([20.0, 20.0])
    sdir, gdir = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    p = _random_chain_params(2, 21)

    def build(p, start, sdir, goal, gdir, branch):
        return _build_chain(
            p, *(jnp.asarray(x) for x in (start, sdir, goal, gdir)), jnp.asarray(3),
            jnp.asarray(branch, dtype=jnp.int32),
        )[0].control_points

    _, branch = _build_chain(
        p, *(jnp.asarray(x) for x in (start, sdir, goal, gdir)), jnp.asarray(3)
    )
    # across heading ±π of node 1, branch labels fixed: an O(eps) change
    eps = 1e-7
    cps = [
        build(dataclasses.replace(p, node_angles=p.node_angles.at[0, 0].set(h)),
              start, sdir, goal, gdir, branch)
        for h in (np.pi - eps, np.pi + eps)
    ]
    np.testing.assert_allclose(cps[0], cps[1], atol=1e-4)
    base = np.asarray(build(p, start, sdir, goal, gdir, branch))
    for a in np.linspace(0.0, 2 * np.pi, 24, endpoint=False):
        q = dataclasses.replace(
            p,
            node_position=jnp.asarray(_rotate(p.node_position, a)),
            node_angles=p.node_angles + a,
        )
        cp = np.asarray(build(q, _rotate(start, a), _rotate(sdir, a),
                              _rotate(goal, a), _rotate(gdir, a), branch))
        np.testing.assert_allclose(cp[1], _rotate(base[1], a), atol=1e-9)

@_CHAIN
def test_spatial_chain_is_continuous_in_the_node_direction_and_rotation_covariant():
    """A spatial chain is a continuous function of its parameters everywhere,
    also where a node's tangent passes the world's -x axis (heading π, climb
    0: the base root of spatial_preimage turns with atan2(dz, dy) there), and
    rotating the problem about z (headings + a) rotates the chain exactly: the
    roots follow the headings and the root of c is taken in the segment's own
    frame."""
    start, goal = np.zeros(3), np.full(3, 20.0)
    sdir, gdir = np.eye(3)[0], np.eye(3)[1]
    p = _random_chain_params(3, 31)

    def build(p, start=start, sdir=sdir, goal=goal, gdir=gdir):
        return np.asarray(
            _build_chain(
                p, *(jnp.asarray(x) for x in (start, sdir, goal, gdir)), jnp.asarray(3)
            )[0].control_points
        )

    eps = 1e-7
    cps = [
        build(dataclasses.replace(p, node_angles=p.node_angles.at[0].set([h, c])))
        for h in (np.pi - eps, np.pi + eps)
        for c in (-eps, eps)
    ]
    for cp in cps[1:]:
        np.testing.assert_allclose(cp, cps[0], atol=1e-4)
    # and in the free angles across ±π (a frame built from A0 + A2 flips there)
    for j in (0, 1):
        cps = [
            build(dataclasses.replace(p, free_angles=p.free_angles.at[1, j].set(a)))
            for a in (np.pi - eps, -np.pi + eps)
        ]
        np.testing.assert_allclose(cps[0], cps[1], atol=1e-4)

    def rot(x, a):
        x = np.asarray(x, float)
        return np.concatenate([_rotate(x[..., :2], a), x[..., 2:]], -1)

    base = build(p)
    for a in np.linspace(-np.pi, np.pi, 13):
        q = dataclasses.replace(
            p,
            node_position=jnp.asarray(rot(p.node_position, a)),
            node_angles=p.node_angles.at[:, 0].add(a),
        )
        cp = build(q, rot(start, a), rot(sdir, a), rot(goal, a), rot(gdir, a))
        # the whole chain while the start and goal headings (0 and π/2 here)
        # stay in (-π, π] (past it their roots change sign: another labelling
        # of the same family); the middle segment for every rotation
        whole = -np.pi < a <= np.pi / 2
        k = slice(None) if whole else 1
        np.testing.assert_allclose(cp[k], rot(base[k], a), atol=1e-9)


@_CHAIN
def test_spatial_split_angles_reproduce_the_split_segment():
    """Chain parameters from a spatial segment split at t = j/n, with
    spatial_split_angles, rebuild exactly the segment (checked against the
    segment evaluated on the sub-intervals), and spatial_chain_angles inverts
    the chain's preimage."""
    from phjax.planning._chain import (
        chain_params_from_curve,
        spatial_chain_angles,
        spatial_segment_roots,
        spatial_split_angles,
    )

    start, goal = jnp.zeros(3), jnp.asarray([20.0, 5.0, 8.0])
    sdir = jnp.asarray([-1.0, 0.0, 0.0])  # on the -x ray
    gdir = jnp.asarray([0.0, 0.6, 0.8])
    curve = phjax.spatial_hermite(
        start, 40.0 * sdir, goal, 30.0 * gdir, angles=(0.4, -1.1)
    )
    gains = jnp.log(jnp.asarray([40.0, 30.0]) / jnp.linalg.norm(goal))
    t = jnp.linspace(0.0, 1.0, 7)

    @jax.jit
    def split(n):
        q = chain_params_from_curve(curve, start, goal, gains, n, 3)
        q = dataclasses.replace(
            q, free_angles=spatial_split_angles(curve, q, sdir, gdir, n)
        )
        chain, _ = build_chain(q, start, sdir, goal, gdir, n)
        roots = spatial_segment_roots(q, sdir, gdir, n)
        back = spatial_chain_angles(chain.preimage, roots)
        return phjax.evaluate(chain, t), back, q.free_angles

    for n in (1, 2, 3):
        got, back, free = split(jnp.asarray(n))
        want = phjax.evaluate(curve, (np.arange(n)[:, None] + np.asarray(t)) / n)
        np.testing.assert_allclose(got[:n], want, atol=1e-10)
        np.testing.assert_allclose(np.cos(back[:n] - free[:n]), 1.0, atol=1e-12)


def _np_curvature_vector(cp, t):
    """NumPy oracle: curvature vector (3D) / signed curvature (2D) of a Bézier."""
    from math import comb

    c = np.asarray(cp, float)
    ders = []
    for _ in range(2):
        c = (c.shape[0] - 1) * np.diff(c, axis=0)
        n = c.shape[0] - 1
        b = np.array([comb(n, k) * (1 - t) ** (n - k) * t**k for k in range(n + 1)])
        ders.append(b @ c)
    d1, d2 = ders
    if d1.shape[-1] == 2:
        return np.array([(d1[0] * d2[1] - d1[1] * d2[0]) / np.linalg.norm(d1) ** 3])
    return np.cross(np.cross(d1, d2), d1) / np.linalg.norm(d1) ** 4


@_CHAIN
@pytest.mark.parametrize("dim", [2, 3])
def test_end_curvature_vectors_and_joint_jumps_match_oracle(dim):
    start, goal = np.zeros(dim), np.full(dim, 20.0)
    p = _random_chain_params(dim, 10 + dim)
    curves, _ = _build_chain(
        p,
        jnp.asarray(start),
        jnp.asarray(np.eye(dim)[0]),
        jnp.asarray(goal),
        jnp.asarray(np.eye(dim)[1]),
        jnp.asarray(3),
    )
    k0, k1 = end_curvature_vectors(curves)
    cp = np.asarray(curves.control_points)
    for k in range(3):
        np.testing.assert_allclose(k0[k], _np_curvature_vector(cp[k], 0.0), atol=1e-12)
        np.testing.assert_allclose(k1[k], _np_curvature_vector(cp[k], 1.0), atol=1e-12)
    for n in (1, 2, 3):
        jumps = joint_curvature_jumps(curves[None], segment_mask(jnp.array([n]), 3))
        assert jumps.shape == (1, 2, 1 if dim == 2 else 3)
        for j in range(2):
            want = (
                _np_curvature_vector(cp[j + 1], 0.0) - _np_curvature_vector(cp[j], 1.0)
                if j + 1 < n
                else np.zeros(jumps.shape[-1])
            )
            np.testing.assert_allclose(jumps[0, j], want, atol=1e-12)
            if j + 1 < n:  # a random C¹ chain is not curvature-continuous
                assert np.linalg.norm(want) > 1e-3


@pytest.mark.parametrize("dim", [3])  # 2D: the planner's chain test checks it
def test_projection_makes_chains_curvature_continuous_and_equal_length(dim):
    from phjax.planning._project import project_equalities

    rng = np.random.default_rng(20 + dim)
    a, k = 2, 3
    start = np.stack([np.zeros(dim), np.r_[8.0, np.zeros(dim - 1)]])
    goal = start + np.full(dim, 25.0)
    sdir = np.tile(np.eye(dim)[0], (a, 1))
    gdir = np.tile(np.eye(dim)[1], (a, 1))
    prob = _problem(start, goal, sdir, gdir)
    prob = type(prob)(**{**vars(prob), "equal_length": jnp.asarray(True)})
    scale = float(np.linalg.norm(goal[0] - start[0]))
    nodes = np.stack([np.full(dim, 8.0), np.full(dim, 17.0)]) / scale
    p = ChainParams(
        log_gains=jnp.asarray(rng.normal(0, 0.1, (a, 2))),
        node_position=jnp.asarray(nodes + rng.normal(0, 0.02, (a, 2, dim))),
        node_angles=jnp.asarray(0.785 + rng.normal(0, 0.1, (a, 2, dim - 1))),
        node_log_magnitude=jnp.asarray(rng.normal(0, 0.1, (a, 2))),
        free_angles=jnp.asarray(rng.normal(0, 0.3, (a, k, 2))),
    )
    n_seg = jnp.array([k, 2])
    branch = jnp.zeros((a, k), jnp.int32)
    batch = lambda x: jnp.asarray(x)[None]  # noqa: E731
    # jitted (as in the planner): one compile each, not op-by-op dispatch
    out = jax.jit(project_equalities, static_argnums=5)(
        jax.tree_util.tree_map(batch, p),
        jax.tree_util.tree_map(batch, prob),
        batch(n_seg),
        batch(branch),
        jnp.array([scale]),
        20,
    )
    out = jax.tree_util.tree_map(lambda x: x[0], out)

    @jax.jit
    def chains(q):
        q = ChainParams(
            **{**vars(q), "node_position": start[:, None] + scale * q.node_position}
        )
        return jax.vmap(build_chain)(
            q,
            jnp.asarray(start),
            jnp.asarray(sdir),
            jnp.asarray(goal),
            jnp.asarray(gdir),
            n_seg,
            branch,
        )[0]

    mask = segment_mask(n_seg, k)
    jumps, lens = jax.jit(joint_curvature_jumps), jax.jit(chain_lengths)
    before = np.abs(jumps(chains(p), mask)).max()
    c = chains(out)
    after = np.abs(jumps(c, mask)).max()
    _, lengths = lens(c, mask)
    assert before > 1e-3
    assert after < 1e-9 * (1 / 3)
    np.testing.assert_allclose(lengths[0], lengths[1], rtol=1e-10)
    # the projection is a small move: nodes stay close
    assert np.abs(np.asarray(out.node_position - p.node_position)).max() < 0.2
