"""The data a run reads, baked and cached on first use: the env's `Banks` of one scene split
(world, acoustics, sounds; or imported SoundSpaces scenes) and the scenes' room labels.

Every command line (train, eval, the diagnostics) loads its banks here; bake.py is only the
command line that bakes them ahead of time."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from m2h_jax.acoustics.bake import ensure_acoustics
from m2h_jax.acoustics.dense import DenseRIRBank
from m2h_jax.banks import (
    SoundBank,
    load_acoustic_bank,
    load_cached,
    load_scene_bank,
    read_bank_meta,
)
from m2h_jax.config import Config, load_config
from m2h_jax.env.types import Banks, make_banks
from m2h_jax.paths import data_dir
from m2h_jax.sounds.build import default_bank_path, load_or_build
from m2h_jax.world.importers.soundspaces import imported_scenes, load_soundspaces
from m2h_jax.world.scene import assemble_bank, bake_scene, ensure_world

_SOUNDS: dict[tuple, Any] = {}


def shared_sound_bank(cfg: Config, progress: bool = True):
    """The sound bank as device arrays, loaded once per process for every split's Banks: at
    the paper's size (23,676 clips, 1.5 GB) a copy per split and per device_put held ~10 GB
    in a mini pretraining. Keyed by the bank file's path, size and mtime, so a rebuilt or
    replaced file is read again (and checked again, by load_or_build)."""
    s = cfg.sounds
    path = Path(s.bank) if s.bank else default_bank_path(s)
    stat = path.stat() if path.is_file() else None
    key = (s, str(path), stat and (stat.st_size, stat.st_mtime_ns))
    if stat is None or key not in _SOUNDS:
        bank, _, path, _ = load_or_build(s, show_progress=progress)
        stat = Path(path).stat()
        _SOUNDS.clear()  # one bank at a time: an old one's 1.5 GB is not kept alive
        _SOUNDS[(s, str(path), (stat.st_size, stat.st_mtime_ns))] = jax.device_put(bank)
        key = (s, str(path), (stat.st_size, stat.st_mtime_ns))
    return _SOUNDS[key]


def load_env_banks(cfg: Config, split: str, progress: bool = True) -> Banks:
    """The env's Banks for one scene split, baking world, acoustics and sounds if needed.

    With `soundspaces.root` set, the split's imported SoundSpaces scenes are used instead.
    """
    sounds = shared_sound_bank(cfg, progress)
    if cfg.soundspaces.root:  # real SoundSpaces scenes: dense RIRs behind the same interface
        ss = load_soundspaces(cfg.soundspaces.root, getattr(cfg.soundspaces, split))
        return make_banks(ss.scenes, DenseRIRBank(rir=ss.rir), sounds)
    root = data_dir()
    world = ensure_world(cfg, root, (split,), progress=progress)[split]
    acoustics = ensure_acoustics(cfg, root, (split,), progress=progress)[split]
    scenes, _ = load_cached(world, lambda p: load_scene_bank(p, with_depth=False))
    # path delays against the scene sizes
    acoustic_bank, _ = load_cached(acoustics, lambda p: load_acoustic_bank(p, scenes=scenes))
    return make_banks(scenes, acoustic_bank, sounds)


def bank_files(cfg: Config, split: str) -> list[Path]:
    """The bank files `load_env_banks(cfg, split)` reads (baked if needed)."""
    sounds = [Path(cfg.sounds.bank) if cfg.sounds.bank else default_bank_path(cfg.sounds)]
    if cfg.soundspaces.root:
        root = Path(cfg.soundspaces.root)
        names = getattr(cfg.soundspaces, split) or imported_scenes(root)
        return [*sounds, *(root / n / f for n in names for f in ("scene.npz", "rir.npz"))]
    root = data_dir()
    world = ensure_world(cfg, root, (split,), progress=False)[split]
    return [*sounds, world, ensure_acoustics(cfg, root, (split,), progress=False)[split]]


def banks_fingerprint(cfg: Config, split: str) -> str:
    """A short hash of what the banks of `split` hold (each file's recorded checksums, read
    from its record alone): results cached against it follow the banks' content, not the
    config that named them."""
    h = hashlib.sha256()
    for path in bank_files(cfg, split):
        h.update(json.dumps(read_bank_meta(path).get("checksums"), sort_keys=True).encode())
    return h.hexdigest()[:16]


def scene_room_kinds(cfg: Config, split: str) -> list[list[str]] | None:
    """Each scene's room labels (kitchen, bedroom, ...), kept in the world bank's metadata;
    None for imported SoundSpaces scenes, which carry none."""
    if cfg.soundspaces.root:
        return None
    path = ensure_world(cfg, data_dir(), (split,), progress=False)[split]
    return read_bank_meta(path)["meta"]["room_kinds"]


# The synthetic world's config: two tiny apartments with 16 x 12 views (no cache is touched).
SYNTHETIC_WORLD = (
    "world.min_footprint=[10, 12]",
    "world.max_footprint=[11, 13]",
    "world.max_rooms=5",
    "render.width=16",
    "render.height=12",
)


def synthetic_banks(rir_length: int = 48) -> Banks:
    """Env banks baked in memory, for tests and benchmarks: the two train scenes of
    SYNTHETIC_WORLD, sparse random binaural RIRs (a few taps per pose and source, distinct
    ears; a DenseRIRBank of `rir_length` samples) and 108 tonal + noise clips (3 per class and
    split), at the bank's clip power. Host arrays; deterministic."""
    cfg = load_config(None, list(SYNTHETIC_WORLD))
    scenes = assemble_bank([bake_scene(cfg, "train", i) for i in range(2)])
    s, n = scenes.node_mask.shape
    rng = np.random.default_rng(0)
    rir = np.zeros((s, n, 4, n, 2, rir_length), np.float32)
    taps = rng.integers(0, rir_length, size=(s, n, 4, n, 2, 3))
    gains = rng.uniform(-1, 1, size=taps.shape).astype(np.float32)
    np.put_along_axis(rir, taps, gains, axis=-1)
    m = 12 * 3 * 3
    label = np.repeat(np.arange(12), 9).astype(np.int32)
    split = np.tile(np.repeat(np.arange(3), 3), 12).astype(np.int32)
    t = np.arange(16000) / 16000
    clips = np.sin(2 * np.pi * rng.uniform(100, 2000, (m, 1)) * t)
    clips = clips + 0.3 * rng.standard_normal((m, 16000))
    clips = (clips * np.sqrt(1.2 / np.mean(clips**2, 1, keepdims=True))).astype(np.float32)
    sounds = SoundBank(clips=clips, label=label, split=split,
                       recording=np.arange(m, dtype=np.int32))  # fmt: skip
    return make_banks(scenes, DenseRIRBank(rir=rir), sounds)
