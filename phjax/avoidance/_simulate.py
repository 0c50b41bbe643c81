"""In-flight simulation: cameras see pop-ups, vehicles replan (thesis fig 6.18).

Vehicles fly their chains at constant airspeed (position at exact arc length
``V t``); a camera on each vehicle's rotation-minimising frame
(:func:`phjax.chain_rmf_frames`, :func:`phjax.camera_pose_from_frame`) takes a
view every ``interval_s``. A pop-up is seen when some of its boundary points
facing the camera are inside the field of view and range
(:func:`phjax.in_field_of_view`) after its ``appears_at_s``. The first view gives
the thesis' description (:func:`describe_obstacle`) from the measured visible
points: with one camera, points carry isotropic noise ``gps_noise + range
pixel_noise / f``; when another vehicle sees the same points at the same instant
they are triangulated cooperatively (:func:`phjax.triangulate` with its
covariance). Later views grow the description (union of boxes). Whenever the
description (new or grown) is closer to a vehicle's remaining path than its
safety radius, that vehicle replans from its current state (position, tangent,
curvature: G²) with :func:`replan_avoidance`, keeping the separation from the
others' remaining paths. With ``equal_length`` (the scenario option), after a
detour every vehicle still flying is re-timed so that all arrive together: a
common arrival time within each vehicle's speed range (``speed_range``, factors
of its airspeed) is chosen, the detoured vehicle keeping its speed where it can,
and the others change speed on their unchanged remaining paths; the new timing
is accepted only when the separation of every pair still certifies (dense time
samples with the Lipschitz gap). Otherwise the arrival-time spread is reported
with the reason.

2D scenarios fly at altitude 0; pop-ups are vertical prisms and the camera is
level (tilt 0). In 3D the camera is tilted by ``[cameras] tilt_deg`` when the
scenario gives it and is otherwise level too: an obstacle camera looks where
the vehicle goes (the 30° default of ``[cameras]`` looks down at a ground
target, and sees an obstacle at the flight altitude only when it is close and
only its lower part). The time loop runs over events (detections and
replans) on the host; each search for the next view is one vectorised
evaluation over all acquisition times, vehicles and boundary points.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import types

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "FlightResult",
    "hermite_plan",
    "parse_popups",
    "simulate_flight",
    "split_segment",
]


@dataclasses.dataclass(frozen=True)
class Popup:
    """A pop-up obstacle: the true obstacle and when it appears [s]."""

    obstacle: object
    appears_at_s: float = 0.0


def parse_popups(data, dim: int, *, source: str = "<dict>") -> tuple[Popup, ...]:
    """Validate the ``[[popups]]`` tables (the ``[[obstacles]]`` fields plus an
    optional ``appears_at_s >= 0``).

    Raises:
        ScenarioError: one line ``"<source>: popups[i].<field>: <problem>"``.
    """
    from ..planning._scenario import _Ctx, _parse_obstacle

    ctx = _Ctx(source)
    if data is None:
        return ()
    if not isinstance(data, (list, tuple)):
        ctx.fail("popups", "expected an array of tables")
    out = []
    for i, x in enumerate(data):
        f = f"popups[{i}]"
        x = ctx.table(f, x)
        rest = {k: v for k, v in x.items() if k != "appears_at_s"}
        ob = _parse_obstacle(ctx, f, rest, dim)
        t = 0.0
        if "appears_at_s" in x:
            t = ctx.number(f"{f}.appears_at_s", x["appears_at_s"])
            if t < 0:
                ctx.fail(f"{f}.appears_at_s", f"must be >= 0, got {t!r}")
        out.append(Popup(ob, t))
    return tuple(out)


# ---------------------------------------------------------------- curve tools


def split_segment(curve, t):
    """Split PH quintics at ``t``: ``(left on [0, t], right on [t, 1])``, both PH.

    Control points by de Casteljau; preimages by de Casteljau on ``w`` scaled by
    ``sqrt(t)`` and ``sqrt(1 - t)`` (the hodograph of ``r(t u)`` is ``t w(t u)^2``).
    """
    from .. import PHQuintic
    from ..geometry._bernstein import de_casteljau_split

    t = jnp.asarray(t, curve.dtype)
    _, cl, cr = de_casteljau_split(curve.control_points, t)
    _, wl, wr = de_casteljau_split(curve.preimage, t)
    sl = jnp.sqrt(jnp.maximum(t, 0.0))[..., None, None]
    sr = jnp.sqrt(jnp.maximum(1.0 - t, 0.0))[..., None, None]
    return PHQuintic(cl, wl * sl), PHQuintic(cr, wr * sr)


def _lift(curves):
    """Planar PH quintics as spatial ones at altitude 0 (preimage (u, 0, 0, v))."""
    from .. import PHQuintic

    if curves.dim == 3:
        return curves
    cp = curves.control_points
    cp3 = jnp.concatenate([cp, jnp.zeros_like(cp[..., :1])], -1)
    w = curves.preimage
    z = jnp.zeros_like(w[..., :1])
    return PHQuintic(cp3, jnp.concatenate([w[..., :1], z, z, w[..., 1:]], -1))


# The event loop runs on the host. Its array work goes through these compiled
# helpers: one program per chain size (a handful per flight) instead of one
# small program per array operation, whose lowering and cache reads were most
# of a warm run's flight stage.


@jax.jit
def _arc_lengths(curves):
    from .. import arc_length

    return arc_length(curves)


def _take(curves, k):
    return jax.tree_util.tree_map(lambda a: a[k], curves)


@jax.jit
def _params_at(curves, k, local):
    """Parameters of segments ``k`` ``(T,)`` at arc lengths ``local`` ``(T,)``."""
    from .. import param_at_arc_length

    return param_at_arc_length(_take(curves, k), local[..., None])[..., 0]


@jax.jit
def _kinematics_at(curves, k, t):
    """Position, first and second derivative of segment ``k`` at ``t`` (scalars)."""
    from .. import evaluate

    seg, tt = _take(curves, k), t[None]
    return tuple(evaluate(seg, tt, derivative=d)[0] for d in (0, 1, 2))


@jax.jit
def _split_at(curves, k, t):
    return split_segment(_take(curves, k), t)


@jax.jit
def _positions_at(curves, k, t):
    """Positions on segments ``k`` ``(T,)`` at parameters ``t`` ``(T,)``."""
    from .. import evaluate

    return evaluate(curves, t)[k, jnp.arange(t.shape[0])]


@jax.jit
def _frames_at(curves, mask, k, t):
    """Positions ``(T, 3)`` and RMF frames ``(T, 3, 3)`` of the lifted chain."""
    from .. import chain_rmf_frames, evaluate

    lifted = _lift(curves)
    tk = jnp.broadcast_to(t, (mask.shape[0], t.shape[0]))
    fr = chain_rmf_frames(lifted, tk, mask=mask)
    n = jnp.arange(t.shape[0])
    return evaluate(lifted, t)[k, n], fr[k, n]


@jax.jit
def _in_view(camera, frames, tilt, centres, points):
    """Camera poses ``(T, 3, 3)``, the field-of-view test ``(T, P)`` of
    ``points`` ``(P, 3)`` from ``centres`` ``(T, 3)``, and which points lie
    past the image's top and bottom edges (in front, within the image's width
    and the range, ``v < 0`` / ``v > H``), each ``(T, P)``: an obstacle with
    such points touches the top (bottom) of the image, so its top (bottom) is
    not seen."""
    from .. import camera_pose_from_frame, in_field_of_view, project

    R = camera_pose_from_frame(frames, tilt)
    Rb, cb, pb = R[:, None], centres[:, None], points[None]
    uv, _, front = project(camera, Rb, cb, pb)
    u, v = uv[..., 0], uv[..., 1]
    rmax = camera.max_range.astype(points.dtype)
    dist = jnp.linalg.norm(pb - cb, axis=-1)
    in_range = jnp.where(jnp.isfinite(rmax), dist <= rmax, True)
    beside = front & (u >= 0) & (u <= camera.width) & in_range
    fov = in_field_of_view(camera, Rb, cb, pb)
    return R, fov, beside & (v < 0), beside & (v > camera.height)


@jax.jit
def _triangulate_jit(centres, bearings, position_sigma, bearing_sigma):
    from .. import triangulate

    tri = triangulate(centres, bearings, position_sigma=position_sigma,
                      bearing_sigma=bearing_sigma)
    return tri.estimate, tri.covariance


def _triangulate_views(centres, bearings, position_sigma, bearing_sigma):
    """Estimates ``(P, 3)`` and covariances ``(P, 3, 3)`` of ``P`` points seen
    from two cameras each ``(P, 2, 3)``; ``P`` is padded to a capacity bucket
    (copies of the first point), so few point counts compile."""
    from ..planning._compile import bucket_capacity

    n = centres.shape[0]
    rows = np.concatenate([np.arange(n), np.zeros(bucket_capacity(n) - n, int)])
    est, cov = _triangulate_jit(centres[rows], bearings[rows], position_sigma,
                                bearing_sigma)
    return np.asarray(est)[:n], np.asarray(cov)[:n]


@jax.jit
def _evaluate(curves, t):
    from .. import evaluate

    return evaluate(curves, t)


class _Chain:
    """A vehicle's current plan: segments flown from arc length 0 at time ``t0``."""

    def __init__(self, curves, mask, t0, speed):
        self.curves = curves
        self.mask = np.asarray(mask, bool)
        self.t0 = float(t0)
        self.speed = float(speed)
        self.seg_len = np.where(self.mask, np.asarray(_arc_lengths(curves)), 0.0)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])

    def max_curvature(self) -> float:
        """Exact ``max |κ|`` over the segments in use (cached)."""
        if not hasattr(self, "_kmax"):
            from .. import max_curvature

            k = np.asarray(max_curvature(self.curves))
            self._kmax = float(np.max(np.where(self.mask, k, 0.0)))
        return self._kmax

    def locate(self, s):
        """Segment index and parameter at arc lengths ``s`` (array)."""
        s = np.clip(np.asarray(s, float), 0.0, self.length)
        n = int(self.mask.sum())
        k = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, n - 1)
        local = np.clip(s - self.cum[k], 0.0, self.seg_len[k])
        t = np.asarray(_params_at(self.curves, k, local.astype(self.curves.dtype)))
        return k, np.clip(t, 0.0, 1.0)

    def state(self, time):
        """Position, unit tangent and curvature at ``time`` (a float)."""
        s = self.speed * (time - self.t0)
        k, t = self.locate(np.array([s]))
        p, d1, d2 = map(np.asarray, _kinematics_at(
            self.curves, k[0], t[0].astype(self.curves.dtype)))
        sp = np.linalg.norm(d1)
        if d1.shape[0] == 2:
            kap = np.array([(d1[0] * d2[1] - d1[1] * d2[0]) / sp**3])
        else:
            kap = np.cross(np.cross(d1, d2), d1) / sp**4
        return p, d1 / sp, kap, int(k[0]), float(t[0])

    def cut(self, time):
        """``(flown, remaining)``: lists of segments before/after ``time``."""
        _, _, _, k, t = self.state(time)
        dtype = self.curves.dtype
        left, right = _split_at(self.curves, np.int32(k), np.asarray(t, dtype))
        idx = np.flatnonzero(self.mask)
        flown = [self._seg(j) for j in idx if j < k] + ([left] if t > 1e-12 else [])
        rest = ([right] if t < 1 - 1e-12 else []) + [self._seg(j) for j in idx if j > k]
        return flown, rest

    def _seg(self, j):
        return jax.tree_util.tree_map(lambda a: a[j], self.curves)

    def positions(self, times):
        """Positions at ``times`` (clipped to the chain), ``(T, dim)``."""
        s = self.speed * (np.asarray(times, float) - self.t0)
        k, t = self.locate(s)
        return np.asarray(_positions_at(self.curves, k, t.astype(self.curves.dtype)))

    def frames(self, times):
        """Positions ``(T, 3)`` and RMF frames ``(T, 3, 3)`` at ``times``."""
        s = self.speed * (np.asarray(times, float) - self.t0)
        k, t = self.locate(s)
        pts, fr = _frames_at(self.curves, self.mask, k, t.astype(self.curves.dtype))
        return np.asarray(pts), np.asarray(fr)


def _stack_segments(segs):
    from .. import PHQuintic

    return PHQuintic(
        jnp.asarray(np.stack([np.asarray(s.control_points) for s in segs])),
        jnp.asarray(np.stack([np.asarray(s.preimage) for s in segs])),
    )


def sample_spacing(cams, vehicles, dim) -> float:
    """Largest spacing [m] of an obstacle's surface samples: a quarter of the
    width a camera sees (in 3D its narrower angle) at the shortest reaction
    distance ``1/κmax + Rs`` of any vehicle, so a surface that far ahead fills
    at least four samples of the image (two at half that distance), however
    large the obstacle."""
    side = cams.width if dim == 2 else min(cams.width, cams.height)
    half = math.atan(0.5 * side / cams.focal_px)
    react = min(1.0 / v.max_curvature + v.safety_radius for v in vehicles)
    return 0.5 * math.tan(half) * react


def _count(length, spacing, least, most):
    """Samples over ``length`` at most ``spacing`` apart, in ``[least, most]``."""
    return int(np.clip(math.ceil(length / spacing) + 1, least, most))


def _boundary_points(ob, dim, spacing=math.inf):
    """Boundary samples of an obstacle and outward normals, 3D ``(P, 3)`` each:
    at least the counts below, at most ``spacing`` apart up to a cap (1,025 per
    planar box side, 4,096 per circle or sphere, 33 x 33 per 3D box face: a
    3D face over 32 spacings has sparser samples), padded to a power of two
    with points whose normal is zero (never facing a camera), so obstacles of
    similar size share the compiled view test."""
    pts, nrm = _surface_samples(ob, dim, spacing)
    pad = (1 << (len(pts) - 1).bit_length()) - len(pts)
    return (np.concatenate([pts, np.repeat(pts[:1], pad, 0)]),
            np.concatenate([nrm, np.zeros((pad, 3))]))


def _surface_samples(ob, dim, spacing):
    if ob.is_ball:
        c, r = np.asarray(ob.center), ob.radius
        if dim == 2:
            m = int(np.clip(math.ceil(2 * np.pi * r / spacing), 32, 4096))
            a = np.linspace(0, 2 * np.pi, m, endpoint=False)
            n = np.stack([np.cos(a), np.sin(a), 0 * a], -1)
            return np.concatenate([c, [0.0]]) + r * n, n
        # a Fibonacci lattice (spacing ~0.3 r at the least 128 directions): the
        # visible cap's extremes come near the silhouette a camera would see
        m = int(np.clip(math.ceil(4 * np.pi * r * r / spacing**2), 128, 4096))
        k = np.arange(m) + 0.5
        z = 1.0 - 2.0 * k / m
        a = np.pi * (1.0 + np.sqrt(5.0)) * k
        rho = np.sqrt(1.0 - z**2)
        n = np.stack([rho * np.cos(a), rho * np.sin(a), z], -1)
        return c + r * n, n
    lo, hi = np.asarray(ob.min), np.asarray(ob.max)
    if dim == 2:
        pts, nrm = [], []
        for axis in (0, 1):
            other = 1 - axis
            u = np.linspace(0, 1, _count(hi[other] - lo[other], spacing, 9, 1025))
            for side, val in ((-1, lo[axis]), (1, hi[axis])):
                q = np.zeros((len(u), 2))
                q[:, axis] = val
                q[:, other] = lo[other] + u * (hi[other] - lo[other])
                nn = np.zeros((len(u), 2))
                nn[:, axis] = side
                pts.append(q)
                nrm.append(nn)
        p = np.concatenate(pts)
        n = np.concatenate(nrm)
        z = np.zeros((len(p), 1))
        return np.concatenate([p, z], -1), np.concatenate([n, z], -1)
    # a grid on each face (at least 5 x 5) with the face's normal (edges and
    # corners on every face they bound): a face seen head-on is seen to its edges
    pts, nrm = [], []
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        a, b = (x.ravel() for x in np.meshgrid(
            *(np.linspace(0.0, 1.0, _count(hi[k] - lo[k], spacing, 5, 33))
              for k in others)))
        for side in (0.0, 1.0):
            g = np.zeros((a.size, 3))
            g[:, axis] = side
            g[:, others[0]], g[:, others[1]] = a, b
            nn = np.zeros((a.size, 3))
            nn[:, axis] = 2.0 * side - 1.0
            pts.append(lo + g * (hi - lo))
            nrm.append(nn)
    return np.concatenate(pts), np.concatenate(nrm)


@dataclasses.dataclass(frozen=True)
class FlightResult:
    """Outcome of :func:`simulate_flight` (host-side values).

    Attributes:
        names: vehicle names.
        flown: per vehicle, the whole flown path as a :class:`phjax.PHQuintic`
            of batch ``(n_i,)`` (pieces before each replan, then the last plan).
        events: dicts ``{time_s, vehicle, kind, obstacle, clearance, ...}`` with
            ``kind`` ``"detected"`` (estimated ``center``, ``radius``, ``lo``,
            ``hi``, ``covariance``, ``cooperative``), ``"replanned"`` (``method``,
            ``feasible``, ``reason``, ``route``, ``solve_time_s``, certified
            ``clearance``) or ``"cleared"`` (the true clearance of the flown path).
        replans: the :class:`ReplanResult` of every replan, in order.
        joins: per replan, ``(vehicle, position gap, tangent gap, curvature gap)``.
        arrival_times: ``(n,)`` [s]; arrival_spread: max - min [s].
        min_clearance: ``(n,)`` true clearance of the flown paths from every
            obstacle (known, and each pop-up from when it appears) minus
            nothing (distance [m]).
        feasible: every replan certified and every flown path clear by Rs.
        speeds: ``(n,)`` airspeed of each vehicle on its last piece [m/s].
        retimings: dicts ``{time_s, vehicle, speed_from, speed_to, arrival_s}``,
            one per vehicle re-timed for simultaneous arrival.
        equal_length: the scenario asked for simultaneous arrival.
        simultaneous: ``arrival_spread <= arrival_tolerance_s``.
        arrival_tolerance_s: the tolerance of ``simultaneous`` [s].
        timing_note: why arrival is not simultaneous (``""`` otherwise).
    """

    names: tuple
    flown: tuple
    events: tuple
    replans: tuple
    joins: tuple
    arrival_times: np.ndarray
    arrival_spread: float
    min_clearance: np.ndarray
    feasible: bool
    speeds: np.ndarray = None
    retimings: tuple = ()
    equal_length: bool = False
    simultaneous: bool = True
    arrival_tolerance_s: float = 1e-3
    timing_note: str = ""


def simulate_flight(
    scenario,
    *,
    method: str = "gradient",
    initial=None,
    plan_config=None,
    config=None,
    seed: int = 0,
    max_events: int | None = None,
    obstacle_capacity: int | None = None,
    others_samples: int = 32,
    altitudes=None,
    speed_range=(0.8, 1.25),
    arrival_tolerance_s: float = 1e-3,
    descriptions=None,
) -> FlightResult:
    """Fly a scenario with pop-up obstacles, detecting and replanning (module doc).

    Args:
        scenario: :class:`phjax.Scenario` with ``[[popups]]`` and optional
            ``[cameras]`` sections.
        method: replanning method of :func:`replan_avoidance`.
        initial: the initial plan: a :class:`phjax.PlanResult` or
            ``(curves (n, K), segment_mask (n, K))``; None plans with
            :func:`phjax.plan_swarm` (``plan_config``).
        config: :class:`GradientConfig` for the replans.
        seed: seed of the measurement noise.
        max_events: most detection instants handled; None (default): every
            acquisition until the last vehicle arrives. A cap that stops
            perception early is reported by a ``perception-stopped`` event
            (pop-ups not yet seen are then never detected; the true
            clearances still decide ``feasible``).
        obstacle_capacity: static obstacle capacity of the replans; it must
            hold every known obstacle and every pop-up's description (default:
            that count rounded up to a bucket, at least 4), so a replan never
            leaves an obstacle out.
        others_samples: time samples of the other vehicles' paths (separation).
        altitudes: optional ``(n,)`` constant flight altitudes of a planar
            scenario's vehicles [m]: two vehicles whose altitudes differ by at
            least the sum of their safety radii are vertically separated, so
            their replans do not keep them apart in the plane.
        speed_range: ``(lo, hi)`` factors of each vehicle's airspeed allowed
            when re-timing for simultaneous arrival (``equal_length``); None
            never re-times (the spread is reported).
        arrival_tolerance_s: arrival times agreeing within this count as
            simultaneous [s].
        descriptions: optional ``{popup index: (lo (dim,), hi (dim,))}``, the
            pop-ups already located before this flight (an earlier flight's
            last estimated boxes): each is known from the start, and a view
            of points outside it grows it (a new detection) as in flight.

    Returns:
        :class:`FlightResult`.
    """
    from ..planning import parse_cameras
    from ._problem import AvoidanceLimits, FlightState
    from ._replan import replan_avoidance

    dim = scenario.dimension
    popups = parse_popups(scenario.sections.get("popups"), dim, source=scenario.name)
    need = len(scenario.obstacles) + len(popups)
    if obstacle_capacity is None:
        from ..planning._compile import bucket_capacity

        obstacle_capacity = max(4, bucket_capacity(need))
    elif obstacle_capacity < need:
        raise ValueError(
            f"`obstacle_capacity` must hold the {len(scenario.obstacles)} known "
            f"obstacles and the {len(popups)} pop-ups' descriptions ({need}), "
            f"got {obstacle_capacity!r}"
        )
    prior = {}
    for j, box in (descriptions or {}).items():
        if not (isinstance(j, int) and 0 <= j < len(popups)):
            raise ValueError(
                f"`descriptions` keys must be pop-up indices in [0, {len(popups)}), "
                f"got {j!r}"
            )
        try:
            lo, hi = (np.asarray(b, float).reshape(-1) for b in box)
        except (TypeError, ValueError):
            lo = hi = np.zeros(0)
        if lo.shape != (dim,) or hi.shape != (dim,) or not np.all(lo <= hi):
            raise ValueError(
                f"`descriptions[{j}]` must be (lo, hi) of {dim} numbers with "
                f"lo <= hi, got {box!r}"
            )
        prior[j] = (lo, hi)
    cams = parse_cameras(scenario.sections.get("cameras"), source=scenario.name)
    rng = np.random.default_rng(seed)
    if speed_range is not None:
        lo_f, hi_f = (float(x) for x in speed_range)
        if not (0.0 < lo_f <= 1.0 <= hi_f and math.isfinite(hi_f)):
            raise ValueError(
                "`speed_range` must be (lo, hi) factors with 0 < lo <= 1 <= hi, "
                f"got {speed_range!r}"
            )
    if not arrival_tolerance_s > 0:
        raise ValueError(
            f"`arrival_tolerance_s` must be > 0, got {arrival_tolerance_s!r}"
        )
    equal = bool(scenario.options.equal_length)
    if initial is None:
        from .. import plan_swarm

        initial = plan_swarm(scenario, config=plan_config)
    elif isinstance(initial, str):
        if initial != "hermite":
            raise ValueError(
                f"`initial` must be None, 'hermite', a PlanResult or "
                f"(curves, segment_mask), got {initial!r}"
            )
        initial = hermite_plan(scenario)
    if hasattr(initial, "curves"):
        curves0, segm0 = initial.curves, np.asarray(initial.segment_mask)
    else:
        curves0, segm0 = initial
        segm0 = np.asarray(segm0)
    veh = scenario.vehicles
    n = len(veh)
    chains = [
        _Chain(
            jax.tree_util.tree_map(lambda a, i=i: a[i], curves0), segm0[i], 0.0, v.speed
        )
        for i, v in enumerate(veh)
    ]
    flown = [[] for _ in range(n)]
    camera = cams.camera()
    raw_cams = scenario.sections.get("cameras") or {}
    tilt_deg = cams.tilt_deg if "tilt_deg" in raw_cams else 0.0  # module docstring
    tilt = 0.0 if dim == 2 else math.radians(tilt_deg)
    sigma_b = cams.pixel_noise / cams.focal_px
    known = [ob for ob in scenario.obstacles]
    described: dict[int, tuple[np.ndarray, np.ndarray]] = dict(prior)
    spacing = sample_spacing(cams, veh, dim)
    bpts = [_boundary_points(p.obstacle, dim, spacing) for p in popups]
    events, replans, joins = [], [], []
    limits = [AvoidanceLimits.from_vehicle(v) for v in veh]
    now = 0.0
    dt = cams.interval_s
    bucket = 0
    retimings: list = []
    timing_note = ""

    def arrival(i):
        return chains[i].t0 + chains[i].length / chains[i].speed

    if max_events is not None and not (isinstance(max_events, int)
                                       and max_events >= 1):
        raise ValueError(
            f"`max_events` must be None or an int >= 1, got {max_events!r}"
        )
    # each pass handles one detection instant and moves `now` on by at least
    # one interval, so the loop ends when every vehicle has arrived
    passes = itertools.count() if max_events is None else range(max_events)
    for _ in passes:
        t_end = max(arrival(i) for i in range(n))
        t_first = now if not events else now + dt
        times = np.arange(t_first, t_end, dt) if popups else np.zeros(0)
        if times.size == 0:
            break
        # pad to a power-of-two bucket (repeat the last time): no recompiles
        n_t = times.size
        bucket = max(bucket, 1 << max(4, (n_t - 1).bit_length()))
        times = np.concatenate([times, np.full(bucket - n_t, times[-1])])
        seen = np.zeros((len(times), n, len(popups)), bool)
        vis_all = {}
        for i in range(n):
            c, fr = chains[i].frames(np.minimum(times, arrival(i)))
            for j, (pts, nrm) in enumerate(bpts):
                R, fov, above, below = map(
                    np.asarray, _in_view(camera, fr, tilt, c, pts)
                )
                facing = np.einsum("pd,tpd->tp", nrm, c[:, None] - pts[None]) > 0
                active = times >= popups[j].appears_at_s
                flying = times <= arrival(i)
                vis = fov & facing & active[:, None] & flying[:, None]
                # its surface goes on past the image's top (bottom) edge: its
                # top (bottom) is not seen
                on = facing & active[:, None]
                cut = np.stack([(above & on).any(-1), (below & on).any(-1)], -1)
                if j in described:
                    lo, hi = described[j]
                    p2 = pts[:, :dim]
                    inside = np.all((p2 >= lo - 1e-6) & (p2 <= hi + 1e-6), -1)
                    new = vis & ~inside[None]
                    seen[:, i, j] = new.sum(-1) >= 1
                else:
                    seen[:, i, j] = vis.sum(-1) >= 2
                vis_all[i, j] = (vis, c, R, cut)
        hit = np.flatnonzero(seen[:n_t].any(axis=(1, 2)))
        if hit.size == 0:
            break
        k = int(hit[0])
        now = float(times[k])
        for j in range(len(popups)):
            viewers = [i for i in range(n) if vis_all[i, j][0][k].sum() >= 1]
            if not seen[k, :, j].any():
                continue
            first = int(np.flatnonzero(seen[k, :, j])[0])
            pts = bpts[j][0]
            vis0, c0, R0, cut0 = vis_all[first, j]
            mask = vis0[k]
            truth = pts[mask]
            # single view: isotropic noise gps + range * pixel / f
            rng_m = np.linalg.norm(truth - c0[k], axis=-1)
            sig = cams.gps_noise + rng_m * sigma_b
            est = truth + sig[:, None] * rng.standard_normal(truth.shape)
            cov = np.eye(3) * float(np.mean(sig**2))
            # cooperative: the points another vehicle sees at the same instant
            coop = []
            for other in viewers:
                if other == first:
                    continue
                common = vis_all[other, j][0][k][mask]
                if common.sum() >= 2:
                    coop.append(other)
                    break
            if coop:
                sel = np.flatnonzero(common)
                cs = np.stack([c0[k], vis_all[coop[0], j][1][k]])
                tp = truth[sel]
                d = tp[:, None, :] - cs[None]
                d = d / np.linalg.norm(d, axis=-1, keepdims=True)
                d = d + sigma_b * rng.standard_normal(d.shape)
                cn = cs[None] + cams.gps_noise * rng.standard_normal((len(tp), 2, 3))
                tri_est, tri_cov = _triangulate_views(
                    cn, d, max(cams.gps_noise, 1e-6), max(sigma_b, 1e-9)
                )
                est[sel] = np.asarray(tri_est)
                cov = np.mean(np.asarray(tri_cov), 0)
            if dim == 2:
                est = est[:, :2]
            from ._describe import describe_obstacle

            desc = describe_obstacle(jnp.asarray(est), jnp.asarray(c0[k][:dim]),
                                     open_above=bool(cut0[k, 0]) and dim == 3,
                                     open_below=bool(cut0[k, 1]) and dim == 3)
            lo, hi = np.asarray(desc.lo), np.asarray(desc.hi)
            if j in described:
                lo = np.minimum(lo, described[j][0])
                hi = np.maximum(hi, described[j][1])
            described[j] = (lo, hi)
            events.append(
                {
                    "time_s": now,
                    "vehicle": veh[first].name,
                    "kind": "detected",
                    "obstacle": j,
                    "clearance": None,
                    "center": (0.5 * (lo + hi)).tolist(),
                    "radius": float(0.5 * np.linalg.norm(hi - lo)),
                    "lo": lo.tolist(),
                    "hi": hi.tolist(),
                    "covariance": np.asarray(cov).tolist(),
                    "cooperative": bool(coop),
                    "position": c0[k][:dim].tolist(),
                }
            )
        # conflicts: every vehicle whose remaining path comes too close
        from ..planning import Obstacle

        boxes = [
            Obstacle("box", min=tuple(lo), max=tuple(hi))
            for lo, hi in described.values()
        ]
        order = list(described.keys())
        replanned_now = []
        for i in range(n):
            if now >= arrival(i):
                continue
            _, rest = chains[i].cut(now)
            if not rest:
                continue
            seg = _stack_segments(rest)
            from ._describe import path_clearance

            los = jnp.asarray(np.stack([b.min for b in boxes]))
            his = jnp.asarray(np.stack([b.max for b in boxes]))
            clr = np.asarray(path_clearance(seg, jnp.ones(len(rest), bool), los, his))
            if not np.min(clr) < limits[i].safety_radius:
                continue
            p, u, kap, _, _ = chains[i].state(now)
            obstacles = known + boxes  # within the capacity (checked above)
            prim = len(obstacles) - len(boxes) + int(np.argmin(clr))
            tt = np.linspace(0.0, max(t_end - now, dt), others_samples)
            near = [m for m in range(n) if m != i and (
                altitudes is None or abs(altitudes[m] - altitudes[i])
                < limits[m].safety_radius + limits[i].safety_radius)]
            oth = [chains[m].positions(now + tt) for m in near]
            ors = [limits[m].safety_radius for m in near]
            res = replan_avoidance(
                FlightState(p, u, kap),
                veh[i].goal,
                obstacles,
                limits[i],
                method=method,
                primary=prim,
                others=np.stack(oth) if oth else None,
                others_radius=np.asarray(ors) if oth else None,
                times=tt if oth else None,
                others_speed=(
                    np.array([chains[m].speed for m in near]) if oth else None
                ),
                # what the others fly, not their bound: an initial plan
                # (e.g. the thesis' Hermite one) may break it
                others_max_curvature=(
                    np.array([max(chains[m].max_curvature(), 1e-9) for m in near])
                    if oth else None
                ),
                obstacle_capacity=obstacle_capacity,
                config=config,
            )
            flown_part, _ = chains[i].cut(now)
            flown[i].extend(flown_part)
            joins.append(_join_gaps(veh[i].name, p, u, kap, res))
            # fly at the speed the replan certified separation for (re-timed or not)
            chains[i] = _Chain(res.curves, res.segment_mask, now, limits[i].speed)
            replans.append(res)
            events.append(
                {
                    "time_s": now,
                    "vehicle": veh[i].name,
                    "kind": "replanned",
                    "obstacle": order[int(np.argmin(clr))],
                    "clearance": res.margins["clearance"] + limits[i].safety_radius,
                    "method": method,
                    "feasible": res.feasible,
                    "reason": res.reason,
                    "route": res.route,
                    "solve_time_s": res.solve_time_s,
                }
            )
            replanned_now.append(i)
        if equal and speed_range is not None and replanned_now:
            note = _retime(
                chains,
                flown,
                limits,
                veh,
                now,
                replanned_now,
                (lo_f, hi_f),
                arrival_tolerance_s,
                retimings,
            )
            timing_note = note or timing_note
    else:  # the cap ran out before the flight did: say so
        events.append(
            {
                "time_s": now,
                "vehicle": "",
                "kind": "perception-stopped",
                "obstacle": None,
                "clearance": None,
                "reason": f"max_events={max_events} detection instants handled; "
                "no later view was simulated",
            }
        )
    # finish: the rest of every chain is flown
    out = []
    for i in range(n):
        rest = [chains[i]._seg(j) for j in np.flatnonzero(chains[i].mask)]
        segs = flown[i] + rest
        path = _stack_segments(segs)
        out.append(path)
    # a pop-up counts from when it appears (where the vehicle is then on)
    flown_now = types.SimpleNamespace(names=tuple(v.name for v in veh),
                                      flown=tuple(out), retimings=tuple(retimings))
    pop_d = np.array([[_popup_clearance(scenario, flown_now, i, p, arrival(i))
                       for p in popups] for i in range(n)]).reshape(n, len(popups))
    mins = [min(_true_clearance(out[i], list(scenario.obstacles)),
                float(np.min(pop_d[i], initial=math.inf))) for i in range(n)]
    for j in range(len(popups)):
        if j in described:
            d = pop_d[:, j]
            i = int(np.argmin(d))
            events.append(
                {
                    "time_s": arrival(i),
                    "vehicle": veh[i].name,
                    "kind": "cleared",
                    "obstacle": j,
                    "clearance": float(d[i]),
                }
            )
    arr = np.array([arrival(i) for i in range(n)])
    ok = all(r.feasible for r in replans) and all(
        m >= lim.safety_radius for m, lim in zip(mins, limits, strict=False)
    )
    spread = float(arr.max() - arr.min())
    simultaneous = spread <= arrival_tolerance_s
    if simultaneous:
        timing_note = ""
    elif not timing_note:
        timing_note = (
            "equal_length is false: arrival times are reported only"
            if not equal
            else "speed_range is None: no re-timing"
            if speed_range is None
            else "no replan changed the arrival times (the initial plan's spread)"
        )
    return FlightResult(
        names=tuple(v.name for v in veh),
        flown=tuple(out),
        events=tuple(sorted(events, key=lambda e: e["time_s"])),
        replans=tuple(replans),
        joins=tuple(joins),
        arrival_times=arr,
        arrival_spread=spread,
        min_clearance=np.asarray(mins),
        feasible=bool(ok),
        speeds=np.array([c.speed for c in chains]),
        retimings=tuple(retimings),
        equal_length=equal,
        simultaneous=bool(simultaneous),
        arrival_tolerance_s=float(arrival_tolerance_s),
        timing_note=timing_note,
    )


def _retime(chains, flown, limits, veh, now, replanned, factors, tol, log):
    """Re-time every vehicle still flying so that all arrive together (module
    doc); returns ``""`` on success or when nothing needed changing, else why
    the arrival stays spread. Mutates ``chains``, ``flown``, ``limits``, ``log``."""
    n = len(chains)
    arrive = np.array([c.t0 + c.length / c.speed for c in chains])
    if float(arrive.max() - arrive.min()) <= tol:
        return ""
    flying = [i for i in range(n) if arrive[i] > now + 1e-9]
    if len(flying) < n:
        return (
            f"vehicle {veh[[i for i in range(n) if i not in flying][0]].name} has "
            "already arrived: simultaneous arrival cannot be restored"
        )
    lo_f, hi_f = factors
    rem = np.array([max(c.length - c.speed * (now - c.t0), 0.0) for c in chains])
    base = np.array([v.speed for v in veh])
    early = now + rem / (hi_f * base)  # fastest arrival of each vehicle
    late = now + rem / (lo_f * base)  # slowest
    a, b = float(early.max()), float(late.min())
    if a > b + 1e-12:
        worst = int(np.argmax(early))
        return (
            f"no common arrival time within the speed range {lo_f:g}..{hi_f:g} x "
            f"airspeed: {veh[worst].name} needs {a - now:.4g} s at its fastest, "
            f"{veh[int(np.argmin(late))].name} at most {b - now:.4g} s at its slowest"
        )
    # the detoured vehicles keep their speed where they can
    target = float(np.clip(np.max(arrive[replanned]), a, b))
    speeds = rem / (target - now)
    trial = [None] * n
    pieces = []
    for i in range(n):
        f, rest = chains[i].cut(now)
        if not rest:
            return f"vehicle {veh[i].name} is arriving: no re-timing"
        pieces.append((f, rest))
        trial[i] = _Chain(
            _stack_segments(rest), np.ones(len(rest), bool), now, speeds[i]
        )
    sep = _separation_margin(trial, limits, now, target)
    if sep < 0:
        return (
            f"re-timing to arrive at {target:.4g} s would break separation "
            f"(margin {sep:.3g} m): arrival times stay spread"
        )
    for i in range(n):
        if abs(speeds[i] - chains[i].speed) <= 1e-12 * chains[i].speed:
            continue
        log.append(
            {
                "time_s": float(now),
                "vehicle": veh[i].name,
                "speed_from": float(chains[i].speed),
                "speed_to": float(speeds[i]),
                "arrival_s": target,
            }
        )
        flown[i].extend(pieces[i][0])
        chains[i] = trial[i]
        limits[i] = dataclasses.replace(limits[i], speed=float(speeds[i]))
    return ""


def _separation_margin(chains, limits, t0, t1, num=4000):
    """Certified lower bound of ``min_t |p_i - p_j| - (Rs_i + Rs_j)`` over
    ``[t0, t1]`` for every pair (dense times, ``(V_i + V_j) h / 2`` gap)."""
    n = len(chains)
    if n < 2:
        return math.inf
    t = np.linspace(t0, t1, num)
    h = (t1 - t0) / (num - 1)
    pos = [c.positions(t) for c in chains]
    best = math.inf
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(pos[i] - pos[j], axis=-1)
            lip = chains[i].speed + chains[j].speed
            bound = float(np.min(0.5 * (d[1:] + d[:-1]))) - 0.5 * lip * h
            need = limits[i].safety_radius + limits[j].safety_radius
            best = min(best, bound - need)
    return best


def hermite_plan(scenario):
    """The thesis' chapter-2 initial paths: per vehicle the minimum-energy PH
    quintic Hermite interpolant with end derivatives ``chord * tangent``
    (planar: the best of four branches; spatial: free angles 0). Returns
    ``(curves (n, K=1), segment_mask (n, 1))``; no obstacles are considered."""
    from ._kernels import _segment

    p0 = np.array([v.start.position for v in scenario.vehicles])
    p1 = np.array([v.goal.position for v in scenario.vehicles])
    u0 = np.array([v.start.direction for v in scenario.vehicles])
    u1 = np.array([v.goal.direction for v in scenario.vehicles])
    ch = np.linalg.norm(p1 - p0, axis=-1, keepdims=True)
    c = _segment(
        jnp.asarray(p0), jnp.asarray(ch * u0), jnp.asarray(p1), jnp.asarray(ch * u1)
    )
    c = jax.tree_util.tree_map(lambda a: a[:, None], c)
    return c, np.ones((len(p0), 1), bool)


@jax.jit
def _start_curvature(curves):
    from ..planning._costs import end_curvature_vectors

    return end_curvature_vectors(curves)[0][0]


def _join_gaps(name, p, u, kap, res):
    cp = np.asarray(res.curves.control_points)
    p0 = cp[0, 0]
    d0 = 5.0 * (cp[0, 1] - cp[0, 0])
    k0 = np.asarray(_start_curvature(res.curves))
    return (
        name,
        float(np.linalg.norm(p0 - p)),
        float(np.linalg.norm(d0 / np.linalg.norm(d0) - u)),
        float(np.linalg.norm(k0 - kap)),
    )


#: Time step [s] of the dense positions a late pop-up's clearance is taken on.
POPUP_CLEARANCE_DT = 0.005


def _popup_clearance(scenario, res, i, popup, arrival):
    """Vehicle ``i``'s true clearance from a pop-up over its flight from when
    the pop-up appears (the whole path for one there from the start): dense
    timed positions (airspeed and re-timings, :func:`timed_positions`)."""
    if popup.appears_at_s <= 0.0:
        return _true_clearance(res.flown[i], [popup.obstacle])
    if popup.appears_at_s >= arrival:
        return math.inf
    from ._plots import timed_positions

    times = np.append(np.arange(popup.appears_at_s, arrival, POPUP_CLEARANCE_DT),
                      arrival)
    one = types.SimpleNamespace(names=res.names[i:i + 1], flown=res.flown[i:i + 1],
                                retimings=res.retimings)
    pts = timed_positions(types.SimpleNamespace(vehicles=scenario.vehicles[i:i + 1]),
                          one, times)[0]
    return _point_clearance(pts, [popup.obstacle])


def _point_clearance(pts, obstacles):
    """Smallest distance of points ``(P, dim)`` to exact obstacles (-1 inside
    a box)."""
    best = math.inf
    for ob in obstacles:
        if ob.is_ball:
            d = np.linalg.norm(pts - np.asarray(ob.center), axis=-1) - ob.radius
        else:
            lo, hi = np.asarray(ob.min), np.asarray(ob.max)
            d = np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0.0), axis=-1)
            inside = np.all((pts >= lo) & (pts <= hi), -1)
            d = np.where(inside, -1.0, d)
        best = min(best, float(d.min()))
    return best


def _true_clearance(path, obstacles, num=2000):
    """Smallest distance of a chain to exact obstacles (dense samples)."""
    if not obstacles:
        return math.inf
    t = np.linspace(0.0, 1.0, num).astype(path.dtype)
    pts = np.asarray(_evaluate(path, t)).reshape(-1, path.dim)
    return _point_clearance(pts, obstacles)
