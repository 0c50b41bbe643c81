"""Independent NumPy oracles and tolerances for the core tests.

Nothing here uses phjax: the oracles work from control points with the generic
Bézier formulas (not the PH structure), so they check the PH algebra.
"""

from __future__ import annotations

import warnings
from math import comb

import numpy as np
from scipy.integrate import quad

RTOL = {np.float32: 2e-4, np.float64: 1e-12}


def bezier_power(cp: np.ndarray) -> np.ndarray:
    """Power-basis coefficients of a Bézier curve from its control points."""
    n = cp.shape[-2] - 1
    m = np.zeros((n + 1, n + 1))
    for j in range(n + 1):
        for k in range(j + 1):
            m[j, k] = comb(n, j) * comb(j, k) * (-1) ** (j - k)
    return m @ cp


def bezier_derivs(cp: np.ndarray, t: np.ndarray, order: int) -> np.ndarray:
    """The ``order``-th derivative of a Bézier curve by de Casteljau on differences."""
    n = cp.shape[-2] - 1
    d = np.asarray(cp, dtype=np.float64)
    for _ in range(order):
        d = (d.shape[-2] - 1) * (d[1:] - d[:-1])
    m = d.shape[-2] - 1
    t = np.asarray(t, dtype=np.float64)[:, None]
    out = np.zeros((t.shape[0], cp.shape[-1]))
    for k in range(m + 1):
        out += comb(m, k) * (1 - t) ** (m - k) * t**k * d[k]
    del n
    return out


def generic_curvature(cp, t):
    d1 = bezier_derivs(cp, t, 1)
    d2 = bezier_derivs(cp, t, 2)
    sp = np.linalg.norm(d1, axis=-1)
    if cp.shape[-1] == 2:
        return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / sp**3
    return np.linalg.norm(np.cross(d1, d2), axis=-1) / sp**3


def generic_torsion(cp, t):
    d1 = bezier_derivs(cp, t, 1)
    d2 = bezier_derivs(cp, t, 2)
    d3 = bezier_derivs(cp, t, 3)
    c = np.cross(d1, d2)
    return np.sum(c * d3, -1) / np.sum(c * c, -1)


def _composite_gl(f, panels: int, nodes: int = 16):
    """Composite Gauss–Legendre of a vectorised ``f`` on [0, 1] (uniform panels)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    edges = np.linspace(0.0, 1.0, panels + 1)
    a, b = edges[:-1, None], edges[1:, None]
    t = (a + (b - a) * 0.5 * (x + 1)).ravel()
    return float(np.sum(f(t).reshape(panels, nodes) * w * 0.5 * (b - a)))


def quad_length(cp):
    """Arc length by adaptive quadrature of the generic speed |r'(t)|."""
    f = lambda t: np.linalg.norm(bezier_derivs(cp, np.array([t]), 1)[0])  # noqa: E731
    return quad(f, 0.0, 1.0, epsabs=0.0, epsrel=1e-13, limit=500)[0]


def quad_energy(cp):
    """Brute-force bending energy from the generic formulas: composite
    Gauss–Legendre on 256 and 512 uniform panels (16 nodes each), vectorised.

    Returns ``(value, error_estimate)`` (the difference of the two rules), so
    near-cusp curves whose poles the uniform mesh cannot resolve are reported
    with a large error estimate instead of a wrong value.
    """

    def f(t):
        k = generic_curvature(cp, t)
        return k * k * np.linalg.norm(bezier_derivs(cp, t, 1), axis=-1)

    coarse = _composite_gl(f, 256)
    fine = _composite_gl(f, 512)
    if abs(fine - coarse) <= 1e-11 * abs(fine):
        return fine, abs(fine - coarse)
    # unresolved (a near-cusp): adaptive quadrature split at the speed minimum
    grid = np.linspace(0.0, 1.0, 20001)
    tmin = grid[np.argmin(np.linalg.norm(bezier_derivs(cp, grid, 1), axis=-1))]
    g = lambda t: f(np.array([t]))[0]  # noqa: E731
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        val, err = quad(g, 0.0, 1.0, epsabs=0.0, epsrel=1e-12, limit=2000,
                        points=[tmin] if 0.0 < tmin < 1.0 else None)
    return val, max(err, 1e-12 * abs(val))


def rotation_2d(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def random_rotation_3d(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
