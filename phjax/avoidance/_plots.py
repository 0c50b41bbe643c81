"""Figures of ``phjax avoid``: paths with obstacles and detection points, curvature
profiles with the bound (thesis figs 6.30–6.39), optional GIF of the flight."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["save_figures"]


def _box(ax, lo, hi, **kw):
    import matplotlib.patches as mp

    ax.add_patch(mp.Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], **kw))


def save_figures(scenario, res, out, *, gif=False):
    """Write ``paths.png`` and ``curvature.png`` (and ``flight.gif``) to ``out``."""
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import curvature, evaluate
    from .._io import save_figure
    from ._simulate import parse_popups

    t = jnp.linspace(0.0, 1.0, 200)
    fig, ax = plt.subplots(figsize=(6, 6))
    for ob in scenario.obstacles:
        if not ob.is_ball:
            _box(ax, ob.min, ob.max, color="0.5", alpha=0.6)
    for p in parse_popups(scenario.sections.get("popups"), scenario.dimension):
        ob = p.obstacle
        if ob.is_ball:
            ax.add_patch(
                matplotlib.patches.Circle(
                    ob.center[:2], ob.radius, color="tab:red", alpha=0.4
                )
            )
        else:
            _box(ax, ob.min, ob.max, color="tab:red", alpha=0.4, label="pop-up")
    for e in res.events:
        if e["kind"] == "detected":
            _box(ax, e["lo"], e["hi"], fill=False, ls="--", ec="k")
            ax.plot(*e["position"][:2], "k^")
    for name, path in zip(res.names, res.flown, strict=False):
        pts = np.asarray(evaluate(path, t)).reshape(-1, path.dim)
        ax.plot(pts[:, 0], pts[:, 1], label=name)
    ax.set_aspect("equal")
    ax.legend(loc="best")
    ax.set_title("flown paths, pop-ups (red), descriptions (dashed), detections (^)")
    save_figure(fig, os.path.join(out, "paths.png"), dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, path, v in zip(res.names, res.flown, scenario.vehicles, strict=False):
        if path.dim == 2:
            k = np.asarray(curvature(path, t))
        else:
            k = np.abs(np.asarray(curvature(path, t)))
        ax.plot(np.arange(k.size) / t.shape[0], k.ravel(), label=name)
        ax.axhline(v.max_curvature, color="r", ls=":")
        ax.axhline(-v.max_curvature if path.dim == 2 else 0.0, color="r", ls=":")
    ax.set_xlabel("segment index + parameter")
    ax.set_ylabel("curvature [1/m]")
    ax.legend(loc="best")
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "curvature.png"), dpi=110)
    plt.close(fig)
    if gif:
        from matplotlib.animation import FuncAnimation, PillowWriter

        fig, ax = plt.subplots(figsize=(5, 5))
        paths = [np.asarray(evaluate(p, t)).reshape(-1, p.dim) for p in res.flown]
        for p in paths:
            ax.plot(p[:, 0], p[:, 1], "0.8")
        dots = [ax.plot([], [], "o")[0] for _ in paths]
        ax.set_aspect("equal")

        def frame(i):
            for d, p in zip(dots, paths, strict=False):
                j = min(i * len(p) // 40, len(p) - 1)
                d.set_data([p[j, 0]], [p[j, 1]])
            return dots

        FuncAnimation(fig, frame, frames=40).save(
            os.path.join(out, "flight.gif"), writer=PillowWriter(fps=10)
        )
        plt.close(fig)
