"""Splitting a batch over devices with ``jax.sharding`` (one mesh axis, ``batch``).

Every batch element is independent, so sharding the leading axis and letting
XLA partition the jitted program gives the single-device results on any
number of devices. Across hosts, call ``jax.distributed.initialize()`` first:
``jax.devices()`` then lists every host's devices.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``batch`` over ``devices`` (default: all visible devices)."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices is empty")
    return Mesh(np.asarray(devices), ("batch",))


def check_divisible(size: int, mesh: Mesh, what: str) -> None:
    if size % mesh.size:
        raise ValueError(
            f"{what} = {size} is not a multiple of the {mesh.size} devices it is split over; "
            f"use a multiple of {mesh.size} or pass devices= with fewer devices"
        )


def shard_batch(tree, mesh: Mesh):
    """Put every leaf's leading (batch) axis across the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree.map(lambda x: jax.device_put(x, sharding), tree)


def _batch_or_replicated(mesh: Mesh, batch: int):
    split = NamedSharding(mesh, PartitionSpec("batch"))
    whole = NamedSharding(mesh, PartitionSpec())
    return lambda x: split if np.ndim(x) and np.shape(x)[0] == batch else whole


def place_like_batch(tree, mesh: Mesh, batch: int):
    """Leaves with a leading axis of ``batch`` split over the mesh, the rest replicated."""
    choose = _batch_or_replicated(mesh, batch)
    return jax.tree.map(lambda x: jax.device_put(x, choose(x)), tree)


def constrain_like_batch(tree, mesh: Mesh, batch: int):
    """:func:`place_like_batch` inside jit: outputs placed exactly as such inputs are."""
    choose = _batch_or_replicated(mesh, batch)
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, choose(x)), tree)
