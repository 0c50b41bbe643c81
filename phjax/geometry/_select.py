"""Choosing among Hermite interpolants (SPEC_PH §4.3, §5.4).

Planar: the four candidates are stacked on a leading axis and scored (minimum
bending energy by default, or minimum absolute rotation index). Spatial: the
bending energy is minimised over the torus of free angles ``(Δ1, Δ2)`` by a
batched grid followed by damped Newton refinement from the best grid points.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import is_concrete
from ._curve import PHQuintic, check_curve
from ._differential import _rotation_index_jit, ranking_energy
from ._hermite import spatial_preimage_for_angles

#: Gauss–Legendre nodes used to rank candidates: 0 mis-rankings against the
#: accurate graded rule on 1e5 random pose pairs (24 nodes: 0, 16 nodes: 6).
RANKING_NODES = 32


def select_min_energy(
    curves: PHQuintic,
    *,
    criterion: str = "energy",
    return_index: bool = False,
):
    """Pick one curve along the leading candidate axis.

    Args:
        curves: candidates with batch shape ``(C, *B)`` (e.g. the four planar
            interpolants from :func:`planar_hermite`).
        criterion: ``"energy"`` (minimum bending energy, 32-node Gauss–Legendre;
            candidates of equal energy, as on collinear data where all four
            planar interpolants are straight, are told apart by
            :func:`phjax.geometry._differential.ranking_energy`: the uniformly
            parametrised one wins) or ``"rotation_index"`` (minimum absolute
            rotation index, planar).
        return_index: also return the chosen index ``(*B)``.

    Returns:
        :class:`PHQuintic` with batch shape ``*B`` (and the index).

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import planar_hermite, select_min_energy
        >>> c, i = select_min_energy(planar_hermite(
        ...     jnp.array([0., 0.]), jnp.array([1., 0.]),
        ...     jnp.array([1., 0.]), jnp.array([1., 0.])), return_index=True)
        >>> int(i)
        0
    """
    if not isinstance(curves, PHQuintic):
        raise TypeError(f"`curves` must be a PHQuintic, got {type(curves).__name__}")
    if len(curves.batch_shape) < 1:
        raise ValueError(
            "`curves` must have a leading candidate axis, got batch shape ()"
        )
    if is_concrete(curves.control_points):
        check_curve("curves", curves)
    if criterion not in ("energy", "rotation_index"):
        raise ValueError(
            f"`criterion` must be 'energy' or 'rotation_index', got {criterion!r}"
        )
    out, idx = _select_jit(curves, criterion)
    return (out, idx) if return_index else out


@functools.partial(jax.jit, static_argnums=1)
def _select_jit(curves, criterion):
    if criterion == "energy":
        score = ranking_energy(curves.preimage, RANKING_NODES)
    else:
        score = _rotation_index_jit(curves)
    idx = jnp.argmin(score, axis=0)
    pick = lambda x: jnp.take_along_axis(  # noqa: E731
        x, idx[None, ..., None, None], axis=0
    )[0]
    return PHQuintic(pick(curves.control_points), pick(curves.preimage)), idx


# ---------------------------------------------------------------------------
# spatial minimum energy over the torus

GRID = 20
STARTS = 4
NEWTON_STEPS = 12
GRID_NODES = 8
REFINE_NODES = 32


def _energy_at(p0, d0, p1, d1, delta, nodes):
    # collinear data: a whole valley of straight members, energy 0 up to
    # rounding; the ranking energy's tie-break picks the most uniformly
    # parametrised one instead of the rounding noise
    pre = spatial_preimage_for_angles(p0, d0, p1, d1, delta[..., 0], delta[..., 1])
    return ranking_energy(pre, nodes)


_STENCIL = np.array(
    [[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1]],
    dtype=np.float64,
)


def _refine_one(p0, d0, p1, d1, delta0):
    """Levenberg–Marquardt-damped Newton on E(Δ1, Δ2) for one problem.

    Gradient and Hessian from a 3 x 3 central-difference stencil whose step
    follows the last accepted step (1e-6 ... 1e-2 rad), so the graph stays small
    (forward evaluations only) and the fixed point approaches ``grad E = 0``.
    The damping ``(H + mu I)`` handles the long curved valleys that near-planar
    data produce (condition numbers ~1e3).
    """
    dtype = delta0.dtype
    stencil = jnp.asarray(_STENCIL, dtype=dtype)
    f = jax.vmap(lambda x: _energy_at(p0, d0, p1, d1, x, REFINE_NODES))

    def body(_, c):
        x, fx, mu, h = c
        e = f(x + h * stencil)
        g = jnp.stack([e[1] - e[2], e[3] - e[4]]) / (2 * h)
        hxx = (e[1] - 2 * e[0] + e[2]) / h**2
        hyy = (e[3] - 2 * e[0] + e[4]) / h**2
        hxy = (e[5] - e[6] - e[7] + e[8]) / (4 * h * h)
        # shift so the damped matrix is positive definite
        lam_min = 0.5 * (hxx + hyy) - jnp.sqrt(0.25 * (hxx - hyy) ** 2 + hxy**2)
        shift = mu + jnp.maximum(0.0, -lam_min) * 1.5
        axx, ayy = hxx + shift, hyy + shift
        det = axx * ayy - hxy * hxy
        det = jnp.where(det > 0, det, 1.0)
        step = -jnp.stack([ayy * g[0] - hxy * g[1], -hxy * g[0] + axx * g[1]]) / det
        sn = jnp.sqrt(jnp.sum(step * step) + jnp.finfo(dtype).tiny)
        step = step * jnp.minimum(1.0, 0.5 / sn)
        xn = x + step
        fn = f(xn[None])[0]
        ok = fn <= fx
        scale = jnp.abs(hxx) + jnp.abs(hyy) + 1e-30
        mu = jnp.where(ok, mu / 4, jnp.maximum(mu * 8, 1e-6 * scale))
        h = jnp.where(ok, jnp.clip(0.1 * sn, 1e-6, 1e-2), h)
        return jnp.where(ok, xn, x), jnp.where(ok, fn, fx), mu, h

    f0 = f(delta0[None])[0]
    init = (delta0, f0, jnp.asarray(0.0, dtype), jnp.asarray(1e-2, dtype))
    x, fx, _, _ = jax.lax.fori_loop(0, NEWTON_STEPS, body, init)
    return x, fx


def _min_energy_single(p0, d0, p1, d1):
    dtype = p0.dtype
    g = jnp.arange(GRID, dtype=dtype) * (2 * np.pi / GRID)
    grid = jnp.stack(jnp.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    e = jax.vmap(lambda x: _energy_at(p0, d0, p1, d1, x, GRID_NODES))(grid)
    eg = e.reshape(GRID, GRID)
    is_min = jnp.ones_like(eg, dtype=bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                is_min &= eg <= jnp.roll(eg, (di, dj), axis=(0, 1))
    # start from the lowest grid minima of distinct basins, then the lowest points
    score = jnp.where(is_min.reshape(-1), e, e + jnp.max(e) - jnp.min(e) + 1.0)
    _, best = jax.lax.top_k(-score, STARTS)
    refine = jax.vmap(lambda x: _refine_one(p0, d0, p1, d1, x))

    # Two rounds through one traced body (compiles once): refine from the grid
    # minima; then, since long flat valleys can hold several nearly equal
    # minima, scan the torus line through the best point along the valley (the
    # Hessian's soft direction) and refine again from the best point on it.
    def round_(carry, _):
        starts, x_best, f_best = carry
        xs, fs = refine(starts)
        i = jnp.argmin(fs)
        better = fs[i] < f_best
        x_best = jnp.where(better, xs[i], x_best)
        f_best = jnp.where(better, fs[i], f_best)
        x_line = _valley_start(p0, d0, p1, d1, x_best)
        nxt = jnp.broadcast_to(x_line, starts.shape)
        return (nxt, x_best, f_best), None

    init = (grid[best], grid[best[0]], jnp.asarray(jnp.inf, dtype))
    (_, x, _), _ = jax.lax.scan(round_, init, None, length=2)
    return jnp.mod(x + np.pi, 2 * np.pi) - np.pi


VALLEY_POINTS = 48


def _valley_start(p0, d0, p1, d1, x):
    """Best point on the torus line through ``x`` along the Hessian's soft axis."""
    dtype = x.dtype
    f = lambda z: _energy_at(p0, d0, p1, d1, z, REFINE_NODES)  # noqa: E731
    h = jnp.asarray(1e-3, dtype)
    stencil = jnp.asarray(_STENCIL, dtype=dtype)
    e = jax.vmap(f)(x + h * stencil)
    hxx = (e[1] - 2 * e[0] + e[2]) / h**2
    hyy = (e[3] - 2 * e[0] + e[4]) / h**2
    hxy = (e[5] - e[6] - e[7] + e[8]) / (4 * h * h)
    # eigenvector of the smaller eigenvalue of [[hxx, hxy], [hxy, hyy]]
    ang = 0.5 * jnp.arctan2(2 * hxy, hxx - hyy) + 0.5 * np.pi
    direction = jnp.stack([jnp.cos(ang), jnp.sin(ang)])
    s = jnp.arange(1, VALLEY_POINTS, dtype=dtype) * (2 * np.pi / VALLEY_POINTS)
    line = x + s[:, None] * direction
    ev = jax.vmap(lambda z: _energy_at(p0, d0, p1, d1, z, GRID_NODES * 2))(line)
    return line[jnp.argmin(ev)]


@jax.jit
def min_energy_angles(p0, d0, p1, d1):
    """``(Δ1, Δ2)`` of the minimum-bending-energy spatial interpolant, each ``(*B)``.

    Coarse 20 x 20 torus grid (8-node energy, enough to rank basins), trust-region
    Newton from the 4 lowest grid minima (32-node energy), best result. Non-differentiable selection:
    the gradient is stopped.
    """
    p0, d0, p1, d1 = jnp.broadcast_arrays(p0, d0, p1, d1)
    batch = p0.shape[:-1]
    flat = [x.reshape(-1, 3) for x in (p0, d0, p1, d1)]
    flat = [jax.lax.stop_gradient(x) for x in flat]
    delta = jax.vmap(_min_energy_single)(*flat).reshape(batch + (2,))
    return delta[..., 0], delta[..., 1]
