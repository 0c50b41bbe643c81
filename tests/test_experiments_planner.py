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
