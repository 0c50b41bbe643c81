"""Reactive replanning around pop-up obstacles: :func:`replan_avoidance` and the
differentiable :func:`avoidance_cost` (thesis chapter 6, methods in
:mod:`._kernels`).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import _aot
from .._numerics import safe_norm
from ._kernels import (
    MARGIN_NAMES,
    ROUTE_NAMES,
    GradientConfig,
    pass_configs,
    replan_kernel,
)
from ._problem import AvoidanceLimits, FlightState, replan_case

__all__ = ["METHODS", "ReplanResult", "avoidance_cost", "replan_avoidance"]

METHODS = ("curvature", "thesis", "gradient")


@dataclasses.dataclass(frozen=True)
class ReplanResult:
    """A replanned path from the current state to the goal (host-side values).

    Attributes:
        method: ``"curvature"``, ``"thesis"`` or ``"gradient"``.
        curves: :class:`phjax.PHQuintic` of batch ``(K,)`` (``K = 2``).
        segment_mask: ``(K,)`` bool, the segments in use.
        length: exact length [m].
        energy: bending energy ``∫ κ² ds`` (accurate graded rule).
        segment_length, segment_energy: ``(n,)`` per active segment.
        max_curvature: exact ``max |κ|`` over the path.
        margins: ``{name: margin}`` for ``curvature, torsion, clearance, climb,
            separation, continuity, start_curvature``; ``>= 0`` when it holds
            (clearance margin: certified distance minus Rs).
        feasible: every margin ``>= 0`` (curvature continuous, G², included).
        feasible_g1: every margin except the two G² ones (continuity at the
            join, curvature match at the start): the baselines' own standard.
        reason: why it is infeasible (``""`` when feasible).
        iterations: optimiser iterations (gradient: L-BFGS steps over all
            initialisations) or search steps (thesis: curvature increases of
            the first segment; curvature: gain pairs evaluated).
        route: which way won (``"left"``, ``"right"``, ``"over"``,
            ``"corridor"``, ``"thesis-pose"``, ...).
        certified_candidates: gradient: initialisations that certified.
        solve_time_s: wall time of the jitted replan (after compile on reuse).
        escalated: gradient: the quick first pass did not certify and the
            full solve ran (``GradientConfig.quick``).
    """

    method: str
    curves: object
    segment_mask: np.ndarray
    length: float
    energy: float
    segment_length: np.ndarray
    segment_energy: np.ndarray
    max_curvature: float
    margins: dict
    feasible: bool
    feasible_g1: bool
    reason: str
    iterations: int
    route: str
    certified_candidates: int
    solve_time_s: float
    escalated: bool = False

    def to_dict(self) -> dict:
        cp = np.asarray(self.curves.control_points)
        num = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
        return {
            "method": self.method,
            "segments": [
                {"control_points": cp[k].tolist()}
                for k in range(cp.shape[0])
                if self.segment_mask[k]
            ],
            "length": num(self.length),
            "bending_energy": num(self.energy),
            "max_curvature": num(self.max_curvature),
            "margins": {k: num(v) for k, v in self.margins.items()},
            "feasible": bool(self.feasible),
            "feasible_g1": bool(self.feasible_g1),
            "reason": self.reason,
            "iterations": int(self.iterations),
            "route": self.route,
            "solve_time_s": float(self.solve_time_s),
            "escalated": bool(self.escalated),
        }


# through the traced-program cache when the CLI turned it on
_replan_jit = _aot.jit(replan_kernel, static_argnums=2)


@functools.lru_cache(maxsize=64)
def _config_arrays(cfg, dtype_name):
    """The config's float fields as arrays of the case's dtype (cached: the
    same config never re-traces and costs no conversion on later calls)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype_name), cfg)


def _config_for(cfg, dtype):
    try:
        return _config_arrays(cfg, np.dtype(dtype).name)
    except TypeError:  # unhashable (array-valued) fields: convert each call
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), cfg)


def _bernstein(n_samples, degree):
    from math import comb

    t = np.linspace(0.0, 1.0, n_samples)[:, None]
    k = np.arange(degree + 1)[None]
    c = np.array([comb(degree, j) for j in range(degree + 1)], float)[None]
    return c * t**k * (1 - t) ** (degree - k)


def _float64_recheck(res, case, obstacles, limits, n=4001) -> str:
    """Independent float64 NumPy re-check of a float32 'feasible' result (dense
    samples: clearance with the Lipschitz gap, ``|κ|``, G² at the start and the
    joins within ``1e-3 κmax``, the float32 rounding of the control points);
    returns why it fails (``""`` when it holds)."""
    cp = np.asarray(res.curves.control_points, np.float64)[res.segment_mask]
    dim = cp.shape[-1]
    b0, b1, b2 = _bernstein(n, 5), _bernstein(n, 4), _bernstein(n, 3)
    h = 1.0 / (n - 1)
    kmax = limits.max_curvature
    rs = limits.safety_radius
    ends = []
    for c in cp:
        pts = b0 @ c
        d1 = b1 @ (5.0 * np.diff(c, axis=0))
        d2 = b2 @ (20.0 * np.diff(c, 2, axis=0))
        sp = np.linalg.norm(d1, axis=-1)
        if dim == 2:
            cr = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
            kv = (cr / sp**3)[:, None]
        else:
            kv = np.cross(np.cross(d1, d2), d1) / sp[:, None] ** 4
        kap = np.linalg.norm(kv, axis=-1)
        if not np.all(np.isfinite(kap)) or kap.max() > kmax * (1 + 1e-9):
            return f"max |kappa| {kap.max():.6g} above {kmax:.6g}"
        ends.append((kv[0], kv[-1]))
        lip = np.max(np.linalg.norm(5.0 * np.diff(c, axis=0), axis=-1))
        for j, ob in enumerate(obstacles):
            ob = ob.as_obstacle() if hasattr(ob, "as_obstacle") else ob
            if ob.is_ball:
                d = np.linalg.norm(pts - np.asarray(ob.center), axis=-1) - ob.radius
            else:
                lo, hi = np.asarray(ob.min), np.asarray(ob.max)
                d = np.linalg.norm(
                    np.maximum(np.maximum(lo - pts, pts - hi), 0.0), axis=-1
                )
            bound = np.min(0.5 * (d[1:] + d[:-1])) - 0.5 * lip * h
            if not bound >= rs:
                return f"clearance {bound:.6g} m from obstacles[{j}] below {rs:.6g} m"
    tol = 1e-3 * kmax
    k_start = np.asarray(case.start_curvature, np.float64).reshape(-1)
    if np.linalg.norm(ends[0][0] - k_start) > tol:
        return "start curvature not matched (G2)"
    for a, b in zip(ends[:-1], ends[1:], strict=False):
        if np.linalg.norm(a[1] - b[0]) > tol:
            return "curvature jump at a join (G2)"
    return ""


def _margins_ok(m) -> bool:
    m = np.asarray(m)
    return bool(np.all(m >= 0) and not np.any(np.isnan(m)))


def _goal_blocked(case_np, obstacles, limits):
    g = np.asarray(case_np.goal, float)
    s = np.asarray(case_np.start, float)
    for which, p in (("goal", g), ("current position", s)):
        for j, ob in enumerate(obstacles):
            if hasattr(ob, "as_obstacle"):
                ob = ob.as_obstacle()
            d = ob.distance(p)
            if d < limits.safety_radius:
                return (
                    f"the {which} {np.round(p, 6).tolist()} is {d:.6g} m from "
                    f"obstacles[{j}] ({ob.kind}), less than the safety radius "
                    f"{limits.safety_radius:.6g} m: no safe path exists"
                )
    return ""


def replan_avoidance(
    current_pose,
    goal_pose,
    obstacles,
    limits: AvoidanceLimits,
    *,
    method: str = "gradient",
    primary: int | None = None,
    others=None,
    others_radius=None,
    times=None,
    others_speed=None,
    others_max_curvature=None,
    obstacle_capacity: int = 4,
    config: GradientConfig | None = None,
    dtype=None,
) -> ReplanResult:
    """Replan from the current state to the goal around known obstacles.

    Args:
        current_pose: :class:`FlightState` (position, unit tangent, current
            curvature: the new path starts with that curvature, G²) or a
            :class:`phjax.Pose` (straight flight, zero curvature).
        goal_pose: the mission's :class:`phjax.Pose`.
        obstacles: :class:`phjax.Obstacle` / :class:`ObstacleDescription`
            sequence (known and popped up), at most ``obstacle_capacity``.
        limits: :class:`AvoidanceLimits` of the vehicle.
        method: ``"gradient"`` (default), ``"thesis"`` or ``"curvature"``.
        primary: index of the obstacle that triggered the replan (default last).
        others, others_radius, times: the other vehicles' positions
            ``(N, T, dim)`` at ``times`` ``(T,)`` seconds from now, and their
            safety radii ``(N,)``: separation ``Rs + Rs_j`` is kept and certified.
        others_speed, others_max_curvature: optional ``(N,)`` airspeeds [m/s]
            and curvature bounds [1/m] of the others (given together): the
            separation certificate then bounds the distance between the sample
            times to second order (``(V² κmax + V_j² κmax_j) h² / 8``) instead
            of first order (``(V + V_j) h / 2``), so fewer samples certify a
            close pass.
        obstacle_capacity: static obstacle capacity (one compile per value).
        config: :class:`GradientConfig` (None: defaults).
        dtype: float dtype (default JAX's default float).

    The gradient method runs ``config.quick`` first (a screened solve) and the
    full solve only when that does not certify; each pass is one jitted call
    (solve and exact certificate together, compiled once per static config,
    capacity and dtype). In float32 a certified result is also re-checked in
    float64 NumPy (dense clearance with the Lipschitz gap, ``|κ|``, G² within
    ``1e-3 κmax``) and reported infeasible when that fails.

    Returns:
        :class:`ReplanResult`; ``feasible`` False with ``reason`` when no
        certified path was found (e.g. an obstacle covers the goal).

    Raises:
        ValueError: bad method or inputs (one line naming the argument).

    Examples:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> from phjax import Obstacle, Pose
        >>> box = Obstacle("box", min=(10.0, 17.0), max=(20.0, 27.0))
        >>> r = replan_avoidance(Pose.from_heading((14.0, 6.0), 60.0),
        ...                      Pose.from_heading((17.0, 40.0), 60.0), [box],
        ...                      AvoidanceLimits(max_curvature=1 / 3)
        ...                      )  # doctest: +SKIP
        >>> r.feasible, r.length < 39.27  # doctest: +SKIP
        (True, True)
    """
    if method not in METHODS:
        raise ValueError(
            f"`method` must be 'curvature', 'thesis' or 'gradient', got {method!r}"
        )
    if not isinstance(limits, AvoidanceLimits):
        raise TypeError(
            f"`limits` must be an AvoidanceLimits, got {type(limits).__name__}"
        )
    obstacles = list(obstacles)
    case = replan_case(
        current_pose,
        goal_pose,
        obstacles,
        limits,
        obstacle_capacity=obstacle_capacity,
        primary=primary,
        others=others,
        others_radius=others_radius,
        times=times,
        others_speed=others_speed,
        others_max_curvature=others_max_curvature,
        dtype=dtype,
        host=True,
    )
    config = GradientConfig() if config is None else config
    blocked = _goal_blocked(case, obstacles, limits)
    t0 = time.perf_counter()
    iters = 0
    for level, cfg in enumerate(pass_configs(config, method)):
        # one jitted call (solve + certificate), one transfer per pass
        out = jax.device_get(
            _replan_jit(case, _config_for(cfg, case.start.dtype), method)
        )
        iters += int(out["iterations"])
        out["escalated"] = level > 0
        if blocked or _margins_ok(out["margins"]):
            break
    out["iterations"] = iters
    elapsed = time.perf_counter() - t0
    res = _result(out, method, elapsed, blocked)
    if res.feasible and np.finfo(case.start.dtype).eps > 1e-10:
        why = _float64_recheck(res, case, obstacles, limits)
        if why:
            res = dataclasses.replace(
                res, feasible=False, reason=f"float32 result not confirmed: {why}"
            )
    if _through_corridor(res, obstacles):
        res = dataclasses.replace(res, route="corridor")
    return res


def _through_corridor(res, obstacles) -> bool:
    """Whether the path flies between two obstacles: some point inside the
    bounding box of a pair of boxes but outside both (the free corridor)."""
    from .. import evaluate

    boxes = []
    for ob in obstacles:
        ob = ob.as_obstacle() if hasattr(ob, "as_obstacle") else ob
        if ob.is_ball:
            c, r = np.asarray(ob.center), ob.radius
            boxes.append((c - r, c + r))
        else:
            boxes.append((np.asarray(ob.min), np.asarray(ob.max)))
    if len(boxes) < 2:
        return False
    t = jnp.linspace(0.0, 1.0, 200, dtype=res.curves.dtype)
    pts = np.asarray(evaluate(res.curves, t))[res.segment_mask].reshape(
        -1, 2 if res.curves.dim == 2 else 3
    )
    inside = [np.all((pts >= lo) & (pts <= hi), -1) for lo, hi in boxes]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            lo = np.minimum(boxes[i][0], boxes[j][0])
            hi = np.maximum(boxes[i][1], boxes[j][1])
            between = np.all((pts >= lo) & (pts <= hi), -1) & ~inside[i] & ~inside[j]
            if between.any():
                return True
    return False


def _result(out, method, elapsed, blocked="") -> ReplanResult:
    """Host-side :class:`ReplanResult` from the kernel's (fetched) outputs."""
    from .. import PHQuintic

    curves = PHQuintic(
        jnp.asarray(out["curves"].control_points), jnp.asarray(out["curves"].preimage)
    )
    segm = np.asarray(out["segment_mask"], bool)
    seg_e = np.asarray(out["segment_energy"])[segm]
    seg_l = np.asarray(out["segment_length"])[segm]
    kmax = float(np.max(np.asarray(out["segment_max_curvature"])[segm]))
    margins = {k: float(v) for k, v in zip(MARGIN_NAMES, out["margins"], strict=False)}
    ok = all(v >= 0 for v in margins.values())
    ok_g1 = all(margins[k] >= 0 for k in MARGIN_NAMES[:5])
    reason = blocked
    if blocked:
        ok = ok_g1 = False
    elif not ok:
        bad = [f"{k} margin {v:.3g}" for k, v in margins.items() if not v >= 0]
        reason = "violated: " + ", ".join(bad)
    return ReplanResult(
        method=method,
        curves=curves,
        segment_mask=segm,
        length=float(np.sum(seg_l)),
        energy=float(np.sum(seg_e)),
        segment_length=seg_l,
        segment_energy=seg_e,
        max_curvature=kmax,
        margins=margins,
        feasible=bool(ok),
        feasible_g1=bool(ok_g1),
        reason=reason,
        iterations=int(out["iterations"]),
        route=ROUTE_NAMES[int(out["route"])],
        certified_candidates=int(out["certified_candidates"]),
        solve_time_s=float(elapsed),
        escalated=bool(out.get("escalated", False)),
    )


# ---------------------------------------------------------------- the cost


def avoidance_cost(
    waypoints,
    current_pose,
    goal_pose,
    obstacles,
    limits: AvoidanceLimits,
    *,
    length_weight=1.0,
    penalty=100.0,
    num_samples: int = 24,
):
    """Penalised energy/length objective of a path through intermediate waypoints.

    The path is the chain of minimum-energy PH quintics (planar: the branch of
    least energy, chosen without gradient; spatial: free angles 0) from the
    current state through the waypoints to the goal, C¹ at every waypoint. The
    cost is ``E chord + w L / chord + penalty (clearance² + curvature-excess² +
    G²-mismatch²)``, all terms smooth almost everywhere, so ``jax.grad`` with
    respect to ``waypoints`` drives an ordinary optax loop.

    Args:
        waypoints: ``(W, 2 dim)`` rows ``(position, derivative vector)`` (the
            Hermite data at each waypoint) or ``(W, dim)`` positions (the
            derivative is then the chord-weighted direction from the previous
            to the next node).
        current_pose: :class:`FlightState` or :class:`phjax.Pose`.
        goal_pose: :class:`phjax.Pose`.
        obstacles: sequence of :class:`phjax.Obstacle` / descriptions.
        limits: :class:`AvoidanceLimits`.
        length_weight, penalty: weights (arrays allowed: no recompiles).
        num_samples: static Gauss–Legendre samples per segment.

    Returns:
        ``()`` scalar in the dtype of ``waypoints``; jit-able (close over the
        host-side poses, obstacles and limits) and differentiable.

    Examples:
        >>> import jax, jax.numpy as jnp
        >>> jax.config.update("jax_enable_x64", True)
        >>> from phjax import Obstacle, Pose
        >>> cost = lambda w: avoidance_cost(
        ...     w, Pose.from_heading((14.0, 6.0), 60.0),
        ...     Pose.from_heading((17.0, 40.0), 60.0),
        ...     [Obstacle("box", min=(10.0, 17.0), max=(20.0, 27.0))],
        ...     AvoidanceLimits(max_curvature=1 / 3))
        >>> round(float(cost(jnp.array([[23.0, 22.0]]))), 3) > 0
        True
        >>> g = jax.grad(cost)(jnp.array([[23.0, 22.0]]))  # doctest: +SKIP
        >>> bool(jnp.all(jnp.isfinite(g)))  # doctest: +SKIP
        True
    """
    from .. import arc_length
    from ..planning._costs import end_curvature_vectors, sampled_geometry
    from ._kernels import _clearance, _gl, _segment

    waypoints = jnp.asarray(waypoints)
    if not jnp.issubdtype(waypoints.dtype, jnp.floating):
        waypoints = waypoints.astype(jnp.result_type(float))
    dtype = waypoints.dtype
    case = replan_case(
        current_pose,
        goal_pose,
        obstacles,
        limits,
        dtype=dtype,
        obstacle_capacity=max(1, len(list(obstacles))),
    )
    dim = case.dim
    if waypoints.ndim != 2 or waypoints.shape[-1] not in (dim, 2 * dim):
        raise ValueError(
            f"`waypoints` must have shape (W, {dim}) or (W, {2 * dim}), got "
            f"{tuple(waypoints.shape)}"
        )
    pos = jnp.concatenate([case.start[None], waypoints[:, :dim], case.goal[None]])
    chords = safe_norm(pos[1:] - pos[:-1])  # (W + 1,)
    if waypoints.shape[-1] == 2 * dim:
        inner = waypoints[:, dim:]
    else:
        from .._numerics import safe_normalize

        u = safe_normalize(pos[2:] - pos[:-2])
        inner = 0.5 * (chords[1:] + chords[:-1])[:, None] * u
    d_start = jnp.concatenate([(chords[0] * case.start_direction)[None], inner], 0)
    d_end = jnp.concatenate([inner, (chords[-1] * case.goal_direction)[None]], 0)
    curves = _segment(pos[:-1], d_start, pos[1:], d_end)  # (W + 1,)
    tg, wg = _gl(num_samples, dtype)
    pts, kap, _, dens = sampled_geometry(curves, tg)
    chord = safe_norm(case.goal - case.start)
    energy = jnp.sum(dens * wg)
    length = jnp.sum(arc_length(curves))
    rs = case.safety_radius
    clr = jax.nn.relu(rs - _clearance(pts, case)) / rs
    kex = jax.nn.relu(kap / case.max_curvature - 1.0)
    k0, k1 = end_curvature_vectors(curves)
    g2 = (
        jnp.concatenate([(k0[0] - case.start_curvature), (k0[1:] - k1[:-1]).ravel()])
        / case.max_curvature
    )
    pen = jnp.mean(clr**2) + jnp.mean(kex**2) + jnp.mean(g2**2)
    w = jnp.asarray(length_weight, dtype)
    return energy * chord + w * length / chord + jnp.asarray(penalty, dtype) * pen


__all__ += ["AvoidanceLimits", "FlightState"]


# ---------------------------------------------------------------- batches


@dataclasses.dataclass(frozen=True)
class BatchReplanResult:
    """Many simultaneous replans (leading axis ``B``; host-side arrays).

    Attributes:
        method: the method of every case.
        curves: :class:`phjax.PHQuintic` of batch ``(B, K)``.
        segment_mask: ``(B, K)`` bool.
        length, energy, max_curvature: ``(B,)`` exact length, bending energy
            (accurate graded rule), exact ``max |κ|`` of each chosen chain.
        segment_length, segment_energy: ``(B, K)`` (0 where masked).
        margins: ``(B, 7)`` in the order of ``MARGIN_NAMES``.
        feasible, feasible_g1: ``(B,)`` bool (as :class:`ReplanResult`; a case
            whose goal or start lies within the safety radius is infeasible).
        reasons: ``B`` strings (``""`` when feasible).
        iterations, certified_candidates: ``(B,)`` int.
        routes: ``B`` route names.
        solve_time_s: wall time of the batched solve (the quick pass for every
            case, then the full solve for the cases it did not certify; each
            in chunks of :data:`BATCH_CHUNK` cases through one vmapped program).
        escalated: ``(B,)`` bool, the cases that needed the full solve.
    """

    method: str
    curves: object
    segment_mask: np.ndarray
    length: np.ndarray
    energy: np.ndarray
    max_curvature: np.ndarray
    segment_length: np.ndarray
    segment_energy: np.ndarray
    margins: np.ndarray
    feasible: np.ndarray
    feasible_g1: np.ndarray
    reasons: tuple
    iterations: np.ndarray
    certified_candidates: np.ndarray
    routes: tuple
    solve_time_s: float
    escalated: np.ndarray = None

    def __len__(self) -> int:
        return int(self.feasible.shape[0])

    def result(self, i: int) -> ReplanResult:
        """Case ``i`` as a :class:`ReplanResult` (``solve_time_s``: the batch's
        time divided by ``B``)."""
        from .. import PHQuintic

        if not -len(self) <= i < len(self):
            raise IndexError(f"`i` must index the batch of {len(self)}, got {i}")
        segm = self.segment_mask[i]
        cp = np.asarray(self.curves.control_points)[i]
        pre = np.asarray(self.curves.preimage)[i]
        curves = PHQuintic(jnp.asarray(cp), jnp.asarray(pre))
        return ReplanResult(
            method=self.method,
            curves=curves,
            segment_mask=segm,
            length=float(self.length[i]),
            energy=float(self.energy[i]),
            segment_length=self.segment_length[i][segm],
            segment_energy=self.segment_energy[i][segm],
            max_curvature=float(self.max_curvature[i]),
            margins={
                k: float(v) for k, v in zip(MARGIN_NAMES, self.margins[i], strict=True)
            },
            feasible=bool(self.feasible[i]),
            feasible_g1=bool(self.feasible_g1[i]),
            reason=self.reasons[i],
            iterations=int(self.iterations[i]),
            route=self.routes[i],
            certified_candidates=int(self.certified_candidates[i]),
            solve_time_s=self.solve_time_s / max(1, len(self)),
            escalated=bool(self.escalated[i]) if self.escalated is not None else False,
        )


def _vmapped_kernel(case, cfg, method):
    return jax.vmap(lambda c: replan_kernel(c, cfg, method))(case)


_replan_batch_jit = _aot.jit(_vmapped_kernel, static_argnums=2)

#: Cases per batched call. A larger batch runs as chunks of this size through
#: one compiled program, so every batch size shares one compile (a smaller
#: batch is padded to a power of two). The solve is compute-bound: 1,000
#: Table 6.1 pop-ups took 12.8 s in chunks of 64 (13.6 s in 32, 14.5 s in 16)
#: against 15.5 s as one call of 1,000, whose intermediates outgrow the cache.
BATCH_CHUNK = 64


def _run_chunked(stacked, cfg, method, n):
    """``_replan_batch_jit`` over ``n`` stacked cases in chunks (the last one
    padded by repeating case 0); host arrays of the first ``n`` results."""
    size = min(BATCH_CHUNK, 1 << (n - 1).bit_length())
    idx = np.concatenate([np.arange(n), np.zeros(-n % size, int)])
    outs = [
        _replan_batch_jit(
            jax.tree_util.tree_map(lambda a, s=s: a[idx[s : s + size]], stacked),
            cfg,
            method,
        )
        for s in range(0, idx.size, size)
    ]
    outs = jax.device_get(outs)
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *outs)


def _scatter(a, b, idx):
    a = np.array(a)
    a[idx] = np.asarray(b)  # b holds exactly the idx cases (_run_chunked trims)
    return a


def _per_case(name, value, n, single):
    """``value`` repeated ``n`` times when it is one item (``single(value)``),
    else a length-``n`` sequence."""
    if single(value):
        return [value] * n
    value = list(value)
    if len(value) != n:
        raise ValueError(
            f"`{name}` must be one item or a sequence of {n} (one per current "
            f"pose), got {len(value)}"
        )
    return value


def replan_avoidance_batch(
    current_poses,
    goal_poses,
    obstacles,
    limits,
    *,
    method: str = "gradient",
    others=None,
    others_radius=None,
    times=None,
    others_speed=None,
    others_max_curvature=None,
    obstacle_capacity: int = 4,
    config: GradientConfig | None = None,
    dtype=None,
) -> BatchReplanResult:
    """Many pop-up replans at once: the same kernel and certificate as
    :func:`replan_avoidance`, ``jax.vmap``-ped and jitted: the quick pass for
    every case, then the full solve for the cases the quick pass did not
    certify (the same escalation as a single replan), each in chunks of
    :data:`BATCH_CHUNK` cases through one compiled program (a smaller batch is
    padded to a power of two), so any batch size reuses the same compile.

    Args:
        current_poses: sequence of ``B`` :class:`FlightState` / :class:`phjax.Pose`.
        goal_poses: one :class:`phjax.Pose` for all, or ``B`` of them.
        obstacles: one obstacle sequence for all, or ``B`` sequences (each at
            most ``obstacle_capacity``; the triggering obstacle last).
        limits: one :class:`AvoidanceLimits` or ``B`` of them.
        method: ``"gradient"`` (default), ``"thesis"`` or ``"curvature"``.
        others, others_radius, times: optional ``(B, N, T, dim)``, ``(B, N)``,
            ``(B, T)`` (or shared ``(N, T, dim)``, ``(N,)``, ``(T,)``): the other
            vehicles as in :func:`replan_avoidance` (the same ``N``, ``T`` for all).
        others_speed, others_max_curvature: optional ``(B, N)`` or shared
            ``(N,)``, as in :func:`replan_avoidance`.
        obstacle_capacity, config, dtype: as :func:`replan_avoidance`.

    Returns:
        :class:`BatchReplanResult` (``.result(i)`` gives case ``i``).

    Raises:
        ValueError: bad method or inputs (one line naming the argument and case).
    """
    from .. import PHQuintic

    if method not in METHODS:
        raise ValueError(
            f"`method` must be 'curvature', 'thesis' or 'gradient', got {method!r}"
        )
    current_poses = list(current_poses)
    n = len(current_poses)
    if n == 0:
        raise ValueError("`current_poses` must hold at least one pose, got 0")
    goals = _per_case("goal_poses", goal_poses, n, lambda g: hasattr(g, "direction"))
    obs = _per_case(
        "obstacles",
        obstacles,
        n,
        lambda o: len(o) == 0 or not isinstance(o[0], (list, tuple)),
    )
    lims = _per_case("limits", limits, n, lambda x: isinstance(x, AvoidanceLimits))
    for i, lim in enumerate(lims):
        if not isinstance(lim, AvoidanceLimits):
            raise TypeError(
                f"`limits[{i}]` must be an AvoidanceLimits, got {type(lim).__name__}"
            )
    if others is not None:
        oth = np.asarray(others, float)
        if oth.ndim == 3:
            oth = np.broadcast_to(oth, (n,) + oth.shape)
        if oth.ndim != 4 or oth.shape[0] != n:
            raise ValueError(
                f"`others` must have shape (N, T, dim) or ({n}, N, T, dim), got "
                f"{np.shape(others)}"
            )
        tt = np.asarray(times, float)
        tt = np.broadcast_to(tt, (n,) + tt.shape[-1:]) if tt.ndim == 1 else tt
        orad = ospd = okap = None
        if others_radius is not None:
            orad = np.asarray(others_radius, float)
            orad = np.broadcast_to(orad, (n, oth.shape[1])) if orad.ndim == 1 else orad
        if others_speed is not None and others_max_curvature is not None:
            ospd, okap = (
                np.broadcast_to(x, (n, oth.shape[1])) if x.ndim == 1 else x
                for x in (np.asarray(others_speed, float),
                          np.asarray(others_max_curvature, float))
            )
    cases, blocked = [], []
    for i in range(n):
        try:
            case = replan_case(
                current_poses[i],
                goals[i],
                list(obs[i]),
                lims[i],
                obstacle_capacity=obstacle_capacity,
                others=None if others is None else oth[i],
                others_radius=None if others is None or orad is None else orad[i],
                times=None if others is None else tt[i],
                others_speed=None if others is None or ospd is None else ospd[i],
                others_max_curvature=(
                    None if others is None or okap is None else okap[i]
                ),
                dtype=dtype,
                host=True,
            )
        except (ValueError, TypeError) as e:
            raise type(e)(f"case {i}: {e}") from None
        cases.append(case)
        blocked.append(_goal_blocked(case, list(obs[i]), lims[i]))
    stacked = jax.tree_util.tree_map(lambda *a: np.stack(a), *cases)
    config = GradientConfig() if config is None else config
    dt = cases[0].start.dtype
    t0 = time.perf_counter()
    levels = pass_configs(config, method)
    out = _run_chunked(stacked, _config_for(levels[0], dt), method, n)
    out["escalated"] = np.zeros(n, bool)
    if len(levels) > 1:
        # the quick pass for all, then the full solve for those it did not
        # certify (gathered; chunked and padded as above: few compiles)
        m = np.asarray(out["margins"])
        redo = np.flatnonzero(~(np.all(m >= 0, -1) & ~np.any(np.isnan(m), -1)))
        if redo.size:
            sub = jax.tree_util.tree_map(lambda a: a[redo], stacked)
            full = _config_for(levels[1], dt)
            o2 = _run_chunked(sub, full, method, redo.size)
            for key, val in o2.items():
                if key == "iterations":
                    val = np.asarray(val) + np.asarray(out[key])[redo]
                out[key] = jax.tree_util.tree_map(
                    lambda a, b: _scatter(a, b, redo), out[key], val
                )
            out["escalated"][redo] = True
    elapsed = time.perf_counter() - t0
    segm = np.asarray(out["segment_mask"], bool)
    margins = np.asarray(out["margins"])
    nan_ok = ~np.any(np.isnan(margins), -1)
    ok = np.all(margins >= 0, -1) & nan_ok
    ok_g1 = np.all(margins[:, :5] >= 0, -1) & ~np.any(np.isnan(margins[:, :5]), -1)
    reasons = []
    for i in range(n):
        if blocked[i]:
            ok[i] = ok_g1[i] = False
            reasons.append(blocked[i])
        elif not ok[i]:
            bad = [
                f"{k} margin {v:.3g}"
                for k, v in zip(MARGIN_NAMES, margins[i], strict=True)
                if not v >= 0
            ]
            reasons.append("violated: " + ", ".join(bad))
        else:
            reasons.append("")
    seg_e = np.where(segm, out["segment_energy"], 0.0)
    seg_l = np.where(segm, out["segment_length"], 0.0)
    kmax = np.max(np.where(segm, out["segment_max_curvature"], -np.inf), -1)
    curves = PHQuintic(
        jnp.asarray(out["curves"].control_points), jnp.asarray(out["curves"].preimage)
    )
    return BatchReplanResult(
        method=method,
        curves=curves,
        segment_mask=segm,
        length=np.sum(seg_l, -1),
        energy=np.sum(seg_e, -1),
        max_curvature=kmax,
        segment_length=seg_l,
        segment_energy=seg_e,
        margins=margins,
        feasible=ok,
        feasible_g1=ok_g1,
        reasons=tuple(reasons),
        iterations=np.asarray(out["iterations"]),
        certified_candidates=np.asarray(out["certified_candidates"]),
        routes=tuple(ROUTE_NAMES[int(r)] for r in out["route"]),
        solve_time_s=float(elapsed),
        escalated=np.asarray(out["escalated"]),
    )


__all__ += ["BatchReplanResult", "replan_avoidance_batch"]
