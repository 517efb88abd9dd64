"""Preview a SoundBank: a few WAVs per class, one PNG of spectrograms, measured stats."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from m2h_jax.constants import NUM_CLASSES, SAMPLE_RATE
from m2h_jax.report.sound_bank import PreviewRow, save_clip_sheet
from m2h_jax.sounds.measure import pitch_stats, spectral_stats


def _pick(label: np.ndarray, rec: np.ndarray, cls: int, k: int) -> list[int]:
    """Up to k clips of class `cls`, each from a different recording (spread over the bank)."""
    idx = np.flatnonzero(label == cls)
    _, first = np.unique(rec[idx], return_index=True)
    firsts = idx[np.sort(first)]
    if len(firsts) == 0:
        return []
    spread = np.linspace(0, len(firsts) - 1, min(k, len(firsts))).astype(int)
    return [int(i) for i in firsts[spread]]


def _group(desc: str, cls: int) -> str:
    """Sub-kind of a recording: the instrument (music) or background kind, else the class."""
    if cls >= 10:
        return desc.split(" ")[0].split(":")[0]
    return desc.split(":")[0]


def class_stats(clips: np.ndarray, sr: int) -> dict[str, float]:
    rows = [spectral_stats(c, sr) | pitch_stats(c, sr) for c in clips]
    keys = sorted({k for r in rows for k in r})
    return {k: round(float(np.nanmean([r.get(k, np.nan) for r in rows])), 3) for k in keys}


def write_preview(
    bank: Any, meta: dict, out: str | Path, per_class: int = 3, stats_clips: int = 24
) -> dict:
    """`per_class` clips of every class from distinct recordings as WAVs and one sheet of
    spectrograms (report.sound_bank), and the measured stats of up to `stats_clips` clips per
    class (and per instrument / background kind) in stats.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    clips = np.asarray(bank.clips)
    label, rec = np.asarray(bank.label), np.asarray(bank.recording)
    sr = int(meta.get("sample_rate", SAMPLE_RATE))
    names = meta.get("classes", [str(i) for i in range(NUM_CLASSES)])
    descs = meta.get("recordings", [])
    present = [c for c in range(len(names)) if np.any(label == c)]
    rows: list[PreviewRow] = []
    stats: dict[str, Any] = {"classes": {}, "groups": {}}
    for c in present:
        picks = _pick(label, rec, c, per_class)
        tags = [_group(descs[rec[i]] if rec[i] < len(descs) else "", c) for i in picks]
        rows.append(PreviewRow(c, names[c], [clips[i] for i in picks],
                               [t.replace("/", "_").replace(" ", "_")[:40] for t in tags]))
        many = _pick(label, rec, c, stats_clips)
        stats["classes"][f"{c}:{names[c]}"] = class_stats(clips[many], sr) | {
            "clips": int(np.sum(label == c)),
            "recordings": len(np.unique(rec[label == c])),
        }
        if c >= 10 and descs:  # per instrument / per background kind
            groups: dict[str, list[int]] = {}
            for i in np.flatnonzero(label == c):
                groups.setdefault(_group(descs[rec[i]], c), []).append(int(i))
            for g, ii in sorted(groups.items()):
                stats["groups"][f"{c}:{g}"] = class_stats(clips[ii[:8]], sr)
    save_clip_sheet(out, rows, sr, per_class)
    (out / "stats.json").write_text(json.dumps(stats, indent=1))
    return stats
