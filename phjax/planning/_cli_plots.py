"""Figures of a planned swarm for ``phjax plan``: paths with obstacles, pairwise
distances over time, curvature and torsion along the paths.

Matplotlib is imported lazily; every function takes ``ax=None`` (a new
:class:`matplotlib.figure.Figure` is made, never through ``pyplot``, so there is
no global state) and returns the Axes. Nothing is shown; :func:`save_figures`
writes PNGs.

The profiles come from the result's exact PH curves sampled densely: positions
and exact arc length per segment (:func:`phjax.evaluate`,
:func:`phjax.arc_length`), with vehicle ``i`` at arc length ``V_i t`` at time
``t`` (held at its goal after arriving).
"""

from __future__ import annotations

import os

import numpy as np

from .._io import MAX_LEGEND_ENTRIES, save_figure

__all__ = [
    "chain_samples",
    "distance_profiles",
    "plot_curvature",
    "plot_paths",
    "plot_separation",
    "plot_torsion",
    "save_figures",
]


def _new_axes(ax, projection=None):
    if ax is not None:
        return ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 5.2), layout="constrained")
    return fig.add_subplot(projection=projection)


# A legend lists at most MAX_LEGEND_ENTRIES curves; a crowd's other curves are
# drawn thin and grey under one entry, so the axes keep their size however many
# vehicles (or pairs: n (n - 1) / 2) a scenario holds.
def _highlighted(scores, limit: int = MAX_LEGEND_ENTRIES):
    """Which of the curves scored ``scores`` (smaller = closer to its bound) get
    their own colour and legend entry: all of them up to ``limit``, else the
    ``limit - 1`` smallest (one entry is kept for the others)."""
    scores = np.asarray(scores, dtype=float)
    if scores.size <= limit:
        return np.ones(scores.size, bool)
    keep = np.zeros(scores.size, bool)
    keep[np.argsort(scores, kind="stable")[: limit - 1]] = True
    return keep


# the named curves' colours when grey lines stand for the others: the default
# cycle without its grey (C7)
_NAMED_COLOURS = tuple(f"C{k}" for k in (0, 1, 2, 3, 4, 5, 6, 8, 9))


def _curve_styles(keep, what: str):
    """Line styles for curves flagged by :func:`_highlighted`, and the order
    to draw them in (named first, so the legend lists them before the others)."""
    keep = np.asarray(keep, bool)
    if keep.all():
        return [{} for _ in keep], list(range(keep.size))
    styles, k = [], 0
    for named in keep:
        if named:
            styles.append({"color": _NAMED_COLOURS[k % len(_NAMED_COLOURS)],
                           "zorder": 2})
            k += 1
        else:
            styles.append({"color": "0.6", "lw": 0.6, "alpha": 0.7, "zorder": 1,
                           "label": None})
    order = [int(i) for i in np.flatnonzero(keep)] + [
        int(i) for i in np.flatnonzero(~keep)]
    styles[order[k]]["label"] = f"{int(np.sum(~keep))} other {what}"
    return styles, order


def chain_samples(result, num: int = 400, *, what: str = "position"):
    """Dense samples of every vehicle's chain of segments.

    Args:
        result: a :class:`~phjax.planning.PlanResult` (curves ``(n, K)``).
        num: samples per segment.
        what: ``"position"``, ``"curvature"`` or ``"torsion"``.

    Returns:
        ``(s, values)``: lists (one entry per vehicle) of the chain arc length
        ``(m,)`` and the sampled quantity ``(m, dim)`` or ``(m,)``, over the
        segments in use.
    """
    import jax.numpy as jnp

    from .. import PHQuintic, arc_length, curvature, evaluate, torsion

    cp = np.asarray(result.curves.control_points)
    pre = np.asarray(result.curves.preimage)
    curves = PHQuintic(jnp.asarray(cp), jnp.asarray(pre))
    t = jnp.linspace(0.0, 1.0, num, dtype=curves.control_points.dtype)
    s_seg = np.asarray(arc_length(curves, t))  # (n, K, M)
    fn = {"position": evaluate, "curvature": curvature, "torsion": torsion}[what]
    vals = np.asarray(fn(curves, t))
    mask = np.asarray(result.segment_mask, dtype=bool)
    seg_len = np.where(mask, s_seg[..., -1], 0.0)
    offset = np.cumsum(seg_len, axis=-1) - seg_len  # (n, K)
    s_all = s_seg + offset[..., None]
    out_s, out_v = [], []
    for i in range(mask.shape[0]):
        used = mask[i]
        out_s.append(s_all[i][used].reshape(-1))
        out_v.append(vals[i][used].reshape((-1,) + vals.shape[3:]))
    return out_s, out_v


def distance_profiles(result, speeds, num_times: int = 2000):
    """Pairwise distances over time at constant airspeeds.

    Args:
        result: a :class:`~phjax.planning.PlanResult`.
        speeds: airspeeds ``(n,)`` [m/s].
        num_times: time samples from 0 to the last arrival.

    Returns:
        ``(times (T,), distances (n, n, T))``.
    """
    s_list, p_list = chain_samples(result, 600)
    speeds = np.asarray(speeds, dtype=float)
    lengths = np.array([s[-1] for s in s_list])
    t_end = float(np.max(lengths / speeds))
    times = np.linspace(0.0, t_end, num_times)
    pos = []
    for s, p, v in zip(s_list, p_list, speeds, strict=True):
        target = np.minimum(v * times, s[-1])
        pos.append(
            np.stack([np.interp(target, s, p[:, k]) for k in range(p.shape[1])], -1)
        )
    pos = np.stack(pos)  # (n, T, dim)
    dist = np.linalg.norm(pos[:, None] - pos[None, :], axis=-1)
    return times, dist


def _draw_obstacles_2d(ax, scenario, inflate: float):
    from matplotlib.patches import Circle, FancyBboxPatch, Rectangle

    for ob in scenario.obstacles:
        if ob.is_ball:
            ax.add_patch(Circle(ob.center, ob.radius, color="0.35", alpha=0.8))
            ax.add_patch(
                Circle(ob.center, ob.radius + inflate, fill=False, ls="--", ec="0.4")
            )
        else:
            lo, hi = np.asarray(ob.min), np.asarray(ob.max)
            ax.add_patch(Rectangle(lo, *(hi - lo), color="0.35", alpha=0.8))
            # the exact Rs-offset of a rectangle: a rounded rectangle
            ax.add_patch(
                FancyBboxPatch(
                    lo,
                    *(hi - lo),
                    boxstyle=f"round,pad={inflate}",
                    fill=False,
                    ls="--",
                    ec="0.4",
                )
            )
        if scenario.options.enclosing_ball and not ob.is_ball:
            ball = ob.enclosing_ball()
            ax.add_patch(Circle(ball.center, ball.radius, fill=False, ls=":", ec="0.2"))


def _draw_obstacles_3d(ax, scenario):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    for ob in scenario.obstacles:
        if ob.is_ball:
            c, r = np.asarray(ob.center), ob.radius
            ax.plot_surface(
                c[0] + r * np.cos(u) * np.sin(v),
                c[1] + r * np.sin(u) * np.sin(v),
                c[2] + r * np.cos(v),
                color="0.4",
                alpha=0.5,
                linewidth=0,
            )
        else:
            lo, hi = np.asarray(ob.min), np.asarray(ob.max)
            corners = np.array(
                [
                    [x, y, z]
                    for x in (lo[0], hi[0])
                    for y in (lo[1], hi[1])
                    for z in (lo[2], hi[2])
                ]
            )  # index 4 ix + 2 iy + iz
            quads = (
                (0, 1, 3, 2),
                (4, 5, 7, 6),
                (0, 1, 5, 4),
                (2, 3, 7, 6),
                (0, 2, 6, 4),
                (1, 3, 7, 5),
            )
            faces = [corners[list(q)] for q in quads]
            ax.add_collection3d(Poly3DCollection(faces, color="0.4", alpha=0.35))


def plot_paths(result, scenario, ax=None, *, num: int = 400):
    """Paths of all vehicles with start/goal markers, safety discs (radius Rs) at
    the start and goal, obstacles in their exact geometry and, dashed, each
    obstacle grown by the largest Rs (the region the paths must avoid).

    Returns:
        The Axes (3D Axes for 3D scenarios).
    """
    dim = scenario.dimension
    ax = _new_axes(ax, "3d" if dim == 3 else None)
    _, pos = chain_samples(result, num)
    rs = max(v.safety_radius for v in scenario.vehicles)
    # a crowd is named at its starts instead of in a legend taller than the axes
    legend = len(result.names) <= MAX_LEGEND_ENTRIES
    if dim == 2:
        from matplotlib.patches import Circle

        _draw_obstacles_2d(ax, scenario, rs)
        for name, p, v in zip(result.names, pos, scenario.vehicles, strict=True):
            (line,) = ax.plot(p[:, 0], p[:, 1], label=name if legend else None)
            for q in (v.start.position, v.goal.position):
                ax.add_patch(
                    Circle(q, v.safety_radius, fill=False, ec=line.get_color(), lw=0.8)
                )
            ax.plot(*v.start.position, "o", color=line.get_color())
            ax.plot(*v.goal.position, "s", color=line.get_color())
            if not legend:
                ax.annotate(name, v.start.position, fontsize=6,
                            color=line.get_color(), xytext=(3, 3),
                            textcoords="offset points")
        ax.set_aspect("equal", adjustable="datalim")
    else:
        _draw_obstacles_3d(ax, scenario)
        for name, p, v in zip(result.names, pos, scenario.vehicles, strict=True):
            (line,) = ax.plot(p[:, 0], p[:, 1], p[:, 2],
                              label=name if legend else None)
            ax.scatter(*v.start.position, marker="o", color=line.get_color())
            ax.scatter(*v.goal.position, marker="s", color=line.get_color())
            if not legend:
                ax.text(*v.start.position, name, fontsize=6, color=line.get_color())
        ax.set_zlabel("z [m]")
        allp = np.concatenate(pos)
        ax.set_box_aspect(np.maximum(np.ptp(allp, axis=0), 1e-9))  # equal scales
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    status = "feasible" if result.feasible else "INFEASIBLE"
    ax.set_title(f"{scenario.name} ({result.method}, {status})")
    if legend:
        ax.legend(loc="best", fontsize="small")
    return ax


def plot_separation(result, scenario, ax=None, *, num_times: int = 2000):
    """Distance between every pair of vehicles over time, with the required
    distance ``Rs_i + Rs_j`` (2 Rs for equal radii) as a dashed line. Beyond
    :data:`MAX_LEGEND_ENTRIES` pairs, the pairs that come closest to their
    required distance are coloured and named; the others are thin grey lines.

    Returns:
        The Axes.
    """
    ax = _new_axes(ax)
    speeds = [v.speed for v in scenario.vehicles]
    rs = [v.safety_radius for v in scenario.vehicles]
    n = len(result.names)
    if n < 2:
        ax.text(0.5, 0.5, "single vehicle", ha="center", transform=ax.transAxes)
        return ax
    times, dist = distance_profiles(result, speeds, num_times)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    margin = [np.min(dist[i, j]) - rs[i] - rs[j] for i, j in pairs]
    keep = _highlighted(margin, MAX_LEGEND_ENTRIES - 1)  # one for `required`
    styles, order = _curve_styles(keep, "pairs")
    for k in order:
        i, j = pairs[k]
        style = {"label": f"{result.names[i]}–{result.names[j]}"} | styles[k]
        ax.plot(times, dist[i, j], **style)
    required = {rs[i] + rs[j] for i, j in pairs}
    for k, r in enumerate(sorted(required)):
        label = "required (Rs_i + Rs_j)" if k == 0 else None
        ax.axhline(r, color="k", ls="--", lw=1, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    ax.set_ylim(bottom=0)
    ax.set_title("pairwise distance")
    ax.legend(loc="best", fontsize="small")
    return ax


def _profile(result, scenario, ax, what, bound_key, ylabel):
    ax = _new_axes(ax)
    s_list, k_list = chain_samples(result, 800, what=what)
    bounds = [getattr(v, bound_key) for v in scenario.vehicles]
    # a crowd names its vehicles nearest their bound (relative margin)
    keep = _highlighted([
        (b - np.max(np.abs(k))) / b if np.isfinite(b) else np.inf
        for k, b in zip(k_list, bounds, strict=True)
    ])
    styles, order = _curve_styles(keep, "vehicles")
    for i in order:
        b = bounds[i]
        style = {"label": result.names[i]} | styles[i]
        (line,) = ax.plot(s_list[i], k_list[i], **style)
        if np.isfinite(b):
            ax.axhline(b, color=line.get_color(), ls="--", lw=0.8)
            if scenario.dimension == 2 or what == "torsion":
                ax.axhline(-b, color=line.get_color(), ls="--", lw=0.8)
    ax.set_xlabel("arc length [m]")
    ax.set_ylabel(ylabel)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_curvature(result, scenario, ax=None):
    """Curvature along each path (signed in 2D) with ``±κmax`` dashed."""
    ax = _profile(result, scenario, ax, "curvature", "max_curvature", "curvature [1/m]")
    ax.set_title("curvature")
    return ax


def plot_torsion(result, scenario, ax=None):
    """Torsion along each path (3D) with ``±τmax`` dashed."""
    ax = _profile(result, scenario, ax, "torsion", "max_torsion", "torsion [1/m]")
    ax.set_title("torsion")
    return ax


def save_figures(result, scenario, outdir) -> list[str]:
    """Write ``paths.png``, ``separation.png``, ``curvature.png`` (and
    ``torsion.png`` in 3D) into ``outdir``, each atomically; returns the paths
    written."""
    os.makedirs(outdir, exist_ok=True)
    plots = [
        ("paths.png", plot_paths),
        ("separation.png", plot_separation),
        ("curvature.png", plot_curvature),
    ]
    if scenario.dimension == 3:
        plots.append(("torsion.png", plot_torsion))
    written = []
    for fname, fn in plots:
        ax = fn(result, scenario)
        path = os.path.join(outdir, fname)
        save_figure(ax.figure, path, dpi=120)  # atomic: temp file, then rename
        written.append(path)
    return written
