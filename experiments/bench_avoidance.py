"""Benchmark: replanning latency after compile (p50, p99 per method) of the
public :func:`phjax.avoidance.replan_avoidance` at its defaults, timed around
the call as a user makes it (host validation, the jitted solve + certificate,
escalation to the full solve when the quick pass does not certify, result
building), on the Table 6.1 case with random perturbations of the current pose;
and the throughput of many simultaneous pop-ups through
:func:`phjax.avoidance.replan_avoidance_batch` (the quick pass, then the full
solve for the cases it did not certify, each in chunks of ``BATCH_CHUNK`` cases
through one vmapped jitted program). Prints one JSON line.

    python experiments/bench_avoidance.py [--quick] [--reps N] [--batch N]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _stats(ts):
    return {
        "p50_ms": 1e3 * float(np.percentile(ts, 50)),
        "p99_ms": 1e3 * float(np.percentile(ts, 99)),
        "min_ms": 1e3 * float(np.min(ts)),
    }


def run(quick: bool = False, reps: int = 100, batch: int = 1000) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from phjax import Obstacle, Pose
    from phjax.avoidance import (
        AvoidanceLimits,
        FlightState,
        GradientConfig,
        replan_avoidance,
        replan_avoidance_batch,
    )
    from phjax.avoidance._kernels import full_config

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

    out = {
        "device": jax.devices()[0].platform,
        "dtype": "float64",
        "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }
    for m in ("curvature", "thesis", "gradient"):
        t0 = time.perf_counter()
        replan_avoidance(state(), goal, [box], lim, method=m)  # compile
        first = time.perf_counter() - t0
        if m == "gradient" and not quick:  # compile the escalation too
            replan_avoidance(
                state(), goal, [box], lim, config=full_config(GradientConfig())
            )
        wall, solve, ok, esc = [], [], 0, 0
        for _ in range(reps):
            s = state()
            t0 = time.perf_counter()
            r = replan_avoidance(s, goal, [box], lim, method=m)
            wall.append(time.perf_counter() - t0)
            solve.append(r.solve_time_s)
            ok += r.feasible
            esc += r.escalated
        out[m] = {
            **_stats(wall),
            "solve_p50_ms": 1e3 * float(np.percentile(solve, 50)),
            "first_call_s": first,
            "certified": ok / reps,
            "escalated": esc / reps,
        }
    if quick:  # smoke run: the batched compile is skipped
        out["batch"] = None
        return out
    states = [state() for _ in range(batch)]
    t0 = time.perf_counter()
    replan_avoidance_batch(states, goal, [box], lim)  # compile
    t1 = time.perf_counter()
    res = replan_avoidance_batch(states, goal, [box], lim)
    t2 = time.perf_counter()
    out["batch"] = {
        "size": batch,
        "first_call_s": t1 - t0,  # compile + run
        "run_s": t2 - t1,  # public call: host validation + the jitted solves
        "solve_s": res.solve_time_s,
        "per_popup_ms": 1e3 * (t2 - t1) / batch,
        "certified": float(np.mean(res.feasible)),
        "escalated": float(np.mean(res.escalated)),
    }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--reps", type=int, default=100)
    ap.add_argument("--batch", type=int, default=1000)
    a = ap.parse_args(argv)
    print(json.dumps(run(quick=a.quick, reps=a.reps, batch=a.batch)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
