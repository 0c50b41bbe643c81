"""Shared parts of experiments/ch2_swarm.py and ch3_swarm.py (public API only)."""

from __future__ import annotations

import json
import os

import numpy as np


def configs(quick: bool):
    from phjax.planning import PlanConfig

    # the defaults, as a user runs them; quick mode only smoke-tests the script
    return PlanConfig.preset("smoke" if quick else "default")


def run_scenario(name: str, quick: bool, thesis_numbers: dict) -> dict:
    from phjax.planning import load_scenario, plan_swarm

    scenario = load_scenario(name)
    cfg = configs(quick)
    plans = {
        m: plan_swarm(scenario, method=m, config=cfg) for m in ("gradient", "thesis")
    }
    rows = []
    for m, r in plans.items():
        n = len(r.names)
        pair = {
            f"{r.names[i]}-{r.names[j]}": float(r.pair_min_distance[i, j])
            for i in range(n)
            for j in range(i + 1, n)
        }
        for i, v in enumerate(r.names):
            rows.append(
                {
                    "method": m,
                    "vehicle": v,
                    "segments": int(r.segment_mask[i].sum()),
                    "length": float(r.length[i]),
                    "bending_energy": float(r.bending_energy[i]),
                    "max_curvature": float(r.max_curvature[i]),
                    "max_torsion": float(r.max_torsion[i]),
                    "min_clearance": float(r.min_clearance[i]),
                }
            )
        rows.append({"method": m, "vehicle": "pairs", **pair})
    summary = {
        m: {
            "feasible": r.feasible,
            "violations": list(r.violations),
            "margins": r.margins,
            "equal_length": float(np.max(r.length)),
            "length_spread": float(np.ptp(r.length)),
            "min_separation": r.min_separation,
            "timing_s": r.timing,
        }
        for m, r in plans.items()
    }
    return {
        "scenario": scenario,
        "plans": plans,
        "rows": rows,
        "summary": summary,
        "thesis": thesis_numbers,
        "quick": quick,
    }


def _fmt(x):
    if isinstance(x, float):
        return "inf" if not np.isfinite(x) else f"{x:.4g}"
    return str(x)


def write_tables(results: dict, outdir: str) -> None:
    os.makedirs(outdir, exist_ok=True)
    veh = [r for r in results["rows"] if r["vehicle"] != "pairs"]
    pairs = [r for r in results["rows"] if r["vehicle"] == "pairs"]
    cols = [
        "method",
        "vehicle",
        "segments",
        "length",
        "bending_energy",
        "max_curvature",
        "max_torsion",
        "min_clearance",
    ]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in cols) + " |" for r in veh]
    lines.append("")
    pcols = [k for k in pairs[0] if k not in ("method", "vehicle")]
    lines += [
        "| method | " + " | ".join(f"min dist {p}" for p in pcols) + " |",
        "|---|" + "---|" * len(pcols),
    ]
    lines += [
        "| " + r["method"] + " | " + " | ".join(_fmt(r[p]) for p in pcols) + " |"
        for r in pairs
    ]
    lines.append("")
    lines.append("| method | feasible | equal length | spread | min separation |")
    lines.append("|---|---|---|---|---|")
    for m, s in results["summary"].items():
        lines.append(
            f"| {m} | {s['feasible']} | {_fmt(s['equal_length'])} | "
            f"{_fmt(s['length_spread'])} | {_fmt(s['min_separation'])} |"
        )
    th = results["thesis"]
    lines.append(f"| thesis (printed) | - | {th['equal_length']} | 0 | {th['note']} |")
    with open(os.path.join(outdir, "table.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    table = {"rows": results["rows"], "summary": results["summary"], "thesis": th}
    with open(os.path.join(outdir, "table.json"), "w") as f:
        json.dump(table, f, indent=2, default=float)


def plot_common(results: dict, outdir: str, prefix: str, figs: dict) -> list[str]:
    """Paths per method, pairwise distance profiles, curvature/torsion profiles."""
    from phjax.planning import _plots as P

    scen = results["scenario"]
    written = []

    def save(ax, name):
        path = os.path.join(outdir, f"{prefix}_{name}.png")
        ax.figure.savefig(path, dpi=110)
        written.append(path)

    for m, r in results["plans"].items():
        ax = P.plot_paths(r, scen)
        ax.set_title(
            f"{m}: {'certified' if r.feasible else 'NOT certified'} "
            f"(equal length {np.max(r.length):.2f} m)"
        )
        save(ax, f"{figs['paths']}_{m}_paths")
        n = len(r.names)
        for i in range(n):
            for j in range(i + 1, n):
                save(
                    P.plot_pair_distance(r, scen, i, j),
                    f"{figs['distance']}_{m}_distance_{r.names[i]}_{r.names[j]}",
                )
        save(P.plot_curvature(r, scen), f"{figs['curvature']}_{m}_curvature")
        if scen.dimension == 3:
            save(P.plot_torsion(r, scen), f"{figs['torsion']}_{m}_torsion")
    return written
