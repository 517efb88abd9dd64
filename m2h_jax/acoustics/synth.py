"""Run-time binaural RIR synthesis from an AcousticBank, pure JAX (jit / vmap; DESIGN §3).

`binaural_rir_spectrum(bank, scene, node, heading, src) -> complex64 [2, n/2+1]` is the rfft
of the 16000-sample (1-s, periodic) binaural RIR heard at `node` facing `heading` from a
source at node `src`, so the steady-state response to a periodic 1-s clip x is exactly
`irfft(rfft(x) * H, n)` (circular convolution, DESIGN §3).

How it is built, cheaply enough for an env step (>= 5000 RIRs/s on 2 CPU cores):
* early part (every stored path p, ear e): the path's world direction is rotated into the
  head frame by the heading (h * 90 deg, counter-clockwise), looked up in the bank's HRTF
  table (octave-band gains, ear delay), multiplied with the path's band gains, and rendered
  as one FIR of `L` taps: sum_b g_b * K[q, b, :] where K[q, b] is octave band b's crossover
  filter delayed by the fractional part q/Q of the path delay (precomputed, Hann-windowed);
  the FIRs are scatter-added at their integer delays (modulo n: the RIR is periodic) into
  two time buffers, followed by one real FFT per ear;
* late tail: the scene's precomputed binaural noise-tail spectrum of the receiving room
  (unit energy per band, decaying at that room's RT60) times the pair's per-band late
  amplitude interpolated over frequency, delayed to the pair's onset by a phase ramp.

Imports only jax / numpy / chex and m2h_jax.banks: never a bake module.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np

from m2h_jax.banks import AcousticBank
from m2h_jax.constants import CLIP_SAMPLES, SAMPLE_RATE

# --------------------------------------------------------------------------------------------
# Static tables (NumPy; built once at bake time and stored in the bank)
# --------------------------------------------------------------------------------------------


def band_weights(freqs: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """[B, F] amplitude-complementary octave crossover weights (sum over bands = 1):
    linear in log2 f between adjacent band centres, flat below the first / above the last."""
    lf = np.log2(np.maximum(freqs, 1e-3))
    lc = np.log2(np.asarray(centers, np.float64))
    w = np.zeros((len(lc), len(freqs)))
    for b in range(len(lc)):
        up = np.clip((lf - lc[b - 1]) / (lc[b] - lc[b - 1]), 0, 1) if b > 0 else np.ones_like(lf)
        if b < len(lc) - 1:
            down = np.clip((lc[b + 1] - lf) / (lc[b + 1] - lc[b]), 0, 1)
        else:
            down = np.ones_like(lf)
        w[b] = np.minimum(up, down)
    return w


def band_kernel_table(
    centers: np.ndarray, length: int, phases: int, n: int = CLIP_SAMPLES, fs: int = SAMPLE_RATE
) -> np.ndarray:
    """[phases + 1, B, length] float32: band b's crossover filter delayed by length/2 + q/phases
    samples and Hann-windowed (centred on its true delay). Summed over bands it is a windowed
    sinc fractional delay."""
    f = np.fft.rfftfreq(n, 1 / fs)
    w = band_weights(f, centers)  # [B, F]
    j = np.arange(length)
    out = np.zeros((phases + 1, len(centers), length), np.float32)
    for q in range(phases + 1):
        d = length / 2 + q / phases
        h = np.fft.irfft(w * np.exp(-2j * np.pi * f * d / fs)[None, :], n, axis=-1)[:, :length]
        x = (j - d) / (length / 2)
        win = np.where(np.abs(x) < 1, 0.5 + 0.5 * np.cos(np.pi * x), 0.0)
        out[q] = h * win[None, :]
    return out


# --------------------------------------------------------------------------------------------
# Run-time synthesis (JAX)
# --------------------------------------------------------------------------------------------


def _head_lookup(bank: AcousticBank, az, el, heading):
    """HRTF table entries (gain [..., 2, B], delay [..., 2]) for world directions at a heading."""
    na, ne = bank.hrtf_delay.shape[0], bank.hrtf_delay.shape[1]
    az_h = az - jnp.asarray(heading, jnp.float32) * (jnp.pi / 2)
    ia = jnp.mod(jnp.round(az_h * (na / (2 * jnp.pi))).astype(jnp.int32), na)
    ie = jnp.clip(jnp.round((el + jnp.pi / 2) * ((ne - 1) / jnp.pi)).astype(jnp.int32), 0, ne - 1)
    return bank.hrtf_gain[ia, ie], bank.hrtf_delay[ia, ie]


def early_response(bank: AcousticBank, scene, node, heading, src) -> jnp.ndarray:
    """[2, n] float32 time-domain early part (all stored paths) of the binaural RIR."""
    n = 2 * (bank.tail_spec.shape[-1] - 1)
    nq, nb, length = bank.band_kernels.shape
    delay = bank.path_delay[scene, node, src]  # [P]
    gain = bank.path_gain[scene, node, src].astype(jnp.float32)  # [P, B]
    direc = bank.path_dir[scene, node, src].astype(jnp.float32)  # [P, 2]
    mask = bank.path_mask[scene, node, src]  # [P]
    h_gain, h_delay = _head_lookup(bank, direc[:, 0], direc[:, 1], heading)  # [P,2,B], [P,2]
    g = gain[:, None, :] * h_gain * mask[:, None, None]  # [P, 2, B]
    tau = delay[:, None] + h_delay  # [P, 2] samples
    n_int = jnp.floor(tau)
    q = jnp.round((tau - n_int) * (nq - 1)).astype(jnp.int32)
    # FIR per path and ear: sum_b g_b K[q, b]; written as a one-hot contraction, which XLA
    # turns into an efficient dot (faster on CPU than a gather followed by a reduce).
    sel = jax.nn.one_hot(q, nq, dtype=jnp.float32)[..., :, None] * g[..., None, :]
    kern = sel.reshape(-1, nq * nb) @ bank.band_kernels.reshape(nq * nb, length)  # [P*2, L]
    # Scatter-add each FIR as one contiguous window into [2, n + L], then fold the overhang
    # back to the start (the RIR is periodic with period n).
    start = jnp.mod(n_int.astype(jnp.int32) - length // 2, n)  # [P, 2]
    flat = (jnp.arange(2, dtype=jnp.int32)[None, :] * (n + length) + start).reshape(-1, 1)
    dnums = jax.lax.ScatterDimensionNumbers(
        update_window_dims=(1,), inserted_window_dims=(), scatter_dims_to_operand_dims=(0,)
    )
    buf = jax.lax.scatter_add(
        jnp.zeros(2 * (n + length), jnp.float32),
        flat,
        kern,
        dnums,
        mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS,
    ).reshape(2, n + length)
    return buf[:, :n].at[:, :length].add(buf[:, n:])


def _late_parts(bank: AcousticBank, scene, node, src, delay_spec=None):
    """(real, imag) [2, F] of the late reverberant tail's spectrum.

    The onset delay exp(-2 pi i k m / n) is the rfft of a unit impulse at sample m
    (`delay_spec`, computed alongside the early part's FFTs when given): on XLA:CPU one FFT is
    several times cheaper than 8001 sin/cos, and band shaping is a [B] x [B, F] product.
    Real arithmetic throughout (XLA's CPU complex elementwise ops are slow)."""
    f = bank.tail_spec.shape[-1]
    n = 2 * (f - 1)
    amp = jnp.sqrt(bank.late_energy[scene, node, src].astype(jnp.float32))  # [B]
    shape = amp @ bank.bin_weights  # [F]
    tail = bank.tail_spec[scene, bank.node_room[scene, node]]  # [2, F]
    if delay_spec is None:
        m = jnp.round(bank.late_onset[scene, node, src]).astype(jnp.int32)
        delay_spec = jnp.fft.rfft(jax.nn.one_hot(jnp.mod(m, n), n, dtype=jnp.float32))
    c, s = jnp.real(delay_spec) * shape, jnp.imag(delay_spec) * shape
    tr, ti = jnp.real(tail), jnp.imag(tail)
    return tr * c - ti * s, tr * s + ti * c


def late_spectrum(bank: AcousticBank, scene, node, src) -> jnp.ndarray:
    """[2, F] complex64 spectrum of the late reverberant tail."""
    re, im = _late_parts(bank, scene, node, src)
    return jax.lax.complex(re, im)


def binaural_rir_spectrum(bank: AcousticBank, scene, node, heading, src) -> jnp.ndarray:
    """complex64 [2, n/2+1]: rfft of the binaural RIR (ears: 0 left, 1 right)."""
    for x in (scene, node, heading, src):
        chex.assert_rank(x, 0)
    f = bank.tail_spec.shape[-1]
    n = 2 * (f - 1)
    m = jnp.round(bank.late_onset[scene, node, src]).astype(jnp.int32)
    impulse = jax.nn.one_hot(jnp.mod(m, n), n, dtype=jnp.float32)
    early = early_response(bank, scene, node, heading, src)
    spec = jnp.fft.rfft(jnp.concatenate([early, impulse[None]], 0), axis=-1)  # [3, F]
    re, im = _late_parts(bank, scene, node, src, delay_spec=spec[2])
    out = jax.lax.complex(jnp.real(spec[:2]) + re, jnp.imag(spec[:2]) + im)
    chex.assert_shape(out, (2, f))
    return out


def binaural_rir(bank: AcousticBank, scene, node, heading, src) -> jnp.ndarray:
    """float32 [2, n]: the periodic binaural RIR (time domain)."""
    n = 2 * (bank.tail_spec.shape[-1] - 1)
    return jnp.fft.irfft(binaural_rir_spectrum(bank, scene, node, heading, src), n, axis=-1)


def convolve_periodic(clip: jnp.ndarray, spectrum: jnp.ndarray) -> jnp.ndarray:
    """[2, n] steady-state binaural signal of a periodic clip [n]: circular convolution."""
    n = clip.shape[-1]
    chex.assert_shape(spectrum, (2, n // 2 + 1))
    return jnp.fft.irfft(jnp.fft.rfft(clip)[None, :] * spectrum, n, axis=-1)


batched_rir_spectrum = jax.jit(
    jax.vmap(binaural_rir_spectrum, in_axes=(None, 0, 0, 0, 0)), donate_argnums=()
)
