"""Independent certificate of a mission's flown paths.

Whatever each stage certified on its own, the mission report re-checks the
paths actually flown, stage pieces concatenated, with one uniform method:

- **curvature**: the exact ``max |κ|`` of every segment
  (:func:`phjax.max_curvature`, roots of the curvature's derivative) against
  the vehicle's κmax;
- **G² joins**: position, unit-tangent and signed-curvature gaps between
  consecutive segments (tolerance :data:`JOIN_TOL`);
- **clearance**: distance of the flown planar path to every obstacle (known
  and pop-up, true geometry; the obstacles are vertical prisms; a pop-up from
  the instant it appears, ``appears_at_s``) at arc-length samples ``h``
  apart, minus ``h / 2`` (a point between two samples is at most ``h / 2``
  from one of them; the distance is 1-Lipschitz), against the safety
  radius; samples whose bound falls short are resampled 100 times finer
  around them (:func:`_certified_min`), so a true margin of a few millimetres
  still certifies;
- **separation**: 3D distance between every two vehicles in flight (planar
  position and altitude) at common instants ``Δt`` apart, minus
  ``(V_i + V_j) Δt / 2``, against ``Rs_i + Rs_j``, refined the same way; a
  vehicle leaves the airspace when it reaches its goal.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import _aot

__all__ = ["JOIN_TOL", "certify_mission"]

#: G² join tolerances: position [m], unit tangent, curvature [1/m].
JOIN_TOL = (1e-6, 1e-6, 1e-6)
#: Certificate sampling interval [s] (arc-length step ``V dt``).
SAMPLE_DT = 0.01


def _distance(pts, ob):
    """Signed planar distance of points ``(P, 2)`` to an obstacle (negative inside)."""
    if ob.is_ball:
        return np.linalg.norm(pts - np.asarray(ob.center)[:2], axis=-1) - ob.radius
    lo, hi = np.asarray(ob.min)[:2], np.asarray(ob.max)[:2]
    out = np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0.0), axis=-1)
    inside = np.min(np.minimum(pts - lo, hi - pts), axis=-1)
    return np.where(inside > 0, -inside, out)


def _pad(a, n):
    """``a`` padded to ``n`` rows by repeating its last row."""
    return np.concatenate([a, np.repeat(a[-1:], n - len(a), 0)])


def _padded(paths):
    """All vehicles' segments in one batch padded to a bucket size (one compile
    per bucket); returns ``(curves (B,), owner (S,))`` with ``S`` real segments."""
    from .. import PHQuintic
    from ..planning._compile import bucket_capacity

    cp = np.concatenate([np.asarray(p.control_points) for p in paths])
    pre = np.concatenate([np.asarray(p.preimage) for p in paths])
    owner = np.concatenate([np.full(p.control_points.shape[0], i)
                            for i, p in enumerate(paths)])
    b = bucket_capacity(cp.shape[0])
    return PHQuintic(jnp.asarray(_pad(cp, b)), jnp.asarray(_pad(pre, b))), owner


@_aot.jit
def _chain_points(cp, pre, cum, n_real, s):
    """Points at chain arc lengths ``s`` ``(M,)`` of a padded chain ``(K, 6, d)``."""
    from ..geometry._curve import PHQuintic, _param_jit

    k = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, n_real - 1)
    local = s - cum[k]
    seg = PHQuintic(cp[k], pre[k])
    t = _param_jit(seg, local[:, None])[:, 0]
    i = jnp.arange(6, dtype=cp.dtype)
    binom = jnp.asarray([1.0, 5.0, 10.0, 10.0, 5.0, 1.0], cp.dtype)
    basis = binom * t[:, None] ** i * (1.0 - t[:, None]) ** (5.0 - i)
    return jnp.einsum("mi,mid->md", basis, cp[k])


def _positions(path, seg_len, s):
    """Planar points at arc lengths ``s`` of a chain (buckets: few compiles)."""
    from ..planning._compile import bucket_capacity

    K = seg_len.shape[0]
    kb, mb = bucket_capacity(K), bucket_capacity(len(s))
    cp = _pad(np.asarray(path.control_points), kb)
    pre = _pad(np.asarray(path.preimage), kb)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    cum = np.concatenate([cum[:-1], np.full(kb - K, cum[-1])])
    sp = _pad(np.asarray(s, float), mb)
    out = _chain_points(jnp.asarray(cp), jnp.asarray(pre), jnp.asarray(cum), K,
                        jnp.asarray(sp))
    return np.asarray(out)[: len(s)]


@jax.jit
def _end_states(curves):
    """Position, first derivative and curvature at both ends of every segment."""
    from .. import curvature, evaluate

    t = jnp.asarray([0.0, 1.0], curves.dtype)
    return evaluate(curves, t), evaluate(curves, t, derivative=1), curvature(curves, t)


def _join_gaps(curves, owner):
    """Per vehicle the largest position, tangent and curvature gaps between
    consecutive segments."""
    n = len(owner)
    p, d, k = (np.asarray(x)[:n] for x in _end_states(curves))
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    out = []
    for i in range(int(owner.max()) + 1):
        sel = np.flatnonzero(owner == i)
        if len(sel) < 2:
            out.append((0.0, 0.0, 0.0))
            continue
        a, b = sel[:-1], sel[1:]
        out.append((float(np.linalg.norm(p[b, 0] - p[a, 1], axis=-1).max()),
                    float(np.linalg.norm(u[b, 0] - u[a, 1], axis=-1).max()),
                    float(np.abs(k[b, 0] - k[a, 1]).max())))
    return out


def _certified_min(fn, x, d, slack, need, factor: int = 100) -> float:
    """Lower bound of ``min f`` over ``[x_0, x_-1]`` for ``f`` sampled as ``d`` at
    ``x`` (spacing at most ``dx``) with ``slack >= Lip(f) dx / 2``: every sample
    whose bound ``d - slack`` falls below ``need`` has its two neighbouring
    intervals resampled ``factor`` times finer (``fn(x_fine)``)."""
    flagged = d - slack < need
    lb = float(np.min(np.where(flagged, np.inf, d - slack), initial=np.inf))
    if flagged.any():
        dx = float(np.max(np.diff(x))) if len(x) > 1 else 0.0
        k = np.flatnonzero(flagged)
        xf = x[k][:, None] + np.linspace(-dx, dx, 2 * factor + 1)[None]
        xf = np.unique(np.clip(xf.ravel(), x[0], x[-1]))
        lb = min(lb, float(np.min(fn(xf))) - slack / factor)
    return lb


def certify_mission(scenario, cfg, paths, *, dt: float = SAMPLE_DT) -> dict:
    """Certify the flown planar chains ``paths`` (one :class:`~phjax.PHQuintic` of
    batch ``(n_i,)`` per vehicle) of a mission (module doc).

    Returns:
        dict with per-vehicle ``lengths``, ``arrival_times``, ``max_curvature``,
        ``bending_energy``, ``joins`` ``[(position, tangent, curvature)]``,
        ``clearance`` (certified lower bound per vehicle), ``popup_clearance``
        (per pop-up, the smallest clearance margin above the safety radius over
        all vehicles), the pairwise ``min_separation`` (3D)
        and ``min_planar_separation``, the ``margins`` (``>= 0`` holds) and
        ``feasible``.
    """
    from .. import arc_length, bending_energy, max_curvature
    from ..avoidance._simulate import parse_popups

    veh = scenario.vehicles
    n = len(veh)
    pops = parse_popups(scenario.sections.get("popups"), 2, source=scenario.name)
    popups = [p.obstacle for p in pops]
    known = list(scenario.obstacles)
    alt = np.asarray(cfg.altitudes, float)
    curves, owner = _padded(paths)
    m = len(owner)
    seg_len_all = np.asarray(arc_length(curves))[:m]
    kmax_all = np.asarray(max_curvature(curves))[:m]
    energy_all = np.asarray(bending_energy(curves))[:m]
    joins = _join_gaps(curves, owner)
    lengths, kmax, energy, clear, arrive, lens = [], [], [], [], [], []
    pop_clear = np.full(len(popups), math.inf)
    tracks = []
    for i, v in enumerate(veh):
        sel = owner == i
        seg_len = seg_len_all[sel]
        lens.append(seg_len)
        lengths.append(float(seg_len.sum()))
        kmax.append(float(kmax_all[sel].max()))
        energy.append(float(energy_all[sel].sum()))
        arrive.append(lengths[-1] / v.speed)
        t = np.append(np.arange(0.0, arrive[-1], dt), arrive[-1])
        s_arc = v.speed * t
        pts = _positions(paths[i], seg_len, s_arc)
        tracks.append((t, pts))
        h = v.speed * dt / 2  # |d distance / d s| <= 1

        def clearance(ob, since=0.0, path=paths[i], seg_len=seg_len, pts=pts,
                      s_arc=s_arc, h=h, rs=v.safety_radius, t=t, speed=v.speed):
            fn = lambda x: _distance(_positions(path, seg_len, x), ob)  # noqa: E731
            if since <= 0.0:
                return _certified_min(fn, s_arc, _distance(pts, ob), h, rs)
            if since >= t[-1]:  # it appears after the arrival
                return math.inf
            # from the instant it appears (an exact first sample, then the grid)
            x = np.concatenate([[speed * since], s_arc[t > since]])
            return _certified_min(fn, x, fn(x), h, rs)

        d_known = min((clearance(ob) for ob in known), default=math.inf)
        d_pop = [clearance(p.obstacle, p.appears_at_s) for p in pops]
        if d_pop:  # margin: clearance above this vehicle's safety radius
            pop_clear = np.minimum(pop_clear, np.asarray(d_pop) - v.safety_radius)
        clear.append(min([d_known] + d_pop))
    sep = np.full((n, n), math.inf)
    planar = np.full((n, n), math.inf)
    need = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            m = min(len(tracks[i][0]), len(tracks[j][0]))
            m -= 1  # the last sample is the arrival instant, not on the grid
            if m <= 0:
                continue
            dxy = np.linalg.norm(tracks[i][1][:m] - tracks[j][1][:m], axis=-1)
            d3 = np.hypot(dxy, alt[i] - alt[j])
            slack = (veh[i].speed + veh[j].speed) * dt / 2
            need[i, j] = need[j, i] = veh[i].safety_radius + veh[j].safety_radius

            def dist(tt, i=i, j=j):
                a = _positions(paths[i], lens[i], veh[i].speed * tt)
                b = _positions(paths[j], lens[j], veh[j].speed * tt)
                return np.hypot(np.linalg.norm(a - b, axis=-1), alt[i] - alt[j])

            sep[i, j] = sep[j, i] = _certified_min(dist, tracks[i][0][:m], d3, slack,
                                                   need[i, j])
            planar[i, j] = planar[j, i] = float(dxy.min())
    rs = np.array([v.safety_radius for v in veh])
    kref = np.array([v.max_curvature for v in veh])
    jn = np.asarray(joins)
    margins = {
        "curvature": float(np.min(kref - np.asarray(kmax))),
        "clearance": float(np.min(np.asarray(clear) - rs)),
        "separation": float(np.min(np.where(np.isfinite(sep), sep - need, math.inf)))
        if n > 1 else math.inf,
        "join_position": float(JOIN_TOL[0] - jn[:, 0].max()),
        "join_tangent": float(JOIN_TOL[1] - jn[:, 1].max()),
        "join_curvature": float(JOIN_TOL[2] - jn[:, 2].max()),
    }
    if popups:
        margins["popup_clearance"] = float(np.min(pop_clear))
    return {
        "lengths": lengths, "arrival_times": arrive, "max_curvature": kmax,
        "bending_energy": energy, "joins": [list(j) for j in joins],
        "clearance": clear, "popup_clearance": pop_clear.tolist(),
        "min_separation": float(np.min(sep)) if n > 1 else math.inf,
        "min_planar_separation": float(np.min(planar)) if n > 1 else math.inf,
        "pair_separation": sep.tolist(),
        "margins": margins,
        "feasible": bool(all(m >= 0 for m in margins.values())),
        "sample_dt_s": dt,
    }
