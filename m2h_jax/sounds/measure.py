"""Objective listening aids (numpy only): pitch, harmonicity, spectral centroid, flatness.

Used by the preview to report measured facts per class, and by the tests as sanity checks.
"""

from __future__ import annotations

import numpy as np


def _frames(x: np.ndarray, size: int, hop: int) -> np.ndarray:
    n = 1 + max(0, (len(x) - size) // hop)
    idx = np.arange(size)[None, :] + hop * np.arange(n)[:, None]
    return x[idx]


def _active(frames: np.ndarray, floor_db: float = -35.0) -> np.ndarray:
    e = np.mean(frames**2, axis=1)
    return e > e.max() * 10 ** (floor_db / 10) if e.max() > 0 else np.zeros(len(e), bool)


def spectral_stats(x: np.ndarray, sr: int) -> dict[str, float]:
    """Energy-active-frame means of spectral centroid (Hz) and flatness (0 tone .. 1 noise)."""
    fr = _frames(np.asarray(x, np.float64), 1024, 256) * np.hanning(1024)
    act = _active(fr)
    mag = np.abs(np.fft.rfft(fr[act], axis=1)) + 1e-12
    f = np.fft.rfftfreq(1024, 1 / sr)
    centroid = (mag * f).sum(1) / mag.sum(1)
    p = mag**2
    flat = np.exp(np.mean(np.log(p), axis=1)) / np.mean(p, axis=1)
    return {"centroid_hz": float(np.mean(centroid)), "flatness": float(np.mean(flat))}


def pitch_track(
    x: np.ndarray, sr: int, fmin: float = 60.0, fmax: float = 1000.0, threshold: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """YIN (de Cheveigné & Kawahara 2002) per 40-ms frame: (f0 Hz or nan, aperiodicity)."""
    size, hop = int(0.04 * sr), int(0.01 * sr)
    fr = _frames(np.asarray(x, np.float64), size + int(sr / fmin), hop)
    w = size
    lags = np.arange(1, int(sr / fmin) + 1)
    # Difference function via |a|^2 + |b|^2 - 2 a.b with FFT cross-correlation.
    nfft = 1 << int(np.ceil(np.log2(fr.shape[1] * 2)))
    spec = np.fft.rfft(fr, nfft)
    head = np.fft.rfft(fr[:, :w], nfft)
    xc = np.fft.irfft(spec * np.conj(head), nfft)[:, lags]
    sq = np.concatenate([np.zeros((len(fr), 1)), np.cumsum(fr**2, axis=1)], axis=1)
    e0 = sq[:, w][:, None]
    el = sq[:, lags + w] - sq[:, lags]
    d = e0 + el - 2 * xc
    cmnd = d * lags / np.maximum(np.cumsum(d, axis=1), 1e-12)
    lo = int(sr / fmax)
    cm = cmnd[:, lo - 1 :]
    below = cm < threshold
    first = np.where(below.any(1), below.argmax(1), cm.argmin(1))
    # Walk to the local minimum after the first dip below threshold.
    k = first.copy()
    for _ in range(cm.shape[1]):
        nxt = np.minimum(k + 1, cm.shape[1] - 1)
        move = cm[np.arange(len(k)), nxt] < cm[np.arange(len(k)), k]
        if not move.any():
            break
        k = np.where(move, nxt, k)
    ap = cm[np.arange(len(k)), k]
    f0 = sr / (k + lo).astype(np.float64)
    voiced = (ap < threshold) & _active(fr[:, :w])
    return np.where(voiced, f0, np.nan), ap


def pitch_stats(x: np.ndarray, sr: int, fmin: float = 60.0, fmax: float = 1000.0) -> dict:
    f0, ap = pitch_track(x, sr, fmin, fmax)
    v = ~np.isnan(f0)
    out = {"voiced_fraction": float(v.mean()), "harmonicity": float(np.mean(1 - np.clip(ap, 0, 1)))}
    if v.sum() >= 3:
        out |= {
            "f0_median_hz": float(np.median(f0[v])),
            "f0_p10_hz": float(np.percentile(f0[v], 10)),
            "f0_p90_hz": float(np.percentile(f0[v], 90)),
        }
    return out
