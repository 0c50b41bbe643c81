"""Scenario files: validation messages, round trips, array form, stacking, motion."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phjax.planning._problem import OBSTACLE_BALL, OBSTACLE_BOX
from phjax.planning._scenario import (
    Obstacle,
    Pose,
    Scenario,
    ScenarioError,
    ScenarioOptions,
    builtin_scenario,
    list_builtin_scenarios,
    load_scenario,
    stack_problems,
)

BASE_TOML = """
name = "base"
dimension = 2
[defaults]
max_curvature = 0.3333
max_torsion = 0.3333
safety_radius = 1.0
speed = 15.0
[[vehicles]]
name = "UAV1"
start = { position = [8.0, 6.0], heading_deg = 130.0 }
goal = { position = [22.0, 40.0], heading_deg = 24.0 }
[[vehicles]]
name = "UAV2"
start = { position = [14.0, 6.0], heading_deg = 124.0 }
goal = { position = [17.0, 40.0], heading_deg = 120.0 }
speed = 12.0
[[obstacles]]
kind = "box"
min = [5.0, 20.0]
max = [8.5, 22.0]
[[obstacles]]
kind = "circle"
center = [15.0, 30.0]
radius = 1.5
[options]
equal_length = true
"""

BASE_3D = """
name = "base3"
dimension = 3
[defaults]
max_curvature = 0.25
max_torsion = 0.5
safety_radius = 1.0
speed = 15.0
[[vehicles]]
name = "A"
start = { position = [0.0, 0.0, 0.0], direction = [0.9, -5.0, 2.0] }
goal = { position = [51.0, 18.0, 50.0], heading_deg = 30.0, climb_deg = 10.0 }
[[vehicles]]
name = "B"
start = { position = [4.0, 7.0, 5.0], heading_deg = 45.0 }
goal = { position = [61.0, 18.0, 51.0], direction = [2.0, 14.0, 4.0] }
[[obstacles]]
kind = "sphere"
center = [9.8, -1.5, 13.3]
radius = 0.5
[[obstacles]]
kind = "box"
min = [20.0, 20.0, 0.0]
max = [25.0, 30.0, 10.0]
"""


def base(text=BASE_TOML):
    return tomllib.loads(text)


def expect_error(data, message, source="s.toml"):
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(data, source=source)
    got = str(info.value)
    assert "\n" not in got
    assert got == message


# ----------------------------------------------------------------- loading


def test_base_parses_with_defaults_and_overrides():
    s = Scenario.from_dict(base())
    assert s.dimension == 2 and s.vehicle_names == ("UAV1", "UAV2")
    v1, v2 = s.vehicles
    assert v1.speed == 15.0 and v2.speed == 12.0
    assert v1.max_curvature == 0.3333 and v1.safety_radius == 1.0
    h = math.radians(130.0)
    np.testing.assert_allclose(v1.start.direction, [math.cos(h), math.sin(h)], rtol=0)
    assert s.obstacles[0] == Obstacle("box", min=(5.0, 20.0), max=(8.5, 22.0))
    assert s.obstacles[1] == Obstacle("circle", center=(15.0, 30.0), radius=1.5)
    assert s.options == ScenarioOptions(equal_length=True)


def test_3d_poses_from_heading_climb_and_direction():
    s = Scenario.from_dict(base(BASE_3D))
    a, b = s.vehicles
    d = np.array([0.9, -5.0, 2.0])
    np.testing.assert_allclose(a.start.direction, d / np.linalg.norm(d), rtol=1e-15)
    h, c = math.radians(30.0), math.radians(10.0)
    want = [math.cos(c) * math.cos(h), math.cos(c) * math.sin(h), math.sin(c)]
    np.testing.assert_allclose(a.goal.direction, want, rtol=1e-15)
    # climb defaults to level flight
    np.testing.assert_allclose(b.start.direction, [0.5**0.5, 0.5**0.5, 0.0], atol=1e-15)
    assert math.isclose(a.goal.heading_deg, 30.0) and math.isclose(
        a.goal.climb_deg, 10.0
    )


def test_builtin_thesis_scenarios_hold_the_thesis_tables():
    assert {"thesis-2d", "thesis-3d"} <= set(list_builtin_scenarios())
    s2 = load_scenario("thesis-2d")
    assert s2 == builtin_scenario("thesis_2d")
    starts = [v.start.position for v in s2.vehicles]
    goals = [v.goal.position for v in s2.vehicles]
    assert starts == [(8.0, 6.0), (14.0, 6.0), (18.0, 6.0)]
    assert goals == [(22.0, 40.0), (17.0, 40.0), (26.0, 40.0)]
    for v, h0, h1 in zip(s2.vehicles, (130, 124, 3), (24, 120, 113), strict=True):
        assert math.isclose(v.start.heading_deg, h0) and math.isclose(
            v.goal.heading_deg, h1
        )
        assert math.isclose(v.max_curvature, 1 / 3) and v.safety_radius == 1.0
    boxes = [(o.min, o.max) for o in s2.obstacles]
    assert boxes == [
        ((5.0, 20.0), (8.5, 22.0)),
        ((12.5, 13.0), (17.0, 15.0)),
        ((24.0, 11.0), (27.0, 13.0)),
    ]
    assert s2.options.equal_length

    s3 = load_scenario("thesis-3d")
    d = np.array([3.0, 10.0, 3.0])
    np.testing.assert_allclose(s3.vehicles[2].goal.direction, d / np.linalg.norm(d))
    assert s3.vehicles[1].start.position == (4.0, 7.0, 5.0)
    assert [o.center for o in s3.obstacles] == [
        (9.8, -1.5, 13.3),
        (15.0, 2.5, 15.2),
        (27.3, 3.75, 13.89),
    ]
    assert all(o.radius == 0.5 for o in s3.obstacles)
    for v in s3.vehicles:
        assert math.isclose(v.max_torsion, 1 / 3)


@pytest.mark.parametrize("name", list_builtin_scenarios())
def test_every_builtin_loads_and_round_trips(name):
    s = builtin_scenario(name)
    assert Scenario.from_dict(s.to_dict()) == s
    assert Scenario.from_dict(tomllib.loads(s.to_toml())) == s


def test_round_trip_toml_and_json_files(tmp_path):
    s = Scenario.from_dict(base(BASE_3D))
    (tmp_path / "a.toml").write_text(s.to_toml())
    (tmp_path / "a.json").write_text(s.to_json())
    assert load_scenario(tmp_path / "a.toml") == s
    assert load_scenario(str(tmp_path / "a.json")) == s
    # the original JSON structure (heading_deg etc.) is accepted as well
    (tmp_path / "b.json").write_text(json.dumps(base()))
    assert load_scenario(tmp_path / "b.json") == Scenario.from_dict(base())


def test_two_d_torsion_is_unbounded_unless_given():
    d = base()
    del d["defaults"]["max_torsion"]
    s = Scenario.from_dict(d)
    assert all(math.isinf(v.max_torsion) for v in s.vehicles)
    assert Scenario.from_dict(s.to_dict()) == s


# ------------------------------------------------------------- validation


def mutate(fn, text=BASE_TOML):
    d = base(text)
    fn(d)
    return d


CASES = [
    (
        lambda d: d.update(bogus=1),
        "bogus: unknown key (allowed: name, dimension, defaults, vehicles, "
        "obstacles, options, cameras, popups, target, tracking, mission)",
    ),
    (lambda d: d.update(cameras=3), "cameras: expected a table, got int 3"),
    (
        lambda d: d["vehicles"][0]["goal"].update(position=[1.0, 1e200]),
        "vehicles[0].goal.position[1]: must lie in [-1e+07, 1e+07], got 1e+200",
    ),
    (
        lambda d: d["defaults"].update(max_curvature=1e-300),
        "defaults.max_curvature: must lie in [1e-06, 1000], got 1e-300",
    ),
    (
        lambda d: d["defaults"].update(speed=1e9),
        "defaults.speed: must lie in [0.01, 10000], got 1000000000.0",
    ),
    (
        lambda d: d.update(cameras={"fov": 60}),
        "cameras.fov: unknown key (allowed: width, height, fov_deg, focal_px, "
        "tilt_deg, range_m, z_min, interval_s, pixel_noise, gps_noise, frame)",
    ),
    (
        lambda d: d.update(cameras={"fov_deg": 200}),
        "cameras.fov_deg: must lie in (0, 180), got 200.0",
    ),
    (
        lambda d: d.update(cameras={"pixel_noise": -1}),
        "cameras.pixel_noise: must be >= 0, got -1",
    ),
    (
        lambda d: d.update(popups={"kind": "circle"}),
        "popups: expected an array of tables, got a table",
    ),
    (lambda d: d.pop("name"), "name: missing required key"),
    (lambda d: d.pop("vehicles"), "vehicles: missing required key"),
    (lambda d: d.update(name=""), "name: must be a non-empty string"),
    (lambda d: d.update(name=3), "name: expected a string, got int 3"),
    (lambda d: d.update(dimension=4), "dimension: expected 2 or 3, got int 4"),
    (lambda d: d.update(dimension=2.0), "dimension: expected 2 or 3, got float 2.0"),
    (lambda d: d.update(dimension=True), "dimension: expected 2 or 3, got bool True"),
    (
        lambda d: d["defaults"].update(turn_rate=1.0),
        "defaults.turn_rate: unknown key (allowed: max_curvature, max_torsion, "
        "safety_radius, speed)",
    ),
    (
        lambda d: d["defaults"].update(max_curvature=-1),
        "defaults.max_curvature: must be positive, got -1",
    ),
    (
        lambda d: d["defaults"].update(safety_radius=0.0),
        "defaults.safety_radius: must be positive, got 0.0",
    ),
    (
        lambda d: d["defaults"].update(speed=float("nan")),
        "defaults.speed: must be finite, got nan",
    ),
    (
        lambda d: d["defaults"].update(speed=float("inf")),
        "defaults.speed: must be finite, got inf",
    ),
    (
        lambda d: d["defaults"].update(speed="fast"),
        "defaults.speed: expected a number, got str 'fast'",
    ),
    (
        lambda d: d["defaults"].update(speed=True),
        "defaults.speed: expected a number, got bool True",
    ),
    (
        lambda d: d["defaults"].pop("speed"),
        "vehicles[0].speed: missing (set it in the vehicle or in [defaults])",
    ),
    (
        lambda d: d.update(defaults=[1]),
        "defaults: expected a table, got an array of length 1",
    ),
    (lambda d: d.update(vehicles=[]), "vehicles: must list at least one vehicle"),
    (
        lambda d: d.update(vehicles={"a": 1}),
        "vehicles: expected an array of tables, got a table",
    ),
    (lambda d: d["vehicles"].append(5), "vehicles[2]: expected a table, got int 5"),
    (
        lambda d: d["vehicles"][1].update(color="red"),
        "vehicles[1].color: unknown key (allowed: name, start, goal, max_curvature, "
        "max_torsion, safety_radius, speed)",
    ),
    (lambda d: d["vehicles"][1].pop("goal"), "vehicles[1].goal: missing required key"),
    (
        lambda d: d["vehicles"][1].update(name="UAV1"),
        "vehicles[1].name: duplicate vehicle name 'UAV1' (also vehicles[0])",
    ),
    (
        lambda d: d["vehicles"][1].update(max_curvature=-0.5),
        "vehicles[1].max_curvature: must be positive, got -0.5",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(heading_deg="north"),
        "vehicles[1].start.heading_deg: expected a number, got str 'north'",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(heading_deg=float("nan")),
        "vehicles[1].start.heading_deg: must be finite, got nan",
    ),
    (
        lambda d: d["vehicles"][1]["start"].pop("heading_deg"),
        "vehicles[1].start.heading_deg: missing required key (or give direction)",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(direction=[1.0, 0.0]),
        "vehicles[1].start.direction: give either heading_deg or direction, not both",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(heading=1.0),
        "vehicles[1].start.heading: unknown key (allowed: position, heading_deg, "
        "climb_deg, direction)",
    ),
    (
        lambda d: d["vehicles"][1]["start"].pop("position"),
        "vehicles[1].start.position: missing required key",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(position=[1.0, 2.0, 3.0]),
        "vehicles[1].start.position: expected 2 numbers for a 2D scenario, got 3",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(position="here"),
        "vehicles[1].start.position: expected an array of 2 numbers, got str 'here'",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(position=[1.0, None]),
        "vehicles[1].start.position[1]: expected a number, got NoneType",
    ),
    (
        lambda d: d["vehicles"][1]["goal"].update(climb_deg=3.0),
        "vehicles[1].goal.climb_deg: only allowed in 3D scenarios (dimension = 3)",
    ),
    (
        lambda d: d["vehicles"][1].update(start=[0, 0]),
        "vehicles[1].start: expected a table, got an array of length 2",
    ),
    (
        lambda d: d["vehicles"][1]["goal"].update(position=[14.0, 6.0]),
        "vehicles[1].goal.position: coincides with the start position",
    ),
    (
        lambda d: d["vehicles"][0]["start"].update(position=[6.0, 21.0]),
        "vehicles[0].start.position: [6.0, 21.0] is inside obstacles[0] (box)",
    ),
    (
        lambda d: d["vehicles"][0]["start"].update(position=[6.0, 19.5]),
        "vehicles[0].start.position: [6.0, 19.5] is 0.5 m from obstacles[0] (box), "
        "less than the safety radius 1 m",
    ),
    (
        lambda d: d["vehicles"][1]["goal"].update(position=[15.0, 31.0]),
        "vehicles[1].goal.position: [15.0, 31.0] is inside obstacles[1] (circle)",
    ),
    (
        lambda d: d["vehicles"][1]["goal"].update(position=[15.0, 32.0]),
        "vehicles[1].goal.position: [15.0, 32.0] is 0.5 m from obstacles[1] (circle), "
        "less than the safety radius 1 m",
    ),
    (
        lambda d: d["vehicles"][1]["start"].update(position=[9.0, 6.5]),
        "vehicles[1].start.position: 1.11803 m from the start of vehicles[0] "
        "('UAV1'), less than Rs_0 + Rs_1 = 2 m",
    ),
    (
        lambda d: d["vehicles"][1]["goal"].update(position=[22.0, 41.5]),
        "vehicles[1].goal.position: 1.5 m from the goal of vehicles[0] ('UAV1'), "
        "less than Rs_0 + Rs_1 = 2 m",
    ),
    (
        lambda d: d["obstacles"][0].update(max=[4.0, 23.0]),
        "obstacles[0].max[0]: must be greater than min[0] = 5.0, got 4.0",
    ),
    (
        lambda d: d["obstacles"][0].update(max=[9.0, 20.0]),
        "obstacles[0].max[1]: must be greater than min[1] = 20.0, got 20.0",
    ),
    (
        lambda d: d["obstacles"][0].pop("kind"),
        "obstacles[0].kind: missing required key",
    ),
    (
        lambda d: d["obstacles"][0].update(kind="cone"),
        "obstacles[0].kind: expected 'circle' or 'box', got str 'cone'",
    ),
    (
        lambda d: d["obstacles"][1].update(kind="sphere"),
        "obstacles[1].kind: 'sphere' is not a 2D obstacle; use 'circle' in 2D",
    ),
    (
        lambda d: d["obstacles"][1].update(radius=0),
        "obstacles[1].radius: must be positive, got 0",
    ),
    (
        lambda d: d["obstacles"][1].update(center=[1.0]),
        "obstacles[1].center: expected 2 numbers for a 2D scenario, got 1",
    ),
    (
        lambda d: d["obstacles"][1].update(min=[1.0, 1.0]),
        "obstacles[1].min: unknown key (allowed: kind, center, radius)",
    ),
    (lambda d: d["obstacles"][0].pop("max"), "obstacles[0].max: missing required key"),
    (
        lambda d: d.update(obstacles={}),
        "obstacles: expected an array of tables, got a table",
    ),
    (
        lambda d: d["options"].update(equal_length="yes"),
        "options.equal_length: expected true or false, got str 'yes'",
    ),
    (
        lambda d: d["options"].update(enclosing_ball=1),
        "options.enclosing_ball: expected true or false, got int 1",
    ),
    (
        lambda d: d["options"].update(max_segments=0),
        "options.max_segments: must be at least 1, got 0",
    ),
    (
        lambda d: d["options"].update(seed=1.5),
        "options.seed: expected an integer, got float 1.5",
    ),
    (
        lambda d: d["options"].update(seed=2**31),
        "options.seed: must be at most 2147483647, got 2147483648",
    ),
    (
        lambda d: d["options"].update(seed=-1),
        "options.seed: must be at least 0, got -1",
    ),
    (
        lambda d: d["options"].update(speedup=True),
        "options.speedup: unknown key (allowed: equal_length, enclosing_ball, "
        "max_segments, seed)",
    ),
    (
        # with the enclosing-ball option the start must clear the ball, too
        lambda d: (
            d["options"].update(enclosing_ball=True),
            d["vehicles"][0]["start"].update(position=[6.75, 19.0]),
        ),
        "vehicles[0].start.position: [6.75, 19.0] is inside obstacles[0] "
        "(box, as its enclosing circle)",
    ),
]


@pytest.mark.parametrize(
    ("fn", "message"),
    CASES,
    ids=[m.split(":")[0] + f"-{i}" for i, (_, m) in enumerate(CASES)],
)
def test_validation_message(fn, message):
    expect_error(mutate(fn), f"s.toml: {message}")


CASES_3D = [
    (
        lambda d: d["vehicles"][0]["goal"].update(climb_deg=90.0),
        "vehicles[0].goal.climb_deg: must lie in (-90, 90), got 90.0",
    ),
    (
        lambda d: d["vehicles"][0]["start"].update(climb_deg=10.0),
        "vehicles[0].start.climb_deg: not allowed with direction",
    ),
    (
        lambda d: d["vehicles"][0]["start"].update(direction=[0.0, 0.0, 0.0]),
        "vehicles[0].start.direction: must be a non-zero vector",
    ),
    (
        lambda d: d["vehicles"][0]["start"].update(direction=[1.0, 0.0]),
        "vehicles[0].start.direction: expected 3 numbers for a 3D scenario, got 2",
    ),
    (
        lambda d: d["obstacles"][0].update(kind="circle"),
        "obstacles[0].kind: 'circle' is not a 3D obstacle; use 'sphere' in 3D",
    ),
    (
        lambda d: d["defaults"].pop("max_torsion"),
        "vehicles[0].max_torsion: missing (set it in the vehicle or in [defaults])",
    ),
    (
        lambda d: d["vehicles"][1]["goal"].update(position=[22.0, 25.0, 5.0]),
        "vehicles[1].goal.position: [22.0, 25.0, 5.0] is inside obstacles[1] (box)",
    ),
]


@pytest.mark.parametrize(
    ("fn", "message"),
    CASES_3D,
    ids=[m.split(":")[0] + f"-{i}" for i, (_, m) in enumerate(CASES_3D)],
)
def test_validation_message_3d(fn, message):
    expect_error(mutate(fn, BASE_3D), f"s.toml: {message}")


def test_top_level_not_a_table():
    expect_error([1, 2], "s.toml: expected a table, got an array of length 2")


def test_file_level_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ndimension = \n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    msg = str(info.value)
    assert msg.startswith(f"{bad}: invalid TOML: ") and "\n" not in msg

    badj = tmp_path / "bad.json"
    badj.write_text('{"name": "x", ')
    with pytest.raises(ScenarioError, match=r"bad\.json: invalid JSON: "):
        load_scenario(badj)

    missing = tmp_path / "missing.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(missing)
    assert str(info.value) == f"{missing}: cannot read file: No such file or directory"

    with pytest.raises(ScenarioError) as info:
        builtin_scenario("nope")
    assert str(info.value).startswith("nope: unknown built-in scenario (available: ")

    # the field path names the file it came from
    good = tmp_path / "v.toml"
    good.write_text(BASE_TOML.replace("heading_deg = 24.0", 'heading_deg = "24"'))
    with pytest.raises(ScenarioError) as info:
        load_scenario(good)
    assert str(info.value) == (
        f"{good}: vehicles[0].goal.heading_deg: expected a number, got str '24'"
    )


def test_scenario_error_is_value_error():
    assert issubclass(ScenarioError, ValueError)
    e = ScenarioError("f", "a.b", "bad\nthing")
    assert str(e) == "f: a.b: bad thing" and e.field == "a.b"


# ------------------------------------------------------------------ arrays


def test_to_problem_values_padding_and_masks():
    s = Scenario.from_dict(base())
    p = s.to_problem(agent_capacity=4, obstacle_capacity=5)
    assert p.start.shape == (4, 2) and p.obstacle_center.shape == (5, 2)
    assert p.dim == 2 and p.num_agents == 4 and p.num_obstacles == 5
    np.testing.assert_array_equal(p.agent_mask, [True, True, False, False])
    np.testing.assert_array_equal(p.obstacle_mask, [True, True, False, False, False])
    np.testing.assert_array_equal(p.start[:2], [[8.0, 6.0], [14.0, 6.0]])
    np.testing.assert_array_equal(p.goal[:2], [[22.0, 40.0], [17.0, 40.0]])
    np.testing.assert_allclose(np.linalg.norm(p.start_direction, axis=-1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(p.goal_direction, axis=-1), 1.0)
    np.testing.assert_array_equal(p.speed[:2], [15.0, 12.0])
    assert np.all(np.isinf(p.max_torsion))  # 2D: unbounded, ignored
    # padding is a finite, non-degenerate straight segment
    np.testing.assert_array_equal(p.start[2:], 0.0)
    np.testing.assert_array_equal(p.goal[2:], [[1.0, 0.0], [1.0, 0.0]])
    assert np.all(np.isfinite(p.max_curvature)) and np.all(p.safety_radius > 0)
    np.testing.assert_array_equal(p.obstacle_kind[:2], [OBSTACLE_BOX, OBSTACLE_BALL])
    np.testing.assert_array_equal(p.obstacle_lo[0], [5.0, 20.0])
    np.testing.assert_array_equal(p.obstacle_hi[0], [8.5, 22.0])
    np.testing.assert_array_equal(p.obstacle_center[0], [6.75, 21.0])
    assert p.obstacle_radius[0] == 0.0
    np.testing.assert_array_equal(p.obstacle_center[1], [15.0, 30.0])
    assert p.obstacle_radius[1] == 1.5
    np.testing.assert_array_equal(p.obstacle_lo[1], [13.5, 28.5])
    np.testing.assert_array_equal(p.obstacle_hi[1], [16.5, 31.5])
    assert p.obstacle_kind.dtype == np.int32 and p.agent_mask.dtype == bool
    assert bool(p.equal_length) and p.equal_length.shape == ()
    assert p.start.dtype == np.float64


def test_to_problem_default_capacities_dtype_and_errors():
    d = base()
    d.pop("obstacles")
    s = Scenario.from_dict(d)
    p = s.to_problem(dtype=np.float32)
    assert p.num_agents == 2 and p.num_obstacles == 1  # never an empty obstacle axis
    assert not bool(p.obstacle_mask.any())
    leaves = jax.tree_util.tree_leaves(p)
    assert all(x.dtype == np.float32 for x in leaves if x.dtype.kind == "f")
    with pytest.raises(ValueError, match="`agent_capacity` must be at least"):
        s.to_problem(agent_capacity=1)
    with pytest.raises(ValueError, match="`obstacle_capacity` must be at least"):
        Scenario.from_dict(base()).to_problem(obstacle_capacity=1)


def test_enclosing_ball_option():
    d = base()
    d["options"]["enclosing_ball"] = True
    p = Scenario.from_dict(d).to_problem()
    np.testing.assert_array_equal(p.obstacle_kind, [OBSTACLE_BALL, OBSTACLE_BALL])
    np.testing.assert_allclose(p.obstacle_center[0], [6.75, 21.0])
    np.testing.assert_allclose(p.obstacle_radius[0], math.hypot(3.5, 2.0) / 2)


def test_obstacle_distance_exact():
    box = Obstacle("box", min=(0.0, 0.0, 0.0), max=(1.0, 2.0, 3.0))
    assert box.distance((0.5, 1.0, 1.0)) == 0.0
    assert math.isclose(box.distance((2.0, 3.0, 1.0)), math.sqrt(2.0))
    assert math.isclose(box.distance((-3.0, 1.0, 7.0)), 5.0)
    ball = Obstacle("sphere", center=(1.0, 1.0, 1.0), radius=0.5)
    assert math.isclose(ball.distance((1.0, 4.0, 5.0)), 4.5)


def test_stack_problems_matches_individual_problems():
    s2 = Scenario.from_dict(base())
    d = base()
    d["vehicles"] = d["vehicles"][:1]
    d["obstacles"] = []
    d["options"]["equal_length"] = False
    s1 = Scenario.from_dict(d)
    s3 = builtin_scenario("thesis-2d")
    batch = stack_problems([s2, s1, s3])
    assert batch.start.shape == (3, 3, 2) and batch.obstacle_kind.shape == (3, 3)
    np.testing.assert_array_equal(batch.equal_length, [True, False, True])
    for b, s in enumerate([s2, s1, s3]):
        single = s.to_problem(agent_capacity=3, obstacle_capacity=3)
        jax.tree_util.tree_map(
            np.testing.assert_array_equal,
            jax.tree_util.tree_map(lambda x, b=b: x[b], batch),
            single,
        )
    with pytest.raises(ValueError, match="must share one dimension"):
        stack_problems([s2, builtin_scenario("thesis-3d")])
    with pytest.raises(ValueError, match="at least one scenario"):
        stack_problems([])


# ------------------------------------------------------------- rigid motion


def rot2(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_transformed_balls_any_rotation_preserves_geometry():
    s = builtin_scenario("thesis-3d")
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.linalg.det(q))
    t = rng.normal(size=3) * 10
    m = s.transformed(q, t)
    p, pm = s.to_problem(), m.to_problem()
    np.testing.assert_allclose(pm.start, p.start @ q.T + t, atol=1e-12)
    np.testing.assert_allclose(pm.goal_direction, p.goal_direction @ q.T, atol=1e-12)
    np.testing.assert_allclose(
        pm.obstacle_center, p.obstacle_center @ q.T + t, atol=1e-12
    )
    np.testing.assert_array_equal(pm.obstacle_radius, p.obstacle_radius)
    # all pairwise distances are preserved, and the inverse motion goes back
    back = m.transformed(q.T, -q.T @ t)
    np.testing.assert_allclose(back.to_problem().start, p.start, atol=1e-12)
    for v, w in zip(s.vehicles, back.vehicles, strict=True):
        np.testing.assert_allclose(v.goal.direction, w.goal.direction, atol=1e-12)


def test_transformed_boxes_quarter_turns_only():
    s = Scenario.from_dict(base())
    r = rot2(np.pi / 2)
    m = s.transformed(r, [1.0, -2.0])
    box = m.obstacles[0]
    # [5, 8.5] x [20, 22] rotated by 90 deg: x' = -y, y' = x; then translated
    assert box.min == pytest.approx((-22.0 + 1.0, 5.0 - 2.0))
    assert box.max == pytest.approx((-20.0 + 1.0, 8.5 - 2.0))
    p = s.to_problem()
    for i, (v, w) in enumerate(zip(s.vehicles, m.vehicles, strict=True)):
        pt = np.array(v.start.position)
        assert s.obstacles[0].distance(pt) == pytest.approx(
            m.obstacles[0].distance(w.start.position)
        ), i
    np.testing.assert_allclose(
        m.to_problem().start, np.asarray(p.start) @ r.T + np.array([1.0, -2.0])
    )
    m.validate()  # still a valid scenario
    with pytest.raises(ValueError, match="must map axes to axes"):
        s.transformed(rot2(0.3), [0.0, 0.0])
    with pytest.raises(ValueError, match="proper rotation"):
        s.transformed(np.diag([1.0, -1.0]), [0.0, 0.0])
    with pytest.raises(ValueError, match=r"must have shape \(2, 2\)"):
        s.transformed(np.eye(3), [0.0, 0.0])


def test_pose_and_obstacle_constructors():
    p = Pose.from_heading((1.0, 2.0), 90.0)
    np.testing.assert_allclose(p.direction, (0.0, 1.0), atol=1e-16)
    q = Pose.from_direction((0.0, 0.0, 0.0), (0.0, 0.0, 2.0))
    assert q.direction == (0.0, 0.0, 1.0) and q.climb_deg == 90.0
    with pytest.raises(ValueError, match="non-zero"):
        Pose((0.0, 0.0), (0.0, 0.0))
    # huge and tiny direction vectors normalise without overflow or underflow
    big = Pose((0.0, 0.0, 0.0), (1e308, 1e308, 0.0))
    np.testing.assert_allclose(big.direction, (0.5**0.5, 0.5**0.5, 0.0), rtol=1e-15)
    tiny = Pose((0.0, 0.0), (3e-320, -4e-320))
    np.testing.assert_allclose(tiny.direction, (0.6, -0.8), rtol=1e-3)
    with pytest.raises(ValueError, match="climb_deg"):
        Pose.from_heading((0.0, 0.0), 10.0, 5.0)
    with pytest.raises(ValueError, match="unknown obstacle kind"):
        Obstacle("cone")
    s = Scenario.from_dict(base())
    with pytest.raises(ScenarioError, match="<Scenario>: vehicles"):
        dataclasses.replace(
            s,
            vehicles=(
                s.vehicles[0],
                dataclasses.replace(s.vehicles[1], start=s.vehicles[0].start),
            ),
        ).validate()


# ------------------------------------------------------------ round trip (property)

_pos_float = st.floats(1e-4, 1e4, allow_subnormal=False)
_bound_float = st.floats(1e-2, 1e3, allow_subnormal=False)  # in every BOUND_RANGES
_any_float = st.floats(-1e4, 1e4, allow_subnormal=False)


@st.composite
def scenarios(draw):
    dim = draw(st.sampled_from([2, 3]))
    nv = draw(st.integers(1, 4))
    vehicles = []
    for i in range(nv):
        name = draw(st.text(min_size=1, max_size=8).filter(lambda s: s.strip()))
        poses = {}
        for which, y in (("start", 0.0), ("goal", 1000.0)):
            pos = [1000.0 * i, y] + ([draw(_any_float)] if dim == 3 else [])
            pose = {"position": pos}
            if draw(st.booleans()):
                pose["heading_deg"] = draw(_any_float)
                if dim == 3 and draw(st.booleans()):
                    pose["climb_deg"] = draw(st.floats(-89.0, 89.0))
            else:
                d = draw(st.lists(_any_float, min_size=dim, max_size=dim))
                if math.hypot(*d) < 1e-3:
                    d[0] = 1.0
                pose["direction"] = d
            poses[which] = pose
        v = {"name": f"{i}:{name}", **poses}
        for key in ("max_curvature", "safety_radius", "speed"):
            v[key] = draw(_bound_float.filter(lambda r: r < 400.0))
        if dim == 3:
            v["max_torsion"] = draw(_bound_float)
        vehicles.append(v)
    obstacles = []
    for j in range(draw(st.integers(0, 3))):
        c = [-5000.0 - 100.0 * j] + [draw(_any_float) for _ in range(dim - 1)]
        if draw(st.booleans()):
            obstacles.append(
                {
                    "kind": "circle" if dim == 2 else "sphere",
                    "center": c,
                    "radius": draw(st.floats(1e-3, 40.0)),
                }
            )
        else:
            size = [draw(st.floats(1e-3, 40.0)) for _ in range(dim)]
            obstacles.append(
                {
                    "kind": "box",
                    "min": c,
                    "max": [a + b for a, b in zip(c, size, strict=True)],
                }
            )
    options = {
        "equal_length": draw(st.booleans()),
        "enclosing_ball": draw(st.booleans()),
        "max_segments": draw(st.integers(1, 5)),
        "seed": draw(st.integers(0, 2**31 - 1)),
    }
    return {
        "name": draw(st.text(min_size=1, max_size=12).filter(lambda s: s.strip())),
        "dimension": dim,
        "vehicles": vehicles,
        "obstacles": obstacles,
        "options": options,
    }


@settings(deadline=None, max_examples=60)
@given(data=scenarios())
def test_round_trip_property(tmp_path_factory, data):
    s = Scenario.from_dict(data)
    assert Scenario.from_dict(s.to_dict()) == s
    assert Scenario.from_dict(tomllib.loads(s.to_toml())) == s
    assert Scenario.from_dict(json.loads(s.to_json())) == s
    folder = tmp_path_factory.mktemp("rt")
    (folder / "s.toml").write_text(s.to_toml(), encoding="utf-8")
    assert load_scenario(folder / "s.toml") == s
    p = s.to_problem()
    np.testing.assert_allclose(np.linalg.norm(p.start_direction, axis=-1), 1.0)
    assert bool(p.agent_mask.all()) and p.num_agents == s.num_vehicles


def test_transformed_3d_box_signed_permutation():
    s = Scenario.from_dict(base(BASE_3D))
    r = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # det +1
    t = np.array([5.0, -1.0, 2.0])
    m = s.transformed(r, t)
    box, moved = s.obstacles[1], m.obstacles[1]
    corners = (
        np.array(
            [
                [x, y, z]
                for x in (box.min[0], box.max[0])
                for y in (box.min[1], box.max[1])
                for z in (box.min[2], box.max[2])
            ]
        )
        @ r.T
        + t
    )
    np.testing.assert_allclose(moved.min, corners.min(0))
    np.testing.assert_allclose(moved.max, corners.max(0))
    rng = np.random.default_rng(2)
    for q in rng.uniform(-30, 60, (50, 3)):
        assert moved.distance(r @ q + t) == pytest.approx(box.distance(q), abs=1e-12)
