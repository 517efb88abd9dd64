"""What the default bank is made of: speakers, instruments, background kinds (stdlib only).

Kept import-light: the config section validates names against these tables.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Speaker:
    """One synthetic speaker: an eSpeak voice (language + variant) and base prosody.

    `pitch`, `range` and `rate` are espeak_SetParameter values; `lang` selects the grammar the
    sentences come from. Variants with "breath" (f2, f3, f5) are avoided: their breath noise
    changed after a midirenderer render in the same process (not reproducible run to run).
    The table spreads median F0 over ~75-285 Hz, five men and five
    women, six accents of English and four other languages (VoxCeleb-like diversity).
    """

    name: str
    voice: str
    lang: str
    gender: str
    pitch: int
    range: int
    rate: int
    wordgap: int = 0


SPEAKERS: tuple[Speaker, ...] = (
    Speaker("us_man", "en-us+m3", "en", "male", pitch=30, range=70, rate=165),
    Speaker("rp_woman", "en-gb-x-rp+steph", "en", "female", pitch=55, range=75, rate=155),
    Speaker("scots_man", "en-gb-scotland+m1", "en", "male", pitch=22, range=60, rate=138),
    Speaker("caribbean_woman", "en-029+f4", "en", "female", pitch=100, range=85, rate=188),
    Speaker("french_man", "fr+m2", "fr", "male", pitch=70, range=70, rate=175),
    Speaker("german_woman", "de+grandma", "de", "female", pitch=40, range=65, rate=158),
    Speaker("spanish_man", "es+m4", "es", "male", pitch=99, range=80, rate=182),
    Speaker("italian_woman", "it+f1", "it", "female", pitch=66, range=85, rate=170),
    Speaker("nyc_man", "en-us-nyc+m6", "en", "male", pitch=75, range=65, rate=205),
    Speaker("brazilian_woman", "pt-br+Annie", "pt", "female", pitch=55, range=80, rate=160),
)
assert len(SPEAKERS) == 10


def class_names() -> list[str]:
    """The 12 sound classes' names (speakers 0-9, music, background): a bank's `classes`."""
    return [f"speaker{i}_{s.name}" for i, s in enumerate(SPEAKERS)] + ["music", "background"]


@dataclass(frozen=True)
class Instrument:
    """A General-MIDI program with the register (MIDI notes) it plays in and its style.

    style: "melody" (monophonic line), "chords" (melody over held chords, e.g. accordion),
    "arpeggio" (broken chords + melody, e.g. guitar), "mallet" (short notes, tremolo-free).
    """

    program: int
    low: int
    high: int
    style: str


# Instruments of the MUSIC dataset (Zhao et al. 2018) that General MIDI has.
INSTRUMENTS: dict[str, Instrument] = {
    "accordion": Instrument(21, 53, 84, "chords"),
    "acoustic_guitar": Instrument(24, 40, 76, "arpeggio"),
    "cello": Instrument(42, 36, 67, "melody"),
    "clarinet": Instrument(71, 50, 84, "melody"),
    "flute": Instrument(73, 60, 93, "melody"),
    "saxophone": Instrument(65, 49, 80, "melody"),
    "trumpet": Instrument(56, 55, 82, "melody"),
    "tuba": Instrument(58, 29, 53, "melody"),
    "violin": Instrument(40, 55, 91, "melody"),
    "xylophone": Instrument(13, 65, 96, "mallet"),
    "bagpipe": Instrument(109, 57, 77, "melody"),
    "bassoon": Instrument(70, 34, 65, "melody"),
    "piano": Instrument(0, 40, 88, "arpeggio"),
    "banjo": Instrument(105, 48, 79, "arpeggio"),
    "erhu_like_fiddle": Instrument(110, 55, 84, "melody"),
}

# Non-speech, non-music everyday sounds (ESC-50-like); see background.py for each recipe.
BACKGROUND_KINDS: tuple[str, ...] = (
    "rain",
    "running_water",
    "fan",
    "vacuum_cleaner",
    "washing_machine",
    "clock_tick",
    "alarm_beeps",
    "door_knock",
    "footsteps",
    "crowd_murmur",
    "dog_bark",
    "wind",
    "keyboard_typing",
    "crackling_fire",
    "sea_waves",
    "helicopter",
    "applause",
)
# Kinds rendered from the General-MIDI sound-effect programs of the soundfont.
SOUNDFONT_EFFECTS: dict[str, int] = {"sea_waves": 122, "helicopter": 125, "applause": 126}
