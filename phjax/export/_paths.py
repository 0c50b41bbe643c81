"""Flown paths from ``result.json`` / ``report.json`` and their exact sampling.

The vehicle schema (``phjax plan``'s ``result.json``; the mission's
``report.json`` uses the same records under the same top-level key)::

    {"vehicles": [{"name": "UAV1", "speed": 15.0,           # speed optional
                   "segments": [{"control_points": [[x, y(, z)] * 6]}, ...]},
                  ...]}

A vehicle whose airspeed changes in flight (``phjax avoid`` re-times vehicles
for simultaneous arrival) carries ``"speed_profile": [{"from_m": 0, "speed":
V0}, {"from_m": s1, "speed": V1}, ...]`` instead: airspeed ``V_k`` from chain
arc length ``s_k`` on (piecewise constant; the first entry starts at 0).

Each segment is a PH quintic; its preimage is recovered from the control
points (:func:`preimage_from_control_points`), so lengths and the
arc-length parametrisation are exact (:func:`phjax.arc_length`,
:func:`phjax.param_at_arc_length`). A vehicle at constant airspeed ``V`` is at
chain arc length ``s = V t`` at time ``t``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from .._io import CLIError
from .._numerics import safe_norm
from ..geometry import (
    PHQuintic,
    arc_length,
    curvature,
    evaluate,
    param_at_arc_length,
    torsion,
)
from ._preimage import preimage_from_control_points

__all__ = [
    "ExportError",
    "VehiclePath",
    "chain_states",
    "load_paths",
    "sample_paths",
]


class ExportError(CLIError):
    """An input to the exporters is invalid; one line ``source: field: problem``."""


@dataclasses.dataclass(frozen=True)
class VehiclePath:
    """One vehicle's flown path (host side).

    Attributes:
        name: vehicle name.
        curves: :class:`phjax.PHQuintic` with batch ``(segment,)``, in order.
        speed: airspeed [m/s] (the first of ``profile``'s) or None (not in the
            file, none given).
        lengths: ``(segment,)`` exact segment lengths [m] (NumPy).
        profile: ``((s_0 = 0, V_0), (s_1, V_1), ...)``: airspeed ``V_k`` from
            arc length ``s_k`` on, or None (``speed`` throughout).
    """

    name: str
    curves: PHQuintic
    speed: float | None
    lengths: np.ndarray
    profile: tuple | None = None

    def _breaks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc lengths ``s_k``, speeds ``V_k`` and times ``T_k`` at which each
        constant-speed stretch starts (only the stretches before the end)."""
        if self.speed is None:
            raise ExportError(self.name, "speed", "unknown; pass speed=/--speed")
        prof = self.profile or ((0.0, self.speed),)
        s0 = np.array([p[0] for p in prof], dtype=float)
        v = np.array([p[1] for p in prof], dtype=float)
        keep = (s0 < self.length) | (np.arange(len(s0)) == 0)
        s0, v = s0[keep], v[keep]
        span = np.diff(np.append(s0, self.length))
        return s0, v, np.concatenate([[0.0], np.cumsum(span / v)])

    def arc_at_time(self, t) -> np.ndarray:
        """Chain arc length [m] flown at times ``t`` [s] (clipped to the path)."""
        s0, v, t0 = self._breaks()
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(t0[:-1], t, side="right") - 1, 0, len(v) - 1)
        return np.clip(s0[k] + v[k] * (t - t0[k]), 0.0, self.length)

    def speed_at_arc(self, s) -> np.ndarray:
        """Airspeed [m/s] at chain arc lengths ``s``."""
        s0, v, _ = self._breaks()
        k = np.clip(np.searchsorted(s0, np.asarray(s, float), side="right") - 1, 0,
                    len(v) - 1)
        return v[k]

    @property
    def dimension(self) -> int:
        return int(self.curves.control_points.shape[-1])

    @property
    def length(self) -> float:
        """Total exact length [m]."""
        return float(np.sum(self.lengths))

    @property
    def duration(self) -> float:
        """Flight time [s] (``length / speed`` at one speed); needs a speed."""
        return float(self._breaks()[2][-1])


def _positive(source, field, value) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ExportError(source, field, f"must be a positive number, got {value!r}")
    return float(value)


def _read(source) -> tuple[dict, str]:
    if isinstance(source, dict):
        return source, "<dict>"
    path = os.fspath(source)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise ExportError(path, "", f"cannot read: {e.strerror or e}") from None
    try:
        return json.loads(text), path
    except json.JSONDecodeError as e:
        raise ExportError(path, "", f"invalid JSON: {e}") from None


def _vehicle(src: str, i: int, rec, dim_hint) -> tuple:
    where = f"vehicles[{i}]"
    if not isinstance(rec, dict):
        raise ExportError(src, where, f"must be an object, got {type(rec).__name__}")
    name = rec.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ExportError(
            src, f"{where}.name", f"must be a non-empty string, got {name!r}"
        )
    segs = rec.get("segments")
    if not isinstance(segs, list) or not segs:
        raise ExportError(src, f"{where}.segments", "must be a non-empty list")
    cps = []
    for k, seg in enumerate(segs):
        f = f"{where}.segments[{k}].control_points"
        cp = seg.get("control_points") if isinstance(seg, dict) else None
        try:
            arr = np.asarray(cp, dtype=float)
        except (TypeError, ValueError):
            arr = np.zeros((0,))
        want = dim_hint or (arr.shape[-1] if arr.ndim == 2 else 0)
        if arr.shape != (6, want) or want not in (2, 3):
            shape = f"(6, {dim_hint})" if dim_hint else "(6, 2) or (6, 3)"
            got = arr.shape if arr.size else repr(cp)[:40]
            raise ExportError(src, f, f"must be numbers of shape {shape}, got {got}")
        if not np.all(np.isfinite(arr)):
            raise ExportError(src, f, "must be finite numbers")
        cps.append(arr)
    cp = np.stack(cps)
    scale = max(1.0, float(np.ptp(cp.reshape(-1, cp.shape[-1]), axis=0).max()))
    gap = np.linalg.norm(cp[1:, 0] - cp[:-1, -1], axis=-1)
    bad = np.flatnonzero(gap > 1e-6 * scale)
    if bad.size:
        k = int(bad[0])
        raise ExportError(
            src,
            f"{where}.segments[{k + 1}]",
            f"does not start where segment {k} ends (gap {gap[k]:.3g} m)",
        )
    speed = rec.get("speed")
    if speed is not None:
        speed = _positive(src, f"{where}.speed", speed)
    profile = rec.get("speed_profile")
    if profile is not None:
        profile = _profile(src, f"{where}.speed_profile", profile)
        speed = profile[0][1]
    return name, cp, speed, profile


def _profile(src, where, prof) -> tuple:
    """Validated ``((from_m, speed), ...)``: from 0, increasing, speeds > 0."""
    if not isinstance(prof, list) or not prof:
        raise ExportError(src, where, "must be a non-empty list of "
                          "{from_m, speed} objects")
    out = []
    for k, e in enumerate(prof):
        f = f"{where}[{k}]"
        if not isinstance(e, dict) or set(e) != {"from_m", "speed"}:
            raise ExportError(src, f, f"must be an object with keys from_m and "
                              f"speed, got {e!r}"[:120])
        s0 = e["from_m"]
        if (isinstance(s0, bool) or not isinstance(s0, (int, float))
                or not math.isfinite(s0) or s0 < 0):
            raise ExportError(src, f"{f}.from_m", f"must be a number >= 0, got {s0!r}")
        if k == 0 and s0 != 0:
            raise ExportError(src, f"{f}.from_m", f"must be 0 (the start), got {s0!r}")
        if k and s0 <= out[-1][0]:
            raise ExportError(src, f"{f}.from_m", f"must exceed the previous entry's "
                              f"{out[-1][0]!r}, got {s0!r}")
        out.append((float(s0), _positive(src, f"{f}.speed", e["speed"])))
    return tuple(out)


def load_paths(source, *, speed: float | None = None) -> tuple[VehiclePath, ...]:
    """Read the vehicles' paths from a ``result.json`` / ``report.json``.

    Args:
        source: a file path or the parsed JSON object.
        speed: airspeed [m/s] for vehicles whose record has no ``speed``.

    Returns:
        One :class:`VehiclePath` per vehicle, in file order.

    Raises:
        ExportError: one line ``file: field: problem`` for an unreadable file, a
            missing or malformed field, non-joining segments, control points that
            are not a PH quintic, duplicate names.
    """
    data, src = _read(source)
    if speed is not None:
        speed = _positive(src, "speed", speed)
    if not isinstance(data, dict):
        raise ExportError(src, "", "must be a JSON object with a 'vehicles' list")
    vehicles = data.get("vehicles")
    if not isinstance(vehicles, list) or not vehicles:
        raise ExportError(
            src, "vehicles", "must be a non-empty list of vehicle records"
        )
    dim = data.get("dimension")
    if dim is not None and dim not in (2, 3):
        raise ExportError(src, "dimension", f"must be 2 or 3, got {dim!r}")
    recs = []
    for i, rec in enumerate(vehicles):
        recs.append(_vehicle(src, i, rec, dim))
        dim = dim or recs[-1][1].shape[-1]
    names = [r[0] for r in recs]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ExportError(src, f"vehicles[{i}].name", f"duplicate name {n!r}")
    dtype = jnp.result_type(float)
    out = []
    for i, (name, cp, v, prof) in enumerate(recs):
        try:
            pre = preimage_from_control_points(cp, name="control_points")
        except ValueError as e:
            raise ExportError(src, f"vehicles[{i}].segments", str(e)) from None
        curves = PHQuintic.from_preimage(
            jnp.asarray(cp[:, 0], dtype=dtype), jnp.asarray(pre, dtype=dtype)
        )
        lengths = np.asarray(arc_length(curves), dtype=float)
        out.append(
            VehiclePath(name, curves, v if v is not None else speed, lengths, prof)
        )
    return tuple(out)


def chain_states(curves: PHQuintic, segment_mask: jax.Array, s: jax.Array) -> dict:
    """Exact states along one chain of PH segments at chain arc lengths ``s``.

    The segment holding ``s`` is found from the exact cumulative lengths; the
    local parameter from :func:`phjax.param_at_arc_length`. Unused (masked)
    segments must trail the used ones.

    Args:
        curves: batch ``(segment,)``.
        segment_mask: ``(segment,)`` bool, the segments in use.
        s: ``(sample,)`` chain arc lengths, clipped to ``[0, length]``.

    Returns:
        ``{"position": (sample, dim), "tangent": (sample, dim)`` unit,
        ``"curvature": (sample,)`` (signed in 2D), ``"torsion": (sample,)}``.
    """
    lengths = jnp.where(segment_mask, arc_length(curves), 0.0)
    ends = jnp.cumsum(lengths)
    s = jnp.clip(s, 0.0, ends[-1])
    k = jnp.clip(jnp.searchsorted(ends, s, side="left"), 0, lengths.shape[0] - 1)
    local = s - (ends[k] - lengths[k])
    seg = curves[k]  # (sample,)
    t = param_at_arc_length(seg, local[:, None])  # (sample, 1)
    pos = evaluate(seg, t)[:, 0]
    d1 = evaluate(seg, t, derivative=1)[:, 0]
    tangent = d1 / jnp.maximum(safe_norm(d1, keepdims=True), jnp.finfo(d1.dtype).tiny)
    return {
        "position": pos,
        "tangent": tangent,
        "curvature": curvature(seg, t)[:, 0],
        "torsion": torsion(seg, t)[:, 0],
    }


_chain_states_batched = jax.jit(jax.vmap(chain_states))


def _bucket(n: int) -> int:
    return max(16, 1 << (n - 1).bit_length())


def sample_paths(paths, s_list) -> list[dict]:
    """:func:`chain_states` for several vehicles in one compiled call.

    Args:
        paths: sequence of :class:`VehiclePath` of one dimension.
        s_list: per vehicle, chain arc lengths ``(sample_i,)``.

    Returns:
        Per vehicle a dict of NumPy arrays as :func:`chain_states` returns, cut
        to ``sample_i``. Shapes are padded to power-of-two buckets, so repeated
        calls rarely recompile.
    """
    dims = {p.dimension for p in paths}
    if len(dims) != 1:
        raise ExportError("paths", "", f"mixed dimensions {sorted(dims)}")
    nk = _bucket(max(len(p.lengths) for p in paths)) if len(paths) else 1
    nm = _bucket(max(len(s) for s in s_list))
    cps, pres, masks, ss = [], [], [], []
    for p, s in zip(paths, s_list, strict=True):
        k = len(p.lengths)
        idx = np.minimum(np.arange(nk), k - 1)
        cps.append(np.asarray(p.curves.control_points)[idx])
        pres.append(np.asarray(p.curves.preimage)[idx])
        masks.append(np.arange(nk) < k)
        s = np.asarray(s, dtype=float)
        ss.append(np.concatenate([s, np.full(nm - len(s), s[-1] if len(s) else 0.0)]))
    dtype = paths[0].curves.dtype
    curves = PHQuintic(
        jnp.asarray(np.stack(cps), dtype), jnp.asarray(np.stack(pres), dtype)
    )
    res = _chain_states_batched(
        curves, jnp.asarray(np.stack(masks)), jnp.asarray(np.stack(ss), dtype)
    )
    res = jax.tree_util.tree_map(np.asarray, res)
    return [
        {key: val[i, : len(s)] for key, val in res.items()}
        for i, s in enumerate(s_list)
    ]
