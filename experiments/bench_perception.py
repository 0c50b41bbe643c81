"""Benchmark: batched triangulation and Kalman filtering vs NumPy/filterpy baselines.

Recipe (STYLE): one jit per entry point, warm-up, ``block_until_ready``, min of
``timeit.repeat``; compile time measured separately (lower + compile). Prints ONE
JSON line. ``--quick`` shrinks every size for the smoke test.

    python experiments/bench_perception.py            # full sizes
    python experiments/bench_perception.py --quick
"""

from __future__ import annotations

import argparse
import json
import time
import timeit


def _time(fn, repeat=5):
    fn()  # warm-up
    return min(timeit.repeat(fn, number=1, repeat=repeat))


def _views(rng, batch, n):
    import numpy as np

    q = rng.uniform(-500, 500, (batch, 3)) * [1, 1, 0.02]
    az = np.deg2rad(40.0 * np.arange(n))[None] + rng.uniform(-0.2, 0.2, (batch, n))
    dirs = np.stack([np.cos(0.6) * np.cos(az), np.cos(0.6) * np.sin(az),
                     np.full(az.shape, np.sin(0.6))], -1)
    c = q[:, None] + 200.0 * dirs
    d = q[:, None] - c + rng.normal(size=c.shape) * 0.3
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return c + rng.normal(size=c.shape), d


def numpy_triangulate(c, d, sp, sb):
    """Vectorised NumPy baseline: same estimator (unit pass, one reweight, sandwich)."""
    import numpy as np

    eye = np.eye(3)
    P = eye - d[..., :, None] * d[..., None, :]
    cbar = c.mean(-2, keepdims=True)
    u = c - cbar

    def solve(w):
        A = np.einsum("bn,bnij->bij", w, P)
        B = np.einsum("bn,bnij,bnj->bi", w, P, u)
        return np.linalg.solve(A, B[..., None])[..., 0], A

    q, _ = solve(np.ones(c.shape[:-1]))
    r = np.einsum("bni,bni->bn", d, q[:, None] - u)
    w = 1.0 / (sp**2 + r**2 * sb**2)
    q, A = solve(w)
    r = np.einsum("bni,bni->bn", d, q[:, None] - u)
    M = np.einsum("bn,bnij->bij", w**2 * (sp**2 + r**2 * sb**2), P)
    Ainv = np.linalg.inv(A)
    return q + cbar[:, 0], Ainv @ M @ Ainv


def numpy_kf(x0, P0, zs, Rs, F, Q):
    """NumPy baseline: vectorised over sequences, Python loop over time (Joseph)."""
    import numpy as np

    x, P = x0.copy(), P0.copy()
    eye = np.eye(6)
    out = np.empty(zs.shape[:2] + (6,))
    for k in range(zs.shape[1]):
        x = x @ F.T
        P = F @ P @ F.T + Q
        S = P[:, :3, :3] + Rs[:, k]
        K = np.linalg.solve(S, P[:, :3, :]).transpose(0, 2, 1)
        x = x + np.einsum("bij,bj->bi", K, zs[:, k] - x[:, :3])
        IKH = eye - np.concatenate([K, np.zeros_like(K)], -1)
        P = IKH @ P @ IKH.transpose(0, 2, 1) + K @ Rs[:, k] @ K.transpose(0, 2, 1)
        out[:, k] = x
    return out


def run(quick=False) -> dict:
    import jax
    import numpy as np

    from phjax.perception import constant_velocity_model, kalman_filter, triangulate

    rng = np.random.default_rng(0)
    n_tri = 10_000 if quick else 1_000_000
    seqs, steps = (20, 50) if quick else (1000, 1000)
    fp_steps = 20 if quick else 2000
    rep = 2 if quick else 5
    out = {"device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
           "dtype": str(np.dtype(jax.numpy.result_type(float))),
           "n_triangulations": n_tri, "kf_sequences": seqs, "kf_steps": steps}

    def tri(c, d):
        return triangulate(c, d, position_sigma=1.0, bearing_sigma=2e-3)

    tri_jit = jax.jit(tri)
    for n in (2, 4):
        c, d = _views(rng, n_tri, n)
        cj, dj = jax.device_put(c), jax.device_put(d)
        t0 = time.perf_counter()
        compiled = tri_jit.lower(cj, dj).compile()
        out[f"tri{n}_compile_s"] = round(time.perf_counter() - t0, 3)
        t = _time(lambda compiled=compiled, cj=cj, dj=dj: jax.block_until_ready(
            compiled(cj, dj)), rep)
        out[f"tri{n}_per_s"] = round(n_tri / t)
        out[f"tri{n}_ns_per_estimate"] = round(t / n_tri * 1e9, 1)
        sub = min(n_tri, 200_000)
        tn = _time(lambda c=c, d=d, sub=sub: numpy_triangulate(c[:sub], d[:sub], 1.0, 2e-3),
                   max(2, rep - 2))
        out[f"tri{n}_numpy_ns_per_estimate"] = round(tn / sub * 1e9, 1)
        q_np, cov_np = numpy_triangulate(c[:1000], d[:1000], 1.0, 2e-3)
        res = compiled(cj[:1000], dj[:1000]) if False else tri(c[:1000], d[:1000])
        out[f"tri{n}_max_diff_vs_numpy_m"] = float(np.abs(np.asarray(res.estimate) - q_np)
                                                   .max())

    # Kalman filter: vmap over sequences (batch axis), lax.scan over time
    F, Q = constant_velocity_model(0.1, accel_sigma=0.3, kind="dwna")
    F, Q = np.asarray(F), np.asarray(Q)
    x0 = rng.normal(size=(seqs, 6))
    P0 = np.broadcast_to(np.eye(6) * 4.0, (seqs, 6, 6)).copy()
    zs = np.cumsum(rng.normal(size=(seqs, steps, 3)), 1)
    A = rng.normal(size=(steps, 3, 3)) * 0.5
    Rs = np.broadcast_to(A @ A.transpose(0, 2, 1) + np.eye(3), (seqs, steps, 3, 3)).copy()

    def kf(x0, P0, zs, Rs):
        return kalman_filter(x0, P0, zs, Rs, transition=F, process_cov=Q)

    kf_jit = jax.jit(kf)
    args = [jax.device_put(a) for a in (x0, P0, zs, Rs)]
    t0 = time.perf_counter()
    kc = kf_jit.lower(*args).compile()
    out["kf_compile_s"] = round(time.perf_counter() - t0, 3)
    t = _time(lambda: jax.block_until_ready(kc(*args).means), rep)
    total = seqs * steps
    out["kf_steps_per_s"] = round(total / t)
    out["kf_us_per_step_per_seq"] = round(t / total * 1e6, 4)
    tn = _time(lambda: numpy_kf(x0, P0, zs, Rs, F, Q), max(2, rep - 3))
    out["kf_numpy_us_per_step_per_seq"] = round(tn / total * 1e6, 4)
    ref = numpy_kf(x0[:4], P0[:4], zs[:4], Rs[:4], F, Q)
    out["kf_max_diff_vs_numpy"] = float(np.abs(np.asarray(kf(*(a[:4] for a in (
        x0, P0, zs, Rs))).means) - ref).max())

    from filterpy.kalman import KalmanFilter

    def run_filterpy():
        f = KalmanFilter(6, 3)
        f.x, f.P, f.F, f.Q, f.H = x0[0].copy(), P0[0].copy(), F, Q, np.eye(3, 6)
        for k in range(fp_steps):
            f.predict()
            f.update(zs[0, k % steps], R=Rs[0, k % steps])

    tf = _time(run_filterpy, 2)
    out["kf_filterpy_us_per_step"] = round(tf / fp_steps * 1e6, 2)
    out["kf_filterpy_steps_timed"] = fp_steps
    return out


def main(argv=None) -> int:
    import jax

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    parser.add_argument("--precision", type=int, choices=(32, 64), default=64)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", args.precision == 64)
    print(json.dumps(run(quick=args.quick)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
