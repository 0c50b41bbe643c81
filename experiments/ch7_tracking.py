"""Thesis chapter 7: cooperative target tracking (figs 7.8-7.21) and a
Monte-Carlo table (thesis rule, stand-off orbit, tuned rule).

For each built-in tracking scenario (tracking-known: figs 7.8-7.12,
tracking-unknown: 7.13-7.15, tracking-changed: 7.16-7.18, tracking-fast:
7.19-7.21) it runs the three methods, draws the UAV and target paths, the X/Y/Z
estimation errors against time and the coverage timeline, and tabulates over
Monte-Carlo runs: coverage by >= 1 and >= 2 cameras, RMSE after ``settle_s``,
convergence time, path length per second, max curvature and feasibility. It
also runs an acquisition-interval study on tracking-unknown (thesis future
work 11) and, with ``--tune``, re-tunes the chasing parameters by gradient
(otherwise ``"gradient"`` uses the shipped preset ``PRESETS["tuned"]``).

Usage: ``python experiments/ch7_tracking.py [--quick] [--runs N] [--tune]``
(writes to ``experiments/out/ch7_tracking``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out", "ch7_tracking")
SCENARIOS = ("tracking-known", "tracking-unknown", "tracking-changed", "tracking-fast")
METHODS = ("thesis", "orbit", "gradient")
KEYS = ("coverage_one", "coverage_two", "acquisition_time_s", "coverage_one_episode",
        "coverage_two_episode", "rmse_m", "convergence_time_s",
        "planned_length_per_s", "max_curvature", "curvature_jump", "nees_mean",
        "feasible")


def run(quick: bool = False, runs: int = 20, tune: bool = False) -> dict:
    import jax.random as jr

    from phjax import builtin_scenario, track_target, tune_tracking

    names = SCENARIOS[:1] if quick else SCENARIOS
    steps = 16 if quick else None
    runs = 2 if quick else runs
    out = {"results": {}, "table": {}, "study": {}, "tuning": None}
    tuned = None
    if tune:
        s = builtin_scenario("tracking-known")
        # gradient tuning of the continuous gains from PRESETS["tuned"]
        tuned, hist = tune_tracking(s, runs=2 if quick else 4,
                                    steps=16 if quick else 60, key=jr.PRNGKey(7),
                                    iterations=3 if quick else 25,
                                    learning_rate=0.1)
        out["tuning"] = {"params": tuned.to_dict(), "history": hist.tolist()}
    for name in names:
        s = builtin_scenario(name)
        for m in METHODS:
            res = track_target(s, method=m, runs=runs, steps=steps,
                               params=tuned if m == "gradient" else None,
                               key=jr.PRNGKey(11))
            out["results"][(name, m)] = res
            out["table"][f"{name}/{m}"] = {k: res.metrics[k] for k in KEYS}
    study_s = builtin_scenario("tracking-unknown" if not quick else "tracking-known")
    for interval in ((0.5,) if quick else (0.25, 0.5, 1.0)):
        duration = 8.0 if quick else 120.0
        res = track_target(study_s, runs=runs, interval_s=interval,
                           steps=int(round(duration / interval)), key=jr.PRNGKey(5))
        out["study"][interval] = {k: res.metrics[k] for k in KEYS}
    return out


def _fmt(v):
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.3g}"


def plot(results: dict, out: str = OUT) -> list[str]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from phjax.planning import builtin_scenario
    from phjax.tracking import parse_tracking
    from phjax.tracking._plots import plot_coverage, plot_errors, plot_paths

    os.makedirs(out, exist_ok=True)
    files = []
    for (name, m), res in results["results"].items():
        dom = parse_tracking(builtin_scenario(name)).target.get("domain")
        for kind, fn, kw in (("paths", plot_paths, {"domain": dom}),
                             ("errors", plot_errors, {}),
                             ("coverage", plot_coverage, {})):
            ax = fn(res, **kw)
            fig = (ax[0] if hasattr(ax, "__len__") else ax).figure
            fig.suptitle(f"{name}, {m}", fontsize=9)
            p = os.path.join(out, f"{name}_{m}_{kind}.png")
            fig.savefig(p, dpi=100, bbox_inches="tight")
            plt.close(fig)
            files.append(p)
    lines = ["| scenario / method | " + " | ".join(KEYS) + " |",
             "|---" * (len(KEYS) + 1) + "|"]
    for row, vals in results["table"].items():
        lines.append(f"| {row} | " + " | ".join(_fmt(vals[k]) for k in KEYS) + " |")
    lines += ["", "| interval [s] | " + " | ".join(KEYS) + " |",
              "|---" * (len(KEYS) + 1) + "|"]
    for iv, vals in results["study"].items():
        lines.append(f"| {iv} | " + " | ".join(_fmt(vals[k]) for k in KEYS) + " |")
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(os.path.join(out, "table.json"), "w") as f:
        json.dump({"table": results["table"],
                   "study": {str(k): v for k, v in results["study"].items()},
                   "tuning": results["tuning"]}, f, indent=2, default=float)
    files += [os.path.join(out, "table.md"), os.path.join(out, "table.json")]
    return files


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--tune", action="store_true")
    ap.add_argument("--out", default=OUT)
    a = ap.parse_args(argv)
    res = run(quick=a.quick, runs=a.runs, tune=a.tune)
    files = plot(res, a.out)
    print(open(os.path.join(a.out, "table.md")).read())
    print(f"wrote {len(files)} files to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
