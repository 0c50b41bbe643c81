"""The planar candidate of 3D swarms at one altitude (phjax.planning._planar):
which swarms qualify, the plane's cut of the obstacles (against 3D distances)
and the exact lift of planar PH chains to spatial ones."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import phjax as P
from phjax.planning import load_scenario
from phjax.planning._planar import coplanar_rows, lift_curves, planar_problem

_SCENARIO = """
name = "level"
dimension = 3

[defaults]
max_curvature = 0.2
max_torsion = 0.2
safety_radius = 1.0
speed = 15.0

[[vehicles]]
name = "A"
start = {{ position = [0.0, 0.0, 20.0], heading_deg = 0.0 }}
goal = {{ position = [80.0, 0.0, {goal_z}], heading_deg = 10.0 }}

[[vehicles]]
name = "B"
start = {{ position = [0.0, 30.0, 20.0], heading_deg = 0.0{climb} }}
goal = {{ position = [80.0, 30.0, 20.0], heading_deg = 0.0 }}
safety_radius = 1.5

[[obstacles]]
kind = "sphere"
center = [40.0, 15.0, 23.0]
radius = 5.0

[[obstacles]]
kind = "sphere"
center = [40.0, 60.0, 27.0]
radius = 5.0

[[obstacles]]
kind = "box"
min = [20.0, -20.0, 21.0]
max = [25.0, -10.0, 30.0]

[[obstacles]]
kind = "box"
min = [60.0, -20.0, 22.0]
max = [65.0, -10.0, 30.0]
"""


def _problems(tmp_path, variants):
    probs = []
    for i, (goal_z, climb) in enumerate(variants):
        f = tmp_path / f"s{i}.toml"
        f.write_text(_SCENARIO.format(goal_z=goal_z, climb=climb))
        probs.append(load_scenario(f).to_problem())
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *probs)


def test_only_swarms_in_one_horizontal_plane_qualify(tmp_path):
    prob = _problems(
        tmp_path, [(20.0, ""), (21.0, ""), (20.0, ", climb_deg = 5.0"), (20.0, "")]
    )
    rows, z0 = coplanar_rows(prob)
    np.testing.assert_array_equal(rows, [0, 3])
    np.testing.assert_array_equal(z0, [20.0, 20.0])
    flat = dataclasses.replace(prob, start=prob.start[..., :2])  # a planar swarm
    assert coplanar_rows(flat)[0].size == 0


def test_the_plane_cuts_obstacles_conservatively_and_tightly(tmp_path):
    prob = _problems(tmp_path, [(20.0, "")])
    flat = planar_problem(prob, np.array([0]), np.array([20.0]))
    rs = 1.5  # the swarm's largest safety radius
    mask = np.asarray(flat.obstacle_mask[0])
    # the near sphere and the box 1 m above the plane stay; the far sphere
    # (7 m off, r + Rs = 6.5) and the box 2 m above (>= Rs) are dropped
    np.testing.assert_array_equal(mask, [True, False, True, False])
    c3 = np.array([40.0, 15.0, 23.0])
    r2 = float(flat.obstacle_radius[0, 0])
    np.testing.assert_allclose(r2, np.sqrt(6.5**2 - 3.0**2) - rs, rtol=1e-14)
    # points of the plane at the planar clearance Rs from the cut circle are
    # exactly Rs from the sphere; farther ones farther, nearer ones nearer
    ang = np.linspace(0, 2 * np.pi, 13)
    for extra, cmp in ((0.0, np.isclose), (0.3, np.greater), (-0.3, np.less)):
        rho = r2 + rs + extra
        pts = np.stack([40 + rho * np.cos(ang), 15 + rho * np.sin(ang),
                        np.full_like(ang, 20.0)], -1)
        d3 = np.linalg.norm(pts - c3, axis=-1) - 5.0
        assert np.all(cmp(d3, rs)), (extra, d3)
    # the box keeps its rectangle: its planar clearance bounds the 3D one
    np.testing.assert_array_equal(np.asarray(flat.obstacle_lo[0, 2]), [20.0, -20.0])
    np.testing.assert_array_equal(np.asarray(flat.obstacle_hi[0, 2]), [25.0, -10.0])
    np.testing.assert_allclose(np.asarray(flat.start_direction[0]), [[1, 0], [1, 0]])
    np.testing.assert_allclose(
        np.asarray(flat.goal_direction[0, 0]),
        [np.cos(np.radians(10.0)), np.sin(np.radians(10.0))], rtol=1e-14)


def test_lifted_chains_are_the_same_curves_in_space():
    rng = np.random.default_rng(2)
    p0, p1 = rng.normal(size=(2, 5, 2)) * 10
    d0, d1 = rng.normal(size=(2, 5, 2)) * 10
    c2 = P.select_min_energy(P.planar_hermite(p0, d0, p1, d1))  # (5,)
    cp, pre = lift_curves(np.asarray(c2.control_points)[None, None],
                          np.asarray(c2.preimage)[None, None], np.array([7.5]))
    assert cp.shape == (1, 1, 5, 6, 3) and pre.shape == (1, 1, 5, 3, 4)
    c3 = P.PHQuintic.from_preimage(jnp.asarray(cp[0, 0, :, 0]), jnp.asarray(pre[0, 0]))
    # the spatial PH curve of the lifted preimage has the lifted control points
    np.testing.assert_allclose(np.asarray(c3.control_points), cp[0, 0],
                               atol=1e-12 * np.abs(cp).max())
    t = jnp.linspace(0.0, 1.0, 33)
    np.testing.assert_allclose(np.asarray(P.evaluate(c3, t))[..., :2],
                               np.asarray(P.evaluate(c2, t)), atol=1e-10)
    np.testing.assert_array_equal(np.asarray(P.evaluate(c3, t))[..., 2], 7.5)
    np.testing.assert_allclose(np.asarray(P.arc_length(c3)),
                               np.asarray(P.arc_length(c2)), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(P.max_curvature(c3)),
                               np.asarray(P.max_curvature(c2)), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(P.torsion(c3, t)), 0.0, atol=1e-12)
