"""SoundBank: 1-s monaural clips (DESIGN §4) -- schema, validation, save / load."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from flax import struct

from m2h_jax.banks.io import (
    BankError,
    FieldSpec,
    check_specs,
    load_bank,
    read_bank_meta,
    require,
    save_bank,
)
from m2h_jax.constants import CLIP_SAMPLES

SPLITS = ("train", "val", "test")
SOUND_SPECS: dict[str, FieldSpec] = {
    "clips": FieldSpec("float32", ("n", CLIP_SAMPLES)),
    "label": FieldSpec("int32", ("n",)),
    "split": FieldSpec("int32", ("n",)),
    "recording": FieldSpec("int32", ("n",)),
}


@struct.dataclass
class SoundBank:
    """1-s, 16 kHz monaural clips with class labels, split ids and source-recording ids.

    Classes (orig): speakers 0..9, music 10, background 11. `split` indexes SPLITS
    (0 train, 1 val, 2 test); unheard splits share no `recording` with each other.
    """

    clips: Any  # [n, 16000] float32, average power 1.2
    label: Any  # [n] int32
    split: Any  # [n] int32
    recording: Any  # [n] int32

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}


NUM_SOUND_CLASSES = 12  # speakers 0..9, music 10, background 11 (orig)
SOUND_POWER = 1.2  # average power of every clip (orig)


def validate_sound_arrays(
    a: Mapping[str, np.ndarray], where: str, power: float = SOUND_POWER
) -> None:
    """Shapes, dtypes, label/split ranges, finiteness, per-clip power and split disjointness.

    (The cut rule -- clip power above its recording's -- needs the recordings and is checked
    where they exist, in the sounds tests.)
    """
    dims = check_specs(a, SOUND_SPECS, where)
    require(dims["n"] >= 1, where, "clips", "must hold at least one clip")
    label, split, rec = a["label"], a["split"], a["recording"]
    require(
        bool(np.all((label >= 0) & (label < NUM_SOUND_CLASSES))),
        where,
        "label",
        f"must be in [0, {NUM_SOUND_CLASSES})",
    )
    require(bool(np.all((split >= 0) & (split < len(SPLITS)))), where, "split", "must be 0, 1 or 2")
    require(bool(np.all(rec >= 0)), where, "recording", "ids must be >= 0")
    clips = a["clips"]  # float64 sums without a float64 copy of the bank (1.5 GB -> 3 GB)
    clip_power = np.einsum("ij,ij->i", clips, clips, dtype=np.float64) / clips.shape[1]
    bad = np.flatnonzero(np.abs(clip_power - power) > 1e-3 * power)
    require(
        len(bad) == 0,
        where,
        "clips",
        f"must each have average power {power} (clip {bad[:1].tolist()} has "
        f"{clip_power[bad[:1]].tolist()})",
    )
    # Unheard splits: a source recording contributes to one split (and one class) only.
    order = np.argsort(rec, kind="stable")
    r, s, lab = rec[order], split[order], label[order]
    same = r[1:] == r[:-1]
    require(
        not bool(np.any(same & (s[1:] != s[:-1]))),
        where,
        "split",
        "a recording contributes clips to two splits",
    )
    require(
        not bool(np.any(same & (lab[1:] != lab[:-1]))),
        where,
        "label",
        "a recording is labelled with two classes",
    )


def sound_bank_from_arrays(a: Mapping[str, np.ndarray]) -> SoundBank:
    return SoundBank(**{f.name: a[f.name] for f in dataclasses.fields(SoundBank)})


def save_sound_bank(
    path: str | Path,
    bank: SoundBank | Mapping[str, np.ndarray],
    config_hash: str,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    arrays = bank.arrays() if isinstance(bank, SoundBank) else dict(bank)
    power = bank_power(meta or {}, str(path))
    validate_sound_arrays(arrays, str(path), power)
    return save_bank(path, "sound_bank", arrays, config_hash, meta)


def bank_power(meta: Any, where: str) -> float:
    """The clips' average power a bank's metadata records (`meta.power`, default 1.2)."""
    v = meta.get("power", SOUND_POWER) if isinstance(meta, Mapping) else SOUND_POWER
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
        raise BankError(f"{where}: meta.power is {v!r}, expected a positive number")
    return float(v)


def load_sound_bank(path: str | Path, expected_hash: str | None = None) -> tuple[SoundBank, dict]:
    """Load a SoundBank file; returns (bank, record); record['meta'] names classes/recordings."""
    power = bank_power(read_bank_meta(path).get("meta", {}), str(path))
    arrays, record = load_bank(
        path,
        "sound_bank",
        SOUND_SPECS,
        expected_hash,
        validate=lambda a, where: validate_sound_arrays(a, where, power),
    )
    return sound_bank_from_arrays(arrays), record
