"""Atomic file writes: each is rendered first, then written to a temporary file in the same
folder and moved into place (errors.replacing: a reader or a killed writer never sees a torn
file, and a full disk is an error naming the file). NumPy only, so every part of the package,
the JAX-free reports included, writes its files the same way."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from m2h_jax.errors import replacing


def atomic_write_text(path: Path, text: str) -> Path:
    with replacing(path, "writing a run record") as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_json(path: Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_plain) + "\n")


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic | np.ndarray) or hasattr(x, "__array__"):
        return np.asarray(x).tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def atomic_write_wav(path: Path, x: np.ndarray, rate: int, subtype: str = "PCM_16") -> Path:
    """A WAV (`x` [frames] or [frames, channels]) rendered in memory, then written through a
    temporary file: a full disk is then an OSError naming it (libsndfile says "System
    error" alone). report.media.write_wav, the package's WAV writer, writes through it."""
    import soundfile as sf

    buf = io.BytesIO()
    sf.write(buf, x, rate, subtype=subtype, format="WAV")
    with replacing(path, "writing a WAV") as tmp:
        tmp.write_bytes(buf.getvalue())
    return Path(path)


def atomic_save_figure(fig: Any, path: Path, **kw: Any) -> Path:
    """`fig.savefig` (PNG) through a temporary file: never a torn figure."""
    with replacing(path, "writing a figure") as tmp:
        fig.savefig(tmp, format="png", **kw)
    return Path(path)


def file_sha256(path: Path) -> str:
    """The hex SHA-256 of a file's bytes, read 1 MB at a time."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
