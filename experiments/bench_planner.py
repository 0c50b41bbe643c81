"""Planner benchmark: one JSON line.

Latency of one 3-vehicle swarm after compile (thesis-2d, single segments), swarms/s
and vehicle-plans/s for random swarms of 3, 10 and 50 vehicles in batches (one
jitted, vmapped call per batch), compile times, and the thesis method in the same
run. Timings are ``min`` over repeats of ``block_until_ready``-ed calls; each new
batch shape compiles once (reported under ``compile_s``).

Usage: python experiments/bench_planner.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np


def _random_swarms(rng, num_swarms: int, num_vehicles: int):
    from phjax.planning import Pose, Scenario, Vehicle
    from phjax.planning._scenario import ScenarioOptions, stack_problems

    out = []
    for b in range(num_swarms):
        vs = []
        for i in range(num_vehicles):
            x0 = 6.0 * i + rng.uniform(-1, 1)
            vs.append(
                Vehicle(
                    f"UAV{i + 1}",
                    Pose.from_heading((x0, 0.0), 90.0 + rng.uniform(-40, 40)),
                    Pose.from_heading(
                        (x0 + rng.uniform(-8, 8), 40.0 + rng.uniform(-5, 5)),
                        90.0 + rng.uniform(-40, 40),
                    ),
                    1 / 3,
                    float("inf"),
                    1.0,
                    15.0,
                )
            )
        out.append(
            Scenario(f"rand{b}", 2, tuple(vs), (), ScenarioOptions(max_segments=1))
        )
    return stack_problems(out)


def _time(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(quick: bool = False) -> dict:
    import jax

    from phjax.planning import PlanConfig, load_scenario, plan_problems
    from phjax.planning._scenario import stack_problems

    cfg = PlanConfig(num_steps=150 if quick else 300, num_restarts=2, max_segments=1)
    rng = np.random.default_rng(0)
    out = {
        "benchmark": "planner",
        "device": str(jax.devices()[0]),
        "num_devices": len(jax.devices()),
        "platform": platform.machine(),
        "dtype": "float64" if jax.config.jax_enable_x64 else "float32",
        "config": {
            "num_steps": cfg.num_steps,
            "num_restarts": cfg.num_restarts,
            "certify_samples": cfg.certify_samples,
        },
        "compile_s": {},
        "latency_3_vehicles_s": {},
        "swarms_per_s": {},
        "vehicle_plans_per_s": {},
    }
    thesis2d = stack_problems([load_scenario("thesis-2d")])
    for method in ("gradient", "thesis"):
        first = plan_problems(thesis2d, method=method, config=cfg)
        out["compile_s"][f"{method}_thesis2d"] = first["timing"]["compile"]
        out["latency_3_vehicles_s"][method] = _time(
            lambda m=method: plan_problems(thesis2d, method=m, config=cfg), 3
        )
        out[f"thesis2d_{method}_feasible"] = bool(first["certificate"].feasible[0])
    sizes = (
        {3: [1, 100], 10: [10]}
        if quick
        else {3: [1, 10, 100, 1000, 10000], 10: [1, 10, 100, 1000], 50: [1, 10, 100]}
    )
    for nv, batches in sizes.items():
        for nb in batches:
            prob = _random_swarms(rng, nb, nv)
            for method in ("gradient", "thesis"):
                first = plan_problems(prob, method=method, config=cfg)
                key = f"{method}_{nv}x{nb}"
                out["compile_s"][key] = first["timing"]["compile"]
                dt = _time(
                    lambda p=prob, m=method: plan_problems(p, method=m, config=cfg),
                    1 if nb * nv >= 1000 else 2,
                )
                out["swarms_per_s"][key] = nb / dt
                out["vehicle_plans_per_s"][key] = nb * nv / dt
                out.setdefault("feasible_fraction", {})[key] = float(
                    np.mean(np.asarray(first["certificate"].feasible))
                )
    return out


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    print(json.dumps(run(quick=args.quick)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
