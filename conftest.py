"""Test configuration: float64 reference precision (phjax itself never sets this),
deterministic hypothesis runs (the same examples on every machine and in CI), and
one persistent compilation cache shared by the xdist workers and the CLI
subprocesses of a run (``.pytest_cache/jax``; ``PHJAX_CACHE_DIR`` moves it): the
planner's compile dominates the suite, and the same shapes recur across tests."""

import os

import jax
from hypothesis import settings

jax.config.update("jax_enable_x64", True)

_cache = os.environ.setdefault(
    "PHJAX_CACHE_DIR",
    os.path.join(os.path.dirname(os.path.abspath(__file__)), ".pytest_cache", "jax"),
)
if _cache.strip().lower() not in ("", "0", "off", "none"):
    from phjax.planning._compile import enable_compilation_cache

    enable_compilation_cache(_cache)

settings.register_profile("phjax", derandomize=True, database=None, deadline=None,
                          print_blob=True)
settings.load_profile("phjax")
