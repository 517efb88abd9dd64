"""Build (or load from cache) the default synthesized SoundBank.

Each class needs `clips_per_class` clips; recordings give at most `clips_per_recording`
each. Recordings 0..R-1 of every class are made in parallel (each from its own seeded
generator, so the result does not depend on the number of workers or their order); if some
gave fewer clips, further recordings are made. Recordings are then taken in index order until
the class is full, and whole recordings are assigned to train/val/test (16:1:2).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from m2h_jax.banks import (
    BankError,
    cache_state,
    check_writable,
    load_cached,
    load_sound_bank,
    save_sound_bank,
)
from m2h_jax.config import config_hash
from m2h_jax.config.catalog import class_names
from m2h_jax.config.sounds import SoundsConfig
from m2h_jax.constants import NUM_CLASSES
from m2h_jax.paths import data_dir
from m2h_jax.sounds.clips import assign_splits
from m2h_jax.sounds.synth import Cut, cut_job, recording_rng
from m2h_jax.workers import spawn_pool

# Bump when synthesis or cutting changes, so cached banks of older code are not reused.
SYNTH_VERSION = "sounds-v1"

Progress = Callable[[int], None]


@dataclass
class BuiltBank:
    """Bank arrays plus what tests and the preview need (offsets, recording descriptions)."""

    clips: np.ndarray  # [n, 16000] float32
    label: np.ndarray  # [n] int32
    split: np.ndarray  # [n] int32
    recording: np.ndarray  # [n] int32
    start: np.ndarray  # [n] int64 offset of each clip in its recording
    source_index: np.ndarray  # [n] int64 recording index within its class (synth job index)
    meta: dict[str, Any] = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "clips": self.clips,
            "label": self.label,
            "split": self.split,
            "recording": self.recording,
        }


def bank_hash(cfg: SoundsConfig) -> str:

    return config_hash(cfg, extra=SYNTH_VERSION)


def default_bank_path(cfg: SoundsConfig) -> Path:

    return data_dir() / "sounds" / bank_hash(cfg) / "sound_bank.npz"


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def _run_jobs(
    cfg: SoundsConfig, jobs: list[tuple[int, int]], workers: int, progress: Progress | None
) -> dict[tuple[int, int], Cut]:
    out: dict[tuple[int, int], Cut] = {}
    if workers <= 1 or len(jobs) < 8:
        for label, index in jobs:
            out[(label, index)] = cut_job(cfg, label, index)
            if progress:
                progress(1)
        return out

    # spawn, not fork: the parent may have JAX (multithreaded) loaded.
    chunk = max(1, min(16, len(jobs) // (8 * workers)))
    with spawn_pool(workers) as pool:
        cfgs = [cfg] * len(jobs)
        labels = [j[0] for j in jobs]
        indices = [j[1] for j in jobs]
        for cut in pool.map(cut_job, cfgs, labels, indices, chunksize=chunk):
            out[(cut.label, cut.index)] = cut
            if progress:
                progress(1)
    return out


def planned_recordings(cfg: SoundsConfig) -> int:
    """Recordings per class made in the first round (10% spare for short ones)."""
    need = math.ceil(cfg.clips_per_class / cfg.clips_per_recording)
    return need + max(1, need // 10)


def build_sound_bank(
    cfg: SoundsConfig,
    workers: int = 1,
    progress: Progress | None = None,
    classes: Iterable[int] = range(NUM_CLASSES),
) -> BuiltBank:
    """Synthesize the bank for `cfg` (deterministic: same cfg -> identical arrays)."""
    classes = list(classes)
    made: dict[tuple[int, int], Cut] = {}
    next_index = dict.fromkeys(classes, 0)
    pending = {c: cfg.clips_per_class for c in classes}
    rounds = 0
    while pending:
        jobs = []
        for c, missing in pending.items():
            count = (
                planned_recordings(cfg)
                if rounds == 0
                else math.ceil(1.5 * missing / cfg.clips_per_recording) + 1
            )
            jobs += [(c, next_index[c] + i) for i in range(count)]
            next_index[c] += count
        made.update(_run_jobs(cfg, jobs, workers, progress))
        rounds += 1
        pending = {}
        for c in classes:
            have = sum(len(made[(c, i)].clips) for i in range(next_index[c]))
            if have < cfg.clips_per_class:
                if rounds >= 20:
                    raise RuntimeError(f"class {c}: recordings keep yielding too few clips")
                pending[c] = cfg.clips_per_class - have
    return _assemble(cfg, classes, made, next_index)


def _assemble(
    cfg: SoundsConfig,
    classes: list[int],
    made: dict[tuple[int, int], Cut],
    next_index: dict[int, int],
) -> BuiltBank:
    clips, label, split, recording, start, descs = [], [], [], [], [], []
    source_index = []
    for c in classes:
        used: list[Cut] = []
        total = 0
        for i in range(next_index[c]):  # index order: independent of job completion order
            cut = made[(c, i)]
            if len(cut.clips) == 0:
                continue
            take = min(len(cut.clips), cfg.clips_per_class - total)
            used.append(Cut(c, i, cut.clips[:take], cut.starts[:take], cut.desc, cut.samples))
            total += take
            if total == cfg.clips_per_class:
                break
        counts = np.asarray([len(u.clips) for u in used])
        splits = assign_splits(counts, cfg.split_ratio, recording_rng(cfg.seed, c, 0, stream=2))
        for u, s in zip(used, splits, strict=True):
            rec_id = len(descs)
            descs.append(u.desc)
            clips.append(u.clips)
            k = len(u.clips)
            label.append(np.full(k, c, np.int32))
            split.append(np.full(k, s, np.int32))
            recording.append(np.full(k, rec_id, np.int32))
            start.append(u.starts)
            source_index.append(np.full(k, u.index, np.int64))
    meta = {
        "source": "synthesized",
        "synth_version": SYNTH_VERSION,
        "classes": class_names(),
        "recordings": descs,
        "sample_rate": cfg.sample_rate,
        "power": cfg.power,
    }
    return BuiltBank(
        np.concatenate(clips).astype(np.float32, copy=False),
        np.concatenate(label),
        np.concatenate(split),
        np.concatenate(recording),
        np.concatenate(start),
        np.concatenate(source_index),
        meta,
    )


def load_chosen_bank(path: Path) -> tuple[Any, dict, Path]:
    """The bank file `sounds.bank` names, refused (BankError) unless every class has clips in
    every split: the env draws a clip of any class in the train, val or test split."""
    if not path.is_file():
        raise BankError(f"sounds.bank: {path} is not a file (write one with python -m "
                        "m2h_jax.bake sounds --from DIR --out FILE)")  # fmt: skip
    bank, record = load_sound_bank(path)
    label, split = np.asarray(bank.label), np.asarray(bank.split)
    names = record.get("meta", {}).get("classes") or [""] * NUM_CLASSES
    for s, split_name in enumerate(("train", "val", "test")):
        have = set(np.unique(label[split == s]).tolist())
        gaps = [c for c in range(NUM_CLASSES) if c not in have]
        if gaps:
            shown = ", ".join(f"{c} {names[c]!r}" if c < len(names) else str(c) for c in gaps)
            raise BankError(
                f"sounds.bank: {path} has no {split_name} clips of class(es) "
                f"{shown}; the env draws all {NUM_CLASSES} classes in every split"
            )
    return bank, record, path


def load_or_build(
    cfg: SoundsConfig,
    path: str | Path | None = None,
    workers: int | None = None,
    rebuild: bool = False,
    show_progress: bool = False,
) -> tuple[Any, dict, Path, bool]:
    """Return (SoundBank, record, path, built) using the cache file when it is valid."""

    if cfg.bank and path is None:  # an imported bank (sounds.bank): used as it is
        return (*load_chosen_bank(Path(cfg.bank)), False)
    path = Path(path) if path is not None else default_bank_path(cfg)
    expected = bank_hash(cfg)
    if not rebuild and cache_state(path, "sound_bank", expected) == "fresh":
        bank, record = load_cached(path, lambda p: load_sound_bank(p, expected))
        return bank, record, path, False
    check_writable(path.parent, "the sound bank")  # before the synthesis, not after
    bar = None
    progress = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=NUM_CLASSES * planned_recordings(cfg), unit="rec", desc="sounds")

        def progress(k: int) -> None:
            if bar.n + k > bar.total:
                bar.total = bar.n + k
            bar.update(k)

    t0 = time.perf_counter()
    built = build_sound_bank(cfg, workers or default_workers(), progress)
    if bar is not None:
        bar.close()
    meta = dict(built.meta, build_seconds=round(time.perf_counter() - t0, 2))
    save_sound_bank(path, built.arrays(), expected, meta)
    bank, record = load_sound_bank(path, expected)
    return bank, record, path, True
