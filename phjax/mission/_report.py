"""``report.json`` and ``report.md`` of a mission.

``report.json`` (the export verb reads its ``vehicles`` like a ``result.json``)::

    {"scenario": "mission", "feasible": true,
     "margins": {"curvature": .., "clearance": .., "separation": ..,
                 "join_position": .., "join_tangent": .., "join_curvature": ..,
                 "popup_clearance": ..},          # >= 0: certified
     "targets": {"all_certified": .., "popups_avoided": .., "coverage_one": ..,
                 "coverage_two": .., "rmse": ..},  # the mission's goals, met or not
     "metrics": {"tracking": {...}, "arrival_times_s": [..], ...},
     "vehicles": [{"name", "speed", "altitude", "segments": [{"control_points":
                   [[x, y, z] * 6]}], "length", "bending_energy", "max_curvature",
                   "max_torsion", "min_clearance", "shape", "curvature_jump",
                   "phases": [{"label", "start_s", "end_s"}]}],
     "events": [{"time_s", "vehicle", "kind", ...}],
     "stages_s": {"plan": .., "avoid": .., "track": .., "resume": .., "certify": ..},
     "config": {...}}

The flown paths are written in 3D (each planar chain at its vehicle's
altitude), so exports fly them at the right height.
"""

from __future__ import annotations

import json
import math

import numpy as np

from .._io import atomic_write_text

__all__ = ["TRACKING_TARGETS", "mission_report", "report_markdown", "save_report"]

#: The tracking issue's targets: coverage by >= 1 and >= 2 cameras, RMSE [m].
TRACKING_TARGETS = {"coverage_one": 0.99, "coverage_two": 0.90, "rmse_m": 0.5}


def _clean(x):
    """JSON-safe: NumPy to Python, non-finite numbers to None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def mission_report(res) -> dict:
    """The ``report.json`` structure of a :class:`MissionResult` (module doc)."""
    cert = res.certificate
    sc = res.scenario
    vehicles = []
    for i, v in enumerate(sc.vehicles):
        cp = np.asarray(res.paths[i].control_points)
        z = np.full(cp.shape[:-1] + (1,), res.config.altitudes[i])
        cp3 = np.concatenate([cp, z], -1)
        vehicles.append({
            "name": v.name, "speed": v.speed, "altitude": res.config.altitudes[i],
            "segments": [{"control_points": c.tolist()} for c in cp3],
            "length": cert["lengths"][i],
            "bending_energy": cert["bending_energy"][i],
            "max_curvature": cert["max_curvature"][i], "max_torsion": 0.0,
            "min_clearance": cert["clearance"][i], "shape": "mission-chain",
            "curvature_jump": cert["joins"][i][2],
            "phases": [{"label": a, "start_s": b, "end_s": c}
                       for a, b, c in res.phases[i]],
        })
    tr = res.tracking.metrics if res.tracking is not None else None
    replans = [e for e in res.events if e["kind"] == "replanned"]
    detected = {e["obstacle"] for e in res.events if e["kind"] == "detected"}
    n_pop = len(cert["popup_clearance"])
    targets = {
        "all_certified": bool(res.feasible),
        "popups_avoided": bool(all(c >= 0 for c in cert["popup_clearance"])),
        "popups_detected": f"{len(detected)}/{n_pop}",
    }
    if tr is not None:
        for key, goal in TRACKING_TARGETS.items():
            ok = tr[key] <= goal if key == "rmse_m" else tr[key] >= goal
            targets[key] = {"value": tr[key], "target": goal, "met": bool(ok)}
    metrics = {
        "arrival_times_s": cert["arrival_times"],
        "arrival_spread_s": float(np.ptp(cert["arrival_times"])),
        "lengths_m": cert["lengths"],
        "min_separation_m": cert["min_separation"],
        "min_planar_separation_m": cert["min_planar_separation"],
        "popup_clearance_margin_m": cert["popup_clearance"],
        "replans": len(replans),
        "replans_certified": int(sum(bool(e["feasible"]) for e in replans)),
        "tracking": tr,
        "trackers": [sc.vehicles[i].name for i in res.trackers],
    }
    cfg = res.config
    return _clean({
        "scenario": sc.name, "dimension": 3, "feasible": res.feasible,
        "failures": list(res.failures), "margins": cert["margins"],
        "targets": targets, "metrics": metrics,
        "vehicles": vehicles, "events": list(res.events),
        "stages_s": res.stage_times,
        "plan": [{k: v for k, v in p.to_dict().items() if k != "vehicles"}
                 for p in res.plans],
        "config": {"altitudes_m": list(cfg.altitudes), "track_at_s": cfg.track_at_s,
                   "trackers": cfg.trackers, "avoid_method": cfg.avoid_method,
                   "track_method": cfg.track_method,
                   "certificate_dt_s": cert["sample_dt_s"]},
    })


def _fmt(x, spec=".3f"):
    return "–" if x is None else format(x, spec)


def report_markdown(rep: dict) -> str:
    """A human summary of a ``report.json`` structure."""
    ok = "FEASIBLE: every constraint certified" if rep["feasible"] else "INFEASIBLE"
    lines = [f"# Mission `{rep['scenario']}`: {ok}", ""]
    if rep.get("failures"):
        lines += ["## Why it is not feasible", ""]
        lines += [f"- {f}" for f in rep["failures"]] + [""]
    lines += ["## Margins (≥ 0: certified)", "", "| constraint | margin |",
              "|---|---|"]
    lines += [f"| {k} | {_fmt(v, '.4g')} |" for k, v in rep["margins"].items()]
    lines += ["", "## Targets", "", "| goal | value | target | met |",
              "|---|---|---|---|"]
    for k, v in rep["targets"].items():
        if isinstance(v, dict):
            lines.append(f"| {k} | {_fmt(v['value'])} | {v['target']} | "
                         f"{'yes' if v['met'] else 'no'} |")
        else:
            lines.append(f"| {k} | {v} | | |")
    lines += ["", "## Vehicles", "",
              "| vehicle | altitude m | length m | arrival s | max κ 1/m | "
              "clearance m | phases |", "|---|---|---|---|---|---|---|"]
    for i, v in enumerate(rep["vehicles"]):
        ph = ", ".join(f"{p['label']} {p['start_s']:.1f}–{p['end_s']:.1f} s"
                       for p in v["phases"])
        lines.append(
            f"| {v['name']} | {v['altitude']:g} | {_fmt(v['length'], '.2f')} | "
            f"{_fmt(rep['metrics']['arrival_times_s'][i], '.1f')} | "
            f"{_fmt(v['max_curvature'], '.4f')} | {_fmt(v['min_clearance'], '.2f')} "
            f"| {ph} |")
    tr = rep["metrics"].get("tracking")
    if tr:
        lines += ["", f"## Tracking ({', '.join(rep['metrics']['trackers'])})", "",
                  "| metric | value |", "|---|---|"]
        for k in ("coverage_one", "coverage_two", "acquisition_time_s",
                  "coverage_one_episode", "coverage_two_episode", "rmse_m",
                  "convergence_time_s",
                  "nees_mean", "min_separation", "separation_margin",
                  "max_comm_distance",
                  "curvature_margin", "feasible"):
            val = tr.get(k)
            lines.append(f"| {k} | {val if isinstance(val, bool) else _fmt(val)} |")
    lines += ["", "## Events", "", "| t s | vehicle | event | detail |",
              "|---|---|---|---|"]
    for e in rep["events"]:
        detail = []
        if e.get("obstacle") is not None:
            detail.append(f"pop-up {e['obstacle']}")
        if e.get("stage") == "tracking":
            detail.append("by the chase's camera")
        for key in ("feasible", "reason", "route", "clearance"):
            if e.get(key) not in (None, ""):
                val = e[key]
                detail.append(f"{key} {val:.3f}" if isinstance(val, float)
                              else f"{key} {val}")
        if e.get("trackers"):
            detail.append("trackers " + ", ".join(e["trackers"]))
        lines.append(f"| {e['time_s']:.2f} | {e.get('vehicle') or 'swarm'} | "
                     f"{e['kind']} | {'; '.join(map(str, detail))} |")
    st = rep["stages_s"]
    lines += ["", "## Run time", "", "| stage | s |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in st.items()]
    lines.append(f"| total | {sum(st.values()):.1f} |")
    return "\n".join(lines) + "\n"


def save_report(res, out) -> dict:
    """Write ``out/report.json`` and ``out/report.md`` atomically; returns the
    report structure."""
    import os

    rep = mission_report(res)
    atomic_write_text(os.path.join(out, "report.json"),
                      json.dumps(rep, indent=2, allow_nan=False) + "\n")
    atomic_write_text(os.path.join(out, "report.md"), report_markdown(rep))
    return rep
