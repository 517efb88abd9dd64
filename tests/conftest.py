"""Shared fixtures: a tiny baked world, a tiny synthetic sound bank, sparse dense RIRs."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from m2h_jax.acoustics.dense import DenseRIRBank
from m2h_jax.banks import SoundBank
from m2h_jax.config import load_config
from m2h_jax.env.types import make_banks
from m2h_jax.world.scene import assemble_bank, bake_scene

TINY = [
    "world.min_footprint=[10, 12]",
    "world.max_footprint=[11, 13]",
    "world.max_rooms=5",
    "render.width=16",
    "render.height=12",
]
L_RIR = 48


@pytest.fixture(scope="module")
def banks():
    """Env banks: 2 tiny scenes, sparse random binaural RIRs, 108 tonal+noise clips."""
    cfg = load_config(None, TINY)
    scenes = assemble_bank([bake_scene(cfg, "train", i) for i in range(2)])
    s, n = scenes.node_mask.shape
    rng = np.random.default_rng(0)
    # Sparse random binaural RIRs: a few taps per (pose, source) with distinct ears.
    rir = np.zeros((s, n, 4, n, 2, L_RIR), np.float32)
    taps = rng.integers(0, L_RIR, size=(s, n, 4, n, 2, 3))
    gains = rng.uniform(-1, 1, size=taps.shape).astype(np.float32)
    np.put_along_axis(rir, taps, gains, axis=-1)
    m = 12 * 3 * 3
    label = np.repeat(np.arange(12), 9).astype(np.int32)
    split = np.tile(np.repeat(np.arange(3), 3), 12).astype(np.int32)
    t = np.arange(16000) / 16000
    clips = np.sin(2 * np.pi * rng.uniform(100, 2000, (m, 1)) * t) + 0.3 * rng.standard_normal(
        (m, 16000)
    )
    clips = (clips * np.sqrt(1.2 / np.mean(clips**2, 1, keepdims=True))).astype(np.float32)
    sounds = SoundBank(
        clips=clips, label=label, split=split, recording=np.arange(m, dtype=np.int32)
    )
    return jax.device_put(make_banks(scenes, DenseRIRBank(rir=rir), sounds))
