"""Swarm planner: certification, independent dense checks, invariance, failures."""

import dataclasses
import json
from math import comb

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import rotation_2d

from phjax import PHQuintic
from phjax import curvature as phjax_curvature
from phjax.planning import (
    Obstacle,
    PlanConfig,
    Pose,
    Scenario,
    Vehicle,
    certify,
    plan_swarm,
    plan_swarms,
    save_result,
)
from phjax.planning._scenario import ScenarioOptions

#: tests sharing the module's planned swarm run on one xdist worker (one compile;
#: tests/test_cli_plan.py's `phjax plan` run joins it: the same shapes)
_PLANNED = pytest.mark.xdist_group("planned")
_certify = jax.jit(certify)  # one compile per shape for the repeated checks
CFG = PlanConfig(max_segments=1)  # the default solver settings, single segments
CONTRACT = {
    "scenario",
    "dimension",
    "method",
    "feasible",
    "vehicles",
    "min_separation",
    "margins",
    "timing_s",
}


def _vehicle(name, p0, h0, p1, h1, kmax=1 / 3):
    return Vehicle(
        name,
        Pose.from_heading(p0, h0),
        Pose.from_heading(p1, h1),
        kmax,
        float("inf"),
        1.0,
        15.0,
    )


#: three boxes far out of the way: two vehicles and four obstacles, the shapes of
#: tests/test_cli_plan.py's scenarios, so that every planner run of the two
#: files shares one compiled solver
FAR = tuple(
    Obstacle("box", min=(1000.0 + 10 * i, 1000.0), max=(1001.0 + 10 * i, 1001.0))
    for i in range(3)
)


def _scenario(kmax=1 / 3):
    return Scenario(
        "two-uav",
        2,
        (
            _vehicle("A", (0.0, 0.0), 80.0, (2.0, 30.0), 100.0, kmax),
            _vehicle("B", (10.0, 0.0), 95.0, (12.0, 30.0), 80.0, kmax),
        ),
        (Obstacle("box", min=(20.0, 10.0), max=(24.0, 14.0)), *FAR),
        ScenarioOptions(max_segments=1),
    )


@pytest.fixture(scope="module")
def planned():
    s = _scenario()
    return s, plan_swarm(s, config=CFG)


# ----------------------------------------------------------- independent oracle


def _bezier(cp, t, der=0):
    """NumPy Bernstein evaluation of a degree-5 curve or its derivatives."""
    c = np.asarray(cp, float)
    for _ in range(der):
        c = (c.shape[0] - 1) * np.diff(c, axis=0)
    n = c.shape[0] - 1
    b = np.stack([comb(n, k) * (1 - t) ** (n - k) * t**k for k in range(n + 1)], -1)
    return b @ c


def _box_distance(p, lo, hi):
    out = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
    inside = np.all((p >= lo) & (p <= hi), axis=-1)
    depth = np.min(np.minimum(p - lo, hi - p), axis=-1)
    return np.where(inside, -depth, out)


def _dense_check(scenario, result, n=20001):
    t = np.linspace(0.0, 1.0, n)
    cps = np.asarray(result.curves.control_points)
    paths, lengths = [], []
    for i, v in enumerate(scenario.vehicles):
        pts, s_all = [], [0.0]
        for k in range(cps.shape[1]):
            if not result.segment_mask[i, k]:
                continue
            cp = cps[i, k]
            d1, d2 = _bezier(cp, t, 1), _bezier(cp, t, 2)
            kap = (
                np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
                / np.linalg.norm(d1, axis=-1) ** 3
            )
            assert kap.max() <= v.max_curvature + 1e-9
            p = _bezier(cp, t)
            for ob in scenario.obstacles:
                d = _box_distance(p, np.asarray(ob.min), np.asarray(ob.max))
                assert d.min() >= v.safety_radius - 1e-9
            sp = np.linalg.norm(d1, axis=-1)
            seg = np.concatenate([[0.0], np.cumsum(0.5 * (sp[1:] + sp[:-1]) / (n - 1))])
            s_all.extend(list(s_all[-1] + seg[1:]))
            pts.append(p[1:] if pts else p)
        path = np.concatenate(pts)
        paths.append((np.asarray(s_all), path))
        lengths.append(s_all[-1])
    lengths = np.asarray(lengths)
    np.testing.assert_allclose(lengths, result.length, rtol=1e-7)
    if scenario.options.equal_length:
        assert np.ptp(lengths) <= 1e-5
    t_end = max(lengths / 15.0)
    times = np.linspace(0.0, t_end, 20001)
    pos = []
    for s, path in paths:
        q = np.clip(15.0 * times, 0.0, s[-1])
        pos.append(np.stack([np.interp(q, s, path[:, j]) for j in range(2)], -1))
    d = np.linalg.norm(pos[0] - pos[1], axis=-1)
    assert d.min() >= 2.0 - 1e-6
    return lengths, d.min()


# ------------------------------------------------------------------------ tests


@_PLANNED
def test_feasible_result_passes_independent_dense_check(planned):
    s, r = planned
    assert r.feasible, r.violations
    assert r.violations == ()
    assert all(m >= 0 for m in r.margins.values())  # every margin: >= 0 holds
    # equal length (equal airspeeds): the 1e-6 m tolerance minus the largest
    # difference of the exact lengths
    np.testing.assert_allclose(r.margins["equal_length"], 1e-6 - np.ptp(r.length),
                               rtol=0, atol=1e-13)  # L - V (L / V): rounding
    lengths, dmin = _dense_check(s, r)
    np.testing.assert_allclose(r.min_separation, dmin, atol=1e-3)
    assert np.all(r.max_curvature <= 1 / 3)


@_PLANNED
def test_certification_catches_deliberately_violated_bounds(planned):
    s, r = planned
    prob = s.to_problem()
    curves = jax.tree_util.tree_map(jnp.asarray, r.curves)
    mask = jnp.asarray(r.segment_mask)
    ok = _certify(curves, mask, prob)
    assert bool(ok.feasible)
    # curvature bound below the achieved peak of vehicle A
    tight = float(r.max_curvature[0]) * 0.99
    bad = dataclasses.replace(prob, max_curvature=prob.max_curvature.at[0].set(tight))
    c = _certify(curves, mask, bad)
    assert not bool(c.feasible)
    np.testing.assert_allclose(
        c.curvature_margin[0], tight - r.max_curvature[0], rtol=1e-9
    )
    assert float(c.margins[0]) < 0
    # an obstacle on the path
    mid = np.asarray(r.curves.control_points)[0, 0].mean(axis=0)
    box = dataclasses.replace(
        prob,
        obstacle_lo=prob.obstacle_lo.at[0].set(jnp.asarray(mid - 0.5)),
        obstacle_hi=prob.obstacle_hi.at[0].set(jnp.asarray(mid + 0.5)),
    )
    c = _certify(curves, mask, box)
    assert not bool(c.feasible) and float(c.margins[2]) < 0
    # separation: safety radii larger than half the closest approach
    big = dataclasses.replace(prob, safety_radius=prob.safety_radius * 0 + 6.0)
    c = _certify(curves, mask, big)
    assert not bool(c.feasible) and float(c.margins[3]) < 0
    # unequal lengths when equal arrival is demanded
    slow = dataclasses.replace(prob, speed=prob.speed.at[0].set(14.0))
    c = _certify(curves, mask, slow)
    assert not bool(c.feasible) and float(c.margins[4]) < -1e-3
    # not asked (or one vehicle): vacuous, +inf (null in result.json)
    free = dataclasses.replace(slow, equal_length=jnp.asarray(False))
    c = _certify(curves, mask, free)
    assert bool(c.feasible) and float(c.margins[4]) == np.inf
    alone = dataclasses.replace(prob, agent_mask=prob.agent_mask.at[1].set(False))
    assert float(_certify(curves, mask & alone.agent_mask[:, None], alone).margins[4]
                 ) == np.inf


@_PLANNED
def test_clearance_bound_is_tight_on_long_segments(planned):
    """A 500 m straight segment passing under a box edge: its coarse Lipschitz
    gap (σmax h / 2 = 0.125 m) exceeds the 2 cm by which it clears, but the
    resampled worst intervals certify it within 3 mm of the closed-form
    margin, and the bound stays below it; 1 cm too close is rejected."""
    from phjax import planar_hermite, select_min_energy

    s, _ = planned
    prob = s.to_problem()
    p0 = jnp.asarray([[0.0, 0.0], [0.0, 100.0]])
    p1 = p0 + jnp.asarray([500.0, 0.0])
    d = jnp.asarray([[500.0, 0.0], [500.0, 0.0]])
    curves = jax.tree_util.tree_map(
        lambda x: x[:, None], select_min_energy(planar_hermite(p0, p1, d, d))
    )
    mask = jnp.ones((2, 1), bool)
    rs = float(prob.safety_radius[0])
    for margin in (0.02, -0.01):
        box = dataclasses.replace(
            prob,
            obstacle_lo=prob.obstacle_lo.at[0].set(jnp.asarray([240.0, rs + margin])),
            obstacle_hi=prob.obstacle_hi.at[0].set(jnp.asarray([260.0, 10.0])),
        )
        c = _certify(curves, mask, box)
        got = float(c.clearance_margin[0])
        assert margin - 3e-3 <= got <= margin + 1e-9, (margin, got)
        assert (float(c.margins[2]) >= 0) == (margin > 0)


@_PLANNED
def test_clearance_bound_is_below_a_dense_oracle_and_close(planned):
    """Random curved segments with boxes and balls beside them: the certified
    clearance never exceeds the minimum over 200,001 samples (NumPy oracle)
    and is within 1 cm of it."""
    from phjax import planar_hermite, select_min_energy

    s, _ = planned
    prob = s.to_problem()
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 1.0, 200001)
    for trial in range(6):
        p0 = rng.uniform(-20.0, 20.0, (2, 2))
        p1 = p0 + rng.uniform(20.0, 60.0, (2, 2)) * rng.choice([-1.0, 1.0], (2, 2))
        ang = rng.uniform(0.0, 2 * np.pi, (2, 2))
        d0 = 60.0 * np.stack([np.cos(ang[:, 0]), np.sin(ang[:, 0])], -1)
        d1 = 60.0 * np.stack([np.cos(ang[:, 1]), np.sin(ang[:, 1])], -1)
        curves = jax.tree_util.tree_map(
            lambda x: x[:, None],
            select_min_energy(planar_hermite(*map(jnp.asarray, (p0, p1, d0, d1)))),
        )
        cp = np.asarray(curves.control_points)[0, 0]
        near = _bezier(cp, rng.uniform(0.2, 0.8))
        off = rng.normal(size=2)
        off = (2.5 + rng.uniform(0.0, 1.0)) * off / np.linalg.norm(off)
        lo = near + off - rng.uniform(0.5, 3.0, 2) * (trial % 2)
        hi = lo + rng.uniform(0.5, 4.0, 2)
        q = dataclasses.replace(
            prob,
            obstacle_lo=prob.obstacle_lo.at[0].set(jnp.asarray(lo)),
            obstacle_hi=prob.obstacle_hi.at[0].set(jnp.asarray(hi)),
            obstacle_kind=prob.obstacle_kind.at[1].set(0),
            obstacle_center=prob.obstacle_center.at[1].set(jnp.asarray(near - off)),
            obstacle_radius=prob.obstacle_radius.at[1].set(1.5),
        )
        c = _certify(curves, jnp.ones((2, 1), bool), q)
        pts = _bezier(cp, t)
        dense = min(
            _box_distance(pts, lo, hi).min(),
            (np.linalg.norm(pts - (near - off), axis=-1) - 1.5).min(),
            *(
                _box_distance(pts, np.asarray(ob.min), np.asarray(ob.max)).min()
                for ob in FAR
            ),
        ) - float(prob.safety_radius[0])
        got = float(c.clearance_margin[0])
        assert dense - 1e-2 <= got <= dense + 1e-9, (trial, got, dense)


@_PLANNED
def test_separation_bound_is_below_a_dense_oracle_and_close(planned):
    """Two vehicles converging at different speeds: the certified pair bound
    never exceeds the closest approach over a dense NumPy time grid and is
    within 1 mm of it (the Lipschitz gap alone, (V_i + V_j) h / 2, is
    several centimetres here)."""
    from phjax import planar_hermite, select_min_energy

    s, _ = planned
    prob = s.to_problem()
    p0 = jnp.asarray([[0.0, 0.0], [40.0, -5.0]])
    p1 = jnp.asarray([[60.0, 10.0], [10.0, 30.0]])
    d0 = jnp.asarray([[70.0, 0.0], [-40.0, 40.0]])
    d1 = jnp.asarray([[60.0, 30.0], [-50.0, 10.0]])
    curves = jax.tree_util.tree_map(
        lambda x: x[:, None], select_min_energy(planar_hermite(p0, p1, d0, d1))
    )
    q = dataclasses.replace(prob, speed=jnp.asarray([15.0, 11.0]))
    c = _certify(curves, jnp.ones((2, 1), bool), q)
    cps = np.asarray(curves.control_points)[:, 0]
    t = np.linspace(0.0, 1.0, 400001)
    tracks = []
    for cp in cps:
        pts = _bezier(cp, t)
        sp = np.linalg.norm(_bezier(cp, t, 1), axis=-1)
        arc = np.concatenate([[0.0], np.cumsum(0.5 * (sp[1:] + sp[:-1]) / 400000)])
        tracks.append((arc, pts))
    times = np.linspace(
        0.0, max(a[-1] / v for (a, _), v in zip(tracks, (15, 11), strict=True)), 200001
    )
    pos = [
        np.stack(
            [np.interp(np.clip(v * times, 0, a[-1]), a, p[:, j]) for j in (0, 1)], -1
        )
        for (a, p), v in zip(tracks, (15.0, 11.0), strict=True)
    ]
    dense = np.linalg.norm(pos[0] - pos[1], axis=-1).min()
    got = float(c.pair_margin[0, 1]) + 2 * float(prob.safety_radius[0])
    assert dense - 1e-3 <= got <= dense + 1e-6, (got, dense)


@_PLANNED
def test_float32_certifies_equal_length_to_the_floats_resolution(planned):
    """float32 cannot resolve the 1e-6 m equal-length tolerance at these
    lengths (an ulp at 30 m is 1.9e-6 m): there the certificate's tolerance is
    8 ulps of the longest path, so a plan rounded to float32 still certifies
    its simultaneous arrival, and a real difference is still caught."""
    s, r = planned
    prob = s.to_problem()

    def f32(x):
        x = jnp.asarray(x)
        return x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x

    curves = jax.tree_util.tree_map(f32, r.curves)
    prob32 = jax.tree_util.tree_map(f32, prob)
    mask = jnp.asarray(r.segment_mask)
    c = _certify(curves, mask, prob32)
    tol = 8 * np.finfo(np.float32).eps * float(np.max(c.length))
    assert 1e-6 < tol < 1e-4
    resid = float(np.max(np.abs(c.arrival_residual)))
    np.testing.assert_allclose(float(c.margins[4]), tol - resid, rtol=1e-6)
    assert resid < tol and bool(c.feasible), c.margins
    # 0.1 % faster: the arrival differs by ~0.03 m, far above the tolerance
    fast = dataclasses.replace(prob32, speed=prob32.speed.at[0].multiply(1.001))
    c = _certify(curves, mask, fast)
    assert float(c.margins[4]) < -1e-2 and not bool(c.feasible)


def test_certification_catches_a_curvature_jump_at_a_joint():
    """A C¹ chain whose joint curvatures differ is not certified (G² check)."""
    from phjax.planning._chain import ChainParams, build_chain

    s = Scenario(
        "one",
        2,
        (_vehicle("A", (0.0, 0.0), 0.0, (30.0, 10.0), 0.0, kmax=1.0),),
        (),
        ScenarioOptions(max_segments=2),
    )
    prob = s.to_problem()
    p = ChainParams(
        log_gains=jnp.zeros(2),
        node_position=jnp.array([[15.0, 8.0]]),
        node_angles=jnp.array([[0.3]]),
        node_log_magnitude=jnp.zeros(1),
        free_angles=jnp.zeros((2, 2)),
    )
    curves, _ = jax.jit(build_chain)(  # one compile, not op-by-op dispatch
        p,
        prob.start[0],
        prob.start_direction[0],
        prob.goal[0],
        prob.goal_direction[0],
        jnp.asarray(2),
    )
    curves = jax.tree_util.tree_map(lambda x: x[None], curves)
    mask = jnp.ones((1, 2), bool)
    c = _certify(curves, mask, prob)
    k = np.asarray(phjax_curvature(curves, jnp.array([0.0, 1.0])))[0]
    want = abs(k[1, 0] - k[0, 1])  # the magnitude of the signed jump
    assert want > 1e-3
    np.testing.assert_allclose(c.curvature_jump[0], want, rtol=1e-9)
    assert float(c.continuity_margin[0]) < 0 and not bool(c.feasible)
    # the other constraints hold: only the joint fails
    assert float(c.curvature_margin[0]) > 0
    one = _certify(curves[:, :1], mask[:, :1], prob)
    assert float(one.curvature_jump[0]) == 0.0


def test_certificate_rejects_chains_off_their_poses_and_gains_cannot_overflow():
    """The certificate checks that a chain is a path of the problem: it starts
    at the start pose, ends at the goal pose and its segments join (an optimiser
    once drove the log gains to 2e4, where the Hermite construction overflowed to
    a curve resting at the start: every other check passed). Huge log gains are
    clipped, so the chain still ends at its goal."""
    from phjax.planning._chain import LOG_MAGNITUDE_LIMIT, ChainParams, build_chain

    s = Scenario(
        "one",
        2,
        (_vehicle("A", (0.0, 0.0), 0.0, (30.0, 10.0), 0.0, kmax=1.0),),
        (),
        ScenarioOptions(max_segments=2),
    )
    prob = s.to_problem()
    chain = jax.jit(build_chain)  # the shapes of the curvature-jump test

    def built(g):
        p = ChainParams(
            log_gains=jnp.asarray(g),
            node_position=jnp.array([[15.0, 8.0]]),
            node_angles=jnp.array([[0.3]]),
            node_log_magnitude=jnp.zeros(1),
            free_angles=jnp.zeros((2, 2)),
        )
        c, _ = chain(p, prob.start[0], prob.start_direction[0], prob.goal[0],
                     prob.goal_direction[0], jnp.asarray(2))
        return jax.tree_util.tree_map(lambda x: x[None], c)

    mask = jnp.ones((1, 2), bool)
    curves = built([0.0, 0.0])
    c = _certify(curves, mask, prob)
    assert float(c.endpoint_error[0]) < 1e-12  # built to interpolate its poses
    # a huge gain is clipped: the chain still ends at the goal, with its heading
    big = built([2e4, 2e4])
    cp = np.asarray(big.control_points)
    assert np.all(np.isfinite(cp))
    np.testing.assert_allclose(cp[0, -1, -1], [30.0, 10.0], atol=1e-6)
    assert float(_certify(big, mask, prob).endpoint_error[0]) < 1e-6
    np.testing.assert_allclose(
        np.linalg.norm(cp[0, 0, 1] - cp[0, 0, 0]),
        np.exp(LOG_MAGNITUDE_LIMIT) * np.hypot(30.0, 10.0) / 2 / 5, rtol=1e-9
    )  # d0 = L0 e^g = 5 (P1 - P0), L0 the chord over two segments

    def moved(cps):
        return dataclasses.replace(curves, control_points=jnp.asarray(cps))

    base = np.asarray(curves.control_points)
    scale = np.hypot(30.0, 10.0)
    # the second segment's first inner control point moved sideways: the
    # positions still join and end at the goal, the tangents at the joint differ
    kinked = base.copy()
    kinked[0, 1, 1] += np.array([0.0, 1e-3])

    def unit(v):
        return v / np.linalg.norm(v)

    kink = np.linalg.norm(unit(kinked[0, 1, 1] - kinked[0, 1, 0])
                          - unit(base[0, 0, 5] - base[0, 0, 4]))
    for name, cps, err in (
        ("shifted by 1 mm", base + np.array([0.0, 1e-3]), 1e-3 / scale),
        ("kinked at the joint", kinked, kink),
        ("collapsed onto the start", base * 0.0, 1.0),  # zero length
    ):
        c = _certify(moved(cps), mask, prob)
        assert not bool(c.feasible), name
        assert float(c.endpoint_margin[0]) < 0, name
        np.testing.assert_allclose(float(c.endpoint_error[0]), err, rtol=1e-6)


@_PLANNED
def test_plan_is_invariant_to_rigid_motion(planned):
    s, r = planned
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    moved = s.transformed(rot, np.array([100.0, -50.0]))
    r2 = plan_swarm(moved, config=CFG)
    assert r2.feasible == r.feasible
    np.testing.assert_allclose(r2.length, r.length, rtol=1e-6)
    np.testing.assert_allclose(r2.max_curvature, r.max_curvature, rtol=1e-5)
    for k in ("curvature", "clearance", "separation"):
        np.testing.assert_allclose(r2.margins[k], r.margins[k], rtol=1e-5, atol=1e-6)
    cp = np.asarray(r.curves.control_points) @ rot.T + np.array([100.0, -50.0])
    np.testing.assert_allclose(np.asarray(r2.curves.control_points), cp, atol=1e-5)


@_PLANNED
def test_translated_copy_gets_the_same_plan_to_the_last_bit(planned):
    """Each swarm is solved in its local frame (its first start, a 2^-27 m
    grid), so translating a scenario translates the plan exactly: the same
    lengths bit for bit and the control points moved by the offset to the
    rounding of the sum. (Solved in world coordinates, the chaotic solve
    amplified the different arithmetic into another local optimum.)"""
    s, r = planned
    shift = np.array([1234.5678, -987.654321])
    moved = s.transformed(np.eye(2), shift)
    r2 = plan_swarm(moved, config=CFG)
    assert r2.feasible == r.feasible
    np.testing.assert_array_equal(r2.length, r.length)
    np.testing.assert_array_equal(r2.max_curvature, r.max_curvature)
    cp = np.asarray(r.curves.control_points) + shift
    np.testing.assert_allclose(np.asarray(r2.curves.control_points), cp, rtol=0,
                               atol=1e-12)


def _ball_scenario():
    """`_scenario` with balls in place of its boxes (the same shapes: no new
    compile), so that the local frame also turns it."""
    s = _scenario()
    balls = (Obstacle("circle", center=(22.0, 12.0), radius=2.0),) + tuple(
        Obstacle("circle", center=(1000.5 + 10 * i, 1000.5), radius=0.5)
        for i in range(3)
    )
    return dataclasses.replace(s, obstacles=balls)


def _turn(deg):
    return rotation_2d(np.deg2rad(deg))


@_PLANNED
def test_turned_copy_gets_the_same_plan_to_the_last_bit():
    """Without boxes the local frame also turns the swarm (its first heading
    along +x), so a copy turned by 37 degrees and moved, whose coordinates
    differ from the original's by the rounding of the rotation, gets the
    same lengths bit for bit and the curves turned and moved to rounding;
    their preimages are turned too (the hodograph they give is the turned
    one)."""
    s = _ball_scenario()
    r = plan_swarm(s, config=CFG)
    rot, shift = _turn(37.0), np.array([-321.5, 77.25])
    r2 = plan_swarm(s.transformed(rot, shift), config=CFG)
    assert r2.feasible == r.feasible
    np.testing.assert_array_equal(r2.length, r.length)
    np.testing.assert_array_equal(r2.max_curvature, r.max_curvature)
    cp = np.asarray(r.curves.control_points) @ rot.T + shift
    cp2 = np.asarray(r2.curves.control_points)
    np.testing.assert_allclose(cp2, cp, rtol=0, atol=1e-9)
    again = PHQuintic.from_preimage(cp2[..., 0, :], r2.curves.preimage)
    np.testing.assert_allclose(np.asarray(again.control_points), cp2, rtol=0,
                               atol=1e-9)


def test_local_frame_of_a_moved_problem_is_the_same_problem():
    """The host-side local frame: the origin is the first active vehicle's
    start, positions (poses, balls, boxes) are relative to it on the grid, a
    swarm with a box is not turned, one without is turned so that its first
    heading is +x, and a moved (and, without boxes, turned) copy has the
    identical local problem; bounds and masks pass through."""
    from phjax.planning._swarm import LOCAL_GRID, _local_frame

    def batched(s):
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[None], s.to_problem())

    off = np.array([5012.3456789, -321.987654321])
    for s, deg in ((_scenario(), 0.0), (_ball_scenario(), 123.4)):
        prob, moved = batched(s), batched(s.transformed(_turn(deg), off))
        if deg:  # the turned copy's relative coordinates carry rounding
            rel = (prob.goal - prob.start[:, :1]) @ _turn(deg).T
            assert not np.array_equal(moved.goal - moved.start[:, :1], rel)
        (a, oa, ra), (b, ob, rb) = _local_frame(prob), _local_frame(moved)
        np.testing.assert_array_equal(oa, prob.start[:, 0])
        np.testing.assert_array_equal(ob, moved.start[:, 0])
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            np.testing.assert_array_equal(x, y, err_msg=f.name)
            np.testing.assert_array_equal(np.asarray(x).dtype, np.asarray(y).dtype)
        assert np.all(a.start[:, 0] == 0.0)
        grid = a.goal / LOCAL_GRID
        np.testing.assert_array_equal(grid, np.round(grid))
        world = np.einsum("bij,baj->bai", ra, a.goal) + oa[:, None]
        np.testing.assert_allclose(world, prob.goal, rtol=0, atol=LOCAL_GRID)
        np.testing.assert_array_equal(a.obstacle_radius, prob.obstacle_radius)
        np.testing.assert_array_equal(a.max_curvature, prob.max_curvature)
        if deg == 0.0:  # boxes: not turned
            np.testing.assert_array_equal(ra[0], np.eye(2))
            np.testing.assert_array_equal(a.start_direction, prob.start_direction)
        else:
            np.testing.assert_allclose(a.start_direction[0, 0], [1.0, 0.0],
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(rb[0], _turn(deg) @ ra[0], atol=1e-12)
            r = a.obstacle_radius[..., None]
            np.testing.assert_array_equal(a.obstacle_lo, a.obstacle_center - r)


@pytest.mark.parametrize("dim", [2, 3])
def test_local_curves_come_back_turned_and_moved(dim):
    """`_to_world` turns the preimage by the half angle (planar complex,
    spatial quaternion about z), so the curve it describes is the local curve
    turned and moved: its control points rebuilt from the new preimage are the
    turned control points, and an unturned swarm passes through bit for bit."""
    from phjax.planning._swarm import _to_world

    rng = np.random.default_rng(dim)
    pre = rng.normal(size=(2, 2, 1, 3, 2 if dim == 2 else 4))
    cp = np.asarray(PHQuintic.from_preimage(np.zeros((2, 2, 1, dim)), pre)
                    .control_points)
    rot = np.broadcast_to(np.eye(dim), (2, dim, dim)).copy()
    rot[0, :2, :2] = _turn(-140.0)
    origin = rng.normal(size=(2, dim)) * 100
    out = _to_world({"curves": PHQuintic(cp, pre)}, origin, rot)
    cp2, pre2 = np.asarray(out["curves"].control_points), out["curves"].preimage
    want = np.einsum("ij,...j->...i", rot[0], cp[0]) + origin[0]
    np.testing.assert_allclose(cp2[0], want, rtol=0, atol=1e-12)
    again = PHQuintic.from_preimage(cp2[..., 0, :], pre2).control_points
    np.testing.assert_allclose(np.asarray(again), cp2, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(pre2)[1], pre[1])
    np.testing.assert_array_equal(cp2[1], cp[1] + origin[1])


@_PLANNED  # the shapes and settings of `planned`: no new compile
def test_infeasible_problem_reports_violations():
    s = _scenario(kmax=0.02)  # turning radius 50 m: cannot fit in the box
    r = plan_swarm(s, config=dataclasses.replace(CFG, time_limit=None))
    assert not r.feasible
    assert r.margins["curvature"] < 0
    assert any(v.startswith("curvature: ") for v in r.violations)
    over = [n for n, k in zip(r.names, r.max_curvature, strict=True) if k > 0.02]
    assert over and all(
        any(v.startswith(f"curvature: {n} margin -") for v in r.violations)
        for n in over
    )
    np.testing.assert_allclose(r.margins["curvature"], 0.02 - r.max_curvature.max())


@_PLANNED
def test_result_dict_contract_and_atomic_save(planned, tmp_path):
    s, r = planned
    d = r.to_dict()
    assert CONTRACT <= set(d) and set(d) - CONTRACT <= {
        "violations",
        "iterations",
        "escalation",
    }
    assert d["escalation"] == {"level": 0, "label": "default"}
    assert set(d["margins"]) == {
        "curvature",
        "torsion",
        "clearance",
        "separation",
        "equal_length",
    }
    assert set(d["timing_s"]) == {"compile", "solve"}
    v = d["vehicles"][0]
    assert set(v) == {
        "name",
        "segments",
        "length",
        "bending_energy",
        "max_curvature",
        "max_torsion",
        "min_clearance",
        "shape",
        "curvature_jump",
    }
    assert v["curvature_jump"] == 0.0  # one segment: no joint
    assert len(v["segments"][0]["control_points"]) == 6
    assert v["shape"] in ("C", "S", "SS")
    path = save_result(r, tmp_path / "sub" / "result.json")
    with open(path) as f:
        back = json.load(f)
    assert back["feasible"] is True and back["scenario"] == "two-uav"
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["result.json"]


@_PLANNED
def test_thesis_method_is_certified_by_the_same_certifier(planned):
    s, _ = planned
    r = plan_swarm(s, method="thesis", config=CFG)
    assert r.method == "thesis"
    ok = _certify(
        jax.tree_util.tree_map(jnp.asarray, r.curves),
        jnp.asarray(r.segment_mask),
        s.to_problem(),
    )
    assert bool(ok.feasible) == r.feasible
    np.testing.assert_allclose(float(ok.margins[0]), r.margins["curvature"], rtol=1e-9)
    with pytest.raises(ValueError, match="method"):
        plan_swarm(s, method="magic", config=CFG)


def _np_signed_curvature(cp, t):
    d1, d2 = _bezier(cp, t, 1), _bezier(cp, t, 2)
    return (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / np.linalg.norm(
        d1, axis=-1
    ) ** 3


@_PLANNED  # same shapes and solver settings as `planned`: stage 1 compiles once
def test_chains_are_curvature_continuous_and_beat_single_segments():
    """Pose pairs whose best single segment is far above the Dubins bound are
    re-planned as chains: certified, C¹ and G² at the joints under an
    independent NumPy check, within the curvature bound on a dense grid, never
    shorter than the Dubins lower bound, and shorter than the best single
    segment (a brute-force search over both derivative magnitudes and the four
    interpolants, within the bound on a dense grid)."""
    from phjax.planning._dubins import dubins_shortest_path

    pairs = [  # (x, y, heading deg) start and goal; 100 m apart: no interaction
        ((42.87, 1.68, -98.22), (22.02, 47.73, -20.61)),
        ((102.05, 0.83, -64.13), (104.54, 29.02, -96.35)),
    ]
    scen = Scenario(
        "pairs",
        2,
        tuple(
            _vehicle(f"U{i}", a[:2], a[2], b[:2], b[2])
            for i, (a, b) in enumerate(pairs)
        ),
        # out of the way; four boxes: r1 below reuses `planned`'s compiled solver
        (Obstacle("box", min=(60.0, 80.0), max=(64.0, 84.0)), *FAR),
        ScenarioOptions(max_segments=3, equal_length=False),
    )
    cfg = dataclasses.replace(CFG, max_segments=3, energy_weight=0.0)
    r = plan_swarm(scen, config=cfg)
    rad = np.radians
    lower = np.asarray(
        dubins_shortest_path(
            np.array([[a[0], a[1], rad(a[2])] for a, _ in pairs]),
            np.array([[b[0], b[1], rad(b[2])] for _, b in pairs]),
            3.0,
        ).length
    )
    assert r.feasible, r.violations
    assert np.all(lower <= r.length)
    single = [_best_single_segment(a, b, 1 / 3) for a, b in pairs]
    assert np.all(r.length < 0.97 * np.asarray(single)), (r.length, single)
    t = np.linspace(0.0, 1.0, 20001)
    cps_all = np.asarray(r.curves.control_points)
    assert r.segment_mask.sum() > len(pairs)  # chains were used
    for i in range(len(pairs)):
        cps = cps_all[i][r.segment_mask[i]]
        for k, cp in enumerate(cps):
            assert np.abs(_np_signed_curvature(cp, t)).max() <= 1 / 3 + 1e-9
            if k == 0:
                continue
            prev = cps[k - 1]
            np.testing.assert_allclose(_bezier(prev, 1.0), _bezier(cp, 0.0), atol=1e-9)
            np.testing.assert_allclose(
                _bezier(prev, 1.0, 1), _bezier(cp, 0.0, 1), atol=1e-8
            )
            jump = _np_signed_curvature(cp, 0.0) - _np_signed_curvature(prev, 1.0)
            assert abs(jump) <= 1e-6 / 3


def _best_single_segment(a, b, kmax, n=64):
    """Brute force, NumPy on the engine's interpolants: the shortest of the
    four planar PH quintics over an ``n x n`` grid of derivative magnitudes
    (0.1 to 10 chords) within ``kmax`` on 801 samples."""
    import phjax

    p0, p1 = np.asarray(a[:2]), np.asarray(b[:2])
    chord = np.linalg.norm(p1 - p0)
    g0, g1 = (x.ravel() * chord for x in np.meshgrid(*[np.geomspace(0.1, 10, n)] * 2))
    u = lambda h: np.array([np.cos(np.radians(h)), np.sin(np.radians(h))])  # noqa: E731
    c = phjax.planar_hermite(p0, g0[:, None] * u(a[2]), p1, g1[:, None] * u(b[2]))
    cps = np.asarray(c.control_points)  # (4, n*n, 6, 2)
    t = np.linspace(0.0, 1.0, 801)
    kap = np.stack([np.abs(_np_signed_curvature_batch(cp, t)).max(-1) for cp in cps])
    length = np.asarray(phjax.arc_length(c))
    return float(np.min(np.where(kap <= kmax, length, np.inf)))


def _np_signed_curvature_batch(cp, t):
    """``(M, 6, 2)`` control points -> ``(M, len(t))`` signed curvature."""
    b1 = np.stack([comb(4, k) * (1 - t) ** (4 - k) * t**k for k in range(5)], -1)
    b2 = np.stack([comb(3, k) * (1 - t) ** (3 - k) * t**k for k in range(4)], -1)
    h1 = 5 * np.diff(cp, axis=-2)  # (M, 5, 2)
    h2 = 4 * np.diff(h1, axis=-2)
    m = cp.shape[0]
    # one matrix product each: (T, k) @ (k, M*2)
    d1 = (b1 @ h1.transpose(1, 0, 2).reshape(5, -1)).reshape(-1, m, 2)
    d2 = (b2 @ h2.transpose(1, 0, 2).reshape(4, -1)).reshape(-1, m, 2)
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    return (cross / np.linalg.norm(d1, axis=-1) ** 3).T


def _solver_gradient(params, prob, cfg):
    from phjax.planning import _solver

    n_seg = jnp.ones(prob.start.shape[0], jnp.int32)
    branch = jnp.zeros((prob.start.shape[0], 1), jnp.int32)
    grad = jax.grad(_solver._loss, has_aux=True)
    return jax.jit(lambda p, q: grad(p, q, n_seg, cfg, 10.0, branch))(params, prob)


@_PLANNED
def test_float32_certificate_and_solver_gradient_agree_with_float64(planned):
    """The planner's kernels run in float32 too: the certificate of a plan and
    the gradient of the solver's objective agree with float64."""
    from phjax.planning import _solver

    s, r = planned
    mask = jnp.asarray(r.segment_mask)
    prob64, cfg64 = s.to_problem(dtype=jnp.float64), CFG.data(jnp.float64)
    screen = jax.jit(_solver._screen_candidates)(prob64, cfg64)
    init = jax.jit(_solver._initial_params, static_argnums=1)  # not op-by-op
    params64 = init(prob64, 1, cfg64, jnp.asarray(0), screen)
    out = {}
    for dtype in (jnp.float32, jnp.float64):
        prob = s.to_problem(dtype=dtype)
        curves, params = jax.tree_util.tree_map(
            lambda x, d=dtype: jnp.asarray(x, d), (r.curves, params64)
        )
        cert = _certify(curves, mask, prob)
        g, terms = _solver_gradient(params, prob, CFG.data(dtype))
        assert cert.margins.dtype == dtype and g.log_gains.dtype == dtype
        out[dtype] = (cert, g, terms)
    (c32, g32, t32), (c64, g64, t64) = out[jnp.float32], out[jnp.float64]
    # the inequality verdicts agree; equal length holds to float32's resolution
    # of the lengths (the default 1e-6 m tolerance is a float64 one)
    ok = lambda c: bool(np.all(np.asarray(c.margins[:4]) >= 0))  # noqa: E731
    assert ok(c32) == ok(c64) and bool(c64.feasible)
    dev32 = np.abs(np.asarray(c32.arrival_residual)).max()
    assert dev32 <= 4 * np.finfo(np.float32).eps * c64.length.max()
    np.testing.assert_allclose(c32.length, c64.length, rtol=1e-5)
    np.testing.assert_allclose(c32.margins[:4], c64.margins[:4], atol=1e-3)
    np.testing.assert_allclose(t32[0], t64[0], rtol=1e-4)
    scale = np.abs(np.asarray(g64.log_gains)).max()
    np.testing.assert_allclose(g32.log_gains, g64.log_gains, atol=1e-3 * scale)


@_PLANNED
def test_escalation_retries_and_reports_its_level(planned, monkeypatch, tmp_path):
    """A swarm that the first level fails is re-planned one level up and the
    result (and result.json) say which level certified it."""
    import phjax.planning._swarm as swarm_mod

    s, r0 = planned
    assert r0.feasible and r0.level == 0
    # level 0 (the defaults with another seed: data, so the compiled solver and
    # certificate of `planned` are reused) is solved for real and then
    # reported failing (its curvature margins set to -1): a crippled solver
    # cannot be relied on to fail; level 1 is the defaults
    weak = dataclasses.replace(CFG, seed=CFG.seed + 100, time_limit=60.0)
    ladder = (("reported failing", weak, 1), ("the defaults", CFG, 1))
    monkeypatch.setattr(swarm_mod, "_escalation_levels", lambda cfg, k: ladder)
    real = swarm_mod._plan_arrays

    def failing_level_0(prob, method, config, k_max, devices=None, progress=None):
        out = real(prob, method, config, k_max, devices, progress)
        if method == "gradient" and int(config.seed) == weak.seed:
            c = out["certificate"]
            bad = np.full_like(np.asarray(c.curvature_margin), -1.0)
            margins = np.array(c.margins)
            margins[..., 0] = -1.0
            out["certificate"] = dataclasses.replace(
                c, curvature_margin=bad, margins=margins,
                feasible=np.zeros_like(np.asarray(c.feasible)),
            )
        return out

    monkeypatch.setattr(swarm_mod, "_plan_arrays", failing_level_0)
    lines = []
    r = plan_swarm(s, config=weak, progress=lines.append)
    assert r.feasible and r.level == 1 and r.level_label == "the defaults"
    assert any("level 1 (the defaults)" in x for x in lines), lines
    np.testing.assert_allclose(r.length, r0.length, rtol=1e-9)
    save_result(r, tmp_path / "result.json")
    d = json.loads((tmp_path / "result.json").read_text())
    assert d["escalation"] == {"level": 1, "label": "the defaults"}
    # no time left and no thesis construction: the failing plan as it is
    r_none = plan_swarm(s, config=dataclasses.replace(
        weak, time_limit=0.0, baseline_candidate=False))
    assert r_none.level == 0 and not r_none.feasible and r_none.violations
    # a positive budget that level 0 alone used up still buys the first level
    r_tight = plan_swarm(s, config=dataclasses.replace(weak, time_limit=1e-9))
    assert r_tight.feasible and r_tight.level == 1
    np.testing.assert_allclose(r_tight.length, r.length, rtol=1e-12)


def _objective(r, scenario, weight):
    chord = np.array([np.linalg.norm(np.subtract(v.goal.position, v.start.position))
                      for v in scenario.vehicles])
    return float(np.sum(np.asarray(r.length) / chord
                        + weight * np.asarray(r.bending_energy) * chord))


@_PLANNED  # the shapes and settings of `planned` (the thesis' of the test above)
def test_equal_arrival_keeps_the_thesis_construction_only_when_it_is_better(planned):
    """The thesis construction is one more candidate for equal-arrival swarms:
    kept where it certifies and the solver's objective (recomputed here from
    the reported lengths and energies) is lower, or the gradient plan fails."""
    from phjax.planning._swarm import BASELINE_LABEL

    s, r0 = planned
    t = plan_swarm(s, method="thesis", config=CFG)
    assert t.feasible  # on this swarm it certifies: the comparison is live
    w = float(CFG.energy_weight)
    # the default plan keeps the gradient solve: 30.118 m against the thesis'
    # 30.104 m, but a third less bending energy (a lower objective)
    assert r0.level_label != BASELINE_LABEL
    assert _objective(r0, s, w) < _objective(t, s, w)
    # a crippled solver without escalation: the construction rescues the swarm
    weak = dataclasses.replace(CFG, learning_rate=50.0, time_limit=0.0)
    r = plan_swarm(s, config=weak)
    assert r.feasible and r.level_label == BASELINE_LABEL
    np.testing.assert_allclose(r.length, t.length, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(r.curves.control_points),
                               np.asarray(t.curves.control_points)[:, :1], atol=1e-12)
    _dense_check(s, r)


def test_split_swarms_and_the_thesis_construction_share_one_level_numbering(
    monkeypatch,
):
    """A batch mixing a swarm split by independence detection with an
    equal-arrival swarm whose kept plan is the thesis construction: each
    swarm's level label is the one its plan came from. (Each planning call
    numbers its own levels, the construction after the ladder it climbed; the
    batch once read that index against its own ladder: an IndexError, or the
    wrong label.) The solver is replaced by straight placeholders: this is the
    bookkeeping, the certificate is real."""
    from phjax.planning import _independence, _swarm
    from phjax.planning._swarm import BASELINE_LABEL

    ladder = [lv[0] for lv in _swarm._escalation_levels(CFG, 1)]

    def fake(prob, method, config, k_max, progress=None):
        agent = np.asarray(prob.agent_mask)
        eq = np.asarray(prob.equal_length) & (agent.sum(-1) > 1)
        segm = np.broadcast_to(agent[..., None], agent.shape + (1,)).copy()
        return dict(
            curves=_independence._straight(prob, agent.shape + (1,)),
            segment_mask=segm,
            certificate=None,
            iterations=0,
            timing={"compile": 0.0, "solve": 0.0},
            level=np.where(eq, len(ladder), 0).astype(np.int32),
            levels=[*ladder, BASELINE_LABEL],
        )

    monkeypatch.setattr(_swarm, "_plan_escalating", fake)
    free = ScenarioOptions(equal_length=False, max_segments=1)
    split = Scenario(
        "apart",
        2,
        (
            _vehicle("A", (0.0, 0.0), 90.0, (0.0, 30.0), 90.0),
            _vehicle("B", (500.0, 0.0), 90.0, (500.0, 30.0), 90.0),
        ),
        (),
        free,
    )
    together = Scenario("eq", 2, _scenario().vehicles, (), ScenarioOptions(max_segments=1))
    r_eq, r_split = plan_swarms([together, split], config=CFG)
    assert r_eq.level_label == BASELINE_LABEL
    assert r_split.level_label == "default"



def _fake_certificates(lengths, feasible):
    """Certificates ``(N, 1 vehicle, 1 segment)`` with the given lengths and
    feasibility (margins 1 or -1): the escalation's bookkeeping reads no more."""
    from phjax.planning._certify import Certificate

    n = len(lengths)
    length = np.asarray(lengths, float).reshape(n, 1)
    ok = np.asarray(feasible, bool)
    m = np.where(ok, 1.0, -1.0)[:, None]
    one = np.ones((n, 1))
    return Certificate(
        segment_max_curvature=0.1 * one[..., None],
        segment_max_torsion=0.0 * one[..., None],
        segment_length=length[..., None],
        length=length,
        min_clearance=np.full((n, 1), np.inf),
        clearance_margin=m.copy(),
        pair_min_distance=np.full((n, 1, 1), np.inf),
        pair_margin=np.full((n, 1, 1), np.inf),
        flight_time=length / 15.0,
        arrival_residual=0.0 * one,
        curvature_margin=m.copy(),
        torsion_margin=np.full((n, 1), np.inf),
        curvature_jump=0.0 * one,
        continuity_margin=np.full((n, 1), np.inf),
        endpoint_error=0.0 * one,
        endpoint_margin=np.full((n, 1), np.inf),
        margins=np.concatenate([m, np.full((n, 1), np.inf), m, m, 0.0 * m], 1),
        feasible=ok,
    )


def test_certified_swarm_far_above_its_dubins_bound_is_replanned_at_level_1(
    monkeypatch,
):
    """Escalation also re-plans, at the ladder's first level, a certified
    planar swarm with a vehicle longer than ``retry_ratio`` times its Dubins
    bound, and keeps the shorter certified plan; a swarm near its bound is not
    re-planned, and a longer re-plan is not kept. The solver is replaced by a
    stand-in whose lengths depend on the level's seed (the bookkeeping; the
    Dubins bounds are real)."""
    from phjax.planning import _independence, _swarm

    # three straight 60 m pairs (Dubins bound 60 m), no equal arrival
    free = ScenarioOptions(equal_length=False, max_segments=1)
    scen = [
        Scenario(f"s{i}", 2, (_vehicle("A", (0.0, 0.0), 90.0, (0.0, 60.0), 90.0),),
                 (), free)
        for i in range(3)
    ]
    prob = _swarm._as_problems(scen, None)[0]
    base = PlanConfig(max_segments=1)
    # level 0: 1.3x, 1.05x, 1.3x the bound; level 1: 1.02x, 1.01x, 1.4x
    table = {base.seed: (78.0, 63.0, 78.0), base.seed + 1: (61.2, 60.6, 84.0)}
    calls = []

    def fake(prob, method, config, k_max, devices=None, progress=None):
        start = np.asarray(prob.start)
        row = np.round(start[:, 0, 0]).astype(int)  # the swarm index, see below
        calls.append((int(config.seed), row.tolist()))
        lengths = [table[int(config.seed)][r] for r in row]
        nb = start.shape[0]
        return dict(
            curves=_independence._straight(prob, (nb, 1, 1)),
            segment_mask=np.ones((nb, 1, 1), bool),
            certificate=_fake_certificates(lengths, [True] * nb),
            iterations=0,
            timing={"compile": 0.0, "solve": 0.0},
        )

    # tell the swarms apart by a start offset the stand-in reads back (the
    # Dubins bound is translation invariant)
    prob = dataclasses.replace(
        prob,
        start=prob.start.at[:, 0, 0].add(jnp.arange(3.0)),
        goal=prob.goal.at[:, 0, 0].add(jnp.arange(3.0)),
    )
    monkeypatch.setattr(_swarm, "_plan_arrays", fake)
    out = _swarm._plan_escalating(prob, "gradient", base, 1)
    # level 0 for all three, then level 1 for swarms 0 and 2 only (padded to
    # the batch size by repeating swarm 0), nothing beyond
    assert calls[0] == (base.seed, [0, 1, 2])
    assert calls[1][0] == base.seed + 1 and set(calls[1][1]) == {0, 2}
    assert len(calls) == 2
    np.testing.assert_array_equal(np.asarray(out["certificate"].length)[:, 0],
                                  [61.2, 63.0, 78.0])
    assert out["level"].tolist() == [1, 0, 0]
    # retry_ratio None: only uncertified swarms escalate
    calls.clear()
    out = _swarm._plan_escalating(
        prob, "gradient", dataclasses.replace(base, retry_ratio=None), 1)
    assert len(calls) == 1 and out["level"].tolist() == [0, 0, 0]

@pytest.mark.parametrize("lateral", [15.0, 0.0])
def test_joint_group_is_replaced_by_its_vehicles_alone_when_they_certify(
        monkeypatch, lateral):
    """A group planned jointly (overlapping reach boxes) is compared with its
    vehicles planned alone, and the singletons are kept only when they are
    shorter and the whole swarm certifies with them. (Found on three 3D
    vehicles flying parallel 15 m apart: 161, 187 and 163 m jointly at the
    defaults against 150.2, 150.0 and 151.1 m alone.) The solver is replaced
    by a stand-in that returns, for a group, each vehicle's minimum-energy
    PH Hermite interpolant with end derivatives four chords long (a loop that
    breaks the curvature bound) and, alone, one chord long; the certificate
    is real.
    Parallel legs 15 m apart take the singletons; two mirror-image legs
    (``lateral = 0``), which meet on the mirror line whatever they fly,
    interact: their singletons are not even planned, the joint plan stays."""
    from helpers import quad_length

    from phjax import PHQuintic, planar_hermite, select_min_energy
    from phjax.planning import _swarm
    from phjax.planning._independence import plan_independent
    from phjax.planning._scenario import stack_problems

    def veh(name, p0, h0, p1, h1):
        return Vehicle(name, Pose.from_heading(p0, h0), Pose.from_heading(p1, h1),
                       0.2, float("inf"), 1.5, 12.0)

    if lateral:  # translates of one C-shaped leg, never closer than 15 m
        vs = (veh("A", (0.0, 0.0), 70.0, (0.0, 60.0), 110.0),
              veh("B", (lateral, 0.0), 70.0, (lateral, 60.0), 110.0))
    else:  # mirror images meeting on the mirror line at the same time
        vs = (veh("A", (0.0, 0.0), 30.0, (40.0, 40.0), 60.0),
              veh("B", (40.0, 0.0), 150.0, (0.0, 40.0), 120.0))
    opts = ScenarioOptions(equal_length=False, max_segments=1)
    # a swarm with equal arrival beside it in the batch: planned whole and
    # never compared with singletons (equal arrival couples its vehicles)
    tied = Scenario("tied", 2, vs, (), ScenarioOptions(max_segments=1))
    prob = stack_problems([Scenario("pair", 2, vs, (), opts), tied])
    label = _swarm._escalation_levels(PlanConfig(), 1)[0][0]
    calls = []

    def stand_in(p, method, config, k_max, progress=None):
        mask = np.asarray(p.agent_mask)
        calls.append(int(mask.sum(1).max()))
        chord = jnp.linalg.norm(p.goal - p.start, axis=-1, keepdims=True)
        # a group of several vehicles: end derivatives 4 chords long (a loop)
        scale = chord * jnp.where(jnp.asarray(mask.sum(1) > 1), 4.0, 1.0)[:, None, None]
        c = select_min_energy(planar_hermite(
            p.start, scale * p.start_direction, p.goal, scale * p.goal_direction))
        curves = PHQuintic(c.control_points[..., None, :, :],
                           c.preimage[..., None, :, :])
        return dict(curves=curves, segment_mask=mask[..., None], certificate=None,
                    iterations=0, timing={"compile": 0.0, "solve": 0.0},
                    level=np.zeros(mask.shape[0], np.int32), levels=[label])

    monkeypatch.setattr(_swarm, "_plan_escalating", stand_in)
    out = plan_independent(prob, "gradient", PlanConfig(), 1)
    # the group, then (only where its separation is idle) its vehicles alone
    assert calls == ([2, 1] if lateral else [2]), calls
    length = np.asarray(out["certificate"].length)[0, :2]
    alone = np.array([  # each leg's minimum-energy interpolant, by quadrature
        quad_length(np.asarray(select_min_energy(planar_hermite(
            *(jnp.asarray(x, float) for x in (
                v.start.position, c * np.asarray(v.start.direction),
                v.goal.position, c * np.asarray(v.goal.direction)))
        )).control_points))
        for v in vs
        for c in [np.linalg.norm(np.subtract(v.goal.position, v.start.position))]
    ])
    # the swarm with equal arrival keeps its joint plan whatever its vehicles do
    tied_length = np.asarray(out["certificate"].length)[1, :2]
    assert np.all(tied_length > 1.02 * alone), tied_length / alone
    if lateral:
        assert bool(out["certificate"].feasible[0])
        np.testing.assert_allclose(length, alone, rtol=1e-9)
    else:  # mirror images meet on the mirror line: the joint loops stay
        assert np.all(length > 1.02 * alone), length / alone  # 1.034
        assert not bool(out["certificate"].feasible[0])


def test_vehicle_alone_stays_certified_among_50_unrelated_vehicles():
    """Independence: a vehicle's plan does not depend on vehicles that cannot
    interact with it (no equal arrival, far apart)."""
    rng = np.random.default_rng(3)
    lone = _vehicle("lone", (0.0, 0.0), 80.0, (6.0, 30.0), 120.0)
    others = tuple(
        _vehicle(
            f"far{i}",
            (300.0 + 80.0 * (i % 10), 100.0 * (i // 10)),
            rng.uniform(0, 360),
            (310.0 + 80.0 * (i % 10), 100.0 * (i // 10) + 35.0),
            rng.uniform(0, 360),
        )
        for i in range(50)
    )
    opts = ScenarioOptions(equal_length=False, max_segments=1)
    # one batched call (one compile): the lone swarm is padded to the crowd's
    # capacity with masked agents
    alone, crowd = plan_swarms(
        [
            Scenario("alone", 2, (lone,), (), opts),
            Scenario("crowd", 2, (lone, *others), (), opts),
        ],
        config=PlanConfig.preset("fast"),
    )
    assert alone.feasible and crowd.feasible, crowd.violations
    c = crowd.certificate
    assert c.curvature_margin[0] >= 0 and c.clearance_margin[0] >= 0
    # independence detection plans the lone vehicle alone in both framings: the
    # same plan, up to the batch's reduction order
    np.testing.assert_allclose(
        np.asarray(crowd.curves.control_points)[0],
        np.asarray(alone.curves.control_points)[0],
        rtol=1e-12,
        atol=1e-12 * 30.0,
    )
    np.testing.assert_allclose(crowd.length[0], alone.length[0], rtol=1e-12)
    # the lone vehicle's plan passes the independent dense check in the crowd too
    t = np.linspace(0.0, 1.0, 20001)
    cp = np.asarray(crowd.curves.control_points)[0, 0]
    assert np.max(np.abs(_np_signed_curvature(cp, t))) <= 1 / 3 + 1e-9


def test_reach_boxes_group_vehicles_that_may_meet():
    """Vehicles start in one group when their reach boxes (start-goal box grown
    by a turning diameter and the safety radius) overlap, apart otherwise."""
    from phjax.planning._independence import initial_groups

    near = _vehicle("near", (7.0, 0.0), 90.0, (7.0, 30.0), 90.0)  # 7 m from A
    far = _vehicle("far", (0.0, 200.0), 0.0, (30.0, 200.0), 0.0)
    chain = _vehicle("chain", (20.5, 0.0), 90.0, (20.5, 30.0), 90.0)  # 13.5 m from near
    a = _vehicle("A", (0.0, 0.0), 90.0, (0.0, 30.0), 90.0)
    opts = ScenarioOptions(equal_length=False)
    prob = Scenario("g", 2, (a, far, near, chain), (), opts).to_problem(
        agent_capacity=8
    )
    prob = jax.tree_util.tree_map(lambda x: x[None], prob)
    groups = initial_groups(prob, 0)
    # A-near overlap (grown by 2*3 + 1 = 7 m each), near-chain too: one group
    assert [g.tolist() for g in groups] == [[0, 2, 3], [1]]


@_PLANNED  # rounds of the shapes of `planned` (merged) and of the chains test
def test_conflicting_groups_are_merged_and_planned_together(planned, monkeypatch):
    """Independence detection: two vehicles planned apart (forced here) whose
    plans violate separation are merged and re-planned as one swarm; the joint
    plan passes the independent dense check."""
    import phjax.planning._independence as ind

    def singletons(prob, b):
        return [np.array([i]) for i in np.flatnonzero(np.asarray(prob.agent_mask[b]))]

    monkeypatch.setattr(ind, "initial_groups", singletons)
    # C-shapes bulging towards each other: alone they pass 1.75 m apart
    scen = Scenario(
        "bulges",
        2,
        (
            _vehicle("A", (0.0, 0.0), 60.0, (0.0, 30.0), 120.0),
            _vehicle("B", (6.0, 0.0), 120.0, (6.0, 30.0), 60.0),
        ),
        (Obstacle("box", min=(60.0, 80.0), max=(64.0, 84.0)), *FAR),
        ScenarioOptions(max_segments=1, equal_length=False),
    )
    lines = []
    r = plan_swarm(scen, config=CFG, progress=lines.append)
    assert any("2 independent group(s)" in x for x in lines), lines
    assert any("1 merged group(s) planned together" in x for x in lines), lines
    assert r.feasible, r.violations
    _, dmin = _dense_check(scen, r)
    assert dmin >= 2.0
