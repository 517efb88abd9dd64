"""Flax (linen) networks of Move2Hear: separators f_B, f_M, f_R; encoders E_V, E_B, E_M; the GRU
actor-critic. Widths come from :class:`NetConfig` (m2h_jax.config.nets; presets ``paper``,
``cpu``, ``smoke``)."""

from m2h_jax.config.nets import WIDTHS, NetConfig, preset
from m2h_jax.nets.encoders import BinauralEncoder, ConvEncoder, MonauralEncoder, VisualEncoder
from m2h_jax.nets.policy import (
    ActorCritic,
    AVNavigatorPolicy,
    Move2HearPolicy,
    NoveltyPolicy,
    ResetGRUCell,
)
from m2h_jax.nets.unet import (
    AcousticMemoryRefiner,
    BinauralSeparator,
    MonauralPredictor,
    UNet,
    apply_mask,
    class_planes,
)

__all__ = [
    "WIDTHS",
    "AcousticMemoryRefiner",
    "ActorCritic",
    "AVNavigatorPolicy",
    "BinauralEncoder",
    "BinauralSeparator",
    "ConvEncoder",
    "MonauralEncoder",
    "MonauralPredictor",
    "Move2HearPolicy",
    "NoveltyPolicy",
    "NetConfig",
    "ResetGRUCell",
    "UNet",
    "VisualEncoder",
    "apply_mask",
    "class_planes",
    "preset",
]
