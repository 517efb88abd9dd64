"""Dense binaural RIRs behind the run-time acoustics interface (run half).

`DenseRIRBank` holds one binaural RIR per (scene, receiver node, heading, source node), as
SoundSpaces ships them. It is what an importer of real SoundSpaces data produces, what the
reference env convolves with, and what tests use to drive the env with hand-made RIRs.
Memory is S*N*4*N*2*L floats, so it is for small scenes or a few scenes at a time; the
default world uses the compact path tables of `acoustics.synth` instead.
"""

from __future__ import annotations

from typing import Any

import chex
import jax.numpy as jnp
from flax import struct

N_SAMPLES = 16000  # 1-s periodic clips (paper)


@struct.dataclass
class DenseRIRBank:
    """rir [S, N, 4, N, 2, L] float32: (scene, receiver node, heading, source node, ear, t).

    Ear 0 is the left ear. RIRs longer than 1 s are folded modulo 16000 samples at load, since
    a periodic 1-s source only ever sees the RIR modulo its period. `rir` may also be stored
    as float16 (half the memory; imported SoundSpaces banks use it) and with any L, e.g.
    truncated to the energy-decay length: each gathered RIR is cast to float32 and
    zero-padded to 1 s before its FFT.
    """

    rir: Any


def fold_rir(rir: chex.Array, period: int = N_SAMPLES) -> chex.Array:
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
    spec = jnp.fft.rfft(fold_rir(r), n=N_SAMPLES, axis=-1).astype(jnp.complex64)
    chex.assert_shape(spec, (2, N_SAMPLES // 2 + 1))
    return spec
