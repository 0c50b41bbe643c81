"""Command line: ``phjax demo`` and ``phjax plan`` (more verbs follow the roadmap)."""

from __future__ import annotations

import argparse
import sys


def _enable_precision(precision: int) -> None:
    import jax

    jax.config.update("jax_enable_x64", precision == 64)


def _run_demo(args) -> int:
    _enable_precision(args.precision)
    from . import demo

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
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="thesis Table 2.1 / 3.1 interpolants: numbers "
                       "and figures")
    d.add_argument("--out", default="phjax-demo", help="output folder")
    d.add_argument("--precision", type=int, choices=(32, 64), default=64)
    d.set_defaults(func=_run_demo)
    try:
        from .planning._cli import add_plan_parser
    except ImportError:  # planner not installed in this build
        add_plan_parser = None
    if add_plan_parser is not None:
        add_plan_parser(sub)
    try:
        from .tracking._cli import add_track_parser
    except ImportError:  # tracking not installed in this build
        add_track_parser = None
    if add_track_parser is not None:
        add_track_parser(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
