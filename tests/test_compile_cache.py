"""The persistent compilation cache: a second process reuses the first's
compiled code (counted by JAX's own monitoring events, not by the clock), and
capacity buckets."""

import json
import os
import subprocess
import sys

import pytest

from phjax.planning._compile import bucket_capacity, default_cache_dir

SCRIPT = r"""
import json, sys
import jax
import jax.numpy as jnp
from jax import monitoring

events = []
monitoring.register_event_listener(lambda name, **kw: events.append(name))
jax.config.update("jax_enable_x64", True)
from phjax.planning._compile import enable_compilation_cache
path = enable_compilation_cache(sys.argv[1])
import phjax
pts = phjax.sample_uniform(phjax.select_min_energy(phjax.planar_hermite(
    jnp.array([0.0, 0.0]), jnp.array([3.0, 1.0]), jnp.array([10.0, 4.0]),
    jnp.array([2.0, -1.0]))), 17)
print(json.dumps({"path": path, "hits": sum("cache_hits" in e for e in events),
                  "misses": sum("cache_misses" in e for e in events),
                  "x": float(pts[-1, 0])}))
"""


def _run(cache, env):
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(cache)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_second_process_hits_the_cache(tmp_path):
    env = dict(os.environ)
    env.pop("PHJAX_CACHE_DIR", None)
    cache = tmp_path / "cache"
    first = _run(cache, env)
    assert first["path"] == str(cache) and first["hits"] == 0
    assert first["misses"] > 0 and any(cache.iterdir())
    second = _run(cache, env)
    assert second["hits"] >= first["misses"] and second["misses"] == 0
    assert second["x"] == first["x"]


def test_cache_folder_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("PHJAX_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == str(tmp_path / "c")
    for off in ("off", "0", ""):
        monkeypatch.setenv("PHJAX_CACHE_DIR", off)
        assert default_cache_dir() is None
    monkeypatch.delenv("PHJAX_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == os.path.join(str(tmp_path), "phjax", "jax")


@pytest.mark.parametrize(
    "n, want", [(1, 1), (2, 2), (3, 4), (5, 8), (8, 8), (9, 16), (60, 64), (65, 96)]
)
def test_bucket_capacity(n, want):
    assert bucket_capacity(n) == want
