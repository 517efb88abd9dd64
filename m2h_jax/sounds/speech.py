"""Speech recordings: one speaker reading a few grammar sentences, resampled to 16 kHz."""

from __future__ import annotations

import numpy as np

from m2h_jax.config.catalog import SPEAKERS
from m2h_jax.constants import SAMPLE_RATE
from m2h_jax.sounds.clips import add_room_tone, resample
from m2h_jax.sounds.espeak import Prosody, session
from m2h_jax.sounds.grammar import sentence


def speech_recording(
    speaker: int,
    rng: np.random.Generator,
    sentences: tuple[int, int],
    pitch_jitter: int,
    rate_jitter: int,
    sr: int = SAMPLE_RATE,
) -> tuple[np.ndarray, str]:
    """A monologue of `sentences` (lo, hi) sentences by SPEAKERS[speaker]; (float64 [n], text)."""
    spk = SPEAKERS[speaker]
    n = int(rng.integers(sentences[0], sentences[1] + 1))
    texts = [sentence(spk.lang, rng) for _ in range(n)]
    parts: list[np.ndarray] = []
    with session(int(rng.integers(2**31))) as es:
        for text in texts:
            # Small per-sentence prosody drift, as one person varies between sentences.
            pro = Prosody(
                rate=spk.rate + int(rng.integers(-rate_jitter, rate_jitter + 1)),
                pitch=int(
                    np.clip(spk.pitch + rng.integers(-pitch_jitter, pitch_jitter + 1), 0, 100)
                ),
                range=spk.range,
                wordgap=spk.wordgap,
            )
            parts.append(es.say(spk.voice, text, pro).astype(np.float64) / 32768.0)
            # Breath pause between sentences (eSpeak already ends a sentence with ~0.1 s).
            parts.append(np.zeros(int(es.sample_rate * rng.uniform(0.05, 0.35))))
        native = es.sample_rate
    x = resample(np.concatenate(parts), native, sr)
    return add_room_tone(x, rng), " ".join(texts)
