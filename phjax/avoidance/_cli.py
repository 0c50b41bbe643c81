"""The ``phjax avoid`` verb: fly a scenario with pop-up obstacles, replan, report.

``phjax avoid SCENARIO --out DIR [--method curvature|thesis|gradient]
[--initial plan|hermite] [--seed N] [--precision 32|64] [--speed-range LO HI]
[--no-retime] [--no-figures] [--gif] [--force]``

Writes ``DIR/result.json`` (the planner's vehicle schema for the whole flown path
of each vehicle, plus ``events`` and, with the scenario's ``equal_length``, the
re-timing that restores simultaneous arrival after a detour: ``retimings``,
``speeds_mps``, ``simultaneous_arrival``, ``timing_note``), ``DIR/paths.png``
(paths, obstacles, detection points) and ``DIR/curvature.png`` (curvature
profiles with the bound).

Exit status: 0 when every replan is certified and every flown path clears the
obstacles, 1 otherwise (the result is still written), 2 on bad input (one line
on stderr, no traceback; an earlier run's files are kept unless ``--force``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

__all__ = ["add_avoid_parser", "main", "run_avoid"]

EXIT_FEASIBLE, EXIT_INFEASIBLE, EXIT_BAD_INPUT = 0, 1, 2


def _configure(parser):
    parser.add_argument(
        "scenario", help="scenario file or built-in name (e.g. avoid-table-6-1)"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--method",
        choices=("curvature", "thesis", "gradient"),
        default="gradient",
        help="replanning method (default gradient)",
    )
    parser.add_argument(
        "--initial",
        choices=("plan", "hermite"),
        default="plan",
        help="initial paths: phjax plan (default) or the thesis' "
        "chapter-2 Hermite interpolants (no compile)",
    )
    parser.add_argument("--seed", type=int, default=0, help="measurement-noise seed")
    parser.add_argument("--precision", choices=("32", "64"), default="64")
    parser.add_argument(
        "--speed-range",
        nargs=2,
        type=float,
        default=(0.8, 1.25),
        metavar=("LO", "HI"),
        help="airspeed factors allowed when re-timing for simultaneous arrival "
        "(equal_length; default 0.8 1.25)",
    )
    parser.add_argument(
        "--no-retime",
        action="store_true",
        help="never re-time: report the arrival-time spread only",
    )
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--gif", action="store_true", help="also write flight.gif")
    parser.add_argument(
        "--force", action="store_true", help="overwrite an earlier run's files"
    )
    parser.set_defaults(func=run_avoid)
    return parser


def add_avoid_parser(subparsers):
    """Add the ``avoid`` sub-command to an ``argparse`` sub-parser collection."""
    p = subparsers.add_parser(
        "avoid",
        help="fly a scenario with pop-up obstacles and replan around them",
        description="Fly a scenario with pop-up obstacles, replan around them; "
        "write DIR/result.json and figures. Exit 0 feasible, 1 infeasible, 2 bad "
        "input.",
    )
    return _configure(p)


def _num(x):
    x = float(x)
    return x if x == x and abs(x) != float("inf") else None


def _speed_profile(v0: float, name: str, retimings) -> list[dict]:
    """``[{from_m, speed}]`` of a re-timed vehicle: it flies at exact arc length
    ``∫ V dt``, so each re-timing at ``time_s`` starts at the arc length flown
    by then."""
    prof, s, t, v = [{"from_m": 0.0, "speed": float(v0)}], 0.0, 0.0, float(v0)
    for r in sorted((r for r in retimings if r["vehicle"] == name),
                    key=lambda r: r["time_s"]):
        s += v * (r["time_s"] - t)
        t, v = r["time_s"], float(r["speed_to"])
        if s <= prof[-1]["from_m"]:  # re-timed where the last stretch starts
            prof[-1]["speed"] = v
        else:
            prof.append({"from_m": s, "speed": v})
    return prof


def result_dict(scenario, res, method) -> dict:
    """``result.json``: planner vehicle schema for the flown paths plus events."""
    import numpy as np

    from .. import bending_energy, classify_shape, max_curvature, max_torsion
    from ..geometry import SHAPE_NAMES
    from ..planning._costs import joint_curvature_jumps
    from ._kernels import banked_torsion

    vehicles = []
    retimed = {r["vehicle"] for r in getattr(res, "retimings", ())}
    speeds = (
        [v.speed for v in scenario.vehicles] if res.speeds is None else res.speeds
    )
    for i, (name, path, clr) in enumerate(
        zip(res.names, res.flown, res.min_clearance, strict=False)
    ):
        cp = np.asarray(path.control_points)
        kmax = float(np.max(np.asarray(max_curvature(path))))
        tmax = float(np.max(np.asarray(max_torsion(path)))) if path.dim == 3 else 0.0
        banked = 0.0
        if path.dim == 3:  # the measure the replans certify (exact max beside it)
            kb = scenario.vehicles[i].max_curvature
            t = np.linspace(0.0, 1.0, 2000, dtype=cp.dtype)
            banked = float(np.max(np.asarray(banked_torsion(path, kb, t))))
        jump = joint_curvature_jumps(
            type(path)(path.control_points[None], path.preimage[None]),
            np.ones((1, cp.shape[0]), bool),
        )
        shape = None
        if path.dim == 2 and cp.shape[0] == 1:
            shape = SHAPE_NAMES[int(classify_shape(path).kind[0])]
        vehicles.append(
            {
                "name": name,
                "segments": [{"control_points": c.tolist()} for c in cp],
                "length": _num(
                    np.sum(np.asarray(__import__("phjax").arc_length(path)))
                ),
                "bending_energy": _num(np.sum(np.asarray(bending_energy(path)))),
                "max_curvature": _num(kmax),
                "max_torsion": _num(tmax),
                "max_banked_torsion": _num(banked),
                "min_clearance": _num(clr),
                "shape": shape,
                "curvature_jump": _num(
                    np.max(np.linalg.norm(np.asarray(jump), axis=-1), initial=0.0)
                ),
            }
        )
        if name not in retimed:  # one airspeed the whole flight: exports time it
            vehicles[-1]["speed"] = float(speeds[i])
        else:
            vehicles[-1]["speed_profile"] = _speed_profile(
                scenario.vehicles[i].speed, name, res.retimings
            )
    events = []
    for e in res.events:
        events.append(
            {k: (_num(v) if isinstance(v, float) else v) for k, v in e.items()}
        )
    return {
        "scenario": scenario.name,
        "dimension": scenario.dimension,
        "method": method,
        "feasible": bool(res.feasible),
        "vehicles": vehicles,
        "events": events,
        "arrival_times_s": [float(x) for x in res.arrival_times],
        "arrival_spread_s": float(res.arrival_spread),
        "equal_length": bool(getattr(res, "equal_length", False)),
        "simultaneous_arrival": bool(getattr(res, "simultaneous", True)),
        "arrival_tolerance_s": float(getattr(res, "arrival_tolerance_s", 1e-3)),
        "timing_note": getattr(res, "timing_note", ""),
        "speeds_mps": (
            [float(v) for v in res.speeds] if res.speeds is not None else None
        ),
        "retimings": [dict(r) for r in getattr(res, "retimings", ())],
        "joins": [
            {
                "vehicle": j[0],
                "position_gap": j[1],
                "tangent_gap": j[2],
                "curvature_gap": j[3],
            }
            for j in res.joins
        ],
    }


def run_avoid(args) -> int:
    """Run ``phjax avoid`` for parsed ``args``; returns the exit status
    (errors raise; ``phjax.cli`` turns them into one line and exit 2)."""
    import jax

    from .._io import CLIError, check_seed, prepare_out_dir
    from ..planning import load_scenario, parse_cameras
    from ._simulate import parse_popups

    # the flags first: bad input creates nothing
    check_seed(args.seed)
    lo, hi = args.speed_range
    if not (0 < lo <= 1 <= hi and math.isfinite(hi)):
        raise CLIError(f"--speed-range: must be LO HI with 0 < LO <= 1 <= HI, got "
                       f"{lo:g} {hi:g}")

    if args.precision == "64":
        jax.config.update("jax_enable_x64", True)
    scenario = load_scenario(args.scenario)  # ScenarioError: one line, exit 2
    parse_popups(
        scenario.sections.get("popups"), scenario.dimension, source=str(args.scenario)
    )
    parse_cameras(scenario.sections.get("cameras"), source=str(args.scenario))
    names = ["result.json"]
    if not args.no_figures:
        names += ["paths.png", "curvature.png"] + (["flight.gif"] if args.gif else [])
    out = prepare_out_dir(args.out, names, force=getattr(args, "force", False))
    from ._simulate import simulate_flight

    initial = "hermite" if args.initial == "hermite" else None
    speed_range = None if getattr(args, "no_retime", False) else args.speed_range
    res = simulate_flight(
        scenario,
        method=args.method,
        initial=initial,
        seed=args.seed,
        speed_range=speed_range,
    )
    d = result_dict(scenario, res, args.method)
    from .._io import atomic_write_text, print_error

    path = atomic_write_text(
        os.path.join(out, "result.json"),
        json.dumps(d, indent=2, allow_nan=False) + "\n",
    )
    if not args.no_figures:
        try:
            from ._plots import save_figures

            save_figures(scenario, res, out, gif=args.gif)
        except Exception as e:  # a figure must never hide the written result
            print_error(
                "avoid", f"figures not written: {type(e).__name__}: {e}", kind="warning"
            )
    status = "FEASIBLE" if res.feasible else "INFEASIBLE"
    print(f"{scenario.name}: {status} ({args.method}, {len(res.replans)} replans)")
    for v in d["vehicles"]:
        c = v["min_clearance"]
        clr = f"{c:.4f} m" if isinstance(c, (int, float)) else "none (no obstacle)"
        tors = ""
        if d["dimension"] == 3:  # the certified measure first, the exact max beside
            tors = (
                f"banked |tau| {v['max_banked_torsion']:.4f} "
                f"(max|tau| {v['max_torsion']:.4f}), "
            )
        print(
            f"  {v['name']}: length {v['length']:.4f} m, energy "
            f"{v['bending_energy']:.4f}, max|kappa| {v['max_curvature']:.4f}, "
            f"{tors}clearance {clr}"
        )
    for e in d["events"]:
        c = e.get("clearance")
        extra = f", clearance {c:.4f} m" if isinstance(c, float) else ""
        what = (f"obstacle {e['obstacle']}" if e.get("obstacle") is not None
                else e.get("reason", ""))
        print(f"  t={e['time_s']:.2f} s {e['vehicle']} {e['kind']} {what}{extra}")
    if res.equal_length or res.retimings:
        when = "simultaneous" if res.simultaneous else "spread"
        print(
            f"  arrival {when}: spread {res.arrival_spread:.4g} s, "
            f"{len(res.retimings)} re-timings"
            + (f" ({res.timing_note})" if res.timing_note else "")
        )
    print(f"  wrote {path}")
    return EXIT_FEASIBLE if res.feasible else EXIT_INFEASIBLE


def main(argv=None) -> int:
    """``phjax avoid`` stand-alone (argv without the ``avoid`` word)."""
    from .._io import run_verb

    parser = _configure(argparse.ArgumentParser(prog="phjax avoid"))
    args = parser.parse_args(argv)
    return run_verb("avoid", args.func, args, debug=False)


if __name__ == "__main__":
    sys.exit(main())
