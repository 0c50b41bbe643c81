"""How much a plan depends on how the world frame is turned, and on its batch.

One scenario, two westbound vehicles that must both pass a ball (sphere in 3D,
circle in 2D) on their common route with equal arrival, is rotated about ``z``
in ``--steps`` equal steps; every rotated copy is planned at the defaults in one
``plan_swarms`` batch. The geometry of the copies is the same, so a planner
that is a function of the geometry alone would give the same length for all.
With ``--alone`` the copies are also planned one per call (batch of one), which
shows how much the batch a swarm is planned in changes its plan.

Reported: per copy the common length, whether it certified and the escalation
level; the spread (max - min) and mean; with ``--alone`` the same for the
one-by-one plans. Output: one JSON line and
``experiments/out/planner_rotations/results.json``.

Usage: ``python experiments/planner_rotations.py [--dim 2|3] [--steps N]
[--alone]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

OUTDIR = os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "out", "planner_rotations"
)


def _turn(p, angle):
    c, s = np.cos(angle), np.sin(angle)
    return (c * p[0] - s * p[1], s * p[0] + c * p[1]) + tuple(p[2:])


def rotated_scenario(dim: int, angle: float):
    """The westbound two-vehicle scenario turned by ``angle`` [rad] about z."""
    from phjax.planning import Obstacle, Pose, Scenario, Vehicle
    from phjax.planning._scenario import ScenarioOptions

    if dim == 3:
        poses = [
            ((40.0, 3.0, 10.0), 180.0, 5.0, (0.0, 1.0, 12.0), 175.0, 0.0),
            ((40.0, -4.0, 14.0), 178.0, 0.0, (0.0, -5.0, 12.0), 185.0, 0.0),
        ]
        ball = ((20.0, -0.5, 12.0), 3.0)
    else:
        poses = [
            ((40.0, 3.0), 180.0, None, (0.0, 1.0), 175.0, None),
            ((40.0, -4.0), 178.0, None, (0.0, -5.0), 185.0, None),
        ]
        ball = ((20.0, -0.5), 3.0)
    deg = float(np.degrees(angle))
    tau = 1 / 3 if dim == 3 else float("inf")
    vehicles = tuple(
        Vehicle(
            f"UAV{i + 1}",
            Pose.from_heading(_turn(p0, angle), h0 + deg, c0),
            Pose.from_heading(_turn(p1, angle), h1 + deg, c1),
            1 / 3,
            tau,
            1.0,
            15.0,
        )
        for i, (p0, h0, c0, p1, h1, c1) in enumerate(poses)
    )
    obstacle = Obstacle(
        ("circle", "sphere")[dim - 2],
        center=tuple(_turn(ball[0], angle)),
        radius=ball[1],
    )
    return Scenario(
        f"westbound-{dim}d-{deg:.0f}deg",
        dim,
        vehicles,
        (obstacle,),
        ScenarioOptions(equal_length=True),
    ).validate()


def _summary(results) -> dict:
    lengths = [float(np.max(r.length)) for r in results]
    return dict(
        lengths=[round(x, 3) for x in lengths],
        certified=[bool(r.feasible) for r in results],
        level=[int(r.level) for r in results],
        mean=round(float(np.mean(lengths)), 3),
        spread=round(float(np.ptp(lengths)), 3),
    )


def run(dim: int = 3, steps: int = 8, alone: bool = False) -> dict:
    from phjax.planning import plan_swarms

    angles = [2 * np.pi * k / steps for k in range(steps)]
    scen = [rotated_scenario(dim, a) for a in angles]
    t0 = time.perf_counter()
    out = dict(
        dim=dim,
        degrees=[round(float(np.degrees(a)), 3) for a in angles],
        batch=_summary(plan_swarms(scen)),
    )
    if alone:
        out["alone"] = _summary([plan_swarms([s])[0] for s in scen])
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dim", type=int, choices=(2, 3), default=3)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--alone", action="store_true")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from phjax.planning import enable_compilation_cache

    enable_compilation_cache()
    out = run(args.dim, args.steps, args.alone)
    os.makedirs(OUTDIR, exist_ok=True)
    with open(os.path.join(OUTDIR, "results.json"), "w") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
