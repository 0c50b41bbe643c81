"""Eager validation helpers private to the perception layer.

They build on :mod:`phjax._validate`: every check runs on concrete inputs only and
is skipped for tracers (so the checked functions stay jit/vmap-able).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import default_float
from .._validate import _fmt_index, as_checked_array, check_shape, is_concrete


def float_dtype(*xs) -> np.dtype:
    """Common float dtype of the floating inputs (ints, bools, None ignored).

    Scalars (0-d: Python floats, noise levels) are weak: they only decide the
    dtype when no floating array with at least one axis is present.
    """
    arrs = [jnp.asarray(x) for x in xs if x is not None]
    arrs = [a for a in arrs if jnp.issubdtype(a.dtype, jnp.floating)]
    strong = [a.dtype for a in arrs if a.ndim > 0]
    dts = strong or [a.dtype for a in arrs]
    return np.dtype(jnp.result_type(*dts)) if dts else default_float()


def as_array(x, dtype) -> jax.Array:
    return jnp.asarray(x, dtype=dtype)


def check_rotation(name: str, r, *, what: str = "a rotation matrix"):
    """``r`` (..., 3, 3) must be orthonormal with det +1 (concrete values only)."""
    check_shape(name, r, (3, 3))
    if not is_concrete(r):
        return
    a = np.asarray(r, dtype=np.float64)
    if not np.isfinite(a).all():
        idx = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"`{name}` must be finite, got {a[tuple(idx)]} at index "
                         f"{_fmt_index(idx)}")
    dt = np.asarray(r).dtype
    tol = max(1e-6, 1e3 * float(np.finfo(dt if dt.kind == "f" else float).eps))
    err = np.abs(np.swapaxes(a, -1, -2) @ a - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(a)
    bad = (err > tol) | (det <= 0)
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        e = np.atleast_1d(err)[tuple(idx)]
        dd = np.atleast_1d(det)[tuple(idx)]
        where = f" at batch index {_fmt_index(idx)}" if a.ndim > 2 else ""
        raise ValueError(
            f"`{name}` must be {what} (orthonormal, det +1), got max|RᵀR - I| = "
            f"{e:.3g} and det = {dd:.6g}{where}"
        )


def masked_values(x, mask, core_ndim: int):
    """NumPy view of the entries of ``x`` whose ``mask`` is true (or all)."""
    a = np.asarray(x)
    if mask is None or not is_concrete(mask):
        return a.reshape((-1,) + a.shape[a.ndim - core_ndim:]) if core_ndim else a
    m = np.asarray(mask).astype(bool)
    lead = a.shape[: a.ndim - core_ndim]
    m = np.broadcast_to(m, np.broadcast_shapes(m.shape, lead))
    a = np.broadcast_to(a, m.shape + a.shape[a.ndim - core_ndim:])
    return a[m]


def check_finite_masked(name: str, x, mask, core_ndim: int):
    """Reject NaN/inf in ``x`` at entries where ``mask`` (over the batch) is true."""
    if not (is_concrete(x) and (mask is None or is_concrete(mask))):
        return
    a = np.asarray(x)
    if a.dtype.kind not in "fc":
        return
    if mask is None:
        good = np.isfinite(a)
    else:
        lead = a.shape[: a.ndim - core_ndim]
        m = np.asarray(mask).astype(bool)
        shape = np.broadcast_shapes(m.shape, lead)
        m = np.broadcast_to(m, shape)
        a = np.broadcast_to(a, shape + a.shape[a.ndim - core_ndim:])
        good = np.isfinite(a) | ~m.reshape(m.shape + (1,) * core_ndim)
    if not good.all():
        idx = np.argwhere(~good)[0]
        raise ValueError(
            f"`{name}` must be finite, got {a[tuple(idx)]} at index {_fmt_index(idx)}"
        )


def check_covariance(name: str, cov, *, mask=None, size: int):
    """``cov`` (..., size, size) must be symmetric positive definite (concrete)."""
    check_shape(name, cov, (size, size))
    if not is_concrete(cov) or (mask is not None and not is_concrete(mask)):
        return
    check_finite_masked(name, cov, mask, 2)
    a = np.asarray(cov, dtype=np.float64)
    if mask is not None:
        m = np.asarray(mask).astype(bool)
        lead = a.shape[:-2]
        shape = np.broadcast_shapes(m.shape, lead)
        m = np.broadcast_to(m, shape)
        a = np.broadcast_to(a, shape + (size, size))
        a = np.where(m[..., None, None], a, np.eye(size))
    scale = np.maximum(np.abs(a).max(axis=(-1, -2), keepdims=True), 1e-300)
    asym = np.abs(a - np.swapaxes(a, -1, -2)).max(axis=(-1, -2)) / scale[..., 0, 0]
    lam = np.linalg.eigvalsh(0.5 * (a + np.swapaxes(a, -1, -2)))[..., 0]
    bad = (asym > 1e-6) | ~(lam > 0)
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        where = f" at batch index {_fmt_index(idx)}" if a.ndim > 2 else ""
        what = ("symmetric" if np.atleast_1d(asym)[tuple(idx)] > 1e-6 else
                f"positive definite (smallest eigenvalue "
                f"{np.atleast_1d(lam)[tuple(idx)]:.3g})")
        raise ValueError(f"`{name}` must be a symmetric positive definite "
                         f"{size}x{size} covariance, got one that is not {what}{where}")


def check_mask(name: str, mask, n_shape):
    """``mask`` must broadcast against the leading shape ``n_shape``."""
    s = tuple(np.shape(mask))
    try:
        np.broadcast_shapes(s, tuple(n_shape))
    except ValueError:
        raise ValueError(
            f"`{name}` must broadcast to shape {tuple(n_shape)}, got {s}"
        ) from None


__all__ = [
    "as_checked_array",
    "check_covariance",
    "check_finite_masked",
    "check_mask",
    "check_rotation",
    "float_dtype",
]
