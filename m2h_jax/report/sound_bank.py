"""The sound bank's preview sheet (`python -m m2h_jax.bake sounds preview`, from
m2h_jax.sounds.preview): the chosen clips of every class as WAVs and one PNG of their
spectrograms."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from m2h_jax.report.media import pair_gain, write_wav
from m2h_jax.report.plots import save_figure

FULL_SCALE = 0.999  # a WAV's peak at "full scale" (write_wav refuses what would clip)


@dataclass(frozen=True)
class PreviewRow:
    """One class of the sheet: its clips (1-s waveforms) and each clip's sub-kind tag."""

    cls: int
    name: str
    clips: list[np.ndarray]
    tags: list[str]


def save_clip_sheet(out: str | Path, rows: list[PreviewRow], sr: int, per_class: int) -> Path:
    """`class<c>_<name>_<j>_<tag>.wav` per clip (at 1/4 of its scale, lowered where that would
    clip) and spectrograms.png: one row per class, `per_class` columns."""
    out = Path(out)
    fig = Figure(figsize=(3.2 * per_class, 1.9 * len(rows)))
    axes = fig.subplots(len(rows), per_class, squeeze=False)
    for row, r in enumerate(rows):
        for j, (clip, tag) in enumerate(zip(r.clips, r.tags, strict=True)):
            gain = min(1 / 4, pair_gain(clip, peak=FULL_SCALE))
            write_wav(out / f"class{r.cls:02d}_{r.name}_{j}_{tag}.wav", clip, gain, sr)
            ax = axes[row][j]
            ax.specgram(clip, NFFT=512, Fs=sr, noverlap=384, cmap="magma", vmin=-90)
            ax.set_title(f"{r.cls}: {r.name[:22]} | {tag[:18]}", fontsize=7)
            ax.set_ylim(0, 8000)
            ax.tick_params(labelsize=5)
        for j in range(len(r.clips), per_class):
            axes[row][j].axis("off")
    fig.tight_layout()
    return save_figure(fig, out / "spectrograms.png", 110)
