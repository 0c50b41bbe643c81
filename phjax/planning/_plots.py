"""Planner figures: lazy matplotlib, ``ax=None`` in (a new Figure's Axes), Axes out.

Result plots (paths, separation, curvature, torsion) are shared with the CLI
(:mod:`._cli_plots`); this module adds the thesis' construction figures.
"""

from __future__ import annotations

import numpy as np

from ._cli_plots import (  # noqa: F401  (re-exported)
    _new_axes,
    chain_samples,
    distance_profiles,
    plot_curvature,
    plot_paths,
    plot_separation,
    plot_torsion,
)

__all__ = [
    "plot_branches",
    "plot_curvature",
    "plot_pair_distance",
    "plot_paths",
    "plot_separation",
    "plot_torsion",
]


def plot_branches(scenario, ax=None, *, gain: float = 1.0, num: int = 200):
    """The four planar Hermite interpolants of every vehicle with their control
    polygons (thesis fig 2.3); the minimum-energy one is drawn solid.

    Args:
        scenario: a planar :class:`~phjax.planning.Scenario`.
        ax: Axes or None.
        gain: end-derivative magnitude in chord units.

    Returns:
        The Axes.
    """
    import jax.numpy as jnp

    from .. import bending_energy, evaluate, planar_hermite

    ax = _new_axes(ax)
    t = jnp.linspace(0.0, 1.0, num)
    for v in scenario.vehicles:
        p0, p1 = np.asarray(v.start.position), np.asarray(v.goal.position)
        chord = np.linalg.norm(p1 - p0)
        c = planar_hermite(
            jnp.asarray(p0),
            jnp.asarray(gain * chord * np.asarray(v.start.direction)),
            jnp.asarray(p1),
            jnp.asarray(gain * chord * np.asarray(v.goal.direction)),
        )
        e = np.asarray(bending_energy(c, nodes=64))
        pts = np.asarray(evaluate(c, t))
        cp = np.asarray(c.control_points)
        for b in range(4):
            best = b == int(np.argmin(e))
            (line,) = ax.plot(
                *pts[b].T, lw=2.0 if best else 0.8, ls="-" if best else ":"
            )
            ax.plot(*cp[b].T, "o--", ms=2.5, lw=0.5, color=line.get_color())
        ax.annotate(v.name, p0, fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("four PH quintic interpolants (solid: minimum energy)")
    return ax


def plot_pair_distance(result, scenario, i: int, j: int, ax=None):
    """Distance between vehicles ``i`` and ``j`` over time with ``Rs_i + Rs_j``
    (thesis figs 2.10, 2.12, 2.14; 3.13–3.17).

    Returns:
        The Axes.
    """
    ax = _new_axes(ax)
    speeds = [v.speed for v in scenario.vehicles]
    times, dist = distance_profiles(result, speeds)
    need = scenario.vehicles[i].safety_radius + scenario.vehicles[j].safety_radius
    ax.plot(times, dist[i, j], label=f"{result.names[i]}-{result.names[j]}")
    ax.axhline(need, ls="--", color="k", lw=0.8, label="required")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    ax.legend()
    return ax
