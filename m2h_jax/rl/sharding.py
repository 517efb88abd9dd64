"""Data parallelism over a 1-D device mesh ('data'): the env batch axis is sharded, parameters,
banks and frozen separators are replicated.

With jit over sharded inputs, every loss in m2h_jax.rl is a mean over the *global* batch, so the
SPMD partitioner inserts the cross-device reductions itself: gradients are averaged over the
mesh and the update equals the one-device update for the same global batch (up to float
summation order).

Several processes (hosts; m2h_jax.distributed starts them on jax.distributed): the mesh spans
every process's devices, ordered by process, so process p holds the p-th contiguous block of
the env batch. Global arrays are built the multi-process way, each process handing over only
the part its own devices hold (`jax.make_array_from_process_local_data`); inside the jitted
chunk each device then steps its block of envs with its slice of the global key split, so a
run equals the one-process run on as many devices. `to_host` gathers a global pytree back
into full host arrays on every process (for checkpoints). With one process every function
here is what it was before several processes existed (`jax.device_put`, `jax.device_get`).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "data"


def make_mesh(n_devices: int | None = None) -> Mesh:
    """A 1-D mesh of `n_devices` (default all). With several processes each gives
    n_devices / process_count of its local devices, in process order."""
    devices = jax.devices()
    n = n_devices or len(devices)
    if n > len(devices):
        raise ValueError(f"--devices {n}: only {len(devices)} devices available")
    procs = jax.process_count()
    if procs == 1:
        return Mesh(np.array(devices[:n]), (AXIS,))
    if n % procs:
        raise ValueError(f"--devices {n}: not divisible by the {procs} processes")
    per = n // procs
    by_proc = sorted(devices, key=lambda d: (d.process_index, d.id))
    chosen = [d for p in range(procs) for d in [x for x in by_proc if x.process_index == p][:per]]
    return Mesh(np.array(chosen), (AXIS,))


def batch_spec(ndim: int, axis: int) -> P:
    return P(*([None] * axis + [AXIS])) if ndim > axis else P()


def multiprocess(mesh: Mesh) -> bool:
    """Whether `mesh` spans devices of other processes (global arrays needed)."""
    return len({d.process_index for d in mesh.devices.flat}) > 1


def host_value(x: Any) -> np.ndarray:
    """The full value of `x` on this host: a NumPy array, a local jax.Array or a fully
    replicated global one (a sharded global array needs `to_host`)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        if not x.is_fully_replicated:
            raise ValueError("host_value: a sharded global array; gather it with to_host")
        return np.asarray(x.addressable_data(0))
    return np.asarray(x)


def local_block(mesh: Mesh, n: int) -> slice:
    """The rows [start, stop) of a batch of `n` (sharded over `mesh`) that this process's
    devices hold: a contiguous block, since the mesh is ordered by process."""
    mine = [i for i, d in enumerate(mesh.devices.flat) if d.process_index == jax.process_index()]
    per = n // mesh.size
    return slice(mine[0] * per, (mine[-1] + 1) * per)


def global_batch(local: Any, mesh: Mesh, axis: int, global_n: int) -> Any:
    """Global arrays of a pytree whose leaves hold this process's block of the env axis
    (`axis`, `global_n` envs in all); leaves without that axis are replicated values."""

    def one(x):
        x = np.asarray(x)
        if x.ndim <= axis:
            return jax.make_array_from_process_local_data(NamedSharding(mesh, P()), x)
        shape = x.shape[:axis] + (global_n,) + x.shape[axis + 1 :]
        sharding = NamedSharding(mesh, batch_spec(x.ndim, axis))
        return jax.make_array_from_process_local_data(sharding, x, shape)

    return jax.tree.map(one, local)


def shard_batch(tree: Any, mesh: Mesh, axis: int = 0) -> Any:
    """Place a pytree with its env axis at `axis` sharded over the mesh (scalars replicated).
    Several processes: every process holds the full value and hands over its block."""
    if not multiprocess(mesh):
        return jax.tree.map(
            lambda x: jax.device_put(x, NamedSharding(mesh, batch_spec(np.ndim(x), axis))), tree
        )

    def one(x):
        x = host_value(x)
        if x.ndim <= axis:
            return global_batch(x, mesh, axis, 0)
        block = local_block(mesh, x.shape[axis])
        return global_batch(x[(slice(None),) * axis + (block,)], mesh, axis, x.shape[axis])

    return jax.tree.map(one, tree)


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Every leaf replicated over the mesh (several processes: each hands over its full copy,
    which must be the same everywhere: the same banks, the same restored state)."""
    if not multiprocess(mesh):
        return jax.tree.map(lambda x: jax.device_put(x, NamedSharding(mesh, P())), tree)
    rep = NamedSharding(mesh, P())
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(rep, host_value(x)),
                        tree)  # fmt: skip


def to_host(tree: Any) -> Any:
    """The pytree as full host (NumPy) arrays on every process: `jax.device_get` with one
    process; with several, the sharded leaves are all-gathered (a collective: every process
    must call it) and replicated ones read locally."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    leaves, treedef = jax.tree.flatten(tree)
    sharded = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array)
               and not x.is_fully_addressable and not x.is_fully_replicated]  # fmt: skip
    if sharded:
        gathered = jax.jit(
            lambda xs: xs, out_shardings=[leaves[i].sharding.update(spec=P()) for i in sharded]
        )([leaves[i] for i in sharded])  # fmt: skip
        for i, x in zip(sharded, gathered):
            leaves[i] = x
    return jax.tree.unflatten(treedef, [host_value(x) for x in leaves])


@functools.lru_cache(maxsize=16)  # one function per mesh: the jitted chunks memoize on it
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
