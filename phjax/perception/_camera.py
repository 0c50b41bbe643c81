"""Pinhole camera: intrinsics, pose from a path frame, projection, bearings, FOV.

Conventions (SPEC_PERCEPTION §0-§1): world ENU; camera frame OpenCV (``x_c`` right,
``y_c`` down, ``z_c`` optical axis); ``R_WC`` maps camera to world coordinates;
pixels ``(u, v)`` from the top-left corner. All functions take arbitrary leading
batch axes that broadcast against each other (cameras, points, time).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_norm
from .._validate import as_checked_array, check_shape, is_concrete
from ._checks import check_rotation, float_dtype


def intrinsics(fx, fy, cx, cy, skew=0.0) -> jax.Array:
    """Intrinsic matrix ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (SPEC §1.1).

    Args:
        fx, fy: focal lengths in pixels, shape ``(...)``, > 0.
        cx, cy: principal point in pixels, shape ``(...)``.
        skew: skew ``s`` in pixels, shape ``(...)``.

    Returns:
        ``K``, shape ``(..., 3, 3)`` in the inputs' float dtype.

    Raises:
        ValueError: if a focal length is not positive or an input is not finite.

    Examples:
        >>> print(intrinsics(1000.0, 1000.0, 640.0, 360.0)[0])
        [1000.    0.  640.]
    """
    fx = as_checked_array("fx", fx, positive=True)
    fy = as_checked_array("fy", fy, positive=True)
    cx = as_checked_array("cx", cx)
    cy = as_checked_array("cy", cy)
    skew = as_checked_array("skew", skew)
    dt = float_dtype(fx, fy, cx, cy, skew)
    fx, fy, cx, cy, s = jnp.broadcast_arrays(
        *(jnp.asarray(a, dtype=dt) for a in (fx, fy, cx, cy, skew)))
    z, o = jnp.zeros_like(fx), jnp.ones_like(fx)
    return jnp.stack([jnp.stack([fx, s, cx], -1), jnp.stack([z, fy, cy], -1),
                      jnp.stack([z, z, o], -1)], -2)


def intrinsics_from_sensor(focal_length, pixel_size_x, pixel_size_y, cx, cy,
                           skew=0.0) -> jax.Array:
    """``K`` from physical optics: ``fx = f / s_x``, ``fy = f / s_y`` (thesis §5.1.1.4).

    Args:
        focal_length: focal length ``f`` (e.g. mm), shape ``(...)``, > 0.
        pixel_size_x, pixel_size_y: pixel pitch (same length unit per pixel), > 0.
        cx, cy: principal point ``(O_x, O_y)`` in pixels.
        skew: skew in pixels.

    Returns:
        ``K``, shape ``(..., 3, 3)``.

    Raises:
        ValueError: if the focal length or a pixel size is not positive.
    """
    f = as_checked_array("focal_length", focal_length, positive=True)
    sx = as_checked_array("pixel_size_x", pixel_size_x, positive=True)
    sy = as_checked_array("pixel_size_y", pixel_size_y, positive=True)
    return intrinsics(jnp.asarray(f) / jnp.asarray(sx), jnp.asarray(f) / jnp.asarray(sy),
                      cx, cy, skew)


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["K", "width", "height", "z_min", "max_range"],
                   meta_fields=[])
@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """An undistorted pinhole camera; all leaves share leading batch axes.

    K: (*batch, 3, 3) intrinsic matrix (pixels).
    width, height: (*batch,) image size in pixels.
    z_min: (*batch,) minimum depth along the optical axis [m] (cheirality, > 0).
    max_range: (*batch,) detection range [m]; ``inf`` for none.
    """

    K: jax.Array
    width: jax.Array
    height: jax.Array
    z_min: jax.Array
    max_range: jax.Array

    def __post_init__(self):
        if tuple(np.shape(self.K))[-2:] != (3, 3):
            raise ValueError(f"`K` must have shape (..., 3, 3), got {np.shape(self.K)}")

    @classmethod
    def create(cls, fx, fy, cx, cy, width, height, *, skew=0.0, z_min=1e-2,
               max_range=np.inf) -> PinholeCamera:
        """Build a camera from focal lengths, principal point and image size.

        Raises:
            ValueError: on a non-positive focal length, image size, ``z_min`` or
                ``max_range``.

        Examples:
            >>> cam = PinholeCamera.create(1000.0, 1000.0, 640.0, 360.0, 1280, 720)
            >>> print(cam.K.shape, float(cam.width))
            (3, 3) 1280.0
        """
        K = intrinsics(fx, fy, cx, cy, skew)
        as_checked_array("width", width, positive=True)
        as_checked_array("height", height, positive=True)
        as_checked_array("z_min", z_min, positive=True)
        as_checked_array("max_range", max_range, positive=True, finite=False)
        dt = K.dtype
        return cls(K=K, width=jnp.asarray(width, dt), height=jnp.asarray(height, dt),
                   z_min=jnp.asarray(z_min, dt), max_range=jnp.asarray(max_range, dt))


def field_of_view(camera: PinholeCamera) -> tuple[jax.Array, jax.Array]:
    """Half-angles ``(atan(W / 2 fx), atan(H / 2 fy))`` [rad] (centred principal point)."""
    return (jnp.arctan(camera.width / (2 * camera.K[..., 0, 0])),
            jnp.arctan(camera.height / (2 * camera.K[..., 1, 1])))


def _tilt_matrix(tilt: jax.Array) -> jax.Array:
    c, s = jnp.cos(tilt), jnp.sin(tilt)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1),
                      jnp.stack([-s, z, c], -1)], -2)


def camera_pose_from_frame(frame, tilt, *, mount=None) -> jax.Array:
    """Camera-to-world rotation ``R_WC = F · R_u(ζ) · R_mount · M`` (SPEC §1.2).

    The optical axis is the path tangent tilted by ``ζ`` towards ``−w`` (down when
    ``w`` points up); image x is ``−u`` (right of track), image y is ``−w'``.

    Args:
        frame: path frame ``F = [t u w]`` as columns, shape ``(..., 3, 3)``.
        tilt: tilt ``ζ`` [rad], shape ``(...)``.
        mount: optional fixed mounting rotation ``(..., 3, 3)`` inserted between
            the tilt and the axis permutation ``M``.

    Returns:
        ``R_WC``, shape ``(..., 3, 3)``.

    Raises:
        ValueError: if ``frame`` or ``mount`` is not a proper rotation (checked
            on concrete values) or ``tilt`` is not finite.

    Examples:
        >>> R = camera_pose_from_frame(np.eye(3), np.deg2rad(30.0))
        >>> print(np.round(np.asarray(R[:, 2]), 6))
        [ 0.866025  0.       -0.5     ]
    """
    check_rotation("frame", frame)
    tilt = as_checked_array("tilt", tilt)
    if mount is not None:
        check_rotation("mount", mount)
    dt = float_dtype(frame, tilt, mount)
    F = jnp.asarray(frame, dt)
    R = F @ _tilt_matrix(jnp.asarray(tilt, dt))
    if mount is not None:
        R = R @ jnp.asarray(mount, dt)
    # right-multiplying by M = [[0,0,1],[-1,0,0],[0,-1,0]] permutes columns:
    return jnp.stack([-R[..., :, 1], -R[..., :, 2], R[..., :, 0]], -1)


def _cam_coords(R_WC, center, points):
    """Camera coordinates ``R_CW (X − c)``, shape ``(..., 3)``."""
    return jnp.einsum("...ji,...j->...i", R_WC, points - center)


def _pixels(K, xc, zs):
    u = (K[..., 0, 0] * xc[..., 0] + K[..., 0, 1] * xc[..., 1]) / zs + K[..., 0, 2]
    v = K[..., 1, 1] * xc[..., 1] / zs + K[..., 1, 2]
    return u, v


def _check_pose(R_WC, center, points=None):
    check_rotation("R_WC", R_WC)
    as_checked_array("center", center, (3,))
    if points is not None:
        as_checked_array("points", points, (3,))


def project(camera: PinholeCamera, R_WC, center, points):
    """Project world points to pixels (SPEC §1.3).

    ``X_c = R_CW (X − c)``, ``u = fx X_c/Z_c + s Y_c/Z_c + cx``, ``v = fy Y_c/Z_c + cy``.

    Args:
        camera: intrinsics, batch ``(...)``.
        R_WC: camera-to-world rotation, ``(..., 3, 3)``.
        center: camera centre in W, ``(..., 3)``.
        points: world points, ``(..., 3)``; all batch axes broadcast.

    Returns:
        ``(uv, depth, valid)``: pixels ``(..., 2)``, depth ``Z_c`` ``(...)`` and
        cheirality ``Z_c > z_min`` ``(...)`` (bool). Behind the camera the pixels
        are finite but meaningless (``Z_c`` is clamped to ``z_min``).

    Raises:
        ValueError: if ``R_WC`` is not a rotation or an input is not finite.

    Examples:
        >>> cam = PinholeCamera.create(1000.0, 1000.0, 640.0, 360.0, 1280, 720)
        >>> R = camera_pose_from_frame(np.eye(3), np.deg2rad(30.0))
        >>> uv, z, ok = project(cam, R, np.array([0.0, 0, 100]),
        ...                     np.array([120.0, 30.0, 0.0]))
        >>> print(np.round(np.asarray(uv), 3), round(float(z), 3), bool(ok))
        [445.097 532.83 ] 153.923 True
    """
    _check_pose(R_WC, center, points)
    dt = float_dtype(camera.K, R_WC, center, points)
    return _project(camera, jnp.asarray(R_WC, dt), jnp.asarray(center, dt),
                    jnp.asarray(points, dt))


@jax.jit
def _project(camera, R_WC, center, points):
    dt = points.dtype
    xc = _cam_coords(R_WC, center, points)
    z = xc[..., 2]
    zmin = camera.z_min.astype(dt)
    u, v = _pixels(camera.K.astype(dt), xc, jnp.maximum(z, zmin))
    return jnp.stack([u, v], -1), z, z > zmin


def _normalised_ray(K, uv):
    """``m = K⁻¹ [u, v, 1]`` (SPEC §1.4), shape ``(..., 3)``."""
    fx, fy, s = K[..., 0, 0], K[..., 1, 1], K[..., 0, 1]
    y = (uv[..., 1] - K[..., 1, 2]) / fy
    x = (uv[..., 0] - K[..., 0, 2] - s * y) / fx
    return jnp.stack([x, y, jnp.ones_like(x)], -1)


def pixel_to_bearing(camera: PinholeCamera, R_WC, uv) -> jax.Array:
    """Unit world-frame bearing of a pixel: ``d_W = R_WC K⁻¹[u,v,1] / |K⁻¹[u,v,1]|``.

    Args:
        camera: intrinsics, batch ``(...)``.
        R_WC: camera-to-world rotation ``(..., 3, 3)``.
        uv: pixels ``(..., 2)``.

    Returns:
        Unit bearing ``(..., 3)`` in W (the ray is ``c + λ d``, ``λ > 0``).

    Raises:
        ValueError: if ``uv`` is not finite or ``R_WC`` is not a rotation.

    Examples:
        >>> cam = PinholeCamera.create(1000.0, 1000.0, 640.0, 360.0, 1280, 720)
        >>> R = camera_pose_from_frame(np.eye(3), np.deg2rad(30.0))
        >>> print(np.round(np.asarray(pixel_to_bearing(cam, R, np.array([900., 500.]))), 6))
        [ 0.763435 -0.249355 -0.595809]
    """
    check_rotation("R_WC", R_WC)
    uv = as_checked_array("uv", uv, (2,))
    dt = float_dtype(camera.K, R_WC, uv)
    return _bearing(camera.K.astype(dt), jnp.asarray(R_WC, dt), jnp.asarray(uv, dt))


@jax.jit
def _bearing(K, R_WC, uv):
    m = _normalised_ray(K, uv)
    d = m / jnp.linalg.norm(m, axis=-1, keepdims=True)  # |m| >= 1: safe
    return jnp.einsum("...ij,...j->...i", R_WC, d)


def bearing_covariance(camera: PinholeCamera, R_WC, uv, *, pixel_sigma=1.0,
                       attitude_cov=None) -> jax.Array:
    """World bearing covariance from pixel noise plus attitude error (SPEC §1.4).

    ``Σ_d = R_WC J Σ_px Jᵀ R_WCᵀ + [d]× Σ_att [d]×ᵀ`` with
    ``J = (I − d_C d_Cᵀ) K⁻¹[:, :2] / |m|``; rank 2 and tangent to ``d``.

    Args:
        camera: intrinsics, batch ``(...)``.
        R_WC: ``(..., 3, 3)``.
        uv: pixels ``(..., 2)``.
        pixel_sigma: isotropic pixel std [px], ``(...)``, or a pixel covariance
            ``(..., 2, 2)``.
        attitude_cov: optional rotation-vector covariance of ``R_WC`` [rad²],
            ``(..., 3, 3)`` in W.

    Returns:
        ``Σ_d``, shape ``(..., 3, 3)`` [rad²].

    Raises:
        ValueError: on a negative ``pixel_sigma`` or non-finite input.
    """
    check_rotation("R_WC", R_WC)
    uv = as_checked_array("uv", uv, (2,))
    ps = jnp.asarray(pixel_sigma)
    if ps.ndim >= 2 and ps.shape[-2:] == (2, 2):
        as_checked_array("pixel_sigma", pixel_sigma, (2, 2))
    else:
        as_checked_array("pixel_sigma", pixel_sigma, nonnegative=True)
    if attitude_cov is not None:
        as_checked_array("attitude_cov", attitude_cov, (3, 3))
    dt = float_dtype(camera.K, R_WC, uv, pixel_sigma, attitude_cov)
    K = camera.K.astype(dt)
    R = jnp.asarray(R_WC, dt)
    m = _normalised_ray(K, jnp.asarray(uv, dt))
    nm = jnp.linalg.norm(m, axis=-1, keepdims=True)
    dc = m / nm
    fx, fy, s = K[..., 0, 0], K[..., 1, 1], K[..., 0, 1]
    z = jnp.zeros_like(fx)
    kinv = jnp.stack([jnp.stack([1 / fx, -s / (fx * fy)], -1),
                      jnp.stack([z, 1 / fy], -1), jnp.stack([z, z], -1)], -2)
    proj = jnp.eye(3, dtype=dt) - dc[..., :, None] * dc[..., None, :]
    J = R @ (proj @ kinv) / nm[..., None]
    ps = jnp.asarray(pixel_sigma, dt)
    if ps.ndim >= 2 and ps.shape[-2:] == (2, 2):
        cov = J @ ps @ jnp.swapaxes(J, -1, -2)
    else:
        cov = (ps**2)[..., None, None] * (J @ jnp.swapaxes(J, -1, -2))
    if attitude_cov is not None:
        d = jnp.einsum("...ij,...j->...i", R, dc)
        dx = _skew(d)
        cov = cov + dx @ jnp.asarray(attitude_cov, dt) @ jnp.swapaxes(dx, -1, -2)
    return cov


def _skew(d):
    z = jnp.zeros_like(d[..., 0])
    return jnp.stack([jnp.stack([z, -d[..., 2], d[..., 1]], -1),
                      jnp.stack([d[..., 2], z, -d[..., 0]], -1),
                      jnp.stack([-d[..., 1], d[..., 0], z], -1)], -2)


def in_field_of_view(camera: PinholeCamera, R_WC, center, points, *, soft=False,
                     tau=0.05, depth_scale=10.0):
    """Frustum visibility (hard) or its smooth surrogate (SPEC §1.5).

    Hard: ``Z_c > z_min``, ``0 ≤ u ≤ W``, ``0 ≤ v ≤ H`` and ``|X − c| ≤ max_range``.
    Soft: ``μ = smoothmin_τ(u/W, (W−u)/W, v/H, (H−v)/H, (Z_c − z_min)/Z_ref,
    (R_max − |X − c|)/Z_ref)`` with ``smoothmin_τ(a) = −τ log Σ exp(−a/τ)`` and
    ``p = sigmoid(μ/τ)``. ``Z_c`` is clamped to ``z_min`` before the division, so
    behind the camera the depth term dominates (``μ ≤ (Z_c − z_min)/Z_ref < 0``)
    and values and gradients stay finite; the range term is dropped when
    ``max_range`` is infinite.

    Args:
        camera, R_WC, center, points: as in :func:`project`.
        soft: return the differentiable probability instead of a bool.
        tau: smoothing width in normalised image units (``(...)`` array allowed).
        depth_scale: ``Z_ref`` [m] normalising the depth and range margins.

    Returns:
        ``(...)`` bool (hard) or probability in (0, 1) (soft).
    """
    _check_pose(R_WC, center, points)
    dt = float_dtype(camera.K, R_WC, center, points)
    return _fov(camera, jnp.asarray(R_WC, dt), jnp.asarray(center, dt),
                jnp.asarray(points, dt), jnp.asarray(tau, dt),
                jnp.asarray(depth_scale, dt), soft=soft)


@functools.partial(jax.jit, static_argnames=("soft",))
def _fov(camera, R_WC, c, X, tau, zr, *, soft):
    dt = X.dtype
    xc = _cam_coords(R_WC, c, X)
    z = xc[..., 2]
    zmin = camera.z_min.astype(dt)
    W, H = camera.width.astype(dt), camera.height.astype(dt)
    u, v = _pixels(camera.K.astype(dt), xc, jnp.maximum(z, zmin))
    rng = safe_norm(X - c)
    rmax = camera.max_range.astype(dt)
    finite_r = jnp.isfinite(rmax)
    if not soft:
        in_range = jnp.where(finite_r, rng <= jnp.where(finite_r, rmax, 0.0), True)
        return (z > zmin) & (u >= 0) & (u <= W) & (v >= 0) & (v <= H) & in_range
    big = jnp.asarray(1e3, dt)
    range_term = jnp.where(finite_r, (jnp.where(finite_r, rmax, 0.0) - rng) / zr, big)
    terms = jnp.stack(jnp.broadcast_arrays(
        u / W, (W - u) / W, v / H, (H - v) / H, (z - zmin) / zr, range_term), -1)
    mu = -tau * jax.nn.logsumexp(-terms / tau[..., None], axis=-1)
    return jax.nn.sigmoid(mu / tau)


def in_cone(camera: PinholeCamera, R_WC, center, points, *, half_angle=None):
    """Cone test ``d_W · z_c ≥ cos α_max`` (thesis "radius of the field of view").

    Args:
        camera, R_WC, center, points: as in :func:`project`.
        half_angle: cone half-angle [rad]; default the inscribed cone
            ``min(α_x, α_y)`` of :func:`field_of_view`.

    Returns:
        ``(...)`` bool; a point at the camera centre is not visible.
    """
    _check_pose(R_WC, center, points)
    dt = float_dtype(camera.K, R_WC, center, points)
    if half_angle is None:
        ax, ay = field_of_view(camera)
        half_angle = jnp.minimum(ax, ay)
    half_angle = jnp.asarray(half_angle, dt)
    rel = jnp.asarray(points, dt) - jnp.asarray(center, dt)
    n = safe_norm(rel)
    cosang = jnp.einsum("...i,...i->...", rel, jnp.asarray(R_WC, dt)[..., :, 2])
    return (n > 0) & (cosang >= jnp.cos(half_angle) * n)


def ground_footprint(camera: PinholeCamera, R_WC, center, *, ground_z=0.0):
    """Intersections of the four image-corner rays with the plane ``z = ground_z``.

    Corners in order ``(0, 0), (W, 0), (W, H), (0, H)``. ``λ = (z_g − c_z)/d_z``
    is valid when ``d_z < 0`` and ``λ ≤ max_range``; otherwise the corner is clipped
    to ``c + max_range·d`` (or to ``c`` when the range is infinite) and flagged.

    Args:
        camera, R_WC, center: as in :func:`project`.
        ground_z: ground height [m], ``(...)``.

    Returns:
        ``(corners, valid)``: world points ``(..., 4, 3)`` and flags ``(..., 4)``.
    """
    _check_pose(R_WC, center)
    dt = float_dtype(camera.K, R_WC, center)
    return _footprint(camera, jnp.asarray(R_WC, dt), jnp.asarray(center, dt),
                      jnp.asarray(ground_z, dt))


@jax.jit
def _footprint(camera, R_WC, center, ground_z):
    dt = center.dtype
    W, H = camera.width.astype(dt), camera.height.astype(dt)
    zero = jnp.zeros_like(W)
    uv = jnp.stack([jnp.stack([zero, zero], -1), jnp.stack([W, zero], -1),
                    jnp.stack([W, H], -1), jnp.stack([zero, H], -1)], -2)
    R = jnp.asarray(R_WC, dt)[..., None, :, :]
    m = _normalised_ray(camera.K.astype(dt)[..., None, :, :], uv)
    d = jnp.einsum("...ij,...j->...i", R, m / jnp.linalg.norm(m, axis=-1, keepdims=True))
    c = jnp.asarray(center, dt)[..., None, :]
    dz = d[..., 2]
    down = dz < 0
    lam = (ground_z[..., None] - c[..., 2]) / jnp.where(down, dz, -1.0)
    rmax = camera.max_range.astype(dt)[..., None]
    finite_r = jnp.isfinite(rmax)
    rclip = jnp.where(finite_r, rmax, 0.0)
    ok = down & (lam >= 0) & jnp.where(finite_r, lam <= rclip, True)
    lam = jnp.where(ok, lam, rclip)
    return c + lam[..., None] * d, ok


__all__ = [
    "PinholeCamera", "bearing_covariance", "camera_pose_from_frame", "field_of_view",
    "ground_footprint", "in_cone", "in_field_of_view", "intrinsics",
    "intrinsics_from_sensor", "pixel_to_bearing", "project",
]
_ = (check_shape, is_concrete)
