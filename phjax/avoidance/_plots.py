"""Figures of ``phjax avoid``: paths with obstacles and detection points, curvature
profiles with the bound (thesis figs 6.30–6.39), optional GIF of the flight."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["popup_style", "save_animation", "save_figures", "timed_positions"]


def _box(ax, lo, hi, **kw):
    import matplotlib.patches as mp

    return ax.add_patch(mp.Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], **kw))


def _shape(ax, ob, **kw):
    """An obstacle's footprint (a ball's disc, a box's rectangle) on ``ax``."""
    import matplotlib.patches as mp

    if ob.is_ball:
        return ax.add_patch(mp.Circle(ob.center[:2], ob.radius, **kw))
    return _box(ax, ob.min, ob.max, **kw)


def popup_style(seen: bool) -> dict:
    """Patch style of a pop-up: red and filled once detected, a dashed red
    outline before (the mission's and the avoidance animation's)."""
    return dict(fill=seen, alpha=0.45 if seen else 0.9, color="tab:red",
                ls="-" if seen else "--", lw=1.0)


def timed_positions(scenario, res, times):
    """Each vehicle's position at ``times`` [s] along its flown path: arc
    length at its airspeed, which changes at each re-timing (``res.retimings``),
    held at the goal after arrival. Returns ``(n, T, dim)``."""
    from .. import arc_length
    from ..mission._certify import _positions

    times = np.asarray(times, float)
    out = []
    for name, path, v in zip(res.names, res.flown, scenario.vehicles, strict=True):
        seg = np.asarray(arc_length(path)).reshape(-1)
        knots_t, knots_s, speed = [0.0], [0.0], v.speed
        for r in sorted((r for r in res.retimings if r["vehicle"] == name),
                        key=lambda r: r["time_s"]):
            knots_s.append(knots_s[-1] + speed * (r["time_s"] - knots_t[-1]))
            knots_t.append(r["time_s"])
            speed = r["speed_to"]
        s = np.where(times <= knots_t[-1], np.interp(times, knots_t, knots_s),
                     knots_s[-1] + speed * (times - knots_t[-1]))
        out.append(_positions(path, seg, np.clip(s, 0.0, seg.sum())))
    return np.stack(out)


def save_figures(scenario, res, out, *, gif=False):
    """Write ``paths.png`` (in 3D with altitude profiles beside the top view)
    and ``curvature.png`` (and ``flight.gif``) to ``out``."""
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import curvature, evaluate
    from .._io import capped_legend, save_figure
    from ._simulate import parse_popups

    t = jnp.linspace(0.0, 1.0, 200)
    popups = parse_popups(scenario.sections.get("popups"), scenario.dimension)
    flown = [np.asarray(evaluate(p, t)).reshape(-1, p.dim) for p in res.flown]
    obstacles = list(scenario.obstacles) + [p.obstacle for p in popups]
    lo, hi = _extent(flown, obstacles)
    # the top view's axes take the data's aspect (equal scales), the legend
    # goes below them: it never hides a path or an obstacle
    height = float(np.clip(6.0 * (hi[1] - lo[1]) / (hi[0] - lo[0]), 2.5, 7.5))
    if scenario.dimension == 3:  # top view and altitude profiles
        fig, (ax, side) = plt.subplots(1, 2, figsize=(12, max(height, 4.0) + 1.4),
                                       gridspec_kw={"width_ratios": [1, 1.2]},
                                       layout="constrained")
    else:
        fig, ax = plt.subplots(figsize=(7, height + 1.4), layout="constrained")
    shapes = [(ob, "0.5", 0.6, "known obstacle") for ob in scenario.obstacles]
    shapes += [(p.obstacle, "tab:red", 0.4, "pop-up") for p in popups]
    named = set()
    for ob, colour, alpha, kind in shapes:
        _shape(ax, ob, color=colour, alpha=alpha,
               label=None if kind in named else kind)
        named.add(kind)
    first = True
    for e in res.events:
        if e["kind"] == "detected":
            _box(ax, e["lo"], e["hi"], fill=False, ls="--", ec="k",
                 label="description" if first else None)
            ax.plot(*e["position"][:2], "k^", label="detection" if first else None)
            first = False
    for name, pts in zip(res.names, flown, strict=True):
        ax.plot(pts[:, 0], pts[:, 1], label=name)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    verdict = "feasible" if res.feasible else "INFEASIBLE"
    ax.set_title(f"{scenario.name}: flown paths ({verdict})", fontsize=9)
    labels = ax.get_legend_handles_labels()[1]
    capped_legend(ax, on=fig, loc="outside lower center", fontsize=8,
                  ncol=min(5, max(1, len(labels))))
    if scenario.dimension == 3:
        _altitude_profiles(side, res, popups, scenario.obstacles, t)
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
        save_animation(scenario, res, popups, os.path.join(out, "flight.gif"),
                       extent=(lo, hi))


def _extent(paths, obstacles, pad=0.06):
    """Planar bounding box of the paths and the obstacles' footprints, padded."""
    pts = [p[:, :2] for p in paths]
    for ob in obstacles:
        if ob.is_ball:
            c = np.asarray(ob.center[:2])
            pts.append(np.stack([c - ob.radius, c + ob.radius]))
        else:
            pts.append(np.stack([np.asarray(ob.min[:2]), np.asarray(ob.max[:2])]))
    allp = np.concatenate(pts)
    lo, hi = allp.min(0), allp.max(0)
    span = np.maximum(hi - lo, 1.0)
    return lo - pad * span.max(), hi + pad * span.max()


def save_animation(scenario, res, popups, path, *, extent, frames=60, fps=12):
    """``flight.gif``: the vehicles at their true positions in time (their
    airspeeds and re-timings), trails, known obstacles grey, each pop-up a
    dashed outline until its first detection, then filled."""
    import matplotlib.pyplot as plt

    from .._io import save_blitted_gif

    t_end = float(np.max(res.arrival_times))
    ts = np.linspace(0.0, t_end, frames)
    pos = timed_positions(scenario, res, ts)
    lo, hi = extent
    height = float(np.clip(5.5 * (hi[1] - lo[1]) / (hi[0] - lo[0]), 2.5, 6.0))
    fig, ax = plt.subplots(figsize=(6, height + 0.8), dpi=70, layout="constrained")
    for ob in scenario.obstacles:
        _shape(ax, ob, color="0.6", alpha=0.6)
    detected = {}
    for e in res.events:
        if e["kind"] == "detected":
            detected.setdefault(e["obstacle"], e["time_s"])
    for p in popups:
        _shape(ax, p.obstacle, **popup_style(False))
    found = [_shape(ax, p.obstacle, **popup_style(True)) for p in popups]
    trails = [ax.plot([], [], lw=1.2)[0] for _ in res.names]
    heads = [ax.plot([], [], "o", ms=5, color=tr.get_color())[0] for tr in trails]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    title = ax.set_title(" ", fontsize=9)

    def update(k):
        for j, patch in enumerate(found):
            patch.set_visible(detected.get(j, np.inf) <= ts[k])
        for i, (trail, head) in enumerate(zip(trails, heads, strict=True)):
            trail.set_data(pos[i, : k + 1, 0], pos[i, : k + 1, 1])
            head.set_data([pos[i, k, 0]], [pos[i, k, 1]])
        title.set_text(f"{scenario.name}  t = {ts[k]:5.1f} s")

    save_blitted_gif(fig, [*found, *trails, *heads, title], update, range(frames),
                     path, fps=fps)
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
