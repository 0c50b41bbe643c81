"""The PH preimage of a quintic given only its control points (host-side NumPy).

``result.json`` stores each segment's Bernstein control points ``P_0..P_5``; the
exact arc length needs the preimage. With ``h_k = 5 (P_{k+1} - P_k)`` the
hodograph coefficients (SPEC_PH §4.1, §5.1):

``h = (w0^2, w0 w1, (2 w1^2 + w0 w2)/3, w1 w2, w2^2)``

- planar (complex ``w``): ``w0 = sqrt(h0)``, ``w1 = h1 / w0``,
  ``w2 = (3 h2 - 2 w1^2) / w0``, closed form (the overall sign is immaterial);
- spatial (quaternion ``A``, ``q(a, b) = vec(a i b*)``, symmetric and bilinear):
  ``A0`` solves ``A i A* = h0`` with the gauge ``φ = 0`` (the preimage is unique
  up to ``A -> A e^{iφ}``); ``A2 = A(h4, θ)``; for each ``θ`` on a grid ``A1`` is the
  least-squares solution of ``q(A0, A1) = h1``, ``q(A1, A2) = h3``; the best ``θ``
  (1° grid, retried on a 0.125° grid where that fails) is polished by
  Gauss-Newton on all 15 equations.

Either way the result is checked by rebuilding the control points; a curve
that is not a PH quintic (or a degenerate one with zero end speed) is refused.
"""

from __future__ import annotations

import numpy as np

__all__ = ["preimage_from_control_points"]


def _pre_spatial(d: np.ndarray, phi) -> np.ndarray:
    """``A`` with ``A i A* = d`` (SPEC_PH §5.2), ``(..., 4)``; ``phi`` broadcasts."""
    dx = d[..., 0]
    rho = np.hypot(d[..., 1], d[..., 2])
    nrm = np.linalg.norm(d, axis=-1)
    alpha = np.arctan2(rho, dx)
    beta = np.where(rho > 0, np.arctan2(d[..., 2], np.where(rho > 0, d[..., 1], 1)), 0)
    ca, sa = np.cos(alpha / 2), np.sin(alpha / 2)
    phi = np.asarray(phi, dtype=float)
    comps = [
        -ca * np.sin(phi),
        ca * np.cos(phi),
        sa * np.cos(phi - beta),
        -sa * np.sin(phi - beta),
    ]
    return np.sqrt(nrm)[..., None] * np.stack(np.broadcast_arrays(*comps), axis=-1)


def _qmat(a: np.ndarray) -> np.ndarray:
    """``M(a)`` with ``vec(a i b*) = M(a) b``: ``(..., 3, 4)``."""
    u, v, p, q = np.moveaxis(a, -1, 0)
    rows = [[u, v, -p, -q], [q, p, v, u], [-p, q, -u, v]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _q(a, b):
    return np.einsum("...ij,...j->...i", _qmat(a), b)


def _spatial_residual(a0, a1, a2, h):
    r = [
        _q(a0, a0) - h[..., 0, :],
        _q(a0, a1) - h[..., 1, :],
        (2 * _q(a1, a1) + _q(a0, a2)) / 3 - h[..., 2, :],
        _q(a1, a2) - h[..., 3, :],
        _q(a2, a2) - h[..., 4, :],
    ]
    return np.concatenate(r, axis=-1)  # (..., 15)


def _spatial_jacobian(a0, a1, a2):
    m0, m1, m2 = _qmat(a0), _qmat(a1), _qmat(a2)
    z = np.zeros_like(m0)
    rows = [
        [2 * m0, z, z],
        [m1, m0, z],
        [m2 / 3, 4 * m1 / 3, m0 / 3],
        [z, m2, m1],
        [z, z, 2 * m2],
    ]
    return np.concatenate([np.concatenate(r, axis=-1) for r in rows], axis=-2)


def _spatial(h: np.ndarray, grid: int = 360, iters: int = 8) -> np.ndarray:
    """Preimages ``(B, 3, 4)`` from hodograph coefficients ``(B, 5, 3)``."""
    a0 = _pre_spatial(h[:, 0], 0.0)  # (B, 4)
    theta = np.linspace(0, 2 * np.pi, grid, endpoint=False)
    a2 = _pre_spatial(h[:, None, 4], theta[None, :])  # (B, G, 4)
    a0g = np.broadcast_to(a0[:, None], a2.shape)
    mat = np.concatenate([_qmat(a0g), _qmat(a2)], axis=-2)  # (B, G, 6, 4)
    rhs = np.concatenate(
        np.broadcast_arrays(h[:, None, 1], h[:, None, 3]), axis=-1
    )  # (B, G, 6)
    a1 = np.einsum("...ij,...j->...i", np.linalg.pinv(mat), rhs)
    res = np.sum(_spatial_residual(a0g, a1, a2, h[:, None]) ** 2, axis=-1)
    best = np.argmin(res, axis=-1)
    idx = np.arange(len(h))
    x = np.concatenate([a0, a1[idx, best], a2[idx, best]], axis=-1)  # (B, 12)
    for _ in range(iters):
        a = x.reshape(-1, 3, 4)
        r = _spatial_residual(a[:, 0], a[:, 1], a[:, 2], h)
        jac = _spatial_jacobian(a[:, 0], a[:, 1], a[:, 2])
        x = x - np.einsum("...ij,...j->...i", np.linalg.pinv(jac), r)
    return x.reshape(-1, 3, 4)


def _planar(h: np.ndarray) -> np.ndarray:
    """Preimages ``(B, 3, 2)`` from hodograph coefficients ``(B, 5, 2)``."""
    hz = h[..., 0] + 1j * h[..., 1]
    w0 = np.sqrt(hz[:, 0])
    w1 = hz[:, 1] / w0
    w2 = (3 * hz[:, 2] - 2 * w1**2) / w0
    w = np.stack([w0, w1, w2], axis=-1)
    return np.stack([w.real, w.imag], axis=-1)


def _rebuild(p0: np.ndarray, pre: np.ndarray) -> np.ndarray:
    """Control points from a preimage (NumPy float64, SPEC_PH §4.1 / §5.1)."""
    if pre.shape[-1] == 2:
        w = pre[..., 0] + 1j * pre[..., 1]
        w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
        hz = np.stack(
            [w0**2, w0 * w1, (2 * w1**2 + w0 * w2) / 3, w1 * w2, w2**2], axis=-1
        )
        h = np.stack([hz.real, hz.imag], axis=-1)
    else:
        a0, a1, a2 = pre[..., 0, :], pre[..., 1, :], pre[..., 2, :]
        h = np.stack(
            [
                _q(a0, a0),
                _q(a0, a1),
                (2 * _q(a1, a1) + _q(a0, a2)) / 3,
                _q(a1, a2),
                _q(a2, a2),
            ],
            axis=-2,
        )
    return np.concatenate(
        [p0[..., None, :], p0[..., None, :] + np.cumsum(h, -2) / 5], -2
    )


def preimage_from_control_points(
    control_points, *, rtol: float = 1e-6, name: str = "control_points"
) -> np.ndarray:
    """The preimage of PH quintics given by their control points.

    Args:
        control_points: ``(*batch, 6, dim)`` with dim 2 or 3, real.
        rtol: accepted mismatch between the given control points and those
            rebuilt from the recovered preimage, relative to the larger of the
            control polygon's extent, the largest coordinate and 1 m (1e-6
            accepts float32-written files).
        name: the argument name used in error messages.

    Returns:
        ``(*batch, 3, k)`` float64 NumPy preimage, k = 2 (planar, complex pairs)
        or 4 (spatial, quaternions scalar first); with ``PHQuintic.from_preimage``
        it rebuilds the given control points to within ``rtol``.

    Raises:
        ValueError: wrong shape, non-finite values, zero start speed, or the
            points are not those of a PH quintic (naming the first bad index).

    Examples:
        >>> import numpy as np
        >>> cp = np.linspace([0.0, 0.0], [1.0, 0.0], 6)  # straight, unit speed
        >>> preimage_from_control_points(cp).round(6).tolist()
        [[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]
    """
    cp = np.asarray(control_points, dtype=float)
    if cp.ndim < 2 or cp.shape[-2] != 6 or cp.shape[-1] not in (2, 3):
        raise ValueError(
            f"`{name}` must have shape (..., 6, 2) or (..., 6, 3), got {cp.shape}"
        )
    if not np.all(np.isfinite(cp)):
        raise ValueError(f"`{name}` must be finite, got NaN or inf")
    batch, dim = cp.shape[:-2], cp.shape[-1]
    flat = cp.reshape((-1, 6, dim))
    h = 5 * np.diff(flat, axis=-2)
    speed0 = np.linalg.norm(h[:, 0], axis=-1)
    scale = np.max(np.linalg.norm(flat - flat[:, :1], axis=-1), axis=-1)
    bad = np.flatnonzero(speed0 <= 1e-12 * np.maximum(scale, 1e-300))
    if bad.size:
        raise ValueError(
            f"`{name}` at index {_index(bad[0], batch)} has zero start speed "
            "(P1 == P0): not a regular PH quintic"
        )
    # tolerance relative to the extent and to the coordinates' size (float32
    # files far from the origin carry absolute round-off ~1e-7 |P|)
    size = np.maximum(np.maximum(scale, np.max(np.abs(flat), axis=(-2, -1))), 1.0)

    def rebuild_error(pre):
        return np.max(np.abs(_rebuild(flat[:, 0], pre) - flat), axis=(-2, -1))

    pre = _planar(h) if dim == 2 else _spatial(h)
    err = rebuild_error(pre)
    bad = np.flatnonzero(~(err <= rtol * size))
    if dim == 3 and bad.size:  # rare: the 1° grid missed the basin; refine 8x
        pre[bad] = _spatial(h[bad], grid=2880, iters=12)
        err = rebuild_error(pre)
        bad = np.flatnonzero(~(err <= rtol * size))
    if bad.size:
        i = bad[0]
        raise ValueError(
            f"`{name}` at index {_index(i, batch)} is not a PH quintic (control "
            f"points rebuilt from the best preimage differ by {err[i]:.3g} m)"
        )
    return pre.reshape(batch + pre.shape[-2:])


def _index(i: int, batch: tuple) -> list[int]:
    return [int(j) for j in np.unravel_index(int(i), batch)] if batch else []
