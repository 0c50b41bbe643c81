"""Thesis figs 4.5–4.8: a spatial PH path with an inflection, Frenet vs RMF frames.

The thesis (§4.4) plans from the pose ``(0, 0, 0, θ=45°, φ=70.5°)`` to
``(0.06, 2.53, 3.4, θ=53.1°, φ=94.45°)`` (θ azimuth in xy from +x, φ polar angle
from +z: ``direction_from_angles(θ, φ, convention="thesis")``) and shows the
curvature falling from about 1.4 to zero at mid-path (fig 4.6), the Frenet frame
flipping there (fig 4.7) and the rotation-minimising frame not flipping (fig 4.8).

Choices (documented, see SPEC_PH §11 and §9):

* End-derivative magnitude = the chord ``|p1 - p0|`` (4.238), the natural length
  unit. With it the thesis member ``angles=(0, 0)`` reproduces the profile of
  fig 4.6 (``κ(0) ≈ 1.29``, peak ≈ 1.42, a dip at ``t ≈ 0.48``), but a generic
  space curve has no exact inflection: the dip is ``κ_min ≈ 0.023`` (a
  *near*-inflection, where the Frenet frame spins by almost π very quickly).
* An exact inflection (``r' x r'' = 0``) is codimension one in the family, so we
  keep ``Δ1 = 0`` (the thesis' ``φ0 = φ1``) and solve for ``(t*, Δ2)`` by
  Gauss–Newton on ``(r' x r'')/|r'|^3 = 0``: ``Δ2 ≈ 0.118`` rad, ``t* ≈ 0.478``
  (the thesis reports mid-path, "t = 50" of 100). This member is drawn in the
  figures; both members' numbers are returned.

Run ``python experiments/ch4_frames.py [--quick] [--outdir DIR]``; PNGs go to
``experiments/out/ch4/``.
"""

from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np

NAME = "ch4"
DEFAULT_OUTDIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out", NAME)

START = (0.0, 0.0, 0.0, 45.0, 70.5)  # x, y, z, θ (deg), φ (deg)
GOAL = (0.06, 2.53, 3.4, 53.1, 94.45)


def _problem(jnp, phjax):
    d2r = math.pi / 180
    p0 = jnp.asarray(START[:3])
    p1 = jnp.asarray(GOAL[:3])
    chord = jnp.linalg.norm(p1 - p0)
    d0 = phjax.direction_from_angles(
        START[3] * d2r, START[4] * d2r, magnitude=chord, convention="thesis"
    )
    d1 = phjax.direction_from_angles(
        GOAL[3] * d2r, GOAL[4] * d2r, magnitude=chord, convention="thesis"
    )
    return p0, d0, p1, d1, chord


def _solve_inflection(jax, jnp, phjax, p0, d0, p1, d1, t_guess, iters):
    """Gauss–Newton on ``(r' x r'')(t*)/|r'|^3 = 0`` for ``(t*, Δ2)`` at ``Δ1 = 0``."""

    def residual(x):
        t, delta2 = x[0], x[1]
        c = phjax.spatial_hermite(p0, d0, p1, d1, angles=(jnp.zeros(()), delta2))
        r1 = phjax.evaluate(c, t[None], derivative=1)[0]
        r2 = phjax.evaluate(c, t[None], derivative=2)[0]
        return jnp.cross(r1, r2) / jnp.linalg.norm(r1) ** 3

    @jax.jit
    def solve(x0):
        def step(_, x):
            jac = jax.jacfwd(residual)(x)
            dx = jnp.linalg.lstsq(jac, -residual(x))[0]
            return x + dx

        x = jax.lax.fori_loop(0, iters, step, x0)
        return x, residual(x)

    return solve(jnp.asarray([t_guess, 0.0]))


def run(quick: bool = False) -> dict:
    """Build both members, their curvature, Frenet frames and RMFs.

    Args:
        quick: fewer samples (smoke test).

    Returns:
        Dict of NumPy arrays and floats: ``t``, ``points``, ``curvature``,
        ``curvature_thesis`` (member (0, 0)), ``frenet``, ``rmf`` (exact-inflection
        member, ``(M, 3, 3)``), ``frenet_rmf_angle`` (angle of the Frenet normal
        from the RMF ``e2`` along the path), ``inflection_t``, ``delta2``,
        ``flip_deg`` (Frenet normal turn across the inflection, ``t* ± 1e-3``),
        ``rmf_turn_deg`` (same for the RMF ``e2``), thesis-member numbers
        ``thesis_kappa_min``, ``thesis_kappa_min_t``, ``thesis_frenet_turn_deg``
        (Frenet normal turn across ``t* ± 0.05``), ``magnitude``.
    """
    import jax
    import jax.numpy as jnp

    import phjax

    num = 41 if quick else 201
    p0, d0, p1, d1, chord = _problem(jnp, phjax)

    # the thesis member (0, 0): near-inflection
    thesis = phjax.spatial_hermite(p0, d0, p1, d1, angles=(0.0, 0.0))
    t_fine = jnp.linspace(0.0, 1.0, 2001)
    kappa_fine = np.asarray(phjax.curvature(thesis, t_fine))
    i_min = int(np.argmin(kappa_fine))
    t_guess = float(t_fine[i_min])

    # exact-inflection member (Δ1 = 0, Δ2 solved)
    x, res = _solve_inflection(jax, jnp, phjax, p0, d0, p1, d1, t_guess, 30)
    t_star, delta2 = float(x[0]), float(x[1])
    curve = phjax.spatial_hermite(p0, d0, p1, d1, angles=(0.0, delta2))

    t = jnp.linspace(0.0, 1.0, num)
    points = np.asarray(phjax.evaluate(curve, t))
    frenet, singular = phjax.frenet_frames(curve, t)
    rmf = phjax.rmf_frames(curve, t)
    n, e2, e3 = frenet[..., 1], rmf[..., 1], rmf[..., 2]
    frenet_rmf_angle = np.unwrap(np.arctan2(np.sum(n * e3, -1), np.sum(n * e2, -1)))

    def turn_deg(fn, c, t0, dt):
        f = fn(c, jnp.asarray([t0 - dt, t0 + dt]))
        f = f[0] if isinstance(f, tuple) else f
        a, b = f[0, :, 1], f[1, :, 1]
        sin_ang = float(jnp.linalg.norm(jnp.cross(a, b)))
        return math.degrees(math.atan2(sin_ang, float(a @ b)))

    flip = turn_deg(phjax.frenet_frames, curve, t_star, 1e-3)
    rmf_turn = turn_deg(phjax.rmf_frames, curve, t_star, 1e-3)
    thesis_turn = turn_deg(phjax.frenet_frames, thesis, t_guess, 0.05)
    thesis_rmf_turn = turn_deg(phjax.rmf_frames, thesis, t_guess, 0.05)

    return {
        "t": np.asarray(t),
        "points": points,
        "curvature": np.asarray(phjax.curvature(curve, t)),
        "curvature_thesis": np.asarray(phjax.curvature(thesis, t)),
        "frenet": np.asarray(frenet),
        "frenet_singular": np.asarray(singular),
        "rmf": np.asarray(rmf),
        "frenet_rmf_angle": frenet_rmf_angle,
        "magnitude": float(chord),
        "inflection_t": t_star,
        "delta2": delta2,
        "inflection_residual": float(jnp.linalg.norm(res)),
        "flip_deg": flip,
        "rmf_turn_deg": rmf_turn,
        "thesis_kappa_min": float(kappa_fine[i_min]),
        "thesis_kappa_min_t": t_guess,
        "thesis_kappa_start": float(kappa_fine[0]),
        "thesis_kappa_max": float(kappa_fine.max()),
        "thesis_frenet_turn_deg": thesis_turn,
        "thesis_rmf_turn_deg": thesis_rmf_turn,
    }


def _triads(ax, points, frames, every, scale, labels):
    colors = ("tab:red", "tab:green", "tab:blue")
    idx = np.arange(0, len(points), every)
    for j, (col, lab) in enumerate(zip(colors, labels, strict=True)):
        v = frames[idx, :, j]
        ax.quiver(
            points[idx, 0],
            points[idx, 1],
            points[idx, 2],
            v[:, 0],
            v[:, 1],
            v[:, 2],
            length=scale,
            color=col,
            linewidth=1.0,
            label=lab,
        )


def _path_axes(plt, results, title):
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    p = results["points"]
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="k", linewidth=1.5)
    k = int(np.argmin(np.abs(results["t"] - results["inflection_t"])))
    label = f"inflection t={results['inflection_t']:.3f}"
    ax.scatter(*p[k], color="m", s=30, label=label)
    lo, hi = p.min(0), p.max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + 0.4
    ax.set_xlim(centre[0] - half, centre[0] + half)  # equal scales: honest angles
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.set_title(title)
    return fig, ax


def plot(results: dict, outdir: str) -> list[str]:
    """Write figs 4.5–4.8 (and the Frenet-vs-RMF angle) as PNGs into ``outdir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    paths = []
    every = max(1, len(results["t"]) // 20)
    scale = 0.35

    fig, ax = _path_axes(plt, results, "Fig 4.5: path with an inflection")
    ax.legend(loc="upper left")
    paths.append(os.path.join(outdir, "fig4_5_path.png"))

    fig2, ax2 = plt.subplots(figsize=(6.5, 4))
    ax2.plot(results["t"], np.abs(results["curvature"]), label="|κ|, Δ2 solved (exact)")
    ax2.plot(
        results["t"],
        np.abs(results["curvature_thesis"]),
        "--",
        label="|κ|, thesis member (0, 0)",
    )
    ax2.axvline(results["inflection_t"], color="m", linewidth=0.8)
    ax2.set_xlabel("t")
    ax2.set_ylabel("|κ|  [1/length]")
    ax2.set_title("Fig 4.6: curvature profile")
    ax2.legend()
    paths.append(os.path.join(outdir, "fig4_6_curvature.png"))

    fig3, ax3 = _path_axes(plt, results, "Fig 4.7: Frenet frames (flip at inflection)")
    _triads(ax3, results["points"], results["frenet"], every, scale, ("t", "n", "b"))
    ax3.legend(loc="upper left")
    paths.append(os.path.join(outdir, "fig4_7_frenet.png"))

    fig4, ax4 = _path_axes(plt, results, "Fig 4.8: rotation-minimising frames")
    _triads(ax4, results["points"], results["rmf"], every, scale, ("t", "e2", "e3"))
    ax4.legend(loc="upper left")
    paths.append(os.path.join(outdir, "fig4_8_rmf.png"))

    fig5, ax5 = plt.subplots(figsize=(6.5, 4))
    ax5.plot(results["t"], np.degrees(results["frenet_rmf_angle"]))
    ax5.axvline(results["inflection_t"], color="m", linewidth=0.8)
    ax5.set_xlabel("t")
    ax5.set_ylabel("angle of n from e2  [deg]")
    ax5.set_title("Frenet normal relative to the RMF: a π jump at the inflection")
    paths.append(os.path.join(outdir, "frenet_vs_rmf_angle.png"))

    for f, path in zip((fig, fig2, fig3, fig4, fig5), paths, strict=True):
        f.tight_layout()
        f.savefig(path, dpi=120)
        plt.close(f)
    return paths


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples")
    parser.add_argument("--outdir", default=DEFAULT_OUTDIR)
    parser.add_argument("--precision", type=int, choices=(32, 64), default=64)
    args = parser.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", args.precision == 64)
    results = run(quick=args.quick)
    paths = plot(results, args.outdir)
    summary = {k: round(v, 6) for k, v in results.items() if isinstance(v, float)}
    summary["figures"] = paths
    print(
        f"inflection at t* = {results['inflection_t']:.6f} (Δ1 = 0, "
        f"Δ2 = {results['delta2']:.6f} rad, magnitude = chord = "
        f"{results['magnitude']:.4f}); Frenet normal flips by "
        f"{results['flip_deg']:.2f}° across t* ± 1e-3, RMF e2 turns by "
        f"{results['rmf_turn_deg']:.4f}°"
    )
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
