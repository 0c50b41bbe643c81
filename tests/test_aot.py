"""The disk cache of traced programs (``phjax._aot``): a second process runs a
cached program without tracing it, with the same results as ``jax.jit``; a
torn file, a transformation or the cache being off fall back to tracing."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phjax import _aot

SCRIPT = textwrap.dedent(
    """
    import json
    import sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from phjax import _aot

    traces = []

    def f(x, n, y, *, mode="a"):
        traces.append(1)  # runs once per trace, never when the program is loaded
        z = jnp.cumsum(jnp.sin(x) * n) + (y if mode == "a" else -y)
        return {"z": z, "n": jnp.sum(x > 0.5)}

    if sys.argv[1] != "off":
        _aot.enable(sys.argv[1])
    g = _aot.jit(f, static_argnums=1, static_argnames="mode")
    out = g(jnp.linspace(0.0, 1.0, 7), 3, 2.0, mode="b")
    out2 = g(jnp.linspace(0.0, 1.0, 7), 3, 2.0, mode="b")  # in-process: no trace
    print(json.dumps({"traces": len(traces), "z": out["z"].tolist(),
                      "n": int(out["n"]), "dtype": str(out2["z"].dtype)}))
    """
)


def _files(root):
    return sorted(
        os.path.join(base, f) for base, _, files in os.walk(root) for f in files
    )


def _run(arg):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT, arg],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    return out.pop("traces"), out


def test_second_process_loads_the_traced_program(tmp_path):
    cache = str(tmp_path / "traced")
    first = _run(cache)
    second = _run(cache)
    plain = _run("off")
    assert first[0] == 1 and second[0] == 0 and plain[0] == 1  # traces
    assert first[1] == second[1] == plain[1]  # bitwise the same results
    assert second[1]["dtype"] == "float64" and second[1]["n"] == 3
    # one program, in the folder of this version of the sources
    (path,) = _files(cache)
    assert os.path.dirname(path) == os.path.join(cache, _aot._sources_digest()[:16])
    # a torn file is not an error: the program is traced again
    with open(path, "r+b") as f:
        f.truncate(40)
    torn = _run(cache)
    assert torn[0] == 1 and torn[1] == plain[1]


def _scaled(x, k):
    return x * k


def _sin_sum(x, k):
    return jnp.sum(jnp.sin(x) * k)


def _plus_one(x):
    return x + 1.0


def test_keys_separate_static_arguments_shapes_and_dtypes(tmp_path, monkeypatch):
    monkeypatch.setitem(_aot._STATE, "dir", str(tmp_path))
    g = _aot.jit(_scaled, static_argnums=1)
    x = np.arange(3.0)
    assert g(x, 2).tolist() == [0.0, 2.0, 4.0]
    assert g(x, 3).tolist() == [0.0, 3.0, 6.0]
    assert g(np.arange(4.0), 3).shape == (4,)
    assert g(x.astype(np.float32), 3).dtype == jnp.float32
    assert len(_files(tmp_path)) == 4


def test_other_versions_are_pruned_when_stale(tmp_path, monkeypatch):
    cache = str(tmp_path / "traced")
    stale, recent = (os.path.join(cache, d) for d in ("0123stale", "4567recent"))
    for d in (stale, recent):
        os.makedirs(d)
        open(os.path.join(d, "x.jaxexport"), "wb").close()
    old = os.path.getmtime(stale) - _aot.STALE_AFTER_S - 60.0
    os.utime(stale, (old, old))
    monkeypatch.setitem(_aot._STATE, "dir", cache)
    _aot._version_folder.cache_clear()
    assert _aot.jit(_plus_one)(np.zeros(1)).tolist() == [1.0]
    assert sorted(os.listdir(cache)) == sorted(
        ["4567recent", _aot._sources_digest()[:16]]
    )


def test_transformations_pass_through(tmp_path, monkeypatch):
    """Under grad and vmap the arguments are tracers: the plain jit is used."""
    monkeypatch.setitem(_aot._STATE, "dir", str(tmp_path))
    g = _aot.jit(_sin_sum, static_argnums=1)
    x = jnp.linspace(0.0, 1.0, 5)
    np.testing.assert_allclose(
        jax.grad(lambda y: g(y, 2.0))(x), 2.0 * np.cos(x), rtol=1e-12
    )
    np.testing.assert_allclose(
        jax.vmap(lambda y: g(y, 2.0))(x[:, None]), 2.0 * np.sin(x), rtol=1e-12
    )


def test_off_by_default_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setitem(_aot._STATE, "dir", None)
    monkeypatch.chdir(tmp_path)
    exe = _aot.compile_cached(("a",), jax.jit(lambda x: x + 1.0), (np.zeros(2),))
    assert np.asarray(exe(np.ones(2))).tolist() == [2.0, 2.0]
    assert _aot.jit(_plus_one)(np.ones(1)).tolist() == [2.0]
    assert os.listdir(tmp_path) == []
    with pytest.raises(ValueError, match="module-level"):
        _aot.jit(lambda x: x)
