"""Where baked data lives: `$M2H_DATA`, else ~/.cache/m2h_jax."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def data_dir() -> Path:
    """Root folder for cached banks (not created here)."""
    return Path(os.environ.get("M2H_DATA", "~/.cache/m2h_jax")).expanduser()


def compile_cache_dir() -> Path | None:
    """Where XLA's compiled programs are kept between processes: `<data dir>/xla_cache`;
    None when `M2H_COMPILE_CACHE=0` or `JAX_COMPILATION_CACHE_DIR` already names one (JAX then
    uses that)."""
    if os.environ.get("M2H_COMPILE_CACHE", "1") == "0" or os.environ.get(
        "JAX_COMPILATION_CACHE_DIR"
    ):
        return None
    return data_dir() / "xla_cache"


def enable_compile_cache(min_compile_secs: float = 5.0) -> Path | None:
    """Turn on JAX's persistent compilation cache for the programs that take at least
    `min_compile_secs` to compile (a training chunk takes a minute or more on a 2-core CPU;
    every resumed run and every evaluation compiles them again). Call before the first jit."""
    folder = compile_cache_dir()
    if folder is None:
        return None
    try:  # a read-only $M2H_DATA still serves its banks; the programs are compiled afresh
        folder.mkdir(parents=True, exist_ok=True)
        writable = os.access(folder, os.W_OK)
    except OSError:
        writable = False
    if not writable:
        print(f"note: {folder} cannot be written; compiled programs are not cached",
              file=sys.stderr)  # fmt: skip
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_secs)
    return folder
