"""Where baked data lives: `$M2H_DATA`, else ~/.cache/m2h_jax."""

from __future__ import annotations

import os
from pathlib import Path


def data_dir() -> Path:
    """Root folder for cached banks (not created here)."""
    return Path(os.environ.get("M2H_DATA", "~/.cache/m2h_jax")).expanduser()
