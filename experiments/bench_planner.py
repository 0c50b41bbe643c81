"""Planner benchmark at the default configuration (and the ``"fast"`` preset
beside it): one JSON line.

Measured through the public API as a user calls it (``plan_swarm`` /
``plan_swarms``: screening, penalty stage, constrained refinement, chains,
certification and escalation all included):

* latency of one 3-vehicle swarm after compile (thesis-2d), p50 over repeats;
* vehicle-plans/s over one batch of random 3-vehicle planar swarms, with the
  certified fraction;
* one 60-vehicle swarm of independent pose pairs, with the certified fraction;
* compile (first call) times.

Usage: python experiments/bench_planner.py [--quick] [--presets default,fast]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np


def random_swarms(rng, num_swarms: int, num_vehicles: int):
    """Random planar 3-vehicle-style swarms: vehicles 6 m apart heading north."""
    from phjax.planning import Pose, Scenario, Vehicle
    from phjax.planning._scenario import ScenarioOptions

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
        out.append(Scenario(f"rand{b}", 2, tuple(vs), (), ScenarioOptions()))
    return out


def independent_pairs(rng, num_vehicles: int):
    """One scenario of ``num_vehicles`` unrelated pose pairs 40 m long, 60 m
    apart (no equal arrival): they cannot interact."""
    from phjax.planning import Pose, Scenario, Vehicle
    from phjax.planning._scenario import ScenarioOptions

    vs = []
    for i in range(num_vehicles):
        x0, y0 = 60.0 * (i % 10), 80.0 * (i // 10)
        h0 = rng.uniform(0, 360)
        vs.append(
            Vehicle(
                f"V{i + 1}",
                Pose.from_heading((x0, y0), h0),
                Pose.from_heading(
                    (x0 + rng.uniform(-15, 15), y0 + 40.0), rng.uniform(0, 360)
                ),
                1 / 3,
                float("inf"),
                1.0,
                15.0,
            )
        )
    return Scenario("pairs", 2, tuple(vs), (), ScenarioOptions(equal_length=False))


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def run(quick: bool = False, presets=("default", "fast")) -> dict:
    import jax

    from phjax.planning import PlanConfig, load_scenario, plan_swarm, plan_swarms

    rng = np.random.default_rng(0)
    n_batch = 20 if quick else 100
    n_big = 20 if quick else 60
    batch = random_swarms(rng, n_batch, 3)
    big = independent_pairs(rng, n_big)
    thesis = load_scenario("thesis-2d")
    out = {
        "benchmark": "planner",
        "device": str(jax.devices()[0]),
        "platform": platform.machine(),
        "dtype": "float64" if jax.config.jax_enable_x64 else "float32",
        "quick": quick,
    }

    def say(msg):  # progress on stderr: stdout keeps the one JSON line
        print(f"bench_planner: {msg}", file=sys.stderr, flush=True)

    for name in presets:
        cfg = PlanConfig.preset(name)
        rec = {}
        say(f"{name}: thesis-2d, first call and 3 repeats")
        r, dt = _timed(lambda c=cfg: plan_swarm(thesis, config=c))
        rec["thesis2d_first_call_s"] = dt
        rec["thesis2d_feasible"] = bool(r.feasible)
        rec["thesis2d_length_m"] = float(np.max(r.length))
        times = [
            _timed(lambda c=cfg: plan_swarm(thesis, config=c))[1] for _ in range(3)
        ]
        rec["latency_3_vehicles_p50_s"] = float(np.median(times))
        say(f"{name}: {n_batch} random 3-vehicle swarms, twice")
        rs, dt = _timed(lambda c=cfg: plan_swarms(batch, config=c))
        rec["batch_first_call_s"] = dt
        rs, dt = _timed(lambda c=cfg: plan_swarms(batch, config=c))
        rec["batch_swarms"] = n_batch
        rec["vehicle_plans_per_s"] = 3 * n_batch / dt
        rec["batch_certified_fraction"] = float(np.mean([x.feasible for x in rs]))
        say(f"{name}: one {n_big}-vehicle swarm of independent pairs, twice")
        rb, dt = _timed(lambda c=cfg: plan_swarm(big, config=c))
        rb, dt = _timed(lambda c=cfg: plan_swarm(big, config=c))
        rec[f"swarm_{n_big}_vehicles_s"] = dt
        m = rb.certificate
        ok = (
            (m.curvature_margin[:n_big] >= 0)
            & (m.clearance_margin[:n_big] >= 0)
            & (m.continuity_margin[:n_big] >= 0)
        )
        rec[f"swarm_{n_big}_vehicles_certified_fraction"] = float(np.mean(ok))
        out[name] = rec
    return out


def main(argv=None) -> int:
    import jax

    from phjax.planning._compile import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--presets", default="default,fast")
    ap.add_argument("--no-cache", action="store_true")
    args = ap.parse_args(argv)
    if not args.no_cache:
        enable_compilation_cache()
    print(json.dumps(run(quick=args.quick, presets=tuple(args.presets.split(",")))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
