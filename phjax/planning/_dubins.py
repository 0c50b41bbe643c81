"""Dubins shortest paths (Dubins 1957), vectorised over pose pairs.

A Dubins path is the shortest planar path between two poses ``(x, y, heading)``
with curvature at most ``1 / rho``; it is a word of three pieces from
{L (left arc), S (straight), R (right arc)}, one of LSL, LSR, RSL, RSR, RLR, LRL.
Its length is the lower bound on the length of *any* path with ``|kappa| <= 1/rho``
(phjax's PH paths are also curvature-continuous, Dubins paths are not), which is
what ``experiments/dubins_benchmark.py`` compares against.

Formulas (normalised by ``rho``): with ``d = |p1 - p0| / rho``, ``phi`` the chord
angle, ``alpha = theta0 - phi`` and ``beta = theta1 - phi`` (Shkel & Lumelsky
2001, "Classification of the Dubins set", Robotics and Autonomous Systems 34;
the same closed forms as A. Walker's C library ``dubins.c``).

Axis names: ``batch`` for pose pairs, ``sample`` for points along a path.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import as_float, safe_sqrt
from .._validate import as_checked_array

#: Word names in the order of the ``word`` index.
DUBINS_WORDS = ("LSL", "LSR", "RSL", "RSR", "RLR", "LRL")
# Segment types per word: +1 left, 0 straight, -1 right.
_WORD_TURNS = np.array(
    [[1, 0, 1], [1, 0, -1], [-1, 0, 1], [-1, 0, -1], [-1, 1, -1], [1, -1, 1]],
    dtype=np.int32,
)


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["start", "segments", "word", "turning_radius"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class DubinsPath:
    """Shortest Dubins paths; all leaves share the leading ``batch`` axes.

    Attributes:
        start: start poses ``(x, y, heading)``, shape ``(*batch, 3)``.
        segments: the three piece lengths in metres, shape ``(*batch, 3)``.
        word: index into :data:`DUBINS_WORDS`, shape ``(*batch,)``, int32.
        turning_radius: ``rho``, shape ``(*batch,)``.
    """

    start: jax.Array
    segments: jax.Array
    word: jax.Array
    turning_radius: jax.Array

    @property
    def length(self) -> jax.Array:
        """Total length in metres, shape ``(*batch,)``."""
        return jnp.sum(self.segments, axis=-1)


def _mod2pi(x, tol):
    """``x mod 2 pi`` in ``[0, 2 pi)``, with values within ``tol`` of 2 pi set to 0.

    Without the snap, a rounding error of -1e-17 on a zero-length arc becomes a
    full circle.
    """
    two_pi = 2 * jnp.pi
    m = jnp.mod(x, two_pi)
    return jnp.where(m > two_pi - tol, jnp.zeros_like(m), m)


def _word_lengths_normalised(alpha, beta, d):
    """Normalised piece lengths ``(t, p, q)`` of all six words for one pose pair.

    Args:
        alpha, beta: start and goal headings relative to the chord, shape ``()``.
        d: chord length over ``rho``, shape ``()``.

    Returns:
        ``(pieces, feasible)``: shapes ``(6, 3)`` and ``(6,)``; infeasible words
        have zero pieces and ``feasible = False``.
    """
    tol = jnp.sqrt(jnp.finfo(d.dtype).eps)
    sa, ca = jnp.sin(alpha), jnp.cos(alpha)
    sb, cb = jnp.sin(beta), jnp.cos(beta)
    c_ab = jnp.cos(alpha - beta)
    m = functools.partial(_mod2pi, tol=tol)

    # LSL
    p2 = 2 + d * d - 2 * c_ab + 2 * d * (sa - sb)
    th = jnp.arctan2(cb - ca, d + sa - sb)
    lsl = (m(th - alpha), safe_sqrt(p2), m(beta - th))
    ok_lsl = p2 >= -tol
    # RSR
    p2 = 2 + d * d - 2 * c_ab + 2 * d * (sb - sa)
    th = jnp.arctan2(ca - cb, d - sa + sb)
    rsr = (m(alpha - th), safe_sqrt(p2), m(th - beta))
    ok_rsr = p2 >= -tol
    # LSR
    p2 = -2 + d * d + 2 * c_ab + 2 * d * (sa + sb)
    p = safe_sqrt(p2)
    th = jnp.arctan2(-ca - cb, d + sa + sb) - jnp.arctan2(-2.0 * jnp.ones_like(p), p)
    lsr = (m(th - alpha), p, m(th - beta))
    ok_lsr = p2 >= -tol
    # RSL
    p2 = -2 + d * d + 2 * c_ab - 2 * d * (sa + sb)
    p = safe_sqrt(p2)
    th = jnp.arctan2(ca + cb, d - sa - sb) - jnp.arctan2(2.0 * jnp.ones_like(p), p)
    rsl = (m(alpha - th), p, m(beta - th))
    ok_rsl = p2 >= -tol
    # RLR
    c = (6 - d * d + 2 * c_ab + 2 * d * (sa - sb)) / 8
    ph = jnp.arctan2(ca - cb, d - sa + sb)
    p = m(2 * jnp.pi - jnp.arccos(jnp.clip(c, -1, 1)))
    t = m(alpha - ph + m(p / 2))
    rlr = (t, p, m(alpha - beta - t + m(p)))
    ok_rlr = jnp.abs(c) <= 1 + tol
    # LRL
    c = (6 - d * d + 2 * c_ab + 2 * d * (sb - sa)) / 8
    ph = jnp.arctan2(ca - cb, d + sa - sb)
    p = m(2 * jnp.pi - jnp.arccos(jnp.clip(c, -1, 1)))
    t = m(-alpha - ph + p / 2)
    lrl = (t, p, m(m(beta) - alpha - t + m(p)))
    ok_lrl = jnp.abs(c) <= 1 + tol

    pieces = jnp.stack([jnp.stack(w) for w in (lsl, lsr, rsl, rsr, rlr, lrl)])
    ok = jnp.stack([ok_lsl, ok_lsr, ok_rsl, ok_rsr, ok_rlr, ok_lrl])
    return jnp.where(ok[:, None], pieces, jnp.zeros_like(pieces)), ok


def _relative(start, goal, rho):
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    d = jnp.sqrt(dx * dx + dy * dy) / rho
    phi = jnp.where(d > 0, jnp.arctan2(dy, dx), jnp.zeros_like(d))
    tol = jnp.sqrt(jnp.finfo(d.dtype).eps)
    return _mod2pi(start[2] - phi, tol), _mod2pi(goal[2] - phi, tol), d


def _word_lengths_one(start, goal, rho):
    alpha, beta, d = _relative(start, goal, rho)
    pieces, ok = _word_lengths_normalised(alpha, beta, d)
    total = jnp.sum(pieces, axis=-1) * rho
    return jnp.where(ok, total, jnp.full_like(total, jnp.inf)), pieces * rho


def _shortest_one(start, goal, rho):
    lengths, pieces = _word_lengths_one(start, goal, rho)
    word = jnp.argmin(lengths).astype(jnp.int32)
    return pieces[word], word


def _check(start, goal, turning_radius):
    start = as_checked_array("start", start, (3,))
    goal = as_checked_array("goal", goal, (3,))
    turning_radius = as_checked_array("turning_radius", turning_radius, positive=True)
    dtype = jnp.result_type(as_float(start), as_float(goal), as_float(turning_radius))
    start, goal, rho = (
        jnp.asarray(x, dtype=dtype) for x in (start, goal, turning_radius)
    )
    batch = jnp.broadcast_shapes(start.shape[:-1], goal.shape[:-1], rho.shape)
    start = jnp.broadcast_to(start, (*batch, 3))
    goal = jnp.broadcast_to(goal, (*batch, 3))
    return start, goal, jnp.broadcast_to(rho, batch)


@jax.jit
def _word_lengths_jit(start, goal, rho):
    fn = jnp.vectorize(
        lambda a, b, r: _word_lengths_one(a, b, r)[0], signature="(3),(3),()->(6)"
    )
    return fn(start, goal, rho)


@jax.jit
def _shortest_jit(start, goal, rho):
    fn = jnp.vectorize(_shortest_one, signature="(3),(3),()->(3),()")
    segments, word = fn(start, goal, rho)
    return DubinsPath(start=start, segments=segments, word=word, turning_radius=rho)


def dubins_word_lengths(start, goal, turning_radius) -> jax.Array:
    """Length of each of the six Dubins words (``inf`` where a word does not exist).

    Args:
        start: start poses ``(x, y, heading)`` [m, m, rad], shape ``(*batch, 3)``.
        goal: goal poses, shape ``(*batch, 3)`` (broadcast against ``start``).
        turning_radius: minimum turning radius ``rho = 1 / kappa_max`` [m],
            shape ``(*batch,)`` or scalar.

    Returns:
        Lengths in the order of :data:`DUBINS_WORDS`, shape ``(*batch, 6)``.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax.planning._dubins import dubins_word_lengths
        >>> L = dubins_word_lengths(jnp.array([0.0, 0, 0]), jnp.array([4.0, 0, 0]), 1.0)
        >>> print(round(float(L[0]), 6), round(float(L[3]), 6))
        4.0 4.0
    """
    return _word_lengths_jit(*_check(start, goal, turning_radius))


def dubins_shortest_path(start, goal, turning_radius) -> DubinsPath:
    """Shortest Dubins path for each pose pair (all six words, smallest length).

    Args:
        start: start poses ``(x, y, heading)`` [m, m, rad], shape ``(*batch, 3)``.
        goal: goal poses, shape ``(*batch, 3)`` (broadcast against ``start``).
        turning_radius: ``rho = 1 / kappa_max`` [m], shape ``(*batch,)`` or scalar.

    Returns:
        :class:`DubinsPath` with batch shape ``(*batch,)``, in the float dtype of
        the inputs. Coincident poses give a zero-length path; the same position
        with another heading gives a CCC or a circle-based CSC path.

    Raises:
        ValueError: for wrong shapes, non-finite values or ``turning_radius <= 0``.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax.planning._dubins import DUBINS_WORDS, dubins_shortest_path
        >>> path = dubins_shortest_path(
        ...     jnp.array([0.0, 0, 0]), jnp.array([0.0, 2, jnp.pi]), 1.0)
        >>> print(DUBINS_WORDS[int(path.word)], round(float(path.length), 6))
        LSL 3.141593
    """
    return _shortest_jit(*_check(start, goal, turning_radius))


def _advance(pose, turn, length, rho):
    """Pose after a piece of ``length`` with ``turn`` in {+1, 0, -1}; closed form."""
    x, y, th = pose[..., 0], pose[..., 1], pose[..., 2]
    turn = jnp.asarray(turn, dtype=pose.dtype)
    straight = turn == 0
    dth = turn * length / rho
    # Arc: x += rho/turn (sin(th + dth) - sin th) etc.; write it so straight is exact.
    sgn = jnp.where(straight, jnp.ones_like(turn), turn)
    ax = rho * sgn * (jnp.sin(th + dth) - jnp.sin(th))
    ay = rho * sgn * (jnp.cos(th) - jnp.cos(th + dth))
    nx = jnp.where(straight, x + length * jnp.cos(th), x + ax)
    ny = jnp.where(straight, y + length * jnp.sin(th), y + ay)
    return jnp.stack([nx, ny, th + dth], axis=-1)


def _sample_one(start, segments, word, rho, s):
    turns = jnp.asarray(_WORD_TURNS)[word]
    p1 = _advance(start, turns[0], segments[0], rho)
    p2 = _advance(p1, turns[1], segments[1], rho)
    c1 = segments[0]
    c2 = c1 + segments[1]
    seg = jnp.where(s < c1, 0, jnp.where(s < c2, 1, 2))
    base = jnp.stack([start, p1, p2])[seg]  # (M, 3)
    offset = jnp.stack([jnp.zeros_like(c1), c1, c2])[seg]
    return _advance(base, turns[seg], s - offset, rho)


def sample_dubins(path: DubinsPath, num: int) -> jax.Array:
    """Poses equally spaced in arc length along each path (for plots and checks).

    Args:
        path: :class:`DubinsPath` with batch shape ``(*batch,)``.
        num: number of samples (static), at least 2; the first is the start pose,
            the last the goal pose.

    Returns:
        Poses ``(x, y, heading)``, shape ``(*batch, num, 3)``; headings are not
        wrapped.
    """
    if num < 2:
        raise ValueError(f"`num` must be at least 2, got {num}")
    return _sample_jit(path, num)


@functools.partial(jax.jit, static_argnums=1)
def _sample_jit(path, num):
    u = jnp.linspace(0, 1, num, dtype=path.start.dtype)
    fn = jnp.vectorize(
        lambda st, seg, w, r: _sample_one(st, seg, w, r, u * jnp.sum(seg)),
        signature="(3),(3),(),()->(m,3)",
    )
    return fn(path.start, path.segments, path.word, path.turning_radius)
