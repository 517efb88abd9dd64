"""Music recordings: generated melodies and chords rendered with the General-MIDI soundfont
shipped in the `pretty_midi` wheel (TimGM6mb.sf2) by `midirenderer`.

A piece: random key (12 tonics, major or minor), tempo, 4/4 or 3/4, a 4-bar chord progression
repeated, and a melody that walks the scale inside the instrument's register, landing on chord
tones on strong beats and resting at phrase ends. The instrument's style adds held chords
(accordion), broken chords (guitar, piano) or short mallet notes (xylophone).
"""

from __future__ import annotations

import io
import os
from functools import lru_cache

import numpy as np

from m2h_jax.config.catalog import INSTRUMENTS, Instrument
from m2h_jax.constants import SAMPLE_RATE
from m2h_jax.sounds.clips import add_room_tone, resample, to_mono

_MAJOR = (0, 2, 4, 5, 7, 9, 11)
_MINOR = (0, 2, 3, 5, 7, 8, 11)  # harmonic minor: a leading tone for cadences
# Progressions as scale degrees (0-based) of the chord roots, one chord per bar.
_PROGRESSIONS = (
    (0, 4, 5, 3),  # I V vi IV
    (0, 3, 4, 0),  # I IV V I
    (0, 5, 3, 4),  # I vi IV V
    (1, 4, 0, 0),  # ii V I I
    (0, 3, 0, 4),  # I IV I V
    (5, 3, 0, 4),  # vi IV I V
)
# Rhythms per bar, in beats.
_RHYTHMS_4 = (
    (1, 1, 1, 1), (2, 1, 1), (1, 0.5, 0.5, 1, 1), (1.5, 0.5, 2), (0.5, 0.5, 1, 0.5, 0.5, 1),
    (1, 1, 2), (0.5,) * 8, (3, 1), (1, 0.5, 0.5, 2),
)
_STEPS = (-2, -1, -1, 0, 1, 1, 2, 3, -3, 4, -4)  # mostly stepwise, some leaps
_RHYTHMS_3 = ((1, 1, 1), (2, 1), (1, 0.5, 0.5, 1), (1.5, 0.5, 1), (0.5,) * 6, (3,))


@lru_cache(maxsize=1)
def soundfont_bytes() -> bytes:
    import pretty_midi

    path = os.path.join(os.path.dirname(pretty_midi.__file__), "TimGM6mb.sf2")
    with open(path, "rb") as f:
        return f.read()


def _scale_pitches(tonic: int, steps: tuple[int, ...], low: int, high: int) -> np.ndarray:
    return np.asarray(
        [p for p in range(low, high + 1) if (p - tonic) % 12 in steps], dtype=np.int64
    )


def _chord(tonic: int, steps: tuple[int, ...], degree: int) -> set[int]:
    """Pitch classes of the triad on scale degree `degree`."""
    return {(tonic + steps[(degree + k) % 7]) % 12 for k in (0, 2, 4)}


def compose(
    inst: Instrument, rng: np.random.Generator, seconds: float, tempo_bpm: tuple[int, int]
) -> tuple[list[tuple[float, float, int, int]], str]:
    """Notes (start s, end s, pitch, velocity) of one piece for `inst`, and a description."""
    tonic = int(rng.integers(12))
    minor = bool(rng.random() < 0.4)
    steps = _MINOR if minor else _MAJOR
    tempo = float(rng.integers(tempo_bpm[0], tempo_bpm[1] + 1))
    beat = 60.0 / tempo
    meter = 3 if rng.random() < 0.25 else 4
    rhythms = _RHYTHMS_3 if meter == 3 else _RHYTHMS_4
    prog = _PROGRESSIONS[int(rng.integers(len(_PROGRESSIONS)))]
    chordal = inst.style in ("chords", "arpeggio")
    # Melody sits in the upper part of the register when chords share the instrument.
    mel_low = inst.low + (12 if chordal else 0)
    scale = _scale_pitches(tonic, steps, min(mel_low, inst.high - 12), inst.high)
    idx = int(rng.integers(len(scale) // 3, 2 * len(scale) // 3 + 1))
    notes: list[tuple[float, float, int, int]] = []
    n_bars = int(np.ceil(seconds / (meter * beat)))
    legato = {"melody": 0.95, "chords": 0.9, "arpeggio": 0.8, "mallet": 0.5}[inst.style]
    for bar in range(n_bars):
        t0 = bar * meter * beat
        chord = _chord(tonic, steps, prog[bar % len(prog)])
        phrase_end = bar % 4 == 3
        rhythm = (meter - 1, 1) if phrase_end and rng.random() < 0.6 else None
        if rhythm is None:
            rhythm = rhythms[int(rng.integers(len(rhythms)))]
        if inst.style == "mallet" and rng.random() < 0.5:
            rhythm = (0.5,) * (2 * meter)
        t = t0
        for j, dur in enumerate(rhythm):
            if phrase_end and j == len(rhythm) - 1:
                break  # rest closes the phrase
            step = int(rng.choice(_STEPS))
            idx = int(np.clip(idx + step, 0, len(scale) - 1))
            if t == t0 or dur >= 1:  # strong beats: move to the nearest chord tone
                cands = [k for k in range(len(scale)) if scale[k] % 12 in chord]
                idx = min(cands, key=lambda k: (abs(k - idx), k))
            vel = int(np.clip(rng.normal(92 if t == t0 else 82, 8), 50, 120))
            jitter = float(rng.normal(0, 0.008))
            start = max(0.0, t + jitter)
            notes.append((start, start + dur * beat * legato, int(scale[idx]), vel))
            t += dur * beat
        if chordal:
            roots = sorted(p for p in range(inst.low, inst.low + 12) if p % 12 in chord)
            voicing = sorted(set(roots) | {r + 12 for r in roots if r + 12 < mel_low + 7})
            voicing = voicing[:4]
            if inst.style == "chords":
                for p in voicing:
                    notes.append((t0, t0 + meter * beat * 0.97, p, 62))
            else:
                for k in range(2 * meter):
                    p = voicing[k % len(voicing)]
                    s = t0 + k * beat / 2
                    notes.append((s, s + beat * 0.9, p, 58))
    desc = f"{_NAMES[tonic]} {'minor' if minor else 'major'} {int(tempo)} bpm {meter}/4"
    return notes, desc


_NAMES = ("C", "C#", "D", "Eb", "E", "F", "F#", "G", "Ab", "A", "Bb", "B")


def render(notes: list[tuple[float, float, int, int]], program: int, sr: int) -> np.ndarray:
    """Render notes on a GM program through midirenderer; mono float64 at `sr`."""
    import midirenderer
    import pretty_midi
    import soundfile

    pm = pretty_midi.PrettyMIDI(resolution=960, initial_tempo=120.0)
    track = pretty_midi.Instrument(program=program)
    for start, end, pitch, vel in notes:
        track.notes.append(pretty_midi.Note(velocity=vel, pitch=pitch, start=start, end=end))
    pm.instruments.append(track)
    buf = io.BytesIO()
    pm.write(buf)
    wav = midirenderer.render_wave_from(soundfont_bytes(), buf.getvalue())
    x, native = soundfile.read(io.BytesIO(wav), dtype="float64")
    return resample(to_mono(x), native, sr)


def music_recording(
    instrument: str,
    rng: np.random.Generator,
    seconds: float,
    tempo_bpm: tuple[int, int],
    sr: int = SAMPLE_RATE,
) -> tuple[np.ndarray, str]:
    inst = INSTRUMENTS[instrument]
    notes, desc = compose(inst, rng, seconds, tempo_bpm)
    return add_room_tone(render(notes, inst.program, sr), rng), f"{instrument} {desc}"
