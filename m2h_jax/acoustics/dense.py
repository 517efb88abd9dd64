"""Dense binaural RIRs behind the run-time acoustics interface (run half).

`DenseRIRBank` (defined with its schema and save / load in `m2h_jax.banks.dense`) holds one
binaural RIR per (scene, receiver node, heading, source node), as SoundSpaces ships them. It is
what an importer of real SoundSpaces data produces, what the reference env convolves with, and
what tests use to drive the env with hand-made RIRs. Memory is S*N*4*N*2*L floats, so it is for
small scenes or a few scenes at a time; the default world uses the compact path tables of
`acoustics.synth` instead. This module holds the run-time side: folding and the RIR spectrum.
"""

from __future__ import annotations

import chex
import jax.numpy as jnp

from m2h_jax.banks import DenseRIRBank  # also re-exported: env.core and tests import it here
from m2h_jax.constants import CLIP_SAMPLES


def fold_rir(rir: chex.Array, period: int = CLIP_SAMPLES) -> chex.Array:
    """Fold a [..., L] RIR modulo `period` samples (exact for periodic sources)."""
    length = rir.shape[-1]
    n = -(-length // period)
    pad = n * period - length
    r = jnp.pad(rir, [(0, 0)] * (rir.ndim - 1) + [(0, pad)])
    return r.reshape(*rir.shape[:-1], n, period).sum(-2)


def dense_rir_spectrum(
    bank: DenseRIRBank, scene: chex.Array, node: chex.Array, heading: chex.Array, src: chex.Array
) -> chex.Array:
    """Binaural RIR spectrum [2, 8001] complex64 for one (scene, node, heading, source node)."""
    r = bank.rir[scene, node, heading, src].astype(jnp.float32)  # [2, L]; float16 storage ok
    spec = jnp.fft.rfft(fold_rir(r), n=CLIP_SAMPLES, axis=-1).astype(jnp.complex64)
    chex.assert_shape(spec, (2, CLIP_SAMPLES // 2 + 1))
    return spec
