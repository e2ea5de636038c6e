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
