"""Benchmark of the exporters; prints one JSON line.

Measures (float64): spatial and planar preimage recovery from control points
(segments/s, NumPy), exact chain sampling (``chain_states`` vmapped over
vehicles: samples/s and compile time), ENU -> WGS-84 geodetic conversion
(points/s, NumPy and jitted JAX) and the worst ENU -> geodetic -> ENU round
trip error over 10 km.

Recipe: one jit per entry point, a warm-up call, ``block_until_ready``, the
minimum of ``timeit.repeat``.

Usage: ``python experiments/bench_export.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import timeit

import jax
import jax.numpy as jnp
import numpy as np


def _best(fn, number=1, repeat=5):
    fn()  # warm-up
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


def run(quick: bool = False) -> dict:
    import phjax
    from phjax.export import enu_to_geodetic, geodetic_to_enu, sample_paths
    from phjax.export._paths import VehiclePath

    rng = np.random.default_rng(0)
    n_seg = 10 if quick else 2000
    rep = 1 if quick else 3
    q = rng.normal(size=(4, n_seg, 3)) * 10
    ang = rng.uniform(0, 2 * np.pi, (2, n_seg))
    cp3 = np.asarray(
        phjax.spatial_hermite(
            q[0], q[1], q[2], q[3], angles=(ang[0], ang[1])
        ).control_points
    )
    p = rng.normal(size=(4, n_seg, 2)) * 10
    cp2 = np.asarray(phjax.planar_hermite(p[0], p[1], p[2], p[3]).control_points)[0]
    out = {
        "device": jax.devices()[0].device_kind,
        "platform": platform.processor() or platform.machine(),
        "dtype": "float64",
        "quick": quick,
    }
    out["preimage_spatial_segments_per_s"] = n_seg / _best(
        lambda: phjax.preimage_from_control_points(cp3), repeat=rep
    )
    out["preimage_planar_segments_per_s"] = n_seg / _best(
        lambda: phjax.preimage_from_control_points(cp2), repeat=rep
    )

    # 8 vehicles x 4 segments, 4096 samples each (quick: 1 x 1, 16)
    n_veh, n_k, n_s = (1, 1, 16) if quick else (8, 4, 4096)
    pre = rng.normal(size=(n_veh, n_k, 3, 4)) + [0, 2.0, 0, 0]
    paths = []
    for i in range(n_veh):
        start = np.zeros(3)
        cps, pres = [], []
        for k in range(n_k):
            c = phjax.PHQuintic.from_preimage(
                jnp.asarray(start), jnp.asarray(pre[i, k])
            )
            cps.append(np.asarray(c.control_points))
            pres.append(pre[i, k])
            start = cps[-1][-1]
        curves = phjax.PHQuintic(
            jnp.asarray(np.stack(cps)), jnp.asarray(np.stack(pres))
        )
        paths.append(
            VehiclePath(f"V{i}", curves, 15.0, np.asarray(phjax.arc_length(curves)))
        )
    s_list = [np.linspace(0, pth.length, n_s) for pth in paths]
    t0 = time.perf_counter()
    sample_paths(paths, s_list)
    out["chain_sampling_first_call_s"] = time.perf_counter() - t0  # compile + run
    out["chain_sampling_samples_per_s"] = (
        n_veh * n_s / _best(lambda: sample_paths(paths, s_list))
    )

    n_pts = 1000 if quick else 1_000_000
    enu = rng.uniform(-10e3, 10e3, (n_pts, 3)) * [1, 1, 0.05]
    home = np.array([np.radians(47.397742), np.radians(8.545594), 488.0])
    out["enu_to_geodetic_numpy_points_per_s"] = n_pts / _best(
        lambda: enu_to_geodetic(enu, home), repeat=rep
    )
    f = jax.jit(enu_to_geodetic)
    ej, hj = jnp.asarray(enu), jnp.asarray(home)
    out["enu_to_geodetic_jax_points_per_s"] = n_pts / _best(
        lambda: f(ej, hj).block_until_ready(), repeat=rep
    )
    back = geodetic_to_enu(enu_to_geodetic(enu, home), home)
    out["round_trip_max_error_m_10km"] = float(np.max(np.abs(back - enu)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    print(json.dumps(run(quick=args.quick)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
