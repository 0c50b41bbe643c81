"""The ``phjax mission`` verb: the thesis' integrated mission out of the box.

``phjax mission [SCENARIO] --out DIR [--seed N] [--no-figures] [--no-gif]
[--time-limit S] [--force]``

Without ``SCENARIO`` it flies the built-in ``mission`` (thesis fig 1.2). It
writes ``DIR/report.json`` (margins, targets, metrics, the flown paths in the
planner's vehicle schema, events), ``DIR/report.md``, the figures and
``DIR/mission.gif``, with a progress line per stage on stderr. Exit status as
``phjax plan``: 0 every constraint certified, 1 not (the report is still
written), 2 bad input (one line naming the field, no traceback).
"""

from __future__ import annotations

import argparse
import sys
import time

from .._io import (
    EXIT_INFEASIBLE,
    EXIT_OK,
    CLIError,
    check_seed,
    prepare_out_dir,
    print_error,
)

__all__ = ["add_mission_parser", "run_mission_cli"]


def _configure(parser):
    parser.add_argument("scenario", nargs="?", default="mission",
                        help="mission scenario file or built-in name (default: "
                        "the built-in 'mission', thesis fig 1.2)")
    parser.add_argument("--out", default="phjax-mission", metavar="DIR",
                        help="output folder (default: phjax-mission)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the pop-up measurement noise")
    parser.add_argument("--time-limit", type=float, default=None, metavar="S",
                        help="offline planner's escalation budget [s] (default: "
                        "the planner's)")
    parser.add_argument("--no-figures", action="store_true",
                        help="report only (no PNG, no GIF)")
    parser.add_argument("--no-gif", action="store_true", help="no animation")
    parser.add_argument("--force", action="store_true",
                        help="overwrite the files of an earlier run in DIR")
    parser.set_defaults(func=run_mission_cli)
    return parser


def add_mission_parser(subparsers):
    """Add the ``mission`` sub-command to an ``argparse`` sub-parser collection."""
    parser = subparsers.add_parser(
        "mission", help="fly the integrated mission: plan, avoid pop-ups, track, "
        "resume (thesis fig 1.2)",
        description="Plan, fly, avoid pop-up obstacles, track the target and resume "
        "to T; write DIR/report.json, report.md, figures and mission.gif. Exit 0 "
        "certified, 1 not, 2 bad input.")
    return _configure(parser)


def _outputs(figures: bool, gif: bool) -> list[str]:
    from ._plots import FIGURES

    names = ["report.json", "report.md"]
    if figures:
        names += list(FIGURES)
        if gif:
            names.append("mission.gif")
    return names


def _summary(rep: dict, out: str) -> str:
    m = rep["margins"]
    lines = [f"{rep['scenario']}: {'FEASIBLE' if rep['feasible'] else 'INFEASIBLE'} "
             "(every constraint certified on the flown paths)" if rep["feasible"]
             else f"{rep['scenario']}: INFEASIBLE"]
    lines += [f"  not certified: {f}" for f in rep.get("failures", [])]
    lines.append("  margins: " + ", ".join(
        f"{k} {'-' if v is None else format(v, '.4g')}" for k, v in m.items()))
    tg = rep["targets"]
    parts = [f"pop-ups avoided {'yes' if tg['popups_avoided'] else 'NO'} "
             f"({tg['popups_detected']} detected)"]
    for k in ("coverage_one", "coverage_two", "rmse_m"):
        if k in tg:
            v = tg[k]
            parts.append(f"{k} {v['value']:.3f} (target {v['target']}, "
                         f"{'met' if v['met'] else 'MISSED'})")
    lines.append("  " + "; ".join(parts))
    arr = rep["metrics"]["arrival_times_s"]
    lines.append("  arrivals: " + ", ".join(
        f"{v['name']} {a:.1f} s" for v, a in zip(rep["vehicles"], arr, strict=True)))
    lines.append(f"  wrote {out}/report.json, report.md")
    return "\n".join(lines)


def run_mission_cli(args) -> int:
    """Run ``phjax mission`` for parsed ``args``; returns the exit status."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..planning import PlanConfig
    from ..planning._scenario import load_scenario
    from ._config import parse_mission
    from ._report import save_report
    from ._run import _validate, run_mission

    scenario = load_scenario(args.scenario)  # ScenarioError: one line, exit 2
    cfg = parse_mission(scenario)
    _validate(scenario, cfg)
    check_seed(args.seed)
    if args.time_limit is not None and not args.time_limit >= 0:
        raise CLIError(f"--time-limit must be a number >= 0, got {args.time_limit}")
    out = prepare_out_dir(args.out, _outputs(not args.no_figures, not args.no_gif),
                          force=args.force)
    t_start = time.perf_counter()

    def progress(msg):
        print(f"phjax mission [{time.perf_counter() - t_start:6.1f} s] {msg}",
              file=sys.stderr, flush=True)

    plan_config = None
    if args.time_limit is not None:
        plan_config = PlanConfig(time_limit=args.time_limit)
    res = run_mission(scenario, plan_config=plan_config, progress=progress,
                      seed=args.seed)
    rep = save_report(res, out)
    if not args.no_figures:
        try:
            from ._plots import save_animation, save_figures

            progress("figures")
            save_figures(res, out)
            if not args.no_gif:
                progress("animation (mission.gif)")
                save_animation(res, out)
        except Exception as e:  # a figure must never hide the written report
            print_error("mission", f"figures not written: {type(e).__name__}: {e}",
                        kind="warning")
    progress("done")
    print(_summary(rep, out))
    return EXIT_OK if res.feasible else EXIT_INFEASIBLE


def main(argv=None) -> int:
    """``phjax mission`` on its own (argv without the ``mission`` word)."""
    from .._io import run_verb

    parser = _configure(argparse.ArgumentParser(prog="phjax mission"))
    args = parser.parse_args(argv)
    return run_verb("mission", args.func, args)


if __name__ == "__main__":
    sys.exit(main())
