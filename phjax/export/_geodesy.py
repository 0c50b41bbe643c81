"""WGS-84 geodesy: geodetic <-> ECEF <-> local east-north-up (ENU).

Ellipsoid WGS-84: ``a = 6378137 m``, ``f = 1/298.257223563``, ``e^2 = f (2 - f)``
(NIMA TR8350.2, §3). Geodetic coordinates are ``(lat, lon, h)``: latitude and
longitude in radians, ``h`` the height above the ellipsoid in metres. ENU is the
local tangent frame at a home point (``x`` east, ``y`` north, ``z`` up along
the ellipsoid normal at home), so a point 10 km east of home at ``z = 0`` lies
about 7.8 m above the ellipsoid: the conversion is exact, not flat-earth.

- geodetic -> ECEF: closed form ``((N + h) cos φ cos λ, (N + h) cos φ sin λ,
  (N (1 - e^2) + h) sin φ)`` with ``N = a / sqrt(1 - e^2 sin^2 φ)``;
- ECEF -> geodetic: Bowring's parametric-latitude iteration (Bowring 1976), four
  fixed steps from Bowring's start, giving sub-micrometre heights and
  ~1e-15 rad latitudes anywhere within 10,000 km of the surface; the height is
  ``p cos φ + z sin φ - a sqrt(1 - e^2 sin^2 φ)``, well conditioned at the poles.

Functions take NumPy or JAX arrays: NumPy inputs are computed in NumPy
(float64, exact to the print precision of the export formats); JAX arrays and
tracers in ``jax.numpy``, so the functions are jit-able, vmap-able and
differentiable (except at the poles, where longitude is undefined). In float32
ECEF coordinates resolve only ~0.5 m: use float64 for sub-centimetre work.

Axis names: ``*batch`` leading axes; the last axis holds the 3 coordinates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "WGS84_A",
    "WGS84_B",
    "WGS84_F",
    "ecef_to_enu",
    "ecef_to_geodetic",
    "enu_to_ecef",
    "enu_to_geodetic",
    "geodetic_to_ecef",
    "geodetic_to_enu",
]

#: WGS-84 semi-major axis [m].
WGS84_A = 6378137.0
#: WGS-84 flattening.
WGS84_F = 1.0 / 298.257223563
#: WGS-84 semi-minor axis [m], ``a (1 - f)``.
WGS84_B = WGS84_A * (1.0 - WGS84_F)
_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
_EP2 = _E2 / (1.0 - _E2)  # second eccentricity squared


def _xp(*xs):
    """``jax.numpy`` if any input is a JAX array or tracer, else NumPy."""
    return jnp if any(isinstance(x, jax.Array) for x in xs) else np


def _as_float(xp, x):
    x = xp.asarray(x)
    if not xp.issubdtype(x.dtype, xp.floating):
        x = x.astype(float if xp is np else jnp.result_type(float))
    return x


def _check3(name: str, x) -> None:
    if x.ndim < 1 or x.shape[-1] != 3:
        raise ValueError(f"`{name}` must have shape (..., 3), got {tuple(x.shape)}")


def geodetic_to_ecef(lla):
    """Earth-centred earth-fixed coordinates of geodetic points (closed form).

    Args:
        lla: ``(*batch, 3)`` latitude [rad], longitude [rad], height above the
            WGS-84 ellipsoid [m].

    Returns:
        ``(*batch, 3)`` ECEF ``(x, y, z)`` [m], dtype of ``lla``.

    Examples:
        >>> import numpy as np
        >>> geodetic_to_ecef(np.array([0.0, 0.0, 0.0])).tolist()
        [6378137.0, 0.0, 0.0]
        >>> geodetic_to_ecef(np.array([np.pi / 2, 0.0, 0.0])).round(4).tolist()[2]
        6356752.3142
    """
    xp = _xp(lla)
    lla = _as_float(xp, lla)
    _check3("lla", lla)
    lat, lon, h = lla[..., 0], lla[..., 1], lla[..., 2]
    s, c = xp.sin(lat), xp.cos(lat)
    n = WGS84_A / xp.sqrt(1.0 - _E2 * s * s)
    return xp.stack(
        [(n + h) * c * xp.cos(lon), (n + h) * c * xp.sin(lon), (n * (1 - _E2) + h) * s],
        axis=-1,
    )


def ecef_to_geodetic(xyz, *, iterations: int = 4):
    """Geodetic coordinates of ECEF points (Bowring's iteration).

    Args:
        xyz: ``(*batch, 3)`` ECEF [m], not at the Earth's centre.
        iterations: fixed number of Bowring steps (static); 4 reach float64
            round-off within 10,000 km of the surface.

    Returns:
        ``(*batch, 3)`` latitude [rad], longitude [rad], ellipsoidal height [m].
        On the polar axis the longitude is 0.

    Examples:
        >>> import numpy as np
        >>> ecef_to_geodetic(np.array([0.0, 0.0, WGS84_B + 10.0])).round(9).tolist()
        [1.570796327, 0.0, 10.0]
    """
    xp = _xp(xyz)
    xyz = _as_float(xp, xyz)
    _check3("xyz", xyz)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = xp.hypot(x, y)
    lon = xp.arctan2(y, x)
    b = WGS84_B
    beta = xp.arctan2(WGS84_A * z, b * p)  # start: parametric latitude of (p, z)
    for _ in range(iterations):  # static, small: not a loop over data
        sb, cb = xp.sin(beta), xp.cos(beta)
        lat = xp.arctan2(z + _EP2 * b * sb**3, p - _E2 * WGS84_A * cb**3)
        beta = xp.arctan2((1 - WGS84_F) * xp.sin(lat), xp.cos(lat))
    s = xp.sin(lat)
    h = p * xp.cos(lat) + z * s - WGS84_A * xp.sqrt(1.0 - _E2 * s * s)
    return xp.stack([lat, lon, h], axis=-1)


def _enu_rotation(xp, lat, lon):
    """Rows: east, north, up unit vectors in ECEF, ``(*batch, 3, 3)``."""
    sl, cl = xp.sin(lat), xp.cos(lat)
    so, co = xp.sin(lon), xp.cos(lon)
    zero = xp.zeros_like(lat)
    return xp.stack(
        [
            xp.stack([-so, co, zero], axis=-1),
            xp.stack([-sl * co, -sl * so, cl], axis=-1),
            xp.stack([cl * co, cl * so, sl], axis=-1),
        ],
        axis=-2,
    )


def _home(xp, home):
    home = _as_float(xp, home)
    _check3("home", home)
    return home


def ecef_to_enu(xyz, home):
    """Local ENU coordinates, around geodetic ``home``, of ECEF points.

    Args:
        xyz: ``(*batch, 3)`` ECEF [m].
        home: ``(3,)`` (or broadcasting ``(*batch, 3)``) geodetic home
            ``(lat [rad], lon [rad], h [m])``.

    Returns:
        ``(*batch, 3)`` east, north, up [m].
    """
    xp = _xp(xyz, home)
    xyz, home = _as_float(xp, xyz), _home(xp, home)
    _check3("xyz", xyz)
    rot = _enu_rotation(xp, home[..., 0], home[..., 1])
    d = xyz - geodetic_to_ecef(home)
    return xp.einsum("...ij,...j->...i", rot, d)


def enu_to_ecef(enu, home):
    """ECEF coordinates of local ENU points around geodetic ``home``.

    Args:
        enu: ``(*batch, 3)`` east, north, up [m].
        home: ``(3,)`` geodetic home ``(lat [rad], lon [rad], h [m])``.

    Returns:
        ``(*batch, 3)`` ECEF [m].
    """
    xp = _xp(enu, home)
    enu, home = _as_float(xp, enu), _home(xp, home)
    _check3("enu", enu)
    rot = _enu_rotation(xp, home[..., 0], home[..., 1])
    return geodetic_to_ecef(home) + xp.einsum("...ji,...j->...i", rot, enu)


def enu_to_geodetic(enu, home):
    """Geodetic ``(lat [rad], lon [rad], h [m])`` of local ENU points.

    Args:
        enu: ``(*batch, 3)`` east, north, up [m] around ``home``.
        home: ``(3,)`` geodetic home ``(lat [rad], lon [rad], h [m])``.

    Returns:
        ``(*batch, 3)``.

    Examples:
        >>> import numpy as np
        >>> home = np.array([np.radians(47.3977), np.radians(8.5456), 488.0])
        >>> lla = enu_to_geodetic(np.array([0.0, 1000.0, 0.0]), home)
        >>> float(np.degrees(lla[0] - home[0]).round(6)), round(float(lla[2]) - 488, 3)
        (0.008994, 0.078)
    """
    return ecef_to_geodetic(enu_to_ecef(enu, home))


def geodetic_to_enu(lla, home):
    """Local ENU coordinates [m] of geodetic points around geodetic ``home``.

    Args:
        lla: ``(*batch, 3)`` latitude [rad], longitude [rad], height [m].
        home: ``(3,)`` geodetic home.

    Returns:
        ``(*batch, 3)`` east, north, up [m].
    """
    return ecef_to_enu(geodetic_to_ecef(lla), home)
