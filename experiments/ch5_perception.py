"""Thesis chapter 5 (figs 5.6-5.21) in spirit: cooperative perception of a ground target.

Two UAVs fly spatial PH quintic paths at constant speed and observe a moving ground
target with forward-looking, down-tilted cameras mounted on the path frames.

(a) noise-free multi-view reconstruction: project -> pixel -> bearing ->
    triangulate; errors at round-off;
(b) GPS noise on the camera centres and pixel noise on the detections, through the
    weighted least-squares triangulation (with propagated covariance) and the
    constant-velocity Kalman filter (+ RTS smoother): component errors vs time;
(c) Monte-Carlo table RMSE / CRLB over several geometries (2-4 UAVs, 100-300 m,
    1-5 mrad, 0.5-2 m GPS).

Outputs (git-ignored): ``experiments/out/ch5/*.png``, ``table.json``, ``table.md``.

    python experiments/ch5_perception.py [--quick] [--outdir DIR]
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

OUT = pathlib.Path(__file__).resolve().parent / "out" / "ch5"
SPEED = 20.0  # UAV airspeed [m/s]
DT = 0.1  # sample time [s]
TILT = np.deg2rad(25.0)
SIGMA_P, SIGMA_PX, FOCAL = 1.0, 1.0, 1000.0


def _frames(curves, t):
    """Path frames [t u w]; the library RMF when available, else a level frame."""
    try:
        from phjax import rmf_frames  # written by the frames engineer

        return jax.vmap(rmf_frames)(curves, t)
    except ImportError:
        from phjax import hodograph

        tan = jax.vmap(hodograph)(curves, t)
        tan = tan / jnp.linalg.norm(tan, axis=-1, keepdims=True)
        u = jnp.cross(jnp.array([0.0, 0.0, 1.0]), tan)  # horizontal, left of t
        u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
        return jnp.stack([tan, u, jnp.cross(tan, u)], -1)


def _uav_paths(steps):
    from phjax import arc_length, evaluate, param_at_arc_length, spatial_hermite

    p0 = jnp.array([[-420.0, -160.0, 100.0], [-430.0, 170.0, 120.0]])
    p1 = jnp.array([[260.0, -60.0, 105.0], [250.0, 90.0, 100.0]])
    d0 = jnp.array([[600.0, 150.0, 0.0], [600.0, -150.0, 0.0]])
    d1 = jnp.array([[500.0, 250.0, 0.0], [500.0, -250.0, 0.0]])
    curves = spatial_hermite(p0, d0, p1, d1, angles=(0.0, 0.0))
    s = SPEED * DT * jnp.arange(steps)
    length = arc_length(curves)
    t = param_at_arc_length(curves, jnp.minimum(s[None], length[:, None]))
    pos = jax.vmap(evaluate)(curves, t)  # (uav, time, 3)
    return pos, _frames(curves, t), curves


def _target(steps):
    tt = DT * np.arange(steps)
    return np.stack([-60.0 + 4.0 * tt, 30.0 * np.sin(0.05 * tt), np.zeros_like(tt)], -1)


def scenario(quick=False, seed=0):
    """Trajectories, exact and noisy observations, triangulations and filter runs."""
    from phjax.perception import (
        PinholeCamera,
        camera_pose_from_frame,
        constant_velocity_model,
        in_field_of_view,
        init_from_fix,
        kalman_filter,
        pixel_to_bearing,
        project,
        rts_smoother,
        triangulate,
    )

    steps = 150 if quick else 300
    rng = np.random.default_rng(seed)
    pos, frames, _ = _uav_paths(steps)
    pos, frames = np.asarray(pos).transpose(1, 0, 2), np.asarray(frames).transpose(1, 0, 2, 3)
    cam = PinholeCamera.create(FOCAL, FOCAL, 640.0, 360.0, 1280, 720, max_range=800.0)
    yaw = np.deg2rad([25.0, -25.0])  # cameras panned towards the target's side
    R = camera_pose_from_frame(frames, TILT)
    # yaw the optical axis about world up by ``yaw`` (camera pan), an exact rotation
    cz, sz = np.cos(yaw), np.sin(yaw)
    Rz = np.stack([[[c, -s, 0], [s, c, 0], [0, 0, 1]] for c, s in zip(cz, sz, strict=True)])
    R = np.einsum("uij,tujk->tuik", Rz, np.asarray(R))
    q = _target(steps)
    uv, depth, _ = project(cam, R, pos, q[:, None])
    visible = np.asarray(in_field_of_view(cam, R, pos, q[:, None]))
    both = visible.all(-1)

    # (a) noise-free
    d_exact = pixel_to_bearing(cam, R, uv)
    exact = triangulate(pos, d_exact)
    err_a = np.asarray(exact.estimate) - q

    # (b) GPS + pixel noise -> weighted LS -> KF
    uv_n = np.asarray(uv) + SIGMA_PX * rng.standard_normal(np.shape(uv))
    c_n = pos + SIGMA_P * rng.standard_normal(pos.shape)
    d_n = pixel_to_bearing(cam, R, uv_n)
    fix = triangulate(c_n, d_n, mask=visible, position_sigma=SIGMA_P,
                      bearing_sigma=SIGMA_PX / FOCAL)
    mask = np.asarray(fix.valid)
    F, Q = constant_velocity_model(DT, accel_sigma=0.5, kind="dwna")
    k0 = int(np.argmax(mask))
    x0, P0 = init_from_fix(fix.estimate[k0], fix.covariance[k0], velocity_sigma=10.0)
    kf = kalman_filter(x0, P0, fix.estimate[k0 + 1:], fix.covariance[k0 + 1:],
                       transition=F, process_cov=Q, mask=mask[k0 + 1:])
    sm = rts_smoother(kf, transition=F, process_cov=Q)
    return {
        "time": DT * np.arange(steps), "uav": pos, "target": q, "visible": visible,
        "err_noise_free": np.where(both[:, None], err_a, np.nan),
        "err_ls": np.where(mask[:, None], np.asarray(fix.estimate) - q, np.nan),
        "sigma_ls": np.sqrt(np.diagonal(np.asarray(fix.covariance), axis1=-2, axis2=-1)),
        "fix_valid": mask, "kf_start": k0 + 1,
        "err_kf": np.asarray(kf.means[:, :3]) - q[k0 + 1:],
        "sigma_kf": np.sqrt(np.diagonal(np.asarray(kf.covs), axis1=-2, axis2=-1)[:, :3]),
        "err_rts": np.asarray(sm.means[:, :3]) - q[k0 + 1:],
        "condition": np.asarray(fix.condition),
    }


def monte_carlo(quick=False, seed=1):
    """RMSE / sqrt(tr CRLB) of the weighted LS over a grid of geometries."""
    from phjax.perception import triangulate, triangulation_crlb

    trials = 500 if quick else 10_000
    grid = [(n, r, sb, sp) for n in (2, 3, 4) for r in (100.0, 300.0)
            for sb, sp in ((1e-3, 0.5), (5e-3, 2.0))]
    if quick:
        grid = grid[::3]
    rng = np.random.default_rng(seed)
    nmax = 4
    C = np.zeros((len(grid), trials, nmax, 3))
    D = np.zeros_like(C)
    M = np.zeros((len(grid), 1, nmax), bool)
    SP, SB = np.zeros((len(grid), 1, 1)), np.zeros((len(grid), 1, 1))
    targets, bounds = [], []
    for g, (n, r, sb, sp) in enumerate(grid):
        q = np.array([800.0, -400.0, 0.0])
        xs = (np.arange(n) - (n - 1) / 2) * 50.0
        c = np.stack([xs, np.full(n, -np.sqrt(r**2 - 100.0**2)), np.full(n, 100.0)], -1) + q
        d = (q - c) / np.linalg.norm(q - c, axis=-1, keepdims=True)
        P = np.eye(3) - d[:, :, None] * d[:, None, :]
        dn = d + sb * np.einsum("nij,tnj->tni", P, rng.standard_normal((trials, n, 3)))
        C[g, :, :n] = c + sp * rng.standard_normal((trials, n, 3))
        D[g, :, :n] = dn / np.linalg.norm(dn, axis=-1, keepdims=True)
        D[g, :, n:] = [0.0, 0.0, 1.0]
        M[g, 0, :n], SP[g], SB[g] = True, sp, sb
        targets.append(q)
        bounds.append(np.asarray(triangulation_crlb(q, c, position_sigma=sp,
                                                    bearing_sigma=sb)))
    res = triangulate(C, D, mask=M, position_sigma=SP, bearing_sigma=SB)
    err = np.asarray(res.estimate) - np.array(targets)[:, None]
    mse = np.mean(np.sum(err**2, -1), -1)
    crlb = np.trace(np.array(bounds), axis1=-2, axis2=-1)
    pred = np.mean(np.trace(np.asarray(res.covariance), axis1=-2, axis2=-1), -1)
    rows = []
    for g, (n, r, sb, sp) in enumerate(grid):
        rows.append({"views": n, "range_m": r, "sigma_b_mrad": sb * 1e3, "sigma_p_m": sp,
                     "kappa": float(np.asarray(res.condition)[g, 0]),
                     "rmse_m": float(np.sqrt(mse[g])), "crlb_m": float(np.sqrt(crlb[g])),
                     "ratio": float(np.sqrt(mse[g] / crlb[g])),
                     "pred_over_emp": float(pred[g] / mse[g]),
                     "valid_frac": float(np.asarray(res.valid)[g].mean())})
    return {"trials": trials, "rows": rows}


def run(quick=False) -> dict:
    """Run the scenario and the Monte-Carlo table; returns plain arrays/dicts."""
    sc = scenario(quick)
    mc = monte_carlo(quick)
    ok = np.isfinite(sc["err_noise_free"][:, 0])
    tail = slice(len(sc["err_kf"]) // 3, None)
    summary = {
        "noise_free_max_err_m": float(np.nanmax(np.abs(sc["err_noise_free"]))),
        "steps_both_visible": int(ok.sum()), "steps": len(sc["time"]),
        "ls_rmse_m": float(np.sqrt(np.nanmean(np.sum(sc["err_ls"] ** 2, -1)))),
        "ls_pred_rmse_m": float(np.sqrt(np.mean(np.sum(sc["sigma_ls"][sc["fix_valid"]] ** 2,
                                                       -1)))),
        "kf_rmse_m": float(np.sqrt(np.mean(np.sum(sc["err_kf"][tail] ** 2, -1)))),
        "rts_rmse_m": float(np.sqrt(np.mean(np.sum(sc["err_rts"][tail] ** 2, -1)))),
        "mc_ratio_min": min(r["ratio"] for r in mc["rows"]),
        "mc_ratio_max": max(r["ratio"] for r in mc["rows"]),
    }
    return {"scenario": sc, "monte_carlo": mc, "summary": summary}


def plot(results, outdir=OUT):
    """Write the figures and the table to ``outdir``; returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir = pathlib.Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    sc, mc = results["scenario"], results["monte_carlo"]
    t = sc["time"]
    paths = []

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, col in enumerate(("tab:blue", "tab:orange")):
        ax.plot(sc["uav"][:, i, 0], sc["uav"][:, i, 1], color=col, label=f"UAV {i + 1}")
        seen = sc["visible"][:, i]
        ax.plot(sc["uav"][seen, i, 0], sc["uav"][seen, i, 1], ".", ms=2, color=col)
    ax.plot(sc["target"][:, 0], sc["target"][:, 1], "k-", lw=2, label="target")
    ax.set(xlabel="east [m]", ylabel="north [m]", aspect="equal",
           title="PH paths (dots: target in view)")
    ax.legend()
    paths.append(outdir / "paths.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    specs = [("err_noise_free", None, "noise-free reconstruction error [m]",
              "noise_free.png", t), ("err_ls", "sigma_ls", "weighted LS error [m]",
                                     "ls_errors.png", t),
             ("err_kf", "sigma_kf", "Kalman filter error [m]", "kf_errors.png",
              t[sc["kf_start"]:])]
    for key, sig, title, name, tt in specs:
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
        for j, ax in enumerate(axes):
            ax.plot(tt, sc[key][:, j], lw=1)
            if sig is not None:
                s = sc[sig][:, j] if key != "err_ls" else np.where(sc["fix_valid"],
                                                                   sc[sig][:, j], np.nan)
                ax.plot(tt, 3 * s, "r--", lw=0.8)
                ax.plot(tt, -3 * s, "r--", lw=0.8)
            ax.set_ylabel("xyz"[j])
        axes[0].set_title(title + (" (±3σ dashed)" if sig else ""))
        axes[-1].set_xlabel("time [s]")
        paths.append(outdir / name)
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)

    (outdir / "table.json").write_text(json.dumps({"summary": results["summary"], **mc},
                                                  indent=1))
    lines = ["| views | range m | σ_b mrad | σ_p m | κ | RMSE m | CRLB m | ratio | pred/emp |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in mc["rows"]:
        lines.append(f"| {r['views']} | {r['range_m']:.0f} | {r['sigma_b_mrad']:.0f} | "
                     f"{r['sigma_p_m']:.1f} | {r['kappa']:.0f} | {r['rmse_m']:.3f} | "
                     f"{r['crlb_m']:.3f} | {r['ratio']:.3f} | {r['pred_over_emp']:.3f} |")
    (outdir / "table.md").write_text("\n".join(lines) + "\n")
    paths += [outdir / "table.json", outdir / "table.md"]
    return paths


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--outdir", default=str(OUT))
    parser.add_argument("--precision", type=int, choices=(32, 64), default=64)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", args.precision == 64)
    results = run(quick=args.quick)
    plot(results, args.outdir)
    print(json.dumps(results["summary"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
