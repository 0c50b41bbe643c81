"""End derivatives from angles (SPEC_PH §11).

Conventions:

* ``"heading_climb"`` (default): heading = azimuth from ``+x`` in the xy plane
  (counter-clockwise, towards ``+y``), climb = angle above the xy plane:
  ``(cos c cos h, cos c sin h, sin c)``.
* ``"thesis"``: the thesis' ``(θ, φ)``: θ azimuth in xy from ``+x``, φ the polar
  angle from ``+z``: ``(sin φ cos θ, sin φ sin θ, cos φ)`` (thesis eq 3.132).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._validate import as_checked_array


def direction_from_angles(
    heading, climb=None, *, magnitude=1.0, convention: str = "heading_climb"
) -> jax.Array:
    """End derivative vector(s) from angles in radians.

    Args:
        heading: ``(*B)`` azimuth from ``+x`` (θ in the thesis convention).
        climb: ``(*B)`` climb angle above the xy plane (``"heading_climb"``) or
            polar angle from ``+z`` (``"thesis"``); ``None`` gives planar vectors.
        magnitude: ``(*B)`` derivative magnitude ``|d|`` (e.g. the chord length).
        convention: ``"heading_climb"`` or ``"thesis"``.

    Returns:
        ``(*B, 2)`` when ``climb`` is None, else ``(*B, 3)``.

    Examples:
        >>> import numpy as np
        >>> from phjax import direction_from_angles
        >>> direction_from_angles(np.pi / 2, 0.0).round(12).tolist()
        [0.0, 1.0, 0.0]
        >>> direction_from_angles(0.0, np.pi / 2, convention="thesis").round(12).tolist()
        [1.0, 0.0, 0.0]
    """
    if convention not in ("heading_climb", "thesis"):
        raise ValueError(
            f"`convention` must be 'heading_climb' or 'thesis', got {convention!r}"
        )
    as_checked_array("heading", heading)
    as_checked_array("magnitude", magnitude, positive=True)
    h = jnp.asarray(heading)
    if not jnp.issubdtype(h.dtype, jnp.floating):
        h = h.astype(jnp.result_type(float))
    m = jnp.asarray(magnitude, dtype=h.dtype)
    if climb is None:
        return m[..., None] * jnp.stack([jnp.cos(h), jnp.sin(h)], axis=-1)
    as_checked_array("climb", climb)
    c = jnp.asarray(climb, dtype=h.dtype)
    if convention == "thesis":
        v = [jnp.sin(c) * jnp.cos(h), jnp.sin(c) * jnp.sin(h), jnp.cos(c)]
    else:
        v = [jnp.cos(c) * jnp.cos(h), jnp.cos(c) * jnp.sin(h), jnp.sin(c)]
    v = jnp.stack(jnp.broadcast_arrays(*v), axis=-1)
    return m[..., None] * v


def angles_from_direction(d, *, convention: str = "heading_climb"):
    """Inverse of :func:`direction_from_angles` for 3D vectors: ``(heading, climb)``."""
    d = jnp.asarray(d)
    h = jnp.arctan2(d[..., 1], d[..., 0])
    horiz = jnp.hypot(d[..., 0], d[..., 1])
    if convention == "thesis":
        return h, jnp.arctan2(horiz, d[..., 2])
    return h, jnp.arctan2(d[..., 2], horiz)
