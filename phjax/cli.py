"""Command line: ``phjax [--debug] VERB ...`` (demo, plan, export, scenarios,
experiments, bench; more verbs follow the roadmap).

Conventions for every verb (:mod:`phjax._io`): a user error is one line on
stderr naming the file, the field and the problem, exit 2, no traceback; an
unexpected exception is also one line and exit 2 ("internal error", exit 1 stays
reserved for a completed but infeasible plan); ``--debug`` before the verb
prints the traceback instead. Outputs are written atomically and existing
output files are only overwritten with ``--force``.
"""

from __future__ import annotations

import argparse
import sys

from ._io import run_verb


def _enable_precision(precision: int) -> None:
    import jax

    jax.config.update("jax_enable_x64", precision == 64)


def _run_demo(args) -> int:
    _enable_precision(args.precision)
    from . import demo
    from ._io import prepare_out_dir

    prepare_out_dir(args.out, demo.OUTPUT_FILES, force=args.force)
    results = demo.thesis_interpolants()
    print(demo.format_tables(results))
    paths = demo.plot(results, args.out)
    print(f"\nwrote {len(paths)} files to {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="phjax",
        description="Cooperative PH path planning and perception for UAV swarms.",
    )
    p.add_argument(
        "--debug",
        action="store_true",
        help="show tracebacks instead of one-line errors",
    )
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="thesis Table 2.1 / 3.1 interpolants: numbers "
                       "and figures")
    d.add_argument("--out", default="phjax-demo", help="output folder")
    d.add_argument("--precision", type=int, choices=(32, 64), default=64)
    d.add_argument("--force", action="store_true", help="overwrite existing files")
    d.set_defaults(func=_run_demo)
    try:
        from .planning._cli import add_plan_parser
    except ImportError:  # planner not installed in this build
        add_plan_parser = None
    if add_plan_parser is not None:
        add_plan_parser(sub)
    try:
        from .export._cli import add_export_parser
    except ImportError:  # exporters not installed in this build
        add_export_parser = None
    if add_export_parser is not None:
        add_export_parser(sub)
    from ._cli_tools import (
        add_bench_parser,
        add_experiments_parser,
        add_scenarios_parser,
    )

    add_scenarios_parser(sub)
    add_experiments_parser(sub)
    add_bench_parser(sub)
    try:
        from .avoidance._cli import add_avoid_parser
    except ImportError:  # avoidance not installed in this build
        add_avoid_parser = None
    if add_avoid_parser is not None:
        add_avoid_parser(sub)
    try:
        from .tracking._cli import add_track_parser
    except ImportError:  # tracking not installed in this build
        add_track_parser = None
    if add_track_parser is not None:
        add_track_parser(sub)
    from .mission._cli import add_mission_parser

    add_mission_parser(sub)
    return p


def _add_cache_flag(parser: argparse.ArgumentParser) -> None:
    """``--no-cache`` on every verb: JAX's persistent compilation cache is on by
    default in the user's cache folder (``$PHJAX_CACHE_DIR`` moves it)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                sub.add_argument(
                    "--no-cache",
                    action="store_true",
                    help="do not use the persistent compilation cache "
                    "(default: on, in $PHJAX_CACHE_DIR or ~/.cache/phjax/jax)",
                )


def main(argv=None) -> int:
    parser = build_parser()
    _add_cache_flag(parser)
    args = parser.parse_args(argv)
    if not getattr(args, "no_cache", False):
        from .planning._compile import enable_compilation_cache

        enable_compilation_cache()
    return run_verb(args.command, args.func, args, debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
