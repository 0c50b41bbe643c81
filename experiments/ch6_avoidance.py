"""Thesis chapter 6 (Table 6.1, figs 6.30–6.39): pop-up obstacle avoidance.

(a) Table 6.1: initial pose (14, 6, 60°), final pose (17, 40, 60°), square
    obstacle (10, 17)-(20, 27), κmax = 1/3, safety radius 1 m. The vehicle replans
    from the initial pose with the curvature of its initial path there (the
    thesis' chapter-2 interpolant, fig 6.30), by the three methods: curvature
    manipulation (figs 6.31–6.32), the thesis' intermediate pose (figs 6.33–6.36)
    and the gradient-tuned intermediate pose; beside the thesis' numbers.
(b) Seeded random pop-up cases in 2D and 3D: success rate (certified, and
    "G¹" = all but the two curvature-continuity margins), median length and energy
    per method.
(c) Straight legs: a vehicle flying straight at its goal 40 m ahead (both
    headings along the chord) with a square pop-up of half-size 1, 3 or 5 m
    ahead, centred on the leg or 0.5 m or 2 m to its side: per case and method,
    certified, G¹ and length over the chord; and the same in 3D (the leg at
    10 m altitude, a cube offset sideways and up; torsion 1, climb 30°).
(d) Near-straight legs: 60 seeded legs of 30-60 m in random directions, both
    headings within 5° of the chord, a box of half-sizes 1-5 m near the middle
    and up to 2 m to the side: how often each method succeeds.

Outputs (git-ignored): ``experiments/out/ch6/results.json``, ``paths.png``,
``curvature.png``, ``straight_legs.png`` (the 2D legs).

    python experiments/ch6_avoidance.py [--quick] [--outdir DIR]
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

OUT = pathlib.Path(__file__).resolve().parent / "out" / "ch6"
METHODS = ("curvature", "thesis", "gradient")
THESIS = {  # Table 6.1
    "curvature": {
        "length": 56.087,
        "energy": 9.5938,
        "iterations": "many",
        "curvature_limits": "violates",
    },
    "thesis": {
        "length": 28.9012 + 10.3651,
        "energy": 0.3602 + 0.1619,
        "iterations": "few",
        "curvature_limits": "obeys",
        "C1": [28.9012, 0.3602],
        "C2": [10.3651, 0.1619],
    },
}


def _table_case():
    import jax.numpy as jnp

    from phjax import Obstacle, Pose
    from phjax.avoidance import AvoidanceLimits, FlightState
    from phjax.planning._costs import end_curvature_vectors
    from phjax.planning._scenario import Scenario, Vehicle

    start = Pose.from_heading((14.0, 6.0), 60.0)
    goal = Pose.from_heading((17.0, 40.0), 60.0)
    box = Obstacle("box", min=(10.0, 17.0), max=(20.0, 27.0))
    lim = AvoidanceLimits(max_curvature=1 / 3, safety_radius=1.0)
    from phjax.avoidance import hermite_plan

    sc = Scenario("t61", 2, (Vehicle("UAV1", start, goal, 1 / 3, np.inf, 1.0, 2.0),))
    curves, _ = hermite_plan(sc)
    k0 = np.asarray(end_curvature_vectors(curves)[0][0, 0])
    state = FlightState(np.asarray(start.position), np.asarray(start.direction), k0)
    del jnp
    return state, goal, box, lim, curves


def _row(r):
    return {
        "length": r.length,
        "energy": r.energy,
        "segment_length": r.segment_length.tolist(),
        "segment_energy": r.segment_energy.tolist(),
        "iterations": r.iterations,
        "max_curvature": r.max_curvature,
        "obeys_curvature_bound": r.margins["curvature"] >= 0,
        "clearance": r.margins["clearance"] + 1.0,
        "feasible": r.feasible,
        "feasible_g1": r.feasible_g1,
        "route": r.route,
        "solve_time_s": r.solve_time_s,
        "control_points": np.asarray(r.curves.control_points)[r.segment_mask].tolist(),
    }


def _random_cases(dim, n, seed):
    from phjax import Obstacle, Pose
    from phjax.avoidance import AvoidanceLimits

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        h0, h1 = rng.uniform(-35, 35, 2)
        dist = rng.uniform(32, 45)
        bend = rng.uniform(-15, 15)
        gx, gy = dist * np.cos(np.radians(bend)), dist * np.sin(np.radians(bend))
        mid = np.array([gx, gy]) * rng.uniform(0.4, 0.6)
        mid = mid + rng.uniform(-3, 3, 2)
        half = rng.uniform(2.0, 5.0, 2)
        if dim == 2:
            s = Pose.from_heading((0.0, 0.0), h0)
            g = Pose.from_heading((gx, gy), h1)
            box = Obstacle("box", min=tuple(mid - half), max=tuple(mid + half))
            lim = AvoidanceLimits(max_curvature=1 / 3, safety_radius=1.0)
        else:
            z = 10.0
            s = Pose.from_heading((0.0, 0.0, z), h0, 0.0)
            g = Pose.from_heading((gx, gy, z + rng.uniform(-3, 3)), h1, 0.0)
            hz = rng.uniform(2.0, 5.0)
            zc = z + rng.uniform(-2, 2)
            box = Obstacle(
                "box", min=(*(mid - half), zc - hz), max=(*(mid + half), zc + hz)
            )
            lim = AvoidanceLimits(
                max_curvature=1 / 3,
                safety_radius=1.0,
                max_torsion=1.0,
                max_climb_deg=30.0,
            )
        out.append((s, g, box, lim))
    return out


def _straight_leg_cases(quick: bool, dim: int = 2):
    """2D: a square pop-up of half-size ``w`` at y = 20, ``off`` to the side;
    3D: the leg at 10 m altitude and a cube offset ``off`` sideways and up."""
    from phjax import Obstacle, Pose
    from phjax.avoidance import AvoidanceLimits

    if dim == 2:
        s = Pose.from_heading((16.0, 0.0), 90.0)
        g = Pose.from_heading((16.0, 40.0), 90.0)
        lim = AvoidanceLimits(max_curvature=1 / 3, safety_radius=1.0)
    else:
        s = Pose.from_heading((16.0, 0.0, 10.0), 90.0, 0.0)
        g = Pose.from_heading((16.0, 40.0, 10.0), 90.0, 0.0)
        lim = AvoidanceLimits(max_curvature=1 / 3, safety_radius=1.0,
                              max_torsion=1.0, max_climb_deg=30.0)
    grid = [(3.0, 0.0)] if quick else [
        (w, off) for w in (1.0, 3.0, 5.0) for off in (0.0, 0.5, 2.0)
    ]

    def box(w, off):
        c = (16 + off, 20.0, 10 + off)[:dim]
        return Obstacle("box", min=tuple(x - w for x in c),
                        max=tuple(x + w for x in c))

    return [(w, off, s, g, box(w, off), lim) for w, off in grid]


def _straight_legs(quick: bool, dim: int = 2) -> dict:
    """Batch (c): one row per case, ``{method: [certified, G1, length / chord]}``
    plus the box and every method's control points (``paths``) for the figure."""
    from phjax.avoidance import replan_avoidance

    rows = []
    for w, off, s, g, box, lim in _straight_leg_cases(quick, dim):
        row = {"half_size": w, "offset": off, "box": [list(box.min), list(box.max)],
               "paths": {}}
        chord = float(np.linalg.norm(np.subtract(g.position, s.position)))
        for m in METHODS:
            r = replan_avoidance(s, g, [box], lim, method=m)
            row[m] = [bool(r.feasible), bool(r.feasible_g1), r.length / chord]
            row["paths"][m] = np.asarray(r.curves.control_points)[
                np.asarray(r.segment_mask)].tolist()
        rows.append(row)
    return {
        "cases": rows,
        "certified": {m: sum(r[m][0] for r in rows) for m in METHODS},
        "certified_g1": {m: sum(r[m][1] for r in rows) for m in METHODS},
        "gradient_where_thesis_g1": all(
            r["gradient"][0] for r in rows if r["thesis"][1]
        ),
    }


def _near_straight(quick: bool, n: int = 60, seed: int = 11) -> dict:
    """Batch (d): legs of 30-60 m in random directions, both headings within
    5° of the chord, a box of half-sizes 1-5 m at 0.4-0.6 of the leg and up to
    2 m to its side: gradient certified, thesis G¹, length over the chord."""
    from phjax import Obstacle, Pose
    from phjax.avoidance import AvoidanceLimits, replan_avoidance

    rng = np.random.default_rng(seed)
    lim = AvoidanceLimits(max_curvature=1 / 3, safety_radius=1.0)
    rows = []
    for _ in range(1 if quick else n):
        length, ang = rng.uniform(30, 60), rng.uniform(0, 360)
        u = np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
        p0 = rng.uniform(-50, 50, 2)
        h0, h1 = ang + rng.uniform(-5, 5, 2)
        c = p0 + rng.uniform(0.4, 0.6) * length * u
        c = c + rng.uniform(-2, 2) * np.array([-u[1], u[0]])
        half = rng.uniform(1, 5, 2)
        box = Obstacle("box", min=tuple(c - half), max=tuple(c + half))
        s = Pose.from_heading(tuple(p0), h0)
        g = Pose.from_heading(tuple(p0 + length * u), h1)
        r = replan_avoidance(s, g, [box], lim)
        t = replan_avoidance(s, g, [box], lim, method="thesis")
        rows.append((r.feasible, r.length / length, t.feasible_g1, r.escalated))
    a = np.array(rows, float)
    ok, tg = a[:, 0] > 0, a[:, 2] > 0
    return {
        "cases": len(rows),
        "gradient_certified": int(ok.sum()),
        "thesis_g1": int(tg.sum()),
        "gradient_where_thesis_g1": bool(np.all(ok[tg])),
        "escalated": int((a[:, 3] > 0).sum()),
        "ratio_median": float(np.median(a[ok, 1])) if ok.any() else None,
        "ratio_max": float(a[ok, 1].max()) if ok.any() else None,
    }


def run(quick: bool = False) -> dict:
    """Table 6.1 by the three methods, the random batches and the straight
    legs."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from phjax.avoidance import replan_avoidance

    state, goal, box, lim, initial = _table_case()
    table = {
        m: _row(replan_avoidance(state, goal, [box], lim, method=m)) for m in METHODS
    }
    batches = {}
    n = 2 if quick else 40
    for dim in (2,) if quick else (2, 3):  # quick: a 2D smoke run
        cases = _random_cases(dim, n, seed=dim)
        rows = {m: [] for m in METHODS}
        for s, g, b, lm in cases:
            for m in METHODS:
                r = replan_avoidance(s, g, [b], lm, method=m)
                rows[m].append(
                    (r.feasible, r.feasible_g1, r.length, r.energy, r.escalated)
                )
        summ = {}
        for m in METHODS:
            a = np.array(rows[m], dtype=float)
            ok = a[:, 0] > 0
            summ[m] = {
                "success_rate": float(ok.mean()),
                "success_rate_g1": float((a[:, 1] > 0).mean()),
                "median_length": float(np.median(a[ok, 2])) if ok.any() else None,
                "median_energy": float(np.median(a[ok, 3])) if ok.any() else None,
                # gradient: share of cases whose quick pass did not certify
                "escalated_rate": float(a[:, 4].mean()),
            }
        g_ok = np.array([r[0] for r in rows["gradient"]])
        t_ok = np.array([r[1] for r in rows["thesis"]])
        summ["gradient_where_thesis_g1"] = (
            bool(np.all(g_ok[t_ok])) if t_ok.any() else None
        )
        both = g_ok & t_ok
        if both.any():
            e_g = np.array([r[3] for r in rows["gradient"]])[both]
            e_t = np.array([r[3] for r in rows["thesis"]])[both]
            summ["median_energy_both"] = {
                "gradient": float(np.median(e_g)),
                "thesis": float(np.median(e_t)),
            }
        summ["cases"] = n
        batches[f"{dim}d"] = summ
    return {
        "table_6_1": table,
        "thesis_table_6_1": THESIS,
        "random": batches,
        "straight_legs": _straight_legs(quick),
        "straight_legs_3d": None if quick else _straight_legs(quick, dim=3),
        "near_straight": _near_straight(quick),
        "initial_control_points": np.asarray(initial.control_points)[0, 0].tolist(),
    }


def _bezier(cp, t):
    from math import comb

    cp = np.asarray(cp)
    n = cp.shape[0] - 1
    b = np.stack([comb(n, k) * (1 - t) ** (n - k) * t**k for k in range(n + 1)], -1)
    return b @ cp


def plot(results: dict, outdir=OUT) -> list[str]:
    """Paths (figs 6.30–6.36), curvature profiles with the bound (6.37–6.39)
    and the straight legs of batch (c)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mp
    import matplotlib.pyplot as plt

    outdir = pathlib.Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0, 1, 300)
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.add_patch(mp.Rectangle((10, 17), 10, 10, color="tab:red", alpha=0.4))
    p = _bezier(results["initial_control_points"], t)
    ax.plot(p[:, 0], p[:, 1], "k:", label="initial path (fig 6.30)")
    for m, row in results["table_6_1"].items():
        pts = np.concatenate([_bezier(c, t) for c in row["control_points"]])
        ax.plot(
            pts[:, 0],
            pts[:, 1],
            label=f"{m}: {row['length']:.2f} m, E {row['energy']:.3f}",
        )
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    f1 = outdir / "paths.png"
    fig.savefig(f1, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for m, row in results["table_6_1"].items():
        ks = []
        for c in row["control_points"]:
            c = np.asarray(c)
            d1 = 5 * np.diff(c, axis=0)
            d2 = 4 * np.diff(d1, axis=0)
            r1 = _bezier(d1, t)
            r2 = _bezier(d2, t)
            ks.append(
                (r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0])
                / np.linalg.norm(r1, axis=1) ** 3
            )
        k = np.concatenate(ks)
        ax.plot(np.linspace(0, len(ks), k.size), k, label=m)
    ax.axhline(1 / 3, color="r", ls=":")
    ax.axhline(-1 / 3, color="r", ls=":")
    ax.set_ylim(-1.5, 1.5)
    ax.set_xlabel("segment + parameter")
    ax.set_ylabel("signed curvature [1/m]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    f2 = outdir / "curvature.png"
    fig.savefig(f2, dpi=110)
    plt.close(fig)
    legs = results["straight_legs"]["cases"]
    cols = min(3, len(legs))
    rows = -(-len(legs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 3.4 * rows),
                             squeeze=False)
    for ax, row in zip(axes.ravel(), legs, strict=False):
        (x0, y0), (x1, y1) = row["box"]
        ax.add_patch(mp.Rectangle((x0, y0), x1 - x0, y1 - y0, color="tab:red",
                                  alpha=0.4))
        for m in METHODS:
            pts = np.concatenate([_bezier(c, t) for c in row["paths"][m]])
            ok = "certified" if row[m][0] else "G1" if row[m][1] else "fails"
            ax.plot(pts[:, 0], pts[:, 1], lw=1.2,
                    label=f"{m}: {ok}, {row[m][2]:.3f}")
        ax.set_title(f"half-size {row['half_size']:g} m, offset {row['offset']:g} m",
                     fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlim(4, 28)
        ax.set_ylim(-1, 41)
        ax.legend(fontsize=5.5, loc="lower left")
    for ax in axes.ravel()[len(legs):]:
        ax.set_visible(False)
    fig.suptitle("pop-up ahead of a straight leg (length / chord)", fontsize=9)
    fig.tight_layout()
    f3 = outdir / "straight_legs.png"
    fig.savefig(f3, dpi=130)
    plt.close(fig)
    return [str(f1), str(f2), str(f3)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--outdir", default=str(OUT))
    args = ap.parse_args(argv)
    res = run(quick=args.quick)
    out = pathlib.Path(args.outdir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(res, indent=2, default=float))
    plot(res, out)
    for m, row in res["table_6_1"].items():
        print(
            f"{m:9s} L {row['length']:.4f} E {row['energy']:.4f} it "
            f"{row['iterations']} kmax {row['max_curvature']:.4f} clear "
            f"{row['clearance']:.4f} feasible {row['feasible']} "
            f"(G1 {row['feasible_g1']})"
        )
    print(json.dumps(res["random"], indent=1))
    for key, dim in (("straight_legs", 2), ("straight_legs_3d", 3)):
        legs = res[key]
        if legs is None:
            continue
        for row in legs["cases"]:
            print(
                f"{dim}D straight leg, box half-size {row['half_size']:g} m, offset "
                f"{row['offset']:g} m: "
                + ", ".join(
                    f"{m} "
                    f"{'certified' if row[m][0] else 'G1' if row[m][1] else 'fails'}"
                    f" {row[m][2]:.3f} x chord"
                    for m in METHODS
                )
            )
        print(key, json.dumps({k: v for k, v in legs.items() if k != "cases"}))
    print("near_straight", json.dumps(res["near_straight"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
