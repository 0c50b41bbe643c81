"""Batches placed over several devices along their leading axis.

Host helpers shared by the planner's swarm batches and the tracking loop's
Monte-Carlo runs: pad a batch to a multiple of the device count (copies of its
last entry, on the host), place it with a :class:`jax.sharding.NamedSharding`,
replicate what every device needs. With one device each is a plain
``jax.device_put``. On a CPU, JAX shows one device unless the process sets
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` before it first uses
JAX (the library never does; ``experiments/bench_tracking.py`` does).
"""

from __future__ import annotations

import os

import jax
import numpy as np

__all__ = ["num_devices", "pad_batch", "replicate", "request_host_devices", "shard"]

_HOST_FLAG = "xla_force_host_platform_device_count"


def request_host_devices(n: int) -> None:
    """Ask for ``n`` CPU devices (``XLA_FLAGS``) unless the flags already name a
    count; read when JAX starts its CPU backend, which no phjax import does, so
    call it before any computation. For scripts and the CLI, never on import."""
    flags = os.environ.get("XLA_FLAGS", "")
    if n > 1 and _HOST_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --{_HOST_FLAG}={n}".strip()


def num_devices(devices=None) -> int:
    return len(jax.devices() if devices is None else devices)


def pad_batch(tree, n_pad: int):
    """The batch padded with copies of its last entry, on the host (NumPy: an
    eager ``jnp`` op would compile a program per shape; the callers place the
    result on the devices)."""
    if n_pad == 0:
        return tree

    def pad(x):
        x = np.asarray(x)
        return np.concatenate([x, np.repeat(x[-1:], n_pad, axis=0)], axis=0)

    return jax.tree_util.tree_map(pad, tree)


def _place(tree, devices, split: bool):
    devs = jax.devices() if devices is None else list(devices)
    if len(devs) == 1:
        return jax.tree_util.tree_map(lambda x: jax.device_put(x, devs[0]), tree)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(devs), ("batch",))
    spec = NamedSharding(mesh, PartitionSpec("batch") if split else PartitionSpec())
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, spec), tree)


def shard(tree, devices=None):
    """Place a batch (leading axis, a multiple of the device count) over all
    ``devices`` (default ``jax.devices()``)."""
    return _place(tree, devices, True)


def replicate(tree, devices=None):
    """Place a whole copy of ``tree`` on every one of ``devices``."""
    return _place(tree, devices, False)
