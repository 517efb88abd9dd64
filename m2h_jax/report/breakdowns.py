"""Per-episode breakdowns beside the main tables (pure NumPy): the rows of per-episode results,
by start distance and by scenario pair, the figures' seed spreads, paired tests on the same
episodes (reference minus method, bootstrap interval, Wilcoxon p) and separation by end
distance."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from m2h_jax.files import atomic_write_json, atomic_write_text
from m2h_jax.report.names import SOUND_LABELS, name
from m2h_jax.report.stats import format_pvalue, paired_test
from m2h_jax.report.tables import metric_spec, results_table

# --------------------------------------------------------------------------------------------
# Rows of per-episode results
# --------------------------------------------------------------------------------------------


def results_rows(results: dict, metrics: Sequence[str] = ("si_sdr", "stft_distance")) -> list:
    """Table rows of per-episode `results` (method -> metric -> [seeds, episodes]), KS-tested
    against Move2Hear where it is among them."""
    main = name("move2hear")
    ref = main if main in results else None
    return results_table({m: {k: r[k] for k in metrics} for m, r in results.items()}, ref,
                         tuple(metrics))  # fmt: skip


def start_distance_tables(results: dict, start_range: tuple[float, float]) -> dict:
    """Far-target rows per start-distance bin (edges 6, 8, 10 m inside `start_range`, the last
    bin closed): final SI-SDR and approach (start minus final geodesic distance to the
    target), KS-tested against Move2Hear. `results`: column label -> method -> per-episode
    arrays [seeds, episodes], the same episodes for every method. A bin that some seed has no
    episode in is left out (its seed spread is undefined)."""
    lo, hi = start_range
    edges = [lo, *[e for e in (6.0, 8.0, 10.0) if lo < e < hi], hi]
    tables = {}
    for label, res in results.items():
        d0 = next(iter(res.values()))["start_distance"]
        for a, b in zip(edges[:-1], edges[1:]):
            mask = (d0 >= a) & ((d0 < b) if b < hi else (d0 <= b))
            if not mask.any(axis=1).all():
                continue
            sub = {m: {"si_sdr": np.where(mask, r["si_sdr"], np.nan),
                       "approach": np.where(mask, r["start_distance"] - r["distance_to_target"],
                                            np.nan)}
                   for m, r in res.items()}  # fmt: skip
            tables[(f"start {a:g}-{b:g} m", label)] = results_rows(sub, ("si_sdr", "approach"))
    return tables


def seed_mean_std(si_sdr: np.ndarray, seeds: int) -> tuple[float, float]:
    """(mean over every episode, std across the seed means; 0 with one seed) of a per-episode
    metric [seeds, episodes]: one point of the noise (Fig. 4), k = 3 (Fig. 3b) and T_N figures."""
    seed_means = np.nanmean(si_sdr, axis=1)
    return (float(np.nanmean(si_sdr)), float(np.std(seed_means, ddof=1)) if seeds > 1 else 0.0)


def scenario_pair_tables(results: dict, conds: list[str]) -> dict:
    """Supp. scenario-pair table: final SI-SDR rows per (sound condition, target vs distractor
    pair), from `results[cond][method]` per-episode arrays; a pair that some seed has no
    episode of is left out."""
    pair_tables = {}
    for c in conds:
        scen = scenario_of(next(iter(results[c].values()))["src_classes"])
        for pair in ("S vs S", "S vs M", "S vs B", "M vs S", "M vs M", "M vs B"):
            mask = scen == pair
            if not mask.any(axis=1).all():  # every seed needs episodes of the pair
                continue
            sub = {m: {"si_sdr": np.where(mask, r["si_sdr"], np.nan)}
                   for m, r in results[c].items()}  # fmt: skip
            pair_tables[(SOUND_LABELS[c], pair)] = results_rows(sub, ("si_sdr",))
    return pair_tables


def scenario_of(classes: np.ndarray) -> np.ndarray:
    """Scenario pair per episode (supp. table): target vs distractor type, S (speech, classes
    0-9), M (music, 10), B (background, 11), from src_classes [..., k] (target first)."""
    kind = np.where(classes < 10, "S", np.where(classes == 10, "M", "B"))
    tgt = kind[..., 0]
    # With several distractors the "hardest" one names the pair: speech > music > background.
    rank = {"S": 0, "M": 1, "B": 2}
    dis = np.vectorize(lambda *a: min(a, key=rank.get))(*np.moveaxis(kind[..., 1:], -1, 0))
    return np.char.add(np.char.add(tgt, " vs "), dis)

# --------------------------------------------------------------------------------------------
# Paired comparison (same episodes), beside the KS columns
# --------------------------------------------------------------------------------------------

PAIRED_NOTE = (
    "Paired on the same episodes: the reference's mean gain per episode (reference - method; "
    "method - reference for a ↓ metric, so positive is better) with a bootstrap 95 % interval "
    "(4000 resamples, seed 0), the two-sided Wilcoxon signed-rank p, and the share of episodes "
    "where the reference is better. The KS test of "
    "the main table compares distributions and also fires when the spread differs; this one "
    "asks whether the reference is better on the same episode."
)


def paired_tables(results: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]],
                  reference: str, metrics: Sequence[str] = ("si_sdr", "stft_distance"),
                  ) -> tuple[str, dict]:  # fmt: skip
    """Markdown and JSON of :func:`stats.paired_test` of ``reference`` against every other
    method, per condition (``results[condition][method][metric]`` = ``[seeds, episodes]``).
    Differences are signed so that a positive mean means the reference is better."""
    sp = {m: metric_spec(m) for m in metrics}
    out: dict = {"reference": reference, "note": PAIRED_NOTE, "conditions": {}}
    lines = []
    for cond, per_method in results.items():
        if reference not in per_method:
            raise KeyError(f"paired_tables: reference {reference!r} not in {cond!r}")
        head = " | ".join(f"{sp[m].label.rstrip(' ↑↓')}: {reference}'s gain (95 % CI), p, "
                          f"share better" for m in metrics)  # fmt: skip
        lines += [f"**{cond}**", "", f"| Method | {head} |",
                  "|:---|" + "---:|" * len(metrics)]  # fmt: skip
        rows = {}
        for method, vals in per_method.items():
            if method == reference:
                continue
            cells, rec = [], {}
            for m in metrics:
                sign = 1.0 if sp[m].higher_is_better else -1.0
                r = paired_test(sign * np.asarray(per_method[reference][m]),
                                sign * np.asarray(vals[m]))  # fmt: skip
                rec[m] = r.as_dict()
                share = 100 * r.share_higher
                cells.append(f"{r.mean:+.3f} ({r.ci_low:+.3f}, {r.ci_high:+.3f}), "
                             f"p = {format_pvalue(r.pvalue)}, {share:.0f} %")  # fmt: skip
            rows[method] = rec
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        out["conditions"][cond] = rows
        lines.append("")
    lines.append(PAIRED_NOTE)
    return "\n".join(lines) + "\n", out


def _write_md_json(folder: Path, name: str, md: str, js: dict) -> str:
    """``<name>.md`` and ``<name>.json`` in ``folder`` (atomic); returns the Markdown."""
    atomic_write_text(Path(folder) / f"{name}.md", md)
    atomic_write_json(Path(folder) / f"{name}.json", js)
    return md


def write_paired_tables(folder: Path, name: str, results, reference: str) -> str:
    """:func:`paired_tables` as ``<name>.md`` and ``<name>.json`` in ``folder``."""
    return _write_md_json(folder, name, *paired_tables(results, reference))


# --------------------------------------------------------------------------------------------
# Where the episodes end (far-target): share and final SI-SDR by final distance to the target
# --------------------------------------------------------------------------------------------

END_EDGES = (0.0, 1.0, 3.0, 5.0, 8.0, 11.0, math.inf)


def end_distance_table(results: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]],
                       edges: Sequence[float] = END_EDGES, key: str = "distance_to_target",
                       what: str = "the target") -> tuple[str, dict]:  # fmt: skip
    """Markdown and JSON: per condition and method, the share of episodes whose final geodesic
    distance to the target (``key``: ``distance_to_target``; or ``distance_to_distractor``,
    the nearest distractor, named ``what``) falls in each bin ``[edges[i], edges[i + 1])``, and
    their mean final SI-SDR (episodes pooled across seeds); a method without ``key`` is left
    out. Each method is binned by its own end poses, so this says how often an agent arrives
    and what arriving is worth, not a same-episode comparison."""
    names = [f"{a:g}-{b:g} m" if math.isfinite(b) else f"≥ {a:g} m"
             for a, b in zip(edges[:-1], edges[1:], strict=True)]  # fmt: skip
    out: dict = {"edges": [float(e) for e in edges], "bins": names, "conditions": {}}
    lines = []
    for cond, per_method in results.items():
        lines += [f"**{cond}**: share of episodes · mean final SI-SDR (dB), by the final "
                  f"geodesic distance to {what}", "",
                  "| Method | " + " | ".join(names) + " |",
                  "|:---|" + "---:|" * len(names)]  # fmt: skip
        rows = {}
        for method, vals in per_method.items():
            if key not in vals:  # a result cached before the field existed
                continue
            d = np.asarray(vals[key], np.float64).ravel()
            s = np.asarray(vals["si_sdr"], np.float64).ravel()
            rec, cells = [], []
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                k = (d >= a) & (d < b)
                mean = float(np.nanmean(s[k])) if k.any() else None
                rec.append({"share": float(k.mean()), "si_sdr": mean, "episodes": int(k.sum())})
                cells.append(f"{100 * k.mean():.0f} % · {mean:+.2f}" if k.any() else "0 %")
            rows[method] = rec
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        out["conditions"][cond] = rows
        lines.append("")
    return "\n".join(lines), out


def write_end_distance_table(folder: Path, name: str, results, **kw) -> str:
    """:func:`end_distance_table` (``kw``: its ``key``, ``what``) as ``<name>.md`` and
    ``<name>.json`` in ``folder``."""
    return _write_md_json(folder, name, *end_distance_table(results, **kw))
