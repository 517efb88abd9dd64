"""Background recordings: everyday non-speech, non-music sounds (ESC-50-like).

Most kinds are synthesized from filtered noise, impulses and damped resonances (physically
motivated recipes, randomized per recording); sea waves, helicopter and applause come from the
General-MIDI sound-effect programs of the soundfont. Every recipe is a pure function of
(rng, number of samples, sample rate).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.signal import butter, sosfilt

from m2h_jax.config.catalog import SOUNDFONT_EFFECTS
from m2h_jax.constants import SAMPLE_RATE
from m2h_jax.sounds.music import render

Recipe = Callable[[np.random.Generator, int, int], np.ndarray]


# ------------------------------------------------------------------------------------------
# Building blocks
# ------------------------------------------------------------------------------------------


def _band(x: np.ndarray, lo: float | None, hi: float | None, sr: int, order: int = 4):
    nyq = sr / 2
    if lo and hi:
        sos = butter(order, [lo / nyq, min(hi / nyq, 0.99)], btype="band", output="sos")
    elif lo:
        sos = butter(order, lo / nyq, btype="high", output="sos")
    else:
        sos = butter(order, min(hi / nyq, 0.99), btype="low", output="sos")
    return sosfilt(sos, x)


def _colored(rng: np.random.Generator, n: int, exponent: float) -> np.ndarray:
    """Noise with power spectrum ~ 1/f^exponent (0 white, 1 pink, 2 brown), unit RMS."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spec), dtype=np.float64)
    f[0] = 1.0
    x = np.fft.irfft(spec / f ** (exponent / 2), n)
    return x / (np.std(x) + 1e-12)


def _slow(rng: np.random.Generator, n: int, sr: int, rate_hz: float) -> np.ndarray:
    """Smooth random positive envelope varying at about `rate_hz` (mean ~1)."""
    k = max(2, int(n / sr * rate_hz) + 2)
    knots = rng.uniform(0.3, 1.0, k)
    return np.interp(np.linspace(0, k - 1, n), np.arange(k), knots) / 0.65


def _resonance(sr: int, freq: float, decay_s: float, n: int) -> np.ndarray:
    t = np.arange(n) / sr
    return np.sin(2 * np.pi * freq * t) * np.exp(-t / decay_s)


def _add(out: np.ndarray, at: int, ev: np.ndarray, gain: float = 1.0) -> None:
    if at >= len(out):
        return
    m = min(len(ev), len(out) - at)
    out[at : at + m] += gain * ev[:m]


def _fit(ev: np.ndarray, m: int, offset: int = 0) -> np.ndarray:
    """`ev` delayed by `offset` samples inside a zero array of length m."""
    out = np.zeros(m)
    k = max(0, min(len(ev), m - offset))
    out[offset : offset + k] = ev[:k]
    return out


def _poisson_times(rng: np.random.Generator, n: int, sr: int, rate_hz: float) -> np.ndarray:
    count = rng.poisson(rate_hz * n / sr)
    return np.sort(rng.integers(0, n, count))


def _burst(rng: np.random.Generator, sr: int, dur_s: float, lo: float, hi: float) -> np.ndarray:
    m = max(8, int(dur_s * sr))
    x = _band(rng.standard_normal(m), lo, hi, sr, order=2)
    return x * np.exp(-np.arange(m) / (0.25 * m))


# ------------------------------------------------------------------------------------------
# Recipes
# ------------------------------------------------------------------------------------------


def rain(rng, n, sr):
    bed = _band(_colored(rng, n, 0.7), 400, 7000, sr) * _slow(rng, n, sr, 0.5)
    drops = np.zeros(n)
    for t in _poisson_times(rng, n, sr, rng.uniform(80, 300)):
        f = rng.uniform(1500, 6000)
        _add(drops, t, _resonance(sr, f, rng.uniform(0.002, 0.008), int(0.03 * sr)),
             rng.pareto(3.0) + 0.2)
    return bed + 0.5 * drops / (np.std(drops) + 1e-12)


def running_water(rng, n, sr):
    am = 0.6 + 0.4 * _band(rng.standard_normal(n), None, rng.uniform(8, 25), sr, 2) * 8
    flow = _band(_colored(rng, n, 0.5), 250, 4000, sr) * np.clip(am, 0.1, None)
    bubbles = np.zeros(n)
    m = int(0.04 * sr)
    t = np.arange(m) / sr
    for at in _poisson_times(rng, n, sr, rng.uniform(20, 70)):
        f0 = rng.uniform(500, 2500)
        # Minnaert bubble: pitch rises as it nears the surface, fast decay.
        phase = 2 * np.pi * f0 * (t + rng.uniform(5, 25) * t**2)
        _add(bubbles, at, np.sin(phase) * np.exp(-t / rng.uniform(0.004, 0.012)),
             rng.uniform(0.2, 1.0))
    return flow + 0.35 * bubbles / (np.std(bubbles) + 1e-12)


def fan(rng, n, sr):
    t = np.arange(n) / sr
    blade = rng.uniform(15, 45)  # blade-pass rate
    swish = 1 + 0.35 * np.sin(2 * np.pi * blade * t)
    air = _band(_colored(rng, n, 1.2), 60, rng.uniform(700, 2000), sr) * swish
    hum = 0.04 * np.sin(2 * np.pi * rng.choice([50.0, 60.0]) * 2 * t)
    return air + hum


def vacuum_cleaner(rng, n, sr):
    t = np.arange(n) / sr
    hiss = _band(rng.standard_normal(n), 900, 7500, sr)
    f_motor = rng.uniform(300, 700) * (1 + 0.02 * np.sin(2 * np.pi * 0.3 * t))
    whine = 0.12 * np.sin(2 * np.pi * np.cumsum(f_motor * 3) / sr)  # impeller tone
    rumble = 0.5 * _band(_colored(rng, n, 2.0), 40, 250, sr)
    ramp = np.clip(t / rng.uniform(0.3, 1.0), 0, 1)  # switching on
    return (hiss + whine + rumble) * ramp * _slow(rng, n, sr, 0.8)


def washing_machine(rng, n, sr):
    t = np.arange(n) / sr
    rumble = _band(_colored(rng, n, 2.0), 20, 200, sr)
    rot = rng.uniform(0.5, 1.2)  # drum turns per second
    slosh_env = np.clip(np.sin(2 * np.pi * rot * t + rng.uniform(0, 6.3)), 0, None) ** 2
    slosh = _band(_colored(rng, n, 1.0), 150, 1500, sr) * slosh_env
    thuds = np.zeros(n)
    for at in _poisson_times(rng, n, sr, rot * 0.7):
        _add(thuds, at, _resonance(sr, rng.uniform(60, 140), 0.05, int(0.2 * sr)), 1.5)
    return rumble + slosh + thuds


def clock_tick(rng, n, sr):
    out = 0.003 * rng.standard_normal(n)
    period = rng.choice([0.5, 1.0]) * rng.uniform(0.98, 1.02)
    f_tick, f_tock = rng.uniform(2500, 4500), rng.uniform(1800, 3500)
    m = int(0.02 * sr)
    for k, at in enumerate(np.arange(rng.uniform(0, period), n / sr, period)):
        f = f_tick if k % 2 == 0 else f_tock
        click = _resonance(sr, f, 0.0015, m) + 0.5 * _resonance(sr, 1.7 * f, 0.001, m)
        _add(out, int(at * sr), click)
    return out


def alarm_beeps(rng, n, sr):
    t = np.arange(n) / sr
    f = rng.uniform(1800, 4000)
    beep, gap = rng.uniform(0.06, 0.2), rng.uniform(0.05, 0.15)
    per_group = int(rng.integers(1, 5))
    period = max(per_group * (beep + gap) + rng.uniform(0.1, 0.6), 0.3)
    tone = np.sign(np.sin(2 * np.pi * f * t)) * 0.5 + np.sin(2 * np.pi * f * t)
    gate = np.zeros(n)
    for g0 in np.arange(0, n / sr, period):
        for b in range(per_group):
            s = int((g0 + b * (beep + gap)) * sr)
            gate[s : s + int(beep * sr)] = 1.0
    gate = _band(gate, None, 300, sr, 2)  # soften clicks
    return _band(tone, None, 7000, sr) * gate + 0.004 * rng.standard_normal(n)


def door_knock(rng, n, sr):
    out = 0.004 * _colored(rng, n, 1.0)
    f_door = rng.uniform(90, 220)
    t = rng.uniform(0.1, 0.8)
    m = int(0.15 * sr)
    while t < n / sr:
        for _ in range(int(rng.integers(2, 6))):
            rap = _fit(_burst(rng, sr, 0.006, 800, 4000), m)  # knuckle contact
            knock = (
                _resonance(sr, f_door, 0.03, m)
                + 0.6 * _resonance(sr, 2.3 * f_door, 0.015, m)
                + 0.3 * rap
            )
            _add(out, int(t * sr), knock, rng.uniform(0.7, 1.0))
            t += rng.uniform(0.14, 0.26)
        t += rng.uniform(0.8, 2.5)
    return out


def footsteps(rng, n, sr):
    out = 0.003 * _colored(rng, n, 1.0)
    step = rng.uniform(0.42, 0.65)
    hard_floor = rng.random() < 0.5
    m = int(0.2 * sr)
    t = rng.uniform(0, step)
    k = 0
    while t < n / sr:
        thud = _resonance(sr, rng.uniform(70, 160), 0.03, m)
        heel = _fit(_burst(rng, sr, 0.008, 1500 if hard_floor else 400, 6000), m)
        scuff = _fit(_burst(rng, sr, 0.06, 1000, 5000), m, int(0.04 * sr))
        _add(out, int(t * sr), thud + (1.2 if hard_floor else 0.4) * heel + 0.2 * scuff,
             0.8 if k % 2 else 1.0)
        t += step * rng.uniform(0.93, 1.07)
        k += 1
    return out


def crowd_murmur(rng, n, sr):
    """Babble of many overlapping unintelligible voices: pulse sources through drifting
    two-formant filters, syllable-rate gated; > 10 voices so no single talker emerges."""
    out = np.zeros(n)
    t = np.arange(n) / sr
    for _ in range(int(rng.integers(12, 20))):
        f0 = rng.uniform(90, 260) * (1 + 0.08 * np.sin(2 * np.pi * rng.uniform(0.2, 1) * t))
        phase = np.cumsum(f0) / sr
        pulses = (np.diff(np.floor(phase), prepend=0.0) > 0).astype(np.float64)
        src = pulses + 0.3 * rng.standard_normal(n)
        f1, f2 = rng.uniform(300, 800), rng.uniform(900, 2500)
        voice = _band(src, f1 * 0.7, f1 * 1.3, sr, 2) + 0.5 * _band(src, f2 * 0.8, f2 * 1.2, sr, 2)
        syl = _band((rng.random(n // 40 + 1) < 0.5).astype(float).repeat(40)[:n], None,
                    rng.uniform(4, 7), sr, 2)
        out += rng.uniform(0.3, 1.0) * voice * np.clip(syl, 0, None)
    return _band(out, 120, 4000, sr) + 0.05 * _colored(rng, n, 1.0)


def dog_bark(rng, n, sr):
    out = 0.003 * _colored(rng, n, 1.0)
    size = rng.uniform(0.6, 1.6)  # bigger dog: lower bark
    t = rng.uniform(0.05, 0.5)
    while t < n / sr:
        for _ in range(int(rng.integers(1, 4))):
            dur = rng.uniform(0.08, 0.2)
            m = int(dur * sr)
            tt = np.arange(m) / sr
            f0 = (rng.uniform(350, 650) / size) * (1.3 - 0.5 * tt / dur)  # falling pitch
            saw = 2 * (np.cumsum(f0) / sr % 1.0) - 1
            env = (1 - np.exp(-tt / 0.005)) * np.exp(-tt / (0.4 * dur))
            src = saw + 0.6 * rng.standard_normal(m)
            bark = _band(src, 400 / size, 2500 / size, sr, 2) * env
            _add(out, int(t * sr), bark)
            t += dur + rng.uniform(0.08, 0.25)
        t += rng.uniform(0.6, 2.0)
    return out


def wind(rng, n, sr):
    gust = _slow(rng, n, sr, rng.uniform(0.3, 1.0)) ** 2
    body = _band(_colored(rng, n, 1.5), 40, 900, sr) * gust
    fc = 500 + 700 * gust  # whistle rises with gust strength
    whistle = np.zeros(n)
    step = sr // 20
    for s in range(0, n, step):  # narrow band noise whose centre follows the gust
        c = float(fc[s])
        seg = rng.standard_normal(step + 256)
        whistle[s : s + step] = _band(seg, c * 0.95, c * 1.05, sr, 2)[256 : 256 + step][
            : len(whistle[s : s + step])
        ]
    return body + 0.3 * whistle * gust


def keyboard_typing(rng, n, sr):
    out = 0.002 * _colored(rng, n, 1.0)
    t = rng.uniform(0, 0.3)
    while t < n / sr:
        burst_keys = int(rng.integers(3, 12))
        for _ in range(burst_keys):
            press = _burst(rng, sr, rng.uniform(0.004, 0.012), 1000, 7000)
            _add(out, int(t * sr), press, rng.uniform(0.5, 1.0))
            _add(out, int((t + rng.uniform(0.05, 0.1)) * sr), press[::-1] * 0.3)  # release
            t += rng.uniform(0.08, 0.25)
        t += rng.uniform(0.2, 1.2)  # thinking pause
    return out


def crackling_fire(rng, n, sr):
    roar = _band(_colored(rng, n, 2.0), 30, 500, sr) * _slow(rng, n, sr, 1.0)
    crackle = np.zeros(n)
    for at in _poisson_times(rng, n, sr, rng.uniform(15, 60)):
        _add(crackle, at, _burst(rng, sr, rng.uniform(0.001, 0.006), 1500, 7500),
             min(rng.pareto(1.5) + 0.1, 10))
    return roar + 0.6 * crackle / (np.std(crackle) + 1e-12)


def _soundfont_effect(program: int) -> Recipe:
    def recipe(rng, n, sr):

        seconds = n / sr
        notes = []
        t = 0.0
        while t < seconds:  # overlapping long notes at different pitches (playback rates)
            dur = rng.uniform(2.0, 4.5)
            notes.append((t, t + dur, int(rng.integers(48, 73)), int(rng.integers(70, 120))))
            t += dur * rng.uniform(0.6, 0.9)
        x = render(notes, program, sr)
        return np.pad(x, (0, max(0, n - len(x))))[:n]

    return recipe


KINDS: dict[str, Recipe] = {
    "rain": rain,
    "running_water": running_water,
    "fan": fan,
    "vacuum_cleaner": vacuum_cleaner,
    "washing_machine": washing_machine,
    "clock_tick": clock_tick,
    "alarm_beeps": alarm_beeps,
    "door_knock": door_knock,
    "footsteps": footsteps,
    "crowd_murmur": crowd_murmur,
    "dog_bark": dog_bark,
    "wind": wind,
    "keyboard_typing": keyboard_typing,
    "crackling_fire": crackling_fire,
    **{name: _soundfont_effect(p) for name, p in SOUNDFONT_EFFECTS.items()},
}


def background_recording(
    kind: str, rng: np.random.Generator, seconds: float, sr: int = SAMPLE_RATE
) -> tuple[np.ndarray, str]:
    n = int(seconds * sr)
    x = np.asarray(KINDS[kind](rng, n, sr), dtype=np.float64)[:n]
    return x / (np.max(np.abs(x)) + 1e-12) * 0.5, kind
