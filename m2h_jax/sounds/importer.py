"""Import a user's class-per-folder audio collection into a SoundBank.

Layout: DIR/<class>/<file>.wav (also .flac/.ogg/.aiff: whatever libsndfile reads). Classes
are the sub-folders in sorted order; a folder named with a leading integer ("3", "10_music")
takes that number as its label, so a collection can follow the orig ids (speakers 0-9, music
10, background 11). Each file is one source recording: resampled to 16 kHz, downmixed, cut by
the power rule, normalized, and split 16:1:2 by file. Unreadable, empty, silent or too-short
files are reported by name and skipped.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from m2h_jax.config import config_hash
from m2h_jax.config.sounds import SoundsConfig
from m2h_jax.constants import NUM_CLASSES
from m2h_jax.errors import M2HError
from m2h_jax.sounds.build import SYNTH_VERSION, BuiltBank
from m2h_jax.sounds.clips import assign_splits, cut_recording, resample, to_mono

AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".aif", ".aiff", ".au")


class CollectionError(M2HError, ValueError):
    """The collection as a whole cannot be imported (no classes, too many, ...)."""


@dataclass
class ImportReport:
    used: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (file, reason)
    dropped: list[tuple[str, str]] = field(default_factory=list)  # (class folder, reason)

    def lines(self) -> list[str]:
        return [f"skipped {f}: {why}" for f, why in self.skipped] + [
            f"dropped class {c}: {why}" for c, why in self.dropped
        ]


def class_folders(root: Path) -> list[tuple[int, str, Path]]:
    """(label, name, folder) per class folder, labels from leading integers or sorted order."""
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise CollectionError(f"{root}: no class folders (expected DIR/<class>/<file>.wav)")
    if len(folders) > NUM_CLASSES:
        raise CollectionError(f"{root}: {len(folders)} class folders, at most {NUM_CLASSES}")
    nums = [re.match(r"^(\d+)", p.name) for p in folders]
    if all(nums):
        labels = [int(m.group(1)) for m in nums if m]
        if len(set(labels)) != len(labels) or max(labels) >= NUM_CLASSES:
            raise CollectionError(
                f"{root}: numbered class folders must have distinct numbers in 0..{NUM_CLASSES - 1}"
            )
    else:
        labels = list(range(len(folders)))
    return sorted(zip(labels, [p.name for p in folders], folders, strict=True))


def wav_truncation(path: Path) -> str | None:
    """Why a RIFF/WAVE file is cut short (its data chunk declares more bytes than the file
    holds), or None. libsndfile reads such a file without a word, up to where it ends."""
    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            return None
        size = path.stat().st_size
        while True:
            chunk = f.read(8)
            if len(chunk) < 8:
                return None
            n = int.from_bytes(chunk[4:], "little")
            if chunk[:4] == b"data":
                have = size - f.tell()
                if n > have:
                    return f"truncated (its header declares {n} data bytes, the file holds {have})"
                return None
            f.seek(n + (n & 1), 1)


def read_audio(path: Path, sr: int) -> np.ndarray:
    """Mono float64 at `sr`; raises ValueError with a short reason."""
    import soundfile

    if path.suffix.lower() == ".wav" and (why := wav_truncation(path)):
        raise ValueError(why)
    try:
        x, native = soundfile.read(str(path), dtype="float64", always_2d=True)
    except Exception as e:  # libsndfile reports many formats of damage; all mean "skip"
        raise ValueError(f"unreadable ({e.__class__.__name__}: {str(e)[:80]})") from None
    if x.size == 0:
        raise ValueError("empty (no samples)")
    if not np.all(np.isfinite(x)):
        raise ValueError("holds non-finite samples")
    return resample(to_mono(x), int(native), sr)


def import_hash(root: Path, cfg: SoundsConfig) -> str:
    """Config hash + the collection's file list, sizes and mtimes (cache key)."""

    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            st = p.stat()
            h.update(f"{p.relative_to(root)}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return config_hash(cfg, extra=f"import|{SYNTH_VERSION}|{h.hexdigest()}")


def import_folder(root: str | Path, cfg: SoundsConfig) -> tuple[BuiltBank, ImportReport]:
    root = Path(root)
    if not root.is_dir():
        raise CollectionError(f"{root}: not a folder")
    report = ImportReport()
    sr = cfg.sample_rate
    clips, label, split, recording, start, descs = [], [], [], [], [], []
    names: dict[int, str] = {}
    for lab, name, folder in class_folders(root):
        cuts = []
        files = sorted(p for p in folder.rglob("*") if p.is_file())
        for f in files:
            rel = str(f.relative_to(root))
            if f.suffix.lower() not in AUDIO_SUFFIXES:
                report.skipped.append((rel, f"not an audio file ({f.suffix or 'no suffix'})"))
                continue
            try:
                x = read_audio(f, sr)
            except ValueError as e:
                report.skipped.append((rel, str(e)))
                continue
            if len(x) < sr:  # samples, not rounded seconds: 15999 is not "1.00 s"
                report.skipped.append((rel, f"too short ({len(x)} samples at {sr} Hz, a clip "
                                            f"needs {sr})"))  # fmt: skip
                continue
            c, s = cut_recording(x, sr, cfg.max_clips_per_file, cfg.window_hop_s, cfg.power)
            if len(c) == 0:
                report.skipped.append((rel, "silent or no 1-s window above its average power"))
                continue
            report.used.append(rel)
            cuts.append((rel, c, s))
        if not cuts:  # named, and absent from meta.classes: the bank holds none of it
            report.dropped.append((name, f"none of its {len(files)} files is usable"))
            continue
        names[lab] = name
        rng = np.random.default_rng([cfg.seed, lab, 0, 3])
        splits = assign_splits(np.asarray([len(c) for _, c, _ in cuts]), cfg.split_ratio, rng)
        for (rel, c, s), sp in zip(cuts, splits, strict=True):
            rec_id = len(descs)
            descs.append(rel)
            clips.append(c)
            label.append(np.full(len(c), lab, np.int32))
            split.append(np.full(len(c), sp, np.int32))
            recording.append(np.full(len(c), rec_id, np.int32))
            start.append(s)
    if not clips:
        raise CollectionError(f"{root}: no usable audio files ({len(report.skipped)} skipped)")
    meta = {
        "source": f"imported:{root.resolve()}",
        "synth_version": SYNTH_VERSION,
        "classes": [names.get(i, "") for i in range(NUM_CLASSES)],
        "recordings": descs,
        "sample_rate": sr,
        "power": cfg.power,
        "skipped": [f"{f}: {why}" for f, why in report.skipped],
        "dropped_classes": [f"{c}: {why}" for c, why in report.dropped],
    }
    bank = BuiltBank(
        np.concatenate(clips).astype(np.float32),
        np.concatenate(label),
        np.concatenate(split),
        np.concatenate(recording),
        np.concatenate(start),
        np.concatenate(recording).astype(np.int64),
        meta,
    )
    return bank, report
