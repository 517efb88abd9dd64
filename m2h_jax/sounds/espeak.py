"""eSpeak NG through ctypes, from the library and voice data shipped in `espeakng-loader`.

eSpeak keeps synthesis state in C statics (pitch flutter phase, filter memories) and draws
noise from libc `rand()`, so the same text gives different samples depending on what the
process said before. For run-to-run determinism every `Session` dlopens a fresh copy of the
library state (dlclose drops the statics; the reopen costs ~3 ms) and seeds `rand()`.
"""

from __future__ import annotations

import _ctypes
import ctypes
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_DONT_EXIT = 0x8000
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_RATE, _VOLUME, _PITCH, _RANGE, _WORDGAP = 1, 2, 3, 4, 7

_CALLBACK = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.c_void_p
)


class EspeakError(RuntimeError):
    """The eSpeak NG library or one of its voices could not be used."""


@dataclass(frozen=True)
class Prosody:
    """Per-utterance eSpeak parameters (espeak_SetParameter units)."""

    rate: int = 170  # words per minute
    pitch: int = 50  # 0..100 (scales the voice's base pitch)
    range: int = 50  # 0..100 (intonation range)
    wordgap: int = 0  # extra pause between words, units of 10 ms
    volume: int = 100


def _paths() -> tuple[str, bytes]:
    import espeakng_loader

    lib = espeakng_loader.get_library_path()
    data_parent = str(Path(espeakng_loader.get_data_path()).parent)  # folder holding espeak-ng-data
    return lib, data_parent.encode()


class Session:
    """One freshly loaded eSpeak instance; use via `session()`. Not thread-safe."""

    def __init__(self, seed: int) -> None:
        lib_path, data = _paths()
        self._lib = ctypes.CDLL(lib_path)
        self._chunks: list[np.ndarray] = []

        def on_audio(wav, n, _events):  # called synchronously from espeak_Synth
            if n > 0:
                self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
            return 0

        self._callback = _CALLBACK(on_audio)  # keep a reference while the library lives
        self.sample_rate = int(
            self._lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, data, _INITIALIZE_DONT_EXIT)
        )
        if self.sample_rate <= 0:
            raise EspeakError(f"espeak_Initialize failed ({self.sample_rate}); data at {data!r}")
        self._lib.espeak_SetSynthCallback(self._callback)
        ctypes.CDLL(None).srand(ctypes.c_uint(seed & 0xFFFFFFFF))

    def say(self, voice: str, text: str, prosody: Prosody = Prosody()) -> np.ndarray:
        """Synthesize `text` with `voice` (e.g. "en-us+m3"); int16 samples at sample_rate."""
        if self._lib.espeak_SetVoiceByName(voice.encode()) != 0:
            raise EspeakError(f"unknown eSpeak voice {voice!r}")
        for param, value in (
            (_RATE, prosody.rate),
            (_PITCH, prosody.pitch),
            (_RANGE, prosody.range),
            (_WORDGAP, prosody.wordgap),
            (_VOLUME, prosody.volume),
        ):
            self._lib.espeak_SetParameter(param, int(value), 0)
        self._chunks.clear()
        raw = text.encode("utf-8")
        err = self._lib.espeak_Synth(
            raw, len(raw) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None
        )
        if err != 0:
            raise EspeakError(f"espeak_Synth failed ({err}) for voice {voice!r}")
        return np.concatenate(self._chunks) if self._chunks else np.zeros(0, np.int16)

    def close(self) -> None:
        self._lib.espeak_Terminate()
        handle = self._lib._handle
        del self._lib
        _ctypes.dlclose(handle)


@contextmanager
def session(seed: int = 0) -> Iterator[Session]:
    """A fresh, seeded eSpeak instance: the same calls give the same samples in any process."""
    s = Session(seed)
    try:
        yield s
    finally:
        s.close()
