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


def test_the_compile_cache_keeps_programs_between_processes(tmp_path: Path, monkeypatch) -> None:
    """The command-line entry points keep compiled programs under $M2H_DATA/xla_cache: a second
    process loads the first one's program instead of writing it again. M2H_COMPILE_CACHE=0
    turns it off, and a JAX_COMPILATION_CACHE_DIR of the user's own wins."""
    import os
    import subprocess
    import sys

    from m2h_jax import paths

    code = ("import jax, jax.numpy as jnp; from m2h_jax.paths import enable_compile_cache; "
            "print(enable_compile_cache(0.0)); "
            "jax.jit(lambda x: jnp.tanh(x @ x.T).sum())(jnp.ones((8, 8))).block_until_ready()")
    root = str(Path(__file__).resolve().parents[1])
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(M2H_DATA=str(tmp_path), PYTHONPATH=root)

    def run(**extra: str) -> str:
        r = subprocess.run([sys.executable, "-c", code], env={**env, **extra}, cwd=root,
                           capture_output=True, text=True, timeout=300)  # fmt: skip
        assert r.returncode == 0, r.stderr[-2000:]
        return r.stdout.strip()

    folder = tmp_path / "xla_cache"
    assert run() == str(folder)
    entries = {p.name: p.stat().st_mtime_ns for p in folder.glob("jit_*-cache")}
    assert entries
    time.sleep(0.05)
    assert run() == str(folder)
    assert {p.name: p.stat().st_mtime_ns for p in folder.glob("jit_*-cache")} == entries
    assert run(M2H_COMPILE_CACHE="0") == "None"
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "theirs"))
    assert paths.compile_cache_dir() is None
