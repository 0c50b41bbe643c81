"""The ``phjax plan`` verb: load a scenario, plan it, write ``result.json`` and
figures, print a summary.

``phjax plan SCENARIO --out DIR [--method gradient|thesis] [--seed N]
[--precision 32|64] [--no-figures] [--time-limit S] [--force]``

Exit status: 0 when the plan is certified feasible, 1 when it is not (the result
is still written), 2 on bad input (an invalid scenario file, an unusable output
folder, an output folder already holding ``result.json`` or the figures without
``--force``), with a one-line message on stderr and no traceback (see
:mod:`phjax._io`; ``phjax --debug plan ...`` shows it). ``result.json`` and
the figures are written atomically; each vehicle record also carries the
scenario's airspeed ``speed`` [m/s] (used by ``phjax export``).

:func:`add_plan_parser` and :func:`run_plan` plug into ``phjax.cli``;
:func:`main` runs the verb on its own (``python -m phjax.planning._cli``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from .._io import (
    CLIError,
    atomic_write_text,
    check_seed,
    prepare_out_dir,
    print_error,
    run_verb,
)

__all__ = ["add_plan_parser", "main", "run_plan"]

EXIT_FEASIBLE, EXIT_INFEASIBLE, EXIT_BAD_INPUT = 0, 1, 2


def _configure(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument(
        "scenario",
        help="scenario file (.toml or .json) or a built-in name such as thesis-2d",
    )
    parser.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (created)"
    )
    parser.add_argument(
        "--method",
        choices=("gradient", "thesis"),
        default="gradient",
        help="planner: batched gradient optimisation (default) or the thesis' "
        "iterative baseline",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="planner seed (default: the scenario's options.seed)",
    )
    parser.add_argument(
        "--precision",
        choices=("32", "64"),
        default="64",
        help="float precision (default 64: enables jax_enable_x64)",
    )
    parser.add_argument(
        "--no-figures", action="store_true", help="write result.json only"
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="budget of the escalation ladder: an uncertified plan is retried "
        "with more restarts, steps and segments while time is left (default 60; "
        "0 disables)",
    )
    parser.add_argument(
        "--force", action="store_true", help="overwrite an earlier run's files"
    )
    parser.set_defaults(func=run_plan)
    return parser


def add_plan_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``plan`` sub-command to an ``argparse`` sub-parser collection."""
    parser = subparsers.add_parser(
        "plan",
        help="plan a swarm from a scenario file",
        description="Plan a swarm from a scenario file; write DIR/result.json and "
        "figures. Exit 0 feasible, 1 infeasible, 2 bad input.",
    )
    return _configure(parser)


def _output_files(scenario, figures: bool) -> list[str]:
    names = ["result.json"]
    if figures:
        names += ["paths.png", "separation.png", "curvature.png"]
        names += ["torsion.png"] if scenario.dimension == 3 else []
    return names


def result_with_speeds(data: dict, scenario) -> dict:
    """``result.to_dict()`` with each vehicle's scenario airspeed added as
    ``speed`` [m/s] (an additive key of the vehicle schema)."""
    speeds = {v.name: float(v.speed) for v in scenario.vehicles}
    for rec in data.get("vehicles", []):
        if rec.get("name") in speeds:
            rec["speed"] = speeds[rec["name"]]
    return data


def _summary(result, path) -> str:
    status = "FEASIBLE" if result.feasible else "INFEASIBLE"
    t = result.timing
    lines = [
        f"{result.scenario}: {status} ({result.method}, {result.dimension}D, "
        f"compile {t['compile']:.2f} s, solve {t['solve']:.3f} s)",
        "  margins: " + ", ".join(
            f"{k} {v:.4g}" if math.isfinite(v) else f"{k} n/a"
            for k, v in result.margins.items()
        ),
    ]
    for i, name in enumerate(result.names):
        extra = (
            f", max|tau| {result.max_torsion[i]:.4f}" if result.dimension == 3 else ""
        )
        c = float(result.min_clearance[i])
        lines.append(
            f"  {name}: length {result.length[i]:.4f} m, max|kappa| "
            f"{result.max_curvature[i]:.4f}{extra}, clearance "
            + (f"{c:.4g} m" if math.isfinite(c) else "none (no obstacle)")
        )
    if len(result.names) > 1:
        lines.append(f"  min separation {result.min_separation:.4f} m")
    for v in result.violations:
        lines.append(f"  violated: {v}")
    lines.append(f"  wrote {path}")
    return "\n".join(lines)


def run_plan(args: argparse.Namespace) -> int:
    """Run ``phjax plan`` for parsed ``args``; returns the exit status."""
    import jax

    if args.precision == "64":
        jax.config.update("jax_enable_x64", True)

    from ._scenario import load_scenario

    scenario = load_scenario(args.scenario)  # ScenarioError: one line, exit 2
    seed = scenario.options.seed if args.seed is None else args.seed
    check_seed(seed)
    if not args.time_limit >= 0:
        raise CLIError(f"--time-limit must be a number >= 0, got {args.time_limit}")
    out = prepare_out_dir(
        args.out, _output_files(scenario, not args.no_figures), force=args.force
    )

    from ._swarm import PlanConfig, plan_swarm

    config = PlanConfig(seed=seed, time_limit=args.time_limit)

    def progress(msg):
        print(f"phjax plan: {msg}", file=sys.stderr, flush=True)

    result = plan_swarm(scenario, method=args.method, config=config, progress=progress)
    data = result_with_speeds(result.to_dict(), scenario)
    path = atomic_write_text(
        os.path.join(out, "result.json"),
        json.dumps(data, indent=2, allow_nan=False) + "\n",
    )
    if not args.no_figures:
        from ._cli_plots import save_figures

        try:
            save_figures(result, scenario, out)
        except Exception as e:  # a figure must never hide the (written) result
            msg = f"{type(e).__name__}: {e}"
            print_error("plan", f"figures not written: {msg}", kind="warning")
    print(_summary(result, path))
    return EXIT_FEASIBLE if result.feasible else EXIT_INFEASIBLE


def main(argv=None) -> int:
    """``phjax plan`` as a stand-alone program (argv without the ``plan`` word)."""
    parser = _configure(
        argparse.ArgumentParser(prog="phjax plan", description=__doc__.split("\n\n")[0])
    )
    args = parser.parse_args(argv)
    return run_verb("plan", args.func, args, debug=getattr(args, "debug", False))


if __name__ == "__main__":
    sys.exit(main())
