"""Tracking beyond the built-in scenarios: variants of tracking-known (other
start headings, a manoeuvring target, slower and faster UAVs, fast targets),
each from start curvatures 0 and ±0.9 κmax, at the default method and the two
baselines. No default was chosen on them except the station-keeping weight
(on the 8 m/s target); the two fast targets after it are held out from that
choice.

It reports coverage by >= 1 and >= 2 cameras (from the first detection), RMSE
after ``settle_s`` and the certified max curvature per variant and method.

Usage: ``python experiments/tracking_variants.py [--quick] [--runs N]``
(writes ``variants.json`` and ``table.md`` to ``experiments/out/tracking_variants``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tomllib

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out",
                   "tracking_variants")
METHODS = ("gradient", "thesis", "orbit")
#: variant name -> changes to tracking-known ((section, key) -> value)
VARIANTS = {
    "headings 135/-120 deg": {("vehicles", 0, "heading"): 135.0,
                              ("vehicles", 1, "heading"): -120.0},
    "target turning 12 deg/s": {("target", "turn_rate_deg"): 12.0},
    "UAV 9 m/s, kmax 0.2": {("defaults", "speed"): 9.0,
                            ("defaults", "max_curvature"): 0.2},
    "UAV 20 m/s, kmax 0.05": {("defaults", "speed"): 20.0,
                              ("defaults", "max_curvature"): 0.05},
    "target 8 m/s turning 8 deg/s": {("target", "speed"): 8.0,
                                     ("target", "turn_rate_deg"): 8.0},
    # added 2026-12-25 after the station-keeping weight was chosen on the
    # variant above: fast targets that no choice was made on
    "target 6 m/s turning 5 deg/s": {("target", "speed"): 6.0,
                                     ("target", "turn_rate_deg"): 5.0},
    "UAV 13 m/s, target 9 m/s turning 4 deg/s": {("defaults", "speed"): 13.0,
                                                 ("target", "speed"): 9.0,
                                                 ("target", "turn_rate_deg"): 4.0},
}
KAPPA0 = (0.0, 0.9, -0.9)  # start curvature, fractions of kmax
#: the variants of ``--quick`` (a smoke run)
QUICK = ("UAV 20 m/s, kmax 0.05", "target 8 m/s turning 8 deg/s")


def variant(changes: dict):
    """tracking-known with ``changes`` applied, as a :class:`phjax.Scenario`."""
    from phjax import Scenario
    from phjax._cli_tools import builtin_scenario_files

    data = tomllib.loads(builtin_scenario_files()["tracking-known"].read_text())
    for key, value in changes.items():
        if key[0] == "vehicles":
            data["vehicles"][key[1]]["start"]["heading_deg"] = value
            data["vehicles"][key[1]]["goal"]["heading_deg"] = value
        else:
            data[key[0]][key[1]] = value
    return Scenario.from_dict(data, source="tracking-known variant")


def run(quick: bool = False, runs: int = 4) -> dict:
    import jax.random as jr
    import numpy as np

    from phjax import track_target

    names = list(QUICK) if quick else list(VARIANTS)
    kappas = KAPPA0[:1] if quick else KAPPA0
    methods = METHODS[:1] if quick else METHODS
    out = {}
    for name in names:
        s = variant(VARIANTS[name])
        kmax = s.vehicles[0].max_curvature
        for m in methods:
            rows = []
            for f in kappas:
                res = track_target(s, method=m, runs=2 if quick else runs,
                                   steps=16 if quick else None, key=jr.PRNGKey(11),
                                   start_curvature=np.full(len(s.vehicles), f * kmax))
                mt = res.metrics
                rows.append({"kappa0": f, "coverage_one": mt["coverage_one"],
                             "coverage_two": mt["coverage_two"], "rmse_m": mt["rmse_m"],
                             "max_curvature": mt["max_curvature"], "kmax": kmax,
                             "feasible": bool(mt["feasible"])})
            out[f"{name}/{m}"] = rows
    return out


def table(results: dict) -> str:
    lines = ["| variant | method | coverage >= 1 | coverage >= 2 | RMSE [m] | "
             "certified |", "|---|---|---|---|---|---|"]

    def rng(rows, k):
        return f"{min(r[k] for r in rows):.3f}–{max(r[k] for r in rows):.3f}"

    for key, rows in results.items():
        name, m = key.rsplit("/", 1)
        ok = all(r["feasible"] for r in rows)
        lines.append(f"| {name} | {m} | {rng(rows, 'coverage_one')} | "
                     f"{rng(rows, 'coverage_two')} | {rng(rows, 'rmse_m')} | "
                     f"{'yes' if ok else 'NO'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--out", default=OUT)
    a = ap.parse_args(argv)
    res = run(quick=a.quick, runs=a.runs)
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "variants.json"), "w") as f:
        json.dump(res, f, indent=1)
    md = table(res)
    with open(os.path.join(a.out, "table.md"), "w") as f:
        f.write(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
