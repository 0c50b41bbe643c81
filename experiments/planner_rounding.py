"""How much a plan moves when its input moves by a rounding-sized amount.

Two planar pose pairs (chains of up to 3 segments, the tests' ``_PAIRS``: 100 m
apart, so each vehicle is planned alone) are planned at the defaults, then
again in two ways:

* ``translate``: every pose translated by a few nanometres along x (the same
  geometry to 1e-9 m). The planner solves each swarm in its local frame
  (relative to its first start, on a 2^-27 m grid), so a translated copy is
  the same problem and should get the same plan to the last digit.
* ``goal``: only the goals moved, by 0.1-0.3 micrometres along x: a different
  problem by a physically meaningless amount. A planner that were a smooth
  function of its input would give the same lengths to about 1e-8 relative;
  the spread measures how chaotic the solve is in its input (a restart that
  lands in another local optimum).

``--refine OUTER INNER`` plans with a longer constrained refinement (multiplier
updates x L-BFGS iterations) instead of the defaults' 12 x 40, to show whether
the spread is the refinement's unfinished convergence or distinct local optima.

Reported per mode: the lengths per shift, each vehicle's relative spread
(max - min) / min, and the largest. Output: one JSON line.

Usage: ``python experiments/planner_rounding.py [--refine OUTER INNER]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

#: (x, y, heading deg) start and goal of each vehicle
PAIRS = (
    ((42.87, 1.68, -98.22), (22.02, 47.73, -20.61)),
    ((102.05, 0.83, -64.13), (104.54, 29.02, -96.35)),
)
SHIFTS = (0.0, 1e-9, -2e-9, 3e-9)  # [m] along x, every pose (translate)
GOAL_SHIFTS = (0.0, 1e-7, -2e-7, 3e-7)  # [m] along x, the goals only (goal)


def scenario(shift: float, goal_shift: float = 0.0):
    from phjax.planning import Pose, Scenario, Vehicle
    from phjax.planning._scenario import ScenarioOptions

    vehicles = tuple(
        Vehicle(
            f"U{i}",
            Pose.from_heading((a[0] + shift, a[1]), a[2]),
            Pose.from_heading((b[0] + shift + goal_shift, b[1]), b[2]),
            1 / 3,
            float("inf"),
            1.0,
            15.0,
        )
        for i, (a, b) in enumerate(PAIRS)
    )
    return Scenario(
        "rounding", 2, vehicles, (), ScenarioOptions(max_segments=3, equal_length=False)
    )


def run(refine=None) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from phjax.planning import PlanConfig, enable_compilation_cache, plan_swarm

    enable_compilation_cache()
    config = PlanConfig()
    if refine is not None:
        config = dataclasses.replace(
            config, refine_outer_steps=refine[0], refine_inner_steps=refine[1]
        )
    t0 = time.perf_counter()
    out = {"refine": list(refine) if refine is not None else "default (12 x 40)"}
    modes = (
        ("translate", SHIFTS, lambda d: scenario(d)),
        ("goal", GOAL_SHIFTS, lambda d: scenario(0.0, d)),
    )
    for mode, shifts, make in modes:
        lengths, certified = [], []
        for d in shifts:
            r = plan_swarm(make(d), config=config)
            lengths.append([float(x) for x in np.asarray(r.length)])
            certified.append(bool(r.feasible))
        arr = np.asarray(lengths)
        spread = np.ptp(arr, axis=0) / arr.min(axis=0)
        out[mode] = {
            "shifts_m": list(shifts),
            "lengths_m": [[round(x, 4) for x in row] for row in lengths],
            "certified": certified,
            "relative_spread": [float(x) for x in spread],
            "max_relative_spread": float(spread.max()),
        }
    out["wall_s"] = time.perf_counter() - t0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--refine", type=int, nargs=2, metavar=("OUTER", "INNER"))
    a = ap.parse_args(argv)
    print(json.dumps(run(a.refine)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
