"""Compile once: JAX's persistent compilation cache and problem-capacity buckets.

The library never changes JAX's global configuration by itself;
:func:`enable_compilation_cache` is called by the CLI and the experiments (and by
users who want it). Capacities (vehicles, obstacles) are rounded up to
:func:`bucket_capacity` so that scenarios of similar size share compiled code.
"""

from __future__ import annotations

import os

__all__ = [
    "CACHE_ENV",
    "bucket_capacity",
    "default_cache_dir",
    "enable_compilation_cache",
]

#: Environment variable that moves the cache (``off`` or ``0`` disables it).
CACHE_ENV = "PHJAX_CACHE_DIR"


def default_cache_dir() -> str | None:
    """The cache folder: ``$PHJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/phjax/jax``
    (``~/.cache/phjax/jax``); ``None`` when ``$PHJAX_CACHE_DIR`` is ``off``/``0``."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none") else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return os.path.join(base, "phjax", "jax")


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache (a global JAX setting), and
    phjax's cache of traced programs beside it (``traced/``: a second process
    then skips tracing the solvers too).

    Args:
        path: the cache folder (default :func:`default_cache_dir`).

    Returns:
        The folder in use, or ``None`` when disabled or not writable (then
        nothing is changed).
    """
    import jax

    path = default_cache_dir() if path is None else path
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from .. import _aot

    _aot.enable(os.path.join(path, "traced"))
    return path


def bucket_capacity(n: int, *, minimum: int = 1) -> int:
    """Round a capacity up to a bucket: powers of two up to 8, then multiples of 8
    up to 64, then of 32 (so 3 -> 4, 5 -> 8, 9 -> 16, 60 -> 64, 70 -> 96)."""
    n = max(int(n), minimum, 1)
    if n <= 8:
        return 1 << (n - 1).bit_length()
    if n <= 64:
        return -(-n // 8) * 8
    return -(-n // 32) * 32
