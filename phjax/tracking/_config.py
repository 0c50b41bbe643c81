"""The ``[target]`` and ``[tracking]`` scenario sections and their arrays.

::

    [target]
    model = "turn"            # straight | turn | waypoints | random
    start = [0.0, 0.0]        # ground position [m] (not for waypoints)
    heading_deg = 20.0        # initial heading [deg] (east = 0, counter-clockwise)
    speed = 4.0               # ground speed [m/s], below every UAV's airspeed
    turn_rate_deg = 2.0       # turn: rate; random: largest rate [deg/s]
    switch_rate = 0.2         # random: manoeuvre changes per second
    waypoints = [[0, 0], [80, 0], [80, 60]]   # waypoints: the route [m]
    loop = true               # waypoints: the route closes on itself
    domain = [-150, -150, 150, 150]           # known domain [xmin, ymin, xmax, ymax]
                                              # (absent: unknown domain)

    [tracking]
    duration_s = 120.0        # mission length [s] (at most 100,000 intervals)
    interval_s = 0.5          # acquisition interval [s] (default: [cameras])
    comm_range_m = 400.0      # communication range R_c [m]
    ground_z = 0.0            # flat ground height [m]
    accel_psd = 0.5           # filter's CWNA intensity [m^2/s^3]
    init_sigma_m = 10.0       # prior position std [m] (the target is cued)
    init_velocity_sigma = 5.0 # prior velocity std [m/s]
    settle_s = 20.0           # RMSE is taken over t >= settle_s
    converge_m = 1.0          # convergence: the error's RMS below this for good [m]
    converge_window_s = 5.0   # ... over every trailing window of this length [s]
    standoff_m = 30.0         # orbit radius of the "orbit" method [m]
    seed = 0                  # Monte-Carlo seed
    failures = [{ vehicle = "UAV2", time_s = 60.0 }]

The UAVs are the scenario's ``[[vehicles]]`` (dimension 3): the start pose gives
position, altitude (constant in flight) and heading (its horizontal part);
``speed`` is the airspeed; ``goal`` is not used by tracking. The scenario's
``[[obstacles]]`` are kept clear of, each at the altitudes it spans
(:func:`obstacle_slices`), and its ``[[popups]]`` (obstacles absent from the
map, as in the avoidance scenarios) from the acquisition at which a camera
first sees one.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..planning._cameras import CameraConfig, parse_cameras
from ..planning._scenario import Scenario, ScenarioError, _Ctx
from ._loop import TrackingProblem
from ._target import MOTION_KINDS, TargetModel

__all__ = ["TrackingConfig", "check_start_curvature", "obstacle_slices",
           "parse_tracking", "tracking_problem"]

_TARGET_KEYS = ("model", "start", "heading_deg", "speed", "turn_rate_deg",
                "switch_rate", "waypoints", "loop", "domain")
#: Most acquisitions a tracking run simulates (``duration_s / interval_s``).
MAX_STEPS = 100_000

_TRACKING_KEYS = ("duration_s", "interval_s", "comm_range_m", "ground_z", "accel_psd",
                  "init_sigma_m", "init_velocity_sigma", "settle_s", "converge_m",
                  "converge_window_s", "standoff_m", "seed", "failures")


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """Host-side settings of a tracking scenario (parsed and validated)."""

    target: dict
    duration_s: float = 120.0
    interval_s: float = 0.5
    comm_range_m: float = 400.0
    ground_z: float = 0.0
    accel_psd: float = 0.5
    init_sigma_m: float = 10.0
    init_velocity_sigma: float = 5.0
    settle_s: float = 20.0
    converge_m: float = 1.0
    converge_window_s: float = 5.0
    standoff_m: float = 30.0
    seed: int = 0
    failures: tuple = ()
    cameras: CameraConfig = dataclasses.field(default_factory=CameraConfig)

    @property
    def num_steps(self) -> int:
        return max(1, int(round(self.duration_s / self.interval_s)))


def _parse_target(ctx: _Ctx, data) -> dict:
    if data is None:
        ctx.fail("target", "missing section: a tracking scenario needs [target]")
    data = ctx.table("target", data)
    ctx.keys("target", data, _TARGET_KEYS, required=("model", "speed"))
    kind = data["model"]
    if kind not in MOTION_KINDS:
        ctx.fail("target.model", f"expected one of {', '.join(MOTION_KINDS)}, got "
                 f"{kind!r}")
    out = {"kind": kind, "speed": ctx.number("target.speed", data["speed"],
                                             positive=True)}
    if kind == "waypoints":
        if "waypoints" not in data:
            ctx.fail("target.waypoints", "missing required key for model 'waypoints'")
        wp = data["waypoints"]
        if not isinstance(wp, (list, tuple)) or len(wp) < 2:
            ctx.fail("target.waypoints",
                     "expected an array of at least 2 [x, y] points")
        pts = [ctx.vector(f"target.waypoints[{i}]", w, 2) for i, w in enumerate(wp)]
        for i in range(1, len(pts)):
            if pts[i] == pts[i - 1]:
                ctx.fail(f"target.waypoints[{i}]", "repeats the previous waypoint")
        out["waypoints"] = pts
        out["loop"] = ctx.boolean("target.loop", data.get("loop", True))
        out["start"] = pts[0]
    else:
        for key in ("waypoints", "loop"):
            if key in data:
                ctx.fail(f"target.{key}", "only used by model 'waypoints'")
        out["start"] = ctx.vector("target.start", data.get("start", [0.0, 0.0]), 2)
    out["heading"] = math.radians(ctx.number("target.heading_deg",
                                             data.get("heading_deg", 0.0)))
    if "turn_rate_deg" in data and kind not in ("turn", "random"):
        ctx.fail("target.turn_rate_deg", "only used by models 'turn' and 'random'")
    rate = ctx.number("target.turn_rate_deg", data.get("turn_rate_deg", 0.0))
    if kind == "random" and rate < 0:
        ctx.fail("target.turn_rate_deg", f"must be >= 0 for 'random', got {rate!r}")
    out["turn_rate"] = math.radians(rate)
    if "switch_rate" in data and kind != "random":
        ctx.fail("target.switch_rate", "only used by model 'random'")
    out["switch_rate"] = ctx.number("target.switch_rate", data.get("switch_rate", 0.2),
                                    positive=True)
    if "domain" in data:
        dom = ctx.vector("target.domain", data["domain"], 4)
        if not (dom[0] < dom[2] and dom[1] < dom[3]):
            ctx.fail("target.domain", "expected [xmin, ymin, xmax, ymax] with "
                     f"min < max, got {list(dom)}")
        pts = out.get("waypoints", [out["start"]])
        for i, q in enumerate(pts):
            if not (dom[0] <= q[0] <= dom[2] and dom[1] <= q[1] <= dom[3]):
                where = "target.start" if "waypoints" not in out else \
                    f"target.waypoints[{i}]"
                ctx.fail(where, f"{list(q)} lies outside target.domain {list(dom)}")
        out["domain"] = dom
    return out


def parse_tracking(scenario: Scenario) -> TrackingConfig:
    """Validate a scenario's ``[target]``, ``[tracking]`` and ``[cameras]`` sections.

    Raises:
        ScenarioError: one line ``"<scenario>: <section>.<key>: <problem>"``.
    """
    source = scenario.name
    ctx = _Ctx(source)
    if scenario.dimension != 3:
        ctx.fail("dimension", "tracking needs a 3D scenario (UAV altitudes), got "
                 f"{scenario.dimension}")
    cams = parse_cameras(scenario.sections.get("cameras"), source=source)
    from ..avoidance._simulate import parse_popups

    parse_popups(scenario.sections.get("popups"), scenario.dimension, source=source)
    target = _parse_target(ctx, scenario.sections.get("target"))
    data = ctx.table("tracking", scenario.sections.get("tracking", {}))
    ctx.keys("tracking", data, _TRACKING_KEYS)
    kw = {}
    for key in ("duration_s", "interval_s", "comm_range_m", "accel_psd",
                "init_sigma_m", "init_velocity_sigma", "converge_m",
                "converge_window_s", "standoff_m"):
        if key in data:
            kw[key] = ctx.number(f"tracking.{key}", data[key], positive=True)
    if "interval_s" not in kw:
        kw["interval_s"] = cams.interval_s
    for key in ("ground_z", "settle_s"):
        if key in data:
            kw[key] = ctx.number(f"tracking.{key}", data[key])
    if kw.get("settle_s", 0.0) < 0:
        ctx.fail("tracking.settle_s", f"must be >= 0, got {data['settle_s']!r}")
    duration = kw.get("duration_s", TrackingConfig.duration_s)
    if kw["interval_s"] > duration:
        ctx.fail("tracking.interval_s", f"must not exceed duration_s = {duration!r}, "
                 f"got {kw['interval_s']!r}")
    if kw.get("settle_s", 0.0) >= duration:
        ctx.fail("tracking.settle_s", f"must be less than duration_s = {duration!r}")
    if duration / kw["interval_s"] > MAX_STEPS:  # every acquisition is simulated
        ctx.fail("tracking.duration_s", f"duration_s / interval_s must be at most "
                 f"{MAX_STEPS} acquisitions, got {duration / kw['interval_s']:.6g}")
    if "seed" in data:
        kw["seed"] = ctx.integer("tracking.seed", data["seed"], minimum=0,
                                 maximum=2**31 - 1)
    names = scenario.vehicle_names
    fails = data.get("failures", [])
    if not isinstance(fails, (list, tuple)):
        ctx.fail("tracking.failures", "expected an array of { vehicle, time_s } tables")
    parsed = []
    for i, f in enumerate(fails):
        field = f"tracking.failures[{i}]"
        f = ctx.table(field, f)
        ctx.keys(field, f, ("vehicle", "time_s"), required=("vehicle", "time_s"))
        v = ctx.string(f"{field}.vehicle", f["vehicle"])
        if v not in names:
            ctx.fail(f"{field}.vehicle", f"unknown vehicle {v!r} (vehicles: "
                     f"{', '.join(names)})")
        t = ctx.number(f"{field}.time_s", f["time_s"])
        if t < 0:
            ctx.fail(f"{field}.time_s", f"must be >= 0, got {t!r}")
        parsed.append((v, t))
    kw["failures"] = tuple(parsed)
    for i, veh in enumerate(scenario.vehicles):
        if not veh.speed > target["speed"]:
            ctx.fail(f"vehicles[{i}].speed", f"airspeed {veh.speed!r} m/s must exceed "
                     f"the target speed {target['speed']!r} m/s")
        d = veh.start.direction
        if math.hypot(d[0], d[1]) < 1e-6:
            ctx.fail(f"vehicles[{i}].start.direction", "must have a horizontal part")
        ground = kw.get("ground_z", 0.0)
        if veh.start.position[2] <= ground:
            ctx.fail(f"vehicles[{i}].start.position",
                     f"altitude {veh.start.position[2]!r} m must be above the ground "
                     f"z = {ground!r} m")
    return TrackingConfig(target=target, cameras=cams, **kw)


def check_start_curvature(scenario: Scenario, value) -> list:
    """Per-vehicle start curvatures ``(N,)`` as floats (``None``: zeros).

    Raises:
        ValueError: one line naming ``start_curvature``, what was expected and
            what came in (shape, finiteness, ``|κ0| <= max_curvature``).
    """
    import numpy as np

    vs = scenario.vehicles
    if value is None:
        return [0.0] * len(vs)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"`start_curvature` must be an array of {len(vs)} numbers "
                         f"(one per vehicle), got {value!r}") from None
    if arr.shape != (len(vs),):
        raise ValueError(f"`start_curvature` must have shape ({len(vs)},) (one per "
                         f"vehicle), got shape {arr.shape}")
    for i, (k, v) in enumerate(zip(arr, vs, strict=True)):
        if not math.isfinite(k):
            raise ValueError(f"`start_curvature[{i}]` ({v.name}) must be finite, "
                             f"got {k!r}")
        if abs(k) > v.max_curvature * (1.0 + 1e-9):  # a certified leg's rounding
            raise ValueError(f"`start_curvature[{i}]` ({v.name}) must satisfy "
                             f"|kappa| <= max_curvature = {v.max_curvature!r} 1/m, "
                             f"got {float(k)!r}")
    return [float(k) for k in arr]


def target_model(cfg: TrackingConfig, dtype=None) -> TargetModel:
    t = cfg.target
    return TargetModel.create(
        t["kind"], start=t["start"], heading=t["heading"], speed=t["speed"],
        turn_rate=t["turn_rate"], waypoints=t.get("waypoints"),
        domain=t.get("domain"), switch_rate=t["switch_rate"], loop=t.get("loop", True),
        dtype=dtype)


def obstacle_slices(obstacles, altitudes, footprints=()):
    """Per UAV altitude, the discs ``(N, M, 3)`` and rectangles ``(N, B, 4)``
    the chase must keep clear of, and which are there (``(N, M)``, ``(N, B)``):
    a sphere's slice where the altitude crosses it, a 3D box's footprint where
    its height range holds the altitude, and every planar ``footprints``
    obstacle (circle or box, at every altitude: the planar mission's). The
    capacities are buckets (at least 1), so similar scenes share compiles."""
    disc, disc_on, _, rect, rect_on, _ = _slices(obstacles, altitudes, footprints)
    return disc, disc_on, rect, rect_on


def _planar(ob) -> bool:
    return len(ob.center if ob.is_ball else ob.min) == 2


def _slices(obstacles, altitudes, footprints=(), popups=()):
    """:func:`obstacle_slices` of the mapped ``obstacles`` and ``footprints``
    and then of the ``popups`` (planar or 3D obstacles), with each slice's
    pop-up index (``(N, M)``, ``(N, B)`` int; -1: a mapped obstacle)."""
    from ..planning._compile import bucket_capacity

    n = len(altitudes)
    discs, rects = [], []
    tagged = [(ob, -1) for ob in obstacles] + [(ob, -1) for ob in footprints] + [
        (ob, j) for j, ob in enumerate(popups)]
    for k, (ob, j) in enumerate(tagged):
        flat = k >= len(obstacles) and (j < 0 or _planar(ob))
        if ob.is_ball:
            if flat:
                discs.append(([(*ob.center[:2], ob.radius, True)] * n, j))
                continue
            cz = ob.center[2]
            discs.append(([(ob.center[0], ob.center[1],
                            math.sqrt(max(ob.radius**2 - (h - cz) ** 2, 0.0)),
                            abs(h - cz) < ob.radius) for h in altitudes], j))
        elif flat:
            rects.append(([(*ob.min[:2], *ob.max[:2], True)] * n, j))
        else:
            rects.append(([(*ob.min[:2], *ob.max[:2], ob.min[2] <= h <= ob.max[2])
                           for h in altitudes], j))

    def pack(items, width):
        cap = bucket_capacity(len(items))
        arr = np.zeros((n, cap, width))
        on = np.zeros((n, cap), bool)
        owner = np.full((n, cap), -1, np.int32)
        for j, (per, pop) in enumerate(items):
            owner[:, j] = pop
            for i, row in enumerate(per):
                arr[i, j], on[i, j] = row[:width], row[width]
        return arr, on, owner

    return (*pack(discs, 3), *pack(rects, 4))


def popup_samples(popups, cams: CameraConfig, vehicles):
    """Surface samples of pop-up obstacles for the chase's cameras: points and
    outward normals ``(P, S, 3)`` (spaced as the avoidance stage's samples,
    each padded to the largest count with never-facing points), their
    appearance times ``(P,)`` [s] and whether each is planar ``(P,)`` (a prism
    standing at every altitude, its samples in the plane ``z = 0``). ``P`` is a
    bucket (padded with pop-ups that never appear), so similar scenes share
    compiles; 0 without pop-ups."""
    from ..avoidance._simulate import _boundary_points, sample_spacing
    from ..planning._compile import bucket_capacity

    if not popups:
        return np.zeros((0, 1, 3)), np.zeros((0, 1, 3)), np.zeros(0), np.zeros(0, bool)
    P = bucket_capacity(len(popups))
    planar = np.array([_planar(p.obstacle) for p in popups])
    pts, nrm = [], []
    for p, flat in zip(popups, planar, strict=True):
        dim = 2 if flat else 3
        a, b = _boundary_points(p.obstacle, dim, sample_spacing(cams, vehicles, dim))
        pts.append(a)
        nrm.append(b)
    S = max(len(a) for a in pts)
    pad = lambda a, z: np.concatenate([a, np.repeat(a[:1] * z, S - len(a), 0)])  # noqa: E731
    extra = P - len(popups)
    return (np.concatenate([np.stack([pad(a, 1.0) for a in pts]),
                            np.zeros((extra, S, 3))]),
            np.concatenate([np.stack([pad(b, 0.0) for b in nrm]),
                            np.zeros((extra, S, 3))]),
            np.concatenate([[float(p.appears_at_s) for p in popups],
                            np.full(extra, np.inf)]),
            np.concatenate([planar, np.zeros(extra, bool)]))


def tracking_problem(scenario: Scenario, cfg: TrackingConfig | None = None, *,
                     num_steps: int | None = None, interval_s: float | None = None,
                     start_curvature=None, footprints=(), popups=(), located=(),
                     dtype=None) -> TrackingProblem:
    """The fixed-shape :class:`TrackingProblem` of a scenario.

    ``start_curvature``: ``(N,)`` signed curvatures [1/m] of the UAVs' incoming
    paths at their start poses (default 0), validated by :func:`check_start_curvature`.
    The scenario's obstacles, and the planar ``footprints`` (circles and boxes
    standing at every altitude), are kept clear of (:func:`obstacle_slices`);
    the scenario's ``[[popups]]`` and the ``popups``
    (:class:`~phjax.avoidance.Popup`, planar or 3D) from the step a camera
    first sees them (:func:`popup_samples`); the ``located`` ones (``Popup``
    whose ``appears_at_s`` is when another vehicle located it) from that time,
    seen or not.
    """
    cfg = parse_tracking(scenario) if cfg is None else cfg
    if interval_s is not None:
        cfg = dataclasses.replace(cfg, interval_s=float(interval_s))
    dt = jnp.result_type(float) if dtype is None else dtype
    vs = scenario.vehicles
    a = lambda x: jnp.asarray(x, dt)  # noqa: E731
    heads = [math.atan2(v.start.direction[1], v.start.direction[0]) for v in vs]
    fail = {name: t for name, t in cfg.failures}
    cams = cfg.cameras
    from ..avoidance._simulate import parse_popups

    pops = parse_popups(scenario.sections.get("popups"), scenario.dimension,
                        source=scenario.name) + tuple(popups) + tuple(located)
    disc, disc_on, disc_pop, rect, rect_on, rect_pop = _slices(
        scenario.obstacles, [v.start.position[2] for v in vs], footprints,
        [p.obstacle for p in pops])
    pop_pts, pop_nrm, pop_from, pop_planar = popup_samples(pops, cams, vs)
    told = np.zeros(len(pop_from), bool)
    told[len(pops) - len(located):len(pops)] = True
    return TrackingProblem(
        start=a([v.start.position[:2] for v in vs]), heading=a(heads),
        start_curvature=a(check_start_curvature(scenario, start_curvature)),
        altitude=a([v.start.position[2] for v in vs]), speed=a([v.speed for v in vs]),
        max_curvature=a([v.max_curvature for v in vs]),
        max_torsion=a([v.max_torsion for v in vs]),
        safety_radius=a([v.safety_radius for v in vs]),
        fail_time=a([fail.get(v.name, math.inf) for v in vs]),
        camera=cams.camera(dt), tilt=a(math.radians(cams.tilt_deg)),
        pixel_sigma=a(cams.pixel_noise), gps_sigma=a(cams.gps_noise),
        dt=a(cfg.interval_s), comm_range=a(cfg.comm_range_m), ground_z=a(cfg.ground_z),
        accel_psd=a(cfg.accel_psd), init_sigma=a(cfg.init_sigma_m),
        init_velocity_sigma=a(cfg.init_velocity_sigma), soft_tau=a(0.05),
        target=target_model(cfg, dt), disc=a(disc), disc_on=jnp.asarray(disc_on),
        rect=a(rect), rect_on=jnp.asarray(rect_on), disc_pop=jnp.asarray(disc_pop),
        rect_pop=jnp.asarray(rect_pop), pop_pts=a(pop_pts), pop_nrm=a(pop_nrm),
        pop_from=a(pop_from), pop_planar=jnp.asarray(pop_planar),
        pop_told=jnp.asarray(told),
        num_steps=int(num_steps) if num_steps is not None else
        max(1, int(round(cfg.duration_s / cfg.interval_s))),
        frame=cams.frame)


_ = ScenarioError
