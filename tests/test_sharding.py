"""A batch of swarms sharded over two host devices equals the one-device run."""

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


def test_two_device_sharded_run_equals_one_device_run():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    env["JAX_PLATFORMS"] = "cpu"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        env=env,
        cwd=root,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OK" in proc.stdout
