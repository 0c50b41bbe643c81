"""``track_target``, ``tune_tracking``, :class:`TrackingResult` and the metrics."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax

from ..planning._scenario import Scenario
from ._config import TrackingConfig, parse_tracking, tracking_problem
from ._loop import METHODS, ChaseParams, TrackingProblem, run_episodes

__all__ = ["PRESETS", "TrackingResult", "preset_params", "save_tracking_result",
           "track_target", "tune_tracking"]

#: Named chasing-parameter presets. ``"thesis"``: the thesis' rule (end pose =
#: estimate at the UAV's altitude, heading = start heading), flown whenever its
#: G² extension passes the curvature screen (``rule_bonus`` 1e3), else the
#: feasible turn primitive that best pursues it. ``"tuned"``: the default of
#: ``method="gradient"``: the same goal rule with a visibility-aware choice
#: among the candidate bank (``vis_weight`` 2, ``rule_bonus`` 0.5: a turn
#: primitive flies instead of the rule's extension when it keeps the predicted
#: target in view longer). Chosen by a grid (2026-12-15, the four built-in
#: tracking scenarios, 4 runs, key 3) over ``lead_time`` {0, 1} x
#: ``heading_gain`` {0, 0.5} x ``end_length`` {1.5, 2, 3} x (``vis_weight``,
#: ``rule_bonus``) {(0, 1e3), (2, 0.5)}: the selection is what matters (mean
#: coverage-by-two 0.88 -> 0.90, every other gain within 0.003), so the
#: simplest such preset ships. Held out (8 runs, key 11): coverage-by-two
#: 0.988 / 0.989 / 0.644 (a UAV fails) / 0.989 against the thesis rule's
#: 0.965 / 0.950 / 0.619 / 0.985, RMSE lower on all four. ``station_weight``
#: 13.5 (2026-12-25): chosen on a fast target (tracking-known with the target
#: at 8 m/s turning 8 deg/s, 4 runs, key 11, three start curvatures), where
#: coverage-by-two rose from 0.77-0.79 to 0.84-0.88 (weights 3-12 gave
#: 0.84-0.89 without the speed factor, which keeps the slow built-ins' choice
#: as before: tracking-known 0.989 either way, 8 runs). The selection acts
#: through a discrete choice, so ``tune_tracking`` does not tune it.
PRESETS = {
    "thesis": dict(lead_time=0.0, look_gain=0.0, heading_gain=0.0, mag_gain=1.0,
                   mag_floor=3.0, end_length=2.0),
    "tuned": dict(lead_time=0.0, look_gain=0.0, heading_gain=0.0, mag_gain=1.0,
                  mag_floor=3.0, end_length=2.0, vis_weight=2.0, rule_bonus=0.5,
                  orbit_wide=1.0, station_weight=13.5),
}


def preset_params(method: str, cfg: TrackingConfig, dtype=None) -> ChaseParams:
    """Default :class:`ChaseParams` of a method (``"orbit"`` uses the thesis'
    magnitudes and the scenario's ``standoff_m``)."""
    name = "tuned" if method == "gradient" else "thesis"
    return ChaseParams.create(**PRESETS[name], orbit_radius=cfg.standoff_m, dtype=dtype)


@dataclasses.dataclass(frozen=True)
class TrackingResult:
    """Monte-Carlo tracking runs (host NumPy arrays, leading ``(run, time)`` axes).

    Attributes:
        scenario, method: names; names: the UAVs; params: the chasing parameters.
        times: ``(T,)`` acquisition times [s].
        truth, estimate: ``(R, T, 6)`` target state and filter mean (after update).
        covariance: ``(R, T, 6, 6)``; visible: ``(R, T, N)`` detections;
        fix: ``(R, T)`` 0 none, 1 single-camera ground fix, 2 triangulated.
        positions: ``(R, T, N, 3)`` UAV positions at the acquisitions;
            headings ``(R, T, N)`` [rad].
        pieces: ``(R, T, N, 2, 6, 3)`` control points of the pieces flown in each
            interval, ``piece_mask`` ``(R, T, N, 2)``: the UAVs' flown paths.
        steps: per-step scalars of every run (errors, NEES, coverage, margins).
        metrics: the summary (``coverage_one``, ``coverage_two``, ``rmse_m``,
            ``convergence_time_s``, ``nees_mean``, ``min_separation`` (the
            smallest distance between two UAVs [m], as in the planner's
            result), ``separation_margin`` (its margin over the sum of the
            safety radii), ``max_comm_distance``, ``feasible`` and more; see
            :func:`summarise`).
        headings: ``(R, T, N)`` [rad] at the acquisitions; vehicles: run 0's
            flown paths in the planner's vehicle schema.
        final_pose: ``(R, N, 4)`` ``x, y`` [m], heading [rad], signed curvature
            [1/m] of each UAV at the end of its flown path (where the flown pieces
            end): a later planner continues G² from it. A failed UAV's pose is
            where it stopped.
        popup_detections: run 0's pop-ups seen in the loop, in order: dicts
            ``{popup, time_s, vehicle, position}`` (``popup``: the index among
            the scenario's ``[[popups]]``, the ``popups`` then the ``located``;
            ``position``: the UAV's [m]).
    """

    scenario: str
    method: str
    names: tuple
    params: dict
    times: np.ndarray
    truth: np.ndarray
    estimate: np.ndarray
    covariance: np.ndarray
    visible: np.ndarray
    fix: np.ndarray
    positions: np.ndarray
    pieces: np.ndarray
    piece_mask: np.ndarray
    steps: dict
    metrics: dict
    headings: np.ndarray | None = None
    vehicles: tuple = ()
    final_pose: np.ndarray | None = None
    popup_detections: tuple = ()

    def to_dict(self, run: int = 0) -> dict:
        """``result.json``: run ``run``'s flown paths in the planner's vehicle
        schema plus the Monte-Carlo ``metrics``."""
        return {
            "scenario": self.scenario, "method": self.method, "dimension": 3,
            "feasible": bool(self.metrics["feasible"]), "params": self.params,
            "runs": int(self.truth.shape[0]), "vehicles": list(self.vehicles),
            "metrics": {k: _num(v) for k, v in self.metrics.items()},
            "popup_detections": [dict(e) for e in self.popup_detections],
        }


def _no_pair(x) -> float:
    """A per-step pair statistic, inf where no two UAVs flew together (the
    loop's placeholder :data:`NO_PAIR`)."""
    from ._loop import NO_PAIR

    return math.inf if x >= NO_PAIR else float(x)


def _num(x):
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, dict):
        return {k: _num(v) for k, v in x.items()}
    x = float(x)
    return x if math.isfinite(x) else None


def save_tracking_result(result: TrackingResult, path) -> str:
    """Write ``result.to_dict()`` as JSON atomically; returns the path."""
    from .._io import atomic_write_text

    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    text = json.dumps(result.to_dict(), indent=2, allow_nan=False)
    return atomic_write_text(path, text + "\n")


# ----------------------------------------------------------------- certification


def _lift(cp2, alt):
    z = np.broadcast_to(alt, cp2.shape[:-1])[..., None]
    return np.concatenate([cp2, z], -1)


def _curvature_np(cp):
    """Signed curvature at t = 0 and t = 1 of planar control points (NumPy)."""
    d0, dd0 = 5 * (cp[..., 1, :] - cp[..., 0, :]), 20 * (cp[..., 2, :] - 2 * cp[
        ..., 1, :] + cp[..., 0, :])
    d1, dd1 = 5 * (cp[..., 5, :] - cp[..., 4, :]), 20 * (cp[..., 5, :] - 2 * cp[
        ..., 4, :] + cp[..., 3, :])

    def k(d, dd):
        n = np.sum(d * d, -1) ** 1.5
        num = d[..., 0] * dd[..., 1] - d[..., 1] * dd[..., 0]
        return np.divide(num, n, out=np.zeros_like(num), where=n > 0)
    return k(d0, dd0), k(d1, dd1)


@jax.jit
def _piece_measures(starts, pieces):
    """Control points, mean speed (the length), exact max |κ| and bending
    energy of every flown piece: one compiled program per run shape."""
    from ..geometry import PHQuintic, bending_energy, max_curvature
    from ..geometry._curve import control_points_from_preimage

    cp = control_points_from_preimage(starts, pieces)
    flat_pre = pieces.reshape(-1, 3, 2)
    curve = PHQuintic(cp.reshape(-1, 6, 2), flat_pre)
    length = jnp.mean(_speed(flat_pre), -1)
    return cp, length, max_curvature(curve), bending_energy(curve)


def _certify(pieces, starts, mask):
    """Exact max |κ| per UAV, bending energy, length, max curvature jump at joints."""
    cp, L, kmax_flat, energy_flat = map(
        np.asarray, _piece_measures(jnp.asarray(starts), jnp.asarray(pieces))
    )
    R, T, N = mask.shape[:3]
    m = np.asarray(mask).reshape(-1)
    ok = m & (L > 1e-9)
    S = mask.shape[3]
    kmax = np.where(ok, kmax_flat, 0.0).reshape(R, T, N, S)
    energy = np.where(ok, np.nan_to_num(energy_flat), 0.0)
    energy = energy.reshape(R, T, N, S)
    ok = ok.reshape(R, T, N, S)
    # joints between consecutive flown pieces of a UAV (time-major order)
    k0, k1 = _curvature_np(cp)  # (R, T, N, 4)
    order = np.moveaxis(ok, 2, 1).reshape(R, N, T * S)
    ks = np.moveaxis(k0, 2, 1).reshape(R, N, T * S)
    ke = np.moveaxis(k1, 2, 1).reshape(R, N, T * S)
    jump = np.zeros((R, N))
    for r in range(R):  # host-side bookkeeping over the recorded runs
        for i in range(N):
            idx = np.flatnonzero(order[r, i])
            if idx.size > 1:
                jump[r, i] = np.max(np.abs(ks[r, i, idx[1:]] - ke[r, i, idx[:-1]]))
    return kmax.max(axis=(1, 3)), energy.sum(axis=(1, 3)), jump, cp, ok


def _obstacle_clearance(cp, mask, problem, samples=33, refine=16) -> np.ndarray:
    """Certified lower bound of each UAV's distance [m] from its obstacle slices
    over the flown pieces ``cp`` ``(R, T, N, S, 6, 2)`` (``mask`` ``(R, T, N,
    S)``), per run ``(R, N)``; ``inf`` without obstacles. Per piece: the least
    distance of ``samples`` Bézier samples less half the longest arc between
    two of them (its chord, grown by the curvature bound: the distance is
    1-Lipschitz); a piece whose bound falls below ``Rs`` is resampled
    ``refine`` times finer. A pop-up counts over the intervals that end after
    it appears (seen or not)."""
    mask = np.asarray(mask)
    R, T, N, _ = mask.shape
    out = np.full((R, N), np.inf)
    if not (np.any(problem.disc_on) or np.any(problem.rect_on)):
        return out
    cp = np.asarray(cp)
    disc, rect = np.asarray(problem.disc), np.asarray(problem.rect)
    kmax = np.asarray(problem.max_curvature)
    rs = np.asarray(problem.safety_radius)
    ends = (np.arange(T) + 1.0) * float(problem.dt)
    pop_from = np.concatenate([[-np.inf], np.asarray(problem.pop_from)])

    def there(on, owner):  # (T, N, M): present by the interval's end
        t0 = pop_from[np.asarray(owner) + 1]  # (N, M)
        return np.asarray(on)[None] & (ends[:, None, None] > t0[None])

    on_d = there(problem.disc_on, problem.disc_pop)
    on_r = there(problem.rect_on, problem.rect_pop)
    idx = np.argwhere(mask)  # (K, 4): run, step, UAV, piece
    tk, nk = idx[:, 1], idx[:, 2]

    def lower(pieces, tk, nk, m):  # (K,) lower bounds over the pieces
        t = np.linspace(0.0, 1.0, m)[:, None]
        i = np.arange(6)
        basis = np.array([math.comb(5, k) for k in i]) * t**i * (1.0 - t) ** (5 - i)
        q = np.einsum("mk,Kkd->Kmd", basis, pieces)  # (K, m, 2)
        chord = np.max(np.linalg.norm(np.diff(q, axis=1), axis=-1), axis=1)
        arc = chord * (1.0 + (kmax[nk] * chord) ** 2 / 12.0)
        dc = disc[nk][:, None]  # (K, 1, M, 3)
        dd = np.linalg.norm(q[:, :, None] - dc[..., :2], axis=-1) - dc[..., 2]
        dd = np.where(on_d[tk, nk][:, None], dd, np.inf)
        rc = rect[nk][:, None]  # (K, 1, B, 4)
        qd = q[:, :, None]
        dr = np.linalg.norm(np.maximum(np.maximum(rc[..., :2] - qd, qd - rc[..., 2:]),
                                       0.0), axis=-1)
        dr = np.where(on_r[tk, nk][:, None], dr, np.inf)
        d = np.minimum(dd.min(axis=(1, 2)), dr.min(axis=(1, 2)))
        return np.where(np.isfinite(d), d - 0.5 * arc, d)

    lb = lower(cp[tuple(idx.T)], tk, nk, samples)
    fine = np.flatnonzero(lb < rs[nk])
    if fine.size:
        lb[fine] = np.maximum(lb[fine], lower(cp[tuple(idx[fine].T)], tk[fine],
                                              nk[fine], samples * refine))
    np.minimum.at(out, (idx[:, 0], nk), lb)
    return out


def _speed(pre):
    from ..geometry._curve import speed_coefficients

    return speed_coefficients(pre)


# ---------------------------------------------------------------------- metrics


def convergence_times(err, dt: float, threshold: float, window_s: float):
    """Per run, the time from which the estimation error's RMS over every
    trailing window of ``window_s`` (fewer steps at the start) stays at or
    below ``threshold``: ``0`` when it always does, ``inf`` when the last
    window is above it. A single noisy step above the threshold does not undo
    a converged track (a per-step rule would report the last outlier).

    Args:
        err: ``(runs, T)`` position errors at the acquisitions [m].
        dt: acquisition interval [s].

    Returns:
        ``(runs,)`` float array [s].
    """
    err = np.asarray(err, float)
    T = err.shape[-1]
    w = max(1, int(round(window_s / dt)))
    end = np.arange(1, T + 1)
    start = np.maximum(0, end - w)
    c = np.concatenate([np.zeros(err.shape[:-1] + (1,)), np.cumsum(err**2, -1)], -1)
    above = np.sqrt((c[..., end] - c[..., start]) / (end - start)) > threshold
    last = T - 1 - np.argmax(above[..., ::-1], axis=-1)  # the last window above
    return np.where(~above.any(-1), 0.0,
                    np.where(last == T - 1, math.inf, (last + 1) * dt))


def summarise(steps: dict, problem: TrackingProblem, cfg: TrackingConfig,
              kmax_exact=None, jumps=None, clearance=None) -> dict:
    """The issue's metric keys from per-step arrays ``(R, T, ...)``.

    ``coverage_one`` / ``coverage_two``: the fraction of acquisitions at which
    at least one / two live cameras see the target, counted from each run's
    first detection on (track maintenance; a run that never detects counts its
    whole horizon). ``acquisition_time_s`` is the mean time to that first
    detection; ``coverage_*_episode`` are the fractions over the whole horizon.
    """
    dt = float(problem.dt)
    T = steps["err2"].shape[1]
    times = np.arange(T) * dt
    n_vis = steps["n_vis"]
    err = np.sqrt(steps["err2"])
    settle = times >= cfg.settle_s
    if not settle.any():  # a horizon shorter than settle_s: the second half
        settle = times >= times[T // 2]
    conv = convergence_times(err, dt, cfg.converge_m, cfg.converge_window_s)
    kmax = np.asarray(problem.max_curvature)
    flown_k = steps["kappa_flown"].max(axis=1) if kmax_exact is None else kmax_exact
    target_speed = float(problem.target.speed)
    comm_viol = int(np.sum(steps["max_comm"] > float(problem.comm_range)))
    fail = np.asarray(problem.fail_time)
    # track maintenance: each run's acquisitions from its first detection on
    # (a run that never detects counts whole); the approach before it is the
    # acquisition time, and the whole-horizon fractions are kept beside
    first = np.argmax(n_vis >= 1, axis=1)
    tracked = np.arange(T)[None, :] >= first[:, None]
    n_tr = np.sum(tracked)
    out = {
        "coverage_one": float(np.sum((n_vis >= 1) & tracked) / n_tr),
        "coverage_two": float(np.sum((n_vis >= 2) & tracked) / n_tr),
        "coverage_one_episode": float(np.mean(n_vis >= 1)),
        "coverage_two_episode": float(np.mean(n_vis >= 2)),
        "acquisition_time_s": float(np.mean(first) * dt),
        "rmse_m": float(np.sqrt(np.mean(steps["err2"][:, settle]))),
        "convergence_time_s": float(np.mean(conv)) if np.all(np.isfinite(conv))
        else math.inf,
        "converged_runs": float(np.mean(np.isfinite(conv))),
        "nees_mean": float(np.mean(steps["nees"][:, settle])),
        # as in the planner's result: the smallest distance between two live
        # UAVs at an acquisition [m]; the margin over the sum of their safety
        # radii (``>= 0`` holds) beside it (both inf when no pair flies)
        "min_separation": _no_pair(np.min(steps["min_dist"])),
        "separation_margin": _no_pair(np.min(steps["min_sep"])),
        # UAV-steps at which no candidate kept the separation (the least
        # violating flew): 0 when every choice was separated
        "unseparated_choices": int(np.sum(steps["cornered"])) if "cornered" in steps
        else 0,
        "max_comm_distance": float(np.max(steps["max_comm"])),
        "comm_violations": comm_viol,
        "max_curvature": float(np.max(flown_k)),
        "curvature_margin": float(np.min(kmax[None, :] - flown_k)),
        "torsion_margin": float(np.min(np.asarray(problem.max_torsion))),
        "speed_margin": float(np.min(np.asarray(problem.speed)) - target_speed),
        "comm_margin": float(problem.comm_range) - float(np.max(steps["max_comm"])),
        "length_per_time": float(np.mean(np.asarray(problem.speed))),
        "planned_length_per_s": float(np.sum(steps["plan_length"] * steps["extended"])
                                      / (steps["err2"].shape[0] * T * dt
                                         * len(kmax))),
        "extensions_per_s": float(np.mean(steps["extended"]) / dt),
        "curvature_jump": float(np.max(steps["jump"]) if jumps is None
                                else np.max(jumps)),
        "short_plans": int(np.sum(steps["short"])),
        "fix_rate": float(np.mean(steps["fix"] > 0)),
    }
    if clearance is not None:  # the flown pieces' certified obstacle clearance
        out["obstacle_margin"] = float(np.min(
            clearance - np.asarray(problem.safety_radius)[None, :]))
    if "fallback" in steps:  # candidate bank: how often the rule / fallback flew
        live = np.maximum(np.sum(steps["alive"]), 1)
        out["rule_rate"] = float(np.sum(steps["rule_used"]) / live)
        out["fallback_rate"] = float(np.sum(steps["fallback"]) / live)
    if np.isfinite(fail).any():
        tf = float(np.min(fail))
        before, after = times < tf, times >= tf
        for label, sel in (("before_failure", before), ("after_failure", after)):
            tr = sel[None, :] & tracked
            if tr.any():
                out[f"coverage_one_{label}"] = float(np.sum((n_vis >= 1) & tr)
                                                     / np.sum(tr))
                out[f"coverage_two_{label}"] = float(np.sum((n_vis >= 2) & tr)
                                                     / np.sum(tr))
                s2 = sel & settle
                if s2.any():
                    out[f"rmse_m_{label}"] = float(np.sqrt(np.mean(
                        steps["err2"][:, s2])))
    out["feasible"] = bool(
        out["curvature_margin"] >= 0 and out["torsion_margin"] >= 0
        and out["separation_margin"] >= 0 and comm_viol == 0 and out["speed_margin"] > 0
        and out["curvature_jump"] <= 1e-6
        and out.get("obstacle_margin", math.inf) >= 0)
    return out


# ------------------------------------------------------------------------- API


def _keys(key, runs):
    return jr.split(key, runs)


def track_target(scenario: Scenario, *, method: str = "gradient", runs: int = 1,
                 key=None, params: ChaseParams | None = None, steps: int | None = None,
                 interval_s: float | None = None, record: bool = True,
                 certify: bool = True, start_curvature=None,
                 footprints=(), popups=(), located=(),
                 devices=None) -> TrackingResult:
    """Track the scenario's target with its UAVs: Monte-Carlo closed-loop runs.

    Args:
        scenario: a 3D :class:`~phjax.Scenario` with ``[target]`` (and optional
            ``[tracking]``, ``[cameras]``) sections.
        method: ``"gradient"`` (the shipped tuned preset, or ``params``),
            ``"thesis"`` or ``"orbit"``.
        runs: Monte-Carlo runs (target manoeuvres, noise, prior).
        key: PRNG key (default: ``[tracking] seed``).
        params: chasing parameters (e.g. from :func:`tune_tracking`).
        steps, interval_s: override the number of acquisitions / the interval.
        record, certify: keep per-step states and flown paths; exact curvature
            certification of the flown pieces.
        start_curvature: ``(N,)`` signed curvature [1/m] of each UAV's incoming
            path at its start pose (default zeros): the flown paths start G²
            (position, tangent and curvature) with it, e.g. a mission's previous
            leg. Checked eagerly: shape, finite, ``|κ0| <= max_curvature``.
        footprints: planar :class:`~phjax.Obstacle` circles and boxes standing
            at every altitude (a planar mission's known and located obstacles),
            kept clear of like the scenario's own obstacles (each UAV's chase
            candidates are screened for ``Rs`` at its altitude).
        popups: :class:`~phjax.avoidance.Popup` obstacles absent from the map
            (planar prisms of a planar mission, or 3D), with the scenario's own
            ``[[popups]]``: kept clear of from the step a camera first sees one
            (by a level obstacle camera looking where the UAV flies, as in
            the avoidance stage; two facing surface samples in view and
            range); the flown paths' ``obstacle_margin`` counts each from when
            it appears.
        located: ``Popup`` obstacles located by other vehicles (a mission's
            swarm), ``appears_at_s`` the time it was: kept clear of from then
            on, seen or not.
        devices: the devices the runs are split over (default
            ``jax.devices()``; see :func:`run_episodes`).

    Returns:
        :class:`TrackingResult`.

    Raises:
        ScenarioError: invalid sections; ValueError: bad ``method``, ``runs``
            or ``start_curvature``.
    """
    if method not in METHODS:
        raise ValueError(
            f"`method` must be one of {', '.join(METHODS)}, got {method!r}")
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"`runs` must be a positive integer, got {runs!r}")
    cfg = parse_tracking(scenario)
    problem = tracking_problem(scenario, cfg, num_steps=steps, interval_s=interval_s,
                               start_curvature=start_curvature,
                               footprints=footprints, popups=popups,
                               located=located)
    if interval_s is not None:
        cfg = dataclasses.replace(cfg, interval_s=float(interval_s))
    if params is None:
        params = preset_params(method, cfg)
    key = jr.PRNGKey(cfg.seed) if key is None else key
    out = run_episodes(problem, params, _keys(key, runs), method=method, record=record,
                       devices=devices)
    out = {k: np.asarray(v) for k, v in out.items()}
    alt = np.asarray(problem.altitude)
    final_pose = _final_pose(out, problem)
    vehicles, kmax_exact, jumps, clear = [], None, None, None
    pieces3 = np.zeros((runs, problem.num_steps, problem.num_agents, 2, 6, 3))
    pmask = np.zeros((runs, problem.num_steps, problem.num_agents, 2), bool)
    if record:
        if certify:
            kmax_exact, energy, jumps, cp, ok = _certify(
                out["pieces"], out["piece_starts"], out["piece_mask"])
            pmask = ok
        else:
            from ..geometry._curve import control_points_from_preimage

            cp = np.asarray(control_points_from_preimage(
                jnp.asarray(out["piece_starts"]), jnp.asarray(out["pieces"])))
            pmask = out["piece_mask"]
            energy = np.zeros((runs, problem.num_agents))
        clear = _obstacle_clearance(cp, pmask, problem)
        pieces3 = _lift(cp, alt[None, None, :, None, None])
        speeds = np.asarray(problem.speed)
        for i, veh in enumerate(scenario.vehicles):
            sel = np.flatnonzero(pmask[0, :, i].reshape(-1))
            segs = pieces3[0, :, i].reshape(-1, 6, 3)[sel]
            flown_t = float(np.sum(out["alive"][0, :, i])) * float(problem.dt)
            vehicles.append({
                "name": veh.name,
                "segments": [{"control_points": s.tolist()} for s in segs],
                "length": speeds[i] * flown_t,
                "bending_energy": float(energy[0, i]),
                "max_curvature": float(kmax_exact[0, i]) if kmax_exact is not None
                else float(out["kappa_flown"][0, :, i].max()),
                "max_torsion": 0.0,
                "min_clearance": float(clear[0, i]) if np.isfinite(clear[0, i])
                else None,
                "shape": "chasing-chain",
                "speed": float(speeds[i]),  # constant airspeed: exports time it
                "curvature_jump": float(jumps[0, i]) if jumps is not None else None,
                "final_pose": {"position": [*map(float, final_pose[0, i, :2]),
                                            float(alt[i])],
                               "heading_rad": float(final_pose[0, i, 2]),
                               "curvature": float(final_pose[0, i, 3])},
            })
    metrics = summarise(out, problem, cfg, kmax_exact, jumps,
                        None if clear is None or not np.isfinite(clear).any()
                        else clear)
    T = problem.num_steps
    z = lambda *s: np.zeros((runs, T) + s)  # noqa: E731
    return TrackingResult(
        scenario=scenario.name, method=method, names=scenario.vehicle_names,
        params=params.to_dict(), times=np.arange(T) * float(problem.dt),
        truth=out.get("truth", z(6)), estimate=out.get("mean", z(6)),
        covariance=out.get("cov", z(6, 6)),
        visible=out.get("visible", np.zeros((runs, T, problem.num_agents), bool)),
        fix=out["fix"], positions=out.get("position", z(problem.num_agents, 3)),
        pieces=pieces3, piece_mask=pmask,
        steps={k: out[k] for k in ("err2", "nees", "n_vis", "fix", "min_sep",
                                   "min_dist", "max_comm", "kappa_flown", "jump",
                                   "alive")},
        metrics=metrics, headings=out.get("heading"), vehicles=tuple(vehicles),
        final_pose=final_pose,
        popup_detections=_popup_detections(out, problem, scenario.vehicle_names))


def _popup_detections(out, problem, names) -> tuple:
    """``{popup, time_s, vehicle, position}`` of each pop-up's first sighting
    in run 0 (``out["popup_seen"]`` ``(R, T, N, P)``), in time order."""
    seen = out["popup_seen"][0]
    start = np.concatenate([np.asarray(problem.start),
                            np.asarray(problem.altitude)[:, None]], -1)
    ends = out["end_pose"][0]  # the pose at each step's end: the next one's start
    res = []
    for j in range(seen.shape[-1]):
        hit = np.argwhere(seen[:, :, j])
        if hit.size:
            k, i = (int(x) for x in hit[0])
            pos = start[i] if k == 0 else np.append(ends[k - 1, i, :2], start[i, 2])
            res.append({"popup": j, "time_s": k * float(problem.dt),
                        "vehicle": names[i], "position": pos.tolist()})
    return tuple(sorted(res, key=lambda e: e["time_s"]))


def _final_pose(out, problem) -> np.ndarray:
    """``(R, N, 4)`` pose ``(x, y, ψ, κ)`` at the end of each UAV's flown path: the
    end of its last live acquisition interval (the start pose if it never flew)."""
    ends = out["end_pose"]  # (R, T, N, 4)
    alive = out["alive"]  # (R, T, N)
    R, T, N = alive.shape
    start = np.concatenate([np.asarray(problem.start), np.asarray(problem.heading)[
        :, None], np.asarray(problem.start_curvature)[:, None]], -1)
    last = T - 1 - np.argmax(alive[:, ::-1], axis=1)  # (R, N)
    pose = np.take_along_axis(ends, last[:, None, :, None], axis=1)[:, 0]
    flew = alive.any(axis=1)
    pose = np.where(flew[..., None], pose, start[None])
    pose[..., 2] = np.arctan2(np.sin(pose[..., 2]), np.cos(pose[..., 2]))
    return pose


# ---------------------------------------------------------------------- tuning

_TUNED = ("lead_time", "look_gain", "heading_gain", "mag_gain", "mag_floor",
          "end_length", "orbit_radius", "look_in")
_LOG = ("mag_gain", "mag_floor", "end_length", "orbit_radius")


def _to_raw(params: ChaseParams):
    return {k: jnp.log(getattr(params, k)) if k in _LOG else getattr(params, k)
            for k in _TUNED}


def _from_raw(raw, base: ChaseParams) -> ChaseParams:
    vals = {k: jnp.exp(v) if k in _LOG else v for k, v in raw.items()}
    return dataclasses.replace(base, **vals)


def tuning_objective(params: ChaseParams, problem: TrackingProblem, keys, *,
                     settle_steps: int = 0, method: str = "gradient", force=None):
    """Smooth objective of the tuned rule (lower is better), batched over ``keys``.

    ``−E[p_two] − ½ E[p_one] + E[|p̂ − p|²]/σ² + E[κ penalty] + E[separation and
    communication penalties]``: the soft two- and one-camera coverage from the
    soft field of view, the estimation (triangulation + filter) error in units of
    ``σ = 1 m``, and the bounds as softplus penalties (SPEC §1.5-§1.6).
    """
    out = run_episodes(problem, params, keys, method=method, record=False, force=force)
    err = jnp.mean(out["err2"][:, settle_steps:])
    return (-jnp.mean(out["soft_two"]) - 0.5 * jnp.mean(out["soft_one"])
            + 0.01 * err + 0.1 * jnp.mean(out["curv_pen"])
            + 0.1 * jnp.mean(out["sep_pen"]) + 0.1 * jnp.mean(out["comm_pen"]))


def _value_and_grad(raw, base, problem, keys, settle, force=None):
    if force is None:
        force = jnp.full((keys.shape[0], problem.num_steps, problem.num_agents), -1)
    force = jnp.asarray(force, jnp.int32)  # one dtype: one compile
    return _value_and_grad_jit(raw, base, problem, keys, settle, force)


@functools.partial(jax.jit, static_argnums=4)
def _value_and_grad_jit(raw, base, problem, keys, settle, force):
    """Objective and its gradient in forward mode: six parameters, so one
    batched ``jvp`` through the scanned loop (``jax.jacfwd``) compiles several
    times faster than reverse mode and needs no stored residuals."""
    def f(r):
        v = tuning_objective(_from_raw(r, base), problem, keys, settle_steps=settle,
                             force=force)
        return v, v

    g, v = jax.jacfwd(f, has_aux=True)(raw)
    return v, g


def tune_tracking(scenario: Scenario, *, runs: int = 4, steps: int = 60, key=None,
                  iterations: int = 20, learning_rate: float = 0.05,
                  init: ChaseParams | None = None):
    """Tune the chasing parameters with optax (Adam) through the closed loop.

    Gradients flow through the scanned loop (soft field of view, triangulation,
    Kalman filter, G² extensions, flight), averaged over ``runs`` Monte-Carlo
    episodes of ``steps`` acquisitions with common random numbers (fixed keys).
    Tuned: lead time, look gain, heading gain and (log) magnitude gain, floor
    and end length.

    Returns:
        ``(params, history)``: the best :class:`ChaseParams` seen and the
        objective per iteration ``(iterations + 1,)`` (the last entry is the
        objective at the returned parameters).
    """
    cfg = parse_tracking(scenario)
    problem = tracking_problem(scenario, cfg, num_steps=steps)
    base = preset_params("gradient", cfg) if init is None else init
    key = jr.PRNGKey(cfg.seed) if key is None else key
    keys = _keys(key, runs)
    settle = min(steps - 1, int(cfg.settle_s / cfg.interval_s))

    def value_and_grad(raw):
        return _value_and_grad(raw, base, problem, keys, settle)

    opt = optax.adam(learning_rate)
    raw = _to_raw(base)
    state = opt.init(raw)
    history, best, best_v = [], raw, math.inf
    for _ in range(iterations):  # optimiser steps: host loop around one compiled step
        v, g = value_and_grad(raw)
        v = float(v)
        history.append(v)
        if v < best_v:
            best, best_v = raw, v
        g = jax.tree_util.tree_map(lambda x: jnp.nan_to_num(x), g)
        upd, state = opt.update(g, state, raw)
        raw = optax.apply_updates(raw, upd)
    v, _ = value_and_grad(raw)
    if float(v) < best_v:
        best, best_v = raw, float(v)
    history.append(best_v)
    return _from_raw(best, base), np.asarray(history)
