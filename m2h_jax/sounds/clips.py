"""Turning recordings into bank clips: resample, downmix, cut (power rule), normalize, split.

Paper (supp., Monaural Audio Preprocessing): 1-s clips at 16 kHz whose average power is
higher than that of the full recording they are cut from, normalized to average power 1.2.
"""

from __future__ import annotations

from math import gcd

import numpy as np

CLIP_SECONDS = 1.0


def to_mono(x: np.ndarray) -> np.ndarray:
    """[n] or [n, channels] -> [n] float64 (channel mean)."""
    x = np.asarray(x, dtype=np.float64)
    return x.mean(axis=1) if x.ndim == 2 else x


def resample(x: np.ndarray, sr_in: int, sr_out: int) -> np.ndarray:
    """Band-limited polyphase resampling (scipy), exact rational ratio."""
    if sr_in == sr_out:
        return np.asarray(x, dtype=np.float64)
    from scipy.signal import resample_poly

    g = gcd(int(sr_in), int(sr_out))
    return resample_poly(np.asarray(x, dtype=np.float64), sr_out // g, sr_in // g)


def add_room_tone(x: np.ndarray, rng: np.random.Generator, db: float = -60.0) -> np.ndarray:
    """Add a faint low-passed noise floor `db` below the signal RMS: real recordings are never
    digitally silent between words or notes."""
    noise = rng.standard_normal(len(x))
    noise = np.convolve(noise, np.ones(4) / 2.0, mode="same")  # gentle high-frequency roll-off
    rms = np.sqrt(power(x)) if len(x) else 0.0
    return x + noise * rms * 10 ** (db / 20)


def power(x: np.ndarray) -> float:
    return float(np.mean(np.square(x, dtype=np.float64)))


def qualifying_windows(x: np.ndarray, clip: int, hop: int) -> np.ndarray:
    """Start offsets of the `clip`-long windows (every `hop`) whose power exceeds the
    recording's average power (strictly)."""
    if len(x) < clip:
        return np.zeros(0, np.int64)
    sq = np.square(x, dtype=np.float64)
    csum = np.concatenate([[0.0], np.cumsum(sq)])
    starts = np.arange(0, len(x) - clip + 1, hop, dtype=np.int64)
    win_power = (csum[starts + clip] - csum[starts]) / clip
    # Relative margin: clips whose power equals the mean up to rounding are not "higher".
    return starts[win_power > power(x) * (1 + 1e-9)]


def pick_clips(
    starts: np.ndarray, clip: int, max_clips: int, rng: np.random.Generator | None
) -> np.ndarray:
    """Choose up to `max_clips` non-overlapping windows among `starts` (sorted result).

    With `rng`, candidates are visited in random order (synthesized bank: clips spread over the
    recording); without, in time order (importer: deterministic, earliest first).
    """
    order = rng.permutation(len(starts)) if rng is not None else np.arange(len(starts))
    chosen: list[int] = []
    for i in order:
        s = int(starts[i])
        if all(abs(s - c) >= clip for c in chosen):
            chosen.append(s)
            if len(chosen) == max_clips:
                break
    return np.sort(np.asarray(chosen, dtype=np.int64))


def normalize(clips: np.ndarray, target_power: float) -> np.ndarray:
    """Scale each clip [k, n] to average power `target_power`; float32."""
    p = np.mean(np.square(clips, dtype=np.float64), axis=1, keepdims=True)
    return (clips * np.sqrt(target_power / p)).astype(np.float32)


def cut_recording(
    x: np.ndarray,
    sr: int,
    max_clips: int,
    hop_s: float,
    target_power: float,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Cut a mono recording at `sr` into normalized 1-s clips; returns (clips [k, sr], starts)."""
    clip = int(round(CLIP_SECONDS * sr))
    hop = max(1, int(round(hop_s * sr)))
    x = np.asarray(x, dtype=np.float64)
    if len(x) < clip or power(x) <= 0.0:
        return np.zeros((0, clip), np.float32), np.zeros(0, np.int64)
    starts = pick_clips(qualifying_windows(x, clip, hop), clip, max_clips, rng)
    if len(starts) == 0:
        return np.zeros((0, clip), np.float32), starts
    raw = np.stack([x[s : s + clip] for s in starts])
    return normalize(raw, target_power), starts


def assign_splits(
    clip_counts: np.ndarray, ratio: tuple[int, ...], rng: np.random.Generator
) -> np.ndarray:
    """Assign whole recordings to splits so clip counts approach `ratio` (train:val:test).

    Recordings are visited in random order and each goes to the split furthest below its
    target. With >= len(ratio) recordings every split gets at least one (the smallest-ratio
    splits are seeded first), so unheard val/test clips never share a recording with train.
    """
    n = len(clip_counts)
    ratio_arr = np.asarray(ratio, dtype=np.float64)
    target = ratio_arr / ratio_arr.sum() * float(np.sum(clip_counts))
    have = np.zeros(len(ratio))
    out = np.full(n, -1, np.int32)
    order = list(rng.permutation(n))
    if n >= len(ratio):
        # Seed val/test (small ratios) with the smallest recordings so they don't overshoot.
        small_first = sorted(order, key=lambda i: clip_counts[i])
        for split in np.argsort(ratio_arr, kind="stable")[: len(ratio) - 1]:
            i = small_first.pop(0)
            order.remove(i)
            out[i] = split
            have[split] += clip_counts[i]
    for i in order:
        split = int(np.argmax(target - have))
        out[i] = split
        have[split] += clip_counts[i]
    return out
