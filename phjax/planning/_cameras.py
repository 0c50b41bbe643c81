"""The ``[cameras]`` scenario section: one camera model shared by every vehicle.

Read by pop-up avoidance and target tracking. Every key is optional::

    [cameras]
    width = 1280            # image width [px]
    height = 720            # image height [px]
    fov_deg = 60.0          # horizontal field of view [deg] (or focal_px)
    focal_px = 1108.5       # focal length [px], fx = fy (or fov_deg)
    tilt_deg = 30.0         # optical axis below the direction of motion [deg]
                            # (3D pop-up avoidance: 0, level, unless given)
    range_m = 80.0          # detection range [m] (inf: unlimited)
    z_min = 0.1             # nearest depth along the optical axis [m]
    interval_s = 0.5        # acquisition interval [s], 0.001 to 3600
    pixel_noise = 1.0       # pixel noise, standard deviation [px]
    gps_noise = 0.5         # GPS position noise, standard deviation per axis [m]
    frame = "rmf"           # "rmf" (rotation-minimising) or "frenet"

Errors are :class:`~phjax.planning.ScenarioError` (one line: source, field,
problem), raised when the scenario is loaded.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

__all__ = ["CameraConfig", "parse_cameras"]

_FRAMES = ("rmf", "frenet")


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Camera model and acquisition settings (host-side configuration).

    Attributes:
        width, height: image size [px].
        focal_px: focal length [px] (square pixels, principal point centred).
        tilt_deg: tilt of the optical axis below the direction of motion [deg].
        range_m: detection range [m] (``inf``: unlimited).
        z_min: nearest depth along the optical axis [m].
        interval_s: acquisition interval [s].
        pixel_noise: pixel noise standard deviation [px].
        gps_noise: GPS noise standard deviation per axis [m].
        frame: ``"rmf"`` or ``"frenet"``, the path frame the camera is mounted on.
    """

    width: float = 1280.0
    height: float = 720.0
    focal_px: float = 640.0 / math.tan(math.radians(30.0))
    tilt_deg: float = 30.0
    range_m: float = 80.0
    z_min: float = 0.1
    interval_s: float = 0.5
    pixel_noise: float = 1.0
    gps_noise: float = 0.5
    frame: str = "rmf"

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view [deg]."""
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.focal_px))

    def camera(self, dtype=None):
        """The :class:`~phjax.PinholeCamera` (arrays of ``dtype``)."""
        import jax.numpy as jnp

        from .. import PinholeCamera

        f = jnp.asarray(self.focal_px, dtype=dtype)
        c = 0.5 * f.dtype.type(1.0)
        return PinholeCamera.create(
            f,
            f,
            c * self.width,
            c * self.height,
            self.width,
            self.height,
            z_min=self.z_min,
            max_range=self.range_m,
        )

    def to_dict(self) -> dict:
        """The section as written in a scenario file."""
        return dataclasses.asdict(self)


def parse_cameras(data: Mapping | None, *, source: str = "<dict>") -> CameraConfig:
    """Validate a ``[cameras]`` table (``None`` or missing: the defaults).

    Raises:
        ScenarioError: ``"<source>: cameras.<key>: <problem>"``.
    """
    from ._scenario import _Ctx

    if data is None:
        return CameraConfig()
    ctx = _Ctx(source)
    data = ctx.table("cameras", data)
    numeric = (
        "width",
        "height",
        "fov_deg",
        "focal_px",
        "tilt_deg",
        "range_m",
        "z_min",
        "interval_s",
        "pixel_noise",
        "gps_noise",
    )
    ctx.keys("cameras", data, (*numeric, "frame"))
    if "fov_deg" in data and "focal_px" in data:
        ctx.fail("cameras.focal_px", "give either fov_deg or focal_px, not both")
    kw = {}
    for key in ("width", "height", "focal_px", "range_m", "z_min", "interval_s"):
        if key in data:
            if key == "range_m" and data[key] == math.inf:
                kw[key] = math.inf  # TOML's inf: unlimited range
                continue
            kw[key] = ctx.number(f"cameras.{key}", data[key], positive=True)
    for key in ("pixel_noise", "gps_noise"):
        if key in data:
            v = ctx.number(f"cameras.{key}", data[key])
            if v < 0:
                ctx.fail(f"cameras.{key}", f"must be >= 0, got {data[key]!r}")
            kw[key] = v
    if "interval_s" in kw and not 1e-3 <= kw["interval_s"] <= 3600.0:
        # the simulations step through every acquisition instant
        ctx.fail("cameras.interval_s",
                 f"must lie in [0.001, 3600] s, got {data['interval_s']!r}")
    if "tilt_deg" in data:
        v = ctx.number("cameras.tilt_deg", data["tilt_deg"])
        if not -90.0 <= v <= 90.0:
            ctx.fail("cameras.tilt_deg", f"must lie in [-90, 90], got {v!r}")
        kw["tilt_deg"] = v
    if "fov_deg" in data:
        v = ctx.number("cameras.fov_deg", data["fov_deg"])
        if not 0.0 < v < 180.0:
            ctx.fail("cameras.fov_deg", f"must lie in (0, 180), got {v!r}")
        width = kw.get("width", CameraConfig.width)
        kw["focal_px"] = 0.5 * width / math.tan(math.radians(0.5 * v))
    if "frame" in data:
        f = data["frame"]
        if f not in _FRAMES:
            ctx.fail("cameras.frame", f"expected 'rmf' or 'frenet', got {f!r}")
        kw["frame"] = f
    return CameraConfig(**kw)
