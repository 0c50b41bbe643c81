"""Tracking figures (thesis figs 7.8-7.21): paths, errors per component, coverage."""

from __future__ import annotations

import os

import numpy as np

_COLOURS = ("tab:blue", "black", "tab:green", "tab:purple", "tab:orange")


def plot_paths(res, *, run=0, ax=None, domain=None, obstacles=(), popups=()):
    """UAV flown paths (sampled from their PH pieces), the target's path and
    the ``obstacles``' footprints (grey; a 3D obstacle's whole footprint); the
    ``popups`` (:class:`~phjax.avoidance.Popup`) red, filled where run 0 saw
    them."""
    import matplotlib.pyplot as plt

    from ..avoidance._plots import _shape, popup_style

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    for k, ob in enumerate(obstacles):
        _shape(ax, ob, color="0.6", alpha=0.6, label="obstacle" if k == 0 else None)
    seen = {e["popup"] for e in res.popup_detections}
    for k, p in enumerate(popups):
        _shape(ax, p.obstacle, **popup_style(k in seen),
               label="pop-up" if k == 0 else None)
    t = np.linspace(0.0, 1.0, 12)
    from math import comb

    b = np.stack([comb(5, k) * (1 - t) ** (5 - k) * t**k for k in range(6)], -1)
    for i, name in enumerate(res.names):
        cp = res.pieces[run, :, i][res.piece_mask[run, :, i]]  # (P, 6, 3)
        if len(cp):
            pts = np.einsum("mk,pkd->pmd", b, cp).reshape(-1, 3)
            ax.plot(pts[:, 0], pts[:, 1], color=_COLOURS[i % 5], lw=0.8, label=name)
    tr = res.truth[run]
    ax.plot(tr[:, 0], tr[:, 1], color="tab:red", lw=1.5, label="target")
    est = res.estimate[run]
    ax.plot(est[:, 0], est[:, 1], ":", color="tab:red", lw=1.0, label="estimate")
    if domain is not None:
        x0, y0, x1, y1 = domain
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "--", color="gray",
                lw=0.8, label="domain")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=7)
    return ax


def plot_errors(res, *, run=0, axes=None):
    """Estimation error against time per component (figs 7.10-7.12)."""
    import matplotlib.pyplot as plt

    if axes is None:
        _, axes = plt.subplots(3, 1, figsize=(6, 6), sharex=True)
    e = res.estimate[run, :, :3] - res.truth[run, :, :3]
    sd = np.sqrt(np.maximum(np.diagonal(res.covariance[run, :, :3, :3], 0, 1, 2), 0))
    for j, (ax, lab) in enumerate(zip(axes, "XYZ", strict=False)):
        ax.plot(res.times, e[:, j], lw=0.8, label=f"{lab} error")
        ax.fill_between(res.times, -2 * sd[:, j], 2 * sd[:, j], alpha=0.2, label="±2σ")
        ax.axhline(0.5, color="gray", lw=0.5, ls="--")
        ax.axhline(-0.5, color="gray", lw=0.5, ls="--")
        ax.set_ylabel(f"{lab} [m]")
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("time [s]")
    return axes


def plot_coverage(res, *, run=0, ax=None):
    """Which UAVs see the target at each acquisition, and the fix type."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 2.5))
    vis = res.visible[run]
    for i, name in enumerate(res.names):
        tt = res.times[vis[:, i]]
        ax.plot(tt, np.full(tt.shape, i), "|", color=_COLOURS[i % 5], label=name)
    n = vis.sum(-1)
    ax.step(res.times, n / max(1, vis.shape[1]) * (vis.shape[1] - 1) + 0.0,
            where="post", color="gray", lw=0.6, label="count (scaled)")
    ax.set_yticks(range(len(res.names)), res.names)
    ax.set_xlabel("time [s]")
    ax.set_title(f"detections (>=1: {np.mean(n >= 1):.2f}, >=2: "
                 f"{np.mean(n >= 2):.2f})", fontsize=9)
    return ax


def save_figures(res, out, *, domain=None, obstacles=(), popups=()) -> list[str]:
    """Write paths.png, errors.png and coverage.png to ``out``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .._io import save_figure

    paths = []
    for name, fn in (("paths", lambda: plot_paths(res, domain=domain,
                                                  obstacles=obstacles,
                                                  popups=popups)),
                     ("errors", lambda: plot_errors(res)),
                     ("coverage", lambda: plot_coverage(res))):
        ax = fn()
        fig = np.atleast_1d(ax)[0].figure
        p = os.path.join(out, f"{name}.png")
        save_figure(fig, p, dpi=110, bbox_inches="tight")  # atomic
        plt.close(fig)
        paths.append(p)
    return paths
