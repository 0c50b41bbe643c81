"""The ``phjax plan`` verb: load a scenario, plan it, write ``result.json`` and
figures, print a summary.

``phjax plan SCENARIO --out DIR [--method gradient|thesis] [--seed N]
[--precision 32|64] [--no-figures]``

Exit status: 0 when the plan is certified feasible, 1 when it is not (the result
is still written), 2 on bad input (an invalid scenario file, an unusable output
folder), with a one-line message on stderr and no traceback.

:func:`add_plan_parser` and :func:`run_plan` plug into ``phjax.cli``;
:func:`main` runs the verb on its own (``python -m phjax.planning._cli``).
"""

from __future__ import annotations

import argparse
import os
import sys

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


def _error(msg: str) -> int:
    print(f"phjax plan: error: {' '.join(str(msg).splitlines())}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _summary(result, path) -> str:
    status = "FEASIBLE" if result.feasible else "INFEASIBLE"
    t = result.timing
    lines = [
        f"{result.scenario}: {status} ({result.method}, {result.dimension}D, "
        f"compile {t['compile']:.2f} s, solve {t['solve']:.3f} s)",
        "  margins: " + ", ".join(f"{k} {v:.4g}" for k, v in result.margins.items()),
    ]
    for i, name in enumerate(result.names):
        extra = (
            f", max|tau| {result.max_torsion[i]:.4f}" if result.dimension == 3 else ""
        )
        lines.append(
            f"  {name}: length {result.length[i]:.4f} m, max|kappa| "
            f"{result.max_curvature[i]:.4f}{extra}, clearance "
            f"{result.min_clearance[i]:.4g} m"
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

    from ._scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as e:
        return _error(str(e))
    out = os.fspath(args.out)
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        return _error(f"{out}: cannot create the output folder: {e.strerror or e}")
    if not os.access(out, os.W_OK):
        return _error(f"{out}: the output folder is not writable")

    from ._swarm import PlanConfig, plan_swarm, save_result

    seed = scenario.options.seed if args.seed is None else args.seed
    if not 0 <= seed < 2**31:
        return _error(f"--seed must lie in [0, 2**31), got {seed}")
    if not args.time_limit >= 0:
        return _error(f"--time-limit must be a number >= 0, got {args.time_limit}")
    config = PlanConfig(seed=seed, time_limit=args.time_limit)

    def progress(msg):
        print(f"phjax plan: {msg}", file=sys.stderr, flush=True)

    result = plan_swarm(scenario, method=args.method, config=config, progress=progress)
    path = save_result(result, os.path.join(out, "result.json"))
    if not args.no_figures:
        from ._cli_plots import save_figures

        try:
            save_figures(result, scenario, out)
        except Exception as e:  # a figure must never hide the (written) result
            msg = " ".join(f"{type(e).__name__}: {e}".splitlines())
            print(f"phjax plan: warning: figures not written: {msg}", file=sys.stderr)
    print(_summary(result, path))
    return EXIT_FEASIBLE if result.feasible else EXIT_INFEASIBLE


def main(argv=None) -> int:
    """``phjax plan`` as a stand-alone program (argv without the ``plan`` word)."""
    parser = _configure(
        argparse.ArgumentParser(prog="phjax plan", description=__doc__.split("\n\n")[0])
    )
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
