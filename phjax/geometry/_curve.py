"""The PH quintic type and its exact geometry: points, derivatives, speed, length.

A planar PH quintic has hodograph ``r'(t) = w(t)^2`` with the complex quadratic
preimage ``w = w0 (1-t)^2 + w1 2(1-t)t + w2 t^2``; a spatial one has
``r'(t) = A(t) i A(t)*`` with a quaternion quadratic ``A``. The preimage is the
state; control points, speed ``sigma(t) = |w|^2`` (or ``|A|^2``), arc length
``s(t)`` and total length ``S`` derive from it exactly (SPEC_PH §4.1, §5.1, §6).

Axis names: ``*batch`` leading curve axes, ``sample`` (M) parameter values.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import check_finite, is_concrete
from ._bernstein import bernstein_product, power_matrix
from ._quaternion import q_i_conj


def _cmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Complex product of real pairs ``(..., 2)``."""
    return jnp.stack(
        [
            a[..., 0] * b[..., 0] - a[..., 1] * b[..., 1],
            a[..., 0] * b[..., 1] + a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _sym_product(k: int):
    """The symmetrised bilinear map ``(a, b) -> (a r' b)`` giving the hodograph."""
    if k == 2:
        return _cmul
    return lambda a, b: 0.5 * (q_i_conj(a, b) + q_i_conj(b, a))


def hodograph_coefficients(preimage: jax.Array) -> jax.Array:
    """Quartic Bernstein coefficients of ``r'``: ``(*B, 5, dim)``.

    ``h = (w0^2, w0 w1, (2 w1^2 + w0 w2)/3, w1 w2, w2^2)`` (planar, complex
    products) and the quaternion analogue ``A_a i A_b*`` symmetrised (spatial).
    """
    return bernstein_product(preimage, preimage, op=_sym_product(preimage.shape[-1]))


def speed_coefficients(preimage: jax.Array) -> jax.Array:
    """Quartic Bernstein coefficients of ``sigma(t)``: ``(*B, 5)``."""
    dot = lambda a, b: jnp.sum(a * b, axis=-1, keepdims=True)  # noqa: E731
    return bernstein_product(preimage, preimage, op=dot)[..., 0]


def control_points_from_preimage(p0: jax.Array, preimage: jax.Array) -> jax.Array:
    """``P_{k+1} = P_k + h_k / 5`` with ``P_0 = p0``: ``(*B, 6, dim)``."""
    h = hodograph_coefficients(preimage)
    p0 = jnp.broadcast_to(p0, h.shape[:-2] + h.shape[-1:])
    return jnp.concatenate(
        [p0[..., None, :], p0[..., None, :] + jnp.cumsum(h, axis=-2) / 5], axis=-2
    )


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["control_points", "preimage"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class PHQuintic:
    """PH quintics in Bernstein form; all leaves share leading batch axes.

    Attributes:
        control_points: ``(*batch, 6, dim)``, dim 2 (planar) or 3 (spatial).
        preimage: ``(*batch, 3, k)``: ``w_j`` as real pairs ``(u, v)`` (k = 2) or
            quaternions ``(a0, a1, a2, a3)`` scalar first (k = 4).

    Build with :meth:`from_preimage` (or :func:`planar_hermite`,
    :func:`spatial_hermite`); the control points must be consistent with the
    preimage (``P_0`` is the start point, the rest follow from it).
    """

    control_points: jax.Array
    preimage: jax.Array

    def __post_init__(self):
        cp, pre = self.control_points, self.preimage
        if not (hasattr(cp, "shape") and hasattr(pre, "shape")):
            return  # placeholder leaves (e.g. inside tree transformations)
        if len(cp.shape) < 2 or len(pre.shape) < 2:
            return
        dim, k = cp.shape[-1], pre.shape[-1]
        if (dim, k) not in ((2, 2), (3, 4)):
            raise ValueError(
                f"PHQuintic needs (dim, k) in {{(2, 2), (3, 4)}}, got {(dim, k)}"
            )
        if cp.shape[-2] != 6 or pre.shape[-2] != 3:
            raise ValueError(
                "PHQuintic needs control_points (..., 6, dim) and preimage "
                f"(..., 3, k), got {tuple(cp.shape)} and {tuple(pre.shape)}"
            )

    @classmethod
    def from_preimage(cls, p0, preimage) -> PHQuintic:
        """The PH quintic starting at ``p0`` (*B, dim) with preimage (*B, 3, k)."""
        preimage = jnp.asarray(preimage)
        if not jnp.issubdtype(preimage.dtype, jnp.floating):
            preimage = preimage.astype(jnp.result_type(float))
        p0 = jnp.asarray(p0, dtype=preimage.dtype)
        cp = control_points_from_preimage(p0, preimage)
        batch = cp.shape[:-2]
        return cls(cp, jnp.broadcast_to(preimage, batch + preimage.shape[-2:]))

    @property
    def dim(self) -> int:
        """Spatial dimension, 2 or 3."""
        return self.control_points.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch axes."""
        return tuple(self.control_points.shape[:-2])

    @property
    def dtype(self):
        return self.control_points.dtype

    @property
    def start(self) -> jax.Array:
        """Start points ``(*batch, dim)``."""
        return self.control_points[..., 0, :]

    @property
    def end(self) -> jax.Array:
        """End points ``(*batch, dim)``."""
        return self.control_points[..., 5, :]

    def __getitem__(self, idx) -> PHQuintic:
        if not isinstance(idx, tuple):
            idx = (idx,)
        cp = self.control_points[idx + (Ellipsis, slice(None), slice(None))]
        pre = self.preimage[idx + (Ellipsis, slice(None), slice(None))]
        return PHQuintic(cp, pre)

    def __len__(self) -> int:
        return self.batch_shape[0]


def check_curve(name: str, curve) -> PHQuintic:
    """Validate a :class:`PHQuintic` argument eagerly."""
    if not isinstance(curve, PHQuintic):
        raise TypeError(f"`{name}` must be a PHQuintic, got {type(curve).__name__}")
    if not is_concrete(curve.control_points):
        return curve
    check_finite(f"{name}.control_points", curve.control_points, 2)
    check_finite(f"{name}.preimage", curve.preimage, 2)
    return curve


def check_params(name: str, t, dtype) -> jax.Array:
    """Validate a parameter array: ndim >= 1, finite; cast to ``dtype``."""
    if isinstance(t, (float, int)):
        raise ValueError(f"`{name}` must be an array of shape (M,), got a scalar {t}")
    if np.ndim(t) == 0:
        raise ValueError(f"`{name}` must be an array of shape (M,), got shape ()")
    check_finite(name, t)
    return jnp.asarray(t, dtype=dtype)


# --------------------------------------------------------------------------
# power-basis kernels (Horner); t is (M,) shared or (*B, M) per curve


def _horner_vec(a: jax.Array, t: jax.Array) -> jax.Array:
    """``a`` (*B, n+1, d) power coefficients, ``t`` (M,) or (*B, M) -> (*B, M, d)."""
    tt = t[..., None]
    n = a.shape[-2] - 1
    acc = a[..., n, None, :]
    for j in range(n - 1, -1, -1):
        acc = acc * tt + a[..., j, None, :]
    return acc


def _horner_scalar(a: jax.Array, t: jax.Array) -> jax.Array:
    """``a`` (*B, n+1) power coefficients, ``t`` (M,) or (*B, M) -> (*B, M)."""
    n = a.shape[-1] - 1
    acc = a[..., n, None]
    for j in range(n - 1, -1, -1):
        acc = acc * t + a[..., j, None]
    return acc


def _mat(n: int, dtype) -> jax.Array:
    return jnp.asarray(power_matrix(n), dtype=dtype)


def position_power(curve: PHQuintic) -> jax.Array:
    """Power coefficients of ``r(t)`` about ``P0``: ``(*B, 6, dim)``."""
    cp = curve.control_points
    rel = cp - cp[..., :1, :]
    a = jnp.einsum("jk,...kd->...jd", _mat(5, cp.dtype), rel)
    return a.at[..., 0, :].set(cp[..., 0, :])


def _derivative_power(a: jax.Array, order: int) -> jax.Array:
    for _ in range(order):
        n = a.shape[-2] - 1
        if n == 0:
            return jnp.zeros_like(a)
        a = a[..., 1:, :] * jnp.arange(1, n + 1, dtype=a.dtype)[:, None]
    return a


def evaluate(curve: PHQuintic, t, *, derivative: int = 0) -> jax.Array:
    """Points (or the ``derivative``-th derivative) of PH quintics.

    Args:
        curve: batch ``(*B)`` of curves.
        t: parameters, shape ``(M,)`` shared by the batch (or ``(*B, M)``).
        derivative: 0 for positions, 1 for ``r'``, ..., up to 5.

    Returns:
        ``(*B, M, dim)`` in the curve's dtype.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import planar_hermite, select_min_energy, evaluate
        >>> c = select_min_energy(planar_hermite(
        ...     jnp.array([0., 0.]), jnp.array([1., 0.]),
        ...     jnp.array([1., 0.]), jnp.array([1., 0.])))
        >>> evaluate(c, jnp.array([0.0, 0.5, 1.0])).round(6).tolist()
        [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]]
    """
    check_curve("curve", curve)
    if not isinstance(derivative, int) or not 0 <= derivative <= 5:
        raise ValueError(f"`derivative` must be an int in [0, 5], got {derivative!r}")
    t = check_params("t", t, curve.dtype)
    return _evaluate_jit(curve, t, derivative)


@functools.partial(jax.jit, static_argnums=2)
def _evaluate_jit(curve: PHQuintic, t: jax.Array, derivative: int) -> jax.Array:
    if derivative == 1:
        return _hodograph_eval(curve.preimage, t)
    a = position_power(curve)
    if derivative:
        a = _derivative_power(a, derivative)
    return _horner_vec(a, t)


def _preimage_eval(preimage: jax.Array, t: jax.Array) -> jax.Array:
    """``w(t)`` (or ``A(t)``) from the Bernstein preimage: ``(*B, M, k)``."""
    tt = t[..., None]
    s = 1 - tt
    return (
        preimage[..., 0, None, :] * (s * s)
        + preimage[..., 1, None, :] * (2 * s * tt)
        + preimage[..., 2, None, :] * (tt * tt)
    )


def _hodograph_eval(preimage: jax.Array, t: jax.Array) -> jax.Array:
    w = _preimage_eval(preimage, t)
    if preimage.shape[-1] == 2:
        return _cmul(w, w)
    return q_i_conj(w, w)


def hodograph(curve: PHQuintic, t) -> jax.Array:
    """Hodograph ``r'(t)`` from the preimage: ``(*B, M, dim)`` (exact, = w^2)."""
    return evaluate(curve, t, derivative=1)


def speed_power(curve: PHQuintic) -> jax.Array:
    """Power coefficients of the parametric speed sigma: ``(*B, 5)``."""
    sig = speed_coefficients(curve.preimage)
    return jnp.einsum("jk,...k->...j", _mat(4, sig.dtype), sig)


def speed(curve: PHQuintic, t) -> jax.Array:
    """Parametric speed ``sigma(t) = |r'(t)|`` (a quartic polynomial): ``(*B, M)``."""
    check_curve("curve", curve)
    t = check_params("t", t, curve.dtype)
    return _speed_jit(curve, t)


@jax.jit
def _speed_jit(curve, t):
    return _horner_scalar(speed_power(curve), t)


def _length_from_sigma(sig: jax.Array) -> jax.Array:
    return jnp.sum(sig, axis=-1) / 5


def _arc_power(sig: jax.Array) -> jax.Array:
    """Power coefficients of ``s(t)`` (*B, 6) from speed Bernstein coefficients."""
    s = jnp.concatenate([jnp.zeros_like(sig[..., :1]), jnp.cumsum(sig, -1) / 5], -1)
    return jnp.einsum("jk,...k->...j", _mat(5, sig.dtype), s)


def arc_length(curve: PHQuintic, t=None) -> jax.Array:
    """Exact arc length: total ``S`` (``t=None``) or ``s(t)`` (SPEC_PH §6).

    Args:
        curve: batch ``(*B)``.
        t: optional parameters ``(M,)`` (or ``(*B, M)``).

    Returns:
        ``(*B)`` total length, or ``(*B, M)`` arc length from ``t = 0``.

    Examples:
        >>> import jax.numpy as jnp
        >>> from phjax import planar_hermite, arc_length
        >>> c = planar_hermite(jnp.array([0., 0.]), jnp.array([2., 0.]),
        ...                    jnp.array([2., 0.]), jnp.array([2., 0.]))
        >>> float(arc_length(c[0]))
        2.0
    """
    check_curve("curve", curve)
    if t is None:
        return _total_length_jit(curve)
    t = check_params("t", t, curve.dtype)
    return _arc_length_jit(curve, t)


@jax.jit
def _total_length_jit(curve):
    return _length_from_sigma(speed_coefficients(curve.preimage))


@jax.jit
def _arc_length_jit(curve, t):
    return _horner_scalar(_arc_power(speed_coefficients(curve.preimage)), t)


def _newton_invert(sig: jax.Array, s_target: jax.Array, iters: int = 12) -> jax.Array:
    """Parameter with ``s(t) = s_target`` (already in [0, S]); no gradient rule."""
    sp = _arc_power(sig)  # (*B, 6)
    dsp = jnp.einsum("jk,...k->...j", _mat(4, sig.dtype), sig)  # (*B, 5)
    total = _length_from_sigma(sig)[..., None]
    safe_total = jnp.where(total > 0, total, 1.0)
    t0 = jnp.clip(s_target / safe_total, 0.0, 1.0)
    lo = jnp.zeros_like(t0)
    hi = jnp.ones_like(t0)

    def body(_, carry):
        t, lo, hi = carry
        f = _horner_scalar(sp, t) - s_target
        lo = jnp.where(f < 0, t, lo)
        hi = jnp.where(f >= 0, t, hi)
        d = _horner_scalar(dsp, t)
        d_safe = jnp.where(d > 0, d, 1.0)
        tn = t - f / d_safe
        bad = (d <= 0) | (tn < lo) | (tn > hi)
        tn = jnp.where(bad, 0.5 * (lo + hi), tn)
        return tn, lo, hi

    t, _, _ = jax.lax.fori_loop(0, iters, body, (t0, lo, hi))
    return t


def _s_of_t(sig, t):
    return _horner_scalar(_arc_power(sig), t)


@jax.custom_jvp
def _invert(sig: jax.Array, s_target: jax.Array) -> jax.Array:
    return _newton_invert(sig, s_target)


@_invert.defjvp
def _invert_jvp(primals, tangents):
    sig, s = primals
    dsig, ds = tangents
    t = _newton_invert(sig, s)
    # implicit function theorem: s(t; sig) = s*  =>  dt = (ds - ds/dsig . dsig)/sigma(t)
    _, ds_dsig = jax.jvp(lambda g: _s_of_t(g, t), (sig,), (dsig,))
    dsp = jnp.einsum("jk,...k->...j", _mat(4, sig.dtype), sig)
    sigma_t = _horner_scalar(dsp, t)
    sigma_safe = jnp.where(sigma_t > 0, sigma_t, 1.0)
    dt = jnp.where(sigma_t > 0, (ds - ds_dsig) / sigma_safe, 0.0)
    return t, dt


def param_at_arc_length(curve: PHQuintic, s) -> jax.Array:
    """Parameter ``t`` with ``s(t) = s`` (exact arc-length inversion, SPEC_PH §6).

    Safeguarded Newton (bisection bracket, 12 steps; converges to machine
    precision for regular curves). Gradients by the implicit function theorem,
    ``dt/ds = 1/sigma(t)``. Values of ``s`` outside ``[0, S]`` are clipped.

    Args:
        curve: batch ``(*B)``.
        s: arc lengths, ``(M,)`` shared by the batch or ``(*B, M)``.

    Returns:
        ``(*B, M)`` parameters in [0, 1].
    """
    check_curve("curve", curve)
    s = check_params("s", s, curve.dtype)
    return _param_jit(curve, s)


@jax.jit
def _param_jit(curve, s):
    sig = speed_coefficients(curve.preimage)
    total = _length_from_sigma(sig)[..., None]
    s = jnp.broadcast_to(s, jnp.broadcast_shapes(s.shape, total.shape))
    s = jnp.clip(s, 0.0, total)
    return _invert(sig, s)


def sample_uniform(curve: PHQuintic, num: int, *, return_params: bool = False):
    """``num`` points equally spaced in arc length, ends included.

    Args:
        curve: batch ``(*B)``.
        num: number of points (>= 2), static.
        return_params: also return the parameters.

    Returns:
        Points ``(*B, num, dim)``; with ``return_params`` the pair
        ``(points, t)`` with ``t`` of shape ``(*B, num)``.
    """
    if not isinstance(num, (int, np.integer)) or num < 2:
        raise ValueError(f"`num` must be an int >= 2, got {num!r}")
    check_curve("curve", curve)
    pts, t = _sample_jit(curve, int(num))
    return (pts, t) if return_params else pts


@functools.partial(jax.jit, static_argnums=1)
def _sample_jit(curve, num):
    sig = speed_coefficients(curve.preimage)
    total = _length_from_sigma(sig)[..., None]
    frac = jnp.linspace(0.0, 1.0, num, dtype=curve.dtype)
    t = _invert(sig, frac * total)
    t = t.at[..., 0].set(0.0).at[..., -1].set(1.0)
    return _horner_vec(position_power(curve), t), t
