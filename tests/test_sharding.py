"""Batches split over two host devices (swarms; tracking runs) equal the
one-device run."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from phjax.planning import PlanConfig, Pose, Scenario, Vehicle, plan_problems
    from phjax.planning import enable_compilation_cache

    enable_compilation_cache()  # the test run's cache ($PHJAX_CACHE_DIR, conftest)
    from phjax.planning._scenario import ScenarioOptions, stack_problems

    assert len(jax.devices()) == 2, jax.devices()

    def veh(name, p0, h0, p1, h1):
        return Vehicle(name, Pose.from_heading(p0, h0), Pose.from_heading(p1, h1),
                       1 / 3, float("inf"), 1.0, 15.0)

    scen = [
        Scenario(f"s{i}", 2, (veh("A", (0.0, 0.0), 80.0 + i, (2.0, 30.0), 100.0),
                              veh("B", (10.0, 0.0), 95.0, (12.0 + i, 30.0), 80.0)),
                 (), ScenarioOptions(max_segments=1))
        for i in range(3)
    ]
    prob = stack_problems(scen)
    # the swarm axis sharded (3 swarms padded to 4), through the planner's
    # compiled pipeline: the thesis' construction and the certificate (the
    # gradient solver shards the same way; its compile would triple the run)
    cfg = PlanConfig(max_segments=1)
    two = plan_problems(prob, method="thesis", config=cfg)
    one = plan_problems(prob, method="thesis", config=cfg, devices=jax.devices()[:1])
    a = np.asarray(two["curves"].control_points)
    b = np.asarray(one["curves"].control_points)
    assert a.shape == b.shape == (3, 2, 1, 6, 2), a.shape
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(
        np.asarray(two["certificate"].feasible), np.asarray(one["certificate"].feasible)
    )
    np.testing.assert_allclose(
        np.asarray(two["certificate"].margins), np.asarray(one["certificate"].margins),
        rtol=1e-9, atol=1e-9,
    )
    print("OK", np.asarray(two["certificate"].feasible).tolist())
    """
)


TRACKING = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.random as jr
    import numpy as np
    from phjax import builtin_scenario
    from phjax.planning import enable_compilation_cache
    from phjax.tracking import parse_tracking, run_episodes, tracking_problem
    from phjax.tracking._api import preset_params

    enable_compilation_cache()
    assert len(jax.devices()) == 2, jax.devices()
    s = builtin_scenario("tracking-known")
    cfg = parse_tracking(s)
    pb = tracking_problem(s, cfg, num_steps=12)
    params = preset_params("gradient", cfg)
    keys = jr.split(jr.PRNGKey(3), 3)  # 3 runs: padded to 4, the padding dropped
    two = run_episodes(pb, params, keys)
    assert len(two["err2"].sharding.device_set) == 2, two["err2"].sharding
    one = run_episodes(pb, params, keys, devices=jax.devices()[:1])
    assert len(one["err2"].sharding.device_set) == 1
    assert set(two) == set(one)
    for k in one:
        a, b = np.asarray(two[k]), np.asarray(one[k])
        assert a.shape == b.shape and a.shape[:2] == (3, 12), (k, a.shape, b.shape)
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=k)
        else:
            np.testing.assert_array_equal(a, b, err_msg=k)
    assert np.asarray(one["n_vis"]).max() >= 1  # the cameras see the target
    print("OK")
    """
)


def _run_two_devices(script):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    env["JAX_PLATFORMS"] = "cpu"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        cwd=root,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OK" in proc.stdout


def test_two_device_sharded_run_equals_one_device_run():
    _run_two_devices(SCRIPT)


def test_tracking_runs_split_over_two_devices_equal_the_one_device_run():
    _run_two_devices(TRACKING)
