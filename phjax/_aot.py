"""A disk cache of traced programs, so that a second process skips tracing.

JAX's persistent compilation cache (:func:`phjax.planning.enable_compilation_cache`)
saves the XLA compile, but every process still traces and lowers each jitted
function from Python: for the planner's solver that is most of a warm start
(about 15 s of tracing against 3 s of reading the compiled code on a 2-core
CPU). :func:`compile_cached` keeps the lowered program on disk as a
:mod:`jax.export` artifact keyed by the function's name, the arguments' tree,
shapes and dtypes, the phjax sources, and the JAX version, backend and the
settings that change a trace; a hit loads it and compiles (through the
compilation cache) without tracing. Each version of the sources has its own
folder; another version's folder unused for a week is removed.

It is off until :func:`enable` names a folder (the compilation cache does this).
Anything unusual (several devices, a write or read failure, an unpicklable tree)
falls back to tracing, never to an error.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import pickle

import jax

from ._io import atomic_write_bytes

__all__ = ["compile_cached", "enable", "folder", "jit"]

_STATE = {"dir": None}


def enable(path: str | None) -> None:
    """Keep traced programs under ``path`` (``None`` turns the cache off)."""
    _STATE["dir"] = path


def folder() -> str | None:
    """The folder in use, or ``None`` when off."""
    return _STATE["dir"]


@functools.lru_cache(maxsize=1)
def _sources_digest() -> str:
    """Digest of every phjax source file: a code change invalidates the cache."""
    root = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for base, dirs, files in os.walk(root):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(base, name)
                h.update(os.path.relpath(path, root).encode())
                with open(path, "rb") as f:
                    h.update(f.read())
    return h.hexdigest()


#: Folders of other phjax sources unused for this long are removed [s].
STALE_AFTER_S = 7 * 24 * 3600.0


@functools.lru_cache(maxsize=8)
def _version_folder(cache: str) -> str:
    """``cache/<sources digest>``, created and touched; other versions' folders
    left unused for :data:`STALE_AFTER_S` are removed (once per process)."""
    import shutil
    import time

    digest = _sources_digest()[:16]
    here = os.path.join(cache, digest)
    os.makedirs(here, exist_ok=True)
    os.utime(here)
    now = time.time()
    for name in os.listdir(cache):
        other = os.path.join(cache, name)
        if name == digest or not os.path.isdir(other):
            continue
        try:
            if now - os.path.getmtime(other) > STALE_AFTER_S:
                shutil.rmtree(other, ignore_errors=True)
        except OSError:
            pass
    return here


def _key(name, treedef, leaves) -> str:
    parts = [
        repr(name),
        str(treedef),
        repr(_avals(leaves)),
        jax.__version__,
        jax.default_backend(),
        # the settings that change what a trace produces
        repr(
            [
                jax.config.jax_enable_x64,
                jax.config.jax_default_matmul_precision,
                jax.config.jax_numpy_dtype_promotion,
                jax.config.jax_numpy_rank_promotion,
            ]
        ),
        _sources_digest(),
    ]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:40]


def _single_device(leaves) -> bool:
    for x in leaves:
        sharding = getattr(x, "sharding", None)
        if sharding is not None and len(sharding.device_set) > 1:
            return False
    return len(jax.devices()) == 1


def _load(path: str):
    try:
        with open(path, "rb") as f:
            out_tree, exported = pickle.load(f)
        if not isinstance(exported, jax.export.Exported):
            return None
        return out_tree, exported
    except Exception:  # a torn or stale file: trace instead
        return None


def compile_cached(name, fn, args):
    """``fn.lower(*args).compile()``, through the disk cache when it is on.

    Args:
        name: a hashable label that, with the arguments' structure, identifies
            the program (include every Python value ``fn`` closes over).
        fn: a ``jax.jit``-wrapped function of ``args`` (pytrees of arrays).
        args: the example arguments (their values are not baked in).

    Returns:
        A callable of ``*args`` with ``fn``'s outputs.
    """
    leaves, treedef = jax.tree_util.tree_flatten(args)
    cache = _STATE["dir"]
    if cache is None or not _single_device(leaves):
        return fn.lower(*args).compile()
    try:
        folder = _version_folder(cache)
    except OSError:  # not writable: trace as usual
        return fn.lower(*args).compile()
    path = os.path.join(folder, _key(name, treedef, leaves) + ".jaxexport")
    hit = _load(path) if os.path.exists(path) else None
    if hit is None:
        trees = []  # the output tree, recorded while exporting

        def flat(*xs):
            out, tree = jax.tree_util.tree_flatten(
                fn(*jax.tree_util.tree_unflatten(treedef, xs))
            )
            trees.append(tree)
            return out

        specs = [
            jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type)
            for a in map(jax.typeof, leaves)
        ]
        try:
            exported = jax.export.export(jax.jit(flat))(*specs)
        except Exception:  # not exportable (a host callback, ...): plain jit
            return fn.lower(*args).compile()
        out_tree = trees[0]
        try:
            # the Exported itself (its serialize() needs flatbuffers, which is
            # not a dependency); the key pins the JAX version that reads it;
            # the VJP hook is a closure and is not needed to call it
            blob = pickle.dumps(
                (out_tree, dataclasses.replace(exported, _get_vjp=None))
            )
            atomic_write_bytes(path, blob)
        except (OSError, pickle.PicklingError, TypeError, AttributeError):
            pass
    else:
        out_tree, exported = hit
    compiled = jax.jit(exported.call).lower(*leaves).compile()

    def call(*a):
        return jax.tree_util.tree_unflatten(
            out_tree, compiled(*jax.tree_util.tree_leaves(a))
        )

    return call


def _avals(leaves):
    return tuple(str(jax.typeof(x)) for x in leaves)


def jit(fun, *, static_argnums=(), static_argnames=()):
    """``jax.jit(fun, ...)`` whose compiles go through :func:`compile_cached`
    when the cache is on (a plain ``jax.jit`` call otherwise, and under any
    transformation: tracers are passed to the jitted function).

    ``fun`` must be a module-level function: its module and qualified name
    identify it on disk (a lambda or a closure would not be told apart).
    Static arguments are part of the cache key (their ``repr``, so they must
    have a stable one: ints, strings, bools, tuples of those).
    """
    if "<" in fun.__qualname__:
        raise ValueError(
            f"`fun` must be a module-level function, got {fun.__qualname__!r}"
        )
    static_argnums = tuple(
        sorted((static_argnums,) if isinstance(static_argnums, int) else static_argnums)
    )
    static_argnames = (
        (static_argnames,)
        if isinstance(static_argnames, str)
        else tuple(static_argnames)
    )
    jitted = jax.jit(
        fun, static_argnums=static_argnums, static_argnames=static_argnames
    )
    table: dict = {}
    label = (fun.__module__, fun.__qualname__)

    @functools.wraps(fun)
    def wrapper(*args, **kwargs):
        # several devices: plain jit (its own table keys on the placement;
        # :func:`compile_cached` would trace anyway)
        if _STATE["dir"] is None or len(jax.devices()) != 1:
            return jitted(*args, **kwargs)
        static = tuple(args[i] for i in static_argnums if i < len(args))
        static_kw = tuple(
            sorted((k, kwargs[k]) for k in static_argnames if k in kwargs)
        )
        dyn = tuple(a for i, a in enumerate(args) if i not in static_argnums)
        dyn_kw = {k: v for k, v in kwargs.items() if k not in static_argnames}
        leaves, treedef = jax.tree_util.tree_flatten((dyn, dyn_kw))
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return jitted(*args, **kwargs)
        key = (static, static_kw, treedef, _avals(leaves))
        exe = table.get(key)
        if exe is None:

            def bound(d, dkw):
                full = list(d)
                for i, v in zip(static_argnums, static, strict=False):
                    full.insert(i, v)
                return fun(*full, **dkw, **dict(static_kw))

            exe = compile_cached(
                (label, repr(static), repr(static_kw)), jax.jit(bound), (dyn, dyn_kw)
            )
            table[key] = exe
        return exe(dyn, dyn_kw)

    return wrapper
