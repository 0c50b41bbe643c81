"""Frames along PH quintics: Frenet, Euler–Rodrigues and rotation-minimising.

All frames are returned as rotation matrices whose **columns** are the frame
vectors written in world coordinates, ``F = [t u w]`` (SPEC_PERCEPTION §0, §1.2),
shape ``(*batch, sample, 3, 3)``. Planar curves are embedded in the ``xy`` plane
(``z = 0``): their preimage ``w = u + i v`` becomes the quaternion ``u + v k``
(SPEC_PH §2), so every formula below is the spatial one.

* Frenet ``[t n b]`` (SPEC_PH §9.1): a diagnostic; undefined where
  ``r' x r'' = 0`` (inflections, straight stretches), flips there.
* Euler–Rodrigues frame ``f_k = A (i|j|k) A* / |A|^2`` (SPEC_PH §9.4).
* Rotation-minimising frame ``[t e2 e3]`` (SPEC_PH §9.5):
  ``theta(t) = theta0 - int_0^t 2 X_i / sigma``, ``e2 = cos theta f2 + sin theta f3``,
  with ``X = A* A'`` (SPEC_PH §7.2), computed by panel Gauss–Legendre
  quadrature (vectorised over ``t``) with an exact ``d theta/dt`` rule.
* Double reflection (Wang, Jüttler, Zheng & Liu 2008; SPEC_PH §9.6): the generic
  discrete RMF from sampled points and tangents, a ``lax.scan``.
* Chains of segments with ``e2`` carried across the joins.

Axis names: ``*batch`` leading curve axes, ``segment`` (K), ``sample`` (M).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import eps_for, safe_div, safe_normalize, safe_sqrt
from .._validate import check_finite, check_shape, is_concrete
from ._curve import PHQuintic, check_curve, sample_uniform

# --------------------------------------------------------------------------
# small kernels on one curve: quaternion preimage A (3, 4), parameters t (M,)


def _as_quaternion_preimage(preimage: jax.Array) -> jax.Array:
    """Planar ``(u, v)`` pairs -> quaternions ``u + v k``; quaternions unchanged."""
    if preimage.shape[-1] == 4:
        return preimage
    u, v = preimage[..., 0], preimage[..., 1]
    z = jnp.zeros_like(u)
    return jnp.stack([u, z, z, v], axis=-1)


def _preimage_at(a: jax.Array, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``A(t)`` and ``A'(t)``, each ``(M, 4)``, for ``A = sum A_k b_k^2(t)``."""
    a0, a1, a2 = a[0], a[1], a[2]
    s = (1 - t)[:, None]
    tt = t[:, None]
    val = a0 * s**2 + 2 * a1 * s * tt + a2 * tt**2
    der = 2 * ((a1 - a0) * s + (a2 - a1) * tt)
    return val, der


def _erf_from_values(q: jax.Array) -> jax.Array:
    """Euler–Rodrigues frame ``[f1 f2 f3]`` (columns) of quaternions ``q`` (..., 4).

    ``f_k = q e_k q* / |q|^2`` is the rotation matrix of ``q / |q|``; ``q = 0``
    (a singular point of the curve) gives the identity, with finite gradients.
    """
    a0, a1, a2, a3 = jnp.moveaxis(q, -1, 0)
    s0, s1, s2, s3 = a0**2, a1**2, a2**2, a3**2
    rows = [
        [s0 + s1 - s2 - s3, 2 * (a1 * a2 - a0 * a3), 2 * (a1 * a3 + a0 * a2)],
        [2 * (a1 * a2 + a0 * a3), s0 - s1 + s2 - s3, 2 * (a2 * a3 - a0 * a1)],
        [2 * (a1 * a3 - a0 * a2), 2 * (a2 * a3 + a0 * a1), s0 - s1 - s2 + s3],
    ]
    m = jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)
    n = jnp.sum(q * q, axis=-1)[..., None, None]
    eye = jnp.eye(3, dtype=q.dtype)
    return jnp.where(n > 0, safe_div(m, jnp.broadcast_to(n, m.shape)), eye)


def _x_vector(q: jax.Array, dq: jax.Array) -> jax.Array:
    """Vector part of ``X = A* A'`` (SPEC_PH §7.2): ``(X_i, X_j, X_k)``, (..., 3).

    ``vec(A* A') = a0 a' - a0' a - a x a'`` for ``A = (a0, a)``.
    """
    a0, a = q[..., :1], q[..., 1:]
    d0, da = dq[..., :1], dq[..., 1:]
    return a0 * da - d0 * a - jnp.cross(a, da)


def _twist_rate(a: jax.Array, t: jax.Array) -> jax.Array:
    """ERF angular velocity about the tangent, ``omega_1 = 2 X_i / sigma``: (M,)."""
    q, dq = _preimage_at(a, t)
    xi = _x_vector(q, dq)[..., 0]
    sigma = jnp.sum(q * q, axis=-1)
    return safe_div(2 * xi, sigma)


def _gauss_legendre(nodes: int, dtype) -> tuple[jax.Array, jax.Array]:
    """Gauss–Legendre nodes mapped to [0, 1] and weights summing to 1."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    return jnp.asarray(0.5 * (x + 1), dtype=dtype), jnp.asarray(0.5 * w, dtype=dtype)


def _twist_quadrature(a: jax.Array, t: jax.Array, panels: int, nodes: int):
    """``int_0^t omega_1`` for every ``t`` (M,): panel Gauss–Legendre, no scan.

    ``[0, 1]`` is cut into ``panels`` equal panels; full-panel integrals are
    summed cumulatively and the partial panel ``[a_p, t]`` gets its own
    ``nodes``-point rule, so each value costs one rule on a short interval.
    """
    x, w = _gauss_legendre(nodes, a.dtype)
    h = 1.0 / panels
    starts = jnp.arange(panels, dtype=a.dtype) * h
    full = _twist_rate(a, (starts[:, None] + h * x).reshape(-1)).reshape(panels, nodes)
    cum = jnp.concatenate([jnp.zeros((1,), a.dtype), jnp.cumsum(h * (full @ w))])
    p = jnp.clip(jnp.floor(t * panels), 0, panels - 1).astype(jnp.int32)
    lo = p.astype(a.dtype) * h
    width = t - lo
    part = _twist_rate(a, (lo[:, None] + width[:, None] * x).reshape(-1))
    part = part.reshape(t.shape[0], nodes) @ w
    return cum[p] + width * part


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def _twist_integral(a: jax.Array, t: jax.Array, panels: int, nodes: int):
    """``int_0^t 2 X_i / sigma``; exact derivative ``omega_1(t)`` wrt ``t``."""
    return _twist_quadrature(a, t, panels, nodes)


@_twist_integral.defjvp
def _twist_integral_jvp(panels, nodes, primals, tangents):
    a, t = primals
    da, dt = tangents
    val, dval = jax.jvp(lambda b: _twist_quadrature(b, t, panels, nodes), (a,), (da,))
    return val, dval + _twist_rate(a, t) * dt


def _safe_atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """``atan2(y, x)`` with value 0 and finite gradients at ``(0, 0)``."""
    ok = (x * x + y * y) > 0
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0), jnp.where(ok, x, 1)), 0)


def _angle_in_normal_plane(f: jax.Array, v: jax.Array, scale2: jax.Array):
    """Angle of ``v`` (projected on the normal plane) from ``f2`` towards ``f3``.

    A projection shorter than ``64 eps sqrt(scale2)`` (``v`` along the tangent,
    up to rounding) gives 0, i.e. ``f2``.
    """
    y, x = v @ f[:, 2], v @ f[:, 1]
    small = (x * x + y * y) <= (64 * eps_for(v.dtype)) ** 2 * scale2
    return _safe_atan2(jnp.where(small, 0, y), jnp.where(small, 0, x))


def _default_normal(tangent: jax.Array) -> jax.Array:
    """Camera-friendly ``e2``: horizontal, left of the tangent (``z x t``)."""
    zhat = jnp.zeros_like(tangent).at[2].set(1)
    return jnp.cross(zhat, tangent)


def _rotate_normal_plane(f: jax.Array, c: jax.Array, s: jax.Array) -> jax.Array:
    """``[f1, c f2 + s f3, -s f2 + c f3]`` for ``f`` (M, 3, 3), ``c, s`` (M,)."""
    c, s = c[:, None], s[:, None]
    f1, f2, f3 = f[..., 0], f[..., 1], f[..., 2]
    return jnp.stack([f1, c * f2 + s * f3, -s * f2 + c * f3], axis=-1)


def _theta0_kernel(a: jax.Array, normal: jax.Array) -> jax.Array:
    """``theta0`` placing ``e2(0)`` along ``normal`` projected on the normal plane.

    A normal parallel to the tangent (no projection) falls back to
    ``theta0 = 0`` (``e2(0) = f2(0)``).
    """
    return _angle_in_normal_plane(
        _erf_from_values(a[0]), normal, jnp.sum(normal * normal)
    )


def _default_theta0_kernel(a: jax.Array) -> jax.Array:
    """``theta0`` for ``e2(0) = z x t(0)`` (horizontal, left); 0 for vertical ``t``."""
    f = _erf_from_values(a[0])
    return _angle_in_normal_plane(f, _default_normal(f[:, 0]), jnp.ones((), a.dtype))


def _rmf_kernel(a, t, theta0, panels, nodes):
    q, _ = _preimage_at(a, t)
    theta = theta0 - _twist_integral(a, t, panels, nodes)
    frames = _rotate_normal_plane(_erf_from_values(q), jnp.cos(theta), jnp.sin(theta))
    return frames, theta


def _frenet_kernel(a, t, tol):
    q, dq = _preimage_at(a, t)
    f = _erf_from_values(q)
    x = _x_vector(q, dq)
    xj, xk = x[..., 1], x[..., 2]
    r2 = xj**2 + xk**2
    # |r' x r''| / (|r'| |r''|) = sqrt(X_j^2 + X_k^2) / (|A| |A'|) is the sine of the
    # angle between r' and r''; |A'| is replaced by the bound
    # 2 (|A1 - A0| (1-t) + |A2 - A1| t) >= |A'| on its rounding error, so points
    # with A' ~ 0 (r'' ~ 0) are flagged too.
    d10 = safe_sqrt(jnp.sum((a[1] - a[0]) ** 2))
    d21 = safe_sqrt(jnp.sum((a[2] - a[1]) ** 2))
    scale2 = jnp.sum(q * q, -1) * (2 * (d10 * (1 - t) + d21 * t)) ** 2
    singular = r2 <= (tol**2) * scale2
    # n = (X_k f2 - X_j f3)/sqrt(X_j^2 + X_k^2) (SPEC_PH §7.2); fallback n = f2
    c = jnp.where(singular, 1, xk)
    s = jnp.where(singular, 0, -xj)
    norm = safe_sqrt(jnp.where(singular, 1, r2))
    return _rotate_normal_plane(f, c / norm, s / norm), singular


def _double_reflection_kernel(x: jax.Array, tan: jax.Array, r0: jax.Array):
    """One curve: points (M, 3), unit tangents (M, 3), reference (3,) -> (M, 3, 3)."""
    tiny = jnp.asarray(jnp.finfo(x.dtype).tiny, x.dtype)
    r0 = safe_normalize(r0 - (r0 @ tan[0]) * tan[0])

    def reflect(v, c, y):
        ok = c > tiny
        return y - jnp.where(ok, 2 * (v @ y) / jnp.where(ok, c, 1), 0) * v

    def step(r, xs):
        xk, xk1, tk, tk1 = xs
        v1 = xk1 - xk
        c1 = v1 @ v1
        r_l = reflect(v1, c1, r)
        t_l = reflect(v1, c1, tk)
        v2 = tk1 - t_l
        c2 = v2 @ v2
        r1 = reflect(v2, c2, r_l)
        return r1, r1

    _, rs = jax.lax.scan(step, r0, (x[:-1], x[1:], tan[:-1], tan[1:]))
    r = jnp.concatenate([r0[None], rs], axis=0)
    return jnp.stack([tan, r, jnp.cross(tan, r)], axis=-1)


# --------------------------------------------------------------------------
# eager validation helpers


def _checked_curve(name: str, curve) -> PHQuintic:
    if not isinstance(curve, PHQuintic):
        raise TypeError(f"`{name}` must be a PHQuintic, got {type(curve).__name__}")
    if is_concrete(curve.preimage):
        check_curve(name, curve)
    return curve


def _checked_params(name: str, t, batch: tuple[int, ...], dtype) -> jax.Array:
    """``t`` of shape ``(M,)`` or ``(*batch, M)``, finite, in ``[0, 1]``."""
    shape = tuple(np.shape(t))
    if len(shape) == 0:
        raise ValueError(f"`{name}` must be an array of shape (M,), got shape ()")
    try:
        np.broadcast_shapes(shape[:-1], batch)
    except ValueError:
        raise ValueError(
            f"`{name}` must have shape (M,) or (*batch, M) with batch {batch}, "
            f"got {shape}"
        ) from None
    if shape[-1] < 1:
        raise ValueError(f"`{name}` must hold at least one parameter, got {shape}")
    check_finite(name, t)
    if is_concrete(t):
        arr = np.asarray(t)
        bad = (arr < 0) | (arr > 1)
        if bad.any():
            idx = np.argwhere(bad)[0]
            raise ValueError(
                f"`{name}` must lie in [0, 1], got {arr[tuple(idx)]} at index "
                f"{[int(i) for i in idx]}"
            )
    return jnp.asarray(t, dtype=dtype)


def _checked_static_int(name: str, value, minimum: int = 1) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
        raise ValueError(f"`{name}` must be an int >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"`{name}` must be an int >= {minimum}, got {value}")
    return int(value)


def _checked_batched(name, x, trailing, batch, dtype) -> jax.Array:
    check_shape(name, x, trailing)
    lead = tuple(np.shape(x))[: np.ndim(x) - len(trailing)]
    try:
        np.broadcast_shapes(lead, batch)
    except ValueError:
        want = "(*batch" + "".join(f", {d}" for d in trailing) + ")"
        raise ValueError(
            f"`{name}` must have shape {want} broadcastable to batch {batch}, "
            f"got {tuple(np.shape(x))}"
        ) from None
    check_finite(name, x)
    return jnp.asarray(x, dtype=dtype)


def _checked_start(theta0, initial_normal, batch, dtype):
    """Validate the initial-frame options: ``(mode, value)`` for the jitted core."""
    if theta0 is not None and initial_normal is not None:
        raise ValueError("give at most one of `theta0` and `initial_normal`, got both")
    if theta0 is not None:
        return "theta0", _checked_batched("theta0", theta0, (), batch, dtype)
    if initial_normal is not None:
        n = _checked_batched("initial_normal", initial_normal, (3,), batch, dtype)
        return "normal", n
    return "default", jnp.zeros((), dtype)


def _initial_theta0(a: jax.Array, mode: str, value: jax.Array) -> jax.Array:
    """``theta0`` (*batch) of quaternion preimages ``a`` (*batch, 3, 4)."""
    if mode == "theta0":
        return jnp.broadcast_to(value, a.shape[:-2])
    if mode == "normal":
        return jnp.vectorize(_theta0_kernel, signature="(3,k),(3)->()")(a, value)
    return jnp.vectorize(_default_theta0_kernel, signature="(3,k)->()")(a)


# --------------------------------------------------------------------------
# jitted cores (one compile per shape, dtype and static option)


@jax.jit
def _erf_core(pre, t):
    a = _as_quaternion_preimage(pre)
    kernel = lambda a, t: _erf_from_values(_preimage_at(a, t)[0])  # noqa: E731
    return jnp.vectorize(kernel, signature="(3,k),(m)->(m,3,3)")(a, t)


@jax.jit
def _frenet_core(pre, t, tol):
    a = _as_quaternion_preimage(pre)
    kernel = jnp.vectorize(_frenet_kernel, signature="(3,k),(m),()->(m,3,3),(m)")
    return kernel(a, t, tol)


@functools.partial(jax.jit, static_argnames=("mode", "panels", "nodes"))
def _rmf_core(pre, t, start, *, mode, panels, nodes):
    a = _as_quaternion_preimage(pre)
    th0 = _initial_theta0(a, mode, start)
    kernel = functools.partial(_rmf_kernel, panels=panels, nodes=nodes)
    return jnp.vectorize(kernel, signature="(3,k),(m),()->(m,3,3),(m)")(a, t, th0)


@jax.jit
def _double_reflection_core(x, tan, r0):
    tan = safe_normalize(tan)
    kernel = jnp.vectorize(
        _double_reflection_kernel, signature="(m,3),(m,3),(3)->(m,3,3)"
    )
    return kernel(x, tan, r0)


_BENIGN = np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [1.0, 0, 0, 0]])


@functools.partial(jax.jit, static_argnames=("mode", "panels", "nodes"))
def _chain_core(pre, t, start, valid, *, mode, panels, nodes):
    a = _as_quaternion_preimage(pre)
    batch = a.shape[:-2]
    lead, k = batch[:-1], batch[-1]
    dtype = a.dtype
    a = jnp.where(valid[..., None, None], a, jnp.asarray(_BENIGN, dtype=dtype))

    ends = jnp.asarray([0.0, 1.0], dtype=dtype)
    flat = a.reshape(-1, 3, 4)
    f_ends = jax.vmap(lambda q: _erf_from_values(_preimage_at(q, ends)[0]))(flat)
    f_ends = f_ends.reshape(batch + (2, 3, 3))
    f_start, f_end = f_ends[..., 0, :, :], f_ends[..., 1, :, :]
    twist = jax.vmap(lambda q: _twist_integral(q, ends[1:], panels, nodes)[0])(flat)
    dtheta = -twist.reshape(batch) * valid.astype(dtype)  # (*B, K)

    # previous valid segment of each segment (-1 if none), by a running maximum
    idx = jnp.broadcast_to(jnp.arange(k), batch)
    last_valid = jax.lax.cummax(jnp.where(valid, idx, -1), axis=len(batch) - 1)
    prev = jnp.concatenate(
        [jnp.full(lead + (1,), -1, last_valid.dtype), last_valid[..., :-1]], axis=-1
    )
    prev_f_end = jnp.take_along_axis(
        f_end, jnp.maximum(prev, 0)[..., None, None], axis=-3
    )
    # gamma: angle of the previous segment's f2(1) in this segment's start ERF
    e_in = prev_f_end[..., :, 1]
    gamma = _safe_atan2(
        jnp.sum(e_in * f_start[..., :, 2], -1), jnp.sum(e_in * f_start[..., :, 1], -1)
    )
    inc = jnp.where(valid & (prev >= 0), gamma, 0)

    first = jnp.argmax(valid, axis=-1)  # first valid segment (0 if none)
    a_first = jnp.take_along_axis(a, first[..., None, None, None], axis=-3)
    th_start = _initial_theta0(a_first[..., 0, :, :], mode, start)
    # theta0_k = theta_start + sum_{j<k} dtheta_j + sum_{j<=k} inc_j
    before = jnp.cumsum(dtheta, axis=-1) - dtheta
    th0 = th_start[..., None] + before + jnp.cumsum(inc, axis=-1)

    kernel = functools.partial(_rmf_kernel, panels=panels, nodes=nodes)
    frames, _ = jnp.vectorize(kernel, signature="(3,k),(m),()->(m,3,3),(m)")(a, t, th0)
    return jnp.where(valid[..., None, None, None], frames, 0)


# --------------------------------------------------------------------------
# public API


def erf_frames(curve: PHQuintic, t) -> jax.Array:
    """Euler–Rodrigues frames ``[f1 f2 f3]`` of PH quintics (SPEC_PH §9.4).

    ``f_k = A(t) (i|j|k) A(t)* / |A(t)|^2``: orthonormal, right-handed, rational
    in ``t``, defined at inflections; ``f1`` is the unit tangent. Not
    rotation-minimising in general. Planar curves (``A = u + v k``) give
    ``[t, J t, z]`` with ``J`` the +90° rotation.

    Args:
        curve: batch ``(*B)`` of planar or spatial PH quintics.
        t: parameters in ``[0, 1]``, ``(M,)`` shared or ``(*B, M)``.

    Returns:
        ``(*B, M, 3, 3)`` rotation matrices (columns ``f1, f2, f3``), curve dtype.
        A singular point (``A(t) = 0``) gives the identity.

    Raises:
        TypeError: ``curve`` is not a :class:`PHQuintic`.
        ValueError: ``t`` has a wrong shape, is not finite or leaves ``[0, 1]``.
    """
    curve = _checked_curve("curve", curve)
    t = _checked_params("t", t, curve.batch_shape, curve.dtype)
    return _erf_core(curve.preimage, t)


def frenet_frames(curve: PHQuintic, t, *, tol=None) -> tuple[jax.Array, jax.Array]:
    """Frenet frames ``[t n b]`` of PH quintics, with a singularity flag.

    ``t = r'/|r'|``, ``b = (r' x r'')/|r' x r''|``, ``n = b x t`` (SPEC_PH §9.1),
    computed from the preimage: ``n = (X_k f2 - X_j f3)/sqrt(X_j^2 + X_k^2)`` with
    ``X = A* A'`` and the Euler–Rodrigues frame ``f`` (SPEC_PH §7.2). Planar
    curves lie in the ``xy`` plane and get ``b = +z`` on left turns, ``-z`` on
    right turns. Thesis eqs 4.1–4.3 (with ``n``, ``b`` as corrected in SPEC_PH §13).

    Args:
        curve: batch ``(*B)`` of planar or spatial PH quintics.
        t: parameters in ``[0, 1]``, ``(M,)`` shared or ``(*B, M)``.
        tol: threshold on ``|r' x r''| / (|r'| |r''|)`` (the sine of the angle
            between ``r'`` and ``r''``, with ``|r''|`` replaced by a bound on its
            rounding scale so that ``r'' ~ 0`` is caught) below which a point is
            flagged; default ``sqrt(eps)`` of the dtype.

    Returns:
        ``(frames, singular)``: frames ``(*B, M, 3, 3)`` (columns ``t, n, b``) in
        the curve dtype and a bool ``(*B, M)`` flag for ill-defined points
        (inflections, straight stretches, ``A' = 0``). At flagged points the
        frame falls back to the Euler–Rodrigues frame (``n = f2``, ``b = f3``;
        for planar curves the left-turn frame ``[t, J t, z]``), with finite
        values and gradients. The frame flips across an inflection.

    Raises:
        TypeError: ``curve`` is not a :class:`PHQuintic`.
        ValueError: ``t`` has a wrong shape, is not finite or leaves ``[0, 1]``.
    """
    curve = _checked_curve("curve", curve)
    dtype = curve.dtype
    t = _checked_params("t", t, curve.batch_shape, dtype)
    if tol is None:
        tol = np.sqrt(eps_for(dtype))
    tol = jnp.asarray(_checked_batched("tol", tol, (), curve.batch_shape, dtype))
    return _frenet_core(curve.preimage, t, tol)


def rmf_frames(
    curve: PHQuintic,
    t,
    *,
    theta0=None,
    initial_normal=None,
    panels: int = 8,
    nodes: int = 16,
    return_angle: bool = False,
):
    """Exact rotation-minimising frames ``[t e2 e3]`` of PH quintics (SPEC_PH §9.5).

    ``theta(t) = theta0 - int_0^t 2 X_i(xi)/sigma(xi) d xi``,
    ``e2 = cos theta f2 + sin theta f3``, ``e3 = -sin theta f2 + cos theta f3``, with
    ``X = A* A'`` and the Euler–Rodrigues frame ``f_k = A (i|j|k) A*/|A|^2``
    (Choi & Han 2002; Farouki 2002). The integrand is smooth on ``[0, 1]`` (poles
    only at the complex roots of ``sigma``): no inflection problem, unlike the
    Frenet-based thesis eqs 4.8–4.17. The integral uses ``panels`` x ``nodes``
    Gauss–Legendre points cumulatively plus one rule per ``t`` (no scan); the
    derivative wrt ``t`` is the exact integrand. Planar curves give the
    constant-offset frame ``[t, J t, z]`` rotated by ``theta0``.

    The default initial frame is camera-friendly (SPEC_PERCEPTION §1.2): ``e2(0)``
    horizontal, pointing left of ``t(0)`` (``z x t``) and ``e3 = t x e2`` up; for a
    vertical start tangent it falls back to ``e2(0) = f2(0)``.

    Args:
        curve: batch ``(*B)`` of planar or spatial PH quintics.
        t: parameters in ``[0, 1]``, ``(M,)`` shared or ``(*B, M)``; for frames
            equally spaced in arc length pass the ``t`` from
            ``sample_uniform(curve, num, return_params=True)`` (or use
            :func:`uniform_rmf_frames`).
        theta0: optional initial angle of ``e2`` from the ERF vector ``f2(0)``
            towards ``f3(0)``, ``()`` or ``(*B)``.
        initial_normal: optional ``(3,)`` or ``(*B, 3)`` vector; ``e2(0)`` is its
            normalised projection on the normal plane at ``t = 0``. At most one
            of ``theta0`` and ``initial_normal``.
        panels: number of equal quadrature panels on ``[0, 1]`` (static).
        nodes: Gauss–Legendre nodes per panel (static). The defaults reach
            ~1e-14 on fair curves; raise them for near-cusps (``sigma`` with a
            root close to ``[0, 1]``, SPEC_PH §8.2).
        return_angle: also return ``theta`` ``(*B, M)``.

    Returns:
        Frames ``(*B, M, 3, 3)`` (columns ``t, e2, e3``) in the curve dtype, or
        ``(frames, theta)`` with ``return_angle``.

    Raises:
        TypeError: ``curve`` is not a :class:`PHQuintic`.
        ValueError: bad ``t`` (shape, non-finite, outside ``[0, 1]``), both
            ``theta0`` and ``initial_normal``, or mis-shaped options.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax.geometry._curve import PHQuintic
        >>> from phjax.geometry._frames import rmf_frames
        >>> pre = jnp.array([[1.0, 0.0, 0.0, 0.0], [1.0, 0.1, 0.2, 0.0],
        ...                  [1.0, 0.0, 0.3, 0.1]])
        >>> c = PHQuintic.from_preimage(jnp.zeros(3), pre)
        >>> f = rmf_frames(c, jnp.array([0.0, 1.0]))
        >>> f[0].round(6).tolist()  # start: e2 horizontal left, e3 up
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        >>> bool(jnp.allclose(f[1].T @ f[1], jnp.eye(3), atol=1e-6))
        True
    """
    curve = _checked_curve("curve", curve)
    panels = _checked_static_int("panels", panels)
    nodes = _checked_static_int("nodes", nodes)
    batch, dtype = curve.batch_shape, curve.dtype
    t = _checked_params("t", t, batch, dtype)
    mode, start = _checked_start(theta0, initial_normal, batch, dtype)
    frames, theta = _rmf_core(
        curve.preimage, t, start, mode=mode, panels=panels, nodes=nodes
    )
    return (frames, theta) if return_angle else frames


def uniform_rmf_frames(
    curve: PHQuintic,
    num: int,
    *,
    theta0=None,
    initial_normal=None,
    panels: int = 8,
    nodes: int = 16,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """RMFs at ``num`` points equally spaced in arc length (ends included).

    Args:
        curve: batch ``(*B)``.
        num: number of samples (>= 2, static).
        theta0, initial_normal, panels, nodes: as in :func:`rmf_frames`.

    Returns:
        ``(points, frames, t)``: ``(*B, num, dim)``, ``(*B, num, 3, 3)`` and the
        parameters ``(*B, num)``.
    """
    curve = _checked_curve("curve", curve)
    points, t = sample_uniform(curve, num, return_params=True)
    t = jnp.clip(t, 0, 1)
    frames = rmf_frames(
        curve,
        t,
        theta0=theta0,
        initial_normal=initial_normal,
        panels=panels,
        nodes=nodes,
    )
    return points, frames, t


def double_reflection_frames(points, tangents, r0) -> jax.Array:
    """Discrete rotation-minimising frames by double reflection (SPEC_PH §9.6).

    Wang, Jüttler, Zheng & Liu (2008): ``r_{k+1}`` is ``r_k`` reflected in the
    bisector plane of ``x_k, x_{k+1}`` and then in the plane that maps the
    reflected tangent to ``t_{k+1}``; ``s = t x r``. Global error ``O(h^4)`` for
    samples of a smooth curve. Generic (any curve); a ``lax.scan`` over samples.
    A reflection with a zero vector (repeated point or tangent) is skipped.

    Args:
        points: samples ``x_k``, ``(*B, M, 3)``.
        tangents: tangents at the samples, ``(*B, M, 3)``; normalised here.
        r0: reference vector at the first sample, ``(*B, 3)`` or ``(3,)``; its
            normalised projection on the normal plane of ``t_0`` is ``r_0``.

    Returns:
        ``(*B, M, 3, 3)`` frames with columns ``t, r, s``, in the float dtype
        of the inputs.

    Raises:
        ValueError: wrong trailing shapes, mismatched ``M``, non-finite inputs or
            zero tangents.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax.geometry._frames import double_reflection_frames
        >>> s = jnp.linspace(0.0, 1.0, 5)
        >>> x = jnp.stack([jnp.cos(s), jnp.sin(s), 0 * s], -1)  # planar arc
        >>> t = jnp.stack([-jnp.sin(s), jnp.cos(s), 0 * s], -1)
        >>> f = double_reflection_frames(x, t, jnp.array([0.0, 0.0, 1.0]))
        >>> f[-1, :, 1].round(6).tolist()  # r stays along +z
        [0.0, 0.0, 1.0]
    """
    check_shape("points", points, (None, 3))
    check_shape("tangents", tangents, (None, 3))
    check_shape("r0", r0, (3,))
    m_p, m_t = np.shape(points)[-2], np.shape(tangents)[-2]
    if m_p != m_t:
        raise ValueError(
            f"`tangents` must have the same number of samples as `points` ({m_p}), "
            f"got {m_t}"
        )
    if m_p < 1:
        raise ValueError("`points` must hold at least one sample, got 0")
    for name, x in (("points", points), ("tangents", tangents), ("r0", r0)):
        check_finite(name, x)
    if is_concrete(tangents):
        nrm = np.linalg.norm(np.asarray(tangents, dtype=float), axis=-1)
        if (nrm == 0).any():
            idx = np.argwhere(nrm == 0)[0]
            raise ValueError(
                f"`tangents` must be non-zero vectors, got a zero vector at batch "
                f"index {[int(i) for i in idx]}"
            )
    dtype = jnp.result_type(*(jnp.asarray(x).dtype for x in (points, tangents, r0)))
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    x, tan, r = (jnp.asarray(v, dtype=dtype) for v in (points, tangents, r0))
    return _double_reflection_core(x, tan, r)


def chain_rmf_frames(
    curves: PHQuintic,
    t,
    *,
    theta0=None,
    initial_normal=None,
    mask=None,
    panels: int = 8,
    nodes: int = 16,
) -> jax.Array:
    """Rotation-minimising frames along chains of PH segments, continuous at joins.

    Each segment gets the exact RMF of :func:`rmf_frames`; the angle ``theta0``
    of segment ``k+1`` is chosen so that its ``e2(0)`` equals ``e2(1)`` of the
    previous valid segment (projected on the new normal plane, which is exact
    when the tangent directions agree, i.e. a G¹/C¹ chain). Everything is a
    cumulative sum over segments: ``theta0_{k+1} = theta0_k + Δtheta_k + gamma_k``
    with ``Δtheta_k = -int_0^1 2X_i/sigma`` and ``gamma_k`` the angle between the
    two ERFs at the join. The whole chain is rotation-minimising.

    Args:
        curves: PH quintics with batch ``(*B, K)`` (``K`` segments, last batch axis).
        t: parameters in ``[0, 1]`` per segment, ``(M,)`` shared or ``(*B, K, M)``
            (e.g. per-segment uniform arc length from ``sample_uniform``).
        theta0, initial_normal: initial frame of the first valid segment, as in
            :func:`rmf_frames`; shapes ``()``/``(*B)`` and ``(3,)``/``(*B, 3)``.
        mask: optional bool ``(*B, K)``, True for valid segments. Invalid
            segments are skipped (``e2`` is carried from the previous valid
            segment to the next one) and their frames are zeros; their
            preimage may hold any finite padding.
        panels, nodes: quadrature of :func:`rmf_frames` (static).

    Returns:
        ``(*B, K, M, 3, 3)`` frames (columns ``t, e2, e3``) in the curve dtype.

    Raises:
        TypeError: ``curves`` is not a :class:`PHQuintic`.
        ValueError: no segment axis, bad ``t``, ``mask`` or options.
    """
    curves = _checked_curve("curves", curves)
    panels = _checked_static_int("panels", panels)
    nodes = _checked_static_int("nodes", nodes)
    batch, dtype = curves.batch_shape, curves.dtype
    if len(batch) < 1:
        raise ValueError(
            "`curves` must have a segment axis: batch shape (*B, K), got ()"
        )
    t = _checked_params("t", t, batch, dtype)
    mode, start = _checked_start(theta0, initial_normal, batch[:-1], dtype)
    if mask is None:
        valid = jnp.ones(batch, dtype=bool)
    else:
        check_shape("mask", mask, (batch[-1],))
        try:
            np.broadcast_shapes(np.shape(mask), batch)
        except ValueError:
            raise ValueError(
                f"`mask` must have shape (*B, K) = {batch}, got {np.shape(mask)}"
            ) from None
        valid = jnp.broadcast_to(jnp.asarray(mask, dtype=bool), batch)
    return _chain_core(
        curves.preimage, t, start, valid, mode=mode, panels=panels, nodes=nodes
    )
