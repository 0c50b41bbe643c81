"""Matplotlib helpers: lazy import, an ``ax`` in, the Axes out; no show, no savefig."""

from __future__ import annotations

import numpy as np

from .geometry import PHQuintic, arc_length, curvature, evaluate, torsion


def _axes(ax, projection=None):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6, 5))
    return fig.add_subplot(111, projection=projection)


def plot_curve(curve: PHQuintic, ax=None, *, control_polygon: bool = False,
               num: int = 200, label=None, **style):
    """Draw PH quintics (any batch shape) in 2D or 3D; returns the Axes."""
    pts = np.asarray(evaluate(curve, np.linspace(0.0, 1.0, num))).reshape(-1, num,
                                                                           curve.dim)
    cps = np.asarray(curve.control_points).reshape(-1, 6, curve.dim)
    ax = _axes(ax, "3d" if curve.dim == 3 else None)
    labels = label if isinstance(label, (list, tuple)) else [label] * len(pts)
    for i, (p, cp) in enumerate(zip(pts, cps, strict=True)):
        (line,) = ax.plot(*p.T, label=labels[i], **style)
        if control_polygon:
            ax.plot(*cp.T, "o:", color=line.get_color(), ms=3, lw=0.8, alpha=0.7)
    if curve.dim == 2:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if curve.dim == 3:
        ax.set_zlabel("z [m]")
    return ax


def plot_profile(curve: PHQuintic, ax=None, *, quantity: str = "curvature",
                 bound=None, num: int = 400, label=None, **style):
    """Curvature or torsion against arc length, with optional ±bound lines."""
    t = np.linspace(0.0, 1.0, num)
    fn = {"curvature": curvature, "torsion": torsion}[quantity]
    vals = np.asarray(fn(curve, t)).reshape(-1, num)
    s = np.asarray(arc_length(curve, t)).reshape(-1, num)
    ax = _axes(ax)
    labels = label if isinstance(label, (list, tuple)) else [label] * len(vals)
    for i in range(len(vals)):
        ax.plot(s[i], vals[i], label=labels[i], **style)
    if bound is not None:
        for b in (bound, -bound):
            ax.axhline(b, color="k", ls="--", lw=0.8)
    ax.set_xlabel("arc length s [m]")
    ax.set_ylabel({"curvature": "κ [1/m]", "torsion": "τ [1/m]"}[quantity])
    ax.grid(True, alpha=0.3)
    return ax
