"""Dubins benchmark: how close are phjax's certified PH paths to the shortest
possible path with the same curvature bound?

Random planar pose pairs in a 50 m box, turning radius 3 m (kappa_max = 1/3). For
each pair, phjax plans a single vehicle (one batched ``plan_swarms`` call over
1-vehicle scenarios, intermediate poses allowed); then the exact maximum
curvature of every segment is re-checked with :func:`phjax.max_curvature`, and
chains of several segments must be curvature-continuous at their joints (a C¹
chain of PH quintics has curvature jumps there unless the planner matched them).
A pair counts as certified when the planner certified it, ``|kappa| <= 1/3``
holds exactly and the curvature is continuous. The Dubins
length (our own six-word solver) is the lower bound on the length of *any* path
with ``|kappa| <= 1/3``; phjax's paths are also curvature-continuous (Dubins paths
are not), so the ratio is at least 1.

Output: one JSON line (median, p95, max ratio, fraction certified, timings) and
``experiments/out/dubins/{results.json, ratio_hist.png, examples.png}``.

Targets (issue 4): median ratio <= 1.05, 95th percentile <= 1.15, 100% certified.

Usage: ``python experiments/dubins_benchmark.py [--quick] [--num N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

OUTDIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out", "dubins")
BOX = 50.0
RHO = 3.0


def _api():
    """The public names this script uses (phjax's top level once exported)."""
    try:
        from phjax import (  # type: ignore[attr-defined]
            PHQuintic,
            PlanConfig,
            Scenario,
            curvature,
            dubins_shortest_path,
            max_curvature,
            plan_swarms,
            sample_dubins,
        )
    except ImportError:  # before the lead exports the planner names
        from phjax import PHQuintic, curvature, max_curvature
        from phjax.planning._dubins import dubins_shortest_path, sample_dubins
        from phjax.planning._scenario import Scenario
        from phjax.planning._swarm import PlanConfig, plan_swarms
    return dict(
        PHQuintic=PHQuintic,
        curvature=curvature,
        PlanConfig=PlanConfig,
        Scenario=Scenario,
        dubins_shortest_path=dubins_shortest_path,
        max_curvature=max_curvature,
        plan_swarms=plan_swarms,
        sample_dubins=sample_dubins,
    )


def random_pose_pairs(num: int, seed: int, *, box: float = BOX, min_chord=1e-3):
    """``num`` (start, goal) pose pairs ``(x, y, heading)``, uniform in the box."""
    rng = np.random.default_rng(seed)
    starts = np.c_[rng.uniform(0, box, (num, 2)), rng.uniform(-np.pi, np.pi, num)]
    goals = np.c_[rng.uniform(0, box, (num, 2)), rng.uniform(-np.pi, np.pi, num)]
    close = np.linalg.norm(goals[:, :2] - starts[:, :2], axis=-1) < min_chord
    goals[close, 0] += 1.0
    return starts, goals


def _scenario(api, i, start, goal):
    def pose(p):
        return {
            "position": [float(p[0]), float(p[1])],
            "heading_deg": float(np.degrees(p[2])),
        }

    return api["Scenario"].from_dict(
        {
            "name": f"dubins-{i}",
            "dimension": 2,
            "defaults": {
                "max_curvature": 1.0 / RHO,
                "safety_radius": 1.0,
                "speed": 15.0,
            },
            "vehicles": [{"name": "uav", "start": pose(start), "goal": pose(goal)}],
            "options": {"equal_length": False},
        },
        source=f"dubins pair {i}",
    )


def run(
    quick: bool = False,
    *,
    num: int | None = None,
    seed: int = 0,
    energy_weight: float | None = None,
    max_segments: int | None = None,
    framing: str = "swarms",
) -> dict:
    """Plan every pose pair with phjax and compare with the Dubins length.

    Args:
        quick: 20 pairs (smoke test) instead of 200.
        num: number of pairs (overrides ``quick``).
        seed: seed of the pose pairs.
        energy_weight: the planner's bending-energy weight (None: the default;
            0 asks for the shortest certified path, which is what Dubins
            measures).
        max_segments: most PH quintic segments per path (None: the scenario
            default; 1 allows single segments only).
        framing: ``"swarms"``: one one-vehicle scenario per pair, all in one
            ``plan_swarms`` call; ``"scenario"``: one scenario holding every
            pair as a vehicle (pair ``i`` translated to its own 200 m cell, so
            no two can interact; no equal arrival), one ``plan_swarm`` call.

    Returns:
        dict of arrays: ``starts``, ``goals`` ``(N, 3)``, ``dubins_length``,
        ``dubins_word``, ``ph_length``, ``ph_max_curvature``, ``segments``,
        ``certified`` ``(N,)``, ``ratio`` ``(N,)`` (NaN where not certified), and
        summary scalars (``median``, ``p95``, ``max``, ``certified_fraction``,
        ``solve_s``, ``compile_s``).
    """
    import jax.numpy as jnp

    api = _api()
    n = num if num is not None else (20 if quick else 200)
    starts, goals = random_pose_pairs(n, seed)
    dub = api["dubins_shortest_path"](starts, goals, RHO)
    d_len = np.asarray(dub.length)

    kw = {} if energy_weight is None else {"energy_weight": energy_weight}
    if max_segments is not None:
        kw["max_segments"] = max_segments
    config = api["PlanConfig"](seed=seed, **kw)
    t0 = time.perf_counter()
    if framing == "scenario":
        offsets = 200.0 * np.c_[np.arange(n) % 20, np.arange(n) // 20, np.zeros(n)]
        one = [
            _scenario(api, i, s + o, g + o)
            for i, (s, g, o) in enumerate(zip(starts, goals, offsets, strict=True))
        ]
        d = one[0].to_dict()
        d["name"] = "dubins-pairs"
        d["vehicles"] = [
            dict(x.to_dict()["vehicles"][0], name=f"uav{i}") for i, x in enumerate(one)
        ]
        r = api["plan_swarms"]([api["Scenario"].from_dict(d)], config=config)[0]
        wall = time.perf_counter() - t0
        c = r.certificate
        ph_len = np.asarray(r.length, dtype=float)
        feasible = (
            (c.curvature_margin[:n] >= 0)
            & (c.clearance_margin[:n] >= 0)
            & (c.continuity_margin[:n] >= 0)
        )
        control_points = (
            np.asarray(r.curves.control_points) - offsets[:, None, None, :2]
        )
        preimage = np.asarray(r.curves.preimage)
        segment_mask = np.asarray(r.segment_mask, dtype=bool)
        results = [r]
    else:
        scenarios = [
            _scenario(api, i, s, g)
            for i, (s, g) in enumerate(zip(starts, goals, strict=True))
        ]
        results = api["plan_swarms"](scenarios, config=config)
        wall = time.perf_counter() - t0
        ph_len = np.array([float(r.length[0]) for r in results])
        feasible = np.array([bool(r.feasible) for r in results])
        control_points = np.stack(
            [np.asarray(r.curves.control_points)[0] for r in results]
        )
        preimage = np.stack([np.asarray(r.curves.preimage)[0] for r in results])
        segment_mask = np.stack(
            [np.asarray(r.segment_mask, dtype=bool)[0] for r in results]
        )
    # independent re-checks on all curves at once, (N, K) segments:
    # the exact maximum |kappa| per segment and curvature continuity at joints
    curves = api["PHQuintic"](jnp.asarray(control_points), jnp.asarray(preimage))
    km = np.asarray(api["max_curvature"](curves))  # (N, K)
    kmax = np.max(np.where(segment_mask, km, 0.0), axis=-1)
    nseg = segment_mask.sum(-1)
    ends = np.asarray(api["curvature"](curves, jnp.asarray([0.0, 1.0])))  # (N, K, 2)
    joint = segment_mask[:, 1:] & segment_mask[:, :-1]
    jump = np.where(joint, np.abs(ends[:, 1:, 0] - ends[:, :-1, 1]), 0.0)
    kappa_jump = jump.max(-1) if jump.shape[-1] else np.zeros(n)
    continuous = kappa_jump <= 1e-6 * (1.0 / RHO)
    bounded = kmax <= (1.0 / RHO) * (1 + 1e-9)
    certified = feasible & bounded & continuous & np.isfinite(ph_len)
    ratio = np.where(certified, ph_len / d_len, np.nan)
    ok = ratio[certified]
    timing = results[0].timing if results else {"compile": 0.0, "solve": 0.0}
    return dict(
        starts=starts,
        goals=goals,
        dubins_length=d_len,
        dubins_word=np.asarray(dub.word),
        ph_length=ph_len,
        ph_max_curvature=kmax,
        kappa_jump=kappa_jump,
        planner_feasible=feasible,
        curvature_continuous=continuous,
        segments=nseg,
        control_points=control_points,
        segment_mask=segment_mask,
        certified=certified,
        ratio=ratio,
        median=float(np.median(ok)) if ok.size else float("nan"),
        p95=float(np.percentile(ok, 95)) if ok.size else float("nan"),
        max=float(np.max(ok)) if ok.size else float("nan"),
        min=float(np.min(ok)) if ok.size else float("nan"),
        certified_fraction=float(np.mean(certified)),
        planner_feasible_fraction=float(np.mean(feasible)),
        continuous_fraction=float(np.mean(continuous)),
        num_pairs=n,
        compile_s=float(timing["compile"]),
        solve_s=float(timing["solve"]),
        wall_s=float(wall),
        seed=seed,
        energy_weight=float(config.energy_weight),
        max_segments=int(segment_mask.shape[-1]),
        framing=framing,
    )


def summary(results: dict) -> dict:
    """The one-line JSON record of a run."""
    import jax

    keys = (
        "planner_feasible_fraction",
        "continuous_fraction",
        "num_pairs",
        "median",
        "p95",
        "max",
        "min",
        "certified_fraction",
        "compile_s",
        "solve_s",
        "wall_s",
        "seed",
        "energy_weight",
        "max_segments",
        "framing",
    )
    out = {"benchmark": "dubins", "turning_radius": RHO, "box": BOX}
    out.update({k: results[k] for k in keys})
    out["mean_segments"] = float(np.mean(results["segments"]))
    out["targets"] = {"median": 1.03, "p95": 1.10, "certified_fraction": 1.0}
    out["meets_targets"] = bool(
        results["median"] <= 1.03
        and results["p95"] <= 1.10
        and results["certified_fraction"] == 1.0
    )
    out["device"] = str(jax.devices()[0].platform)
    out["dtype"] = "float64" if jax.config.jax_enable_x64 else "float32"
    return out


def _bezier(cp, num):
    """Points of one Bezier curve with control points ``(n + 1, dim)``."""
    from math import comb

    t = np.linspace(0.0, 1.0, num)[:, None]
    deg = cp.shape[0] - 1
    basis = np.hstack(
        [comb(deg, k) * (1 - t) ** (deg - k) * t**k for k in range(deg + 1)]
    )
    return basis @ cp


def plot(results: dict, outdir: str = OUTDIR) -> list[str]:
    """Histogram of the length ratios and a few example paths; returns the files."""
    from matplotlib.figure import Figure

    api = _api()
    os.makedirs(outdir, exist_ok=True)
    written = []
    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    ok = results["ratio"][np.isfinite(results["ratio"])]
    if ok.size:
        ax.hist(ok, bins=min(40, max(5, ok.size // 3)), color="C0")
        for q, ls in ((results["median"], "-"), (results["p95"], "--")):
            ax.axvline(q, color="k", ls=ls, lw=1)
    ax.axvline(1.05, color="C3", ls="-", lw=0.8, label="target median 1.05")
    ax.axvline(1.15, color="C3", ls="--", lw=0.8, label="target p95 1.15")
    ax.set_xlabel("certified PH length / Dubins length")
    ax.set_ylabel("pairs")
    ax.set_title(
        f"{results['num_pairs']} pairs, median {results['median']:.3f}, "
        f"p95 {results['p95']:.3f}, "
        f"certified {100 * results['certified_fraction']:.0f}%"
    )
    ax.legend(fontsize="small")
    path = os.path.join(outdir, "ratio_hist.png")
    fig.savefig(path, dpi=120)
    written.append(path)

    # a few example pairs: the Dubins path and the certified PH chain
    k = min(4, results["num_pairs"])
    dub = api["dubins_shortest_path"](results["starts"][:k], results["goals"][:k], RHO)
    pts = np.asarray(api["sample_dubins"](dub, 300))
    fig = Figure(figsize=(8, 8), layout="constrained")
    for i in range(k):
        ax = fig.add_subplot(2, 2, i + 1)
        ax.plot(pts[i, :, 0], pts[i, :, 1], "k--", lw=1, label="Dubins")
        for j, cp in enumerate(
            results["control_points"][i][results["segment_mask"][i]]
        ):
            xy = _bezier(cp, 200)
            ax.plot(
                xy[:, 0], xy[:, 1], "C0", lw=1.5, label="phjax PH" if j == 0 else None
            )
        ax.plot(*results["starts"][i, :2], "go")
        ax.plot(*results["goals"][i, :2], "rs")
        ax.set_aspect("equal", adjustable="datalim")
        ratio = results["ratio"][i]
        ax.set_title(
            f"pair {i}: ratio {ratio:.3f}" if np.isfinite(ratio) else f"pair {i}"
        )
        ax.legend(fontsize="small")
    path = os.path.join(outdir, "examples.png")
    fig.savefig(path, dpi=100)
    written.append(path)

    serial = {
        k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in results.items()
    }
    with open(os.path.join(outdir, "results.json"), "w", encoding="utf-8") as f:
        json.dump(serial, f, allow_nan=True)
    written.append(os.path.join(outdir, "results.json"))
    return written


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="20 pairs")
    parser.add_argument("--num", type=int, default=None, help="number of pairs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--energy-weight",
        type=float,
        default=None,
        help="planner energy weight (default: PlanConfig's; 0: shortest path)",
    )
    parser.add_argument(
        "--max-segments", type=int, default=None, help="most PH segments per path"
    )
    parser.add_argument(
        "--framing",
        choices=("swarms", "scenario", "both"),
        default="both",
        help="one-vehicle swarms, one scenario holding every pair, or both "
        "(then the per-vehicle length difference is reported)",
    )
    parser.add_argument("--out", default=OUTDIR)
    parser.add_argument("--no-plot", action="store_true")
    args = parser.parse_args(argv)
    from phjax.planning._compile import enable_compilation_cache

    enable_compilation_cache()
    framings = ("swarms", "scenario") if args.framing == "both" else (args.framing,)
    runs = {}
    for framing in framings:
        runs[framing] = run(
            args.quick,
            num=args.num,
            seed=args.seed,
            energy_weight=args.energy_weight,
            max_segments=args.max_segments,
            framing=framing,
        )
        if not args.no_plot:
            plot(runs[framing], os.path.join(args.out, framing))
        print(json.dumps(summary(runs[framing])), flush=True)
    if len(runs) == 2:
        a, b = runs["swarms"]["ph_length"], runs["scenario"]["ph_length"]
        rel = np.abs(a - b) / a
        print(
            json.dumps(
                {
                    "benchmark": "dubins_framings",
                    "max_relative_length_difference": float(np.nanmax(rel)),
                    "within_0.5_percent": float(np.mean(rel <= 0.005)),
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
