"""Audio DSP for the run half: STFT / iSTFT, network slicing, separation metrics.

Pure JAX (jit / vmap / grad friendly). Conventions follow the original Move2Hear code
(**orig**, librosa defaults of its time):

* STFT: n_fft 1023, hop 512, periodic Hann window of length 1023
  (``librosa.filters.get_window('hann', 1023, fftbins=True)``), ``center=True`` with *reflect*
  padding (librosa >= 0.10 defaults to constant padding; the original ran with reflect).
  16000 samples -> 512 bins x 32 frames. Spectrograms are ``[..., F, T]`` (librosa order);
  :func:`to_channels_last` gives the observation layout ``[F, T, C]``.
* iSTFT: librosa ``istft`` semantics (windowed overlap-add, divided by the window
  sum-square envelope, centre trimmed, cut / zero-padded to ``length``).
* Network slicing (**orig**): ``[512, 32, C] <-> [32, 32, 16C]``, channel ``c*16 + k`` holds
  frequency bins ``[32k, 32k + 32)`` of channel ``c``.
* Metrics (paper supplement "Metric Definitions"): SI-SDR (Le Roux et al. 2019, zero-mean) and
  STFT distance, both from a predicted mono magnitude combined with the ground-truth mono phase.

Because ``n_fft <= 2 * hop`` every frame spans exactly two hop-sized blocks, so framing and
overlap-add are reshapes + one shifted add (no gathers / scatters, cheap to differentiate).
"""

from __future__ import annotations

import math
from typing import Literal

import chex
import jax.numpy as jnp
import numpy as np

# The audio format lives in m2h_jax.constants; re-exported here (much code says dsp.N_BINS).
from m2h_jax.constants import CLIP_SAMPLES as N_SAMPLES  # 1-s clips (paper)
from m2h_jax.constants import HOP, N_BINS, N_FFT, WIN_LENGTH
from m2h_jax.constants import N_FRAMES as N_FRAMES
from m2h_jax.constants import SAMPLE_RATE as SAMPLE_RATE

SLICE = 32  # frequency bins per network channel slice
N_SLICES = N_BINS // SLICE  # 16
ORIG_ISTFT_N_FFT = 1022  # librosa.istft's inferred n_fft (2 * (512 - 1)), used by orig's eval


def hann_window(win_length: int = WIN_LENGTH) -> np.ndarray:
    """Periodic Hann window (``scipy.signal.get_window('hann', n, fftbins=True)``)."""
    n = np.arange(win_length, dtype=np.float64)
    return (0.5 - 0.5 * np.cos(2.0 * np.pi * n / win_length)).astype(np.float32)


def _padded_window(n_fft: int, win_length: int) -> np.ndarray:
    """Window centred in an ``n_fft`` frame (librosa ``pad_center``)."""
    w = hann_window(win_length)
    lpad = (n_fft - win_length) // 2
    return np.pad(w, (lpad, n_fft - win_length - lpad))


def stft(
    x: chex.Array, n_fft: int = N_FFT, hop: int = HOP, win_length: int = WIN_LENGTH
) -> chex.Array:
    """Complex STFT ``[..., N] -> [..., n_fft//2+1, 1 + N//hop]`` (librosa, center, reflect)."""
    assert n_fft <= 2 * hop, "framing by two hop-blocks needs n_fft <= 2 * hop"
    n = x.shape[-1]
    n_frames = 1 + n // hop
    pad = n_fft // 2
    xp = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(pad, pad)], mode="reflect")
    # Frames start at t*hop; cut (n_frames+1) hop-blocks (zero-extend if short).
    need = (n_frames + 1) * hop
    extra = need - xp.shape[-1]
    if extra > 0:
        xp = jnp.pad(xp, [(0, 0)] * (x.ndim - 1) + [(0, extra)])
    blocks = xp[..., :need].reshape(*x.shape[:-1], n_frames + 1, hop)
    frames = jnp.concatenate([blocks[..., :-1, :], blocks[..., 1:, :]], axis=-1)[..., :n_fft]
    win = jnp.asarray(_padded_window(n_fft, win_length))
    spec = jnp.fft.rfft(frames * win, n=n_fft, axis=-1)  # [..., T, F]
    return jnp.swapaxes(spec, -1, -2)


def istft(
    spec: chex.Array,
    length: int = N_SAMPLES,
    n_fft: int = N_FFT,
    hop: int = HOP,
    win_length: int | None = None,
) -> chex.Array:
    """Inverse STFT ``[..., F, T] -> [..., length]`` with librosa ``istft(center=True)`` semantics.

    ``n_fft=ORIG_ISTFT_N_FFT`` (1022, window 1022) reproduces the original evaluation, which called
    ``librosa.istft`` without ``n_fft`` on 512-bin spectrograms.
    """
    assert n_fft <= 2 * hop, "overlap-add by two hop-blocks needs n_fft <= 2 * hop"
    win_length = n_fft if win_length is None else win_length
    n_frames = spec.shape[-1]
    batch = spec.shape[:-2]
    win = _padded_window(n_fft, win_length)
    frames = jnp.fft.irfft(jnp.swapaxes(spec, -1, -2), n=n_fft, axis=-1) * jnp.asarray(win)
    frames = jnp.pad(frames, [(0, 0)] * (frames.ndim - 1) + [(0, 2 * hop - n_fft)])
    halves = frames.reshape(*batch, n_frames, 2, hop)
    zero = jnp.zeros((*batch, 1, hop), frames.dtype)
    y = jnp.concatenate([halves[..., 0, :], zero], -2) + jnp.concatenate(
        [zero, halves[..., 1, :]], -2
    )
    y = y.reshape(*batch, (n_frames + 1) * hop)
    # Window sum-square envelope: a static NumPy constant of the same overlap-add.
    wsq = np.pad(win.astype(np.float64) ** 2, (0, 2 * hop - n_fft)).reshape(2, hop)
    env = np.zeros((n_frames + 1, hop))
    env[:-1] += wsq[0]
    env[1:] += wsq[1]
    env = env.reshape(-1)
    tiny = np.finfo(np.float32).tiny
    inv_env = np.where(env > tiny, 1.0 / np.maximum(env, tiny), 1.0).astype(np.float32)
    y = y * jnp.asarray(inv_env)
    start = n_fft // 2
    y = y[..., start : start + length]
    short = length - y.shape[-1]
    if short > 0:
        y = jnp.pad(y, [(0, 0)] * len(batch) + [(0, short)])
    return y


def magphase(spec: chex.Array) -> tuple[chex.Array, chex.Array]:
    """(magnitude, phase angle) of a complex spectrogram."""
    return jnp.abs(spec), jnp.angle(spec)


def polar(mag: chex.Array, phase: chex.Array) -> chex.Array:
    """Complex spectrogram from magnitude and phase."""
    return mag * jnp.exp(1j * phase.astype(jnp.float32)).astype(jnp.complex64)


def wave_from_magnitude(mag: chex.Array, phase: chex.Array) -> np.ndarray:
    """The waveform of a magnitude spectrogram heard with a given phase, iSTFT(polar(mag,
    phase)), on the host. With the GT mono phase this is how the paper's evaluation turns
    f_M's / f_R's estimate (M~, M'') and the true target M^G into audio (SI-SDR, WAVs)."""
    return np.asarray(istft(polar(mag, phase)))


def log1p_mag(spec: chex.Array) -> chex.Array:
    """``log(1 + |S|)``, the networks' input contrast (paper supplement, "Audio Spectrogram")."""
    return jnp.log1p(jnp.abs(spec))


def to_channels_last(spec: chex.Array) -> chex.Array:
    """``[..., C, F, T] -> [..., F, T, C]`` (observation layout)."""
    return jnp.moveaxis(spec, -3, -1)


def slice_freq(x: chex.Array, slice_bins: int = SLICE) -> chex.Array:
    """Network slicing ``[..., F, T, C] -> [..., F/s, T, (F/s)*C]`` (**orig** channel order).

    Output channel ``c * n + k`` (n = F/s slices) holds bins ``[s*k, s*k + s)`` of channel ``c``.
    With the defaults ``[512, 32, C] -> [32, 32, 16C]``.
    """
    *b, f, t, c = x.shape
    n = f // slice_bins
    chex.assert_equal(n * slice_bins, f)
    y = x.reshape(*b, n, slice_bins, t, c)  # [..., k, s, T, c]
    y = jnp.moveaxis(y, -4, -1)  # [..., s, T, c, k]
    return y.reshape(*b, slice_bins, t, c * n)


def unslice_freq(y: chex.Array, n_slices: int = N_SLICES) -> chex.Array:
    """Inverse of :func:`slice_freq`: ``[..., s, T, n*C] -> [..., n*s, T, C]``."""
    *b, s, t, cn = y.shape
    c = cn // n_slices
    chex.assert_equal(c * n_slices, cn)
    x = y.reshape(*b, s, t, c, n_slices)
    x = jnp.moveaxis(x, -1, -4)  # [..., k, s, T, c]
    return x.reshape(*b, n_slices * s, t, c)


def si_sdr(estimate: chex.Array, reference: chex.Array, eps: float = 1e-8) -> chex.Array:
    """Scale-invariant SDR in dB over the last axis (Le Roux et al. 2019; zero-mean signals).

    Same formula as the original's nussl-derived ``scale_bss_eval``: alpha = <s, s^> / ||s||^2,
    SI-SDR = 10 log10(||alpha s||^2 / ||s^ - alpha s||^2). Returns ``[...]``.
    """
    chex.assert_equal_shape([estimate, reference])
    est = estimate - jnp.mean(estimate, axis=-1, keepdims=True)
    ref = reference - jnp.mean(reference, axis=-1, keepdims=True)
    ref_energy = jnp.sum(ref * ref, axis=-1, keepdims=True)
    alpha = jnp.sum(ref * est, axis=-1, keepdims=True) / (ref_energy + eps)
    target = alpha * ref
    noise = est - target
    num = jnp.sum(target * target, axis=-1)
    den = jnp.sum(noise * noise, axis=-1)
    return 10.0 * (jnp.log10(num + eps) - jnp.log10(den + eps))


StftDistanceKind = Literal["paper", "orig"]


def stft_distance(
    pred_mag: chex.Array,
    gt_mag: chex.Array,
    gt_phase: chex.Array,
    kind: StftDistanceKind = "paper",
) -> chex.Array:
    """STFT distance between predicted and GT complex mono spectrograms ``[..., F, T] -> [...]``.

    Both spectrograms carry the GT phase (paper), so the complex difference is
    ``(pred_mag - gt_mag) * exp(i phase)``.
    * ``"paper"``: the supplement's Euclidean norm ``||M''^G - M^G||_2`` (Frobenius).
    * ``"orig"``: the original code's ``STFT_L2_distance`` (which produced the paper's tables):
      the mean over the 2*F*T real/imag components of the squared difference.
    """
    chex.assert_equal_shape([pred_mag, gt_mag, gt_phase])
    diff = polar(pred_mag, gt_phase) - polar(gt_mag, gt_phase)
    sq = jnp.real(diff) ** 2 + jnp.imag(diff) ** 2
    total = jnp.sum(sq, axis=(-2, -1))
    if kind == "paper":
        return jnp.sqrt(total)
    if kind == "orig":
        return total / (2.0 * math.prod(pred_mag.shape[-2:]))
    raise ValueError(f"unknown STFT distance kind {kind!r}")


def separation_metrics(
    pred_mag: chex.Array,
    gt_mag: chex.Array,
    gt_phase: chex.Array,
    length: int = N_SAMPLES,
    istft_n_fft: int = N_FFT,
    stft_kind: StftDistanceKind = "paper",
) -> dict[str, chex.Array]:
    """Per-example ``{"si_sdr", "stft_distance"}`` for mono ``[..., F, T]`` magnitudes.

    Waveforms come from the iSTFT (to ``length`` samples) of each magnitude combined with the GT
    mono phase, as in the paper's evaluation. ``istft_n_fft=ORIG_ISTFT_N_FFT`` matches orig.
    """
    est = istft(polar(pred_mag, gt_phase), length=length, n_fft=istft_n_fft)
    ref = istft(polar(gt_mag, gt_phase), length=length, n_fft=istft_n_fft)
    return {
        "si_sdr": si_sdr(est, ref),
        "stft_distance": stft_distance(pred_mag, gt_mag, gt_phase, kind=stft_kind),
    }
