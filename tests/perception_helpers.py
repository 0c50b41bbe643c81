"""Shared generators and NumPy oracles for the perception tests."""

from __future__ import annotations

import numpy as np

# documented tolerances (SPEC §7): float64 / float32
TOL = {np.float64: 1e-9, np.float32: 1e-4}

OFFSET = np.array([1200.0, -800.0, 30.0])  # ENU offset: exercises the centring


def unit(x):
    x = np.asarray(x, dtype=np.float64)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def line_geometry(n, rng_m, baseline=50.0, height=100.0, target=OFFSET):
    """``n`` UAVs on a horizontal line, spacing ``baseline``, middle at range ``rng_m``.

    Returns (target (3,), centers (n, 3)).
    """
    y = -np.sqrt(rng_m**2 - height**2)
    xs = (np.arange(n) - (n - 1) / 2) * baseline
    c = np.stack([xs, np.full(n, y), np.full(n, height)], -1) + target
    return np.asarray(target, float), c


def spread_geometry(n, ranges, jitter, target=OFFSET):
    """``n`` cameras above ``target`` at azimuths 60°·i (+jitter), elevation 35-55°."""
    az = np.deg2rad(60.0 * np.arange(n)) + jitter[:n, 0]
    el = np.deg2rad(45.0) + jitter[:n, 1]
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    return np.asarray(target, float), target + ranges[:n, None] * dirs


def noisy_views(rng, target, centers, sigma_p, sigma_b, trials):
    """Monte-Carlo measurements: GPS noise on centres, tangent noise on bearings.

    Returns (centers_hat (trials, n, 3), bearings_hat (trials, n, 3)).
    """
    n = centers.shape[-2]
    d = unit(target - centers)
    proj = np.eye(3) - d[:, :, None] * d[:, None, :]
    xi = rng.standard_normal((trials, n, 3))
    db = sigma_b * np.einsum("nij,tnj->tni", proj, xi)
    dh = unit(d + db)
    ch = centers + sigma_p * rng.standard_normal((trials, n, 3))
    return ch, dh


def crlb_oracle(target, centers, sigma_p, sigma_b):
    """Joint FIM over (q, c_1..c_n), nuisance blocks eliminated by a dense Schur
    complement (independent of the closed form used by the library)."""
    n = centers.shape[0]
    dim = 3 + 3 * n
    J = np.zeros((dim, dim))
    for i in range(n):
        rel = target - centers[i]
        r = np.linalg.norm(rel)
        d = rel / r
        a = unit(np.cross(d, [0.3, -0.2, 0.9]))
        b = np.cross(d, a)
        E = np.stack([a, b], 1)  # (3, 2)
        Ji = E.T / r
        Gi = Ji.T @ Ji / sigma_b**2
        qs, cs = slice(0, 3), slice(3 + 3 * i, 6 + 3 * i)
        J[qs, qs] += Gi
        J[cs, cs] += Gi + np.eye(3) / sigma_p**2
        J[qs, cs] -= Gi
        J[cs, qs] -= Gi
    Fq = J[:3, :3] - J[:3, 3:] @ np.linalg.solve(J[3:, 3:], J[3:, :3])
    return Fq, np.linalg.inv(Fq)


def look_at_frame(center, target, roll):
    """Path frame [t u w] with t towards ``target`` and a roll about t."""
    t = unit(target - center)
    up = np.array([0.0, 0.0, 1.0])
    u0 = unit(np.cross(up, t))
    w0 = np.cross(t, u0)
    u = np.cos(roll) * u0 + np.sin(roll) * w0
    w = np.cross(t, u)
    return np.stack([t, u, w], -1)


def cv_truth(rng, runs, steps, dt, sigma_a, x_init):
    """Simulate the DWNA constant-velocity model (truth), shape (runs, steps, 6)."""
    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3)
    gam = np.concatenate([np.full(3, dt**2 / 2), np.full(3, dt)])
    x = np.broadcast_to(x_init, (runs, 6)).copy()
    out = np.empty((runs, steps, 6))
    for k in range(steps):
        a = sigma_a * rng.standard_normal((runs, 3))
        x = x @ F.T + np.concatenate([a, a], -1) * gam
        out[:, k] = x
    return out
