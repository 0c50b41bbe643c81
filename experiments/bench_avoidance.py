"""Benchmark: replanning latency after compile (p50, p99 per method, default
configuration, the Table 6.1 case with random perturbations of the current
pose) and the throughput of many simultaneous pop-ups in one batch
(``jax.vmap`` of the gradient kernel). Prints one JSON line.

    python experiments/bench_avoidance.py [--quick] [--reps N] [--batch N]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def run(quick: bool = False, reps: int = 40, batch: int = 1000) -> dict:
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from phjax import Obstacle, Pose
    from phjax.avoidance import AvoidanceLimits, FlightState, GradientConfig
    from phjax.avoidance._kernels import replan_kernel
    from phjax.avoidance._problem import replan_case
    from phjax.avoidance._replan import replan_avoidance

    if quick:
        reps, batch = 3, 4
    rng = np.random.default_rng(0)
    goal = Pose.from_heading((17.0, 40.0), 60.0)
    box = Obstacle("box", min=(10.0, 17.0), max=(20.0, 27.0))
    lim = AvoidanceLimits(max_curvature=1 / 3)

    def state():
        p = np.array([14.0, 6.0]) + rng.uniform(-1, 1, 2)
        h = np.radians(60.0 + rng.uniform(-5, 5))
        return FlightState(p, np.array([np.cos(h), np.sin(h)]), np.zeros(1))

    out = {"device": jax.devices()[0].platform, "dtype": "float64"}
    fast = dict(
        obstacle_capacity=2,
        config=GradientConfig(num_samples=12, num_steps=25, top=2),
    )
    runs = {"curvature": {}, "thesis": {}, "gradient": {}, "gradient-fast": fast}
    if quick:  # smoke run: no extra compile
        del runs["gradient-fast"]
    for name, kw in runs.items():
        m = name.split("-")[0]
        replan_avoidance(state(), goal, [box], lim, method=m, **kw)  # compile
        ts, ok = [], 0
        for _ in range(reps):
            r = replan_avoidance(state(), goal, [box], lim, method=m, **kw)
            ts.append(r.solve_time_s)
            ok += r.feasible
        out[name] = {
            "p50_ms": 1e3 * float(np.percentile(ts, 50)),
            "p99_ms": 1e3 * float(np.percentile(ts, 99)),
            "min_ms": 1e3 * float(np.min(ts)),
            "certified": ok / reps,
        }
    if quick:  # smoke run: the batched compile is skipped
        out["batch"] = None
        return out
    cases = [replan_case(state(), goal, [box], lim) for _ in range(batch)]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *cases)
    cfg = jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, jnp.float64), GradientConfig()
    )
    f = jax.jit(jax.vmap(lambda c: replan_kernel(c, cfg, "gradient")))
    t0 = time.perf_counter()
    jax.block_until_ready(f(stacked))
    t1 = time.perf_counter()
    res = jax.block_until_ready(f(stacked))
    t2 = time.perf_counter()
    margins = np.asarray(res["margins"])
    out["batch"] = {
        "size": batch,
        "first_call_s": t1 - t0,  # compile + run
        "run_s": t2 - t1,
        "per_popup_ms": 1e3 * (t2 - t1) / batch,
        "certified": float(np.mean(np.all(margins >= 0, -1))),
    }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--batch", type=int, default=1000)
    a = ap.parse_args(argv)
    print(json.dumps(run(quick=a.quick, reps=a.reps, batch=a.batch)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
