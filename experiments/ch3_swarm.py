"""Thesis chapter 3: three UAVs in space (Table 3.1 data, kappa_max = tau_max = 1/3,
Rs = 1 m, Table 3.2 spheres, equal lengths), planned by phjax's gradient planner and
by the thesis' iterative method, both certified.

Figures: fig3_11 (certified paths with spheres and equal lengths, per
method), fig3_13/15/17 (pairwise distances with the 2 Rs line), fig3_7
(curvature), fig3_6 (torsion) with their bounds. Table: length, energy,
max|kappa|, max|tau|, clearance, pairwise minimum distance for both methods
beside the thesis (equal length 89.743; UAV1-UAV2 never closer than 6 m).

Usage: python experiments/ch3_swarm.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

THESIS = {"equal_length": 89.743, "note": "UAV1-UAV2 >= 6 m (fig 3.13)"}
OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out", "ch3_swarm")


def run(quick: bool = False) -> dict:
    from _swarm_common import run_scenario

    return run_scenario("thesis-3d", quick, THESIS)


def plot(results: dict, outdir: str = OUT) -> list[str]:
    from _swarm_common import plot_common, write_tables

    os.makedirs(outdir, exist_ok=True)
    write_tables(results, outdir)
    figs = {
        "paths": "fig3_11",
        "distance": "fig3_13",
        "curvature": "fig3_7",
        "torsion": "fig3_6",
    }
    return plot_common(results, outdir, "ch3", figs)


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
