"""Ground-target motion models (thesis §7.3): straight, constant turn, scripted
waypoint route and a seeded random manoeuvre, in a known or unknown domain.

The target moves on the ground ``z = ground(x, y)`` (flat ``z = 0`` unless a
height function is given). A *known domain* (thesis §7.3.1) is a rectangle the
target never leaves: when a step would cross its border the heading is mirrored
(a specular bounce) and the position reflected back inside. An *unknown domain*
(§7.3.2) has no border. Motion is a unicycle ``ẋ = v h(ψ)``, ``ψ̇ = ω``
integrated exactly for constant ``ω`` over each step (the chord
``v Δt sinc(ωΔt/2)`` along the midpoint heading); the random model redraws
``ω`` uniformly in ``[-ω_max, ω_max]`` with probability ``switch_rate · Δt`` per
step from the run's key.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import jax.random as jr

__all__ = ["MOTION_KINDS", "TargetModel", "simulate_target"]

#: Target motion models understood by :class:`TargetModel`.
MOTION_KINDS = ("straight", "turn", "waypoints", "random")


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["start", "heading", "speed", "turn_rate", "waypoints", "domain",
                 "switch_rate"],
    meta_fields=["kind", "bounded", "loop", "height"],
)
@dataclasses.dataclass(frozen=True)
class TargetModel:
    """A ground target's motion (all floats are arrays: new values never recompile).

    Attributes:
        kind: one of :data:`MOTION_KINDS` (static).
        start: initial ground position ``(2,)`` [m].
        heading: initial heading [rad] ``()`` (east = 0, counter-clockwise).
        speed: ground speed [m/s] ``()``.
        turn_rate: ``ω`` [rad/s] for ``"turn"``; ``ω_max`` for ``"random"``.
        waypoints: route ``(W, 2)`` [m] for ``"waypoints"`` (the start is the first
            waypoint); a ``(1, 2)`` placeholder otherwise.
        domain: ``(4,)`` rectangle ``[xmin, ymin, xmax, ymax]`` [m]; used when
            ``bounded``.
        switch_rate: manoeuvre switches per second for ``"random"``.
        bounded: known domain (static bool).
        loop: the waypoint route closes on itself (static bool).
        height: optional terrain ``z = height(x, y)`` (static callable, traced;
            ``None`` is flat ground ``z = 0``).
    """

    kind: str
    start: jax.Array
    heading: jax.Array
    speed: jax.Array
    turn_rate: jax.Array
    waypoints: jax.Array
    domain: jax.Array
    switch_rate: jax.Array
    bounded: bool = False
    loop: bool = True
    height: Callable | None = None

    def __post_init__(self):
        if self.kind not in MOTION_KINDS:
            raise ValueError(
                f"`kind` must be one of {', '.join(MOTION_KINDS)}, got {self.kind!r}"
            )

    @classmethod
    def create(cls, kind, *, start=(0.0, 0.0), heading=0.0, speed=1.0, turn_rate=0.0,
               waypoints=None, domain=None, switch_rate=0.2, loop=True, height=None,
               dtype=None) -> TargetModel:
        """Build a model from Python values (``domain=None``: unknown domain)."""
        dt = jnp.result_type(float) if dtype is None else dtype
        wp = jnp.zeros((1, 2), dt) if waypoints is None else jnp.asarray(waypoints, dt)
        if kind == "waypoints":
            start = wp[0]
        dom = jnp.zeros(4, dt) if domain is None else jnp.asarray(domain, dt)
        return cls(kind, jnp.asarray(start, dt), jnp.asarray(heading, dt),
                   jnp.asarray(speed, dt), jnp.asarray(turn_rate, dt), wp, dom,
                   jnp.asarray(switch_rate, dt), bounded=domain is not None,
                   loop=loop, height=height)


def _ground(model: TargetModel, xy):
    if model.height is None:
        return jnp.zeros_like(xy[..., 0])
    return model.height(xy[..., 0], xy[..., 1])


def _route(model: TargetModel, t):
    """Position and velocity on the waypoint polyline at time ``t``."""
    wp = model.waypoints
    if model.loop:
        wp = jnp.concatenate([wp, wp[:1]], 0)
    seg = wp[1:] - wp[:-1]
    seg_len = jnp.sqrt(jnp.sum(seg * seg, -1) + jnp.finfo(wp.dtype).tiny)
    cum = jnp.concatenate([jnp.zeros(1, wp.dtype), jnp.cumsum(seg_len)])
    total = cum[-1]
    s = model.speed * t
    s = jnp.mod(s, total) if model.loop else jnp.minimum(s, total)
    k = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, seg.shape[0] - 1)
    u = (s - cum[k]) / seg_len[k]
    pos = wp[k] + u * seg[k]
    moving = (model.speed * t < total) | model.loop
    vel = jnp.where(moving, model.speed, 0.0) * seg[k] / seg_len[k]
    return pos, vel


def target_init(model: TargetModel, key):
    """Initial state ``(xy (2,), ψ, ω, key)``."""
    k1, k2 = jr.split(key)
    dt = model.start.dtype
    omega = model.turn_rate if model.kind == "turn" else jnp.zeros((), dt)
    if model.kind == "random":
        omega = model.turn_rate * jr.uniform(k1, (), dt, -1.0, 1.0)
    return model.start, model.heading, omega, k2


def target_state(model: TargetModel, state, t):
    """Truth ``(position (3,), velocity (3,))`` at time ``t`` for ``state``."""
    if model.kind == "waypoints":
        xy, v2 = _route(model, t)
    else:
        xy, psi, _, _ = state
        v2 = model.speed * jnp.stack([jnp.cos(psi), jnp.sin(psi)])
    z, vz = jax.jvp(lambda q: _ground(model, q), (xy,), (v2,))
    return jnp.concatenate([xy, z[None]]), jnp.concatenate([v2, vz[None]])


def target_step(model: TargetModel, state, dt):
    """Advance a target state by ``dt`` [s] (bounce at a known domain's border)."""
    xy, psi, omega, key = state
    if model.kind == "waypoints":
        return state
    key, k1, k2 = jr.split(key, 3)
    if model.kind == "random":
        switch = jr.uniform(k1, (), xy.dtype) < model.switch_rate * dt
        new = model.turn_rate * jr.uniform(k2, (), xy.dtype, -1.0, 1.0)
        omega = jnp.where(switch, new, omega)
    mid = psi + 0.5 * omega * dt
    chord = model.speed * dt * jnp.sinc(omega * dt / (2 * jnp.pi))  # exact arc chord
    xy = xy + chord * jnp.stack([jnp.cos(mid), jnp.sin(mid)])
    psi = psi + omega * dt
    if model.bounded:
        lo, hi = model.domain[:2], model.domain[2:]
        below, above = xy < lo, xy > hi
        xy = jnp.where(below, 2 * lo - xy, jnp.where(above, 2 * hi - xy, xy))
        xy = jnp.clip(xy, lo, hi)
        c, s = jnp.cos(psi), jnp.sin(psi)
        c = jnp.where(below[0] | above[0], -c, c)
        s = jnp.where(below[1] | above[1], -s, s)
        psi = jnp.arctan2(s, c)
    return xy, psi, omega, key


def simulate_target(model: TargetModel, num_steps: int, dt, key):
    """Truth at ``t_k = k Δt``, ``k < num_steps``, as one ``lax.scan``.

    Args:
        model: the motion model.
        num_steps: number of samples (static).
        dt: step [s].
        key: PRNG key (used by ``"random"``).

    Returns:
        ``(times (T,), positions (T, 3), velocities (T, 3))``.

    Examples:
        >>> import jax.random as jr
        >>> m = TargetModel.create("straight", speed=2.0)
        >>> t, p, v = simulate_target(m, 3, 0.5, jr.PRNGKey(0))
        >>> print([round(float(x), 3) for x in p[:, 0]])
        [0.0, 1.0, 2.0]
    """
    dt = jnp.asarray(dt, model.start.dtype)

    def body(state, k):
        t = k * dt
        pos, vel = target_state(model, state, t)
        return target_step(model, state, dt), (t, pos, vel)

    _, (t, p, v) = jax.lax.scan(body, target_init(model, key),
                                jnp.arange(num_steps, dtype=dt.dtype))
    return t, p, v
