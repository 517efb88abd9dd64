"""Interaural phase and coherence features of a binaural STFT: what the paper's observation
(log magnitude spectrograms, DESIGN §6) drops, for the far cue probe to tell a direction lost
in the world from one lost in the observation (issue 41).

Per band of 32 bins (the cue probe's 16 bands, 500 Hz each at 16 kHz):

* interaural coherence |S_LR| / sqrt(S_LL S_RR), the cross-spectrum S_LR = sum L conj(R) over
  the band's bins and frames: 1 for one plane wave, ~0 for a diffuse field (Jacobsen & Roisin
  2000, "The coherence of reverberant sound fields", JASA 108: 204-210);
* the band's interaural phase difference, angle(S_LR), as its cosine and sine (a linear
  probe cannot read an angle that wraps);

and the GCC-PHAT cross-correlation at lags -MAX_LAG..MAX_LAG samples (Knapp & Carter 1976,
"The generalized correlation method for estimation of time delay", IEEE TASSP 24: 320-327):
the phase transform of the frame-summed cross-spectrum, whose peak sits at the interaural time
difference. A spherical head's largest ITD is (a / c)(pi / 2 + 1) = 0.66 ms for a = 8.75 cm
(Brown & Duda 1998), 10.5 samples; MAX_LAG = 16 covers it.
"""

from __future__ import annotations

import chex
import jax.numpy as jnp

from m2h_jax.constants import N_BINS, N_FFT

N_BANDS = 16
MAX_LAG = 16  # samples: +-1 ms at 16 kHz
N_FEATURES = 3 * N_BANDS + 2 * MAX_LAG + 1  # 81


def band_cross_spectra(spec: chex.Array) -> tuple[chex.Array, chex.Array, chex.Array]:
    """Binaural STFT [N, 2, F >= 512, T] -> per band (S_LR complex, S_LL, S_RR), each [N, 16]."""
    chex.assert_rank(spec, 4)
    left, right = spec[:, 0, :N_BINS], spec[:, 1, :N_BINS]
    n, f, t = left.shape

    def bands(x):
        return x.reshape(n, N_BANDS, f // N_BANDS, t).sum(axis=(2, 3))

    return (bands(left * jnp.conj(right)), bands(jnp.abs(left) ** 2),
            bands(jnp.abs(right) ** 2))  # fmt: skip


def gcc_phat(spec: chex.Array, max_lag: int = MAX_LAG) -> chex.Array:
    """GCC-PHAT of a binaural STFT [N, 2, F, T] at lags -max_lag..max_lag: [N, 2 max_lag + 1].
    Its peak is at lag d > 0 when the right ear hears the sound d samples after the left."""
    left, right = spec[:, 0, :N_BINS], spec[:, 1, :N_BINS]
    cross = jnp.sum(left * jnp.conj(right), axis=-1)  # [N, F]: summed over frames
    phat = cross / jnp.maximum(jnp.abs(cross), 1e-12)
    # irfft of L conj(R) peaks at -d for R delayed by d; reversing the lags puts it at +d.
    cc = jnp.fft.irfft(phat, n=N_FFT, axis=-1)
    lags = jnp.arange(-max_lag, max_lag + 1)
    return cc[:, (-lags) % N_FFT]


def interaural_features(spec: chex.Array) -> chex.Array:
    """Binaural STFT [N, 2, F, T] -> [N, 81]: per band the interaural coherence, cos and sin of
    the interaural phase difference (48), then GCC-PHAT at lags -16..16 (33)."""
    s_lr, s_ll, s_rr = band_cross_spectra(spec)
    coherence = jnp.abs(s_lr) / jnp.sqrt(jnp.maximum(s_ll * s_rr, 1e-30))
    ipd = jnp.angle(s_lr)
    out = jnp.concatenate([coherence, jnp.cos(ipd), jnp.sin(ipd), gcc_phat(spec)], axis=1)
    chex.assert_shape(out, (spec.shape[0], N_FEATURES))
    return out
