"""m2h_jax.dsp against librosa (STFT / iSTFT), NumPy (slicing) and fast_bss_eval (SI-SDR)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from m2h_jax import dsp

librosa = pytest.importorskip("librosa")
# Its NumPy backend directly: the top-level dispatcher breaks when torch is not installed.
fbe_numpy = pytest.importorskip("fast_bss_eval.numpy")


def _signals(n: int = 3, seed: int = 0) -> np.ndarray:
    """Random noise plus 'real-ish' harmonic + noise signals, float32 [n+1, 16000]."""
    rng = np.random.default_rng(seed)
    t = np.arange(dsp.N_SAMPLES) / dsp.SAMPLE_RATE
    harm = sum(np.sin(2 * np.pi * 220 * h * t + h) / h for h in range(1, 8))
    harm = harm * (0.5 + 0.5 * np.sin(2 * np.pi * 3 * t)) + 0.05 * rng.standard_normal(t.size)
    noise = rng.standard_normal((n, dsp.N_SAMPLES))
    return np.concatenate([harm[None], noise]).astype(np.float32)


def _rel_close(ours: np.ndarray, ref: np.ndarray, tol: float = 1e-4) -> None:
    np.testing.assert_allclose(ours, ref, rtol=tol, atol=tol * np.abs(ref).max())


def test_stft_matches_librosa() -> None:
    x = _signals()
    ours = np.asarray(jax.jit(dsp.stft)(x))
    assert ours.shape == (4, dsp.N_BINS, dsp.N_FRAMES) == (4, 512, 32)
    ref = librosa.stft(
        x.astype(np.float64), n_fft=1023, hop_length=512, win_length=1023, window="hann",
        center=True, pad_mode="reflect",
    )
    _rel_close(ours, ref)


def test_window_is_librosa_periodic_hann() -> None:
    np.testing.assert_allclose(
        dsp.hann_window(1023), librosa.filters.get_window("hann", 1023, fftbins=True), atol=1e-7
    )


@pytest.mark.parametrize("n_fft", [dsp.N_FFT, dsp.ORIG_ISTFT_N_FFT])
def test_istft_matches_librosa(n_fft: int) -> None:
    x = _signals(n=1)
    spec = librosa.stft(x.astype(np.float64), n_fft=1023, hop_length=512, pad_mode="reflect")
    # Perturb magnitudes so the iSTFT is not just a round trip.
    spec = spec * (1.0 + 0.3 * np.random.default_rng(1).random(spec.shape))
    ours = np.asarray(jax.jit(lambda s: dsp.istft(s, n_fft=n_fft))(spec.astype(np.complex64)))
    ref = librosa.istft(spec, hop_length=512, n_fft=n_fft, window="hann", center=True, length=16000)
    assert ours.shape == (2, 16000)
    _rel_close(ours, ref)


def test_stft_istft_round_trip() -> None:
    x = _signals(n=1)
    y = np.asarray(dsp.istft(dsp.stft(x)))
    _rel_close(y, x)


def test_slicing_layout_and_round_trip() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal((5, 512, 32, 2)).astype(np.float32)
    ref = np.empty((5, 32, 32, 32), np.float32)  # hand-written orig layout
    for c in range(2):
        for k in range(16):
            ref[..., c * 16 + k] = x[:, 32 * k : 32 * k + 32, :, c]
    sliced = np.asarray(jax.jit(dsp.slice_freq)(x))
    np.testing.assert_array_equal(sliced, ref)
    np.testing.assert_array_equal(np.asarray(dsp.unslice_freq(jnp.asarray(ref))), x)
    mono = x[0, :, :, :1]  # unbatched mono
    assert dsp.slice_freq(mono).shape == (32, 32, 16)
    np.testing.assert_array_equal(np.asarray(dsp.unslice_freq(dsp.slice_freq(mono))), mono)


def _bss_si_sdr(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return fbe_numpy.si_sdr(ref.astype(np.float64), est.astype(np.float64), zero_mean=True)


def test_si_sdr_matches_fast_bss_eval_and_is_scale_invariant() -> None:
    rng = np.random.default_rng(2)
    ref = _signals(n=3) + 0.3  # non-zero mean exercises the mean removal
    est = ref + rng.uniform(0.05, 2.0, (4, 1)) * rng.standard_normal(ref.shape)
    est[0] = 0.7 * ref[0] + 0.2 * np.roll(ref[0], 40)  # echo-like distortion
    est = est.astype(np.float32)
    ours = np.asarray(jax.jit(dsp.si_sdr)(est, ref))
    np.testing.assert_allclose(ours, _bss_si_sdr(est, ref), atol=0.01)
    scaled = np.asarray(dsp.si_sdr(est * np.float32(-3.7), ref))
    np.testing.assert_allclose(scaled, ours, atol=0.01)
    np.testing.assert_allclose(np.asarray(dsp.si_sdr(est, ref * 0.01)), ours, atol=0.01)


def test_separation_metrics_mono_with_gt_phase() -> None:
    x = _signals(n=2)
    spec = np.asarray(dsp.stft(x))
    gt_mag, gt_phase = np.abs(spec), np.angle(spec)
    rng = np.random.default_rng(3)
    pred_mag = gt_mag * rng.uniform(0.5, 1.5, gt_mag.shape).astype(np.float32)
    m = jax.jit(dsp.separation_metrics)(pred_mag, gt_mag, gt_phase)
    assert m["si_sdr"].shape == m["stft_distance"].shape == (3,)
    est = librosa.istft(pred_mag * np.exp(1j * gt_phase), hop_length=512, n_fft=1023, length=16000)
    ref = librosa.istft(gt_mag * np.exp(1j * gt_phase), hop_length=512, n_fft=1023, length=16000)
    np.testing.assert_allclose(np.asarray(m["si_sdr"]), _bss_si_sdr(est, ref), atol=0.01)
    np.testing.assert_allclose(
        np.asarray(m["stft_distance"]),
        np.linalg.norm((pred_mag - gt_mag).reshape(3, -1), axis=-1), rtol=1e-4,
    )
    orig = dsp.stft_distance(pred_mag, gt_mag, gt_phase, kind="orig")
    np.testing.assert_allclose(
        np.asarray(orig), np.mean((pred_mag - gt_mag) ** 2, axis=(-2, -1)) / 2, rtol=1e-4
    )
    perfect = dsp.separation_metrics(gt_mag, gt_mag, gt_phase)
    assert np.all(np.asarray(perfect["si_sdr"]) > 60)
    np.testing.assert_allclose(np.asarray(perfect["stft_distance"]), 0.0, atol=1e-6)
