"""Config section for the sound bank (DESIGN §4).

The ten speakers, the instrument table and the background kinds are defined in code
(`m2h_jax.config.catalog`: SPEAKERS, INSTRUMENTS, BACKGROUND_KINDS); the config picks
which instruments / background kinds are used and how much audio is made.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from m2h_jax.config.catalog import BACKGROUND_KINDS, INSTRUMENTS
from m2h_jax.constants import CLIP_POWER, SAMPLE_RATE
from m2h_jax.errors import require as _require

DEFAULT_INSTRUMENTS: tuple[str, ...] = (
    "accordion",
    "acoustic_guitar",
    "cello",
    "clarinet",
    "flute",
    "saxophone",
    "trumpet",
    "tuba",
    "violin",
    "xylophone",
)


@dataclass(frozen=True)
class SoundsConfig:
    """The default synthesized sound bank: 10 speakers, music, background (12 classes).

    Each class gets `clips_per_class` 1-s clips cut from recordings of which each gives at
    most `clips_per_recording` clips, so a class has about clips_per_class /
    clips_per_recording source recordings, split train:val:test = split_ratio by recording.
    """

    seed: int = 0
    # The paper's bank size: 23,677 clips over 12 classes (Sec. 4, "Experimental Setup"),
    # about 1973 per class. At 4 clips per recording that is ~494 recordings per class and,
    # split 16:1:2 by recording, ~26 val and ~52 test recordings per class (>= 20 each, issue
    # 41); the default before, 300, left 4 val recordings per class: too few to measure on.
    clips_per_class: int = 1973
    clips_per_recording: int = 4
    sample_rate: int = SAMPLE_RATE
    # Candidate 1-s windows start every `window_hop_s`; the chosen clips never overlap.
    window_hop_s: float = 0.25
    power: float = CLIP_POWER  # average power of every clip after normalization (orig)
    split_ratio: tuple[int, int, int] = (16, 1, 2)
    # Speech: sentences per recording (from a per-language grammar), per-sentence jitter.
    sentences_per_recording: tuple[int, int] = (3, 5)
    pitch_jitter: int = 6  # +- espeak pitch units per sentence
    rate_jitter: int = 12  # +- words/minute per sentence
    # Music: one generated piece per recording, ~music_seconds long.
    instruments: tuple[str, ...] = DEFAULT_INSTRUMENTS
    tempo_bpm: tuple[int, int] = (70, 140)
    music_seconds: float = 10.0
    # Background: one kind per recording, cycling through `backgrounds`.
    backgrounds: tuple[str, ...] = BACKGROUND_KINDS
    background_seconds: float = 10.0
    # Importer (`bake sounds --from DIR`): at most this many clips from one file.
    max_clips_per_file: int = 60
    # A bank file to use instead of the synthesized bank (what `bake sounds --from DIR --out
    # FILE` wrote); empty: the synthesized bank. Runs that set it get their own folders.
    bank: str = field(default="", metadata={"hash": "omit_default"})

    def __post_init__(self) -> None:
        _require(self.seed >= 0, "seed", "must be >= 0")
        _require(self.clips_per_recording >= 1, "clips_per_recording", "must be >= 1")
        _require(
            self.clips_per_class >= 3 * self.clips_per_recording,
            "clips_per_class",
            f"must be >= 3 x clips_per_recording ({3 * self.clips_per_recording}) so that "
            "train, val and test each get a recording",
        )
        _require(self.clips_per_class <= 100_000, "clips_per_class", "must be <= 100000")
        _require(
            self.sample_rate == SAMPLE_RATE, "sample_rate", "only 16000 Hz is supported (orig)"
        )
        _require(0.01 <= self.window_hop_s <= 1.0, "window_hop_s", "must be in [0.01, 1] s")
        _require(self.power > 0, "power", "must be > 0")
        _require(all(r >= 1 for r in self.split_ratio), "split_ratio", "every part must be >= 1")
        lo, hi = self.sentences_per_recording
        _require(1 <= lo <= hi <= 50, "sentences_per_recording", "must satisfy 1 <= lo <= hi <= 50")
        _require(0 <= self.pitch_jitter <= 30, "pitch_jitter", "must be in [0, 30]")
        _require(0 <= self.rate_jitter <= 60, "rate_jitter", "must be in [0, 60]")
        _require(len(self.instruments) >= 1, "instruments", "must name at least one instrument")
        for i, name in enumerate(self.instruments):
            _require(
                name in INSTRUMENTS,
                f"instruments[{i}]",
                f"unknown instrument {name!r} (known: {', '.join(sorted(INSTRUMENTS))})",
            )
        _require(len(self.backgrounds) >= 1, "backgrounds", "must name at least one kind")
        for i, name in enumerate(self.backgrounds):
            _require(
                name in BACKGROUND_KINDS,
                f"backgrounds[{i}]",
                f"unknown background {name!r} (known: {', '.join(sorted(BACKGROUND_KINDS))})",
            )
        lo, hi = self.tempo_bpm
        _require(30 <= lo <= hi <= 240, "tempo_bpm", "must satisfy 30 <= lo <= hi <= 240")
        # A recording must be long enough to hold its clips without overlap.
        need = self.clips_per_recording + 1.0
        _require(self.music_seconds >= need, "music_seconds", f"must be >= {need} s")
        _require(self.background_seconds >= need, "background_seconds", f"must be >= {need} s")
        _require(self.max_clips_per_file >= 1, "max_clips_per_file", "must be >= 1")
