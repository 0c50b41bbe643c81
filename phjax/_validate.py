"""Eager input validation (outside jit) with messages that name the argument.

Every public entry point calls these helpers on concrete inputs before tracing.
Inside ``jax.jit`` the inputs are tracers; the helpers then check only static
facts (shapes, dtypes) and skip value checks.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np


class PlanningError(RuntimeError):
    """A planning problem could not be solved or certified."""


def is_concrete(x) -> bool:
    """True when ``x`` holds concrete values (not a tracer)."""
    return not isinstance(x, jax.core.Tracer)


def _fmt_index(idx) -> str:
    return "[" + ", ".join(str(int(i)) for i in idx) + "]"


def check_shape(name: str, x, shape: Sequence[int | None], *, min_batch: int = 0):
    """Check that the trailing axes of ``x`` match ``shape`` (``None`` = any).

    Raises:
        ValueError: naming ``name``, the expected trailing shape and the actual one.
    """
    s = tuple(np.shape(x))
    want = tuple(shape)
    ok = len(s) >= len(want) + min_batch and all(
        w is None or a == w for a, w in zip(s[len(s) - len(want) :], want, strict=True)
    )
    if not ok:
        pretty = "(..., " + ", ".join("n" if w is None else str(w) for w in want) + ")"
        if not want:
            pretty = "(...)"
        raise ValueError(f"`{name}` must have shape {pretty}, got {s}")


def _where(idx, event_ndim: int) -> str:
    """'at batch index [..]' (+ component) for an offending element index."""
    idx = tuple(int(i) for i in idx)
    nb = len(idx) - event_ndim
    parts = []
    if nb > 0:
        parts.append(f"batch index {_fmt_index(idx[:nb])}")
    if event_ndim > 0:
        parts.append(f"component {_fmt_index(idx[nb:])}")
    return " at " + ", ".join(parts) if parts else ""


def check_finite(name: str, x, event_ndim: int = 0):
    """Raise if a concrete ``x`` has NaN or inf, naming the first bad batch index.

    ``event_ndim`` trailing axes are the element (e.g. 1 for points), the rest are
    batch axes.
    """
    if not is_concrete(x):
        return
    a = np.asarray(x)
    if a.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(
            f"`{name}` must be finite, got {a[tuple(idx)]}"
            f"{_where(idx, min(event_ndim, a.ndim))}"
        )


def as_checked_array(
    name: str,
    x,
    shape: Sequence[int | None] = (),
    *,
    finite: bool = True,
    positive: bool = False,
    nonnegative: bool = False,
):
    """Validate ``x`` eagerly and return it unchanged (array or tracer).

    Args:
        name: argument name used in the message.
        x: the input.
        shape: expected trailing shape; ``None`` entries match any size.
        finite: reject NaN and inf.
        positive: reject values <= 0.
        nonnegative: reject values < 0.
    """
    if isinstance(x, (list, tuple, float, int)):
        x = np.asarray(x, dtype=float)
    check_shape(name, x, shape)
    if not is_concrete(x):
        return x
    ev = min(len(tuple(shape)), np.ndim(x))
    if finite:
        check_finite(name, x, ev)
    a = np.asarray(x)
    if positive and (a <= 0).any():
        idx = np.argwhere(a <= 0)[0]
        raise ValueError(
            f"`{name}` must be positive, got {a[tuple(idx)]}{_where(idx, ev)}"
        )
    if nonnegative and (a < 0).any():
        idx = np.argwhere(a < 0)[0]
        raise ValueError(
            f"`{name}` must be non-negative, got {a[tuple(idx)]}{_where(idx, ev)}"
        )
    return x


def check_nonzero_vectors(name: str, x, *, what: str = "a non-zero vector"):
    """Reject zero-length vectors (last axis), naming the batch index."""
    if not is_concrete(x):
        return
    a = np.asarray(x)
    n = np.linalg.norm(a, axis=-1)
    scale = np.finfo(a.dtype if a.dtype.kind == "f" else float).tiny
    bad = n <= scale
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = f" at batch index {_fmt_index(idx)}" if a.ndim > 1 else ""
        raise ValueError(
            f"`{name}` must be {what} (non-zero length), got "
            f"{a[tuple(idx)].tolist()}{where}"
        )


def check_distinct_points(name_a: str, a, name_b: str, b):
    """Reject coincident start and end points, naming the batch index."""
    if not (is_concrete(a) and is_concrete(b)):
        return
    pa, pb = np.broadcast_arrays(np.asarray(a), np.asarray(b))
    d = np.linalg.norm(pa - pb, axis=-1)
    scale = np.maximum(np.linalg.norm(pa, axis=-1), 1.0)
    bad = d <= 1e-12 * scale
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = f" at batch index {_fmt_index(idx)}" if pa.ndim > 1 else ""
        raise ValueError(
            f"`{name_a}` and `{name_b}` must be distinct points, both are "
            f"{pa[tuple(idx)].tolist()}{where}"
        )
