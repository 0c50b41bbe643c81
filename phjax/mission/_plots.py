"""Mission figures (PNG) and the flight animation (GIF, matplotlib + pillow).

- ``mission.png``: the map (known obstacles grey, pop-ups red, dashed until
  detected), the offline plans (thin grey), the flown paths by phase (planned
  solid, tracking dotted, resumed dashed), detection points, the target's
  track, base B and target T;
- ``curvature.png``: ``|κ|`` of each flown path against time with its bound;
- ``separation.png``: the distance of every pair against time with ``Rs_i + Rs_j``;
- ``tracking.png``: estimation error per component and the detections timeline;
- ``mission.gif``: the flight, vehicles and target moving, pop-ups appearing
  when detected.
"""

from __future__ import annotations

import os

import numpy as np

from .._io import capped_legend, save_blitted_gif, save_figure
from ..avoidance._plots import _shape, popup_style

__all__ = ["FIGURES", "save_figures", "save_animation"]

FIGURES = ("mission.png", "curvature.png", "separation.png", "tracking.png")
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown",
            "tab:pink", "tab:olive", "tab:cyan")
_STYLE = {"planned": "-", "tracking": ":", "resumed": "--"}


def _tracks(res, dt=0.1):
    """Per vehicle ``(times, planar points)`` at ``dt`` along the flown path."""
    from .. import arc_length
    from ._certify import _positions

    out = []
    for v, path in zip(res.scenario.vehicles, res.paths, strict=True):
        seg = np.asarray(arc_length(path))
        t_end = float(seg.sum()) / v.speed
        t = np.append(np.arange(0.0, t_end, dt), t_end)
        out.append((t, _positions(path, seg, v.speed * t)))
    return out


def _target_track(res):
    if res.tracking is None:
        return None, None
    t = res.tracking.times + res.config.track_at_s
    return t, res.tracking.truth[0, :, :2]


def _draw_map(ax, res, *, detected=None):
    """Known obstacles and pop-ups (filled once in ``detected``, all when
    ``None``); returns the pop-ups' obstacles."""
    from ..avoidance._simulate import parse_popups

    for ob in res.scenario.obstacles:
        _shape(ax, ob, color="0.6", alpha=0.6)
    pops = parse_popups(res.scenario.sections.get("popups"), 2,
                        source=res.scenario.name)
    for k, p in enumerate(pops):
        _shape(ax, p.obstacle, **popup_style(detected is None or k in detected))
    return [p.obstacle for p in pops]


def plot_mission(res, ax=None, *, tracks=None):
    """The map with the offline plans, the flown paths by phase and the events."""
    import matplotlib.pyplot as plt

    from .. import evaluate

    if ax is None:
        _, ax = plt.subplots(figsize=(8, 5.5))
    _draw_map(ax, res)
    tt = np.linspace(0.0, 1.0, 60)
    for plan, g in zip(res.plans, res.groups, strict=True):
        pts = np.asarray(evaluate(plan.curves, tt))  # (n, K, M, 2)
        for j, _ in enumerate(g):
            m = np.asarray(plan.segment_mask[j])
            q = pts[j][m].reshape(-1, 2)
            ax.plot(q[:, 0], q[:, 1], color="0.55", lw=0.7)
    for i, (v, (t, q)) in enumerate(zip(res.scenario.vehicles,
                                        tracks or _tracks(res), strict=True)):
        c = _COLOURS[i % len(_COLOURS)]
        for label, a, b in res.phases[i]:
            sel = (t >= a - 1e-9) & (t <= b + 1e-9)
            ax.plot(q[sel, 0], q[sel, 1], _STYLE.get(label, "-"), color=c, lw=1.4,
                    label=f"{v.name} {label}")
        ax.plot(*v.start.position[:2], "o", color=c, ms=4)
        ax.plot(*v.goal.position[:2], "s", color=c, ms=4)
    for e in res.events:
        if e["kind"] == "detected" and e.get("position") is not None:
            ax.plot(*e["position"][:2], "x", color="tab:red", ms=5)
    tt_, tq = _target_track(res)
    if tq is not None:
        ax.plot(tq[:, 0], tq[:, 1], color="k", lw=1.2, label="target")
        ax.plot(*tq[0], "k^", ms=5)
    b = np.mean([v.start.position[:2] for v in res.scenario.vehicles], 0)
    g = np.mean([v.goal.position[:2] for v in res.scenario.vehicles], 0)
    ax.annotate("B", b, xytext=(-14, -4), textcoords="offset points", weight="bold")
    ax.annotate("T", g, xytext=(8, -4), textcoords="offset points", weight="bold")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    status = "all constraints certified" if res.feasible else "NOT certified"
    ax.set_title(f"{res.scenario.name}: {status}", fontsize=10)
    capped_legend(ax, 12, fontsize=6, ncol=3, loc="upper left")
    return ax


def plot_curvature(res, ax=None):
    """``|κ|`` of each flown path against time, with each vehicle's bound."""
    import matplotlib.pyplot as plt

    from .. import arc_length, curvature

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3))
    tt = np.linspace(0.0, 1.0, 24)
    for i, (v, path) in enumerate(zip(res.scenario.vehicles, res.paths, strict=True)):
        c = _COLOURS[i % len(_COLOURS)]
        seg = np.asarray(arc_length(path))
        k = np.abs(np.asarray(curvature(path, tt)))  # (K, M)
        t0 = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / v.speed
        times = t0[:, None] + tt[None] * (seg / v.speed)[:, None]
        ax.plot(times.ravel(), k.ravel(), color=c, lw=0.8, label=v.name)
        ax.axhline(v.max_curvature, color=c, ls="--", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|κ| [1/m]")
    capped_legend(ax, fontsize=7)
    ax.set_title("curvature of the flown paths (dashed: κmax)", fontsize=9)
    return ax


def plot_separation(res, ax=None, *, tracks=None):
    """3D distance of every pair of vehicles in flight against time."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3))
    tr = tracks or _tracks(res)
    veh = res.scenario.vehicles
    alt = res.config.altitudes
    for i in range(len(veh)):
        for j in range(i + 1, len(veh)):
            m = min(len(tr[i][0]), len(tr[j][0])) - 1
            if m <= 0:
                continue
            d = np.hypot(np.linalg.norm(tr[i][1][:m] - tr[j][1][:m], axis=-1),
                         alt[i] - alt[j])
            line, = ax.plot(tr[i][0][:m], d, lw=0.9,
                            label=f"{veh[i].name}-{veh[j].name}")
            ax.axhline(veh[i].safety_radius + veh[j].safety_radius,
                       color=line.get_color(), ls="--", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    ax.set_yscale("log")
    capped_legend(ax, fontsize=7)
    ax.set_title("separation in flight (dashed: Rs_i + Rs_j)", fontsize=9)
    return ax


def save_figures(res, out) -> list[str]:
    """Write the :data:`FIGURES` to ``out`` atomically; returns the paths."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    paths = []
    tr = _tracks(res)  # sampled once for the map and the separation plot
    for name, fn in (("mission.png", lambda r: plot_mission(r, tracks=tr)),
                     ("curvature.png", plot_curvature),
                     ("separation.png", lambda r: plot_separation(r, tracks=tr))):
        ax = fn(res)
        paths.append(save_figure(ax.figure, os.path.join(out, name), dpi=130,
                                 bbox_inches="tight"))
        plt.close(ax.figure)
    if res.tracking is not None:
        from ..tracking._plots import plot_coverage, plot_errors

        fig = plt.figure(figsize=(7, 7.5))
        gs = fig.add_gridspec(4, 1, height_ratios=[1, 1, 1, 1.1])
        axes = [fig.add_subplot(gs[k]) for k in range(3)]
        plot_errors(res.tracking, axes=axes)
        plot_coverage(res.tracking, ax=fig.add_subplot(gs[3]))
        fig.suptitle("tracking: estimation error (time from the hand-over) and "
                     "detections", fontsize=9)
        fig.tight_layout()
        paths.append(save_figure(fig, os.path.join(out, "tracking.png"), dpi=120))
        plt.close(fig)
    return paths


def save_animation(res, out, *, frames: int = 72, fps: int = 12) -> str:
    """Write ``out/mission.gif``: the swarm flying, the target moving, pop-ups
    filled once detected. Atomic (temporary file, then rename); the map is
    rendered once and each frame draws only the moving artists
    (:func:`phjax._io.save_blitted_gif`)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    tr = _tracks(res)
    t_end = max(t[-1] for t, _ in tr)
    ts = np.linspace(0.0, t_end, frames)
    tgt_t, tgt = _target_track(res)
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=70)
    allp = np.concatenate([q for _, q in tr])
    if tgt is not None:
        allp = np.concatenate([allp, tgt])
    lo, hi = allp.min(0) - 15, allp.max(0) + 15
    det = sorted((e["time_s"], e["obstacle"]) for e in res.events
                 if e["kind"] == "detected")
    pops = _draw_map(ax, res, detected=set())
    found = [_shape(ax, ob, **popup_style(True)) for ob in pops]
    colours = [_COLOURS[i % len(_COLOURS)] for i in range(len(tr))]
    flown = [ax.plot([], [], color=c, lw=1.2)[0] for c in colours]
    heads = [ax.plot([], [], "o", color=c, ms=5)[0] for c in colours]
    tgt_line = ax.plot([], [], color="k", lw=0.8)[0]
    tgt_head = ax.plot([], [], "k^", ms=6)[0]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    title = ax.set_title(" ", fontsize=9)
    moving = [*found, *flown, *heads, tgt_line, tgt_head, title]

    def update(now):
        seen = {o for t, o in det if t <= now}
        for k, patch in enumerate(found):
            patch.set_visible(k in seen)
        for (t, q), line, head in zip(tr, flown, heads, strict=True):
            sel = t <= now
            line.set_data(q[sel, 0], q[sel, 1])
            j = min(int(np.searchsorted(t, now)), len(t) - 1)
            head.set_data([q[j, 0]], [q[j, 1]])
        if tgt is not None and now >= tgt_t[0]:
            j = min(int(np.searchsorted(tgt_t, now)), len(tgt_t) - 1)
            tgt_line.set_data(tgt[: j + 1, 0], tgt[: j + 1, 1])
            tgt_head.set_data([tgt[j, 0]], [tgt[j, 1]])
        title.set_text(f"{res.scenario.name}  t = {now:5.1f} s")

    path = save_blitted_gif(fig, moving, update, ts, os.path.join(out, "mission.gif"),
                            fps=fps)
    plt.close(fig)
    return path
