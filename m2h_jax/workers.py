"""The bakes' process pools: spawned, never forked (the parent may run JAX's threads), and
quiet on Ctrl-C."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def spawn_pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """A pool of `workers` spawned processes. Ctrl-C reaches every process of the terminal's
    group: the workers ignore it (no traceback from each), the parent alone raises
    KeyboardInterrupt, and then the workers are stopped at once rather than waited for
    (they write nothing themselves: their results go back to the parent)."""
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                               initializer=_ignore_sigint)  # fmt: skip
    try:
        yield pool
    except BaseException:
        procs = list((pool._processes or {}).values())  # the pool has no public handle
        for p in procs:
            p.terminate()
        for p in procs:
            p.join()
        pool.shutdown(wait=True, cancel_futures=True)  # the workers are gone: at once
        raise
    pool.shutdown(wait=True)
