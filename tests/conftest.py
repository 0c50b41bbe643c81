"""Test configuration: float64 reference precision (phjax itself never sets this)."""

import jax

jax.config.update("jax_enable_x64", True)
