"""One synthesized recording -> its clips (the unit of parallel work; numpy/scipy only, so
spawned worker processes start fast and never import JAX)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from m2h_jax.config.catalog import SPEAKERS
from m2h_jax.config.sounds import SoundsConfig
from m2h_jax.sounds.background import background_recording
from m2h_jax.sounds.clips import cut_recording
from m2h_jax.sounds.music import music_recording
from m2h_jax.sounds.speech import speech_recording

MUSIC_CLASS = 10
BACKGROUND_CLASS = 11


def recording_rng(seed: int, label: int, index: int, stream: int = 0) -> np.random.Generator:
    """Independent generator per (seed, class, recording): order- and worker-independent."""
    return np.random.default_rng([seed, label, index, stream])


def make_recording(cfg: SoundsConfig, label: int, index: int) -> tuple[np.ndarray, str]:
    """The `index`-th source recording of class `label` (mono float64 at cfg.sample_rate)."""

    rng = recording_rng(cfg.seed, label, index)
    sr = cfg.sample_rate
    if label < MUSIC_CLASS:
        x, text = speech_recording(
            label, rng, cfg.sentences_per_recording, cfg.pitch_jitter, cfg.rate_jitter, sr
        )
        return x, f"{SPEAKERS[label].name}: {text}"
    if label == MUSIC_CLASS:
        name = cfg.instruments[index % len(cfg.instruments)]  # cycle: every instrument used
        return music_recording(name, rng, cfg.music_seconds, cfg.tempo_bpm, sr)
    kind = cfg.backgrounds[index % len(cfg.backgrounds)]
    return background_recording(kind, rng, cfg.background_seconds, sr)


@dataclass(frozen=True)
class Cut:
    label: int
    index: int
    clips: np.ndarray  # [k, 16000] float32, normalized
    starts: np.ndarray  # [k] sample offsets in the recording
    desc: str
    samples: int  # recording length


def cut_job(cfg: SoundsConfig, label: int, index: int) -> Cut:
    x, desc = make_recording(cfg, label, index)
    clips, starts = cut_recording(
        x,
        cfg.sample_rate,
        cfg.clips_per_recording,
        cfg.window_hop_s,
        cfg.power,
        recording_rng(cfg.seed, label, index, stream=1),
    )
    return Cut(label, index, clips, starts, desc, len(x))
