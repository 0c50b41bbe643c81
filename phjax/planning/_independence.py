"""Independence detection: vehicles that cannot meet are planned apart.

Without equal arrival, a swarm's vehicles are coupled only through separation.
Planning all of them as one joint problem makes a vehicle's plan depend on
vehicles it never meets (the shared restart ranking and solve, and a capacity
bucket of the whole crowd whose pair terms grow quadratically). Instead, as in
independence detection for multi-agent path finding:

1. The vehicles start in groups: the connected components of the graph that
   joins two vehicles whose *reach boxes* overlap (the box of start and goal
   grown by a turning diameter ``2 / κmax`` and the safety radius): vehicles
   likely to meet are planned together from the start.
2. Each group is planned as a swarm of its own (the groups of one capacity
   bucket in one batched call, each with the escalation ladder).
3. The assembled swarm is certified as a whole. Groups with a pair of vehicles
   whose separation is not certified are merged and re-planned together, until
   no two groups conflict (at worst the whole swarm: the joint solve).

The reported certificate is always the whole swarm's, so a plan found this way
is certified exactly as a joint one.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import bucket_capacity
from ._problem import SwarmProblem

__all__ = ["plan_independent"]

_AGENT_PAD = {  # stack_problems' padding agent: a unit segment along +x
    "start": "zero",
    "goal": "ex",
    "start_direction": "ex",
    "goal_direction": "ex",
    "max_curvature": 1.0,
    "max_torsion": 1.0,
    "safety_radius": 1.0,
    "speed": 1.0,
}


def initial_groups(prob: SwarmProblem, b: int) -> list[np.ndarray]:
    """Swarm ``b``'s active vehicles grouped by overlapping reach boxes (each
    group's indices ascending; groups ordered by their first vehicle)."""
    idx = np.flatnonzero(np.asarray(prob.agent_mask[b]))
    p0, p1 = np.asarray(prob.start[b])[idx], np.asarray(prob.goal[b])[idx]
    grow = 2.0 / np.asarray(prob.max_curvature[b])[idx]
    grow = grow + np.asarray(prob.safety_radius[b])[idx]
    lo = np.minimum(p0, p1) - grow[:, None]
    hi = np.maximum(p0, p1) + grow[:, None]
    touch = np.all((lo[:, None] <= hi[None, :]) & (lo[None, :] <= hi[:, None]), -1)
    return _components(touch, idx)


def _components(adjacent: np.ndarray, idx: np.ndarray) -> list[np.ndarray]:
    """Connected components of a symmetric boolean adjacency (labels ``idx``)."""
    n = adjacent.shape[0]
    label = np.arange(n)
    while True:  # label propagation: at most n sweeps of an (n, n) min
        new = np.min(np.where(adjacent | np.eye(n, dtype=bool), label[None], n), 1)
        if np.array_equal(new, label):
            break
        label = new
    return [idx[label == r] for r in np.unique(label)]


def _gather(prob: SwarmProblem, items, cap: int) -> SwarmProblem:
    """The groups ``items`` (``(swarm, vehicle indices)`` each) as a batched
    problem of agent capacity ``cap`` (padding agents masked off)."""
    arr = jax.tree_util.tree_map(np.asarray, prob)
    rows = np.asarray([b for b, _ in items])
    take = np.zeros((len(items), cap), dtype=int)
    mask = np.zeros((len(items), cap), dtype=bool)
    for r, (_, ix) in enumerate(items):
        take[r, : len(ix)], mask[r, : len(ix)] = ix, True
    dim = prob.dim
    fields = {}
    for name, pad in _AGENT_PAD.items():
        x = getattr(arr, name)[rows[:, None], take]
        if isinstance(pad, str):
            pad = np.zeros(dim) if pad == "zero" else np.eye(dim)[0]
        elif name == "max_torsion" and dim == 2:
            pad = np.inf
        m = mask.reshape(mask.shape + (1,) * (x.ndim - 2))
        fields[name] = np.where(m, x, np.asarray(pad, x.dtype))
    fields["agent_mask"] = mask
    for f in dataclasses.fields(SwarmProblem):
        if f.name not in fields:
            fields[f.name] = getattr(arr, f.name)[rows]
    return jax.tree_util.tree_map(jnp.asarray, SwarmProblem(**fields))


def _straight(prob: SwarmProblem, shape):
    """Placeholder curves for padding agents ``(*shape)``: a unit segment along
    +x (``u = 1``: hodograph ``(1, 0[, 0])``)."""
    from .. import PHQuintic

    dim = prob.dim
    dt = np.asarray(prob.start).dtype
    cp = np.zeros(shape + (6, dim), dt)
    cp[..., 0] = np.linspace(0.0, 1.0, 6)
    pre = np.zeros(shape + (3, 2 if dim == 2 else 4), dt)
    pre[..., 0] = 1.0
    return PHQuintic(cp, pre)


def plan_independent(prob, method, config, k_max: int, progress=None) -> dict:
    """Plan a batch of swarms by independence detection (module docstring).

    Swarms demanding equal arrival, single vehicles and every swarm of the
    thesis method are planned whole; when the batch holds no other swarm, it
    goes to :func:`~phjax.planning._swarm._plan_escalating` unchanged. A group
    of several vehicles is finally compared with its vehicles planned alone
    (:func:`_prefer_singletons`).

    Returns:
        ``_plan_escalating``'s dict (curves, segment_mask, certificate,
        iterations, timing, level, levels) for the whole batch.
    """
    from .. import PHQuintic
    from ._swarm import (
        BASELINE_LABEL,
        PLANAR_LABEL,
        _certificate_config,
        _certify_batch,
        _escalation_levels,
        _padded_segments,
        _plan_escalating,
    )

    say = progress or (lambda msg: None)
    agent = np.asarray(prob.agent_mask)
    nb = agent.shape[0]
    groups = [[np.flatnonzero(agent[b])] for b in range(nb)]
    free = np.zeros(nb, bool)
    if method == "gradient":
        free = ~np.asarray(prob.equal_length) & (agent.sum(1) > 1)
        for b in np.flatnonzero(free):
            groups[b] = initial_groups(prob, b)
    if not free.any():
        return _plan_escalating(prob, method, config, k_max, progress)
    split = np.asarray([len(g) > 1 for g in groups])
    if split.any():
        n_groups = sum(len(groups[b]) for b in np.flatnonzero(split))
        say(
            f"{int(agent[split].sum())} vehicle(s) of {int(split.sum())} swarm(s)"
            f" without equal arrival: {n_groups} independent group(s), each"
            " planned alone"
        )
    spent = {"compile": 0.0, "solve": 0.0}
    iterations = 0
    plans = {}  # (swarm, vehicle tuple) -> (its call's dict, its row, its level)

    def plan(items):
        nonlocal iterations
        by_cap = {}
        for it in items:
            by_cap.setdefault(bucket_capacity(len(it[1])), []).append(it)
        for cap, its in sorted(by_cap.items()):
            cfg = config
            if config.time_limit is not None:  # per swarm, as in _plan_escalating
                left = float(config.time_limit) - spent["solve"] / nb
                cfg = dataclasses.replace(config, time_limit=max(left, 0.0))
            out = _plan_escalating(
                _gather(prob, its, cap), method, cfg, k_max, progress
            )
            iterations += out["iterations"]
            for key in spent:
                spent[key] += out["timing"][key]
            for r, (b, ix) in enumerate(its):
                # the label, not the index: each call numbers its own levels
                # (the thesis construction comes after the ladder it climbed)
                label = out["levels"][int(out["level"][r])]
                plans[(b, tuple(ix))] = (out, r, label)

    def assemble(groups=groups):
        """Every swarm from its groups' plans, at the batch's agent capacity
        and one segment capacity."""
        k = max(o[0]["segment_mask"].shape[-1] for o in plans.values())
        pad = _straight(prob, agent.shape + (k,))
        cp, pre = np.array(pad.control_points), np.array(pad.preimage)
        segm = np.zeros(agent.shape + (k,), dtype=bool)
        padded = {}  # each call's output padded to k once, not once per group
        for b in range(nb):
            for g in groups[b]:
                out, row, _ = plans[(b, tuple(g))]
                if id(out) not in padded:
                    padded[id(out)] = _padded_segments(out, k)
                out = padded[id(out)]
                n = len(g)
                cp[b, g] = np.asarray(out["curves"].control_points[row, :n])
                pre[b, g] = np.asarray(out["curves"].preimage[row, :n])
                segm[b, g] = np.asarray(out["segment_mask"][row, :n])
        return cp, pre, segm

    plan([(b, g) for b in range(nb) for g in groups[b]])
    cfg_r = _certificate_config(config, prob.start.dtype)
    while True:
        # every swarm certified whole
        cp, pre, segm = assemble()
        cert, t_compile, t_run = _certify_batch(cp, pre, segm, prob, cfg_r)
        spent["compile"] += t_compile
        spent["solve"] += t_run
        merged = []
        for b in range(nb):
            if len(groups[b]) == 1:
                continue
            label = np.full(agent.shape[1], -1)
            for j, g in enumerate(groups[b]):
                label[g] = j
            bad = ~(cert.pair_margin[b] >= 0) & (label[:, None] != label[None, :])
            bad &= (label[:, None] >= 0) & (label[None, :] >= 0)
            if not bad.any():
                continue
            adj = np.zeros((len(groups[b]),) * 2, dtype=bool)
            i, j = np.nonzero(bad)
            adj[label[i], label[j]] = True
            comps = _components(adj | adj.T, np.arange(len(groups[b])))
            new = [np.sort(np.concatenate([groups[b][j] for j in c])) for c in comps]
            merged += [(b, g) for g, c in zip(new, comps, strict=True) if len(c) > 1]
            groups[b] = sorted(new, key=lambda g: g[0])
        if not merged:
            break
        say(
            f"separation conflicts between groups: {len(merged)} merged group(s)"
            " planned together"
        )
        plan(merged)
    cp, pre, segm, cert = _prefer_singletons(
        prob, groups, plans, plan, assemble, (cp, pre, segm, cert),
        lambda *a: _certify_batch(*a, prob, cfg_r), spent, say,
    )
    # one numbering for the batch: the ladder, then the thesis construction
    levels = [lv[0] for lv in _escalation_levels(config, k_max)]
    used = {plans[(b, tuple(g))][2] for b in range(nb) for g in groups[b]}
    # a 3D group kept in its plane at level 0, then the thesis construction
    levels += [lab for lab in (PLANAR_LABEL, BASELINE_LABEL) if lab in used]
    index = {label: i for i, label in enumerate(levels)}
    level = [max(index[plans[(b, tuple(g))][2]] for g in groups[b]) for b in range(nb)]
    return dict(
        curves=PHQuintic(cp, pre),
        segment_mask=segm,
        certificate=cert,
        iterations=iterations,
        timing=spent,
        level=np.asarray(level, np.int32),
        levels=levels,
    )


def _prefer_singletons(prob, groups, plans, plan, assemble, current, certify,
                       spent, say):
    """A group planned jointly because its reach boxes overlap can come out far
    worse than its vehicles planned alone when their paths never meet (three
    parallel 3D vehicles 15 m apart: 161, 187 and 163 m jointly against 150.2,
    150.0 and 151.1 m alone). Plan every vehicle of a multi-vehicle group
    whose pairs all stay at least twice their required distance apart (the
    separation constraints are idle, so the joint problem is the singletons'
    problem) alone, and keep the singletons of each group that are shorter in
    total and certified with every other vehicle; the swarm is certified
    again as a whole, and the joint plans stay unless that passes.

    Mutates ``groups`` (a kept group becomes its singletons). Returns ``(cp,
    pre, segm, cert)`` of the batch.
    """
    from ._swarm import _vehicle_ok

    cert0 = current[3]
    rs = np.asarray(prob.safety_radius)

    def apart(b, g):  # no pair of the group comes within twice its distance
        m = np.asarray(cert0.pair_margin[b])[np.ix_(g, g)]
        need = rs[b, g][:, None] + rs[b, g][None, :]
        return bool(np.all((m >= need) | np.eye(len(g), dtype=bool)))

    # only groups whose separation never binds: elsewhere the vehicles do
    # interact and their singletons would collide (a crossing crowd)
    tied = np.asarray(prob.equal_length)  # equal arrival couples every vehicle
    multi = [(b, g) for b, gs in enumerate(groups) for g in gs
             if len(g) > 1 and not tied[b] and apart(b, g)]
    if not multi:
        return current
    todo = [(b, np.array([i])) for b, g in multi for i in g if (b, (i,)) not in plans]
    say(f"{len(multi)} joint group(s): their vehicles planned alone for comparison")
    if todo:
        plan(todo)
    def split(chosen):  # the chosen groups as their singletons, the rest as is
        return [
            sorted([x for g in gs for x in (
                [np.array([i]) for i in g] if (b, tuple(g)) in chosen else [g])],
                key=lambda g: g[0])
            for b, gs in enumerate(groups)
        ]

    def certified(gs):
        cp, pre, segm = assemble(gs)
        cert, t_compile, t_run = certify(cp, pre, segm)
        spent["compile"] += t_compile
        spent["solve"] += t_run
        return cp, pre, segm, cert

    cert2 = certified(split({(b, tuple(g)) for b, g in multi}))[3]
    n = np.asarray(prob.agent_mask).shape[1]
    keep = {}
    for b, g in multi:
        ok = _vehicle_ok(cert2, b, n)[g].all()
        others = np.flatnonzero(np.asarray(prob.agent_mask[b]))
        ok &= bool(np.all(np.asarray(cert2.pair_margin[b])[np.ix_(g, others)]
                          [others[None, :] != g[:, None]] >= 0))
        shorter = (np.sum(np.asarray(cert2.length[b])[g])
                   <= np.sum(np.asarray(cert0.length[b])[g]))
        if ok and shorter:
            keep[(b, tuple(g))] = g
    if not keep:
        return current
    new = split(keep)  # only the groups kept become singletons
    out = certified(new)
    for b in {b for b, _ in keep}:  # a kept group's singletons beside a joint
        # group that was not kept were not certified together above
        if not bool(np.asarray(out[3].feasible[b])) and bool(
                np.asarray(cert0.feasible[b])):
            return current
    say(f"{len(keep)} joint group(s) replaced by their vehicles planned alone "
        "(shorter, certified)")
    groups[:] = new
    return out
