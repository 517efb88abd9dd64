"""Figures and listening outputs for trained separators (driver side, not jitted)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from m2h_jax import dsp
from m2h_jax.constants import TARGET_RMS
from m2h_jax.errors import replacing
from m2h_jax.runlog import atomic_write_wav

SR = 16000


def wave_from_magnitude(mag: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """The waveform of a magnitude spectrogram heard with a given phase:
    iSTFT(polar(mag, phase)). With the GT mono phase this is how the paper's evaluation turns
    f_M's / f_R's estimate (M~, M'') and the true target M^G into audio (SI-SDR, WAVs)."""
    return np.asarray(dsp.istft(dsp.polar(mag, phase)))


def _write_wav(path: Path, x: np.ndarray) -> None:
    peak = float(np.max(np.abs(x))) or 1.0
    atomic_write_wav(path, (0.9 * x / peak).astype(np.float32), SR)


def save_separation_samples(folder: Path, batch, mono_pred, n: int) -> dict:
    """PNG of |mixture| / predicted M~ / true M^G for `n` examples, and their WAVs (GT phase).

    The mixture WAV is the binaural mixture's mean channel with the GT mono phase, as heard
    by a passive listener; predicted and true use the GT mono phase (paper's evaluation).
    """
    # deferred: selecting matplotlib's Agg backend and loading pyplot are side effects of
    # drawing, not of importing this module (the trainers import it)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    mix = np.asarray(batch.mix_bin_mag).mean(-1)
    mix = mix * TARGET_RMS / np.sqrt(np.mean(mix**2, axis=(-2, -1), keepdims=True))  # GT convention
    gt = np.asarray(batch.target_mono_mag)
    phase = np.asarray(batch.target_mono_phase)
    pred = np.asarray(mono_pred)
    n = min(n, len(gt))
    fig, axes = plt.subplots(n, 3, figsize=(11, 2.6 * n), squeeze=False)
    metrics = np.asarray(
        dsp.si_sdr(
            np.asarray(dsp.istft(dsp.polar(pred, phase))),
            np.asarray(dsp.istft(dsp.polar(gt, phase))),
        )
    )
    base = np.asarray(
        dsp.si_sdr(
            np.asarray(dsp.istft(dsp.polar(mix, phase))),
            np.asarray(dsp.istft(dsp.polar(gt, phase))),
        )
    )
    wavs = []
    for i in range(n):
        cls = int(np.asarray(batch.target_class)[i])
        for j, (name, m) in enumerate(
            (("mixture (mean ear)", mix[i]), ("predicted M~", pred[i]), ("true M^G", gt[i]))
        ):
            ax = axes[i, j]
            ax.imshow(
                np.log1p(m),
                origin="lower",
                aspect="auto",
                cmap="magma",
                extent=(0, 1, 0, SR / 2000),
            )
            extra = ""
            if j == 0:
                extra = f"  SI-SDR {base[i]:.1f} dB"
            elif j == 1:
                extra = f"  SI-SDR {metrics[i]:.1f} dB"
            ax.set_title(f"#{i} class {cls}: {name}{extra}", fontsize=8)
            ax.set_xlabel("time (s)", fontsize=7)
            ax.set_ylabel("kHz", fontsize=7)
        for name, m in (("mixture", mix[i]), ("predicted", pred[i]), ("true", gt[i])):
            p = folder / f"sample{i}_{name}.wav"
            _write_wav(p, wave_from_magnitude(m, phase[i]))
            wavs.append(str(p))
    fig.tight_layout()
    png = folder / "spectrograms.png"
    with replacing(png, "writing a figure") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return {
        "png": str(png),
        "wavs": wavs,
        "si_sdr": metrics[:n].tolist(),
        "mixture_si_sdr": base[:n].tolist(),
    }
