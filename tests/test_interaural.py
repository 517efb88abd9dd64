"""Interaural features (m2h_jax.diagnostics.interaural) against hand computations: a band of
one plane wave (coherence 1, its phase), a band-sum formula in NumPy, GCC-PHAT's peak at a
known interaural delay of white noise through the env's own STFT, and the cue probe's
`interaural` inputs."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from m2h_jax import dsp
from m2h_jax.diagnostics import cue_probe
from m2h_jax.diagnostics import interaural as ia


def test_one_plane_wave_per_band_by_hand():
    """L = a, R = a exp(-i phi_b) in band b: coherence 1, IPD phi_b (cos, sin)."""
    phi = np.linspace(-3.0, 3.0, ia.N_BANDS)
    t = 4
    left = np.full((512, t), 0.5 + 0.25j)
    right = left * np.repeat(np.exp(-1j * phi), 32)[:, None]
    f = np.asarray(ia.interaural_features(jnp.asarray(np.stack([left, right])[None],
                                                      jnp.complex64)))[0]  # fmt: skip
    np.testing.assert_allclose(f[:16], 1.0, atol=1e-5)
    np.testing.assert_allclose(f[16:32], np.cos(phi), atol=1e-5)
    np.testing.assert_allclose(f[32:48], np.sin(phi), atol=1e-5)


def test_band_sums_match_numpy():
    rng = np.random.default_rng(0)
    spec = rng.normal(size=(3, 2, 512, 5)) + 1j * rng.normal(size=(3, 2, 512, 5))
    s_lr, s_ll, s_rr = (np.asarray(x) for x in
                        ia.band_cross_spectra(jnp.asarray(spec, jnp.complex64)))  # fmt: skip
    for n in range(3):
        for b in range(16):
            lb, rb = spec[n, 0, 32 * b:32 * (b + 1)], spec[n, 1, 32 * b:32 * (b + 1)]
            np.testing.assert_allclose(s_lr[n, b], np.sum(lb * np.conj(rb)), rtol=1e-4)
            np.testing.assert_allclose(s_ll[n, b], np.sum(np.abs(lb) ** 2), rtol=1e-4)
            np.testing.assert_allclose(s_rr[n, b], np.sum(np.abs(rb) ** 2), rtol=1e-4)
    # Independent ears: coherence ~ 1/sqrt(bins x frames) = 1/sqrt(160), far from 1.
    coh = np.asarray(ia.interaural_features(jnp.asarray(spec, jnp.complex64)))[:, :16]
    assert coh.mean() < 0.2


@pytest.mark.parametrize("delay", [5, -3, 0, 10])
def test_gcc_phat_peaks_at_the_interaural_delay(delay):
    """White noise, the right ear hearing it `delay` samples after the left (circularly, as
    the env's periodic clips): GCC-PHAT of the env's STFT peaks at lag `delay`, and every
    band's IPD is +2 pi f delay / 16 kHz at the band's centre to within its spread."""
    x = np.random.default_rng(1).normal(size=16000)
    wave = np.stack([x, np.roll(x, delay)])[None]
    spec = dsp.stft(jnp.asarray(wave, jnp.float32))
    cc = np.asarray(ia.gcc_phat(spec))[0]
    lags = np.arange(-ia.MAX_LAG, ia.MAX_LAG + 1)
    assert lags[np.argmax(cc)] == delay
    assert cc.max() > 0.5 and np.sort(cc)[-2] < 0.5 * cc.max()
    if abs(delay) <= 3:  # a band's phase spread 2 pi * 500 Hz * d / 16 kHz stays < 1.2 rad
        f = np.asarray(ia.interaural_features(spec))[0]
        centre = (np.arange(16) * 32 + 15.5) * 16000 / 1023
        want = 2 * np.pi * centre * delay / 16000  # L conj(R) = |L|^2 exp(+i w delay)
        got = np.arctan2(f[32:48], f[16:32])
        err = np.angle(np.exp(1j * (got - want)))
        assert np.all(np.abs(err[:4]) < 0.1), err
        np.testing.assert_allclose(f[:4], 1.0, atol=0.05)  # one plane wave: coherent


def test_probe_features_interaural_joins_level_and_phase():
    rng = np.random.default_rng(2)
    rec = {"mixture": rng.normal(size=(7, 16, 2)),
           "mixture_interaural": rng.normal(size=(7, ia.N_FEATURES))}  # fmt: skip
    x, rows = cue_probe.probe_features("interaural", "mixture")(rec)
    assert x.shape == (7, 32 + ia.N_FEATURES)
    np.testing.assert_array_equal(x[:, :32], cue_probe.with_level(rec["mixture"]))
    np.testing.assert_array_equal(x[:, 32:], rec["mixture_interaural"])
    np.testing.assert_array_equal(rows, np.arange(7))
    with pytest.raises(ValueError, match="interaural"):
        cue_probe.probe_features("phase")
