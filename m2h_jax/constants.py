"""Physical and format constants shared by the bake and the run half (one definition each).

The audio format is the original code's: 1-s clips at 16 kHz, STFT with n_fft 1023, hop 512
(512 bins x 32 frames); clips normalized to average power 1.2 and GT target magnitudes to
RMS 1.2 (orig); 12 sound classes; SoundSpaces' four headings and three actions.
"""

from __future__ import annotations

SAMPLE_RATE = 16000  # Hz (paper / SoundSpaces 1.0)
CLIP_SAMPLES = 16000  # 1-s periodic clips (paper); also the RIR length
N_FFT = 1023  # orig STFT
HOP = 512
WIN_LENGTH = 1023
N_BINS = N_FFT // 2 + 1  # 512 frequency bins
N_FRAMES = 1 + CLIP_SAMPLES // HOP  # 32 frames (center=True)
TARGET_RMS = 1.2  # GT mono magnitudes are scaled to this RMS over all bins (orig)
CLIP_POWER = 1.2  # every bank clip is normalized to this average power, i.e. RMS sqrt(1.2) (orig)
NUM_CLASSES = 12  # speakers 0..9, music 10, background 11 (orig)
NUM_TARGET_CLASSES = 11  # targets are speakers or music (paper §5)
NUM_HEADINGS = 4  # SoundSpaces' 90-degree headings
NUM_ACTIONS = 3  # MoveForward, TurnLeft, TurnRight (paper §3)
MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2  # the action ids (heading +1 on TurnLeft)
NOOP = -1  # the env's "hold the pose" action (Stand In-Place; the AV Navigator after Stop)
# Heard and unheard, one meaning everywhere (paper Sec. 4; issue 41): heard episodes draw the
# train clips (on whichever scenes), unheard ones the clips of the scenes' own split -- the val
# clips on val scenes, the test clips on test scenes (env.types.sound_split).
SOUNDS: tuple[str, ...] = ("heard", "unheard")
