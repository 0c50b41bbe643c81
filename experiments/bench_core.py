"""Benchmark of the core PH engine; prints one JSON line.

Measures, per dtype: points/s of batched evaluation and of curvature at 1e4 ...
1e7 points per call (1000 curves x M parameters), planar Hermite interpolants/s
(four branches plus minimum-energy selection) on batches of 1e5 pose pairs,
spatial minimum-energy interpolants/s, compile time per entry point, and a
straightforward NumPy vectorised implementation in the same run as a baseline.

Recipe: one jit per entry point, a warm-up call, ``block_until_ready``, the
minimum of ``timeit.repeat``.

Usage: ``python experiments/bench_core.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import timeit
from math import comb

import jax
import jax.numpy as jnp
import numpy as np


def _best(fn, number=1, repeat=5):
    fn()  # warm-up
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


def _compile_time(jitted, *args):
    t0 = time.perf_counter()
    jitted.lower(*args).compile()
    return time.perf_counter() - t0


def _np_bezier_eval(cp, t):
    """NumPy baseline: Bernstein basis matrix times control points."""
    b = np.stack([comb(5, k) * (1 - t) ** (5 - k) * t**k for k in range(6)], -1)
    return np.einsum("mk,bkd->bmd", b, cp)


def _np_curvature(cp, t):
    d1 = 5 * np.diff(cp, axis=1)
    d2 = 4 * np.diff(d1, axis=1)
    b4 = np.stack([comb(4, k) * (1 - t) ** (4 - k) * t**k for k in range(5)], -1)
    b3 = np.stack([comb(3, k) * (1 - t) ** (3 - k) * t**k for k in range(4)], -1)
    r1 = np.einsum("mk,bkd->bmd", b4, d1)
    r2 = np.einsum("mk,bkd->bmd", b3, d2)
    cr = r1[..., 0] * r2[..., 1] - r1[..., 1] * r2[..., 0]
    return cr / np.sum(r1 * r1, -1) ** 1.5


def _random_planar(rng, n, dtype):
    p0 = rng.uniform(0, 50, (n, 2))
    p1 = rng.uniform(0, 50, (n, 2))
    chord = np.linalg.norm(p1 - p0, axis=-1, keepdims=True) + 1.0
    th = rng.uniform(-np.pi, np.pi, (n, 2))
    d0 = chord * np.stack([np.cos(th[:, 0]), np.sin(th[:, 0])], -1)
    d1 = chord * np.stack([np.cos(th[:, 1]), np.sin(th[:, 1])], -1)
    return [jnp.asarray(x, dtype=dtype) for x in (p0, d0, p1 + 0.5, d1)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import phjax as P
    from phjax.geometry import _curve, _differential, _hermite, _select

    rng = np.random.default_rng(0)
    sizes = [10**4, 10**5] if args.quick else [10**4, 10**5, 10**6, 10**7]
    out = {
        "benchmark": "core",
        "device": str(jax.devices()[0]),
        "platform": platform.machine(),
        "jax": jax.__version__,
        "eval_points_per_s": {},
        "curvature_points_per_s": {},
        "numpy_eval_points_per_s": {},
        "numpy_curvature_points_per_s": {},
        "compile_s": {},
    }
    n_curves = 1000
    p0, d0, p1, d1 = _random_planar(rng, n_curves, np.float64)
    base = P.select_min_energy(P.planar_hermite(p0, d0, p1, d1))
    for dtype in (np.float32, np.float64):
        name = np.dtype(dtype).name
        curve = jax.tree_util.tree_map(lambda x: x.astype(dtype), base)
        ev, cv, npe, npc = {}, {}, {}, {}
        for n in sizes:
            m = n // n_curves
            t = jnp.linspace(0, 1, m, dtype=dtype)
            f_eval = lambda: _curve._evaluate_jit(curve, t, 0).block_until_ready()  # noqa: E731
            f_curv = lambda: _differential._curvature_jit(curve, t).block_until_ready()  # noqa: E731
            rep = 3 if n >= 10**7 else 7
            ev[str(n)] = n / _best(f_eval, repeat=rep)
            cv[str(n)] = n / _best(f_curv, repeat=rep)
            if n <= 10**6:
                cp = np.asarray(curve.control_points)
                tn = np.asarray(t)
                npe[str(n)] = n / _best(lambda: _np_bezier_eval(cp, tn), repeat=3)  # noqa: B023
                npc[str(n)] = n / _best(lambda: _np_curvature(cp, tn), repeat=3)  # noqa: B023
        out["eval_points_per_s"][name] = ev
        out["curvature_points_per_s"][name] = cv
        out["numpy_eval_points_per_s"][name] = npe
        out["numpy_curvature_points_per_s"][name] = npc

    # planar Hermite: 4 branches + minimum-energy selection, batches of 1e5
    nh = 10**4 if args.quick else 10**5
    hp = _random_planar(rng, nh, np.float64)

    @jax.jit
    def planar_select(p0, d0, p1, d1):
        return _select._select_jit(_hermite._planar_jit(p0, d0, p1, d1), "energy")[0]

    out["compile_s"]["planar_hermite+select"] = _compile_time(planar_select, *hp)
    sec = _best(lambda: jax.block_until_ready(planar_select(*hp)), repeat=5)
    out["planar_hermite_select_per_s"] = nh / sec
    out["planar_hermite_select_us_per_pair"] = 1e6 * sec / nh

    # spatial minimum energy
    ns = 200 if args.quick else 2000
    sp = [jnp.asarray(rng.normal(size=(ns, 3)) * s) for s in (10, 10, 10, 10)]
    sp[2] = sp[2] + 30.0

    @jax.jit
    def spatial_min(p0, d0, p1, d1):
        a1, a2 = _select.min_energy_angles(p0, d0, p1, d1)
        return _hermite._spatial_jit(p0, d0, p1, d1, a1, a2)

    out["compile_s"]["spatial_hermite_min_energy"] = _compile_time(spatial_min, *sp)
    sec = _best(lambda: jax.block_until_ready(spatial_min(*sp)), repeat=3)
    out["spatial_min_energy_per_s"] = ns / sec

    # compile time of the other entry points (fresh jit wrappers, same shapes)
    t = jnp.linspace(0, 1, 100)
    for name, fn, fargs in [
        ("evaluate", lambda c, t: _curve._evaluate_jit(c, t, 0), (base, t)),
        ("curvature", _differential._curvature_jit, (base, t)),
        ("arc_length", _curve._arc_length_jit, (base, t)),
        ("param_at_arc_length", _curve._param_jit, (base, t)),
        ("max_curvature", _differential._max_curvature_jit, (base,)),
        ("bending_energy", _differential.energy_graded, (base.preimage,)),
        ("classify_shape", _differential._classify_jit, (base,)),
    ]:
        out["compile_s"][name] = _compile_time(jax.jit(fn), *fargs)
    c3 = P.spatial_hermite(*sp, angles=(0.0, 0.0))
    out["compile_s"]["max_torsion"] = _compile_time(
        jax.jit(_differential._max_torsion_jit), c3)
    out["compile_s"]["torsion"] = _compile_time(jax.jit(_differential._torsion_jit),
                                                c3, t)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
