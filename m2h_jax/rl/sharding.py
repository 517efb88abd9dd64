"""Data parallelism over a 1-D device mesh ('data'): the env batch axis is sharded, parameters,
banks and frozen separators are replicated.

With jit over sharded inputs, every loss in m2h_jax.rl is a mean over the *global* batch, so the
SPMD partitioner inserts the cross-device reductions itself: gradients are averaged over the
mesh and the update equals the one-device update for the same global batch (up to float
summation order). Multi-host: call `jax.distributed.initialize()` before anything else; then
`jax.devices()` spans all processes and the same code runs on every host.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "data"


def make_mesh(n_devices: int | None = None) -> Mesh:
    devices = jax.devices()
    n = n_devices or len(devices)
    if n > len(devices):
        raise ValueError(f"--devices {n}: only {len(devices)} devices available")
    return Mesh(np.array(devices[:n]), (AXIS,))


def batch_spec(ndim: int, axis: int) -> P:
    return P(*([None] * axis + [AXIS])) if ndim > axis else P()


def shard_batch(tree: Any, mesh: Mesh, axis: int = 0) -> Any:
    """Place a pytree with its env axis at `axis` sharded over the mesh (scalars replicated)."""
    return jax.tree.map(
        lambda x: jax.device_put(x, NamedSharding(mesh, batch_spec(np.ndim(x), axis))), tree
    )


def replicate(tree: Any, mesh: Mesh) -> Any:
    return jax.tree.map(lambda x: jax.device_put(x, NamedSharding(mesh, P())), tree)


def make_constrain(mesh: Mesh | None):
    """`constrain(tree, axis)`: pin the env axis of every leaf inside jit (identity without a
    mesh), so scans keep the batch sharded instead of gathering it."""
    if mesh is None or mesh.size == 1:
        return lambda tree, axis: tree

    def constrain(tree: Any, axis: int) -> Any:
        return jax.tree.map(
            lambda x: jax.lax.with_sharding_constraint(
                x, NamedSharding(mesh, batch_spec(x.ndim, axis))
            ),
            tree,
        )

    return constrain


def place_train_state(state: Any, mesh: Mesh) -> Any:
    """Policy and refiner replicated, the env carry sharded on its env axis."""
    return state.replace(
        policy=replicate(state.policy, mesh),
        refiner=replicate(state.refiner, mesh),
        carry=shard_batch(state.carry, mesh, 0),
        update=replicate(state.update, mesh),
    )
