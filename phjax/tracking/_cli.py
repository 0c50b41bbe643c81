"""The ``phjax track`` verb: load a tracking scenario, run the closed loop, write
``result.json`` and figures, print a summary.

``phjax track SCENARIO --out DIR [--method thesis|orbit|gradient] [--runs N]
[--seed N] [--devices N] [--precision 32|64] [--no-figures] [--force]``

``--devices N`` splits the Monte-Carlo runs over ``N`` devices (on a CPU, one
per core: ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` is set before
JAX starts). Default 1: a process with several devices skips the cache of
traced programs, so a warm start traces the loop again (~20 s), which only
many runs repay.

Exit status as ``phjax plan``: 0 when every constraint holds on the flown paths
(``metrics.feasible``), 1 when not (the result is still written), 2 on bad input
(one line on stderr, no traceback; an earlier run's files in ``DIR`` are kept
unless ``--force``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys

__all__ = ["add_track_parser", "main", "run_track"]

EXIT_FEASIBLE, EXIT_INFEASIBLE, EXIT_BAD_INPUT = 0, 1, 2


def _configure(parser):
    parser.add_argument("scenario", help="scenario file or a built-in name such as "
                        "tracking-known")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--method", choices=("gradient", "thesis", "orbit"),
                        default="gradient", help="chasing rule (default: the tuned "
                        "preset)")
    parser.add_argument("--runs", type=int, default=1, help="Monte-Carlo runs")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed (default: the scenario's tracking.seed)")
    parser.add_argument("--devices", type=int, default=1,
                        help="devices to split the runs over (on a CPU: cores; "
                        "default 1)")
    parser.add_argument("--precision", choices=("32", "64"), default="64")
    parser.add_argument("--no-figures", action="store_true", help="result.json only")
    parser.add_argument("--force", action="store_true",
                        help="overwrite an earlier run's files")
    parser.set_defaults(func=run_track)
    return parser


def add_track_parser(subparsers):
    """Add the ``track`` sub-command to an ``argparse`` sub-parser collection."""
    parser = subparsers.add_parser(
        "track", help="track a ground target with a UAV swarm",
        description="Run the cooperative tracking loop of a scenario; write "
        "DIR/result.json and figures. Exit 0 feasible, 1 infeasible, 2 bad input.")
    return _configure(parser)


def _error(msg) -> int:
    print(f"phjax track: error: {' '.join(str(msg).splitlines())}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _summary(res, path, num_popups=0) -> str:
    m = res.metrics
    status = "FEASIBLE" if m["feasible"] else "INFEASIBLE"
    conv = m["convergence_time_s"]
    return "\n".join([
        f"{res.scenario}: {status} ({res.method}, {res.truth.shape[0]} run(s), "
        f"{len(res.times)} acquisitions)",
        f"  coverage >=1 {m['coverage_one']:.3f}, >=2 {m['coverage_two']:.3f} "
        f"from the first detection at {m['acquisition_time_s']:.1f} s (whole run "
        f"{m['coverage_one_episode']:.3f} / {m['coverage_two_episode']:.3f}); "
        f"RMSE {m['rmse_m']:.3f} m; convergence {conv:.1f} s; "
        f"NEES {m['nees_mean']:.2f}",
        f"  max|kappa| {m['max_curvature']:.4f} (margin {m['curvature_margin']:.4g}), "
        f"curvature jump {m['curvature_jump']:.2g}, min separation "
        + (f"{m['min_separation']:.2f} m (margin {m['separation_margin']:.2f} m), "
           if math.isfinite(m["min_separation"]) else "n/a (no two UAVs in flight), ")
        + "max comm distance "
        f"{m['max_comm_distance']:.1f} m"
        + (f", obstacle clearance margin {m['obstacle_margin']:.3g} m"
           if "obstacle_margin" in m else ""),
        *([f"  pop-ups seen: {len(res.popup_detections)}/{num_popups} ("
           + (", ".join(f"#{e['popup']} by {e['vehicle']} at {e['time_s']:.1f} s"
                        for e in res.popup_detections) or "none") + ")"]
          if num_popups else []),
        f"  wrote {path}",
    ])


def run_track(args) -> int:
    """Run ``phjax track`` for parsed ``args``; returns the exit status."""
    devices = getattr(args, "devices", 1)
    if devices < 1:
        return _error(f"--devices must be at least 1, got {devices}")
    from .._sharding import request_host_devices

    request_host_devices(devices)
    import jax

    if args.precision == "64":
        jax.config.update("jax_enable_x64", True)
    from ..planning._scenario import ScenarioError, load_scenario
    from ._config import parse_tracking

    try:
        scenario = load_scenario(args.scenario)
        cfg = parse_tracking(scenario)
    except ScenarioError as e:
        return _error(e)
    if args.runs < 1:
        return _error(f"--runs must be at least 1, got {args.runs}")
    from .._io import CLIError, check_seed, prepare_out_dir

    names = ["result.json"]
    if not args.no_figures:
        names += ["paths.png", "errors.png", "coverage.png"]
    try:
        if args.seed is not None:
            check_seed(args.seed)
        out = prepare_out_dir(args.out, names, force=getattr(args, "force", False))
    except CLIError as e:
        return _error(e)
    import jax.random as jr

    from ._api import save_tracking_result, track_target

    key = None if args.seed is None else jr.PRNGKey(args.seed)
    have = jax.devices()
    if len(have) < devices:  # JAX had started with fewer in this process
        print(f"phjax track: warning: --devices {devices}: only {len(have)} "
              "available in this process", file=sys.stderr)
    res = track_target(scenario, method=args.method, runs=args.runs, key=key,
                       devices=have[:devices])
    from ..avoidance._simulate import parse_popups

    popups = parse_popups(scenario.sections.get("popups"), 3, source=scenario.name)
    path = save_tracking_result(res, os.path.join(out, "result.json"))
    if not args.no_figures:
        try:
            from ._plots import save_figures

            save_figures(res, out, domain=cfg.target.get("domain"),
                         obstacles=scenario.obstacles, popups=popups)
        except Exception as e:  # a figure must never hide the written result
            msg = " ".join(f"{type(e).__name__}: {e}".splitlines())
            print(f"phjax track: warning: figures not written: {msg}", file=sys.stderr)
    print(_summary(res, path, len(popups)))
    return EXIT_FEASIBLE if res.metrics["feasible"] else EXIT_INFEASIBLE


def main(argv=None) -> int:
    """``phjax track`` on its own (argv without the ``track`` word)."""
    parser = _configure(argparse.ArgumentParser(prog="phjax track"))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
