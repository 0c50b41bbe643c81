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
    """Write ``paths.png`` (in 3D with altitude profiles beside the top view)
    and ``curvature.png`` (and ``flight.gif``) to ``out``."""
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import curvature, evaluate
    from .._io import atomic_path, capped_legend, save_figure
    from ._simulate import parse_popups

    t = jnp.linspace(0.0, 1.0, 200)
    popups = parse_popups(scenario.sections.get("popups"), scenario.dimension)
    if scenario.dimension == 3:  # top view and altitude profiles
        fig, (ax, side) = plt.subplots(1, 2, figsize=(11, 6),
                                       gridspec_kw={"width_ratios": [1, 1.4]})
    else:
        fig, ax = plt.subplots(figsize=(6, 6))
    shapes = [(ob, "0.5", 0.6, "known obstacle") for ob in scenario.obstacles]
    shapes += [(p.obstacle, "tab:red", 0.4, "pop-up") for p in popups]
    named = set()
    for ob, colour, alpha, kind in shapes:
        label = None if kind in named else kind
        named.add(kind)
        if ob.is_ball:
            ax.add_patch(matplotlib.patches.Circle(
                ob.center[:2], ob.radius, color=colour, alpha=alpha, label=label))
        else:
            _box(ax, ob.min, ob.max, color=colour, alpha=alpha, label=label)
    for e in res.events:
        if e["kind"] == "detected":
            _box(ax, e["lo"], e["hi"], fill=False, ls="--", ec="k")
            ax.plot(*e["position"][:2], "k^")
    for name, path in zip(res.names, res.flown, strict=False):
        pts = np.asarray(evaluate(path, t)).reshape(-1, path.dim)
        ax.plot(pts[:, 0], pts[:, 1], label=name)
    ax.set_aspect("equal")
    capped_legend(ax, loc="best")
    ax.set_title("flown paths, pop-ups (red), descriptions (dashed), detections (^)",
                 fontsize=9)
    if scenario.dimension == 3:
        _altitude_profiles(side, res, popups, scenario.obstacles, t)
        fig.tight_layout()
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
    capped_legend(ax, loc="best")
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

        with atomic_path(os.path.join(out, "flight.gif")) as tmp:
            FuncAnimation(fig, frame, frames=40).save(tmp, writer=PillowWriter(fps=10))
        plt.close(fig)


def _altitude_profiles(ax, res, popups, known, t):
    """Altitude against distance flown; each obstacle's height band (pop-ups
    red, known grey; a sphere's from its bottom to its top) over the stretch
    where the path is above or below its footprint (a ball's: its disc)."""
    from .. import evaluate
    from .._io import capped_legend

    obstacles = [(p.obstacle, "tab:red") for p in popups] + [(o, "0.5") for o in known]
    for k, (name, path) in enumerate(zip(res.names, res.flown, strict=False)):
        pts = np.asarray(evaluate(path, t)).reshape(-1, 3)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0),
                                                            axis=1))])
        line = ax.plot(s, pts[:, 2], label=name)[0]
        for ob, colour in obstacles:
            if ob.is_ball:
                c = np.asarray(ob.center)
                over = np.linalg.norm(pts[:, :2] - c[:2], axis=1) <= ob.radius
                lo, hi = c - ob.radius, c + ob.radius
            else:
                lo, hi = np.asarray(ob.min), np.asarray(ob.max)
                over = np.all((pts[:, :2] >= lo[:2]) & (pts[:, :2] <= hi[:2]), axis=1)
            if over.any():
                a, b = s[over].min(), s[over].max()
                ax.fill_between([a, b], lo[2], hi[2], color=colour, alpha=0.35,
                                ec=line.get_color(), lw=1.0 + k)
    ax.set_xlabel("distance flown [m]")
    ax.set_ylabel("altitude [m]")
    ax.set_title("altitude; obstacles below or above the path (edged in its colour)",
                 fontsize=9)
    capped_legend(ax, loc="best")
