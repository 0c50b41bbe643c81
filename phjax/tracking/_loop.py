"""The closed tracking loop (thesis ch. 7) as one ``lax.scan`` over acquisitions.

One scan step is one acquisition at ``t_k = k Δt`` for every UAV at once:

1. the target moves (:mod:`._target`); each live UAV's camera, mounted on the
   path frame at its current pose (exact RMF of a level path ``[t, ẑ×t, ẑ]``, or
   the thesis' Frenet frame, whose normal flips with the turn direction), looks
   for it: frustum and detection range (:func:`phjax.in_field_of_view`), pixel
   noise on the projection, GPS noise on the camera centre;
2. two or more detections: weighted least-squares triangulation with its
   covariance and gates (:func:`phjax.triangulate`); exactly one usable
   detection: the bearing ray is intersected with the known flat ground
   ``z = ground_z`` (the thesis' DEM route, first-order covariance); none: the
   filter only predicts; every fix is fused with the known ground height (the
   target drives on the flat ground: :func:`_on_ground`, 1 cm std), which
   removes the triangulation's depth error, mostly vertical, and through its
   correlations part of the horizontal one;
3. the constant-velocity Kalman filter predicts and updates (Joseph form,
   masked, :func:`phjax.kalman_update`);
4. each UAV plans an extension of two PH quintics through an intermediate pose
   from its current pose, curvature continuous (:mod:`._chase`), with the goal
   rule of the method, and flies ``V Δt`` of it (receding horizon: the unflown
   rest is replaced at the next acquisition, so every flown joint is a G² join);
   a lost target (the estimate's horizontal spread, ``sqrt(tr P_xy / 2)``, over
   the ground distance the narrowest camera half-angle reaches below the lowest
   UAV) is searched for: each live UAV aims at its own point of a ring about
   the estimate, the spread less that reach in radius, evenly spaced and
   turning (its points at half the slowest airspeed), instead of circling a
   stale estimate; while the target is tracked the ring is 0 and the aims are
   the estimate.

Everything is fixed-shape and masked (a failed UAV stays in the arrays and is
masked out of detections, coverage, separation and communication from its
failure time on); ``jax.vmap`` over Monte-Carlo runs (keys) lifts the episode.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import jax.random as jr

from .. import _aot
from .._numerics import safe_div, safe_norm, tied
from .._sharding import num_devices, replicate, shard
from ..geometry._curve import control_points_from_preimage
from ..perception._camera import (
    PinholeCamera,
    _bearing,
    _fov,
    _project,
    camera_pose_from_frame,
)
from ..perception._coverage import coverage_probability
from ..perception._kalman import constant_velocity_model, kalman_predict, kalman_update
from ..perception._triangulation import _triangulate
from ._chase import (
    _arc_end,
    _end_curvatures,
    _eval_w,
    _kappa_at,
    arc_plan,
    checked_max_curvature,
    flown_pieces,
    g2_chain,
    g2_extension,
    heading_vector,
    plan_end,
    plan_points,
    plan_pose,
    relax_plan,
    safe_atan2,
    segment_lengths,
)
from ._target import TargetModel, target_init, target_state, target_step

__all__ = ["METHODS", "ChaseParams", "TrackingProblem", "run_episodes"]

#: Chasing methods: the thesis' rule, the stand-off orbit, the tuned rule.
METHODS = ("thesis", "orbit", "gradient")


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["lead_time", "look_gain", "heading_gain", "mag_gain", "mag_floor",
                 "end_length", "orbit_radius", "look_in", "orbit_mix", "vis_weight",
                 "rule_bonus", "orbit_wide", "station_weight"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ChaseParams:
    """Chasing parameters (all ``()`` arrays; the gradient method tunes them).

    The intermediate pose of an extension is ``m = a − look_gain · ℓ h(ψm)`` with
    the aim point ``a = p̂ + lead_time · v̂`` (KF estimate), ``ℓ`` the ground
    distance from the UAV to the point its optical axis hits, and
    ``ψm = ψ + heading_gain · wrap(bearing(p → a) − ψ)``; the end pose is
    ``m + end_length · V Δt · h(ψm)`` with heading ``ψm``. Nominal derivative
    magnitudes are ``mag_gain · max(chord, mag_floor / κ_max)``. The thesis'
    rule is ``lead_time = look_gain = heading_gain = 0`` (end pose = estimate at
    the UAV's altitude, heading = start heading). ``orbit_radius`` [m] is the
    stand-off radius of the orbit rule (the ``"orbit"`` method, or any method
    with ``orbit_mix > 0.5``), whose goal headings are turned inwards by
    ``look_in`` [rad] so that the forward-looking camera keeps the centre ahead
    (0: the plain guidance field, whose tangent heading puts the target abeam,
    at the footprint's edge).

    Selection among the candidate bank (see :func:`_scored_bank`): a candidate's
    score is its pursuit of the rule's intermediate point, plus ``rule_bonus``
    for the rule's own G² extension, plus ``vis_weight`` times the fraction of
    its samples from which the filter's predicted target is in view (not for
    ``"orbit"``). ``rule_bonus`` large and ``vis_weight = 0``: the rule whenever
    its extension passes the curvature screen. Inside the ``vis_weight`` term,
    ``station_weight`` (station keeping against a fast target) subtracts
    ``station_weight · min(|v̂|²/V², 1) · d / (V · 2 s)``, with ``d`` the distance
    at the plan's end between the target predicted there and the point the
    optical axis hits (``ℓ`` ahead of the UAV): among plans that keep the target
    in view it prefers the one that stays over it, so a UAV only somewhat
    faster than its target weaves instead of overflying it and losing it in the
    turn back (not while the swarm orbits, ``orbit_wide``). These act through
    a discrete choice, so they are not tuned by gradient.

    ``orbit_wide > 0.5`` switches the swarm to the orbit rule (keeping the
    method's selection) when every UAV turns too wide to chase: its turning
    diameter ``2/κ_max`` is at least :data:`WIDE_FRACTION` of its camera's
    along-track ground footprint, so that the turn after an overflight takes
    the target out of view (:func:`wide_turning`); the orbit radius is then
    capped to fit across the footprint, ``min(orbit_radius, 0.75 W)`` but at
    least ``1.2/κ_max``.
    """

    lead_time: jax.Array
    look_gain: jax.Array
    heading_gain: jax.Array
    mag_gain: jax.Array
    mag_floor: jax.Array
    end_length: jax.Array
    orbit_radius: jax.Array
    look_in: jax.Array
    orbit_mix: jax.Array
    vis_weight: jax.Array
    rule_bonus: jax.Array
    orbit_wide: jax.Array
    station_weight: jax.Array

    @classmethod
    def create(cls, *, lead_time=0.0, look_gain=0.0, heading_gain=0.0, mag_gain=1.0,
               mag_floor=3.0, end_length=2.0, orbit_radius=30.0, look_in=0.0,
               orbit_mix=0.0, vis_weight=0.0, rule_bonus=1e3, orbit_wide=0.0,
               station_weight=0.0, dtype=None):
        dt = jnp.result_type(float) if dtype is None else dtype
        vals = dict(lead_time=lead_time, look_gain=look_gain, heading_gain=heading_gain,
                    mag_gain=mag_gain, mag_floor=mag_floor, end_length=end_length,
                    orbit_radius=orbit_radius, look_in=look_in, orbit_mix=orbit_mix,
                    vis_weight=vis_weight, rule_bonus=rule_bonus,
                    orbit_wide=orbit_wide, station_weight=station_weight)
        return cls(**{k: jnp.asarray(v, dt) for k, v in vals.items()})

    def to_dict(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["start", "heading", "start_curvature", "altitude", "speed",
                 "max_curvature", "max_torsion", "safety_radius", "fail_time",
                 "camera", "tilt", "pixel_sigma", "gps_sigma", "dt", "comm_range",
                 "ground_z", "accel_psd", "init_sigma", "init_velocity_sigma",
                 "soft_tau", "target", "disc", "disc_on", "rect", "rect_on",
                 "disc_pop", "rect_pop", "pop_pts", "pop_nrm", "pop_from",
                 "pop_planar", "pop_told"],
    meta_fields=["num_steps", "frame", "newton_iters"],
)
@dataclasses.dataclass(frozen=True)
class TrackingProblem:
    """Fixed-shape arrays of one tracking scenario (``agent`` axis ``N``).

    Attributes:
        start: UAV start positions ``(N, 2)`` [m]; heading ``(N,)`` [rad];
            start_curvature ``(N,)`` [1/m] signed curvature of the incoming
            path at the start (0: straight; the flown path is G² there);
            altitude ``(N,)`` [m] (constant in flight).
        speed: airspeeds ``(N,)`` [m/s]; max_curvature, max_torsion ``(N,)``
            [1/m]; safety_radius ``(N,)`` [m].
        fail_time: ``(N,)`` [s] time each UAV drops out (``inf``: never).
        camera: the shared :class:`~phjax.PinholeCamera`; tilt [rad] ``()``.
        pixel_sigma [px], gps_sigma [m]: noise standard deviations ``()``.
        dt: acquisition interval [s]; comm_range ``R_c`` [m]; ground_z [m].
        accel_psd: CWNA intensity of the filter [m²/s³]; init_sigma,
            init_velocity_sigma: prior std of position [m] and velocity [m/s].
        soft_tau: smoothing width of the soft field of view (tuning only).
        target: :class:`TargetModel`.
        disc, disc_on: obstacles as each UAV sees them at its altitude, discs
            ``(N, M, 3)`` (centre x, y and radius [m]: a sphere's slice, a
            circle's footprint) and which are there ``(N, M)``; rect, rect_on:
            rectangles ``(N, B, 4)`` (x_lo, y_lo, x_hi, y_hi) and ``(N, B)``.
            The chase keeps ``Rs`` from them (:func:`_obstacle_clear`).
        disc_pop, rect_pop: ``(N, M)``, ``(N, B)`` int, the pop-up each slice
            belongs to (-1: a mapped obstacle, always kept clear of); a pop-up's
            slices count from the step a camera first sees it.
        pop_pts, pop_nrm: pop-ups' surface samples and outward normals
            ``(P, S, 3)`` (zero normal: padding, never seen); pop_from ``(P,)``
            [s] when each appears; pop_planar ``(P,)``: a prism of a planar
            mission (its samples and the camera in the plane ``z = 0``). A
            pop-up is seen when two of its samples facing a live UAV are
            inside the field of view and range of a level obstacle camera
            looking where the UAV flies (:func:`_popup_views`); pop_told
            ``(P,)``: located by another vehicle, known from ``pop_from``
            whether seen or not.
        num_steps: acquisitions per episode (static); frame: ``"rmf"`` or
            ``"frenet"`` (static); newton_iters: Gauss–Newton steps of the rule's
            G² solve (static; 0: nominal magnitudes, the plan made G² by
            :func:`g2_chain` alone).
    """

    start: jax.Array
    heading: jax.Array
    start_curvature: jax.Array
    altitude: jax.Array
    speed: jax.Array
    max_curvature: jax.Array
    max_torsion: jax.Array
    safety_radius: jax.Array
    fail_time: jax.Array
    camera: PinholeCamera
    tilt: jax.Array
    pixel_sigma: jax.Array
    gps_sigma: jax.Array
    dt: jax.Array
    comm_range: jax.Array
    ground_z: jax.Array
    accel_psd: jax.Array
    init_sigma: jax.Array
    init_velocity_sigma: jax.Array
    soft_tau: jax.Array
    target: TargetModel
    disc: jax.Array
    disc_on: jax.Array
    rect: jax.Array
    rect_on: jax.Array
    disc_pop: jax.Array
    rect_pop: jax.Array
    pop_pts: jax.Array
    pop_nrm: jax.Array
    pop_from: jax.Array
    pop_planar: jax.Array
    pop_told: jax.Array
    num_steps: int = 100
    frame: str = "rmf"
    newton_iters: int = 10

    @property
    def num_agents(self) -> int:
        return int(self.start.shape[0])

    def replace(self, **kw) -> TrackingProblem:
        return dataclasses.replace(self, **kw)


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))  # |(sin, cos)| = 1: safe


def _path_frame(psi, kappa, frame):
    """``F = [t u w]`` of a level path: RMF ``[t, ẑ×t, ẑ]`` or Frenet ``[t, n, b]``."""
    t = jnp.stack([jnp.cos(psi), jnp.sin(psi), jnp.zeros_like(psi)], -1)
    left = jnp.stack([-jnp.sin(psi), jnp.cos(psi), jnp.zeros_like(psi)], -1)
    up = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], psi.dtype), t.shape)
    if frame == "frenet":
        s = jnp.where(kappa < 0, -1.0, 1.0)[..., None]  # κ = 0: the RMF
        left, up = s * left, s * up
    return jnp.stack([t, left, up], -1)


def _ground_fix(c, d, ground_z, sp2, sb2):
    """Intersection of the ray ``c + λ d`` with ``z = ground_z`` and its covariance."""
    dt = c.dtype
    dz = d[2]
    ok = dz < -0.05
    dzs = jnp.where(ok, dz, -1.0)
    lam = (ground_z - c[2]) / dzs
    q = c + lam * d
    ez = jnp.asarray([0.0, 0.0, 1.0], dt)
    A = jnp.eye(3, dtype=dt) - jnp.outer(d, ez) / dzs  # dq/dc
    P = jnp.eye(3, dtype=dt) - jnp.outer(d, d)
    cov = sp2 * A @ A.T + sb2 * lam**2 * A @ P @ A.T
    cov = 0.5 * (cov + cov.T) + jnp.diag(jnp.asarray([1e-6, 1e-6, 1e-2], dt))
    return q, cov, ok & (lam > 0)


def _on_ground(z, Rz, ground_z, var):
    """Fuse a 3D fix ``(z, Rz)`` with the known ground height (the target is on
    the flat ground ``z = ground_z``, height std ``sqrt(var)``): the Gaussian
    conditioning ``z' = z + k (g − z₃)``, ``R' = Rz − k e₃ᵀ Rz``,
    ``k = Rz e₃ / (Rz₃₃ + var)``. The horizontal parts gain through the fix's
    correlations (a triangulated point's depth error is mostly vertical)."""
    k = Rz[:, 2] / (Rz[2, 2] + var)
    z2 = z + k * (ground_z - z[2])
    R2 = Rz - jnp.outer(k, Rz[2, :])
    return z2, 0.5 * (R2 + R2.T)


#: A UAV turns "wide" (``ChaseParams.orbit_wide``) when its turning diameter is
#: at least this fraction of its camera's along-track ground footprint.
WIDE_FRACTION = 0.55


def footprint(pb):
    """Along-track length ``Lf`` and across-track half-width ``W`` [m] of the
    camera's ground footprint (flat ground, level flight, principal point at
    the image centre): ``Lf = h (cot(ζ − φ) − cot(ζ + φ))`` with ``φ`` the
    half field of view along the image's y axis (along track), ``∞`` when
    ``ζ ≤ φ`` (the footprint reaches the horizon); ``W = h tan(φx) / sin ζ``
    at the optical axis."""
    cam = pb.camera
    h = pb.altitude - pb.ground_z
    phi = jnp.arctan(0.5 * cam.height / cam.K[1, 1])
    phx = jnp.arctan(0.5 * cam.width / cam.K[0, 0])
    z = pb.tilt
    ahead = z - phi
    cot = lambda a: jnp.cos(a) / jnp.sin(a)  # noqa: E731
    safe = jnp.where(ahead > 1e-3, ahead, 1.0)
    Lf = jnp.where(ahead > 1e-3, h * (cot(safe) - cot(z + phi)), jnp.inf)
    return Lf, h * jnp.tan(phx) / jnp.maximum(jnp.sin(z), 1e-3)


def wide_turning(pb):
    """Whether the UAVs of ``pb`` turn too wide to chase: a turning diameter
    ``2/κ_max >=`` :data:`WIDE_FRACTION` ``· Lf`` (:func:`footprint`), on a
    footprint that holds at least four acquisition steps ``Lf >= 4 V Δt`` (on a
    smaller one the orbit's coarse steps lose the target: at 20-25 m altitude
    it covered worse than the chase)."""
    Lf, _ = footprint(pb)
    return (2.0 / pb.max_curvature >= WIDE_FRACTION * Lf) & (
        Lf >= 4.0 * pb.speed * pb.dt)


def _orbit_goal(aim, vel, p, V, horizon, R):
    """Two poses ahead on the Lyapunov guidance vector field of radius ``R``
    around ``aim``."""

    def field(r):
        rho2 = jnp.sum(r * r)
        rho = jnp.sqrt(rho2 + 1e-12)
        u = -(rho2 - R * R) * r / rho + 2.0 * R * jnp.stack([-r[1], r[0]])
        return u / (rho2 + R * R)

    def sub(x, _):
        return x + (horizon / 8.0) * V * field(x), None

    x0 = p - aim
    xm, _ = jax.lax.scan(sub, x0, None, length=4)
    xe, _ = jax.lax.scan(sub, xm, None, length=4)
    vm = V * field(xm) + vel
    ve = V * field(xe) + vel
    m = xm + aim + vel * 0.5 * horizon
    e = xe + aim + vel * horizon
    return m, safe_atan2(vm[1], vm[0]), e, safe_atan2(ve[1], ve[0])


def _goal(orbit, params, est, p, psi, sub, look, wide):
    """Intermediate and end pose plus nominal magnitudes for one UAV: the chase
    rule's, or (``orbit`` true, an array so that all methods share a compile;
    or ``wide``, the swarm turns too wide to chase) the stand-off orbit's."""
    V, dt, kmax = sub.speed, sub.dt, sub.max_curvature
    aim = est[:2] + params.lead_time * est[3:5]
    floor = params.mag_floor / kmax
    D = params.end_length * V * dt
    _, W = footprint(sub)
    R = jnp.where(wide, jnp.maximum(jnp.minimum(params.orbit_radius, 0.75 * W),
                                    1.2 / kmax), params.orbit_radius)
    om, opsim, oe, opsie = _orbit_goal(aim, est[3:5], p, V, 2.0 * D / V, R)
    opsim, opsie = opsim + params.look_in, opsie + params.look_in  # CCW field
    orbit = orbit | (params.orbit_mix > 0.5) | wide
    diff = aim - p
    bearing = safe_atan2(diff[1], diff[0])
    psim = psi + params.heading_gain * _wrap(bearing - psi)
    m = aim - params.look_gain * look * heading_vector(psim)
    psie = psim
    e = m + D * heading_vector(psim)
    m, psim = jnp.where(orbit, om, m), jnp.where(orbit, opsim, psim)
    e, psie = jnp.where(orbit, oe, e), jnp.where(orbit, opsie, psie)
    chord = safe_norm(m - p)
    chord2 = safe_norm(e - m)
    g = params.mag_gain
    lam = jnp.stack([g * jnp.maximum(chord, floor), g * jnp.maximum(chord, floor),
                     jnp.maximum(chord2, floor)])
    return m, psim, e, psie, lam


def _piece_curvature(pre, nodes):
    """Signed curvature of planar segments ``(..., 3, 2)`` at ``nodes`` ``(M,)``."""
    t = nodes
    u = 1.0 - t
    w0, w1, w2 = (pre[..., j, None, :] for j in range(3))
    w = (u * u)[:, None] * w0 + (2 * u * t)[:, None] * w1 + (t * t)[:, None] * w2
    dw = 2.0 * (u[:, None] * (w1 - w0) + t[:, None] * (w2 - w1))
    n2 = jnp.sum(w * w, -1)
    return safe_div(2.0 * (w[..., 0] * dw[..., 1] - w[..., 1] * dw[..., 0]), n2 * n2)


#: Pair statistics (``min_sep``, ``min_dist``) of a step without two live UAVs.
NO_PAIR = 1e9


def _pairs(c, alive, rs):
    n = c.shape[0]
    diff = c[:, None, :] - c[None, :, :]
    dist = safe_norm(diff)
    pair = jnp.triu(jnp.ones((n, n), bool), 1) & alive[:, None] & alive[None, :]
    need = rs[:, None] + rs[None, :]
    big = jnp.asarray(NO_PAIR, c.dtype)
    min_sep = jnp.min(jnp.where(pair, dist - need, big))
    min_d = jnp.min(jnp.where(pair, dist, big))
    max_d = jnp.max(jnp.where(pair, dist, 0.0))
    return dist, pair, need, min_sep, min_d, max_d


#: Variance [m²] of the known ground height fused with every fix (1 cm std).
GROUND_VAR = 1e-4
#: Turn primitives of the candidate bank: end curvatures as fractions of κ_max.
ARC_FRACTIONS = (-0.85, -0.5, -0.2, 0.0, 0.2, 0.5, 0.85)
#: Distance scale of the station-keeping term (:class:`ChaseParams`), as the
#: time the UAV flies it [s] (four acquisition steps at the built-ins' 0.5 s).
STATION_SCALE_S = 2.0
#: Relative margin of the in-loop curvature screen below κ_max.
SCREEN_MARGIN = 5e-3


def _bernstein5(ts, dtype):
    from math import comb

    t = jnp.asarray(ts, dtype)
    return jnp.stack([comb(5, k) * (1 - t) ** (5 - k) * t**k for k in range(6)], -1)


def _candidates(orbit, params, pb, est, p, psi, kappa, look, wide):
    """The candidate bank of one UAV: ``(pre (K, 2, 3, 2), starts (K, 2, 2),
    goal point (2,))``, every plan exactly G² at ``(p, ψ, κ)``.

    Candidate 0 is the method's goal extension (the damped Gauss–Newton G²
    solve of :func:`g2_extension` towards the rule's intermediate and end
    poses), then one turn primitive per :data:`ARC_FRACTIONS` (:func:`arc_plan`),
    last the relaxing fallback (:func:`relax_plan`, feasible by construction).
    """
    V, dt, kmax = pb.speed, pb.dt, pb.max_curvature
    m, psim, e, psie, lam = _goal(orbit, params, est, p, psi, pb, look, wide)
    pg, _, _ = g2_extension(p, psi, kappa, m, psim, e, psie, lam, iters=pb.newton_iters)
    pg, sg = g2_chain(p, pg, kappa)
    step = V * dt
    fr = jnp.asarray(ARC_FRACTIONS, p.dtype)
    pa, sa = jax.vmap(lambda c: arc_plan(p, psi, kappa, c * kmax, 1.5 * step,
                                         3.0 * step))(fr)
    pf, sf = relax_plan(p, psi, kappa, 1.5 * step)
    pre = jnp.concatenate([pg[None], pa, pf[None]])
    starts = jnp.concatenate([sg[None], sa, sf[None]])
    return pre, starts, m


def _predicted_visibility(pb, pre, starts, est, nodes, frame):
    """Fraction of plan samples ``(K, 2·len(nodes))`` from which the camera sees
    the target predicted by the filter (constant velocity) at that time."""
    cam = pb.camera
    B = _bernstein5(nodes, pre.dtype)  # (J, 6)
    cp = jax.vmap(jax.vmap(control_points_from_preimage))(starts, pre)  # (K,2,6,2)
    pos = jnp.einsum("jk,cskd->csjd", B, cp)
    w, _ = jax.vmap(jax.vmap(jax.vmap(_eval_w, (None, 0)), (0, None)), (0, None))(
        pre, jnp.asarray(nodes, pre.dtype))  # (K, 2, J, 2)
    r1 = jnp.stack([w[..., 0] ** 2 - w[..., 1] ** 2, 2 * w[..., 0] * w[..., 1]], -1)
    head = safe_atan2(r1[..., 1], r1[..., 0])
    L = segment_lengths(pre)  # (K, 2)
    t = jnp.asarray(nodes, pre.dtype)
    s = jnp.stack([L[:, :1] * t, L[:, :1] + L[:, 1:] * t], 1)  # (K, 2, J)
    tau = s / pb.speed
    X = est[:3] + tau[..., None] * est[3:6]
    X = X.at[..., 2].set(pb.ground_z)
    c = jnp.concatenate([pos, jnp.broadcast_to(pb.altitude, pos.shape[:-1])[..., None]],
                        -1)
    kap = jnp.zeros_like(head) if frame == "rmf" else jax.vmap(jax.vmap(
        jax.vmap(_kappa_at_t, (None, 0)), (0, None)), (0, None))(pre, t)
    R = camera_pose_from_frame(_path_frame(head, kap, frame), pb.tilt)
    vis = _fov(cam, R, c, X, pb.soft_tau, jnp.asarray(10.0, pre.dtype), soft=False)
    return jnp.mean(vis.astype(pre.dtype), (-1, -2))


def _kappa_at_t(pre, t):
    return _kappa_at(pre, t)


#: Times at which the separation of the UAVs' chosen plans is checked, as
#: fractions of the acquisition interval (a plan is clipped at its end): the
#: flown interval and two more, room to turn away before a conflict (with the
#: flown interval alone, UAVs closing on one point had no way out left).
SEPARATION_TIMES = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
#: Extra separation kept beyond the sum of safety radii, as a fraction of the
#: two UAVs' summed step lengths ``(V_i + V_j) Δt`` (room for the next replan).
SEPARATION_BUFFER = 0.2
#: Sweeps of the UAVs' choice (:func:`_choose`).
SEPARATION_SWEEPS = 2
#: Communication-range look-ahead of the UAVs' choice (:func:`_choose`): a
#: candidate whose plan keeps a pair within ``R_c`` (less the buffer) by less
#: than the distance the two can open in this many intervals,
#: ``(V_i + V_j) Δt``, loses up to :data:`COMM_WEIGHT` of its score (linearly,
#: all of it at the limit), so that the pair turns back before no candidate
#: keeps the range. Nothing changes while the range does not bind.
COMM_LOOKAHEAD = 2.0
COMM_WEIGHT = 20.0


def _scored_bank(orbit, params, pb, wide, known, est, p, psi, kappa, look, i_v):
    """The candidate bank of one UAV with its scores (``-inf`` where the
    curvature screen fails; the relaxing fallback always passes), the screened
    ``max |κ|`` and the plans' positions at :data:`SEPARATION_TIMES`
    ``(K, S, 2)``. ``wide``: the swarm orbits (:func:`wide_turning`); ``known``
    ``(P,)``: the pop-ups seen so far."""
    sub = _agent(pb, i_v)
    pre, starts, m = _candidates(orbit, params, sub, est, p, psi, kappa, look, wide)
    K = pre.shape[0]
    # screen what can be flown this interval: segment A, and B when A is shorter
    # than V Δt (the rest of the plan is replaced at the next acquisition)
    kseg = jax.vmap(jax.vmap(checked_max_curvature))(pre)  # (K, 2)
    lens = segment_lengths(pre)
    step = sub.speed * sub.dt
    kchk = jnp.maximum(kseg[:, 0], jnp.where(lens[:, 0] < step, kseg[:, 1], 0.0))
    kmax = sub.max_curvature
    thr = jnp.maximum(kmax * (1.0 - SCREEN_MARGIN), jnp.abs(kappa))
    total = jnp.sum(lens, -1)
    ok = (kchk <= thr) & (total >= 1.02 * sub.speed * sub.dt) & jnp.isfinite(kchk)
    ok = ok.at[K - 1].set(True)
    # pursuit of the rule's intermediate point by the plan's end pose
    ends = jax.vmap(lambda pr, st: plan_end(pr, st))(pre, starts)
    e, he = ends[0], ends[1]
    to_m = m - e
    dist = safe_norm(to_m) / (safe_norm(m - p) + sub.speed * sub.dt)
    herr = jnp.abs(_wrap(safe_atan2(to_m[:, 1], to_m[:, 0]) - he)) / jnp.pi
    score = -dist - 0.5 * herr
    score = score.at[0].add(params.rule_bonus)
    score = score.at[K - 1].add(-10.0)
    vis = _predicted_visibility(sub, pre, starts, est, (1 / 3, 2 / 3, 1.0), pb.frame)
    # terminal term: at the plan's end the predicted target lies comfortably
    # ahead (forward offset in [ℓ/4, 2ℓ], lateral within ℓ, ℓ the look distance),
    # so that the next plans can keep it in view instead of overflying it
    tau = total / sub.speed
    rel = est[:2] + tau[:, None] * est[3:5] - e
    hv = heading_vector(he)
    fwd = jnp.sum(rel * hv, -1)
    lat = jnp.abs(rel[:, 0] * hv[:, 1] - rel[:, 1] * hv[:, 0])
    good = (fwd >= 0.25 * look) & (fwd <= 2.0 * look) & (lat <= look)
    vis = vis + good.astype(vis.dtype)
    # station keeping (ChaseParams): the target predicted at the plan's end
    # against the point the optical axis hits, weighted by the target's speed
    # relative to the UAV's (a slow target is circled over anyway)
    vt = est[3:5]
    ratio2 = jnp.minimum(jnp.sum(vt * vt) / (sub.speed * sub.speed), 1.0)
    off = safe_norm(rel - look * hv) / (STATION_SCALE_S * sub.speed)
    vis = vis - jnp.where(wide, 0.0, params.station_weight * ratio2) * off
    score = score + jnp.where(orbit, 0.0, params.vis_weight) * vis
    s = step * jnp.asarray(SEPARATION_TIMES, pre.dtype)
    pts = jax.vmap(plan_points, (0, 0, None))(pre, starts, s)
    # obstacles: a candidate is safe when its next steps keep Rs (plus half the
    # sample spacing) from every one and an escape stays open after the step
    # it flies: the hardest turn primitive to one side (:func:`_escapes`)
    # keeps them too, so the UAV can always circle clear. When none is safe,
    # the least violation flies.
    sg = jax.lax.stop_gradient
    clear = _obstacle_clear(pb, i_v, sg(pts), known)
    need = pb.safety_radius[i_v] + 0.5 * step * SEPARATION_TIMES[0]
    escape = _escapes(pb, i_v, sg(pre), sg(starts), step, need, known)
    r = 1.0 / (ARC_FRACTIONS[-1] * kmax)
    left = sg(heading_vector(he + 0.5 * jnp.pi))  # (K, 2)
    side = jnp.asarray([1.0, -1.0], pre.dtype)[None, :, None]
    centres = sg(e)[:, None] + side * r * left[:, None]  # (K, 2, 2)
    circle = _obstacle_clear(pb, i_v, centres.reshape(2 * K, 1, 2), known) - r
    loiter = jnp.max(circle.reshape(K, 2), -1) - pb.safety_radius[i_v]
    viol = jnp.minimum(jnp.minimum(clear - need, escape), loiter)
    score = jnp.where(viol >= 0, score, -1000.0 + 10.0 * jnp.maximum(viol, -50.0))
    score = jnp.where(ok, sg(score), -jnp.inf)
    return pre, starts, score, kchk, jax.lax.stop_gradient(pts)


def _escapes(pb, i, pre, starts, step, need, known):
    """Per candidate plan ``(K,)``, the margin [m] (``>= 0``: open) of the
    better of two escapes from its pose after one step ``(p1, ψ1, κ1)``: the
    hardest turn primitive to that side, its curvature eased from ``κ1`` to
    ``±0.85 κmax`` over 1.5 steps (the arcs of the mean curvatures, sampled
    at half and the whole ease, keep ``need``), then held on its circle
    (keeping ``Rs``); ``inf`` without obstacles. The primitive is in the next
    step's bank, so an open escape stays flyable."""
    kmax = pb.max_curvature[i]
    p1, h1, k1 = jax.vmap(plan_pose, (0, 0, None))(pre, starts, step)  # (K, 2), (K,)
    ease = 1.5 * step
    c = jnp.asarray([1.0, -1.0], pre.dtype) * ARC_FRACTIONS[-1] * kmax  # (2,)

    arc = jax.vmap(_arc_end, (0, 0, 0, None))

    def side(cs):
        mid, _ = arc(p1, h1, 0.25 * (3.0 * k1 + cs), 0.5 * ease)
        end, he = arc(p1, h1, 0.5 * (k1 + cs), ease)
        centre = end + heading_vector(he + jnp.sign(cs) * 0.5 * jnp.pi) / jnp.abs(cs)
        on_way = _obstacle_clear(pb, i, jnp.stack([mid, end], 1), known) - need
        ring = (_obstacle_clear(pb, i, centre[:, None], known) - 1.0 / jnp.abs(cs)
                - pb.safety_radius[i])
        return jnp.minimum(on_way, ring)

    return jnp.maximum(side(c[0]), side(c[1]))


def _obstacle_clear(pb, i, pts, known):
    """Least distance [m] of the points ``(K, S, 2)`` from UAV ``i``'s obstacle
    slices (discs: to the rim; rectangles: Euclidean, 0 inside) that are there
    and mapped or seen (``known`` ``(P,)``: the pop-ups seen so far), per
    candidate ``(K,)``; ``inf`` without obstacles."""
    disc, rect = pb.disc[i], pb.rect[i]
    seen = jnp.concatenate([jnp.ones(1, bool), known])  # index 0: mapped
    q = pts[..., None, :]  # (K, S, 1, 2)
    dd = safe_norm(q - disc[:, :2]) - disc[:, 2]  # (K, S, M)
    dd = jnp.where(pb.disc_on[i] & seen[pb.disc_pop[i] + 1], dd, jnp.inf)
    gap = jnp.maximum(jnp.maximum(rect[:, :2] - q, q - rect[:, 2:]), 0.0)
    dr = jnp.where(pb.rect_on[i] & seen[pb.rect_pop[i] + 1], safe_norm(gap),
                   jnp.inf)  # (K, S, B)
    return jnp.minimum(jnp.min(dd, (-1, -2)), jnp.min(dr, (-1, -2)))


def _popup_views(pb, psi, kappa, c, alive, t):
    """Which live UAV sees which appeared pop-up at time ``t`` ``(N, P)``: two
    of its samples facing the camera inside the field of view and range of a
    level obstacle camera looking where the UAV flies (the avoidance stage's;
    the tracking camera looks down at the target), centres ``c`` ``(N, 3)``
    (a planar pop-up: in the plane ``z = 0`` of its samples)."""
    cam, dt = pb.camera, c.dtype
    pts, nrm = pb.pop_pts[None], pb.pop_nrm[None]  # (1, P, S, 3)
    zr = jnp.asarray(10.0, dt)
    R0 = camera_pose_from_frame(_path_frame(psi, kappa, pb.frame),
                                jnp.zeros((), dt))[:, None, None]
    flat = c.at[:, 2].set(0.0)
    cb = jnp.where(pb.pop_planar[None, :, None, None], flat[:, None, None],
                   c[:, None, None])  # (N, P, 1, 3)
    vis = _fov(cam, R0, cb, pts, pb.soft_tau, zr, soft=False)
    facing = jnp.sum(nrm * (cb - pts), -1) > 0
    seen = jnp.sum((vis & facing).astype(jnp.int32), -1) >= 2  # (N, P)
    return seen & alive[:, None] & (t >= pb.pop_from)


def _choose(pb, score, pts, alive, force):
    """One candidate per UAV, in index order: the best-scored among those that
    keep ``Rs_i + Rs_j`` plus a buffer (:data:`SEPARATION_BUFFER`) from every
    alive UAV already chosen, and stay within the communication range ``R_c``
    less the buffer of each, at every one of :data:`SEPARATION_TIMES` (3D
    distance: the UAVs fly at their own altitudes; every pair within ``R_c``,
    stricter than a connected network); when none does, the screened
    candidate that violates least; among those that do, a plan that keeps the
    range by little is scored down (:data:`COMM_LOOKAHEAD`).
    :data:`SEPARATION_SWEEPS` sweeps
    (Gauss–Seidel): from the second on, each UAV re-chooses against every other
    UAV's latest choice, so the first ones give way too. ``force >= 0``
    replays a recorded choice. Returns ``(N,)`` indices and whether each UAV
    had a candidate meeting both."""
    N = score.shape[0]
    p3 = jnp.concatenate([pts, jnp.broadcast_to(
        pb.altitude[:, None, None, None], pts.shape[:-1] + (1,))], -1)  # (N,K,S,3)
    buffer = SEPARATION_BUFFER * (pb.speed[:, None] + pb.speed[None, :]) * pb.dt
    need = pb.safety_radius[:, None] + pb.safety_radius[None, :] + buffer
    reach = pb.comm_range - buffer  # every pair within the communication range
    ahead = COMM_LOOKAHEAD * (pb.speed[:, None] + pb.speed[None, :]) * pb.dt

    def one(carry, i):
        sel, done = carry  # (N, S, 3) chosen plans' positions, (N,) chosen yet
        d = safe_norm(p3[i][:, None] - sel[None])  # (K, N, S)
        comm = reach[i] - jnp.max(d, -1)  # (K, N)
        margin = jnp.minimum(jnp.min(d, -1) - need[i], comm)
        other = done & alive & (jnp.arange(N) != i)
        worst = jnp.min(jnp.where(other, margin, jnp.inf), -1)  # (K,)
        lim = jnp.maximum(ahead[i], 1e-9)  # (N,); 0 for hovering test UAVs
        close = jnp.max(jnp.where(other, jnp.clip((lim - comm) / lim, 0.0, 1.0),
                                  0.0), -1)  # (K,)
        ok = jnp.isfinite(score[i])
        safe = ok & (worst >= 0)
        pref = jnp.where(safe, score[i] - COMM_WEIGHT * close, -jnp.inf)
        k = jnp.where(jnp.any(safe), jnp.argmax(pref),
                      jnp.argmax(jnp.where(ok, worst, -jnp.inf)))
        k = jnp.where(force[i] >= 0, force[i], k)
        return (sel.at[i].set(p3[i, k]), done.at[i].set(True)), (k, jnp.any(safe))

    init = (jnp.zeros(p3.shape[:1] + p3.shape[2:], p3.dtype), jnp.zeros(N, bool))
    order = jnp.concatenate([jnp.arange(N)] * SEPARATION_SWEEPS)
    _, (k, safe) = jax.lax.scan(one, init, order)
    return jax.lax.stop_gradient(k[-N:]), safe[-N:]


def _agent(pb, i):
    """Per-UAV scalars of a problem (speed, dt, κ_max, altitude) as a light view."""
    return _AgentView(speed=pb.speed[i], dt=pb.dt, max_curvature=pb.max_curvature[i],
                      altitude=pb.altitude[i], camera=pb.camera, tilt=pb.tilt,
                      soft_tau=pb.soft_tau, ground_z=pb.ground_z,
                      newton_iters=pb.newton_iters, frame=pb.frame)


@dataclasses.dataclass(frozen=True)
class _AgentView:
    speed: jax.Array
    dt: jax.Array
    max_curvature: jax.Array
    altitude: jax.Array
    camera: PinholeCamera
    tilt: jax.Array
    soft_tau: jax.Array
    ground_z: jax.Array
    newton_iters: int
    frame: str


def _episode(problem: TrackingProblem, params: ChaseParams, key, orbit, force,
             record: bool):
    pb = problem
    dt_ = pb.start.dtype
    N = pb.num_agents
    F, Q = constant_velocity_model(pb.dt, accel_psd=pb.accel_psd)
    cam = pb.camera
    fx = cam.K[0, 0]
    # noise variances floored (1 um, 10 nrad) so that noise-free runs keep finite
    # triangulation weights and a meaningful chi-square gate
    sp2 = jnp.broadcast_to(jnp.maximum(pb.gps_sigma**2, 1e-12), (N,))
    sb2 = jnp.broadcast_to(jnp.maximum((pb.pixel_sigma / fx) ** 2, 1e-16), (N,))
    look = (pb.altitude - pb.ground_z) / jnp.tan(jnp.maximum(pb.tilt, 1e-3))
    nodes = jnp.linspace(0.0, 1.0, 9, dtype=dt_)
    zr = jnp.asarray(10.0, dt_)

    k_target, k_prior, k_loop = jr.split(key, 3)
    tstate = target_init(pb.target, k_target)
    e0 = jr.normal(k_prior, (2,), dt_) * pb.init_sigma
    x0 = jnp.concatenate([pb.target.start + e0, pb.ground_z[None],
                          jnp.zeros(3, dt_)])
    var = jnp.stack([pb.init_sigma**2, pb.init_sigma**2, jnp.asarray(1.0, dt_)])
    P0 = jnp.diag(jnp.concatenate([var, jnp.broadcast_to(
        pb.init_velocity_sigma**2, (3,))]))
    step_len = pb.speed * pb.dt
    idx = jnp.arange(N)
    # one rule for the whole swarm and horizon (mixed chasers and orbiters
    # covered worse)
    wide = (params.orbit_wide > 0.5) & jnp.all(wide_turning(pb))

    # the pose (p, ψ, κ) of every UAV; at t = 0 the start pose with the incoming
    # path's curvature, so that the flown path is G² with it
    # (tied to the run's random prior: batched from the start under the runs'
    # vmap, one batching pass of the body)
    # search: the ground distance a camera's narrower half-angle reaches below
    # the lowest UAV; a target whose estimate spreads wider than that is
    # searched for on a turning ring (below)
    half = jnp.minimum(cam.width / (2 * fx), cam.height / (2 * cam.K[1, 1]))
    reach = jnp.min(pb.altitude - pb.ground_z) * half
    carry0 = tied((pb.start, pb.heading, pb.start_curvature, x0, P0, tstate, k_loop,
                   jnp.zeros((), dt_), jnp.zeros(pb.pop_from.shape, bool)), e0[0])

    def body(carry, xs):
        k, force_k = xs
        p, psi, kappa, x, P, ts, key, phase, known = carry
        t = k * pb.dt
        tpos, tvel = target_state(pb.target, ts, t)
        truth = jnp.concatenate([tpos, tvel])
        alive = t < pb.fail_time
        c = jnp.concatenate([p, pb.altitude[:, None]], -1)  # (N, 3)
        R = camera_pose_from_frame(_path_frame(psi, kappa, pb.frame), pb.tilt)
        X = jnp.broadcast_to(tpos, c.shape)
        vis = _fov(cam, R, c, X, pb.soft_tau, zr, soft=False) & alive
        soft = _fov(cam, R, c, X, pb.soft_tau, zr, soft=True) * alive
        uv, _, _ = _project(cam, R, c, X)
        # pop-up obstacles: each counts for the chase from the step a camera
        # first sees it (this step's plans on keep clear of it)
        pop_seen = _popup_views(pb, psi, kappa, c, alive, t)
        known = known | jnp.any(pop_seen, 0) | (pb.pop_told & (t >= pb.pop_from))
        key, k1, k2 = jr.split(key, 3)
        uv_n = uv + pb.pixel_sigma * jr.normal(k1, uv.shape, dt_)
        d = _bearing(cam.K, R, uv_n)
        c_hat = c + pb.gps_sigma * jr.normal(k2, c.shape, dt_)
        tri = _triangulate(c_hat, d, vis, sp2, sb2, jnp.asarray(1e3, dt_),
                           jnp.asarray(1e4, dt_), weighted=True)
        n_vis = jnp.sum(vis.astype(jnp.int32))
        i1 = jnp.argmax(vis)
        q1, R1, ok1 = _ground_fix(c_hat[i1], d[i1], pb.ground_z, sp2[i1], sb2[i1])
        use_tri = tri.valid
        use_one = (n_vis >= 1) & ~use_tri & ok1
        z = jnp.where(use_tri, tri.estimate, q1)
        Rz = jnp.where(use_tri, tri.covariance, R1)
        z, Rz = _on_ground(z, Rz, pb.ground_z, GROUND_VAR)
        xp, Pp = kalman_predict(x, P, F, Q)
        first = k == 0
        xp = jnp.where(first, x, xp)
        Pp = jnp.where(first, P, Pp)
        x, P, _, _, _ = kalman_update(xp, Pp, z, Rz, mask=use_tri | use_one)
        err = x - truth

        # plan from the current pose (receding horizon): choose a candidate,
        # fly V Δt of it; every flown joint is exactly G² by construction
        # a lost target: where the estimate's horizontal spread exceeds what a
        # camera reaches, each live UAV aims at its own point of a ring about
        # the estimate (radius the excess, evenly spaced, turning so that the
        # ring's points move at half the slowest airspeed); 0 while tracked
        spread = jnp.sqrt(0.5 * (P[0, 0] + P[1, 1]))
        ring = jnp.maximum(spread - reach, 0.0)
        live = alive.astype(dt_)
        theta = (2 * jnp.pi * (jnp.cumsum(live) - 1.0) / jnp.maximum(jnp.sum(live), 1.0)
                 + phase)
        aims = x + ring * jnp.stack([jnp.cos(theta), jnp.sin(theta)]
                                    + [jnp.zeros_like(theta)] * 4, -1)
        phase = phase + jnp.where(
            ring > 0, 0.5 * jnp.min(pb.speed) * pb.dt / (ring + reach), 0.0)
        bank = functools.partial(_scored_bank, orbit, params, pb, wide, known)
        pre, starts, score, kchk, pts = jax.vmap(bank)(aims, p, psi, kappa, look, idx)
        chosen, separated = _choose(pb, score, pts, alive, force_k)
        pre, starts, kscreen = pre[idx, chosen], starts[idx, chosen], kchk[idx, chosen]
        pieces, pstarts, pmask = jax.vmap(flown_pieces)(
            pre, starts, jnp.zeros(N, dt_), step_len)
        p2, psi2, kappa2 = jax.vmap(plan_pose)(pre, starts, step_len)
        ka0, ka1 = _end_curvatures(pre[:, 0])
        kb0, _ = _end_curvatures(pre[:, 1])
        lens = segment_lengths(pre)
        in_b = step_len > lens[:, 0]
        jumps = jnp.maximum(jnp.abs(ka0 - kappa),
                            jnp.where(in_b, jnp.abs(kb0 - ka1), 0.0))

        kap = _piece_curvature(pieces, nodes)  # (N, 2, M)
        kap_abs = jnp.where(pmask[..., None], jnp.abs(kap), 0.0)
        kmax_flown = jnp.max(kap_abs, (-1, -2))
        kref = pb.max_curvature[:, None, None]
        # capped: a near-cusp must not swamp the objective (or overflow gradients)
        excess = jnp.minimum((kap_abs - kref) / (0.05 * kref), 20.0)
        curv_excess = jnp.sum(jax.nn.softplus(excess) * pmask[..., None], (-1, -2))

        dist, pair, need_sep, min_sep, min_d, max_d = _pairs(c, alive,
                                                             pb.safety_radius)
        sep_pen = jnp.sum(jnp.where(pair, jax.nn.softplus(need_sep - dist), 0.0))
        comm_pen = jnp.sum(jnp.where(pair, jax.nn.softplus(dist - pb.comm_range), 0.0))
        p_one = 1.0 - jnp.prod(1.0 - soft)
        p_two = coverage_probability(soft, 2) if N >= 2 else jnp.zeros((), dt_)
        Lc = jnp.linalg.cholesky(P)
        y = jax.scipy.linalg.solve_triangular(Lc, err, lower=True)
        n_cand = len(ARC_FRACTIONS) + 2
        out = dict(
            err2=jnp.sum(err[:3] ** 2), nees=jnp.sum(y * y), n_vis=n_vis,
            alive=alive, fix=jnp.where(use_tri, 2, jnp.where(use_one, 1, 0)),
            min_sep=min_sep, min_dist=min_d, max_comm=max_d, kappa_flown=kmax_flown,
            kappa_screen=kscreen, jump=jumps * alive,
            short=(jnp.sum(lens, -1) < step_len) & alive,
            extended=alive, plan_length=jnp.sum(lens, -1),
            chosen=chosen, rule_used=(chosen == 0) & alive,
            cornered=~separated & alive,
            fallback=(chosen == n_cand - 1) & alive,
            soft_one=p_one, soft_two=p_two, curv_pen=jnp.sum(curv_excess * alive),
            sep_pen=sep_pen, comm_pen=comm_pen, trace_pos=jnp.trace(P[:3, :3]),
            end_pose=jnp.concatenate([p2, psi2[:, None], kappa2[:, None]], -1),
            popup_seen=pop_seen,
        )
        if record:
            out.update(truth=truth, mean=x, cov=P, visible=vis, position=c,
                       heading=psi, pieces=pieces, piece_starts=pstarts,
                       piece_mask=pmask & alive[:, None])
        carry = (p2, psi2, kappa2, x, P, target_step(pb.target, ts, pb.dt), key,
                 phase, known)
        return carry, out

    ks = jnp.arange(pb.num_steps, dtype=dt_)
    _, outs = jax.lax.scan(body, carry0, (ks, force))
    return outs


def run_episodes(problem: TrackingProblem, params: ChaseParams, keys, *,
                 method: str = "gradient", record: bool = False, force=None,
                 devices=None):
    """Monte-Carlo episodes: ``jax.vmap`` of the scanned loop over ``keys`` ``(R, 2)``.

    ``force`` ``(R, T, N)`` int: replay recorded candidate choices (``chosen``)
    where ``>= 0`` (``-1``: choose); with all choices fixed the loop is a smooth
    function of the parameters (gradient checks against finite differences).

    ``devices`` (default ``jax.devices()``): with several, the runs are split
    over them (padded to a multiple of their number; the padding is dropped),
    the problem and parameters replicated; not under a transformation (there
    the caller's placement stands). On a CPU, JAX shows its cores as devices
    when the process sets ``XLA_FLAGS=--xla_force_host_platform_device_count=N``
    before it first uses JAX: 1,000 runs of tracking-known then take 0.82x the
    one-device time on two cores (one device already keeps ~1.2 busy). A
    run's numbers depend on the batch it is computed in by rounding only (as
    for any other batch size).

    Returns:
        dict of per-step arrays with leading ``(R, T)`` axes (see the module doc);
        ``record=True`` adds truth, estimates, covariances, detections, UAV
        positions and the flown pieces.
    """
    if method not in METHODS:
        raise ValueError(
            f"`method` must be one of {', '.join(METHODS)}, got {method!r}")
    # the three methods share one compile: the rule is data (only the
    # parameters and the orbit flag differ)
    if force is None:
        force = jnp.full((keys.shape[0], problem.num_steps, problem.num_agents), -1)
    force = jnp.asarray(force, jnp.int32)  # one dtype: one compile
    orbit = jnp.asarray(method == "orbit")
    leaves = jax.tree_util.tree_leaves((problem, params, keys, force))
    ndev = num_devices(devices)
    if ndev == 1 or any(isinstance(x, jax.core.Tracer) for x in leaves):
        return _run(problem, params, keys, orbit, force, record)
    runs = keys.shape[0]
    n_pad = (-runs) % ndev

    def pad(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], n_pad, 0)]) if n_pad else x

    keys, force = shard((pad(keys), pad(force)), devices)
    problem, params, orbit = replicate((problem, params, orbit), devices)
    out = _run(problem, params, keys, orbit, force, record)
    return jax.tree_util.tree_map(lambda x: x[:runs], out) if n_pad else out


@functools.partial(_aot.jit, static_argnums=(5,))
def _run(problem, params, keys, orbit, force, record):
    return jax.vmap(lambda k, f: _episode(problem, params, k, orbit, f, record))(
        keys, force)
