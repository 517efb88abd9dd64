"""Per-episode breakdowns beside the main tables: paired tests on the same episodes (reference
minus method, bootstrap interval, Wilcoxon p) and separation by end distance (pure NumPy)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from m2h_jax.files import atomic_write_json, atomic_write_text
from m2h_jax.report.stats import paired_test
from m2h_jax.report.tables import format_pvalue, metric_spec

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
