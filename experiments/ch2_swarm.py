"""Thesis chapter 2: three UAVs in the plane (Table 2.1 poses, kappa_max = 1/3,
Rs = 1 m, Table 2.2 boxes, equal lengths), planned by phjax's gradient planner and
by the thesis' iterative method, both certified.

Figures: fig2_3 (four interpolants per UAV), fig2_8 (certified paths with
obstacles and equal lengths, per method), fig2_10/12/14 (pairwise distances with
the 2 Rs line), fig2_15 (curvature profiles with +-kappa_max). Table: length,
energy, max|kappa|, clearance, pairwise minimum distance for both methods beside
the thesis' numbers (equal length 42.5 m; UAV1-UAV2 never closer than 4 m).

Usage: python experiments/ch2_swarm.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

THESIS = {"equal_length": 42.5, "note": "UAV1-UAV2 >= 4 m (fig 2.10)"}
OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out", "ch2_swarm")


def run(quick: bool = False) -> dict:
    from _swarm_common import run_scenario

    return run_scenario("thesis-2d", quick, THESIS)


def plot(results: dict, outdir: str = OUT) -> list[str]:
    from _swarm_common import plot_common, write_tables

    from phjax.planning import _plots as P

    os.makedirs(outdir, exist_ok=True)
    write_tables(results, outdir)
    ax = P.plot_branches(results["scenario"])
    path = os.path.join(outdir, "ch2_fig2_3_branches.png")
    ax.figure.savefig(path, dpi=110)
    figs = {
        "paths": "fig2_8",
        "distance": "fig2_10",
        "curvature": "fig2_15",
        "torsion": "-",
    }
    return [path] + plot_common(results, outdir, "ch2", figs)


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from phjax.planning import enable_compilation_cache

    enable_compilation_cache()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args(argv)
    res = run(quick=args.quick)
    plot(res, args.out)
    print(
        json.dumps(
            {
                k: {kk: vv for kk, vv in v.items() if kk != "violations"}
                for k, v in res["summary"].items()
            },
            default=float,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
