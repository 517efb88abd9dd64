"""Several processes (hosts) training one run, on jax.distributed: starting them, and the rules
that keep them in step.

    python -m m2h_jax.train ... --coordinator HOST:PORT --num-processes N --process-id I

on every host (or `--distributed`, where `jax.distributed.initialize()` reads the cluster
itself, e.g. under SLURM). The device mesh (m2h_jax.rl.sharding) then spans all processes;
every process runs the same driver code and the same jitted chunks, each stepping its share
of the envs. CPU hosts exchange through gloo (`jax_cpu_collectives_implementation`). Every process
compiles every program itself (`jax_share_binary_between_hosts` deadlocks on CPU in jax
0.10.2: the processes' cache keys differ).

The run directory belongs to process 0 ("the primary"): only it takes the run's lock, writes
config.yaml / run.json, checkpoints (orbax, with process 0 as its only active process),
TensorBoard scalars, history.json, samples and tables, and reads checkpoints back; what it
reads is broadcast to the others (`on_primary`). The other hosts need the same banks (the same
bake, or a shared `$M2H_DATA`), not the run directory. A refusal (a user error, M2HError) on
any process stops every process with the same one-line message (`agree`), instead of leaving
the others waiting in a collective.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import jax
import numpy as np

from m2h_jax.errors import ConfigError, M2HError, one_line

T = TypeVar("T")
_MSG_BYTES = 2048  # the longest error message shared between processes


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> None:  # fmt: skip
    """`jax.distributed.initialize` before any other JAX call: explicit (`coordinator`
    "HOST:PORT", `num_processes`, `process_id`) or, all three None, the cluster's own
    auto-detection. CPU collectives go through gloo. A bad address or an unreachable
    coordinator is a ConfigError naming the flag."""
    if coordinator is not None:
        host, _, port = coordinator.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"--coordinator: expected HOST:PORT, got {coordinator!r}")
    if num_processes is not None and num_processes < 1:
        raise ConfigError(f"--num-processes: must be >= 1, got {num_processes}")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise ConfigError(f"--process-id: {process_id} is not in [0, {num_processes})")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(coordinator, num_processes, process_id)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"--coordinator: jax.distributed could not start ({one_line(e)})") from e


def process_count() -> int:
    return jax.process_count()


def is_primary() -> bool:
    """Process 0, the one that owns the run directory (always true with one process)."""
    return jax.process_index() == 0


def _encode(msg: str) -> np.ndarray:
    raw = msg.encode()[:_MSG_BYTES]
    return np.frombuffer(raw.ljust(_MSG_BYTES, b"\0"), np.uint8)


def agree(error: BaseException | None) -> None:
    """A collective: every process says whether it failed (`error`, an M2HError or None);
    if any did, every process raises M2HError with the first failing process's message
    (its own error on that process). With one process: re-raise `error` if given."""
    if jax.process_count() == 1:
        if error is not None:
            raise error
        return
    from jax.experimental import multihost_utils

    mine = _encode(one_line(error) if error is not None else "")
    every = np.asarray(multihost_utils.process_allgather(mine))  # [processes, bytes]
    for p, row in enumerate(every):
        msg = bytes(row).rstrip(b"\0").decode(errors="replace")
        if msg:
            if error is not None:
                raise error
            raise M2HError(f"process {p}: {msg}")


def broadcast(tree: T) -> T:
    """Process 0's value of a pytree of arrays on every process (same shapes everywhere;
    the others' values are ignored; no leaf sharded across processes). Identity with one
    process."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    from m2h_jax.rl.sharding import host_value

    host = jax.tree.map(host_value, tree)  # local reads only: no collective inside
    if not is_primary():
        host = jax.tree.map(lambda x: np.zeros(np.shape(x), np.asarray(x).dtype), host)
    return multihost_utils.broadcast_one_to_all(host)


def on_primary(fn: Callable[[], T], like: Any = None) -> T:
    """`fn()` on process 0 only (it reads or writes the run directory), its result (a pytree
    of arrays shaped as `like`, or as what `like()` returns when `like` is callable: built
    on the other processes only) broadcast to every process; an M2HError it raises is
    raised on every process. With one process: just `fn()`."""
    if jax.process_count() == 1:
        return fn()
    out, err = None, None
    if not is_primary():
        out = like() if callable(like) else like
    else:
        try:
            out = fn()
        except M2HError as e:
            err = e
    agree(err)
    return broadcast(out)


def on_primary_flag(fn: Callable[[], Any]) -> bool:
    """`on_primary` for a yes/no answer."""
    return bool(on_primary(lambda: np.bool_(bool(fn())), like=np.bool_(False)))
