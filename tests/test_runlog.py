"""Run-directory plumbing: the per-run lock that keeps two processes off one run."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from m2h_jax.errors import ConfigError
from m2h_jax.runlog import run_lock


def test_run_lock_refuses_a_second_trainer_by_name(tmp_path: Path) -> None:
    run = tmp_path / "near-cpu-x"
    with run_lock(run):
        with pytest.raises(ConfigError, match="near-cpu-x is being trained by another process"):
            with run_lock(run):
                pass
    with run_lock(run):  # freed on exit
        pass


def test_run_lock_wait_blocks_until_the_holder_is_done(tmp_path: Path) -> None:
    run, order = tmp_path / "near-cpu-y", []
    held = threading.Event()

    def holder() -> None:
        with run_lock(run):
            held.set()
            time.sleep(0.3)
            order.append("holder done")

    t = threading.Thread(target=holder)
    t.start()
    held.wait()
    with run_lock(run, wait=True):
        order.append("waiter in")
    t.join()
    assert order == ["holder done", "waiter in"]
