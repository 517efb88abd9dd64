"""Every figure of the project as PNGs (matplotlib Agg via ``Figure``; no pyplot, no JAX): the
paper's evaluation figures, the training curves, and (report.scene) the top-down plans.

Each function draws one figure, writes it atomically (temporary file + ``os.replace``) and
returns the path; the evaluation's are ``size`` inches at ``dpi`` (so the PNG is exactly
``size * dpi`` pixels). Inputs are plain summaries computed by the drivers.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from m2h_jax.constants import SOUNDS
from m2h_jax.errors import replacing

Size = tuple[float, float]
MeanStd = tuple[float, float]


def new_figure(size: Size = (6.0, 4.0)) -> Figure:
    """A pyplot-free Agg figure with constrained layout (fixed pixel size when saved)."""
    return Figure(figsize=size, layout="constrained")


def save_figure(fig: Figure, path: str | Path, dpi: int = 100) -> Path:
    """Write ``fig`` as PNG atomically; returns the path."""
    with replacing(path, "writing a figure") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return Path(path)


def finish_axes(ax, xlabel: str, ylabel: str, title: str, legend: bool = True) -> None:
    """The common finish of every evaluation and diagnostic plot: axis labels, the title
    (when not empty), a light grid and, with ``legend`` and labelled artists, a small legend."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def plot_step_curves(
    path: str | Path,
    curves: Mapping[str, np.ndarray],
    ylabel: str = "SI-SDR (dB)",
    title: str = "",
    size: Size = (6.0, 4.0),
    dpi: int = 100,
) -> Path:
    """Separation quality vs episode step (Fig. 3a): ``method -> [seeds, T+1]`` per-seed means
    of the per-step metric (SI-SDR, or the refiner loss L^R); line = mean over seeds, band = std
    across seeds; x = step 0..T."""
    fig = new_figure(size)
    ax = fig.add_subplot()
    for method, v in curves.items():
        v = np.asarray(v, np.float64)
        v = v[None] if v.ndim == 1 else v
        steps = np.arange(v.shape[1])
        mean = np.nanmean(v, 0)
        std = np.nanstd(v, 0, ddof=1) if v.shape[0] > 1 else np.zeros_like(mean)
        (line,) = ax.plot(steps, mean, label=method, lw=1.5)
        ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    finish_axes(ax, "step", ylabel, title)
    return save_figure(fig, path, dpi)


def plot_noise(
    path: str | Path,
    noise: Mapping[str, Mapping[float, MeanStd]],
    dashed: Iterable[str] = (),
    ylabel: str = "SI-SDR (dB)",
    title: str = "",
    size: Size = (6.0, 4.0),
    dpi: int = 100,
) -> Path:
    """Robustness to microphone noise (Fig. 4, supp. far-target noise figure):
    ``method -> {snr_db: (mean, std)}`` as lines vs SNR with error bars; methods in ``dashed``
    (e.g. the "w/o f^R" variants) are drawn dashed. The x axis runs from noisy to clean."""
    dashed = set(dashed)
    fig = new_figure(size)
    ax = fig.add_subplot()
    for method, by_snr in noise.items():
        snr = np.array(sorted(by_snr), np.float64)
        ms = np.array([by_snr[s] for s in sorted(by_snr)], np.float64).reshape(-1, 2)
        ax.errorbar(
            snr,
            ms[:, 0],
            yerr=ms[:, 1],
            label=method,
            ls="--" if method in dashed else "-",
            marker="o",
            ms=3,
            capsize=2,
        )
    finish_axes(ax, "SNR (dB)", ylabel, title)
    return save_figure(fig, path, dpi)


def plot_bars(
    path: str | Path,
    bars: Mapping[str, Mapping[str, MeanStd]],
    ylabel: str = "SI-SDR (dB)",
    title: str = "",
    size: Size = (6.0, 4.0),
    dpi: int = 100,
) -> Path:
    """Final separation with k = 3 sources (Fig. 3b): ``method -> {condition: (mean, std)}``
    (conditions such as "Heard" / "Unheard") as bars grouped by condition, std error bars."""
    methods = list(bars)
    conditions = list(dict.fromkeys(c for m in methods for c in bars[m]))
    fig = new_figure(size)
    ax = fig.add_subplot()
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(conditions))
    for i, method in enumerate(methods):
        ms = np.array(
            [bars[method].get(c, (np.nan, np.nan)) for c in conditions], np.float64
        ).reshape(-1, 2)
        ax.bar(
            x + (i - (len(methods) - 1) / 2) * width,
            ms[:, 0],
            width,
            yerr=ms[:, 1],
            capsize=2,
            label=method,
        )
    ax.set_xticks(x, conditions)
    finish_axes(ax, "", ylabel, title)
    return save_figure(fig, path, dpi)


def binned_means(
    x: np.ndarray, y: np.ndarray, bins: int | Sequence[float] = 6
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(bin centres, means, s.e.m.s, counts) of ``y`` in bins of ``x``; empty bins dropped."""
    x = np.asarray(x, np.float64).reshape(-1)
    y = np.asarray(y, np.float64).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"binned_means: x {x.shape} and y {y.shape} differ")
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    edges = np.asarray(
        np.histogram_bin_edges(x, bins) if isinstance(bins, int) else bins, np.float64
    )
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    inside = (x >= edges[0]) & (x <= edges[-1])
    centres, means, sems, counts = [], [], [], []
    for b in range(len(edges) - 1):
        yb = y[inside & (idx == b)]
        if yb.size == 0:
            continue
        centres.append(0.5 * (edges[b] + edges[b + 1]))
        means.append(yb.mean())
        sems.append(yb.std(ddof=1) / np.sqrt(yb.size) if yb.size > 1 else 0.0)
        counts.append(yb.size)
    return np.array(centres), np.array(means), np.array(sems), np.array(counts, np.int64)


def plot_vs_distance(
    path: str | Path,
    data: Mapping[str, tuple[np.ndarray, np.ndarray]],
    bins: int | Sequence[float] = 6,
    ylabel: str = "SI-SDR (dB)",
    title: str = "",
    size: Size = (6.0, 4.0),
    dpi: int = 100,
) -> Path:
    """Separation vs minimum inter-source distance (supp. figure):
    ``method -> (distances [n], values [n])`` per episode, as binned means with s.e.m. error
    bars. With an int ``bins``, all methods share edges spanning every method's distances."""
    if isinstance(bins, int):
        every = np.concatenate([np.asarray(d, np.float64).reshape(-1) for d, _ in data.values()])
        every = every[np.isfinite(every)]
        bins = list(np.histogram_bin_edges(every, bins)) if every.size else [0.0, 1.0]
    fig = new_figure(size)
    ax = fig.add_subplot()
    for method, (dist, vals) in data.items():
        c, m, e, _ = binned_means(dist, vals, bins)
        ax.errorbar(c, m, yerr=e, label=method, marker="o", ms=3, capsize=2)
    finish_axes(ax, "minimum inter-source distance (m)", ylabel, title)
    return save_figure(fig, path, dpi)


def plot_switch_time(
    path: str | Path,
    sweeps: Mapping[str, Mapping[int, MeanStd]],
    ylabel: str = "SI-SDR (dB)",
    title: str = "",
    size: Size = (6.0, 4.0),
    dpi: int = 100,
) -> Path:
    """Effect of the composite policy's switch time T^N on far-target separation (supp.
    figure): ``label -> T^N -> (mean, std)``, one line per label (the sound conditions);
    T^N = T means no switch to pi^Q. A star marks each line's best T^N."""
    fig = new_figure(size)
    ax = fig.add_subplot()
    for i, (label, sweep) in enumerate(sweeps.items()):
        t = np.array(sorted(sweep), np.float64)
        ms = np.array([sweep[k] for k in sorted(sweep)], np.float64).reshape(-1, 2)
        ax.errorbar(t, ms[:, 0], yerr=ms[:, 1], marker="o", capsize=3, color=f"C{i}",
                    label=label)  # fmt: skip
        if len(ms):
            best = int(np.nanargmax(ms[:, 0]))
            ax.scatter([t[best]], [ms[best, 0]], s=80, marker="*", c="tab:red", zorder=3,
                       label=f"best T^N = {t[best]:g} ({label})")  # fmt: skip
    finish_axes(ax, "policy switch time T^N (steps)", ylabel, title)
    return save_figure(fig, path, dpi)


def plot_policy_curve(path: str | Path, history: Sequence[Mapping], baselines: Mapping[str, float],
                      title: str) -> Path:  # fmt: skip
    """A policy run's curve.png: val SI-SDR over training, heard and unheard (solid / dashed),
    of M''_T and of f_M alone (M~_T); the baselines' final heard values as dotted lines."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    xs = [h["env_steps"] for h in history]
    for s, ls in zip(SOUNDS, ("-", "--"), strict=True):
        ax.plot(xs, [h[s]["si_sdr"] for h in history], "o" + ls, color="C0",
                label=f"Move2Hear M''_T ({s})")  # fmt: skip
        ax.plot(xs, [h[s]["si_sdr_passive"] for h in history], "x" + ls, color="C1",
                label=f"f_M alone M~_T ({s})")  # fmt: skip
    for i, (name, v) in enumerate(baselines.items()):
        ax.axhline(v, color=f"C{i + 2}", ls=":", label=f"{name} (heard)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("final-step SI-SDR (dB)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, 110)


def plot_pretrain_curve(path: str | Path, history: Sequence[Mapping], batch_size: int) -> Path:
    """A pretraining run's curve.png: val SI-SDR of f_M (and the mixture's, at random poses
    and at the near-target start) over the pretraining steps."""
    fig = Figure(figsize=(6.4, 4))
    ax = fig.subplots()
    steps = [h["step"] for h in history]
    for i, (key, label) in enumerate((("si_sdr", "f_M, random poses"),
                                      ("mixture_si_sdr", "mixture, random poses"),
                                      ("near_si_sdr", "f_M, near-target start"),
                                      ("near_mixture_si_sdr", "mixture, near-target start"))):
        for s, style in zip(SOUNDS, ("o-", "x--"), strict=True):  # heard solid, unheard dashed
            if key in history[0].get(s, {}):
                ax.plot(steps, [h[s][key] for h in history], style, color=f"C{i}", ms=3,
                        label=f"{label} ({s})")  # fmt: skip
    ax.set_xlabel(f"pretraining step (batch {batch_size})")
    ax.set_ylabel("val SI-SDR (dB)")
    ax.set_title("passive pretraining of f_B, f_M (val scenes; heard: train clips, unheard: "
                 "val clips)", fontsize=9)  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, 110)
