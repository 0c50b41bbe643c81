"""Benchmark of the closed tracking loop; prints one JSON line.

Episodes per second for ``--runs`` Monte-Carlo episodes (default 1,000) of
``--steps`` acquisitions (default 600) of tracking-known after compile, and the
compile time (``jit(...).lower(...).compile()``), per method rule, with metrics
only (no recorded paths). Recipe: one jit, a warm-up, ``block_until_ready``, the
minimum of ``timeit.repeat``.

Usage: ``python experiments/bench_tracking.py [--runs N] [--steps T]
[--precision 32|64]``
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import timeit


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--precision", choices=("32", "64"), default="64")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--method", default="gradient")
    a = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", a.precision == "64")
    import jax.numpy as jnp
    import jax.random as jr

    from phjax import builtin_scenario
    from phjax.tracking import parse_tracking, tracking_problem
    from phjax.tracking._api import preset_params
    from phjax.tracking._loop import _run

    s = builtin_scenario("tracking-known")
    cfg = parse_tracking(s)
    dt = jnp.float64 if a.precision == "64" else jnp.float32
    problem = tracking_problem(s, cfg, num_steps=a.steps, dtype=dt)
    params = preset_params(a.method, cfg, dtype=dt)
    keys = jr.split(jr.PRNGKey(0), a.runs)
    orbit = jnp.asarray(a.method == "orbit")
    force = jnp.full((a.runs, a.steps, problem.num_agents), -1, jnp.int32)  # free
    f = jax.jit(lambda p, q, k: _run(p, q, k, orbit, force, False))
    t0 = time.perf_counter()
    compiled = f.lower(problem, params, keys).compile()
    compile_s = time.perf_counter() - t0

    def go():
        jax.block_until_ready(compiled(problem, params, keys))

    go()
    best = min(timeit.repeat(go, number=1, repeat=a.repeat))
    print(json.dumps({
        "bench": "tracking", "scenario": "tracking-known", "method": a.method,
        "runs": a.runs, "steps": a.steps, "dtype": str(jnp.dtype(dt)),
        "device": jax.devices()[0].device_kind, "cpu": platform.processor() or
        platform.machine(), "compile_s": round(compile_s, 2),
        "run_s": round(best, 3), "episodes_per_s": round(a.runs / best, 2),
        "steps_per_s": round(a.runs * a.steps / best, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
