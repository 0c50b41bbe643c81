"""``run_mission``: the thesis' integrated mission (fig 1.2) from one scenario.

Stages (each reuses the public machinery of its chapter):

1. **plan** offline (:func:`phjax.plan_swarms`): start poses at base B to goal
   poses at T around the known obstacles, certified; vehicles in one altitude
   band (:func:`altitude_bands`) are one swarm kept apart in the plane, bands
   are independent swarms (vertically separated), all in one batched call;
2. **fly and avoid** (:func:`phjax.simulate_flight`): cameras see the pop-up
   obstacles, the swarm locates them and replans the vehicles in conflict (G²
   joins);
3. **track** (:func:`phjax.track_target`): at ``mission.track_at_s`` the
   ``mission.trackers`` UAVs nearest the target leave their paths where they
   are (position, heading and curvature: G²) and chase it cooperatively for
   ``tracking.duration_s``, at their constant altitudes;
4. **resume**: each tracker replans from its final pose (G²) to its goal around
   every known and located obstacle (:func:`phjax.replan_avoidance`), then
   flies the legs with the cameras on through every pop-up (stage 2 on the
   resumed legs: a located pop-up's estimate grows on closer views, an
   unknown one is met as on the outbound legs);
5. **certify** the whole flown paths independently of the stages' own checks
   (:mod:`._certify`).

The flown path of each vehicle is one planar PH-quintic chain at constant
airspeed from t = 0 (stage pieces concatenated), flown at its altitude.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..planning._scenario import Scenario, ScenarioError
from ._config import MissionConfig, parse_mission

__all__ = ["MissionResult", "run_mission"]


@dataclasses.dataclass(frozen=True)
class MissionResult:
    """Outcome of :func:`run_mission` (host-side values).

    Attributes:
        scenario: the mission :class:`~phjax.Scenario`; config: its
            :class:`MissionConfig`.
        plans: the offline :class:`~phjax.PlanResult` of each altitude band;
        groups: the bands' vehicle indices (:func:`altitude_bands`).
        flight: the :class:`~phjax.avoidance.FlightResult` of stage 2.
        tracking: the :class:`~phjax.TrackingResult` (None without a target).
        trackers: indices of the tracking vehicles.
        resume: the :class:`~phjax.avoidance.ReplanResult` of each tracker's
            return leg; resume_flight: stage 2 on those legs (or None).
        paths: per vehicle, the whole flown planar chain (:class:`~phjax.PHQuintic`
            of batch ``(n_i,)``); phases: per vehicle ``[(label, t0, t1), ...]``.
        events: time-ordered events (planner, detections, replans, tracking,
            resume, arrival).
        certificate: :func:`._certify.certify_mission` output (margins, metrics).
        feasible: every constraint certified on the flown paths and every stage
            feasible.
        stage_times: wall time of each stage [s].
        failures: why ``feasible`` is False, one line per failing stage or
            margin (empty when feasible).
    """

    scenario: Scenario
    config: MissionConfig
    plans: tuple
    groups: tuple
    flight: object
    tracking: object
    trackers: tuple
    resume: tuple
    resume_flight: object
    paths: tuple
    phases: tuple
    events: tuple
    certificate: dict
    feasible: bool
    stage_times: dict
    failures: tuple = ()


def _stack(segs):
    from .. import PHQuintic

    return PHQuintic(jnp.stack([s.control_points for s in segs]),
                     jnp.stack([s.preimage for s in segs]))


def _segments(curves, mask=None):
    """The active segments of a batched curve as a list."""
    n = curves.control_points.shape[0]
    idx = range(n) if mask is None else np.flatnonzero(np.asarray(mask))
    return [jax.tree_util.tree_map(lambda a, k=k: a[k], curves) for k in idx]


def _planar_pieces(control_points):
    """Planar PH quintics from (level) control points ``(n, 6, 2|3)``."""
    from .. import PHQuintic
    from ..export._preimage import preimage_from_control_points

    cp = np.asarray(control_points, float)[..., :2]
    pre = preimage_from_control_points(cp)
    return _segments(PHQuintic(jnp.asarray(cp), jnp.asarray(pre)))


def _tracking_scenario(scenario, cfg: MissionConfig, idx, poses) -> Scenario:
    """The 3D tracking scenario of vehicles ``idx`` at planar ``poses`` (x, y, ψ)."""
    d = scenario.to_dict()
    d["name"] = f"{scenario.name}-tracking"
    d["dimension"] = 3
    d["defaults"] = {}
    d["obstacles"] = []
    d["options"] = {}
    for key in ("popups", "mission"):
        d.pop(key, None)
    vehicles = []
    for i, (x, y, psi) in zip(idx, poses, strict=True):
        v = scenario.vehicles[i]
        alt = cfg.altitudes[i]
        c, s = math.cos(psi), math.sin(psi)
        vehicles.append({
            "name": v.name,
            "start": {"position": [x, y, alt], "direction": [c, s, 0.0]},
            "goal": {"position": [x + 50.0 * c, y + 50.0 * s, alt],
                     "direction": [c, s, 0.0]},
            "max_curvature": v.max_curvature,
            "max_torsion": v.max_curvature,  # level paths have none
            "safety_radius": v.safety_radius, "speed": v.speed,
        })
    d["vehicles"] = vehicles
    return Scenario.from_dict(d, source=scenario.name)


def _validate(scenario: Scenario, cfg: MissionConfig):
    """Eager checks that need the tracking section as a whole (before any solve)."""
    if cfg.track_at_s is None:
        return
    from ..tracking._config import parse_tracking

    poses = [(v.start.position[0], v.start.position[1],
              math.atan2(v.start.direction[1], v.start.direction[0]))
             for v in scenario.vehicles[: cfg.trackers]]
    try:
        parse_tracking(_tracking_scenario(scenario, cfg, range(cfg.trackers), poses))
    except ScenarioError as e:
        # report against the mission file, not the derived scenario
        raise ScenarioError(scenario.name, "", str(e).split(": ", 1)[-1]) from None


def _end_state(seg):
    """Position, unit tangent, signed curvature and heading at a segment's end."""
    from .. import curvature, evaluate

    t1 = jnp.ones((1,), seg.dtype)
    p = np.asarray(evaluate(seg, t1))[0]
    d = np.asarray(evaluate(seg, t1, derivative=1))[0]
    k = float(np.asarray(curvature(seg, t1))[0])
    u = d / np.linalg.norm(d)
    return p, u, k, math.atan2(u[1], u[0])


def run_mission(scenario: Scenario | str | None = None, *, plan_config=None,
                progress=None, seed: int = 0) -> MissionResult:
    """Fly the integrated mission of a scenario (module doc): plan, avoid pop-ups,
    track the target, resume to the goals, certify.

    Args:
        scenario: a mission :class:`~phjax.Scenario`, a built-in name or a file
            (None: the built-in ``"mission"``, thesis fig 1.2).
        plan_config: the offline planner's :class:`~phjax.PlanConfig`
            (None: its defaults).
        progress: ``callable(str)`` for stage messages (None: silent).
        seed: seed of the pop-up measurement noise.

    Returns:
        :class:`MissionResult`.

    Raises:
        ScenarioError: an invalid scenario (one line naming the field), before
            anything is solved.
    """
    from ..avoidance import simulate_flight
    from ..avoidance._simulate import _Chain
    from ..planning._scenario import load_scenario

    if scenario is None or isinstance(scenario, str):
        scenario = load_scenario(scenario or "mission")
    cfg = parse_mission(scenario)
    _validate(scenario, cfg)
    say = progress or (lambda msg: None)
    times = {}
    n = scenario.num_vehicles
    veh = scenario.vehicles
    events = []

    t0 = time.perf_counter()
    groups = altitude_bands(scenario, cfg)
    say(f"plan: offline paths around the known obstacles ({len(groups)} altitude "
        f"band(s): {'; '.join(', '.join(veh[i].name for i in g) for g in groups)})")
    plans = _plan(scenario, groups, plan_config, progress)
    times["plan"] = time.perf_counter() - t0
    plan_ok = all(p.feasible for p in plans)
    events.append({"time_s": 0.0, "vehicle": None, "kind": "planned",
                   "feasible": bool(plan_ok)})

    t0 = time.perf_counter()
    say("fly: cameras on, pop-up obstacles detected and avoided")
    flight = simulate_flight(scenario, method=cfg.avoid_method,
                             initial=_initial(plans, groups, n), seed=seed,
                             altitudes=cfg.altitudes, speed_range=None)
    times["avoid"] = time.perf_counter() - t0

    flown = [_segments(f) for f in flight.flown]
    chains = [_Chain(_stack(s), np.ones(len(s), bool), 0.0, v.speed)
              for s, v in zip(flown, veh, strict=True)]
    arrival = np.array([c.length / c.speed for c in chains])
    phases = [[("planned", 0.0, float(arrival[i]))] for i in range(n)]
    trackers: tuple = ()
    tracking = None
    resume = ()
    resume_flight = None
    keep = {i: math.inf for i in range(n)}  # flight events kept up to this time
    if cfg.track_at_s is not None:
        th = cfg.track_at_s
        tgt = scenario.sections["target"]
        tstart = np.asarray(tgt.get("start", [0.0, 0.0]), float)
        if "waypoints" in tgt:
            tstart = np.asarray(tgt["waypoints"][0], float)
        flying = [i for i in range(n) if arrival[i] > th]
        if len(flying) < cfg.trackers:
            raise ScenarioError(
                scenario.name, "mission.track_at_s",
                f"{th:g} s: only {len(flying)} vehicle(s) still flying then (arrivals "
                f"{', '.join(f'{a:.1f}' for a in arrival)} s), {cfg.trackers} needed")
        states = {i: chains[i].state(th) for i in flying}
        dist = {i: float(np.linalg.norm(states[i][0] - tstart)) for i in flying}
        trackers = tuple(sorted(sorted(flying, key=dist.get)[: cfg.trackers]))
        poses = [(float(states[i][0][0]), float(states[i][0][1]),
                  math.atan2(states[i][1][1], states[i][1][0])) for i in trackers]
        kap0 = np.array([float(states[i][2][0]) for i in trackers])

        t0 = time.perf_counter()
        say(f"track: {', '.join(veh[i].name for i in trackers)} chase the target "
            f"from t = {th:g} s")
        from ..tracking import track_target

        sub = _tracking_scenario(scenario, cfg, trackers, poses)
        # the chase keeps clear of the known obstacles and of the pop-ups
        # located by then (their last estimated boxes)
        from ..planning import Obstacle

        seen = {}
        for e in flight.events:
            if e["kind"] == "detected" and e["time_s"] <= th:
                seen[e["obstacle"]] = (e["lo"], e["hi"])
        footprints = list(scenario.obstacles) + [
            Obstacle("box", min=tuple(lo), max=tuple(hi)) for lo, hi in seen.values()]
        # the others are pop-ups to the chase too: kept clear of once its
        # cameras see them
        from ..avoidance import Popup
        from ..avoidance._simulate import parse_popups

        pops = parse_popups(scenario.sections.get("popups"), 2, source=scenario.name)
        unseen = [k for k in range(len(pops)) if k not in seen]
        # and those the other vehicles locate during the chase are shared
        # with the trackers from then on (the trackers' own later flight
        # events did not happen: they left those paths)
        others = {veh[i].name for i in range(n) if i not in trackers}
        later = {}
        for e in flight.events:
            if (e["kind"] == "detected" and e["time_s"] > th and e["vehicle"] in others
                    and e["obstacle"] in unseen and e["obstacle"] not in later):
                later[e["obstacle"]] = e["time_s"] - th
        tracking = track_target(
            sub, method=cfg.track_method, runs=1, start_curvature=kap0,
            footprints=footprints,
            popups=[Popup(pops[k].obstacle, max(0.0, pops[k].appears_at_s - th))
                    for k in unseen],
            located=[Popup(pops[k].obstacle, t) for k, t in later.items()])
        times["track"] = time.perf_counter() - t0
        chase_seen = [_chase_detection(e, unseen[e["popup"]], pops, th)
                      for e in tracking.popup_detections
                      if e["popup"] < len(unseen)]
        from ..tracking._config import parse_tracking

        tcfg = parse_tracking(sub)
        dur = tcfg.num_steps * tcfg.interval_s  # the loop flies V dt per step
        t_res = th + dur
        for j, i in enumerate(trackers):
            before, _ = chains[i].cut(th)
            segs = tracking.vehicles[j]["segments"]
            pieces = _planar_pieces([s["control_points"] for s in segs])
            flown[i] = before + pieces
            keep[i] = th
            phases[i] = [("planned", 0.0, th), ("tracking", th, t_res)]
        events.append({"time_s": th, "vehicle": None, "kind": "tracking-started",
                       "trackers": [veh[i].name for i in trackers],
                       "target": tstart.tolist()})
        events.extend(chase_seen)
        events.append({"time_s": t_res, "vehicle": None, "kind": "tracking-ended",
                       "metrics": tracking.metrics})

        t0 = time.perf_counter()
        say("resume: trackers replan to their goals")
        resume, resume_flight, legs = _resume(
            scenario, cfg, _kept(flight, scenario, keep) + chase_seen, trackers,
            [flown[i][-1] for i in trackers], t_res, seed)
        times["resume"] = time.perf_counter() - t0
        for j, i in enumerate(trackers):
            flown[i] = flown[i] + legs[j]
            length = sum(float(x) for x in _lengths(legs[j]))
            phases[i].append(("resumed", t_res, t_res + length / veh[i].speed))
            events.append({"time_s": t_res, "vehicle": veh[i].name, "kind": "resumed",
                           "feasible": bool(resume[j].feasible),
                           "reason": resume[j].reason,
                           "length": float(resume[j].length)})
        if resume_flight is not None:
            for e in resume_flight.events:
                events.append(dict(e, time_s=t_res + e["time_s"]))

    # the trackers' own detections and clearances after the hand-over did not
    # happen (they were no longer on those paths): only the kept events count
    events.extend(_kept(flight, scenario, keep))
    paths = tuple(_stack(s) for s in flown)

    t0 = time.perf_counter()
    say("certify: curvature, G2 joins, clearance and separation on the flown paths")
    from ._certify import certify_mission

    cert = certify_mission(scenario, cfg, paths)
    times["certify"] = time.perf_counter() - t0
    for i, v in enumerate(veh):
        events.append({"time_s": float(cert["arrival_times"][i]), "vehicle": v.name,
                       "kind": "arrived"})
    # the replans that were flown (kept flight events, resumed legs' flight)
    flown_replans = [e for e in events if e["kind"] == "replanned"]
    stages_ok = bool(plan_ok) and all(e["feasible"] for e in flown_replans)
    if tracking is not None:
        stages_ok &= bool(tracking.metrics["feasible"])
        stages_ok &= bool(all(r.feasible for r in resume))
    feasible = bool(cert["feasible"] and stages_ok)
    failures = _failures(plans, groups, veh, flown_replans, tracking, trackers,
                         resume, cert)
    return MissionResult(
        scenario=scenario, config=cfg, plans=tuple(plans), groups=groups,
        flight=flight, tracking=tracking,
        trackers=trackers, resume=tuple(resume), resume_flight=resume_flight,
        paths=paths, phases=tuple(tuple(p) for p in phases),
        events=tuple(sorted(events, key=lambda e: e["time_s"])), certificate=cert,
        feasible=feasible, stage_times=times, failures=failures)


def _failures(plans, groups, veh, replans, tracking, trackers, resume, cert):
    """Why the mission is not feasible: one line per failing stage or margin."""
    out = []
    for k, (p, g) in enumerate(zip(plans, groups, strict=True)):
        if not p.feasible:
            names = ", ".join(veh[i].name for i in g)
            out.append(f"offline plan of band {k} ({names}) not certified: "
                       + "; ".join(p.violations))
    for e in replans:
        if not e["feasible"]:
            out.append(f"replan of {e['vehicle']} at {e['time_s']:.1f} s not "
                       f"certified: {e.get('reason') or 'see its margins'}")
    if tracking is not None and not tracking.metrics["feasible"]:
        out.append("tracking paths not certified")
    for j, r in zip(trackers, resume, strict=False):
        if not r.feasible:
            out.append(f"resumed leg of {veh[j].name} not certified: {r.reason}")
    for name, m in cert["margins"].items():
        if m is not None and m < 0:
            out.append(f"flown paths: {name} margin {m:.4g} < 0")
    return tuple(out)


def _chase_detection(e, k, pops, th):
    """The mission's ``detected`` event of pop-up ``k`` first seen by the chase
    (tracking detection ``e``, times from the hand-over ``th``): its footprint's
    bounding box, which the chase kept clear of from then on."""
    ob = pops[k].obstacle
    if ob.is_ball:
        lo = np.asarray(ob.center[:2]) - ob.radius
        hi = np.asarray(ob.center[:2]) + ob.radius
    else:
        lo, hi = np.asarray(ob.min[:2]), np.asarray(ob.max[:2])
    return {"time_s": th + e["time_s"], "vehicle": e["vehicle"], "kind": "detected",
            "obstacle": k, "clearance": None, "center": (0.5 * (lo + hi)).tolist(),
            "radius": float(0.5 * np.linalg.norm(hi - lo)), "lo": lo.tolist(),
            "hi": hi.tolist(), "covariance": None, "cooperative": False,
            "position": e["position"][:2], "stage": "tracking"}


def _kept(flight, scenario, keep):
    out = []
    for e in flight.events:
        i = scenario.vehicle_names.index(e["vehicle"]) if e.get("vehicle") else None
        if i is not None and math.isfinite(keep[i]) and (
                e["time_s"] > keep[i] or e["kind"] == "cleared"):
            continue
        out.append(dict(e))
    return out


def altitude_bands(scenario, cfg: MissionConfig) -> tuple:
    """Vehicles that must keep apart in the plane: connected groups of vehicles
    whose altitudes differ by less than the sum of their safety radii (two
    vehicles further apart vertically cannot collide at constant altitudes)."""
    veh = scenario.vehicles
    n = len(veh)
    label = list(range(n))

    def root(i):
        while label[i] != i:
            i = label[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if abs(cfg.altitudes[i] - cfg.altitudes[j]) < (
                    veh[i].safety_radius + veh[j].safety_radius):
                label[root(j)] = root(i)
    groups = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    return tuple(tuple(g) for g in groups.values())


def _plan(scenario, groups, plan_config, progress):
    """Plan every altitude band as its own swarm, all in one batched call."""
    from .. import plan_swarm, plan_swarms

    if len(groups) == 1:
        return [plan_swarm(scenario, config=plan_config, progress=progress)]
    d = scenario.to_dict()
    subs = []
    for k, g in enumerate(groups):
        dk = dict(d, name=f"{scenario.name}-band{k}",
                  vehicles=[d["vehicles"][i] for i in g])
        subs.append(Scenario.from_dict(dk, source=scenario.name))
    return plan_swarms(subs, config=plan_config, progress=progress)


def _initial(plans, groups, n):
    """The bands' plans as one ``(curves (n, K), segment_mask (n, K))``."""
    from .. import PHQuintic
    from ._certify import _pad

    K = max(int(p.segment_mask.shape[1]) for p in plans)
    cp, pre, mask = [None] * n, [None] * n, [None] * n
    for p, g in zip(plans, groups, strict=True):
        c = np.asarray(p.curves.control_points)
        w = np.asarray(p.curves.preimage)
        m = np.asarray(p.segment_mask)
        for j, i in enumerate(g):
            cp[i], pre[i] = _pad(c[j], K), _pad(w[j], K)
            mask[i] = np.concatenate([m[j], np.zeros(K - m.shape[1], bool)])
    return PHQuintic(jnp.asarray(np.stack(cp)), jnp.asarray(np.stack(pre))), np.stack(
        mask)


def _lengths(segs):
    from .. import arc_length

    return np.asarray(arc_length(_stack(segs))) if segs else np.zeros(0)


#: Weight of length against bending energy in the return legs' replan
#: (``GradientConfig.length_weight``; 1 in-flight), in units of
#: ``(κmax chord)²``: the objective is ``E chord + w L / chord``, and a turn of
#: radius ``r`` trades ``dE/dr = -π/r²`` against ``dL/dr ≈ π - 2``, so the
#: shorter, tighter path wins when ``w ≳ 2.75 (chord / r)²``. A tracker often
#: ends heading away from its goal ~200 m off; a fixed weight of 30 then chose
#: a wide loop (345 m where the Dubins bound is 239 m); this scale gives
#: 1.05-1.07 times the Dubins length.
RESUME_LENGTH_SCALE = 3.0


def _resume_length_weight(start, goal, max_curvature):
    """``GradientConfig.length_weight`` of a return leg (at least 30)."""
    chord = float(np.linalg.norm(np.asarray(goal) - np.asarray(start)))
    return max(30.0, RESUME_LENGTH_SCALE * (max_curvature * chord) ** 2)


def _resume(scenario, cfg, kept_events, trackers, last, t_res, seed):
    """Replan each tracker from its final pose to its goal (G²), shortest
    first (:func:`_resume_length_weight`), around the known obstacles and the
    located pop-ups' last estimated boxes; then fly the legs with the cameras
    on through every pop-up (stage 2, the located ones starting from those
    estimates): an estimate from a partial or distant view can be smaller than
    the obstacle, and the resumed leg's own closer views grow it and trigger a
    replan, as on the outbound legs."""
    from ..avoidance import (
        AvoidanceLimits,
        FlightState,
        replan_avoidance,
        simulate_flight,
    )
    from ..avoidance._kernels import GradientConfig
    from ..avoidance._simulate import parse_popups
    from ..planning import Obstacle

    veh = scenario.vehicles
    located = {}
    for e in kept_events:
        if e["kind"] == "detected" and e["time_s"] <= t_res:
            located[e["obstacle"]] = (e["lo"], e["hi"])
    boxes = [Obstacle("box", min=tuple(lo), max=tuple(hi))
             for lo, hi in located.values()]
    obstacles = list(scenario.obstacles) + boxes
    res = []
    for j, i in enumerate(trackers):
        p, u, k, _ = _end_state(last[j])
        lim = AvoidanceLimits.from_vehicle(veh[i])
        res.append(replan_avoidance(FlightState(p, u, np.array([k])), veh[i].goal,
                                    obstacles, lim, method=cfg.avoid_method,
                                    obstacle_capacity=max(4, len(obstacles)),
                                    config=GradientConfig(
                                        length_weight=_resume_length_weight(
                                            p, veh[i].goal.position,
                                            lim.max_curvature))))
    legs = [_segments(r.curves, r.segment_mask) for r in res]
    popups = parse_popups(scenario.sections.get("popups"), 2, source=scenario.name)
    if not popups:
        return res, None, legs
    # stage 2 on the resumed legs: the located pop-ups start from their last
    # estimates, which the legs' own views grow
    d = scenario.to_dict()
    d["name"] = f"{scenario.name}-resume"
    d["vehicles"] = [dict(d["vehicles"][i]) for i in trackers]
    for j, vd in enumerate(d["vehicles"]):
        p, u, _, _ = _end_state(last[j])
        vd["start"] = {"position": p.tolist(), "direction": u.tolist()}
    raw = scenario.sections["popups"]
    d["popups"] = [dict(raw[k], appears_at_s=max(0.0, float(
        raw[k].get("appears_at_s", 0.0)) - t_res)) for k in range(len(popups))]
    d.pop("mission", None)
    sub = Scenario.from_dict(d, source=scenario.name)
    curves = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[r.curves for r in res])
    mask = np.stack([np.asarray(r.segment_mask) for r in res])
    fl = simulate_flight(sub, method=cfg.avoid_method, initial=(curves, mask),
                         seed=seed + 1, speed_range=None, descriptions=located)
    return res, fl, [_segments(f) for f in fl.flown]
