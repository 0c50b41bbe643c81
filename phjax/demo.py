"""The thesis' Hermite-interpolation tables (Table 2.1, Table 3.1) as a demo.

``thesis_interpolants()`` computes, for the thesis' swarm data, the four planar
interpolants and the minimum-energy choice (Table 2.1 headings, ``|d|`` = chord),
and the spatial minimum-energy interpolant beside the thesis' fixed-angle choice
``(Δ1, Δ2) = (0, 0)`` (Table 3.1 derivative vectors as printed); ``plot`` draws
thesis-style figures (fig 2.3, figs 3.1–3.3). Used by ``phjax demo`` and by
``experiments/ch2_ch3_interpolants.py``.
"""

from __future__ import annotations

import json
import os

import numpy as np

from ._io import atomic_write_text, save_figure
from .geometry import (
    SHAPE_NAMES,
    arc_length,
    bending_energy,
    classify_shape,
    direction_from_angles,
    max_curvature,
    max_torsion,
    planar_hermite,
    select_min_energy,
    spatial_hermite,
)

#: Table 2.1: start (x, y, heading°), goal (x, y, heading°).
TABLE_2_1 = {
    "UAV1": ((8.0, 6.0, 130.0), (22.0, 40.0, 24.0)),
    "UAV2": ((14.0, 6.0, 124.0), (17.0, 40.0, 120.0)),
    "UAV3": ((18.0, 6.0, 3.0), (26.0, 40.0, 113.0)),
}
#: Table 3.1: start position, start derivative, goal position, goal derivative.
TABLE_3_1 = {
    "UAV1": ((0.0, 0.0, 0.0), (0.9, -5.0, 2.0), (51.0, 18.0, 50.0), (3.0, -9.0, -18.0)),
    "UAV2": ((4.0, 7.0, 5.0), (2.0, -7.0, 4.0), (61.0, 18.0, 51.0), (2.0, 14.0, 4.0)),
    "UAV3": ((15.0, 0.0, 5.0), (3.0, -2.0, 1.0), (61.0, 45.0, 51.0), (3.0, 10.0, 3.0)),
}


def planar_table_data():
    names = list(TABLE_2_1)
    s = np.array([TABLE_2_1[n][0] for n in names])
    g = np.array([TABLE_2_1[n][1] for n in names])
    chord = np.linalg.norm(g[:, :2] - s[:, :2], axis=-1)
    d0 = np.asarray(direction_from_angles(np.radians(s[:, 2]), magnitude=chord))
    d1 = np.asarray(direction_from_angles(np.radians(g[:, 2]), magnitude=chord))
    return names, s[:, :2], d0, g[:, :2], d1


def spatial_table_data():
    names = list(TABLE_3_1)
    p0, d0, p1, d1 = (np.array([TABLE_3_1[n][k] for n in names]) for k in range(4))
    return names, p0, d0, p1, d1


def _metrics(c):
    return {
        "length": np.asarray(arc_length(c)).tolist(),
        "bending_energy": np.asarray(bending_energy(c)).tolist(),
        "max_curvature": np.asarray(max_curvature(c)).tolist(),
        "max_torsion": np.asarray(max_torsion(c)).tolist(),
    }


def thesis_interpolants() -> dict:
    """Numbers and curves for Table 2.1 (planar) and Table 3.1 (spatial)."""
    names, p0, d0, p1, d1 = planar_table_data()
    branches = planar_hermite(p0, d0, p1, d1)  # (4, 3)
    chosen, idx = select_min_energy(branches, return_index=True)
    shapes = np.asarray(classify_shape(chosen).kind)
    planar = {
        "names": names,
        "branches": _metrics(branches),
        "selected_branch": np.asarray(idx).tolist(),
        "min_energy": _metrics(chosen) | {
            "shape": [SHAPE_NAMES[k] for k in shapes.tolist()]
        },
        "curves": {"branches": branches, "min_energy": chosen},
    }
    names3, q0, e0, q1, e1 = spatial_table_data()
    best = spatial_hermite(q0, e0, q1, e1)
    fixed = spatial_hermite(q0, e0, q1, e1, angles=(0.0, 0.0))
    spatial = {
        "names": names3,
        "min_energy": _metrics(best),
        "thesis_angles_0_0": _metrics(fixed),
        "curves": {"min_energy": best, "thesis": fixed},
    }
    return {"table_2_1": planar, "table_3_1": spatial}


def summary(results: dict) -> dict:
    """The JSON-able part of :func:`thesis_interpolants` (curves dropped)."""
    out = {}
    for k, v in results.items():
        out[k] = {kk: vv for kk, vv in v.items() if kk != "curves"}
    return out


def format_tables(results: dict) -> str:
    """Human-readable tables of the numbers."""
    lines = []
    pl = results["table_2_1"]
    lines.append("Table 2.1 (planar, |d| = chord): minimum-energy interpolant of 4")
    lines.append(f"{'UAV':6} {'branch':>6} {'shape':>5} {'length':>9} {'energy':>9} "
                 f"{'max|k|':>8}")
    for i, n in enumerate(pl["names"]):
        m = pl["min_energy"]
        lines.append(f"{n:6} {pl['selected_branch'][i]:6d} {m['shape'][i]:>5} "
                     f"{m['length'][i]:9.4f} {m['bending_energy'][i]:9.4f} "
                     f"{m['max_curvature'][i]:8.4f}")
    sp = results["table_3_1"]
    lines.append("")
    lines.append("Table 3.1 (spatial): minimum-energy member vs thesis (Δ1, Δ2) = (0, 0)")
    lines.append(f"{'UAV':6} {'':8} {'length':>9} {'energy':>9} {'max|k|':>8} "
                 f"{'max|tau|':>9}")
    for i, n in enumerate(sp["names"]):
        for key, lab in (("min_energy", "min E"), ("thesis_angles_0_0", "(0,0)")):
            m = sp[key]
            lines.append(f"{n:6} {lab:8} {m['length'][i]:9.4f} "
                         f"{m['bending_energy'][i]:9.4f} {m['max_curvature'][i]:8.4f} "
                         f"{m['max_torsion'][i]:9.4f}")
    return "\n".join(lines)


#: the files :func:`plot` writes (``phjax demo`` refuses to overwrite them
#: without ``--force``).
OUTPUT_FILES = (
    "fig2_3_planar_branches.png",
    "fig2_4_planar_min_energy.png",
    "fig3_1_spatial_curves.png",
    "fig3_2_curvature.png",
    "fig3_3_torsion.png",
    "interpolants.json",
)


def plot(results: dict, outdir: str) -> list[str]:
    """Thesis-style figures into ``outdir`` (each written atomically); returns
    the file paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plotting import plot_curve, plot_profile

    os.makedirs(outdir, exist_ok=True)
    paths = []
    pl = results["table_2_1"]
    branches = pl["curves"]["branches"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    for i, n in enumerate(pl["names"]):
        ax = axes[i]
        for b in range(4):
            plot_curve(branches[b, i], ax, control_polygon=True,
                       label=f"branch {b}" + (" (min E)" if b == pl["selected_branch"][i]
                                              else ""))
        ax.set_title(f"{n}: four PH quintic interpolants (fig 2.3)")
        ax.legend(fontsize=7)
    paths.append(os.path.join(outdir, "fig2_3_planar_branches.png"))
    save_figure(fig, paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 6))
    plot_curve(pl["curves"]["min_energy"], ax, control_polygon=True,
               label=list(pl["names"]))
    ax.set_title("Minimum-energy planar paths (fig 2.4)")
    ax.legend()
    paths.append(os.path.join(outdir, "fig2_4_planar_min_energy.png"))
    save_figure(fig, paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)

    sp = results["table_3_1"]
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111, projection="3d")
    plot_curve(sp["curves"]["min_energy"], ax, control_polygon=True,
               label=[f"{n} min E" for n in sp["names"]])
    plot_curve(sp["curves"]["thesis"], ax, ls="--", lw=1,
               label=[f"{n} (0,0)" for n in sp["names"]])
    ax.set_title("Spatial PH quintics (fig 3.1)")
    ax.legend(fontsize=7)
    paths.append(os.path.join(outdir, "fig3_1_spatial_curves.png"))
    save_figure(fig, paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)

    for q, fname in (("curvature", "fig3_2_curvature.png"),
                     ("torsion", "fig3_3_torsion.png")):
        fig, ax = plt.subplots(figsize=(7, 4))
        plot_profile(sp["curves"]["min_energy"], ax, quantity=q, bound=1 / 3,
                     label=[f"{n} min E" for n in sp["names"]])
        plot_profile(sp["curves"]["thesis"], ax, quantity=q, ls="--",
                     label=[f"{n} (0,0)" for n in sp["names"]])
        ax.set_title(f"{q.capitalize()} profiles, bound ±1/3 (fig 3.{2 if q == 'curvature' else 3})")
        ax.legend(fontsize=7)
        paths.append(os.path.join(outdir, fname))
        save_figure(fig, paths[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)
    paths.append(os.path.join(outdir, "interpolants.json"))
    atomic_write_text(paths[-1], json.dumps(summary(results), indent=2))
    return paths
