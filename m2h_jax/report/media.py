"""Listenable and visual outputs of one evaluated episode (paper Fig. 5 / supplementary video).

:func:`save_episode_media` writes, for one :class:`EpisodeRecord`:

* ``<prefix>_mix_start.wav`` / ``<prefix>_mix_end.wav``: the binaural mixture heard at the
  start and final pose (stereo, 16 kHz);
* ``<prefix>_pred.wav`` / ``<prefix>_target.wav``: the final prediction M''_T and the true
  target M^G as waveforms (iSTFT with the GT mono phase, as the paper's evaluation: the
  engine computes them, :func:`m2h_jax.dsp.wave_from_magnitude`);
* ``<prefix>_trajectory.png``: top-down plan with the sources (target starred), the path with
  heading arrows, and each pose coloured by that step's SI-SDR;
* ``<prefix>_views.gif`` (when the record has views): the egocentric RGB per step, captioned
  with the step and SI-SDR;
* ``<prefix>_views_strip.png`` (when the record has views): the same frames as one static
  contact sheet (rows of up to 7), for the episode viewer (:mod:`m2h_jax.report.viewer`).

WAV scaling: one gain per *pair* (start/end mixtures share one, prediction/target share one),
``0.9 / peak`` over both files and channels, so loudness differences inside a pair (moving
toward the target; an over- or under-scaled prediction) stay audible and nothing clips. The
gains are returned, so ``wav = gain * signal`` up to 16-bit quantisation. `write_wav` is the
package's one WAV writer (pretraining's samples and the acoustics preview use it too).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from PIL import Image, ImageDraw

from m2h_jax.config.catalog import class_names as all_class_names
from m2h_jax.constants import SAMPLE_RATE
from m2h_jax.errors import replacing
from m2h_jax.files import atomic_write_wav
from m2h_jax.report.plots import new_figure, save_figure
from m2h_jax.report.scene import draw_floorplan
from m2h_jax.world.floorplan import floorplan_from_arrays

PEAK = 0.9
HEADING_XY = np.array([(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)])  # h = 0..3 (+x, +y, ..)
_FLOORPLAN_KEYS = (
    "footprint",
    "wall_height",
    "walls",
    "wall_material",
    "wall_mask",
    "boxes",
    "box_material",
    "box_kind",
    "box_mask",
    "rooms",
    "room_mask",
    "room_material",
    "doors",
    "door_mask",
)


@dataclass
class EpisodeRecord:
    """What the evaluation keeps of one episode for media. Source 0 is the target (env).

    scene; nodes / headings [T+1] (pose after each step, step 0 = start); src_nodes /
    src_classes [k]; si_sdr_per_step [T+1]; mix_start / mix_end [2, 16000] binaural
    waveforms; pred_wave / target_wave [16000] (the final M''_T and M^G heard with the GT
    mono phase); views [T+1, H, W, 3] uint8 or None.
    """

    scene: int
    nodes: np.ndarray
    headings: np.ndarray
    src_nodes: np.ndarray
    src_classes: np.ndarray
    si_sdr_per_step: np.ndarray
    mix_start: np.ndarray
    mix_end: np.ndarray
    pred_wave: np.ndarray
    target_wave: np.ndarray
    views: np.ndarray | None = None

    def __post_init__(self) -> None:
        steps = len(np.asarray(self.nodes))
        for name in ("headings", "si_sdr_per_step"):
            if len(np.asarray(getattr(self, name))) != steps:
                raise ValueError(f"EpisodeRecord: {name} has not len(nodes) = {steps} entries")
        if len(np.asarray(self.src_nodes)) != len(np.asarray(self.src_classes)):
            raise ValueError("EpisodeRecord: src_nodes and src_classes differ in length")
        for name in ("mix_start", "mix_end"):
            if np.asarray(getattr(self, name)).ndim != 2 or np.shape(getattr(self, name))[0] != 2:
                raise ValueError(f"EpisodeRecord: {name} must be [2, samples]")
        if np.ndim(self.pred_wave) != 1 or np.shape(self.pred_wave) != np.shape(self.target_wave):
            raise ValueError("EpisodeRecord: pred_wave and target_wave must be [samples] alike")
        if self.views is not None and len(np.asarray(self.views)) != steps:
            raise ValueError(f"EpisodeRecord: views must have {steps} frames")

    @property
    def num_steps(self) -> int:
        """T (the record holds T+1 poses)."""
        return len(np.asarray(self.nodes)) - 1


@dataclass(frozen=True)
class EpisodeMedia:
    """Paths written by :func:`save_episode_media` and the WAV gains (wav = gain * signal)."""

    mix_start_wav: Path
    mix_end_wav: Path
    pred_wav: Path
    target_wav: Path
    trajectory_png: Path
    views_gif: Path | None
    mix_gain: float
    target_gain: float
    views_strip: Path | None = None

    def as_dict(self) -> dict[str, Any]:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in self.__dict__.items()}


def pair_gain(*signals: np.ndarray, peak: float = PEAK) -> float:
    """One gain bringing the largest |sample| of all ``signals`` to ``peak`` (1 if silent)."""
    top = max(float(np.max(np.abs(s))) if np.size(s) else 0.0 for s in signals)
    return peak / top if top > 0 else 1.0


def write_wav(path: str | Path, x: np.ndarray, gain: float = 1.0,
              rate: int = SAMPLE_RATE) -> Path:
    """16-bit WAV (16 kHz unless `rate`) of ``gain * x`` (``[N]`` mono or ``[C, N]``), written
    atomically; a signal that would clip is refused (ValueError): choose the gain."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    y = np.asarray(x, np.float64) * gain
    if y.ndim == 2:
        y = y.T  # soundfile wants [frames, channels]
    if np.max(np.abs(y), initial=0.0) > 1.0:
        raise ValueError(f"write_wav: {path.name} would clip (peak {np.max(np.abs(y)):.3f})")
    return atomic_write_wav(path, y.astype(np.float32), rate)


def scene_floorplan(scenes: Any, scene: int, room_kinds: Sequence[str] | None = None):
    """The :class:`~m2h_jax.world.floorplan.Floorplan` of one scene of a SceneBank; the room
    kinds (kitchen, bedroom, ...) live in the bank's metadata, not its arrays."""
    return floorplan_from_arrays(
        {k: np.asarray(getattr(scenes, k))[scene] for k in _FLOORPLAN_KEYS},
        list(room_kinds) if room_kinds is not None else None,
    )


def _class_names(names: Sequence[str] | None) -> Sequence[str]:
    return names if names is not None else all_class_names()


def _draw_sources(ax, node_xy: np.ndarray, src: np.ndarray, cls: np.ndarray,
                  names: Sequence[str]) -> None:  # fmt: skip
    """The sources on the plan: the target (source 0) a red star, distractors blue crosses,
    each labelled with its class name toward the plan's centre."""
    for i, (n, c) in enumerate(zip(src, cls)):
        x, y = node_xy[int(n)]
        target = i == 0
        ax.scatter(
            [x],
            [y],
            s=260 if target else 120,
            marker="*" if target else "X",
            c="tab:red" if target else "tab:blue",
            edgecolors="k",
            zorder=6,
            label="target" if target else ("distractor" if i == 1 else None),
        )
        label = names[int(c)] if 0 <= int(c) < len(names) else f"class {int(c)}"
        right = x > node_xy[:, 0].mean()  # label toward the plan's centre
        ax.annotate(
            ("target: " if target else "") + label,
            (x, y),
            xytext=(-6 if right else 6, 6),
            textcoords="offset points",
            ha="right" if right else "left",
            fontsize=8,
            zorder=7,
            color="tab:red" if target else "tab:blue",
        )


def _draw_path(ax, xy: np.ndarray, heads: np.ndarray, sdr: np.ndarray):
    """The agent's path through the poses `xy` [T+1, 2] with heading arrows, each pose
    coloured by its step's SI-SDR, start and end marked; returns the poses' scatter (for the
    colour bar)."""
    ax.plot(xy[:, 0], xy[:, 1], color="0.3", lw=1.2, zorder=4)
    d = HEADING_XY[heads] * 0.35
    ax.quiver(
        xy[:, 0],
        xy[:, 1],
        d[:, 0],
        d[:, 1],
        angles="xy",
        scale_units="xy",
        scale=1,
        width=0.004,
        color="0.2",
        zorder=5,
    )
    lo, hi = float(np.min(sdr)), float(np.max(sdr))
    if hi - lo < 1.0:  # a (nearly) constant SI-SDR gets a 1-dB colour range, not a 1e-3 one
        lo, hi = (lo + hi) / 2 - 0.5, (lo + hi) / 2 + 0.5
    pts = ax.scatter(
        xy[:, 0], xy[:, 1], c=sdr, cmap="viridis", vmin=lo, vmax=hi, s=45, edgecolors="k",
        linewidths=0.5, zorder=6,
    )  # fmt: skip
    ax.annotate("start", xy[0], xytext=(-8, -12), textcoords="offset points", fontsize=8)
    ax.annotate("end", xy[-1], xytext=(-8, 8), textcoords="offset points", fontsize=8)
    return pts


def save_trajectory_png(
    path: str | Path,
    record: EpisodeRecord,
    scenes: Any,
    class_names: Sequence[str] | None = None,
    title: str = "",
    size: tuple[float, float] = (8.0, 7.0),
    dpi: int = 100,
    room_kinds: Sequence[str] | None = None,
) -> Path:
    """Top-down plan of the episode (as Fig. 5): sources (target = red star, distractors =
    blue crosses, with class names), the path with heading arrows, and every pose coloured by
    its step's SI-SDR (colour bar). `room_kinds`: the scene's room labels (bank metadata)."""
    names = _class_names(class_names)
    s = int(record.scene)
    n_valid = int(np.asarray(scenes.num_nodes)[s])
    node_xy = np.asarray(scenes.node_xy)[s, :n_valid]
    next_node = np.asarray(scenes.next_node)[s, :n_valid]
    fig = new_figure(size)
    ax = fig.add_subplot()
    draw_floorplan(ax, scene_floorplan(scenes, s, room_kinds), node_xy, next_node)
    _draw_sources(ax, node_xy, np.asarray(record.src_nodes), np.asarray(record.src_classes),
                  names)  # fmt: skip
    nodes = np.asarray(record.nodes).astype(int)
    heads = np.asarray(record.headings).astype(int) % 4
    sdr = np.asarray(record.si_sdr_per_step, np.float64)
    pts = _draw_path(ax, node_xy[nodes], heads, sdr)
    fig.colorbar(pts, cax=ax.inset_axes((1.02, 0.0, 0.03, 1.0)), label="SI-SDR (dB) at step")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(
        title or f"scene {s}: SI-SDR {sdr[0]:.2f} → {sdr[-1]:.2f} dB over {record.num_steps} steps"
    )
    return save_figure(fig, path, dpi)


def save_views_gif(
    path: str | Path,
    views: np.ndarray,
    si_sdr_per_step: np.ndarray,
    min_width: int = 256,
    frame_ms: int = 400,
) -> Path:
    """Animated GIF of the egocentric views [T+1, H, W, 3] (supplementary video), upscaled
    (nearest) to at least ``min_width`` pixels, each captioned "step t  SI-SDR x dB"."""
    v = np.asarray(views)
    if v.ndim != 4 or v.shape[-1] != 3:
        raise ValueError(f"save_views_gif: views must be [T+1, H, W, 3], got {v.shape}")
    sdr = np.asarray(si_sdr_per_step, np.float64)
    scale = max(1, -(-min_width // v.shape[2]))
    w, h = v.shape[2] * scale, v.shape[1] * scale
    bar = 18
    frames = []
    for t, img in enumerate(v.astype(np.uint8)):
        frame = Image.new("RGB", (w, h + bar), "black")
        frame.paste(Image.fromarray(img).resize((w, h), Image.NEAREST), (0, 0))
        ImageDraw.Draw(frame).text((4, h + 3), f"step {t}  SI-SDR {sdr[t]:.2f} dB", fill="white")
        frames.append(frame)
    with replacing(path, "writing a GIF") as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                       duration=frame_ms, loop=0)  # fmt: skip
    return Path(path)


def save_views_strip(
    path: str | Path,
    views: np.ndarray,
    si_sdr_per_step: np.ndarray,
    per_row: int = 7,
    frame_width: int = 96,
) -> Path:
    """The egocentric views [T+1, H, W, 3] as one PNG: rows of ``per_row`` frames, each
    upscaled (nearest) to at least ``frame_width`` pixels and captioned "t: x dB"."""
    v = np.asarray(views)
    if v.ndim != 4 or v.shape[-1] != 3:
        raise ValueError(f"save_views_strip: views must be [T+1, H, W, 3], got {v.shape}")
    sdr = np.asarray(si_sdr_per_step, np.float64)
    scale = max(1, -(-frame_width // v.shape[2]))
    w, h, bar, gap = v.shape[2] * scale, v.shape[1] * scale, 14, 2
    cols = min(per_row, len(v))
    rows = -(-len(v) // cols)
    sheet = Image.new("RGB", (cols * (w + gap) - gap, rows * (h + bar + gap) - gap), "white")
    draw = ImageDraw.Draw(sheet)
    for t, img in enumerate(v.astype(np.uint8)):
        x, y = (t % cols) * (w + gap), (t // cols) * (h + bar + gap)
        sheet.paste(Image.fromarray(img).resize((w, h), Image.NEAREST), (x, y))
        draw.rectangle((x, y + h, x + w - 1, y + h + bar - 1), fill="black")
        draw.text((x + 3, y + h + 1), f"{t}: {sdr[t]:.1f} dB", fill="white")
    with replacing(path, "writing a contact sheet") as tmp:
        sheet.save(tmp, format="PNG")
    return Path(path)


def save_episode_media(
    folder: str | Path,
    record: EpisodeRecord,
    scenes: Any,
    prefix: str = "episode",
    class_names: Sequence[str] | None = None,
    gif: bool = True,
    room_kinds: Sequence[Sequence[str]] | None = None,
) -> EpisodeMedia:
    """Write the WAVs, trajectory PNG and (with views and ``gif``) the views' GIF and contact
    sheet of one episode (module docstring).

    ``scenes`` is a :class:`~m2h_jax.banks.SceneBank` (NumPy or device arrays); ``room_kinds``
    its metadata's per-scene room labels.
    """
    folder = Path(folder)
    mix_gain = pair_gain(record.mix_start, record.mix_end)
    pred, true = np.asarray(record.pred_wave), np.asarray(record.target_wave)
    target_gain = pair_gain(pred, true)
    gif_path, strip_path = None, None
    if gif and record.views is not None:
        gif_path = save_views_gif(
            folder / f"{prefix}_views.gif", record.views, record.si_sdr_per_step
        )
        strip_path = save_views_strip(
            folder / f"{prefix}_views_strip.png", record.views, record.si_sdr_per_step
        )
    return EpisodeMedia(
        mix_start_wav=write_wav(folder / f"{prefix}_mix_start.wav", record.mix_start, mix_gain),
        mix_end_wav=write_wav(folder / f"{prefix}_mix_end.wav", record.mix_end, mix_gain),
        pred_wav=write_wav(folder / f"{prefix}_pred.wav", pred, target_gain),
        target_wav=write_wav(folder / f"{prefix}_target.wav", true, target_gain),
        trajectory_png=save_trajectory_png(
            folder / f"{prefix}_trajectory.png",
            record,
            scenes,
            class_names,
            room_kinds=None if room_kinds is None else room_kinds[int(record.scene)],
        ),
        views_gif=gif_path,
        mix_gain=mix_gain,
        target_gain=target_gain,
        views_strip=strip_path,
    )


@dataclass(frozen=True)
class SeparationSamples:
    """Pretraining's val examples as the driver leaves them (m2h_jax.training.separators):
    magnitudes [n, F, T'] of the mixture (mean ear, scaled like M^G), of f_M's M~ and of the
    true M^G, each heard with the GT mono phase (`waves`: name -> [n, 16000]), the target
    classes [n], and the SI-SDR [n] of M~ and of the mixture."""

    mix: np.ndarray
    pred: np.ndarray
    true: np.ndarray
    waves: dict[str, np.ndarray]  # "mixture", "predicted", "true"
    classes: np.ndarray
    si_sdr: np.ndarray
    mixture_si_sdr: np.ndarray


def save_separation_samples(folder: str | Path, s: SeparationSamples) -> dict:
    """PNG of |mixture| / predicted M~ / true M^G per example and their WAVs (each at 0.9 of
    its own peak), as pretraining's samples/ folder; returns the paths and SI-SDRs."""
    folder = Path(folder)
    n = len(s.true)
    fig = Figure(figsize=(11, 2.6 * n))
    axes = fig.subplots(n, 3, squeeze=False)
    wavs = []
    for i in range(n):
        panels = (("mixture (mean ear)", s.mix[i], f"  SI-SDR {s.mixture_si_sdr[i]:.1f} dB"),
                  ("predicted M~", s.pred[i], f"  SI-SDR {s.si_sdr[i]:.1f} dB"),
                  ("true M^G", s.true[i], ""))  # fmt: skip
        for ax, (label, m, extra) in zip(axes[i], panels, strict=True):
            ax.imshow(np.log1p(m), origin="lower", aspect="auto", cmap="magma",
                      extent=(0, 1, 0, SAMPLE_RATE / 2000))  # fmt: skip
            ax.set_title(f"#{i} class {int(s.classes[i])}: {label}{extra}", fontsize=8)
            ax.set_xlabel("time (s)", fontsize=7)
            ax.set_ylabel("kHz", fontsize=7)
        for name in ("mixture", "predicted", "true"):
            x = s.waves[name][i]
            wavs.append(str(write_wav(folder / f"sample{i}_{name}.wav", x, pair_gain(x))))
    fig.tight_layout()
    png = save_figure(fig, folder / "spectrograms.png", 100)
    return {"png": str(png), "wavs": wavs, "si_sdr": np.asarray(s.si_sdr).tolist(),
            "mixture_si_sdr": np.asarray(s.mixture_si_sdr).tolist()}  # fmt: skip
