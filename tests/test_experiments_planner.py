"""Smoke runs of the planner experiments (quick mode)."""

import importlib.util
import os

import pytest

ROOT = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments"
)


def _load(name):
    spec = importlib.util.spec_from_file_location(
        name, os.path.join(ROOT, f"{name}.py")
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", ["ch2_swarm", "ch3_swarm"])
def test_swarm_experiment_quick(name, tmp_path):
    mod = _load(name)
    res = mod.run(quick=True)
    assert set(res["plans"]) == {"gradient", "thesis"}
    for r in res["plans"].values():
        assert len(r.names) == 3
        # a bound is never silently violated: infeasible results say why
        assert r.feasible == (len(r.violations) == 0)
    files = mod.plot(res, str(tmp_path))
    assert (tmp_path / "table.md").exists() and (tmp_path / "table.json").exists()
    assert files and all(os.path.exists(f) for f in files)


@pytest.mark.parametrize("dim", [2, 3])
def test_rotation_study_plans_congruent_copies(dim):
    """The rotation study compares plans of one geometry: every rotated copy
    keeps every distance between starts, goals and the ball, every climb, and
    turns every direction by the same angle about z."""
    import numpy as np

    mod = _load("planner_rotations")
    base = mod.rotated_scenario(dim, 0.0)

    def points(s):
        v = s.vehicles
        pts = [x.start.position for x in v] + [x.goal.position for x in v]
        return np.array(pts + [s.obstacles[0].center], float)

    def dirs(s):
        return np.array(
            [d for x in s.vehicles for d in (x.start.direction, x.goal.direction)],
            float,
        )

    p0, u0 = points(base), dirs(base)
    dist = lambda p: np.linalg.norm(p[:, None] - p[None], axis=-1)  # noqa: E731
    for angle in np.linspace(0.0, 2 * np.pi, 7)[1:]:
        s = mod.rotated_scenario(dim, angle)
        assert s.obstacles[0].radius == base.obstacles[0].radius
        np.testing.assert_allclose(dist(points(s)), dist(p0), atol=1e-12)
        c, n = np.cos(angle), np.sin(angle)
        rot = np.eye(dim)
        rot[:2, :2] = [[c, -n], [n, c]]
        np.testing.assert_allclose(points(s), p0 @ rot.T, atol=1e-12)
        np.testing.assert_allclose(dirs(s), u0 @ rot.T, atol=1e-12)


def test_rounding_study_plans_translated_copies():
    """The rounding study's copies are its base scenario translated along x by
    exactly the listed nanometres (same headings and bounds), so any spread it
    reports is the planner's, not the scenarios'."""
    import numpy as np

    mod = _load("planner_rounding")
    assert mod.SHIFTS[0] == 0.0 and max(map(abs, mod.SHIFTS)) < 1e-8
    base = mod.scenario(0.0)
    for shift in mod.SHIFTS[1:]:
        s = mod.scenario(shift)
        for v, w in zip(s.vehicles, base.vehicles, strict=True):
            for a, b in ((v.start, w.start), (v.goal, w.goal)):
                # to the rounding of a ~100 m coordinate (its ulp 1.4e-14 m)
                np.testing.assert_allclose(
                    np.subtract(a.position, b.position), [shift, 0.0], atol=3e-14
                )
                np.testing.assert_array_equal(a.direction, b.direction)
            assert (v.max_curvature, v.safety_radius) == (
                w.max_curvature,
                w.safety_radius,
            )
