"""Benchmark of the closed tracking loop; prints one JSON line.

Episodes per second for ``--runs`` Monte-Carlo episodes (default 1,000) of
``--steps`` acquisitions (default 600) of tracking-known after compile, and the
compile time (``jit(...).lower(...).compile()``), per method rule, with metrics
only (no recorded paths). Recipe: one jit, a warm-up, ``block_until_ready``, the
minimum of ``timeit.repeat``.

The runs are split over ``--devices`` devices (default: on a CPU, one per core,
``XLA_FLAGS=--xla_force_host_platform_device_count`` set before JAX starts, as
:func:`phjax.tracking.run_episodes` documents; ``--devices 1`` for one), the
problem and parameters replicated.

Usage: ``python experiments/bench_tracking.py [--runs N] [--steps T]
[--precision 32|64] [--devices N]``
"""

from __future__ import annotations

import argparse
import json
import os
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
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="CPU devices to split the runs over (default: the cores)")
    a = ap.parse_args(argv)
    if a.devices < 1:
        ap.error(f"--devices must be at least 1, got {a.devices}")
    from phjax._sharding import request_host_devices

    request_host_devices(a.devices)  # before JAX starts
    import jax

    jax.config.update("jax_enable_x64", a.precision == "64")
    import jax.numpy as jnp
    import jax.random as jr

    from phjax import builtin_scenario
    from phjax._sharding import replicate, shard
    from phjax.tracking import parse_tracking, tracking_problem
    from phjax.tracking._api import preset_params
    from phjax.tracking._loop import _run

    s = builtin_scenario("tracking-known")
    cfg = parse_tracking(s)
    dt = jnp.float64 if a.precision == "64" else jnp.float32
    problem = tracking_problem(s, cfg, num_steps=a.steps, dtype=dt)
    params = preset_params(a.method, cfg, dtype=dt)
    devices = jax.devices()[:a.devices]
    n_pad = (-a.runs) % len(devices)  # padded runs are computed and timed too
    keys = jr.split(jr.PRNGKey(0), a.runs + n_pad)
    orbit = jnp.asarray(a.method == "orbit")
    force = jnp.full((a.runs + n_pad, a.steps, problem.num_agents), -1,
                     jnp.int32)  # free
    keys, force = shard((keys, force), devices)
    problem, params = replicate((problem, params), devices)
    f = jax.jit(lambda p, q, k, fo: _run(p, q, k, orbit, fo, False))
    t0 = time.perf_counter()
    compiled = f.lower(problem, params, keys, force).compile()
    compile_s = time.perf_counter() - t0

    def go():
        jax.block_until_ready(compiled(problem, params, keys, force))

    go()
    best = min(timeit.repeat(go, number=1, repeat=a.repeat))
    print(json.dumps({
        "bench": "tracking", "scenario": "tracking-known", "method": a.method,
        "runs": a.runs, "steps": a.steps, "dtype": str(jnp.dtype(dt)),
        "device": jax.devices()[0].device_kind, "devices": len(devices),
        "cpu": platform.processor() or
        platform.machine(), "compile_s": round(compile_s, 2),
        "run_s": round(best, 3), "episodes_per_s": round(a.runs / best, 2),
        "steps_per_s": round(a.runs * a.steps / best, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
