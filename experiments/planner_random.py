"""Random swarms at the default configuration: the certified fraction.

A seeded generator of swarms (2-8 vehicles, 0-6 obstacles, 2D and 3D, curvature
and torsion bounds 0.1-0.4 1/m, safety radii 0.5-2 m, equal arrival in half of
them). Vehicles start on one side of a square region and fly to the other;
obstacles sit in the middle, away from every start and goal. Each swarm is
planned once at the defaults (``plan_swarms``, all swarms of a dimension in one
batched call); every swarm the defaults do not certify is planned again with
generous settings (the escalation ladder's top level with a 10-minute budget)
to tell infeasible cases from planner failures. Reported: the certified fraction
at the defaults over the swarms shown feasible (by either run), lengths over
the straight-line lower bound, and timings.

Output: one JSON line and ``experiments/out/planner_random/results.json``.

Target (issue 8): >= 98 % of the feasible swarms certified at the defaults.

Usage: ``python experiments/planner_random.py [--quick] [--num N] [--seed S]
[--dim D]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

OUTDIR = os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "out", "planner_random"
)


def random_swarm(rng, index: int, dim: int):
    """One random swarm (a :class:`~phjax.planning.Scenario`)."""
    from phjax.planning import Obstacle, Pose, Scenario, Vehicle
    from phjax.planning._scenario import ScenarioOptions

    n = int(rng.integers(2, 9))
    n_obs = int(rng.integers(0, 7))
    kmax = float(rng.uniform(0.1, 0.4))
    tmax = float(rng.uniform(0.1, 0.4))
    rs = float(rng.uniform(0.5, 2.0))
    size = 12.0 * rs * n + 10.0 / kmax  # room for the vehicles to turn and pass
    gap = size / n
    vehicles = []
    for i in range(n):
        x0 = (i + 0.5) * gap + rng.uniform(-0.2, 0.2) * gap
        x1 = x0 + rng.uniform(-0.3, 0.3) * gap
        h0 = 90.0 + rng.uniform(-30, 30)
        h1 = 90.0 + rng.uniform(-30, 30)
        if dim == 2:
            start = Pose.from_heading((x0, 0.0), h0)
            goal = Pose.from_heading((x1, size), h1)
        else:
            z0, z1 = rng.uniform(0, 0.2 * size, 2)
            start = Pose.from_heading((x0, 0.0, z0), h0, rng.uniform(-10, 10))
            goal = Pose.from_heading((x1, size, z1), h1, rng.uniform(-10, 10))
        tau = tmax if dim == 3 else float("inf")
        vehicles.append(Vehicle(f"UAV{i + 1}", start, goal, kmax, tau, rs, 15.0))
    obstacles = []
    for _ in range(n_obs):
        c = rng.uniform([0.1 * size, 0.3 * size], [0.9 * size, 0.7 * size])
        r = float(rng.uniform(0.3, 1.0) * rs)
        if dim == 3:
            c = np.append(c, rng.uniform(0, 0.2 * size))
        if rng.uniform() < 0.5:
            obstacles.append(
                Obstacle(("circle", "sphere")[dim - 2], center=tuple(c), radius=r)
            )
        else:
            obstacles.append(Obstacle("box", min=tuple(c - r), max=tuple(c + r)))
    opts = ScenarioOptions(equal_length=bool(rng.uniform() < 0.5))
    return Scenario(
        f"random-{dim}d-{index}", dim, tuple(vehicles), tuple(obstacles), opts
    ).validate()


def _say(msg: str) -> None:
    """Progress on stderr, so the JSON line on stdout stays the only output."""
    import sys

    print(f"planner_random: {msg}", file=sys.stderr, flush=True)


def run(
    quick: bool = False, num: int | None = None, seed: int = 0, dims=(2, 3)
) -> dict:
    from phjax.planning import PlanConfig, plan_swarms

    n = num if num is not None else (6 if quick else 100)
    rng = np.random.default_rng(seed)
    swarms = {2: [], 3: []}
    for i in range(n):
        dim = 2 if i % 2 == 0 else 3
        swarms[dim].append(random_swarm(rng, i, dim))
    rows = []
    t0 = time.perf_counter()
    timing = {}
    swarms = {d: s for d, s in swarms.items() if d in dims}
    for dim, scen in swarms.items():
        if not scen:
            continue
        t = time.perf_counter()
        _say(f"{len(scen)} {dim}D swarms at the defaults")
        res = plan_swarms(scen, config=PlanConfig(), progress=_say)
        timing[f"{dim}d_s"] = time.perf_counter() - t
        _say(
            f"{dim}D: {sum(bool(r.feasible) for r in res)} of {len(res)} certified"
            f" at the defaults in {timing[f'{dim}d_s']:.0f} s"
        )
        for s, r in zip(scen, res, strict=True):
            rows.append(
                dict(
                    name=s.name,
                    dim=dim,
                    vehicles=s.num_vehicles,
                    obstacles=len(s.obstacles),
                    default=bool(r.feasible),
                    level=int(r.level),
                    violations=list(r.violations),
                    length=float(np.max(r.length)),
                )
            )
    wall = time.perf_counter() - t0
    generous = PlanConfig(
        num_restarts=24, num_steps=800, time_limit=600.0
    )  # the oracle
    for row in rows:
        row["generous"] = None
    if not quick:
        for scen in swarms.values():
            fail = [
                s
                for s in scen
                if not next(r for r in rows if r["name"] == s.name)["default"]
            ]
            if fail:
                _say(f"{len(fail)} uncertified swarms again with generous settings")
                for s, r in zip(
                    fail, plan_swarms(fail, config=generous, progress=_say), strict=True
                ):
                    next(x for x in rows if x["name"] == s.name)["generous"] = bool(
                        r.feasible
                    )
    feasible = [r for r in rows if r["default"] or r["generous"]]
    certified = [r for r in feasible if r["default"]]
    out = dict(
        num_swarms=len(rows),
        shown_feasible=len(feasible),
        certified_at_defaults=len(certified),
        certified_fraction=len(certified) / max(len(feasible), 1),
        escalated=sum(r["level"] > 0 for r in rows),
        wall_s=wall,
        timing=timing,
        seed=seed,
        dims=list(dims),
    )
    return dict(summary=out, rows=rows)


def main(argv=None) -> int:
    import jax

    from phjax.planning._compile import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--num", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--dim",
        type=int,
        choices=(2, 3),
        default=None,
        help="plan only the swarms of this dimension (the same swarms as a full run)",
    )
    args = ap.parse_args(argv)
    enable_compilation_cache()
    dims = (2, 3) if args.dim is None else (args.dim,)
    res = run(quick=args.quick, num=args.num, seed=args.seed, dims=dims)
    os.makedirs(OUTDIR, exist_ok=True)
    with open(os.path.join(OUTDIR, "results.json"), "w") as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res["summary"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
