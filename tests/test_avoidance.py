"""Pop-up avoidance (thesis chapter 6): description, replans, simulation, CLI.

Oracles are independent NumPy: dense Bézier evaluation from the control points
(``tests/helpers.bezier_derivs``), exact box distances, generic curvature
formulas. The gradient replan compiles once (module fixtures share it).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import bezier_derivs

from phjax import Obstacle, Pose, builtin_scenario
from phjax.avoidance import (
    AvoidanceLimits,
    FlightState,
    avoidance_cost,
    describe_obstacle,
    parse_popups,
    replan_avoidance,
    simulate_flight,
    split_segment,
)
from phjax.planning import Scenario, ScenarioError, parse_cameras

pytestmark = pytest.mark.xdist_group("avoidance")

BOX = Obstacle("box", min=(10.0, 17.0), max=(20.0, 27.0))
START = Pose.from_heading((14.0, 6.0), 60.0)
GOAL = Pose.from_heading((17.0, 40.0), 60.0)
LIMITS = AvoidanceLimits(max_curvature=1 / 3, safety_radius=1.0)


def dense_check(
    res, obstacles, limits, start_curvature=0.0, n=4000, start=START, goal=GOAL
):
    """Independent dense check of a replanned chain: clearance, |κ|, G² joins."""
    cp = np.asarray(res.curves.control_points)[res.segment_mask]
    t = np.linspace(0.0, 1.0, n)
    worst_clear, worst_k, ends = np.inf, 0.0, []
    for c in cp:
        p = bezier_derivs(c, t, 0)
        d1, d2 = bezier_derivs(c, t, 1), bezier_derivs(c, t, 2)
        k = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(
            d1, axis=1
        ) ** 3
        worst_k = max(worst_k, float(np.max(np.abs(k))))
        ends.append((k[0], k[-1]))
        for ob in obstacles:
            lo, hi = np.asarray(ob.min), np.asarray(ob.max)
            dist = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=1)
            worst_clear = min(worst_clear, float(dist.min()))
    assert worst_clear >= limits.safety_radius - 1e-9
    assert worst_k <= limits.max_curvature * (1 + 1e-9)
    assert abs(ends[0][0] - start_curvature) <= 1e-6 * limits.max_curvature
    for (_, k_end), (k_start, _) in zip(ends[:-1], ends[1:], strict=False):
        assert abs(k_end - k_start) <= 1e-6 * limits.max_curvature
    np.testing.assert_allclose(cp[0][0], start.position, atol=1e-9)
    np.testing.assert_allclose(cp[-1][-1], goal.position, atol=1e-9)


@pytest.fixture(scope="module")
def gradient_result():
    return replan_avoidance(START, GOAL, [BOX], LIMITS)


@pytest.fixture(scope="module")
def flight():
    return simulate_flight(builtin_scenario("avoid-table-6-1"), initial="hermite")


def test_table_6_1_gradient_beats_thesis_and_passes_dense_check(gradient_result):
    r = gradient_result
    assert r.feasible, r.reason
    assert r.length < 28.9012 + 10.3651  # thesis C1 + C2 (Table 6.1)
    assert r.energy < 0.3602 + 0.1619
    dense_check(r, [BOX], LIMITS)


@pytest.mark.parametrize("half, offset", [(1.0, 0.0), (3.0, 0.0), (3.0, 2.0),
                                          (5.0, 0.5)])
def test_popup_dead_ahead_of_a_straight_leg_is_flown_around(half, offset):
    # straight flight at the goal 40 m ahead, a square pop-up on or beside the
    # leg: a certified path around it, not through it nor a loop (the thesis'
    # G1 path is 1.15-1.20 x the chord on these)
    start = Pose.from_heading((16.0, 0.0), 90.0)
    goal = Pose.from_heading((16.0, 40.0), 90.0)
    box = Obstacle("box", min=(16 + offset - half, 20 - half),
                   max=(16 + offset + half, 20 + half))
    r = replan_avoidance(start, goal, [box], LIMITS)
    assert r.feasible, r.reason
    dense_check(r, [box], LIMITS, start=start, goal=goal)
    assert 40.0 <= r.length <= 1.12 * 40.0


def test_baselines_report_honestly():
    # each reported-feasible path passes the dense oracle; the thesis' curvature
    # manipulation violates the curvature bound on this case (Table 6.1 row 1)
    for method in ("thesis", "curvature"):
        r = replan_avoidance(START, GOAL, [BOX], LIMITS, method=method)
        assert r.method == method and np.isfinite(r.length)
        if r.feasible:
            dense_check(r, [BOX], LIMITS)
        if method == "curvature":
            assert not r.feasible and r.margins["curvature"] < 0


def test_start_curvature_is_matched_g2():
    kappa0 = np.array([0.05])
    r = replan_avoidance(
        FlightState(np.asarray(START.position), np.asarray(START.direction), kappa0),
        GOAL,
        [BOX],
        LIMITS,
    )
    if r.feasible:
        dense_check(r, [BOX], LIMITS, start_curvature=0.05)
    else:  # then the certificate must say why
        assert r.reason


def _behind():
    # the Table 6.1 poses with the vehicle heading away from the goal (240°)
    u = np.array([np.cos(np.radians(240.0)), np.sin(np.radians(240.0))])
    return FlightState(np.asarray(START.position), u, np.array([0.0]))


def _dubins_length(state, goal, rho):
    from phjax.planning._dubins import dubins_shortest_path

    h0 = np.arctan2(state.direction[1], state.direction[0])
    h1 = np.arctan2(goal.direction[1], goal.direction[0])
    return float(dubins_shortest_path(np.r_[state.position, h0],
                                      np.r_[goal.position, h1], rho).length)


@pytest.mark.parametrize("weight,ratio", [(1.0, 1.25), (30.0, 1.15)])
def test_goal_behind_is_reached_by_a_tight_turn(weight, ratio):
    """A goal behind the vehicle: the Dubins-guided initialisation gives a
    U-turn near the Dubins lower bound (the chord-based ones alone gave a loop
    1.78 times as long at the default weight)."""
    from phjax.avoidance._kernels import GradientConfig

    fs = _behind()
    r = replan_avoidance(fs, GOAL, [], LIMITS,
                         config=GradientConfig(length_weight=weight))
    assert r.feasible, r.reason
    dense_check(r, [], LIMITS)
    lower = _dubins_length(fs, GOAL, 1 / LIMITS.max_curvature)
    assert lower <= r.length <= ratio * lower


def test_mission_return_leg_is_near_its_dubins_bound():
    # a tracker's return leg in the built-in mission: 212 m from its goal,
    # heading away from it, κmax 0.1. The mission's length-first weight
    # (scaled by (κmax chord)²) gives a tight U-turn; a fixed weight of 30
    # chose a wide loop 1.44 times the Dubins bound
    from phjax.avoidance._kernels import GradientConfig
    from phjax.mission._run import _resume_length_weight

    u = np.array([0.34054, 0.94023])
    fs = FlightState(np.array([397.70, 211.86]), u / np.linalg.norm(u), [0.04934])
    goal = Pose.from_heading((400.0, 0.0), -30.0)
    lim = AvoidanceLimits(max_curvature=0.1, safety_radius=2.0, speed=12.0)
    obs = [Obstacle("box", min=(60.0, -30.0), max=(90.0, -5.0)),
           Obstacle("box", min=(170.0, -10.0), max=(230.0, 25.0)),
           Obstacle("box", min=(108.5, 46.8), max=(132.5, 71.2)),
           Obstacle("box", min=(321.9, 16.5), max=(345.3, 40.5))]
    w = _resume_length_weight(fs.position, goal.position, lim.max_curvature)
    r = replan_avoidance(fs, goal, obs, lim, config=GradientConfig(length_weight=w))
    assert r.feasible, r.reason
    dense_check(r, obs, lim, start_curvature=0.04934, start=fs, goal=goal)
    lower = _dubins_length(fs, goal, 1 / lim.max_curvature)
    assert lower <= r.length <= 1.1 * lower


def test_quick_pass_solves_the_configs_problem():
    from phjax.avoidance._kernels import GradientConfig, quick_config

    cfg = GradientConfig(length_weight=30.0, clearance_slack=0.05)
    q, base = cfg.quick, quick_config()
    assert (q.length_weight, q.clearance_slack) == (30.0, 0.05)
    assert (q.num_steps, q.num_starts, q.top) == (base.num_steps, base.num_starts,
                                                  base.top)


def test_dubins_guide_lies_on_the_dubins_path():
    """The guide's lead-in and node poses against a NumPy integration of the
    shortest Dubins word (x' = cos h, y' = sin h, h' = turn / rho)."""
    from phjax.avoidance._kernels import DUBINS_RADIUS, _dubins_guide
    from phjax.avoidance._problem import replan_case
    from phjax.planning._dubins import _WORD_TURNS, dubins_shortest_path

    fs = _behind()
    case = replan_case(fs, GOAL, [BOX], LIMITS)
    lead, dl, node, dn = (np.asarray(a) for a in jax.jit(_dubins_guide)(case))
    rho = DUBINS_RADIUS / LIMITS.max_curvature
    h0 = np.arctan2(fs.direction[1], fs.direction[0])
    path = dubins_shortest_path(np.r_[fs.position, h0],
                                np.r_[GOAL.position, np.radians(60.0)], rho)
    pieces = np.asarray(path.segments)
    turns = _WORD_TURNS[int(path.word)]
    n = 200_000
    s_all = np.linspace(0.0, pieces.sum(), n)
    ds = s_all[1] - s_all[0]
    piece = np.searchsorted(np.cumsum(pieces), s_all[:-1], side="right").clip(0, 2)
    h = h0 + np.concatenate([[0.0], np.cumsum(turns[piece] / rho * ds)])
    hm = 0.5 * (h[1:] + h[:-1])  # midpoint rule
    xy = fs.position + np.concatenate(
        [[[0.0, 0.0]], np.cumsum(np.stack([np.cos(hm), np.sin(hm)], -1) * ds, 0)])
    for p, d, s in (
        (lead, dl, 0.5 * pieces[0]),
        (node, dn, pieces[0] + 0.5 * pieces[1]),
    ):
        k = int(round(s / ds))
        np.testing.assert_allclose(p, xy[k], atol=1e-3)
        np.testing.assert_allclose(d, [np.cos(h[k]), np.sin(h[k])], atol=1e-4)
    np.testing.assert_allclose(xy[-1], GOAL.position, atol=1e-3)  # the oracle closes


def test_goal_covered_is_infeasible_with_reason():
    cover = Obstacle("box", min=(15.0, 38.0), max=(19.0, 42.0))
    r = replan_avoidance(START, GOAL, [BOX, cover], LIMITS)
    assert not r.feasible
    assert "goal" in r.reason and "obstacles[1]" in r.reason


def test_describe_obstacle_square_eqs_6_2_to_6_8():
    d = describe_obstacle(
        jnp.array([[10.0, 17.0], [20.0, 17.0]]), jnp.array([14.0, 6.0])
    )
    np.testing.assert_allclose(
        d.corners, [[10, 17], [20, 17], [20, 27], [10, 27]], atol=1e-12
    )
    np.testing.assert_allclose(d.center, [15.0, 22.0], atol=1e-12)
    np.testing.assert_allclose(d.radius, np.hypot(10, 10) / 2, rtol=1e-12)
    np.testing.assert_allclose(d.outer_radius(1.0), np.hypot(10, 10) / 2 + 1)
    # any viewing direction: the square lies behind the face, away from the viewer
    d2 = describe_obstacle(jnp.array([[0.0, 0.0], [0.0, 4.0]]), jnp.array([5.0, 2.0]))
    np.testing.assert_allclose(d2.lo, [-4.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(d2.hi, [0.0, 4.0], atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_wall_ahead_fills_several_samples_at_the_reaction_distance(dim):
    # a camera (60 deg horizontal, 34 deg vertical field of view) flying along
    # +y meets a wall head-on, at the shortest reaction distance 1/kmax + Rs
    # (4 m for kmax 1/3, Rs 1) and at half of it: at least 4 and 2 of the
    # wall's facing samples are in view before its middle, 2 and 1 before its
    # end, however wide it is (2D: 60 m and 600 m; 3D: 20 m x 20 m). The fixed 9
    # samples per side (5 x 5 per face) left 7.5 m gaps on the 60 m wall.
    from phjax.avoidance._simulate import _boundary_points, _in_view, sample_spacing
    from phjax.planning import CameraConfig

    cams = CameraConfig(range_m=100.0)
    vehicles = builtin_scenario("avoid-equal-length").vehicles
    react = min(1.0 / v.max_curvature + v.safety_radius for v in vehicles)
    h = sample_spacing(cams, vehicles, dim)
    frame = jnp.array([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    walls = [60.0, 600.0] if dim == 2 else [20.0]
    for width in walls:
        lo, hi = (-width / 2, 50.0, 0.0), (width / 2, 52.0, 20.0)
        wall = Obstacle("box", min=lo[:dim], max=hi[:dim])
        pts, nrm = _boundary_points(wall, dim, h)
        # in front of the middle the whole view holds wall, before its end half
        for dist, x, least in ((react, 0.0, 4), (react / 2, 0.0, 2),
                               (react, width / 2, 2), (react / 2, width / 2, 1)):
            eye = np.array([x, 50.0 - dist, 10.0 if dim == 3 else 0.0])
            _, fov, _, _ = map(np.asarray, _in_view(
                cams.camera(), frame, 0.0, jnp.asarray(eye[None]), jnp.asarray(pts)))
            facing = (nrm * (eye - pts)).sum(-1) > 0
            assert (fov[0] & facing).sum() >= least, (width, dist, x)


def test_3d_description_reaches_past_an_unseen_top_and_bottom():
    """With a camera tilted 30 deg down (``CameraConfig``'s default) a sphere
    at the flight altitude shows only its lower part: its surface goes on past
    the image's top edge, and the description then rises as far above the
    camera as its lowest visible point lies below, plus the visible width,
    covering the sphere's top, instead of a slab below the path. A low box
    wholly inside the image is not cut, and keeps its visible extent; a tall
    wall before a level camera runs past both edges, and its description
    reaches past both."""
    from phjax.avoidance._simulate import _boundary_points, _in_view
    from phjax.planning import CameraConfig

    cams = CameraConfig()
    frame = jnp.array([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    eye = np.array([0.0, 0.0, 30.0])  # flying along +y at 30 m
    sphere = Obstacle("sphere", center=(0.0, 10.0, 31.0), radius=5.0)
    low = Obstacle("box", min=(-2.0, 40.0, 0.0), max=(2.0, 44.0, 2.0))
    views = {}
    for name, ob in (("sphere", sphere), ("low", low)):
        pts, nrm = _boundary_points(ob, 3)
        _, fov, above, _ = map(np.asarray, _in_view(
            cams.camera(), frame, np.radians(cams.tilt_deg), jnp.asarray(eye[None]),
            jnp.asarray(pts)))
        facing = (nrm * (eye - pts)).sum(-1) > 0
        views[name] = (pts[fov[0] & facing], bool((above[0] & facing).any()))
    seen, cut = views["sphere"]
    assert len(seen) >= 2 and cut
    assert seen[:, 2].max() < 30.0  # only the part below the path is in view
    thin = describe_obstacle(jnp.asarray(seen), jnp.asarray(eye))
    grown = describe_obstacle(jnp.asarray(seen), jnp.asarray(eye), open_above=True)
    w = np.linalg.norm(np.subtract(*np.asarray(grown.extreme_points)[:, :2]))
    assert float(thin.hi[2]) < 30.0  # the slab the old description gave
    top = 60.0 - seen[:, 2].min() + w
    np.testing.assert_allclose(float(grown.hi[2]), top, rtol=1e-12)
    assert float(grown.hi[2]) >= 36.0 and float(grown.lo[2]) == float(thin.lo[2])
    np.testing.assert_allclose(grown.center, 0.5 * (grown.lo + grown.hi))
    seen, cut = views["low"]
    assert len(seen) >= 2 and not cut
    d = describe_obstacle(jnp.asarray(seen), jnp.asarray(eye), open_above=cut)
    np.testing.assert_allclose([d.lo[2], d.hi[2]], [0.0, 2.0], atol=1e-12)
    # a level camera 20 m before a 60 m tall wall sees a band of it: the
    # surface goes on past both edges, and the description reaches the band
    # mirrored about the camera, plus the width, both ways
    wall = Obstacle("box", min=(-10.0, 20.0, 0.0), max=(10.0, 22.0, 60.0))
    pts, nrm = _boundary_points(wall, 3)
    _, fov, above, below = map(np.asarray, _in_view(
        cams.camera(), frame, 0.0, jnp.asarray(eye[None]), jnp.asarray(pts)))
    facing = (nrm * (eye - pts)).sum(-1) > 0
    seen = pts[fov[0] & facing]
    assert (above[0] & facing).any() and (below[0] & facing).any()
    d = describe_obstacle(jnp.asarray(seen), jnp.asarray(eye), open_above=True,
                          open_below=True)
    w = np.linalg.norm(np.subtract(*np.asarray(d.extreme_points)[:, :2]))
    zlo, zhi = seen[:, 2].min(), seen[:, 2].max()
    np.testing.assert_allclose([d.lo[2], d.hi[2]],
                               [60.0 - zhi - w, 60.0 - zlo + w], rtol=1e-12)
    assert d.lo[2] < zlo and d.hi[2] > zhi
    # planar descriptions have no vertical extent: the flag changes nothing
    flat = jnp.array([[10.0, 17.0], [20.0, 17.0]])
    a, b = (describe_obstacle(flat, jnp.array([14.0, 6.0]), open_above=f,
                              open_below=f) for f in (False, True))
    np.testing.assert_array_equal(np.asarray(a.hi), np.asarray(b.hi))


def test_avoidance_cost_gradient_matches_finite_differences():
    def cost(w):
        return avoidance_cost(w, START, GOAL, [BOX], LIMITS)

    w = jnp.array([[22.5, 22.0, 0.0, 18.0]])
    g = np.asarray(jax.jit(jax.grad(cost))(w))
    assert np.all(np.isfinite(g))
    f = jax.jit(cost)
    eps = 1e-6
    fd = np.zeros_like(g)
    for i in range(w.shape[1]):
        e = np.zeros(w.shape)
        e[0, i] = eps
        fd[0, i] = (float(f(w + e)) - float(f(w - e))) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)


def test_split_segment_is_exact():
    r = replan_avoidance(START, GOAL, [], LIMITS, method="curvature")
    from phjax import evaluate

    seg = jax.tree_util.tree_map(lambda a: a[0], r.curves)
    left, right = split_segment(seg, 0.3)
    u = jnp.linspace(0, 1, 7)
    np.testing.assert_allclose(evaluate(left, u), evaluate(seg, 0.3 * u), atol=1e-10)
    np.testing.assert_allclose(
        evaluate(right, u), evaluate(seg, 0.3 + 0.7 * u), atol=1e-10
    )
    # the preimage is consistent: hodograph of the piece = scaled hodograph
    np.testing.assert_allclose(
        evaluate(left, u, derivative=1),
        0.3 * evaluate(seg, 0.3 * u, derivative=1),
        atol=1e-10,
    )


def test_flight_replans_are_g2_continuous_and_clear(flight):
    assert flight.replans and flight.feasible
    for _, dp, du, dk in flight.joins:
        assert dp < 1e-9 and du < 1e-9 and dk < 1e-6 * LIMITS.max_curvature
    # the whole flown path is continuous in position, tangent and curvature
    cp = np.asarray(flight.flown[0].control_points)
    for a, b in zip(cp[:-1], cp[1:], strict=False):
        np.testing.assert_allclose(a[-1], b[0], atol=1e-9)
        ta, tb = (
            bezier_derivs(a, np.array([1.0]), 1)[0],
            bezier_derivs(b, np.array([0.0]), 1)[0],
        )
        np.testing.assert_allclose(
            ta / np.linalg.norm(ta), tb / np.linalg.norm(tb), atol=1e-9
        )
    assert flight.min_clearance[0] >= 1.0
    kinds = [e["kind"] for e in flight.events]
    assert kinds[0] == "detected" and "replanned" in kinds and kinds[-1] == "cleared"


def test_popup_outside_every_view_is_never_detected():
    sc = builtin_scenario("avoid-table-6-1")
    behind = dict(kind="box", min=[10.0, -20.0], max=[18.0, -12.0])
    sc2 = type(sc)(
        sc.name,
        sc.dimension,
        sc.vehicles,
        sc.obstacles,
        sc.options,
        {**sc.sections, "popups": [behind]},
    )
    res = simulate_flight(sc2, initial="hermite")
    assert not any(e["kind"] == "detected" for e in res.events)
    assert not res.replans


def test_3d_obstacle_camera_looks_where_the_vehicle_goes_unless_tilted():
    """A 3D flight at 30 m passes a balloon at its altitude 8 m to the side
    (no conflict, so no replan). The default obstacle camera, level, sees it
    well ahead; the same camera tilted 30 deg down (the tracking default, given
    as ``tilt_deg``) never does: the balloon stays above its image's top edge
    until it is too far to the side."""
    sc = Scenario.from_dict({
        "name": "balloon", "dimension": 3,
        "defaults": {"max_curvature": 0.2, "max_torsion": 0.5, "speed": 10.0,
                     "safety_radius": 1.0},
        "vehicles": [{"name": "U", "start": {"position": [0, 0, 30],
                                             "heading_deg": 90},
                      "goal": {"position": [0, 100, 30], "heading_deg": 90}}],
        "popups": [{"kind": "sphere", "center": [8, 60, 30], "radius": 2}],
    })
    seen = simulate_flight(sc, initial="hermite")
    first = [e for e in seen.events if e["kind"] == "detected"]
    assert first and first[0]["time_s"] <= 3.0 and not seen.replans
    lo, hi = first[0]["lo"], first[0]["hi"]
    assert lo[2] <= 29.0 and hi[2] >= 31.0  # its middle is in view
    d = sc.to_dict()
    d["cameras"] = {"tilt_deg": 30.0}
    tilted = simulate_flight(Scenario.from_dict(d), initial="hermite")
    assert not any(e["kind"] == "detected" for e in tilted.events)


@pytest.mark.parametrize(
    "entry, match",
    [
        (
            {"kind": "box", "min": [0, 0], "max": [1, 1], "appears_at_s": -1},
            r"popups\[0\]\.appears_at_s: must be >= 0",
        ),
        (
            {"kind": "box", "min": [0, 0], "max": [1, 1], "appears_at_s": "soon"},
            r"popups\[0\]\.appears_at_s: expected a number",
        ),
        ({"kind": "circle", "center": [0, 0]}, r"popups\[0\]\.radius: missing"),
        (
            {"kind": "sphere", "center": [0, 0], "radius": 1},
            r"popups\[0\]\.kind: 'sphere' is not a 2D obstacle",
        ),
        (
            {"kind": "box", "min": [0, 0], "max": [1, 1], "height": 3},
            r"popups\[0\]\.height: unknown key",
        ),
        ({"kind": "box", "min": [0, 0], "max": [0, 1]}, r"popups\[0\]\.max\[0\]"),
    ],
)
def test_bad_popups_get_one_line_messages(entry, match):
    with pytest.raises(ScenarioError, match=match) as e:
        parse_popups([entry], 2, source="s.toml")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "entry, match",
    [
        ({"fov_deg": 200}, r"cameras\.fov_deg: must lie in \(0, 180\)"),
        ({"range_m": -1}, r"cameras\.range_m: must be positive"),
        ({"frame": "body"}, r"cameras\.frame: expected 'rmf' or 'frenet'"),
        ({"zoom": 2}, r"cameras\.zoom: unknown key"),
        ({"interval_s": "fast"}, r"cameras\.interval_s: expected a number"),
        # every acquisition instant is simulated: 1e-9 s asked for 75 GiB
        ({"interval_s": 1e-9}, r"cameras\.interval_s: must lie in \[0\.001, 3600\]"),
    ],
)
def test_bad_cameras_get_one_line_messages(entry, match):
    with pytest.raises(ScenarioError, match=match):
        parse_cameras(entry, source="s.toml")


def test_unlimited_camera_range_is_toml_inf():
    assert parse_cameras({"range_m": float("inf")}).camera().max_range == np.inf
    for bad in (-np.inf, np.nan):
        with pytest.raises(ScenarioError, match=r"cameras\.range_m: must be finite"):
            parse_cameras({"range_m": bad}, source="s.toml")


def test_cli_writes_result_and_exit_codes(tmp_path, flight, capsys):
    from phjax.cli import main

    rc = main(
        [
            "avoid",
            "avoid-table-6-1",
            "--out",
            str(tmp_path),
            "--initial",
            "hermite",
            "--no-figures",
        ]
    )
    assert rc == 0
    d = json.loads((tmp_path / "result.json").read_text())
    v = d["vehicles"][0]
    assert v["length"] < 39.27 and v["bending_energy"] < 0.522
    assert {e["kind"] for e in d["events"]} >= {"detected", "replanned", "cleared"}
    # one vehicle, equal_length false: nothing re-timed, the timing still reported
    assert d["retimings"] == [] and d["simultaneous_arrival"] is True
    assert d["equal_length"] is False and d["speeds_mps"] == [2.0]
    again = ["avoid", "avoid-table-6-1", "--out", str(tmp_path), "--no-figures"]
    capsys.readouterr()
    assert main(again) == 2  # an earlier run's result.json is kept
    assert "use --force to overwrite" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (builtin_scenario("avoid-table-6-1").to_toml()).replace(
            "appears_at_s = 0.0", "appears_at_s = -2.0"
        )
    )
    capsys.readouterr()
    assert main(["avoid", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "popups[0].appears_at_s" in err and "\n" not in err


def test_experiment_and_benchmark_smoke(gradient_result):
    import importlib.util
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1] / "experiments"
    mods = {}
    for name in ("ch6_avoidance", "bench_avoidance"):
        spec = importlib.util.spec_from_file_location(name, root / f"{name}.py")
        mods[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mods[name])
    res = mods["ch6_avoidance"].run(quick=True)
    assert res["table_6_1"]["gradient"]["feasible"]
    assert set(res["random"]["2d"]) >= {"curvature", "thesis", "gradient"}
    # no path from the start to the goal is shorter than their chord
    (leg,) = res["straight_legs"]["cases"]
    assert all(leg[m][2] >= 1.0 - 1e-9 for m in ("curvature", "thesis", "gradient"))
    b = mods["bench_avoidance"].run(quick=True)
    assert b["gradient"]["p50_ms"] > 0


def test_cluster_corridor_or_around_is_reported(gradient_result):
    # two boxes with a 6 m gap on the direct line: the gradient method tries the
    # corridor between them and the ways around (shared compile), reports which
    a = Obstacle("box", min=(6.0, 17.0), max=(12.5, 27.0))
    b = Obstacle("box", min=(18.5, 17.0), max=(25.0, 27.0))
    r = replan_avoidance(START, GOAL, [a, b], LIMITS)
    assert r.feasible, r.reason
    assert r.route == "corridor"  # it flies between the two boxes
    dense_check(r, [a, b], LIMITS)


def _polyline_length(path, n=4000):
    t = np.linspace(0.0, 1.0, n)
    cp = np.asarray(path.control_points)
    return sum(
        float(np.sum(np.linalg.norm(np.diff(bezier_derivs(c, t, 0), axis=0), axis=1)))
        for c in cp
    )


@pytest.fixture(scope="module")
def equal_length_flights():
    # thesis method: its small compile; the re-timing does not depend on it
    sc = builtin_scenario("avoid-equal-length")
    kw = dict(initial="hermite", method="thesis")
    return sc, simulate_flight(sc, **kw), simulate_flight(sc, speed_range=None, **kw)


def test_equal_length_detour_retimes_the_others(equal_length_flights):
    sc, r, plain = equal_length_flights
    # without re-timing the detour spreads the arrival, and the result says why
    assert plain.equal_length and not plain.simultaneous
    assert plain.arrival_spread > 0.5 and "no re-timing" in plain.timing_note
    # re-timed: UAV2 slows down within the range; arrival times agree
    assert r.simultaneous and r.arrival_spread <= r.arrival_tolerance_s
    assert [x["vehicle"] for x in r.retimings] == ["UAV2"]
    v = r.retimings[0]["speed_to"]
    assert 0.8 * 2.0 <= v < 2.0
    # independent oracle: flown lengths (dense polylines) over the speeds
    l1, l2 = (_polyline_length(p) for p in r.flown)
    assert l1 > l2 + 1.0  # UAV1 detoured
    t_arr = r.retimings[0]["time_s"] + l2 / v  # UAV2 re-timed at that instant
    assert abs(l1 / 2.0 - t_arr) <= 1e-3
    np.testing.assert_allclose(r.arrival_times, [l1 / 2.0, t_arr], atol=1e-3)
    np.testing.assert_allclose(r.speeds, [2.0, v])
    # result.json: UAV1 keeps its airspeed, UAV2 carries its speed profile, and
    # the exports time both to the simulated arrival
    from phjax.avoidance._cli import result_dict
    from phjax.export import load_paths, timed_trajectories

    d = result_dict(sc, r, "thesis")
    assert d["vehicles"][0]["speed"] == 2.0 and "speed_profile" not in d["vehicles"][0]
    prof = d["vehicles"][1]["speed_profile"]
    assert "speed" not in d["vehicles"][1] and prof[0]["from_m"] == 0.0
    assert prof[-1]["speed"] == v  # from where it was flown at 2 m/s until then
    np.testing.assert_allclose(prof[-1]["from_m"], 2.0 * r.retimings[0]["time_s"])
    assert len(prof) == (2 if r.retimings[0]["time_s"] > 0 else 1)
    paths = load_paths(d)
    np.testing.assert_allclose([p.duration for p in paths], r.arrival_times, rtol=1e-9)
    tr = timed_trajectories(paths, dt=0.5)
    np.testing.assert_allclose([x.t[-1] for x in tr], r.arrival_times, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(tr[1].velocity[-1]), v, rtol=1e-9)


def test_equal_length_outside_speed_range_reports_spread(equal_length_flights):
    sc, _, plain = equal_length_flights
    r = simulate_flight(sc, initial="hermite", method="thesis", speed_range=(0.99, 1.0))
    assert not r.simultaneous and not r.retimings
    assert "no common arrival time" in r.timing_note
    assert r.arrival_spread == pytest.approx(plain.arrival_spread)
    with pytest.raises(ValueError, match="speed_range"):
        simulate_flight(sc, initial="hermite", speed_range=(1.2, 1.5))


def _states_near_start(seed):
    """Three current states within a metre of (14, 6), heading 57°, straight."""
    rng = np.random.default_rng(seed)
    return [
        FlightState(
            np.array([14.0, 6.0]) + rng.uniform(-1, 1, 2),
            np.array([np.cos(1.0), np.sin(1.0)]),
            np.zeros(1),
        )
        for _ in range(3)
    ]


def test_batch_matches_single_replans(monkeypatch):
    from phjax.avoidance import _replan, replan_avoidance_batch

    # three cases in chunks of two: two calls of one program, the last padded
    monkeypatch.setattr(_replan, "BATCH_CHUNK", 2)
    states = _states_near_start(3)
    b = replan_avoidance_batch(states, GOAL, [BOX], LIMITS, method="curvature")
    assert len(b) == 3 and b.margins.shape == (3, 7)
    for i, s in enumerate(states):
        one = replan_avoidance(s, GOAL, [BOX], LIMITS, method="curvature")
        r = b.result(i)
        assert r.feasible == one.feasible and r.reason == one.reason
        np.testing.assert_allclose(r.length, one.length, rtol=1e-10)
        np.testing.assert_allclose(
            np.asarray(r.curves.control_points),
            np.asarray(one.curves.control_points),
            atol=1e-9,
        )
    with pytest.raises(ValueError, match="`goal_poses` must be one item or a seq"):
        replan_avoidance_batch(states, [GOAL, GOAL], [BOX], LIMITS)
    with pytest.raises(ValueError, match="case 1: `obstacles`"):
        replan_avoidance_batch(
            states, GOAL, [[BOX], [BOX] * 5, [BOX]], LIMITS, obstacle_capacity=4
        )


def test_gradient_batch_matches_single_replans(monkeypatch, gradient_result):
    # the default method through the vmapped program (chunks of two: one
    # compile, the last chunk padded): each case is its single replan
    from phjax.avoidance import _replan, replan_avoidance_batch

    monkeypatch.setattr(_replan, "BATCH_CHUNK", 2)
    states = _states_near_start(5)
    b = replan_avoidance_batch(states, GOAL, [BOX], LIMITS)
    for i, s in enumerate(states):
        one = replan_avoidance(s, GOAL, [BOX], LIMITS)
        r = b.result(i)
        assert one.feasible and r.feasible, (one.reason, r.reason)
        assert r.method == "gradient" and r.route == one.route
        assert r.escalated == one.escalated
        np.testing.assert_allclose(r.length, one.length, rtol=1e-9)
        np.testing.assert_allclose(
            np.asarray(r.curves.control_points),
            np.asarray(one.curves.control_points),
            atol=1e-7,
        )
        dense_check(r, [BOX], LIMITS, start=Pose(s.position, s.direction))


def test_batch_escalates_exactly_the_uncertified_cases(monkeypatch):
    """The batch's second pass: the cases whose first pass did not certify (and
    only those) are gathered, re-solved in chunks and scattered back, flagged
    ``escalated``, with the iterations of both passes. Two passes of the
    curvature kernel stand in for the gradient's quick pass and full solve (the
    program of the test above: no other compile); the first pass of case 1 is
    marked certified (its margins made positive), cases 0 and 2 failed."""
    from phjax.avoidance import _replan, replan_avoidance_batch

    monkeypatch.setattr(_replan, "BATCH_CHUNK", 2)
    full = _replan.pass_configs(_replan.GradientConfig(), "curvature")
    monkeypatch.setattr(_replan, "pass_configs", lambda cfg, method: full * 2)
    kernel, calls = _replan._replan_batch_jit, []

    def first_pass_certifies_case_1(cases, cfg, method):
        out = kernel(cases, cfg, method)
        calls.append(int(cases.start.shape[0]))
        if len(calls) <= 2:  # the first pass: chunks (0, 1) and (2, padding)
            m = np.array(out["margins"])
            m[0, 0] = -1.0  # case 0, then case 2
            if len(calls) == 1:
                m[1] = np.abs(m[1])
            out = dict(out, margins=m)
        return out

    monkeypatch.setattr(_replan, "_replan_batch_jit", first_pass_certifies_case_1)
    states = _states_near_start(4)
    b = replan_avoidance_batch(states, GOAL, [BOX], LIMITS, method="curvature")
    assert calls == [2, 2, 2]  # two chunks, then cases 0 and 2 as one chunk
    np.testing.assert_array_equal(b.escalated, [True, False, True])
    monkeypatch.undo()
    for i, s in enumerate(states):
        one = replan_avoidance(s, GOAL, [BOX], LIMITS, method="curvature")
        r = b.result(i)
        assert one.iterations > 0 and r.escalated == (i != 1)
        np.testing.assert_allclose(r.length, one.length, rtol=1e-10)
        margins = np.array(list(one.margins.values()))
        if i == 1:  # its (doctored) first pass kept
            assert r.feasible and r.reason == "" and r.iterations == one.iterations
            margins = np.abs(margins)
        else:  # the second pass: the single replan's result, both passes' steps
            assert not one.feasible  # the baseline cannot clear this box
            assert r.feasible == one.feasible and r.reason == one.reason
            assert r.iterations == 2 * one.iterations
        np.testing.assert_allclose(list(r.margins.values()), margins, rtol=1e-9,
                                   atol=1e-9)


def test_float64_recheck_of_single_precision_results(gradient_result):
    # the host re-check that guards float32 'feasible' results: the certified
    # float64 path passes it; a larger obstacle or a kinked start fails it
    from phjax.avoidance._problem import replan_case
    from phjax.avoidance._replan import _float64_recheck

    case = replan_case(START, GOAL, [BOX], LIMITS, host=True)
    assert _float64_recheck(gradient_result, case, [BOX], LIMITS) == ""
    big = Obstacle("box", min=(9.0, 16.0), max=(21.0, 28.0))
    assert "clearance" in _float64_recheck(gradient_result, case, [big], LIMITS)
    tight = AvoidanceLimits(max_curvature=0.5 * gradient_result.max_curvature)
    assert "kappa" in _float64_recheck(gradient_result, case, [BOX], tight)
    bent = replan_case(
        FlightState(np.asarray(START.position), np.asarray(START.direction), [0.1]),
        GOAL,
        [BOX],
        LIMITS,
        host=True,
    )
    assert "G2" in _float64_recheck(gradient_result, bent, [BOX], LIMITS)


def test_3d_figure_draws_each_obstacle_band_where_the_path_crosses_it(tmp_path):
    # a straight 3D leg at 10 m along y over a pop-up cube whose footprint spans
    # y in [17, 23]: the altitude panel's band covers distances 17..23 and the
    # cube's heights 7..13; a known sphere of radius 2 centred at (0, 30, 12):
    # distances 28..32, heights 10..14 (the figure is independent of the
    # replanner)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from phjax import spatial_hermite
    from phjax.avoidance import FlightResult
    from phjax.avoidance._plots import _altitude_profiles, save_figures
    from phjax.avoidance._simulate import _stack_segments

    leg = spatial_hermite(jnp.array([0.0, 0.0, 10.0]), jnp.array([0.0, 40.0, 0.0]),
                          jnp.array([0.0, 40.0, 10.0]), jnp.array([0.0, 40.0, 0.0]))
    path = _stack_segments([leg])
    res = FlightResult(names=("UAV1",), flown=(path,), events=(), replans=(),
                       joins=(), arrival_times=np.array([20.0]), arrival_spread=0.0,
                       min_clearance=np.array([3.0]), feasible=True)
    sc = builtin_scenario("avoid-3d")
    pop = parse_popups(sc.sections["popups"], 3)
    fig, ax = plt.subplots()
    ball = Obstacle("sphere", center=(0.0, 30.0, 12.0), radius=2.0)
    _altitude_profiles(ax, res, pop, [ball], jnp.linspace(0.0, 1.0, 2001))
    band, disc = ax.collections
    for art, (a, b), (lo, hi) in ((band, (17.0, 23.0), (7.0, 13.0)),
                                  (disc, (28.0, 32.0), (10.0, 14.0))):
        (x0, y0), (x1, y1) = art.get_paths()[0].get_extents().get_points()
        assert abs(x0 - a) < 0.05 and abs(x1 - b) < 0.05
        assert (y0, y1) == (lo, hi)
    plt.close(fig)
    save_figures(sc, res, str(tmp_path))
    assert (tmp_path / "paths.png").stat().st_size > 10_000


def test_animation_flies_each_vehicle_at_its_airspeed_and_retimings(tmp_path):
    # two straight legs along y in two uneven segments (10 m, then 30 m): at
    # 2 m/s, UAV1 re-timed to 1 m/s at t = 5 s is at y = 10 + (t - 5) until it
    # arrives at t = 35 s, UAV2 at y = 2 t until t = 20 s; both then stay at
    # the goal (closed forms, whatever the segments' parametrisation)
    from PIL import Image

    from phjax import spatial_hermite
    from phjax.avoidance import FlightResult
    from phjax.avoidance._plots import save_figures, timed_positions
    from phjax.avoidance._simulate import _stack_segments

    def leg(x, z):
        pts = [jnp.array([x, y, z]) for y in (0.0, 10.0, 40.0)]
        return _stack_segments([spatial_hermite(a, b - a, b, b - a)
                                for a, b in zip(pts[:-1], pts[1:], strict=True)])

    sc = builtin_scenario("avoid-3d")
    res = FlightResult(
        names=("UAV1", "UAV2"), flown=(leg(0.0, 10.0), leg(16.0, 12.0)), events=(),
        replans=(), joins=(), arrival_times=np.array([35.0, 20.0]),
        arrival_spread=15.0, min_clearance=np.array([3.0, 3.0]), feasible=True,
        retimings=({"time_s": 5.0, "vehicle": "UAV1", "speed_from": 2.0,
                    "speed_to": 1.0, "arrival_s": 35.0},))
    t = np.array([0.0, 2.5, 5.0, 12.0, 34.0, 35.0, 50.0])
    pos = timed_positions(sc, res, t)
    y1 = np.where(t <= 5.0, 2.0 * t, np.minimum(10.0 + (t - 5.0), 40.0))
    np.testing.assert_allclose(pos[0], np.stack([0 * t, y1, 0 * t + 10.0], 1),
                               atol=1e-9)
    np.testing.assert_allclose(pos[1, :, 1], np.minimum(2.0 * t, 40.0), atol=1e-9)
    save_figures(sc, res, str(tmp_path), gif=True)
    with Image.open(tmp_path / "flight.gif") as gif:
        assert gif.n_frames == 60


def _dense_check_3d(r, start, goal, box, limits, n=4001):
    """Independent NumPy check of a 3D replan from its control points: ends and
    tangents, the start's curvature vector and the G² joins, |κ|, the torsion
    where the vehicle banks (|τ| min(1, |κ|/κmax)), the climb angle and the
    3D clearance from the box."""
    cp = np.asarray(r.curves.control_points)[np.asarray(r.segment_mask)]
    t = np.linspace(0.0, 1.0, n)
    lo, hi = np.asarray(box.min), np.asarray(box.max)
    kvec_ends = []
    for c in cp:
        p, d1, d2, d3 = (bezier_derivs(c, t, k) for k in range(4))
        cr = np.cross(d1, d2)
        sp, crn = np.linalg.norm(d1, axis=1), np.linalg.norm(cr, axis=1)
        kappa = crn / sp**3
        tau = np.einsum("ij,ij->i", cr, d3) / crn**2
        kvec = np.cross(cr, d1) / sp[:, None] ** 4  # κ N = (r' x r'') x r' / |r'|^4
        kvec_ends.append((kvec[0], kvec[-1]))
        assert kappa.max() <= limits.max_curvature * (1 + 1e-9)
        banked = np.abs(tau) * np.minimum(1.0, kappa / limits.max_curvature)
        assert banked.max() <= limits.max_torsion * (1 + 1e-9)
        climb = np.degrees(np.arcsin(np.abs(d1[:, 2]) / sp))
        assert climb.max() <= limits.max_climb_deg + 1e-7
        gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        assert np.linalg.norm(gap, axis=1).min() >= limits.safety_radius - 1e-9
    np.testing.assert_allclose(kvec_ends[0][0], start.curvature, atol=1e-6)
    for (_, k_end), (k_start, _) in zip(kvec_ends[:-1], kvec_ends[1:], strict=False):
        np.testing.assert_allclose(k_end, k_start, atol=1e-6 * limits.max_curvature)
    np.testing.assert_allclose(cp[0][0], start.position, atol=1e-9)
    np.testing.assert_allclose(cp[-1][-1], goal.position, atol=1e-9)
    u0 = bezier_derivs(cp[0], t[:1], 1)[0]
    u1 = bezier_derivs(cp[-1], t[-1:], 1)[0]
    np.testing.assert_allclose(u0 / np.linalg.norm(u0), start.direction, atol=1e-9)
    np.testing.assert_allclose(u1 / np.linalg.norm(u1), goal.direction, atol=1e-9)
    return cp


@pytest.mark.xdist_group("avoidance-3d")  # its own compile: either worker
def test_3d_replans_keep_climb_torsion_and_clearance():
    # (a) a level leg with a cube dead ahead; (b) a climbing leg (goal 8 m
    # higher) under a 15° climb limit, the cube on the climb line, from a
    # vehicle already turning (curvature vector 0.05 1/m towards +x); both
    # certified and checked densely; the certificate's banked torsion is
    # the same measure on the same samples
    from phjax.avoidance._kernels import banked_torsion

    cases = [
        (
            FlightState.from_pose(Pose.from_heading((0.0, 0.0, 10.0), 90.0)),
            Pose.from_heading((0.0, 40.0, 10.0), 90.0),
            Obstacle("box", min=(-3.0, 17.0, 7.0), max=(3.0, 23.0, 13.0)),
            AvoidanceLimits(max_curvature=1 / 3, safety_radius=1.0, max_torsion=1.0),
        ),
        (
            FlightState.from_pose(
                Pose.from_heading((0.0, 0.0, 10.0), 90.0), [0.05, 0.0, 0.0]
            ),
            Pose.from_heading((0.0, 40.0, 18.0), 90.0),
            Obstacle("box", min=(-3.0, 17.0, 11.0), max=(3.0, 23.0, 17.0)),
            AvoidanceLimits(
                max_curvature=0.25, safety_radius=1.0, max_torsion=0.5,
                max_climb_deg=15.0,
            ),
        ),
    ]
    for state, goal, box, lim in cases:
        r = replan_avoidance(state, goal, [box], lim)
        assert r.feasible, r.reason
        cp = _dense_check_3d(r, state, goal, box, lim)
        chord = np.linalg.norm(np.asarray(goal.position) - state.position)
        assert chord < r.length <= 1.15 * chord
        t = jnp.linspace(0.0, 1.0, 2001)
        mine = np.asarray(banked_torsion(r.curves, lim.max_curvature, t))
        mine = mine[np.asarray(r.segment_mask)]
        assert lim.max_torsion - mine.max() == pytest.approx(
            r.margins["torsion"], abs=1e-3 * lim.max_torsion
        )
        assert cp.shape[0] >= 2  # the inserted pose splits the leg


def test_flight_capacity_and_prior_descriptions_are_checked_before_solving():
    # every known obstacle and pop-up description must fit the replans'
    # capacity (none is ever left out); prior descriptions name a pop-up and
    # hold a box of the scenario's dimension
    sc = builtin_scenario("avoid-table-6-1")  # 0 known obstacles, 1 pop-up
    with pytest.raises(ValueError, match=r"hold the 0 known obstacles and the 1 "
                       r"pop-ups' descriptions \(1\), got 0"):
        simulate_flight(sc, initial="hermite", obstacle_capacity=0)
    with pytest.raises(ValueError, match=r"pop-up indices in \[0, 1\), got 3"):
        simulate_flight(sc, initial="hermite", descriptions={3: ([0, 0], [1, 1])})
    for bad in (([0, 0, 0], [1, 1, 1]), ([2, 0], [1, 1]), 5):
        with pytest.raises(ValueError, match=r"`descriptions\[0\]` must be \(lo, hi\) "
                           "of 2 numbers"):
            simulate_flight(sc, initial="hermite", descriptions={0: bad})


def test_perception_runs_until_arrival_and_a_cap_is_reported(flight):
    """By default every acquisition is simulated until the last vehicle
    arrives (a fixed cap of 12 detection instants used to end perception
    silently: a four-vehicle flight with noisy cameras never saw its third
    pop-up); a cap set by the user is reported by an event."""
    assert not any(e["kind"] == "perception-stopped" for e in flight.events)
    capped = simulate_flight(builtin_scenario("avoid-table-6-1"), initial="hermite",
                             max_events=1)
    seen = sorted({e["time_s"] for e in capped.events if e["kind"] == "detected"})
    stops = [e for e in capped.events if e["kind"] == "perception-stopped"]
    assert len(seen) == 1 and len(stops) == 1
    assert stops[0]["time_s"] == seen[0] and "max_events=1" in stops[0]["reason"]
    with pytest.raises(ValueError, match="max_events"):
        simulate_flight(builtin_scenario("avoid-table-6-1"), initial="hermite",
                        max_events=0)


def test_separation_bound_holds_between_samples_and_is_second_order():
    """The replan certificate's separation bound (per interval between the
    others' sample times) against dense NumPy distances: a vehicle on a
    straight line passes another that turns on a circle at its curvature
    bound and stops at its goal inside an interval. The bound never exceeds
    the true minimum over an interval; with the others' speeds and
    curvature bounds it is within the second-order allowance of it, and
    without them it is the first-order bound."""
    from phjax.avoidance._kernels import separation_lower_bound
    from phjax.avoidance._problem import replan_case

    V, Vj, kj, k_own = 12.0, 10.0, 0.2, 0.2
    T, horizon, t_stop = 33, 8.0, 5.1  # t_stop inside the interval [5.0, 5.25]
    tt = np.linspace(0.0, horizon, T)

    def own(t):
        return np.stack([V * t, np.full_like(t, -6.0)], -1)

    def other(t):
        s = Vj * np.minimum(t, t_stop)  # arc length, held after t_stop
        a = kj * s
        return np.stack([20.0 + np.sin(a) / kj, (1.0 - np.cos(a)) / kj], -1)

    lim = AvoidanceLimits(max_curvature=k_own, speed=V)
    start = Pose.from_heading((0.0, -6.0), 0.0)
    goal = Pose.from_heading((V * horizon, -6.0), 0.0)
    dense = np.linspace(0.0, 1.0, 401)[:, None]
    t_in = tt[:-1] + dense * np.diff(tt)  # (401, T - 1)
    true_min = np.min(np.linalg.norm(own(t_in) - other(t_in), axis=-1), axis=0)
    first = None
    for known in (False, True):
        kw = dict(others_speed=[Vj], others_max_curvature=[kj]) if known else {}
        case = replan_case(start, goal, [], lim, others=other(tt)[None], times=tt,
                           dtype=np.float64, **kw)
        bound = np.asarray(separation_lower_bound(jnp.asarray(own(tt)), case))[0]
        assert np.all(bound <= true_min + 1e-9), np.max(bound - true_min)
        h = tt[1] - tt[0]
        if not known:
            first = bound
            assert np.max(true_min - bound) > 1.0  # (V + Vj) h / 2 = 2.75 m
        else:
            allowance = (V**2 * k_own + Vj**2 * kj) * h**2 / 8.0
            moving = tt[1:] <= t_stop
            gap = true_min - bound
            # the chord's distance is itself within the allowance of the truth;
            # 0.03 m: the circle's chord falls short of its arc by 0.026 m
            assert np.all(gap[moving] <= 2 * allowance + 0.03), gap[moving].max()
            d = np.linalg.norm(own(tt) - other(tt), axis=-1)
            lipschitz = 0.5 * (d[1:] + d[:-1]) - 0.5 * (V + Vj) * h
            assert np.all(bound >= lipschitz - 1e-12)
            assert np.median(gap) < 0.4 * np.median(true_min - first)  # 0.31


def test_a_popup_counts_from_when_it_appears_in_the_flight_clearance():
    """A vehicle flies y = 0 at 10 m/s through the spot x = 30 of a pop-up
    (circle r 2 at (30, 0)): appearing at 2 s it is a breach (-2 m); at 4 s
    only x >= 40 counts (8 m, closed form); re-timed to 20 m/s at 1 s it is
    at x = 70 at 4 s (38 m); appearing after the arrival it never counts."""
    import types

    import phjax
    from phjax.avoidance import Popup
    from phjax.avoidance._simulate import _popup_clearance

    cp = np.linspace([0.0, 0.0], [100.0, 0.0], 6)[None]
    path = phjax.PHQuintic(jnp.asarray(cp),
                           jnp.asarray(phjax.preimage_from_control_points(cp)))
    scen = types.SimpleNamespace(vehicles=(types.SimpleNamespace(speed=10.0),))
    circle = Obstacle("circle", center=(30.0, 0.0), radius=2.0)

    def clear(at, retimings=(), arrival=10.0):
        res = types.SimpleNamespace(names=("A",), flown=(path,), retimings=retimings)
        return _popup_clearance(scen, res, 0, Popup(circle, at), arrival)

    # dense samples: within their spacing (5 cm) of the closed form
    assert clear(0.0) == pytest.approx(-2.0, abs=0.05)
    assert clear(2.0) == pytest.approx(-2.0, abs=0.05)
    assert clear(4.0) == pytest.approx(8.0, abs=1e-9)
    fast = ({"vehicle": "A", "time_s": 1.0, "speed_from": 10.0, "speed_to": 20.0},)
    assert clear(4.0, fast, arrival=5.5) == pytest.approx(38.0, abs=1e-9)
    assert clear(11.0) == float("inf")
