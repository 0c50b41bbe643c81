"""Swarm planning by batched gradient optimisation, then exact certification.

Entry points
------------
* :func:`plan_swarm` ``(scenario, *, method="gradient", config=None)`` ->
  :class:`PlanResult` for one :class:`~phjax.planning.Scenario` (or a
  :class:`SwarmProblem`, with ``names=``).
* :func:`plan_swarms` ``(scenarios, *, method=..., config=None)`` -> list of
  :class:`PlanResult`: **the batched entry point**. All swarms (padded to common
  agent/obstacle capacities with masks) are solved by one jitted, ``vmap``-ped
  call, sharded over ``jax.devices()`` along the swarm axis. Also accepts an
  already batched :class:`SwarmProblem` (leading axis = swarm).
* For many independent single-vehicle planar problems (e.g. the Dubins
  benchmark): build one-vehicle scenarios (or one batched ``SwarmProblem`` with
  ``A = 1``, ``equal_length = False``) and call :func:`plan_swarms` once; each
  result's ``length`` is certified (``feasible`` tells whether
  ``|κ| <= κmax`` held). :func:`plan_problems` returns the raw batched arrays
  without building per-swarm result objects.

Method ``"gradient"`` (default); the kernel is :mod:`._solver`. Decision
variables per vehicle: log end-derivative magnitudes (one per end, in units of
the vehicle's own chord), spatial free angles ``(Δ1, Δ2)`` per segment, the
planar branch (the minimum-energy one of the four at the current iterate; the
choice carries no gradient) and, for chains, the intermediate poses (position,
heading/climb, magnitude). The solve has three parts:

1. **Penalty stage** (global search): bending energy and length plus penalties
   (curvature/torsion excess over slightly reduced bounds, clearance and
   separation below the required distance plus a slack, the equal-arrival
   residual, the curvature jumps at the joints of chains) whose weight grows
   geometrically over ``num_steps`` Adam steps inside one ``lax.scan``;
   ``num_restarts`` seeded initialisations run side by side. The best restart
   is kept per swarm, and per vehicle for vehicles that cannot interact with
   any other (no equal arrival, bounding boxes of their control polygons apart
   by more than the sum of safety radii).
2. **Constrained refinement** (:mod:`._auglag`): an augmented Lagrangian with
   one multiplier per sampled constraint (curvature and torsion per sample and
   at the exact maximisers, clearance per sample, separation per pair and time
   sample, equal arrival, G² joints) around an L-BFGS inner solve, against
   bounds tightened by ``refine_*_slack``; each swarm stops at its own
   tolerance (``refine_tolerance``).
3. **Exact equalities**: lengths equalised by a monotone shift of the log
   magnitudes, chains projected onto G² and equal lengths (:mod:`._project`);
   then the exact certificate (:func:`phjax.planning._certify.certify`, a
   separate compiled call).

Stage 2 (chains): the vehicles of swarms that fail with single segments, and
planar vehicles whose certified single segment is longer than
``1 + chain_threshold`` times their Dubins length (the lower bound), are re-solved
with ``max_segments`` segments (intermediate poses initialised along the Dubins
path, beside the obstacles the chord meets on restart-enumerated sides
(:mod:`._homotopy`), or by splitting the single-segment solution; in a failing
planar swarm with equal arrival every vehicle is chained); the better certified
plan of
the two stages is kept (for swarms certified in both: the shorter). Both stages
share one compiled solver.

Local frame: every swarm is solved relative to its first vehicle's start,
turned about z so that its heading points along +x (unless the swarm has box
obstacles), its positions rounded to a 2^-27 m grid (:func:`_local_frame`),
and its curves moved back; a translated or turned copy of a scenario is then
the same problem to the last bit and gets the same plan, however the
transformation rounded.

Escalation: a swarm that fails certification is re-planned up a ladder (new
seed and doubled refinement slacks; twice the restarts and 1.5 times the steps;
one more segment) while the solving time so far is below
``PlanConfig.time_limit``; ``PlanResult.level`` records the level kept.

Method ``"thesis"``: the thesis' iterative baseline (:mod:`._thesis`), certified by
the same certifier.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from .._aot import compile_cached
from .._sharding import num_devices as _num_devices
from .._sharding import pad_batch as _pad_batch
from .._sharding import replicate as _replicate
from .._sharding import shard as _shard
from ._certify import MARGIN_NAMES, Certificate
from ._compile import bucket_capacity
from ._config import PlanConfig
from ._problem import SwarmProblem
from ._solver import batched_certify, batched_solver

__all__ = [
    "PlanConfig",
    "PlanResult",
    "plan_problems",
    "plan_swarm",
    "plan_swarms",
    "save_result",
]


#: compiled programs keyed by shapes/dtypes/static settings, least recently
#: used first. Bounded: each executable keeps its machine code mapped (a large
#: solver ~2-5 thousand memory maps), and a long process that kept every one
#: (a batch of random swarms, many shapes and escalation levels) reached the
#: kernel's default limit of 65,530 maps: XLA then failed with "LLVM
#: compilation error: Cannot allocate memory" with 15 GB free. An evicted
#: program comes back from the persistent cache.
_COMPILED: collections.OrderedDict = collections.OrderedDict()
_COMPILED_MAX = 12


def _compiled(name, fn_factory, args, on_compile=None):
    leaves, treedef = jax.tree_util.tree_flatten(args)
    key = (
        name,
        str(treedef),
        tuple(
            (
                np.shape(x),
                np.asarray(x).dtype.str if not hasattr(x, "dtype") else str(x.dtype),
            )
            for x in leaves
        ),
        tuple(str(getattr(x, "sharding", "")) for x in leaves),
    )
    hit = _COMPILED.get(key)
    if hit is not None:
        _COMPILED.move_to_end(key)
        return hit, 0.0
    if on_compile is not None:
        on_compile()
    t0 = time.perf_counter()
    exe = compile_cached(name, fn_factory(), args)
    dt = time.perf_counter() - t0
    _COMPILED[key] = exe
    while len(_COMPILED) > _COMPILED_MAX:
        _COMPILED.popitem(last=False)
    return exe, dt


# ------------------------------------------------------------------------ results


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """A planned, certified swarm (host-side NumPy values).

    Attributes:
        scenario: scenario name.
        dimension: 2 or 3.
        method: ``"gradient"`` or ``"thesis"``.
        names: vehicle names ``(n,)`` (padding dropped).
        curves: :class:`phjax.PHQuintic` of batch shape ``(n, K)``.
        segment_mask: ``(n, K)`` bool, the segments in use.
        length, bending_energy, max_curvature, max_torsion, min_clearance:
            ``(n,)`` per vehicle (exact length, accurate energy, exact maxima,
            smallest sampled distance to an obstacle surface, ``inf`` if none).
        shape: per vehicle ``"C"``, ``"S"``, ``"SS"`` (planar single segment) or
            None.
        min_separation: smallest sampled distance between two vehicles.
        pair_min_distance: ``(n, n)`` sampled minimum distances (``inf`` diagonal).
        margins: ``{"curvature", "torsion", "clearance", "separation",
            "equal_length"}`` -> float; positive when the constraint holds.
        feasible: every constraint certified.
        violations: ``"constraint: vehicle(s) margin m"`` for each violated one.
        iterations: optimiser steps taken (all stages; thesis: search evaluations).
        timing: ``{"compile": s, "solve": s}``.
        certificate: the raw :class:`Certificate` (NumPy leaves).
        level, level_label: the escalation level whose plan this is (0,
            ``"default"``: the first try); past the ladder's levels, the
            candidates kept instead: :data:`PLANAR_LABEL` (a 3D swarm at one
            altitude planned in its plane), :data:`BASELINE_LABEL`.
    """

    scenario: str
    dimension: int
    method: str
    names: tuple[str, ...]
    curves: object
    segment_mask: np.ndarray
    length: np.ndarray
    bending_energy: np.ndarray
    max_curvature: np.ndarray
    max_torsion: np.ndarray
    min_clearance: np.ndarray
    shape: tuple
    min_separation: float
    pair_min_distance: np.ndarray
    margins: dict
    feasible: bool
    violations: tuple[str, ...]
    iterations: int
    timing: dict
    certificate: Certificate | None = None
    level: int = 0
    level_label: str = "default"

    def to_dict(self) -> dict:
        """The ``result.json`` structure (contract keys plus ``violations`` and
        ``iterations``). Non-finite numbers (e.g. clearance without obstacles)
        are written as ``null``."""
        veh = []
        cp = np.asarray(self.curves.control_points)
        for i, name in enumerate(self.names):
            segs = [
                {"control_points": cp[i, k].tolist()}
                for k in range(cp.shape[1])
                if self.segment_mask[i, k]
            ]
            veh.append(
                {
                    "name": name,
                    "segments": segs,
                    "length": _num(self.length[i]),
                    "bending_energy": _num(self.bending_energy[i]),
                    "max_curvature": _num(self.max_curvature[i]),
                    "max_torsion": _num(self.max_torsion[i]),
                    "min_clearance": _num(self.min_clearance[i]),
                    "shape": self.shape[i],
                    "curvature_jump": _num(self.certificate.curvature_jump[i])
                    if self.certificate is not None
                    else None,
                }
            )
        return {
            "scenario": self.scenario,
            "dimension": int(self.dimension),
            "method": self.method,
            "feasible": bool(self.feasible),
            "vehicles": veh,
            "min_separation": _num(self.min_separation),
            "margins": {k: _num(self.margins[k]) for k in MARGIN_NAMES},
            "timing_s": {k: float(self.timing[k]) for k in ("compile", "solve")},
            "violations": list(self.violations),
            "iterations": int(self.iterations),
            "escalation": {"level": int(self.level), "label": self.level_label},
        }


def _num(x):
    x = float(x)
    return x if np.isfinite(x) else None


def save_result(result: PlanResult, path) -> str:
    """Write ``result.to_dict()`` as JSON atomically (temp file + rename).

    Args:
        result: a :class:`PlanResult`.
        path: the file (e.g. ``out/result.json``); parent folders are created.

    Returns:
        The path written, as a string.
    """
    from .._io import atomic_write_text

    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    text = json.dumps(result.to_dict(), indent=2, allow_nan=False)
    return atomic_write_text(path, text + "\n")


def _violations(cert, names, eq_required: bool) -> list[str]:
    out = []
    n = len(names)
    for label, m in (
        ("curvature", cert.curvature_margin),
        ("torsion", cert.torsion_margin),
        ("clearance", cert.clearance_margin),
        ("continuity", cert.continuity_margin),
        ("endpoints", cert.endpoint_margin),
    ):
        for i in range(n):
            if not (m[i] >= 0):
                out.append(f"{label}: {names[i]} margin {float(m[i]):.6g}")
    pm = cert.pair_margin
    for i in range(n):
        for j in range(i + 1, n):
            if not (pm[i, j] >= 0):
                out.append(
                    f"separation: {names[i]}-{names[j]} margin {float(pm[i, j]):.6g}"
                )
    if eq_required:
        r = cert.arrival_residual[:n]
        # the certificate's margin: its tolerance is ``length_tolerance`` or,
        # where the float cannot resolve that, a few ulps of the longest path
        margin = float(cert.margins[4])
        if not (margin >= 0):
            worst = int(np.argmax(np.abs(r)))
            out.append(f"equal_length: {names[worst]} margin {margin:.6g}")
    return out


def _result_from_arrays(
    b,
    arrays,
    eq_flags,
    names,
    scen_name,
    dim,
    method,
    iterations,
    timing,
    level=(0, "default"),
) -> PlanResult:
    from .. import PHQuintic, bending_energy, classify_shape

    curves_b, segm_b, cert_b = arrays
    n = len(names)
    take = lambda x: np.asarray(x)[b]  # noqa: E731
    cert = jax.tree_util.tree_map(take, cert_b)
    cp = np.asarray(curves_b.control_points)[b][:n]
    pre = np.asarray(curves_b.preimage)[b][:n]
    segm = np.asarray(segm_b)[b][:n]
    curves = PHQuintic(cp, pre)
    energy_seg = np.asarray(
        bending_energy(PHQuintic(jnp.asarray(cp), jnp.asarray(pre)))
    )
    energy = np.sum(np.where(segm, energy_seg, 0.0), axis=-1)
    kmax = np.max(np.where(segm, cert.segment_max_curvature[:n], 0.0), axis=-1)
    tmax = np.max(np.where(segm, cert.segment_max_torsion[:n], 0.0), axis=-1)
    shapes: list = [None] * n
    if dim == 2:
        info = classify_shape(PHQuintic(jnp.asarray(cp[:, 0]), jnp.asarray(pre[:, 0])))
        kinds = np.asarray(info.kind)
        for i in range(n):
            if segm[i].sum() == 1:
                shapes[i] = ("C", "S", "SS")[int(kinds[i])]
    pair = np.asarray(cert.pair_min_distance[:n, :n])
    min_sep = float(np.min(pair)) if n > 1 else float("inf")
    margins = {k: float(v) for k, v in zip(MARGIN_NAMES, cert.margins, strict=True)}
    eq_req = bool(eq_flags[b])
    viol = _violations(cert, names, eq_req)
    feasible = bool(cert.feasible) and not viol
    return PlanResult(
        scenario=scen_name,
        dimension=dim,
        method=method,
        names=tuple(names),
        curves=curves,
        segment_mask=segm,
        length=np.asarray(cert.length[:n]),
        bending_energy=energy,
        max_curvature=kmax,
        max_torsion=tmax,
        min_clearance=np.asarray(cert.min_clearance[:n]),
        shape=tuple(shapes),
        min_separation=min_sep,
        pair_min_distance=pair,
        margins=margins,
        feasible=feasible,
        violations=tuple(viol),
        iterations=int(iterations),
        timing=dict(timing),
        certificate=cert,
        level=level[0],
        level_label=level[1],
    )


# ------------------------------------------------------------------------ planning


def _as_problems(scenarios, names):
    """(batched SwarmProblem, names per swarm, scenario names, dim, max_segments)."""
    from ._scenario import Scenario, stack_problems

    if isinstance(scenarios, SwarmProblem):
        prob = scenarios
        if prob.start.ndim == 2:
            prob = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], prob)
        nb = prob.start.shape[0]
        mask = np.asarray(prob.agent_mask)
        if names is None:
            names = [
                [f"UAV{i + 1}" for i in range(int(mask[b].sum()))] for b in range(nb)
            ]
        elif names and isinstance(names[0], str):
            names = [list(names)] * nb
        return prob, [list(n) for n in names], ["problem"] * nb, prob.dim, None, None
    scenarios = list(scenarios)
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise TypeError(
                f"`scenarios[{i}]` must be a Scenario, got {type(s).__name__}"
            )
    # bucketed capacities: scenarios of similar size share compiled code
    prob = stack_problems(
        scenarios,
        agent_capacity=bucket_capacity(max(s.num_vehicles for s in scenarios)),
        obstacle_capacity=bucket_capacity(max(len(s.obstacles) for s in scenarios)),
    )
    names = [list(s.vehicle_names) for s in scenarios]
    segs = max(s.options.max_segments for s in scenarios)
    enclose = any(s.options.enclosing_ball for s in scenarios)
    return (
        prob,
        names,
        [s.name for s in scenarios],
        scenarios[0].dimension,
        segs,
        enclose,
    )


def plan_problems(
    problems: SwarmProblem, *, method="gradient", config=None, devices=None
):
    """Plan a batched :class:`SwarmProblem` and return raw arrays (no results).

    Args:
        problems: leading axis = swarm.
        method: ``"gradient"`` or ``"thesis"``.
        config: :class:`PlanConfig` (``max_segments=None`` means 1 here unless
            set).
        devices: devices to shard the swarm axis over (default ``jax.devices()``).

    Returns:
        dict with ``curves`` (PHQuintic ``(N, A, K)``), ``segment_mask``
        ``(N, A, K)``, ``certificate`` (batched :class:`Certificate`),
        ``iterations``, ``timing``.
    """
    config = PlanConfig() if config is None else config
    if problems.start.ndim == 2:
        problems = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], problems)
    return _plan_arrays(problems, method, config, config.max_segments or 1, devices)


#: grid [m] of the local frame's coordinates (:func:`_local_frame`): 2^-27 m,
#: about 7.5 nm, coarser than the rounding of a translation (the ulp of 1 km
#: is 1.1e-13 m) or a rotation and far below every tolerance of the certificate
LOCAL_GRID = 2.0**-27
#: grid of the local frame's unit directions (renormalised after rounding)
LOCAL_DIRECTION_GRID = 2.0**-40


def _snap(x, grid: float):
    return np.round(x / grid) * grid


def _local_frame(prob: SwarmProblem, turn: bool = True):
    """Each swarm in its local frame: ``(local problem (NumPy), origin (B, dim),
    rotation (B, dim, dim))``, world ``x = origin + rotation @ local``.

    The origin is the swarm's first vehicle's start. Where ``turn`` and the
    swarm has no box obstacle (axis-aligned boxes do not turn with the frame)
    the frame is also turned about ``z`` so that that start's heading points
    along +x (in 3D its horizontal part; no turn where it is vertical).
    Positions (poses and balls) are then rounded to :data:`LOCAL_GRID` and,
    in a turned swarm, directions to :data:`LOCAL_DIRECTION_GRID` (and
    renormalised).

    The solve is chaotic in its inputs (a nanometre can send a restart into
    another local optimum), so without this a translated or turned copy of a
    problem, whose coordinates differ from the original's by rounding, got
    another plan. In the local frame the copy is the same problem to the last
    bit (unless a coordinate lies within rounding of a grid point's
    midpoint), so a vehicle's plan does not depend on where the world's
    origin is or how its axes are turned, and scenarios far from the origin
    (map coordinates of 1e6 m) are solved without the cancellation of their
    large coordinates."""
    from ._problem import OBSTACLE_BALL, OBSTACLE_BOX

    prob = jax.tree_util.tree_map(np.asarray, prob)
    nb, dim = prob.start.shape[0], prob.start.shape[-1]
    first = np.argmax(prob.agent_mask, axis=-1)[:, None, None]
    origin = np.take_along_axis(prob.start, first, axis=1)[:, 0]
    heading = np.take_along_axis(prob.start_direction, first, axis=1)[:, 0]
    boxes = np.any(prob.obstacle_mask & (prob.obstacle_kind == OBSTACLE_BOX), -1)
    turn = turn & ~boxes & (np.hypot(heading[:, 0], heading[:, 1]) > 1e-6)
    angle = np.where(turn, np.arctan2(heading[:, 1], heading[:, 0]), 0.0)
    rot = np.broadcast_to(np.eye(dim), (nb, dim, dim)).copy()
    c, s = np.where(turn, np.cos(angle), 1.0), np.where(turn, np.sin(angle), 0.0)
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = c, -s, s, c

    def to_local(x):  # rotation^T x, swarm by swarm
        return np.einsum("bij,b...i->b...j", rot, x)

    def position(x):
        d = to_local(x - origin[:, None, :])
        return _snap(d, LOCAL_GRID).astype(x.dtype)

    def direction(x):  # unturned swarms' directions pass through
        d = _snap(to_local(x), LOCAL_DIRECTION_GRID)
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        d = np.where(n > 0, d / np.where(n > 0, n, 1.0), d)
        return np.where(turn[:, None, None], d, x).astype(x.dtype)

    center = position(prob.obstacle_center)
    ball = (prob.obstacle_kind == OBSTACLE_BALL)[..., None] & turn[:, None, None]
    r = prob.obstacle_radius[..., None].astype(center.dtype)
    local = dataclasses.replace(
        prob,
        start=position(prob.start),
        goal=position(prob.goal),
        start_direction=direction(prob.start_direction),
        goal_direction=direction(prob.goal_direction),
        obstacle_center=center,
        # a turned ball's box is its centre +- r; boxes are never turned
        obstacle_lo=np.where(ball, center - r, position(prob.obstacle_lo)),
        obstacle_hi=np.where(ball, center + r, position(prob.obstacle_hi)),
    )
    return local, origin, rot


def _to_world(out: dict, origin, rot) -> dict:
    """``_plan_arrays``' dict with its curves moved from the local frame back
    to the world: control points turned and moved by each swarm's origin, the
    preimage turned by the half angle (planar: times ``e^{i theta/2}``;
    spatial: the quaternion ``(cos theta/2, 0, 0, sin theta/2)`` times ``A``,
    a turn about ``z``)."""
    from .. import PHQuintic

    cp = np.asarray(out["curves"].control_points)
    pre = np.asarray(out["curves"].preimage)
    r = rot.astype(cp.dtype)
    cp = np.einsum("bij,b...j->b...i", r, cp) + origin[:, None, None, None, :]
    half = 0.5 * np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    turned = half != 0.0  # unturned swarms' preimages pass through exactly
    c = np.where(turned, np.cos(half), 1.0).astype(pre.dtype)[:, None, None, None]
    s = np.where(turned, np.sin(half), 0.0).astype(pre.dtype)[:, None, None, None]
    # geometry's qmul in NumPy: eager jnp ops here compiled a program per shape
    a = np.moveaxis(pre, -1, 0)
    if pre.shape[-1] == 2:  # (c + i s) (u + i v)
        turned_pre = [c * a[0] - s * a[1], s * a[0] + c * a[1]]
    else:  # (c, 0, 0, s) (a0, a1, a2, a3), Hamilton product
        turned_pre = [c * a[0] - s * a[3], c * a[1] - s * a[2],
                      c * a[2] + s * a[1], c * a[3] + s * a[0]]
    pre = np.stack(turned_pre, -1)
    return dict(out, curves=PHQuintic(cp.astype(r.dtype), pre))


def _plan_arrays(
    prob: SwarmProblem,
    method: str,
    config: PlanConfig,
    k_max: int,
    devices=None,
    progress=None,
):
    """Plan a batch of swarms, each in its local frame (:func:`_local_frame`):
    the curves come back in the world frame, the certificate is the local
    problem's (the same margins up to the grids' rounding, far below every
    tolerance)."""
    if method not in ("gradient", "thesis"):
        raise ValueError(f"`method` must be 'gradient' or 'thesis', got {method!r}")
    # the thesis' spatial construction (free angles (0, 0)) depends on the
    # frame: it is built in the scenario's own axes, only moved
    local, origin, rot = _local_frame(prob, turn=method != "thesis")
    out = _plan_local(local, method, config, k_max, devices, progress)
    return _to_world(out, origin, rot)


def _plan_local(prob, method, config, k_max, devices, progress):
    dtype = prob.start.dtype
    # max_segments is passed as k_max: strip it so that stage 1 compiles once
    cfg = _traced_config(config).data(dtype)
    nb = prob.start.shape[0]
    ndev = _num_devices(devices)
    n_pad = (-nb) % ndev
    probp = _shard(_pad_batch(prob, n_pad), devices)
    cfg_r = _replicate(cfg, devices)
    a = prob.start.shape[1]
    clock = {"compile": 0.0, "solve": 0.0}

    say = progress or (lambda msg: None)
    labels = {
        "grad": "solver",
        "grad1": "solver",
        "certify": "certificate",
        "thesis": "thesis baseline",
    }

    def run(key, factory, args):
        t0 = time.perf_counter()
        exe, dt = _compiled(
            key,
            factory,
            args,
            lambda: say(
                f"  preparing the {labels[key[0]]} for this problem size (traced "
                "and compiled on a cold cache, loaded from the disk cache after)"
            ),
        )
        clock["compile"] += dt
        t1 = time.perf_counter()
        out = jax.block_until_ready(exe(*args))
        clock["solve"] += time.perf_counter() - t1
        if time.perf_counter() - t0 > 1.0:
            say(f"  {labels[key[0]]}: {time.perf_counter() - t0:.1f} s")
        return out

    def certified(curves, segm, problems):
        args = (curves, segm, problems, cfg_r)
        return run(("certify",), lambda: batched_certify, args)

    if method == "thesis":
        from ._thesis import thesis_solver

        curves, segm = run(("thesis", a), thesis_solver, (probp, cfg_r))
        cert = certified(curves, segm, probp)
        return _unpadded(curves, segm, cert, nb, 0, clock)
    n1 = _shard(np.ones((nb + n_pad, a), dtype=np.int32), devices)
    if k_max == 1:
        args = (probp, n1, cfg_r)
        curves, segm, params = run(("grad1",), lambda: batched_solver(1, False), args)
    else:
        # one compiled solver for both stages: stage 1 is the chain solver with
        # single segments (capacity k_max) and no chain starts
        init0 = _shard(_dummy_init(prob, nb + n_pad, k_max), devices)
        no = _shard(np.zeros((nb + n_pad,), bool), devices)
        args = (probp, n1, cfg_r, init0, no)
        curves, segm, params = run(
            ("grad", k_max), lambda: batched_solver(k_max, True), args
        )
    cert = certified(curves, segm, probp)
    iters = config.num_steps
    chained = _stage2_vehicles(prob, cert, nb, k_max, float(config.chain_threshold))
    if k_max > 1 and chained.any():
        # stage 2: chains for the offending vehicles of failing swarms and for
        # planar vehicles far above their Dubins length
        say(f"  chains (up to {k_max} segments) for {int(chained.sum())} vehicle(s)")
        bad = np.flatnonzero(chained.any(axis=-1))
        nseg = np.where(chained[bad], k_max, 1).astype(np.int32)
        sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[bad], prob)
        init = (
            jax.tree_util.tree_map(lambda x: np.asarray(x)[bad][:, :, 0], curves),
            jax.tree_util.tree_map(lambda x: np.asarray(x)[bad], params),
        )
        m = len(bad)
        # the stage-1 batch size where it is small (the same compiled code),
        # else a bucket of the re-planned count
        size = nb + n_pad if nb <= 8 else min(nb + n_pad, bucket_capacity(m))
        pad2 = size - m + ((-size) % ndev)
        sub_p = _shard(_pad_batch(sub, pad2), devices)
        # host arrays, placed on the devices by _shard
        init_p = _shard(_pad_batch(init, pad2), devices)
        nseg_p = _shard(_pad_batch(nseg, pad2), devices)
        yes = _shard(np.ones((m + pad2,), bool), devices)
        args2 = (sub_p, nseg_p, cfg_r, init_p, yes)
        curves2, segm2, _ = run(
            ("grad", k_max), lambda: batched_solver(k_max, True), args2
        )
        cert2 = certified(curves2, segm2, sub_p)
        iters += config.num_steps
        cut = lambda x: np.asarray(x)[:m]  # noqa: E731
        curves2 = jax.tree_util.tree_map(cut, curves2)
        segm2 = cut(segm2)
        cert2 = jax.tree_util.tree_map(cut, cert2)
        # merge: pad stage-1 arrays to K = k_max, take stage 2 where it is better
        base = _padded_segments(_unpadded(curves, segm, cert, nb, iters, clock), k_max)
        new = dict(curves=curves2, segment_mask=segm2, certificate=cert2)
        return _merged(base, new, bad, prob, cfg_r, devices, prefer_shorter=True)
    return _unpadded(curves, segm, cert, nb, iters, clock)


def _vehicle_ok(cert, b, n):
    """``(n,)`` bool: vehicle ``i`` of swarm ``b`` meets its own constraints
    (curvature, torsion, clearance, G² joints, end poses)."""
    return (
        (cert.curvature_margin[b, :n] >= 0)
        & (cert.torsion_margin[b, :n] >= 0)
        & (cert.clearance_margin[b, :n] >= 0)
        & (cert.continuity_margin[b, :n] >= 0)
        & (cert.endpoint_margin[b, :n] >= 0)
    )


def _host_independent(prob, b, cps) -> np.ndarray:
    """``(A,)`` bool, host side: vehicles of swarm ``b`` that cannot interact
    with any other in any of the candidate plans ``cps`` (each ``(A, K, 6,
    dim)``, the union of their control polygons' boxes), and are not coupled by
    equal arrival."""
    agent = np.asarray(prob.agent_mask[b])
    pts = np.concatenate([c.reshape(c.shape[0], -1, c.shape[-1]) for c in cps], 1)
    lo, hi = pts.min(1), pts.max(1)
    rs = np.asarray(prob.safety_radius[b])
    gap = np.maximum(lo[:, None] - hi[None, :], lo[None, :] - hi[:, None]).max(-1)
    apart = (gap > rs[:, None] + rs[None, :]) | ~(agent[:, None] & agent[None, :])
    np.fill_diagonal(apart, True)
    coupled = bool(np.asarray(prob.equal_length[b])) and agent.sum() > 1
    return apart.all(-1) & agent & (not coupled)


def _merged(base, new, rows, prob, cfg_r, devices, *, prefer_shorter: bool):
    """Merge re-planned swarms ``new`` (for the swarm indices ``rows``) into
    ``base`` (both padded to one segment capacity, NumPy).

    Vehicles that cannot interact with any other (:func:`_host_independent`)
    are chosen one by one: the plan that meets their own constraints (both: the
    shorter, where ``prefer_shorter``); the others swarm by swarm, as before
    (the certified plan, both certified: the shorter where ``prefer_shorter``;
    none: the larger smallest margin). Swarms whose vehicles came from both
    plans are certified again."""
    # the problem on the host: indexing device arrays swarm by swarm compiled
    # a slicing program per shape
    prob = jax.tree_util.tree_map(np.asarray, prob)
    cp, pre = base["curves"].control_points, base["curves"].preimage
    sm, cert = base["segment_mask"], base["certificate"]
    c2, cert2 = new["curves"], new["certificate"]
    names = [f.name for f in dataclasses.fields(Certificate)]
    mixed = []
    for r, b in enumerate(rows):
        n = int(np.asarray(prob.agent_mask[b]).sum())
        f1, f2 = bool(cert.feasible[b]), bool(cert2.feasible[r])
        if f1 and f2:
            swarm_new = prefer_shorter and (
                np.sum(cert2.length[r]) < np.sum(cert.length[b]) * (1 - 1e-9)
            )
        else:
            swarm_new = f2 or (not f1 and _min_margin(cert2, r) > _min_margin(cert, b))
        take = np.full(cp.shape[1], swarm_new)
        alone = _host_independent(prob, b, (cp[b], np.asarray(c2.control_points[r])))
        ok1, ok2 = _vehicle_ok(cert, b, n), _vehicle_ok(cert2, r, n)
        shorter = cert2.length[r, :n] < cert.length[b, :n] * (1 - 1e-9)
        own = (ok2 & (~ok1 | (shorter & prefer_shorter))) | (~ok1 & ~ok2 & swarm_new)
        take[:n] = np.where(alone[:n], own, take[:n])
        if not take.any():
            continue
        cp[b][take] = np.asarray(c2.control_points[r])[take]
        pre[b][take] = np.asarray(c2.preimage[r])[take]
        sm[b][take] = np.asarray(new["segment_mask"][r])[take]
        if take.all() or not take[:n].any():
            for f in names:
                getattr(cert, f)[b] = np.asarray(getattr(cert2, f)[r])
        else:
            mixed.append(b)
    if mixed:  # the whole batch, as stage 1 certified it (the same compile)
        again, _, _ = _certify_batch(cp, pre, sm, prob, cfg_r, devices)
        for b in mixed:
            for f in names:
                getattr(cert, f)[b] = getattr(again, f)[b]
    return dict(base, curves=base["curves"], segment_mask=sm, certificate=cert)


def _certify_batch(cp, pre, segm, prob, cfg_r, devices=None):
    """Certify a batch of assembled swarms (NumPy control points, preimages
    and segment masks for every swarm of ``prob``) with the shared compiled
    certificate. Returns ``(certificate (NumPy), compile s, run s)``."""
    from .. import PHQuintic

    nb = cp.shape[0]
    n_pad = (-nb) % _num_devices(devices)
    curves = PHQuintic(jnp.asarray(cp), jnp.asarray(pre))
    args = _shard(_pad_batch((curves, jnp.asarray(segm), prob), n_pad), devices)
    args = (*args, cfg_r)
    exe, dt = _compiled(("certify",), lambda: batched_certify, args)
    t0 = time.perf_counter()
    cert = jax.tree_util.tree_map(lambda x: np.asarray(x)[:nb], exe(*args))
    return cert, dt, time.perf_counter() - t0


def _certificate_config(config: PlanConfig, dtype, devices=None):
    """The certificate's settings (every level's: level 0's compile)."""
    return _replicate(_traced_config(config).data(dtype), devices)


def _traced_config(config: PlanConfig) -> PlanConfig:
    """``config`` with the static fields the compiled programs never read at
    fixed values (``max_segments`` travels as ``k_max``; the time budget, the
    retry ratio and the thesis candidate are host-side): every value of them
    shares one compile."""
    return dataclasses.replace(config, max_segments=None, time_limit=None,
                               baseline_candidate=True, retry_ratio=None)


def _dummy_init(prob: SwarmProblem, n: int, k_max: int):
    """Placeholder stage-2 inputs for stage 1 (never selected): zero
    single-segment curves ``(n, A)`` and chain parameters of capacity ``k_max``."""
    from .. import PHQuintic
    from ._chain import ChainParams

    a, dim = prob.start.shape[1:]
    dt = prob.start.dtype
    z = lambda *shape: np.zeros((n, a) + shape, dt)  # noqa: E731 (host: placed by _shard)
    curves = PHQuintic(z(6, dim), z(3, 2 if dim == 2 else 4))
    params = ChainParams(
        log_gains=z(2),
        node_position=z(k_max - 1, dim),
        node_angles=z(k_max - 1, dim - 1),
        node_log_magnitude=z(k_max - 1),
        free_angles=z(k_max, 2),
    )
    return curves, params


def _stage2_vehicles(prob, cert, nb: int, k_max: int, threshold: float):
    """``(nb, A)`` bool: the vehicles to re-plan as chains.

    In a swarm that failed certification: the vehicles with a violated bound,
    clearance or separation (all of them if none is singled out, or if a
    planar swarm demands equal arrival). In any planar
    swarm: the vehicles whose certified length exceeds ``1 + threshold`` times
    their Dubins length (the lower bound for the curvature bound).
    """
    agent = np.asarray(prob.agent_mask)[:nb]
    if k_max <= 1:
        return np.zeros_like(agent)
    c = jax.tree_util.tree_map(lambda x: np.asarray(x)[:nb], cert)
    off = (
        (c.curvature_margin < 0)
        | (c.torsion_margin < 0)
        | (c.clearance_margin < 0)
        | np.any(c.pair_margin < 0, axis=-1)
    ) & agent
    fail = ~np.asarray(c.feasible)
    # equal arrival couples every vehicle of a planar swarm: when one of them
    # needs a chain (a detour), the others must be able to lengthen as much (a
    # straight planar single segment cannot: its length has no gradient; a
    # spatial one can, through its free angles)
    coupled = np.asarray(prob.equal_length)[:nb] & (agent.sum(-1) > 1) & (prob.dim == 2)
    whole = fail & (~off.any(-1) | coupled)
    off = np.where(whole[:, None], agent, off) & fail[:, None]
    if prob.dim == 2 and np.isfinite(threshold):
        lower = _dubins_bounds(prob, nb)
        off |= agent & (np.asarray(c.length) > (1.0 + threshold) * lower)
    return off


def _dubins_bounds(prob, nb: int) -> np.ndarray:
    """``(nb, A)`` Dubins lengths of planar vehicles (the shortest path under
    their curvature bound: a lower bound on any plan's length)."""
    from ._dubins import dubins_shortest_path

    def pose(p, d):
        p, d = np.asarray(p)[:nb], np.asarray(d)[:nb]
        return np.concatenate([p, np.arctan2(d[..., 1:], d[..., :1])], -1)

    return np.asarray(
        dubins_shortest_path(
            pose(prob.start, prob.start_direction),
            pose(prob.goal, prob.goal_direction),
            1.0 / np.asarray(prob.max_curvature)[:nb],
        ).length
    )


def _far_above_bound(prob, cert, ratio) -> np.ndarray:
    """``(N,)`` bool: certified planar swarms with a vehicle longer than
    ``ratio`` times its lower bound (:func:`_dubins_bounds`; with equal
    arrival, ``V_i`` times the latest bound on a flight time)."""
    feas = np.asarray(cert.feasible)
    if ratio is None or prob.dim != 2 or not feas.any():
        return np.zeros_like(feas)
    nb = feas.shape[0]
    agent = np.asarray(prob.agent_mask)[:nb]
    speed = np.asarray(prob.speed)[:nb]
    lower = _dubins_bounds(prob, nb)
    on = agent & (speed > 0)
    flight = np.divide(lower, speed, out=np.zeros_like(lower), where=on)
    latest = np.max(flight, axis=-1, keepdims=True)
    eq = (np.asarray(prob.equal_length)[:nb] & (agent.sum(-1) > 1))[:, None]
    lower = np.where(eq, speed * latest, lower)
    far = agent & (np.asarray(cert.length) > float(ratio) * lower)
    return feas & far.any(-1)


_SEGMENT_FIELDS = ("segment_max_curvature", "segment_max_torsion", "segment_length")


def _padded_segments(out: dict, k: int) -> dict:
    """A raw result (``_plan_arrays``' dict) as writable NumPy arrays with the
    segment axis padded to ``k`` (copies of the last segment, masked off)."""
    from .. import PHQuintic

    curves = jax.tree_util.tree_map(np.array, out["curves"])
    segm = np.array(out["segment_mask"])
    cert = jax.tree_util.tree_map(np.array, out["certificate"])
    extra = k - segm.shape[-1]
    if extra <= 0:
        return dict(out, curves=curves, segment_mask=segm, certificate=cert)

    def pad(x):
        return np.concatenate([x, np.repeat(x[:, :, -1:], extra, axis=2)], 2)

    curves = PHQuintic(pad(curves.control_points), pad(curves.preimage))
    segm = np.concatenate([segm, np.zeros(segm.shape[:2] + (extra,), bool)], 2)
    cert = dataclasses.replace(
        cert,
        **{
            f: np.concatenate(
                [getattr(cert, f), np.zeros(segm.shape[:2] + (extra,))], axis=2
            )
            for f in _SEGMENT_FIELDS
        },
    )
    return dict(out, curves=curves, segment_mask=segm, certificate=cert)


def _escalation_levels(config: PlanConfig, k_max: int):
    """The ladder: ``(label, config, k_max)`` per level, level 0 the defaults."""
    rep = dataclasses.replace
    seed = int(config.seed)
    wide = rep(
        config,
        seed=seed + 1,
        refine_curvature_slack=2.0 * float(config.refine_curvature_slack),
        refine_clearance_slack=2.0 * float(config.refine_clearance_slack),
        refine_separation_slack=2.0 * float(config.refine_separation_slack),
    )
    # denser refinement samples too: a torsion (or curvature) peak between the
    # default samples, near an inflection of a nearly straight 3D path, fails
    # the exact certificate by a fraction of a percent (the level compiles
    # anyway: the restarts are a shape)
    more = rep(
        wide,
        seed=seed + 2,
        num_restarts=2 * config.num_restarts,
        num_steps=(3 * config.num_steps) // 2,
        refine_samples=2 * config.refine_samples,
    )
    return (
        ("default", config, k_max),
        ("reseeded, wider slacks", wide, k_max),
        ("more restarts, steps and samples", more, k_max),
        ("one more segment", rep(more, seed=seed + 3), k_max + 1),
    )


def _min_margin(cert, b) -> float:
    m = np.asarray(cert.margins[b][:4], dtype=float)
    return float(np.min(np.where(np.isnan(m), -np.inf, m)))


def _plan_escalating(prob, method, config: PlanConfig, k_max: int, progress=None):
    """Plan, then re-plan the swarms that fail certification one level up the
    ladder (:func:`_escalation_levels`) while ``config.time_limit`` allows.

    Returns ``_plan_arrays``' dict plus ``level`` ``(N,)`` (the level whose plan
    is kept) and ``levels`` (the labels)."""
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    nb = prob.start.shape[0]
    levels = _escalation_levels(config, k_max)
    say(f"planning {nb} swarm(s), level 0 ({levels[0][0]})")
    out = _plan_arrays(prob, method, config, k_max, progress=progress)
    say(_progress_line(out, t0))
    level = np.zeros(nb, np.int32)
    limit = config.time_limit
    if method != "gradient":
        return dict(out, level=level, levels=[levels[0][0]])
    out, lifted = _with_planar(out, prob, config, k_max, progress)
    if limit is None:
        out = dict(out, **_level_labels(level, [levels[0][0]], lifted))
        return _with_baseline(out, prob, config, progress)
    for i, (label, cfg_i, k_i) in enumerate(levels[1:], start=1):
        feas = np.asarray(out["certificate"].feasible)
        # level 1 (a new seed, the same compiled solver) also re-plans the
        # certified swarms far above their lower bound; the shorter is kept
        far = (
            _far_above_bound(prob, out["certificate"], config.retry_ratio)
            if i == 1 else np.zeros_like(feas)
        )
        # the budget bounds solving, not compiling (a cold cache compiles
        # every new problem size once), per swarm: a batch's solves are
        # shared by its swarms. A positive budget always buys the uncertified
        # swarms the first level (level 0 is spent whatever the budget; in a
        # large batch or on a loaded machine its share alone can exceed it,
        # and a swarm's outcome would then depend on its batch); the retries
        # of certified swarms and the levels above wait for budget left
        spent = out["timing"]["solve"] / nb >= limit
        if spent:
            far = np.zeros_like(feas)
        todo = np.flatnonzero(~feas | far)
        if todo.size == 0 or limit <= 0 or (spent and i > 1):
            break
        parts = [f"{int((~feas).sum())} uncertified swarm(s)"] if (~feas).any() else []
        if far.any():
            parts.append(
                f"{int(far.sum())} certified swarm(s) over {config.retry_ratio:g}x "
                "their Dubins bound (the shorter certified plan is kept)"
            )
        say(f"level {i} ({label}): re-planning {' and '.join(parts)}")
        # a small batch is padded back to level 0's size (repeating a failing
        # swarm): the level then reuses level 0's compiled solver and
        # certificate wherever its settings are data (level 1), where a new
        # batch size would trace and compile them again; larger batches go to
        # a capacity bucket
        size = nb if nb <= 8 else min(nb, bucket_capacity(todo.size))
        rows = np.concatenate([todo, np.full(size - todo.size, todo[0])])
        sub = jax.tree_util.tree_map(
            lambda x, rows=rows: jnp.asarray(np.asarray(x)[rows]), prob
        )
        new = _plan_arrays(sub, method, cfg_i, k_i, progress=progress)
        new = _first_rows(new, todo.size)
        say(_progress_line(new, t0))
        k = max(out["segment_mask"].shape[-1], new["segment_mask"].shape[-1])
        out, new = _padded_segments(out, k), _padded_segments(new, k)
        before = np.asarray(out["certificate"].feasible).copy()
        length = np.asarray(out["certificate"].length).copy()
        cfg_r = _certificate_config(config, prob.start.dtype)
        out = _merged(out, new, todo, prob, cfg_r, None, prefer_shorter=far.any())
        cert = out["certificate"]
        changed = (np.asarray(cert.feasible) != before) | (
            far & np.any(np.asarray(cert.length) != length, axis=-1)
        )
        level[todo[changed[todo]]] = i
        out["iterations"] += new["iterations"]
        for key in out["timing"]:
            out["timing"][key] += new["timing"][key]
    out = dict(out, **_level_labels(level, [lv[0] for lv in levels], lifted))
    return _with_baseline(out, prob, config, progress)


def _level_labels(level, labels, lifted) -> dict:
    """``level`` and ``levels`` with the swarms whose kept plan is still the
    planar lift of level 0 labelled :data:`PLANAR_LABEL`."""
    keep = lifted & (level == 0)
    if not keep.any():
        return dict(level=level, levels=labels)
    level = np.where(keep, len(labels), level).astype(np.int32)
    return dict(level=level, levels=[*labels, PLANAR_LABEL])


#: ``levels`` label of a swarm whose kept plan is the thesis construction.
BASELINE_LABEL = "thesis construction (certified, lower objective)"

#: ``levels`` label of a 3D swarm whose kept plan was planned in its plane.
PLANAR_LABEL = "planned in its horizontal plane (certified, lower objective)"


def _with_planar(out: dict, prob, config: PlanConfig, k_max: int, progress=None):
    """3D swarms at one altitude (:mod:`._planar`): also plan them as planar
    swarms (one level-0 solve of the planar solver), lift the plans exactly
    and keep a lift where the 3D certificate passes it and its solver
    objective is lower, or the 3D plan is not certified. Returns ``(out,
    lifted)`` with ``lifted`` ``(N,)`` bool, the swarms whose plan is the lift."""
    from ._planar import coplanar_rows, lift_curves, planar_problem

    nb = prob.start.shape[0]
    lifted = np.zeros(nb, bool)
    rows, z0 = coplanar_rows(prob)
    if rows.size == 0:
        return out, lifted
    say = progress or (lambda msg: None)
    say(f"  planar candidate for {rows.size} swarm(s) at one altitude")
    # padded back to the batch size (repeating a swarm): the certificate's
    # compiled program is the 3D solve's
    size = nb if nb <= 8 else min(nb, bucket_capacity(rows.size))
    idx = np.concatenate([rows, np.full(size - rows.size, rows[0])])
    zz = np.concatenate([z0, np.full(size - rows.size, z0[0])])
    flat = _plan_arrays(planar_problem(prob, idx, zz), "gradient", config, k_max,
                        progress=progress)
    cp, pre = lift_curves(flat["curves"].control_points, flat["curves"].preimage, zz)
    sub = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)[idx]), prob)
    segm = np.asarray(flat["segment_mask"])
    cert, dt, run = _certify_batch(
        cp, pre, segm, sub, _certificate_config(config, prob.start.dtype)
    )
    from .. import PHQuintic

    n = rows.size
    new = dict(
        curves=PHQuintic(cp[:n], pre[:n]),
        segment_mask=segm[:n],
        certificate=jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], cert),
    )
    out, better = _kept_candidate(out, new, rows, prob, config)
    lifted[rows[better]] = True
    for key in out["timing"]:
        out["timing"][key] += flat["timing"][key]
    out["timing"]["compile"] += dt
    out["timing"]["solve"] += run
    return out, lifted


def _swarm_costs(out: dict, prob, rows, config: PlanConfig) -> np.ndarray:
    """The solver's objective ``Σ L/chord + energy_weight Σ E chord`` of the
    swarms ``rows`` of ``prob``, given ``out`` holding just those swarms."""
    from .. import PHQuintic, bending_energy

    cp = np.asarray(out["curves"].control_points)
    pre = np.asarray(out["curves"].preimage)
    segm = np.asarray(out["segment_mask"])
    energy = np.asarray(bending_energy(PHQuintic(jnp.asarray(cp), jnp.asarray(pre))))
    energy = np.sum(np.where(segm, energy, 0.0), -1)
    start, goal = np.asarray(prob.start)[rows], np.asarray(prob.goal)[rows]
    chord = np.maximum(np.linalg.norm(goal - start, axis=-1), 1e-9)
    length = np.asarray(out["certificate"].length)
    mask = np.asarray(prob.agent_mask)[rows]
    cost = length / chord + float(config.energy_weight) * energy * chord
    return np.sum(np.where(mask, cost, 0.0), -1)


def _kept_candidate(out: dict, new: dict, rows, prob, config: PlanConfig):
    """Swarms ``rows`` of ``out`` take the candidate plans ``new`` (one per
    row) where the candidate is certified and its solver objective is lower,
    or the plan in ``out`` is not certified. Returns ``(out, better)``."""
    k = max(out["segment_mask"].shape[-1], new["segment_mask"].shape[-1])
    out, new = _padded_segments(out, k), _padded_segments(new, k)
    c_old = _swarm_costs(_take_rows(out, rows), prob, rows, config)
    c_new = _swarm_costs(new, prob, rows, config)
    f_old = np.asarray(out["certificate"].feasible)[rows]
    f_new = np.asarray(new["certificate"].feasible)
    better = f_new & (~f_old | (c_new < c_old * (1 - 1e-9)))
    for f in ("control_points", "preimage"):
        getattr(out["curves"], f)[rows[better]] = getattr(new["curves"], f)[better]
    out["segment_mask"][rows[better]] = new["segment_mask"][better]
    for f in (fl.name for fl in dataclasses.fields(Certificate)):
        getattr(out["certificate"], f)[rows[better]] = getattr(
            new["certificate"], f)[better]
    return out, better


def _with_baseline(out: dict, prob, config: PlanConfig, progress=None) -> dict:
    """Equal-arrival swarms of a gradient plan: also build the thesis' own
    construction (:mod:`._thesis`, one PH quintic per vehicle, lengths matched
    by its iteration) and keep it where the certificate passes it and its
    solver objective (length over chord plus the energy term, the gradient
    solve's own) is lower, or the gradient plan is not certified. The
    gradient solve's local optimum can lose to it (thesis-3d: 88.32 m against
    84.36 m); as one more candidate it costs one batched solve and
    certificate (``PlanConfig.baseline_candidate`` False: skipped)."""
    if not config.baseline_candidate:
        return out
    eq = np.asarray(prob.equal_length) & (np.asarray(prob.agent_mask).sum(-1) > 1)
    rows = np.flatnonzero(eq)
    if rows.size == 0:
        return out
    say = progress or (lambda msg: None)
    say(f"  thesis construction as a candidate for {rows.size} equal-arrival swarm(s)")
    new = _take_rows(_plan_arrays(prob, "thesis", config, 1, progress=progress), rows)
    out, better = _kept_candidate(out, new, rows, prob, config)
    if better.any():
        level = np.array(out["level"])
        level[rows[better]] = len(out["levels"])
        out = dict(out, level=level, levels=[*out["levels"], BASELINE_LABEL])
    for key in out["timing"]:
        out["timing"][key] += new["timing"][key]
    return out


def _take_rows(out: dict, rows) -> dict:
    """``_plan_arrays``' result for the swarms ``rows`` (indices or a slice)."""
    cut = lambda x: x[rows]  # noqa: E731
    return dict(
        out,
        curves=jax.tree_util.tree_map(cut, out["curves"]),
        segment_mask=out["segment_mask"][rows],
        certificate=jax.tree_util.tree_map(cut, out["certificate"]),
    )


def _first_rows(out: dict, n: int) -> dict:
    """``_plan_arrays``' result for its first ``n`` swarms."""
    return _take_rows(out, slice(0, n))


def _progress_line(out: dict, t0: float) -> str:
    feas = np.asarray(out["certificate"].feasible)
    t = out["timing"]
    return (
        f"  {int(feas.sum())}/{feas.size} certified (compile {t['compile']:.1f} s, "
        f"solve {t['solve']:.1f} s; {time.perf_counter() - t0:.1f} s so far)"
    )


def _unpadded(curves, segm, cert, nb, iters, clock) -> dict:
    """The raw batched result with the sharding padding (rows >= nb) removed."""
    cut = lambda x: x[:nb]  # noqa: E731
    return dict(
        curves=jax.tree_util.tree_map(cut, curves),
        segment_mask=segm[:nb],
        certificate=jax.tree_util.tree_map(cut, cert),
        iterations=iters,
        timing=dict(clock),
    )


def plan_swarms(
    scenarios,
    *,
    method: str = "gradient",
    config: PlanConfig | None = None,
    names=None,
    progress=None,
) -> list[PlanResult]:
    """Plan many swarms in one jitted, vmapped (and device-sharded) call.

    Args:
        scenarios: a sequence of :class:`~phjax.planning.Scenario` (same
            dimension), or a batched :class:`SwarmProblem` (leading swarm axis;
            an unbatched one is treated as a batch of one).
        method: ``"gradient"`` (default) or ``"thesis"``.
        config: :class:`PlanConfig`; ``None`` for the defaults. Its
            ``max_segments=None`` takes the scenarios' ``options.max_segments``.
        names: vehicle names when passing a :class:`SwarmProblem` (one list for
            all swarms or one per swarm).
        progress: optional ``str -> None`` called with a line per stage and
            escalation level (the CLI prints them).

    Returns:
        One :class:`PlanResult` per swarm, in order. ``timing`` is the batch's
        (shared by all results). A swarm that fails certification is re-planned
        up the escalation ladder while ``config.time_limit`` allows;
        ``PlanResult.level`` says which level's plan was kept. In a swarm
        without equal arrival, vehicles that cannot meet are planned apart
        (independence detection, :mod:`phjax.planning._independence`): a
        vehicle's plan does not depend on unrelated vehicles; the certificate
        is the whole swarm's.

    Raises:
        ValueError: unknown method; TypeError: wrong input type.
    """
    config = PlanConfig() if config is None else config
    prob, names, scen_names, dim, segs, enclose = _as_problems(scenarios, names)
    # (options.enclosing_ball: Scenario.to_problem already replaced the boxes)
    k_max = config.max_segments or segs or 1
    from ._independence import plan_independent

    out = plan_independent(prob, method, config, k_max, progress)
    # on the host once: per-swarm indexing of device arrays would dispatch a
    # small program per field and shape
    arrays = jax.tree_util.tree_map(
        np.asarray, (out["curves"], out["segment_mask"], out["certificate"])
    )
    eq_flags = np.asarray(prob.equal_length)
    return [
        _result_from_arrays(
            b,
            arrays,
            eq_flags,
            names[b],
            scen_names[b],
            dim,
            method,
            out["iterations"],
            out["timing"],
            level=(int(out["level"][b]), out["levels"][int(out["level"][b])]),
        )
        for b in range(len(names))
    ]


def plan_swarm(
    scenario,
    *,
    method: str = "gradient",
    config: PlanConfig | None = None,
    names=None,
    progress=None,
) -> PlanResult:
    """Plan one swarm: :func:`plan_swarms` on a batch of one.

    Args:
        scenario: a :class:`~phjax.planning.Scenario`, or an unbatched
            :class:`SwarmProblem` (then ``names`` optionally names the vehicles).
        method: ``"gradient"`` or ``"thesis"``.
        config: :class:`PlanConfig` or None.

    Returns:
        :class:`PlanResult`; ``feasible`` False (with ``violations``) when some
        constraint could not be certified.
    """
    if isinstance(scenario, SwarmProblem):
        if scenario.start.ndim != 2:
            raise ValueError(
                "`scenario` must be one unbatched SwarmProblem (start (A, dim)), got "
                f"start shape {tuple(scenario.start.shape)}; use plan_swarms"
            )
        return plan_swarms(
            scenario, method=method, config=config, names=names, progress=progress
        )[0]
    return plan_swarms([scenario], method=method, config=config, progress=progress)[0]
