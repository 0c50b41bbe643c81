"""Test configuration: float64 reference precision (phjax itself never sets this),
and deterministic hypothesis runs (the same examples on every machine and in CI)."""

import jax
from hypothesis import settings

jax.config.update("jax_enable_x64", True)

settings.register_profile("phjax", derandomize=True, database=None, deadline=None,
                          print_blob=True)
settings.load_profile("phjax")
