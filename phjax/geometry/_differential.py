"""Curvature, torsion, their exact maxima, bending energy and shape (SPEC_PH §7–8, §10).

All quantities come from the preimage polynomials: with ``X = A* A'`` (spatial)
or ``N = u v' - u' v`` (planar), ``kappa = 2 N / sigma^2`` (signed, planar),
``kappa = 2 sqrt(X_j^2 + X_k^2) / sigma^2`` (spatial) and
``tau = (2 X_i rho + 4 (X_j X_k' - X_k X_j') sigma) / (sigma^2 rho)``,
``rho = 4 (X_j^2 + X_k^2)``.

Exact extrema: the critical points of ``kappa`` are the real roots of
``N' sigma - 2 N sigma'`` (planar, degree 5) or ``rho' sigma - 4 rho sigma'``
(spatial, degree 7), and those of ``tau`` the roots of
``T' sigma rho - T (2 sigma' rho + sigma rho')`` (degree 13). They are isolated
on a fixed subdivision of [0, 1] (in each panel: the sign changes of the
polynomial and of its derivative, so up to two roots per panel are found) and
polished by bisection to machine precision.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_div, safe_norm, safe_sqrt
from .._validate import is_concrete
from ._bernstein import poly_der, poly_mul, to_power
from ._curve import (
    PHQuintic,
    _horner_scalar,
    _preimage_eval,
    check_curve,
    check_params,
)
from ._quaternion import qconj, qmul

# --------------------------------------------------------------------------
# preimage polynomials (power basis, last axis = coefficient)


def _components(curve) -> jax.Array:
    """Power coefficients of the preimage components: ``(*B, k, 3)``.

    ``curve`` is a :class:`PHQuintic` or a bare preimage array ``(*B, 3, k)``.
    """
    pre = curve.preimage if isinstance(curve, PHQuintic) else curve
    return jnp.moveaxis(to_power(pre), -2, -1)


def _wedge(a, b):
    """``a b' - a' b`` for quadratics (exactly degree <= 2): ``(..., 3)``."""
    return (poly_mul(a, poly_der(b)) - poly_mul(poly_der(a), b))[..., :3]


def _planar_polys(curve):
    c = _components(curve)
    u, v = c[..., 0, :], c[..., 1, :]
    n = _wedge(u, v)
    sigma = poly_mul(u, u) + poly_mul(v, v)
    return n, sigma


def _spatial_polys(curve):
    c = _components(curve)
    u, v, p, q = (c[..., i, :] for i in range(4))
    xi = _wedge(u, v) - _wedge(p, q)
    xj = _wedge(u, p) + _wedge(v, q)
    xk = _wedge(u, q) - _wedge(v, p)
    sigma = poly_mul(u, u) + poly_mul(v, v) + poly_mul(p, p) + poly_mul(q, q)
    return xi, xj, xk, sigma


def _ev(a, t):
    return _horner_scalar(a, t)


def _prep(curve, t):
    check_curve("curve", curve)
    return check_params("t", t, curve.dtype)


def curvature(curve: PHQuintic, t) -> jax.Array:
    """Curvature at ``t``: signed for planar curves (positive = turning left).

    Args:
        curve: batch ``(*B)``.
        t: ``(M,)`` shared parameters (or ``(*B, M)``).

    Returns:
        ``(*B, M)``; ``0`` on straight stretches (finite gradients).

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import planar_hermite, curvature
        >>> c = planar_hermite(jnp.array([0., 0.]), jnp.array([3., 0.]),
        ...                    jnp.array([3., 0.]), jnp.array([3., 0.]))
        >>> curvature(c[0], jnp.array([0.5])).tolist()
        [0.0]
    """
    t = _prep(curve, t)
    return _curvature_jit(curve, t)


@jax.jit
def _curvature_jit(curve, t):
    if curve.dim == 2:
        n, sigma = _planar_polys(curve)
        return safe_div(2 * _ev(n, t), _ev(sigma, t) ** 2)
    _, xj, xk, sigma = _spatial_polys(curve)
    num = 2 * safe_sqrt(_ev(xj, t) ** 2 + _ev(xk, t) ** 2)
    return safe_div(num, _ev(sigma, t) ** 2)


def _torsion_polys(curve):
    xi, xj, xk, sigma = _spatial_polys(curve)
    rho = 4 * (poly_mul(xj, xj) + poly_mul(xk, xk))
    w = (poly_mul(xj, poly_der(xk)) - poly_mul(xk, poly_der(xj)))[..., :3]
    num = 2 * poly_mul(xi, rho) + 4 * poly_mul(w, sigma)
    return num, rho, sigma


#: Below this ``κ L / sqrt(eps)`` (``L`` the control polygon's length) the
#: osculating plane is lost in rounding and :func:`torsion` returns 0: the
#: rounding error of ``(r' × r'') · r‴ / |r' × r''|²`` relative to ``1/L`` is
#: about ``eps / (κ L)²``, so ``κ L = 64 sqrt(eps)`` (1e-6 in float64, 0.02 in
#: float32) bounds it by ``1/4096``.
TORSION_FLOOR = 64.0


def torsion(curve: PHQuintic, t) -> jax.Array:
    """Torsion at ``t`` (zeros for planar curves).

    Undefined at inflections (``r' x r'' = 0``); there the value is set to 0 and
    near them it grows without bound (see :func:`max_torsion`). Where the
    curvature is too small for the torsion to be computed from the curve's
    coordinates (``κ L < 64 sqrt(eps)``, ``L`` the control polygon's length:
    a straight stretch of a level path, say) it is 0 too, not rounding noise.

    Returns:
        ``(*B, M)``.
    """
    t = _prep(curve, t)
    return _torsion_jit(curve, t)


@jax.jit
def _torsion_jit(curve, t):
    if curve.dim == 2:
        return jnp.zeros(curve.batch_shape + t.shape[-1:], dtype=curve.dtype)
    num, rho, sigma = _torsion_polys(curve)
    s2, r = _ev(sigma, t) ** 2, _ev(rho, t)
    # κ² = ρ / σ⁴: keep the points where (κ L)² exceeds the floor's square
    poly = jnp.sum(safe_norm(jnp.diff(curve.control_points, axis=-2)), -1)[..., None]
    floor = TORSION_FLOOR**2 * jnp.finfo(s2.dtype).eps
    defined = r * poly**2 > floor * s2 * s2
    return safe_div(_ev(num, t), jnp.where(defined, s2 * r, 0.0))


# --------------------------------------------------------------------------
# exact maxima


def _bisect(p, lo, hi, iters: int = 52):
    """Root of ``p`` in ``[lo, hi]`` when it changes sign there, else ``None``-like.

    Returns ``(root, has_root)``; ``root`` is the midpoint when there is none.
    """
    flo = _ev(p, lo)
    fhi = _ev(p, hi)
    has = (flo * fhi) <= 0
    slo = jnp.sign(flo)

    def body(_, c):
        a, b = c
        m = 0.5 * (a + b)
        fm = _ev(p, m)
        same = jnp.sign(fm) == slo
        return jnp.where(same, m, a), jnp.where(same, b, m)

    a, b = jax.lax.fori_loop(0, iters, body, (lo, hi))
    return 0.5 * (a + b), has


def _critical_points(g, panels: int, dtype, batch):
    """Candidate maximisers on [0, 1]: panel ends and up to two roots per panel."""
    edges = jnp.linspace(0.0, 1.0, panels + 1, dtype=dtype)
    a = jnp.broadcast_to(edges[:-1], batch + (panels,))
    b = jnp.broadcast_to(edges[1:], batch + (panels,))
    # roots of g and of g' in each panel (one stacked bisection) ...
    dg = jnp.pad(poly_der(g), [(0, 0)] * (g.ndim - 1) + [(0, 1)])
    both, _ = _bisect(jnp.stack([g, dg]), jnp.stack([a, a]), jnp.stack([b, b]))
    r1, tm = both[0], both[1]
    # ... then the roots of g on either side of the root of g'
    halves, _ = _bisect(jnp.stack([g, g]), jnp.stack([a, tm]), jnp.stack([tm, b]))
    return jnp.concatenate([a, b, r1, halves[0], halves[1]], axis=-1)


def _argmax(vals, cands):
    i = jnp.argmax(vals, axis=-1)
    v = jnp.take_along_axis(vals, i[..., None], axis=-1)[..., 0]
    t = jnp.take_along_axis(cands, i[..., None], axis=-1)[..., 0]
    return v, t


def _maximise(f, g, panels, dtype, batch):
    """``max f`` on [0, 1]: the roots of ``g`` (critical points), a 257-point
    safety grid, then Newton polishing of ``f`` itself at the best candidate
    (elementwise in ``t``, derivatives by forward-mode autodiff)."""
    cands = _critical_points(g, panels, dtype, batch)
    grid = jnp.broadcast_to(jnp.linspace(0.0, 1.0, 257, dtype=dtype), batch + (257,))
    cands = jnp.concatenate([cands, grid], axis=-1)
    v, t = _argmax(f(cands), cands)
    t = jax.lax.stop_gradient(t)

    def fs(t):
        return f(t[..., None])[..., 0]

    def d1(t):
        return jax.jvp(fs, (t,), (jnp.ones_like(t),))[1]

    for _ in range(4):
        a, b = jax.jvp(d1, (t,), (jnp.ones_like(t),))
        step = jnp.where(b < 0, safe_div(a, b), 0.0)
        tn = jnp.clip(t - jnp.clip(step, -1 / 256, 1 / 256), 0.0, 1.0)
        vn = fs(tn)
        better = vn > v
        t = jnp.where(better, tn, t)
        v = jnp.where(better, vn, v)
    return v, t


def max_curvature(curve: PHQuintic, *, return_param: bool = False):
    """Exact ``max |kappa|`` over ``t`` in [0, 1] from polynomial roots (SPEC_PH §7.3).

    Args:
        curve: batch ``(*B)``.
        return_param: also return the maximising parameter.

    Returns:
        ``(*B)`` maxima (and ``(*B)`` parameters).

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import planar_hermite, select_min_energy, max_curvature
        >>> c = select_min_energy(planar_hermite(
        ...     jnp.array([0., 0.]), jnp.array([10., 0.]),
        ...     jnp.array([10., 10.]), jnp.array([0., 10.])))
        >>> round(float(max_curvature(c)), 6)
        0.269643
    """
    check_curve("curve", curve)
    v, t = _max_curvature_jit(curve)
    return (v, t) if return_param else v


@jax.jit
def _max_curvature_jit(curve):
    batch = curve.batch_shape
    if curve.dim == 2:
        n, sigma = _planar_polys(curve)
        g = poly_mul(poly_der(n), sigma) - 2 * poly_mul(n, poly_der(sigma))
        f = lambda t: jnp.abs(safe_div(2 * _ev(n, t), _ev(sigma, t) ** 2))  # noqa: E731
    else:
        _, xj, xk, sigma = _spatial_polys(curve)
        rho = 4 * (poly_mul(xj, xj) + poly_mul(xk, xk))
        g = poly_mul(poly_der(rho), sigma) - 4 * poly_mul(rho, poly_der(sigma))
        f = lambda t: safe_div(safe_sqrt(_ev(rho, t)), _ev(sigma, t) ** 2)  # noqa: E731
    return _maximise(f, g, 32, curve.dtype, batch)


def max_torsion(curve: PHQuintic, *, return_param: bool = False):
    """Exact ``max |tau|`` over [0, 1] (0 for planar curves).

    Critical points are the roots of a degree-13 polynomial, isolated on 64
    panels, plus a 257-point safety grid; the best is polished by Newton steps
    on ``|tau|`` itself. Near an inflection ``|tau|`` is unbounded; a curve through an exact
    inflection with non-vanishing torsion numerator returns a huge value, never
    NaN.

    Returns:
        ``(*B)`` maxima (and ``(*B)`` parameters with ``return_param``).
    """
    check_curve("curve", curve)
    v, t = _max_torsion_jit(curve)
    return (v, t) if return_param else v


@jax.jit
def _max_torsion_jit(curve):
    batch = curve.batch_shape
    if curve.dim == 2:
        z = jnp.zeros(batch, dtype=curve.dtype)
        return z, z
    num, rho, sigma = _torsion_polys(curve)
    dnum, drho, dsig = poly_der(num), poly_der(rho), poly_der(sigma)
    h = poly_mul(poly_mul(dnum, sigma), rho) - poly_mul(
        num, 2 * poly_mul(dsig, rho) + poly_mul(sigma, drho)
    )
    big = jnp.asarray(jnp.finfo(curve.dtype).max / 4, dtype=curve.dtype)

    def f(t):
        den = _ev(sigma, t) ** 2 * _ev(rho, t)
        val = jnp.abs(_ev(num, t))
        return jnp.where(den > 0, safe_div(val, den), jnp.where(val > 0, big, 0.0))

    return _maximise(f, h, 64, curve.dtype, batch)


# --------------------------------------------------------------------------
# bending energy


def _gl(n: int, dtype):
    x, w = np.polynomial.legendre.leggauss(n)
    return jnp.asarray(0.5 * (x + 1), dtype=dtype), jnp.asarray(0.5 * w, dtype=dtype)


def energy_integrand(preimage: jax.Array, t: jax.Array) -> jax.Array:
    """``kappa^2 sigma`` at ``t`` (``(M,)`` or ``(*B, M)``) from the preimage: ``(*B, M)``.

    Planar ``4 N^2 / sigma^3``; spatial ``rho / sigma^3`` (SPEC_PH §8.1).
    """
    w = _preimage_eval(preimage, t)
    tt = t[..., None]
    dw = 2 * (
        (preimage[..., 1, None, :] - preimage[..., 0, None, :]) * (1 - tt)
        + (preimage[..., 2, None, :] - preimage[..., 1, None, :]) * tt
    )
    sigma = jnp.sum(w * w, axis=-1)
    if preimage.shape[-1] == 2:
        n = w[..., 0] * dw[..., 1] - dw[..., 0] * w[..., 1]
        num = 4 * n * n
    else:
        x = qmul(qconj(w), dw)
        num = 4 * (x[..., 2] ** 2 + x[..., 3] ** 2)
    return safe_div(num, sigma**3)


def energy_fixed(preimage: jax.Array, nodes: int) -> jax.Array:
    """Bending energy by a plain ``nodes``-point Gauss–Legendre rule: ``(*B)``.

    Planar: ``4 N^2 / sigma^3`` from the power-basis polynomials by Horner's rule
    (about 10 flops a node), which makes ranking candidates cheap. Spatial:
    ``rho / sigma^3`` from ``A(t)``, ``A'(t)`` evaluated directly.
    """
    x, w = _gl(nodes, preimage.dtype)
    if preimage.shape[-1] == 4:
        # spatial: direct evaluation (a smaller graph: faster to compile)
        return jnp.sum(energy_integrand(preimage, x) * w, axis=-1)
    n, sigma = _planar_polys(preimage)
    s = _ev(sigma, x)
    return jnp.sum(safe_div(4 * _ev(n, x) ** 2, s * s * s) * w, axis=-1)


#: Weight of :func:`preimage_spread` in :func:`ranking_energy`: far below any
#: energy gap between distinct candidates, far above rounding noise.
TIE_BREAK = 1e-9


def preimage_spread(preimage: jax.Array) -> jax.Array:
    """``∫|w'|² dt / L²`` [1/m] of quadratic preimages ``(*B, 3, d)`` (``d`` = 2
    planar, 4 spatial), ``L = ∫|w|² dt`` the arc length: how unevenly the
    parametric speed runs, zero for a uniformly parametrised straight line and
    large where ``w`` passes near zero (a stop of the parametrisation).

    It separates candidates of equal bending energy: for collinear Hermite data
    every interpolant is the straight segment (energy 0, rounding noise in
    practice), one of them uniform, the others stopping once or twice.
    """
    w0, w1, w2 = preimage[..., 0, :], preimage[..., 1, :], preimage[..., 2, :]

    def dot(a, b):
        return jnp.sum(a * b, -1)

    a, b = w1 - w0, w2 - w1
    s = (4.0 / 3.0) * (dot(a, a) + dot(a, b) + dot(b, b))
    # ∫|w|² dt: the mean of the speed quartic's Bernstein coefficients
    length = (dot(w0, w0) + dot(w0, w1) + (2.0 * dot(w1, w1) + dot(w0, w2)) / 3.0
              + dot(w1, w2) + dot(w2, w2)) / 5.0
    return safe_div(s, length * length)


def tie_break(preimage: jax.Array) -> jax.Array:
    """:data:`TIE_BREAK` times :func:`preimage_spread`: added to a candidate's
    bending energy, it tells candidates of equal energy (collinear data) apart
    by the geometry, not by rounding: the uniformly parametrised one wins, the
    same way in eager and compiled code and under any small perturbation of the
    data. ``(*B)``."""
    return TIE_BREAK * preimage_spread(preimage)


def ranking_energy(preimage: jax.Array, nodes: int) -> jax.Array:
    """The score that ranks candidate interpolants: :func:`energy_fixed` with
    ``nodes`` nodes plus :func:`tie_break`. ``(*B)``."""
    return energy_fixed(preimage, nodes) + tie_break(preimage)


_RATIO, _LEVELS, _PANEL_NODES = 0.25, 16, 16


def _newton_min(sigma_power, t, lo, hi):
    ds, dds = poly_der(sigma_power), poly_der(poly_der(sigma_power))
    for _ in range(6):
        g = _ev(ds, t[..., None])[..., 0]
        h = _ev(dds, t[..., None])[..., 0]
        step = jnp.where(h > 0, safe_div(g, h), 0.0)
        t = jnp.clip(t - step, lo, hi)
    return t


def _sigma_minima(sigma_power: jax.Array):
    """The global minimiser of the speed quartic on [0, 1] and the best point at
    least 1/4 away from it (the other local minimum when there is one)."""
    dtype = sigma_power.dtype
    grid = jnp.linspace(0.0, 1.0, 65, dtype=dtype)
    vals = _ev(sigma_power, grid)
    i1 = jnp.argmin(vals, axis=-1)
    far = jnp.abs(grid - grid[i1][..., None]) >= 0.25
    i2 = jnp.argmin(jnp.where(far, vals, jnp.inf), axis=-1)
    out = []
    for i in (i1, i2):
        t = grid[i]
        out.append(_newton_min(sigma_power, t, jnp.clip(t - 1 / 64, 0, 1),
                               jnp.clip(t + 1 / 64, 0, 1)))
    return out[0], out[1]


def energy_graded(preimage: jax.Array) -> jax.Array:
    """Bending energy to ~1e-12 relative in float64.

    Gauss–Legendre (16 nodes per panel) on 8 uniform panels refined by panels
    graded geometrically (ratio 1/4, 16 levels, down to ~2e-10) towards the two
    lowest local minima of ``sigma`` on [0, 1]: the integrand's poles are the
    complex roots of ``sigma``, which sit next to those minima when they come
    close to the interval (near-cusps).
    """
    dtype = preimage.dtype
    from ._curve import speed_coefficients

    sig = speed_coefficients(preimage)
    sp = to_power(sig[..., None])[..., 0]
    t1, t2 = _sigma_minima(sp)
    h = jnp.asarray(_RATIO ** np.arange(1, _LEVELS + 1), dtype=dtype)
    base = jnp.broadcast_to(
        jnp.linspace(0.0, 1.0, 9, dtype=dtype), t1.shape + (9,)
    )
    parts = [base]
    for c in (t1, t2):
        c = c[..., None]
        parts += [c, jnp.clip(c - h, 0.0, 1.0), jnp.clip(c + h, 0.0, 1.0)]
    pts = jnp.sort(jnp.concatenate(parts, axis=-1), axis=-1)
    a, b = pts[..., :-1], pts[..., 1:]
    x, w = _gl(_PANEL_NODES, dtype)
    tq = a[..., None] + (b - a)[..., None] * x  # (*B, P, n)
    shape = tq.shape
    f = energy_integrand(preimage, tq.reshape(shape[:-2] + (-1,))).reshape(shape)
    return jnp.sum(jnp.sum(f * w, axis=-1) * (b - a), axis=-1)


def bending_energy(curve: PHQuintic, *, nodes: int | None = None) -> jax.Array:
    """Elastic bending energy ``E = int kappa^2 ds = int_0^1 kappa^2 sigma dt``.

    Args:
        curve: batch ``(*B)``.
        nodes: ``None`` (default) for the accurate graded rule (relative error
            ~1e-12 in float64 even for curves near a cusp, 576 integrand
            evaluations); an int for a plain ``nodes``-point Gauss–Legendre rule
            (cheap, for inner loops and ranking; accurate for fair curves, see
            SPEC_PH §8.2).

    Returns:
        ``(*B)``; 0 for straight segments.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import planar_hermite, bending_energy
        >>> c = planar_hermite(jnp.array([0., 0.]), jnp.array([1., 0.]),
        ...                    jnp.array([1., 0.]), jnp.array([1., 0.]))
        >>> float(bending_energy(c[0]))
        0.0
    """
    check_curve("curve", curve)
    if nodes is None:
        return _energy_graded_jit(curve.preimage)
    if not isinstance(nodes, (int, np.integer)) or nodes < 1:
        raise ValueError(f"`nodes` must be None or an int >= 1, got {nodes!r}")
    return _energy_fixed_jit(curve.preimage, int(nodes))


_energy_graded_jit = jax.jit(energy_graded)
_energy_fixed_jit = jax.jit(energy_fixed, static_argnums=1)


# --------------------------------------------------------------------------
# rotation index and shape (planar)


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["kind", "inflections", "inflection_mask"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class ShapeInfo:
    """Shape of planar PH quintics (SPEC_PH §10).

    Attributes:
        kind: ``(*B)`` int32: 0 = "C" (no inflection), 1 = "S" (one),
            2 = "SS" (two inflections).
        inflections: ``(*B, 2)`` inflection parameters in (0, 1), ascending;
            unused entries hold 0.
        inflection_mask: ``(*B, 2)`` bool, which entries are inflections.
    """

    kind: jax.Array
    inflections: jax.Array
    inflection_mask: jax.Array


SHAPE_NAMES = ("C", "S", "SS")


def _n_bernstein(n):
    c0, c1, c2 = n[..., 0], n[..., 1], n[..., 2]
    return c0, c0 + c1 / 2, c0 + c1 + c2


def _quadratic_roots(c0, c1, c2):
    """Both roots of ``c0 + c1 t + c2 t^2`` (real parts; stable formula)."""
    disc = c1 * c1 - 4 * c2 * c0
    sq = safe_sqrt(disc)
    q = -0.5 * (c1 + jnp.where(c1 >= 0, sq, -sq))
    r1 = safe_div(q, c2, fill=jnp.inf)
    r2 = safe_div(c0, q, fill=jnp.inf)
    lin = safe_div(-c0, c1, fill=jnp.inf)
    r1 = jnp.where(c2 == 0, lin, r1)
    r2 = jnp.where(c2 == 0, jnp.inf, r2)
    return jnp.minimum(r1, r2), jnp.maximum(r1, r2), disc


def classify_shape(curve: PHQuintic) -> ShapeInfo:
    """Classify planar PH quintics as C, S or double-inflection (SS) (SPEC_PH §10).

    Sign changes of the signed curvature ``N(t)`` on (0, 1): ``n0 n2 < 0`` -> S;
    ``n0 n2 > 0`` -> SS iff ``n1 n0 < 0`` and ``n1^2 > n0 n2``, else C.

    Raises:
        ValueError: for spatial curves (the classification is planar).
    """
    if curve.dim != 2:
        raise ValueError(
            f"`curve` must be planar (dim 2) for classify_shape, got dim {curve.dim}"
        )
    check_curve("curve", curve)
    return _classify_jit(curve)


@jax.jit
def _classify_jit(curve):
    n, _ = _planar_polys(curve)
    n0, n1, n2 = _n_bernstein(n)
    s_shape = n0 * n2 < 0
    ss_shape = (n0 * n2 > 0) & (n1 * n0 < 0) & (n1 * n1 > n0 * n2)
    kind = jnp.where(s_shape, 1, jnp.where(ss_shape, 2, 0)).astype(jnp.int32)
    r_lo, r_hi, _ = _quadratic_roots(n[..., 0], n[..., 1], n[..., 2])
    in_lo = (r_lo > 0) & (r_lo < 1)
    in_hi = (r_hi > 0) & (r_hi < 1)
    one = jnp.where(in_lo, r_lo, r_hi)
    infl = jnp.stack(
        [
            jnp.where(kind == 1, one, jnp.where(kind == 2, r_lo, 0.0)),
            jnp.where(kind == 2, r_hi, 0.0),
        ],
        axis=-1,
    )
    mask = jnp.stack([kind >= 1, kind == 2], axis=-1)
    infl = jnp.where(mask, infl, 0.0)
    return ShapeInfo(kind, infl, mask)


def rotation_index(curve: PHQuintic) -> jax.Array:
    """Absolute rotation index ``R_abs = (1/2π) int |kappa| ds`` (planar, exact).

    The tangent angle is ``θ = 2 arg w``; writing ``w(t) = c (t - r1)(t - r2)``
    with its complex roots ``r1, r2`` (closed form), the increment of ``θ`` over
    ``[a, b]`` is ``2 sum_k arg((b - r_k)/(a - r_k))`` exactly, with no branch
    ambiguity. Summing ``|Δθ|`` over the pieces between inflections gives
    ``R_abs`` (SPEC_PH §8.3). Not differentiable (a selection criterion).

    Returns:
        ``(*B)``.
    """
    if curve.dim != 2:
        raise ValueError(
            f"`curve` must be planar (dim 2) for rotation_index, got dim {curve.dim}"
        )
    check_curve("curve", curve)
    return _rotation_index_jit(curve)


def _arg_increment(a, b, r, valid):
    num = (b - r) * jnp.conj(a - r)
    return jnp.where(valid, jnp.angle(jnp.where(valid, num, 1.0)), 0.0)


@jax.jit
def _rotation_index_jit(curve):
    shape = _classify_jit(curve)
    dtype = curve.dtype
    cdt = jnp.result_type(dtype, jnp.complex64)
    wp = to_power(curve.preimage)  # (*B, 3, 2)
    a0, a1, a2 = (jax.lax.complex(wp[..., j, 0], wp[..., j, 1]).astype(cdt)
                  for j in range(3))
    disc = a1 * a1 - 4 * a2 * a0
    sq = jnp.sqrt(disc)
    sq = jnp.where(jnp.real(jnp.conj(a1) * sq) >= 0, sq, -sq)
    q = -0.5 * (a1 + sq)
    quad = jnp.abs(a2) > 0
    lin = (~quad) & (jnp.abs(a1) > 0)
    r1 = jnp.where(quad, q / jnp.where(quad, a2, 1.0),
                   -a0 / jnp.where(lin, a1, 1.0))
    q_ok = quad & (jnp.abs(q) > 0)
    r2 = a0 / jnp.where(q_ok, q, 1.0)
    ok1 = quad | lin
    t1 = jnp.where(shape.inflection_mask[..., 0], shape.inflections[..., 0], 1.0)
    t2 = jnp.where(shape.inflection_mask[..., 1], shape.inflections[..., 1], 1.0)
    brk = jnp.stack([jnp.zeros_like(t1), t1, jnp.maximum(t1, t2), jnp.ones_like(t1)],
                    -1).astype(cdt)
    lo, hi = brk[..., :-1], brk[..., 1:]
    turn = 2 * (_arg_increment(lo, hi, r1[..., None], ok1[..., None])
                + _arg_increment(lo, hi, r2[..., None], q_ok[..., None]))
    return (jnp.sum(jnp.abs(turn), axis=-1) / (2 * np.pi)).astype(dtype)
