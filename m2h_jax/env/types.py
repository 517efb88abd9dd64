"""Named state, parameters, observations and bank bundle of the jitted environment."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from flax import struct

from m2h_jax.banks import SPLITS, SceneBank, SoundBank
from m2h_jax.config import Config, PPOConfig, WorldConfig
from m2h_jax.constants import MOVE_FORWARD as MOVE_FORWARD  # "X as X": re-exports
from m2h_jax.constants import NUM_ACTIONS as NUM_ACTIONS
from m2h_jax.constants import NUM_CLASSES, NUM_HEADINGS
from m2h_jax.constants import NUM_TARGET_CLASSES as NUM_TARGET_CLASSES
from m2h_jax.constants import SOUNDS as SOUNDS
from m2h_jax.constants import TURN_LEFT as TURN_LEFT
from m2h_jax.constants import TURN_RIGHT as TURN_RIGHT

# The defaults of the episode rules are the config's (env_params builds them from a config).
_PPO, _WORLD = PPOConfig(), WorldConfig()


@struct.dataclass
class EnvParams:
    """Static episode definition (all fields static: they fix shapes and loop bounds).

    task: "near" (start at the target, T = 20), "far" (start 4-12 m from the sources,
    T = 100) or "passive" (start anywhere: the separators' pretraining data, paper supp.);
    num_sources k (2 or 3); sound_split: which clips are drawn (0 train = heard,
    1 val, 2 test = unheard); noise_snr_db: additive microphone noise (None = clean);
    reward: "none" (quality rewards are computed by the learner from its separators) or
    "nav" (pi_N: +1 per metre of geodesic distance gained toward the target, -1 per metre lost).
    """

    task: Literal["near", "far", "passive"] = struct.field(pytree_node=False, default="near")
    num_sources: int = struct.field(pytree_node=False, default=_PPO.num_sources)
    max_steps: int = struct.field(pytree_node=False, default=_PPO.near_steps)
    sound_split: int = struct.field(pytree_node=False, default=0)
    noise_snr_db: float | None = struct.field(pytree_node=False, default=None)
    reward: Literal["none", "nav"] = struct.field(pytree_node=False, default="none")
    min_source_separation: float = struct.field(pytree_node=False,
                                                default=_WORLD.min_source_separation)
    far_start_range: tuple[float, float] = struct.field(pytree_node=False,
                                                        default=tuple(_WORLD.far_start_range))
    # Which sources the far start keeps within far_start_range: "every" (ours) or "target"
    # (the other reading of the paper's "4 to 12 m from other sources"; distractors anywhere).
    far_start_from: Literal["every", "target"] = struct.field(pytree_node=False, default="every")
    max_sampling_tries: int = struct.field(pytree_node=False, default=64)

    def __post_init__(self) -> None:
        if self.task not in ("near", "far", "passive"):
            raise ValueError(
                f"EnvParams.task: expected 'near', 'far' or 'passive', got {self.task!r}"
            )
        if self.num_sources not in (2, 3):
            raise ValueError(f"EnvParams.num_sources: expected 2 or 3, got {self.num_sources}")
        if self.max_steps < 1:
            raise ValueError(f"EnvParams.max_steps: must be >= 1, got {self.max_steps}")
        if self.sound_split not in (0, 1, 2):
            raise ValueError(f"EnvParams.sound_split: expected 0, 1 or 2, got {self.sound_split}")
        if self.far_start_from not in ("every", "target"):
            raise ValueError(f"EnvParams.far_start_from: expected 'every' or 'target', got "
                             f"{self.far_start_from!r}")  # fmt: skip
        if self.reward not in ("none", "nav"):
            raise ValueError(f"EnvParams.reward: expected 'none' or 'nav', got {self.reward!r}")


# Every tool that reports on a split says which sounds it used (constants.SOUNDS), with
# `describe_sounds`.


def sound_split(sounds: str, scenes: str) -> int:
    """EnvParams.sound_split for `sounds` ("heard" | "unheard") on `scenes` (a SPLITS name)."""
    if sounds not in SOUNDS:
        raise ValueError(f"sounds: expected one of {SOUNDS}, got {sounds!r}")
    if scenes not in SPLITS:
        raise ValueError(f"scenes: expected one of {SPLITS}, got {scenes!r}")
    return 0 if sounds == "heard" else SPLITS.index(scenes)


def describe_sounds(sounds: str, scenes: str) -> str:
    """E.g. "val scenes, unheard sounds (val clips)": what a report says it measured on."""
    clips = SPLITS[sound_split(sounds, scenes)]
    return f"{scenes} scenes, {sounds} sounds ({clips} clips)"


def env_params(cfg: Config, task: str, **kw) -> EnvParams:
    """The episode rules of `task` from a config: T from `ppo.near_steps` / `ppo.far_steps`
    (none for "passive"), k from `ppo.num_sources`, and the source separation and far start
    range the world's scenes were accepted under; `kw` overrides (sound_split, reward, ...)."""
    rules = dict(task=task, num_sources=cfg.ppo.num_sources,
                 min_source_separation=cfg.world.min_source_separation,
                 far_start_range=tuple(cfg.world.far_start_range))  # fmt: skip
    steps = {"near": cfg.ppo.near_steps, "far": cfg.ppo.far_steps}
    if task in steps:
        rules["max_steps"] = steps[task]
    return EnvParams(**{**rules, **kw})


def near_params(**kw) -> EnvParams:
    """Near-target episodes under the default config (tests, examples)."""
    return env_params(Config(), "near", **kw)


def far_params(**kw) -> EnvParams:
    """Far-target episodes under the default config."""
    return env_params(Config(), "far", **kw)


@struct.dataclass
class ClipIndex:
    """Clips of each (split, class): table [3, 12, M] int32 of bank indices, count [3, 12]."""

    table: Any
    count: Any


@struct.dataclass
class Banks:
    """Everything the env reads, passed to jitted functions as one argument."""

    scenes: SceneBank
    acoustics: Any  # AcousticBank (path tables) or DenseRIRBank
    sounds: SoundBank
    clips: ClipIndex


@struct.dataclass
class EnvState:
    """One episode. Source 0 is the target."""

    scene: Any  # [] int32
    node: Any  # [] int32
    heading: Any  # [] int32 in 0..3 (+x, +y, -x, -y)
    t: Any  # [] int32 steps taken
    src_nodes: Any  # [k] int32
    src_classes: Any  # [k] int32
    src_clips: Any  # [k] int32 indices into the sound bank
    src_spec: Any  # [k, 8001] complex64: rfft of each 1-s clip (cached for every step)
    target_mono_mag: Any  # [512, 32] float32, RMS 1.2 over all bins (orig)
    target_mono_phase: Any  # [512, 32] float32
    start_distance: Any  # [] float32 geodesic distance start -> target (m)
    prev_distance: Any  # [] float32 geodesic distance at the previous step


@struct.dataclass
class Observation:
    rgb: Any  # [H, W, 3] uint8
    mix_mag: Any  # [512, 32, 2] float32, log1p |STFT| of the binaural mixture
    target_class: Any  # [] int32


def make_clip_index(sounds: SoundBank) -> ClipIndex:
    """Per (split, class) lists of clip indices (NumPy, at load time), padded with -1.

    Refuses a bank where some (split, class) has no clip, since episodes need every class.
    """
    label = np.asarray(sounds.label)
    split = np.asarray(sounds.split)
    lists = [
        [np.flatnonzero((split == s) & (label == c)) for c in range(NUM_CLASSES)] for s in range(3)
    ]
    count = np.array([[len(x) for x in row] for row in lists], np.int32)
    empty = [(SPLITS[s], c) for s in range(3) for c in range(NUM_CLASSES) if count[s, c] == 0]
    if empty:
        raise ValueError(f"sound bank: no clips for (split, class) {empty[:6]}; rebuild it larger")
    m = int(count.max())
    table = -np.ones((3, NUM_CLASSES, m), np.int32)
    for s in range(3):
        for c in range(NUM_CLASSES):
            table[s, c, : count[s, c]] = lists[s][c]
    return ClipIndex(table=table, count=count)


def make_banks(
    scenes: SceneBank, acoustics: Any, sounds: SoundBank, with_depth: bool = False
) -> Banks:
    """Bundle banks for the env (drops depth by default: the agent sees RGB only)."""
    if not with_depth:
        scenes = scenes.replace(depth=None)
    assert scenes.next_node.shape[-1] == NUM_HEADINGS
    return Banks(scenes=scenes, acoustics=acoustics, sounds=sounds, clips=make_clip_index(sounds))
