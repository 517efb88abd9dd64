"""Run-directory plumbing for the drivers: the run lock, checkpoints, TensorBoard (not jitted;
the atomic file writes every module shares are m2h_jax.files).

Checkpoints are orbax `CheckpointManager` steps (each written to a temporary folder and
renamed, so a run killed mid-save keeps its previous checkpoint). Restores go into the
structure of a freshly initialised state, so a resumed run continues with identical arrays.
"""

from __future__ import annotations

import contextlib
import fcntl
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jax
import numpy as np

from m2h_jax.errors import ConfigError


@contextlib.contextmanager
def run_lock(run_dir: Path, wait: bool = False) -> Iterator[None]:
    """Hold ``run_dir/.lock`` (an OS file lock, freed when the process dies) so that two
    processes never train one run. Busy: ``ConfigError`` naming the run, or with ``wait``
    block until the other process is done. In a multi-process run (m2h_jax.distributed) only
    process 0 locks: the others never touch the run directory."""
    if jax.process_index() != 0:  # several processes: the run directory is process 0's
        yield
        return
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                raise ConfigError(
                    f"{run_dir} is being trained by another process (it holds {run_dir}/.lock)"
                ) from None
            print(f"waiting for the other process training {run_dir} to finish", flush=True)
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class Checkpoints:
    """Numbered checkpoints of one pytree under `folder` (orbax).

    In a multi-process run only process 0 creates one: orbax is told that process 0 is its
    only active process, so its barriers wait for no other; the trees it saves are host
    arrays gathered from every process (m2h_jax.rl.sharding.to_host)."""

    def __init__(self, folder: Path, max_to_keep: int = 3):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.folder = Path(folder).absolute()
        self.folder.mkdir(parents=True, exist_ok=True)
        extra = {}
        if jax.process_count() > 1:
            extra["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
                primary_host=jax.process_index(), active_processes={jax.process_index()}
            )
        self.mngr = ocp.CheckpointManager(
            self.folder,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False, **extra
            ),
        )

    def latest_step(self) -> int | None:
        return self.mngr.latest_step()

    def save(self, step: int, tree: Any) -> None:
        self.mngr.save(
            int(step), args=self._ocp.args.StandardSave(jax.device_get(tree)), force=True
        )
        self.mngr.wait_until_finished()

    def restore(self, like: Any, step: int | None = None) -> Any:
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"{self.folder}: no checkpoint to restore")
        # Restored as saved (nested dicts of arrays), then matched to `like` leaf by leaf: optional
        # fields that are None in `like` (absent on disk) need no special case, and a missing or
        # reshaped leaf is a clear error.
        raw = self.mngr.restore(step, args=self._ocp.args.StandardRestore())
        paths, treedef = jax.tree_util.tree_flatten_with_path(like)
        leaves = []
        for path, want in paths:
            node = raw
            for k in path:
                name = getattr(k, "name", getattr(k, "key", getattr(k, "idx", None)))
                if isinstance(node, list | tuple):
                    node = node[int(name)]
                elif isinstance(node, dict) and (name in node or str(name) in node):
                    node = node[name] if name in node else node[str(name)]
                else:
                    raise ValueError(f"{self.folder}: checkpoint {step} lacks "
                                     f"{jax.tree_util.keystr(path)}")  # fmt: skip
            got = np.asarray(node)
            if got.shape != np.shape(want):
                raise ValueError(
                    f"{self.folder}: checkpoint {step} has {jax.tree_util.keystr(path)} of shape "
                    f"{got.shape}, expected {np.shape(want)}"
                )
            dtype = want.dtype if hasattr(want, "dtype") else np.asarray(want).dtype
            leaves.append(got.astype(dtype, copy=False))
        return jax.tree_util.tree_unflatten(treedef, leaves)

    def close(self) -> None:
        self.mngr.close()


def tensorboard(folder: Path):
    """A TensorBoard scalar writer (tensorboardX) under `folder`."""
    from tensorboardX import SummaryWriter

    return SummaryWriter(str(folder))
