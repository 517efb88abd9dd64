"""Result tables in the paper's layout: Markdown, CSV and JSON (pure NumPy, no JAX).

Results are plain mappings ``method -> metric -> array [seeds, episodes]`` of per-episode
final-step values (NaN = missing episode). :func:`results_table` summarises one condition
(e.g. heard sounds) into :class:`Row` s: mean over all episodes, std over the seed means, and
the two-sided KS p-value of the reference method against each other method (episodes pooled
across seeds), as in Sec. 5 "Evaluation". :func:`write_tables` lays several conditions out as
column groups, optionally inside row blocks:

* Tables 1-3 (near, far, ablations): ``{"Heard": rows, "Unheard": rows}``, metrics
  ``("si_sdr", "stft_distance")``.
* Supp. scenario-pair table: ``{("Heard", "S vs S"): rows, ..., ("Unheard", "M vs B"): rows}``
  with ``metrics=("si_sdr",)`` (row blocks Heard / Unheard, one column per pair).
* Supp. navigation table: ``{"Heard": rows, ("Speaker-Target", "Heard"): rows, ...}`` with
  ``metrics=("spl", "success")`` (per-episode SPL terms from :func:`spl_terms`, success 0/1;
  shown in percent like the paper).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from m2h_jax.eval.stats import (
    KSMethod,
    KSResult,
    Summary,
    ks_2samp,
    paired_test,
    summarize,
)
from m2h_jax.runlog import atomic_write_json, atomic_write_text

Results = Mapping[str, Mapping[str, np.ndarray]]  # method -> metric -> [seeds, episodes]
TableKey = str | tuple[str, str]  # column group, or (row block, column group)


@dataclass(frozen=True)
class MetricSpec:
    """How a metric is shown: header label, direction, decimals, display scale."""

    label: str
    higher_is_better: bool
    digits: int
    scale: float = 1.0


METRICS: dict[str, MetricSpec] = {
    "si_sdr": MetricSpec("SI-SDR ↑", True, 2),
    "stft_distance": MetricSpec("STFT ↓", False, 3),
    "spl": MetricSpec("SPL ↑", True, 1, 100.0),
    "success": MetricSpec("SR ↑", True, 1, 100.0),
    "loss": MetricSpec("L^R ↓", False, 3),
    "approach": MetricSpec("approach m ↑", True, 2),  # start minus final geodesic distance
}


def metric_spec(name: str, specs: Mapping[str, MetricSpec] | None = None) -> MetricSpec:
    """The display spec of a metric (unknown names: higher is better, 3 decimals)."""
    table = METRICS if specs is None else {**METRICS, **specs}
    return table.get(name, MetricSpec(name, True, 3))


@dataclass(frozen=True)
class Row:
    """One method's summaries per metric and KS test of ``reference`` against it (None: itself)."""

    method: str
    stats: dict[str, Summary]
    ks: dict[str, KSResult | None] = field(default_factory=dict)
    reference: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "reference": self.reference,
            "stats": {m: s.as_dict() for m, s in self.stats.items()},
            "ks": {
                m: None
                if k is None
                else {"statistic": k.statistic, "pvalue": k.pvalue, "method": k.method}
                for m, k in self.ks.items()
            },
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Row:
        return cls(
            method=d["method"],
            stats={m: Summary(**s) for m, s in d["stats"].items()},
            ks={m: None if k is None else KSResult(**k) for m, k in d.get("ks", {}).items()},
            reference=d.get("reference"),
        )


def _pooled(values: np.ndarray) -> np.ndarray:
    v = np.asarray(values, np.float64).reshape(-1)
    return v[np.isfinite(v)]


def results_table(
    results: Results,
    reference: str | None = "Move2Hear",
    metrics: Sequence[str] = ("si_sdr", "stft_distance"),
    ks_method: KSMethod = "auto",
) -> list[Row]:
    """Rows (in ``results`` order) for one condition of Tables 1-3 / the supplement's tables.

    ``reference`` (None: no test) must be one of the methods; its row has ``ks[m] = None``.
    """
    if reference is not None and reference not in results:
        raise KeyError(f"results_table: reference {reference!r} not among {list(results)}")
    rows = []
    for method, per_metric in results.items():
        missing = [m for m in metrics if m not in per_metric]
        if missing:
            raise KeyError(f"results_table: {method!r} lacks metrics {missing}")
        stats = {m: summarize(per_metric[m]) for m in metrics}
        ks: dict[str, KSResult | None] = {}
        if reference is not None:
            for m in metrics:
                ks[m] = (
                    None
                    if method == reference
                    else ks_2samp(_pooled(results[reference][m]), _pooled(per_metric[m]), ks_method)
                )
        rows.append(Row(method, stats, ks, reference))
    return rows


# --------------------------------------------------------------------------------------------
# Navigation metric
# --------------------------------------------------------------------------------------------


def spl_terms(success: np.ndarray, shortest: np.ndarray, path_length: np.ndarray) -> np.ndarray:
    """Per-episode SPL terms ``S_i * l_i / max(p_i, l_i)`` (Anderson et al. 2018; supp. nav
    table). An episode with ``l_i = p_i = 0`` (started on the goal) scores ``S_i``."""
    s = np.asarray(success, np.float64)
    l = np.asarray(shortest, np.float64)
    p = np.asarray(path_length, np.float64)
    if (l < 0).any() or (p < 0).any():
        raise ValueError("spl: negative shortest or path length")
    den = np.maximum(p, l)
    ratio = np.divide(l, den, out=np.ones_like(den), where=den > 0)
    return s * ratio


def spl(success: np.ndarray, shortest: np.ndarray, path_length: np.ndarray) -> float:
    """Success weighted by Path Length: mean of :func:`spl_terms` (supp. navigation table)."""
    return float(np.mean(spl_terms(success, shortest, path_length)))


# --------------------------------------------------------------------------------------------
# Layout
# --------------------------------------------------------------------------------------------


def _split_key(key: TableKey) -> tuple[str | None, str]:
    if isinstance(key, tuple):
        block, group = key
        return str(block), str(group)
    return None, str(key)


def _ordered(items: Sequence[Any]) -> list[Any]:
    return list(dict.fromkeys(items))


def _layout(tables: Mapping[TableKey, Sequence[Row]]):
    keys = [_split_key(k) for k in tables]
    blocks = _ordered([b for b, _ in keys])
    groups = _ordered([g for _, g in keys])
    cells: dict[tuple[str | None, str], dict[str, Row]] = {}
    for key, rows in tables.items():
        cells[_split_key(key)] = {r.method: r for r in rows}
    methods = {
        b: _ordered([m for (bb, _), rows in cells.items() if bb == b for m in rows]) for b in blocks
    }
    return blocks, groups, cells, methods


def _metrics_of(tables: Mapping[TableKey, Sequence[Row]]) -> list[str]:
    return _ordered([m for rows in tables.values() for r in rows for m in r.stats])


def _fmt_value(x: float, spec: MetricSpec) -> str:
    return f"{x * spec.scale:.{spec.digits}f}"


def format_pvalue(p: float) -> str:
    """p-value text: 3 decimals, or 2 significant digits in scientific notation below 1e-3."""
    if not math.isfinite(p):
        return "nan"
    return f"{p:.3f}" if p >= 1e-3 else f"{p:.1e}"


def _best(values: list[float], spec: MetricSpec) -> str | None:
    shown = [_fmt_value(v, spec) for v in values if math.isfinite(v)]
    if not shown:
        return None
    pick = max if spec.higher_is_better else min
    return pick(shown, key=float)


def markdown_table(
    tables: Mapping[TableKey, Sequence[Row]],
    metrics: Sequence[str] | None = None,
    title: str = "",
    pvalues: Literal["columns", "footnote", "none"] = "columns",
    specs: Mapping[str, MetricSpec] | None = None,
) -> str:
    """The paper's layout in Markdown: rows = methods (inside optional row blocks), column
    groups (e.g. *Heard* / *Unheard*) x metrics, ``mean ± std`` over seeds, best per column in
    bold (within each row block), KS p-values as columns or a footnote."""
    metrics = list(metrics) if metrics is not None else _metrics_of(tables)
    blocks, groups, cells, methods = _layout(tables)
    sp = {m: metric_spec(m, specs) for m in metrics}
    single = len(metrics) == 1

    def head(group: str, metric: str, p: bool = False) -> str:
        label = f"p ({sp[metric].label.rstrip(' ↑↓')})" if p else sp[metric].label
        if single and not p:
            label = ""
        return " ".join(x for x in (f"*{group}*" if group else "", label) if x) or label

    header = ["Model"]
    for g in groups:
        header += [head(g, m) for m in metrics]
        if pvalues == "columns":
            header += [head(g, m, p=True) for m in metrics]
    lines = []
    if title:
        lines += [f"**{title}**", ""]
    lines += [
        "| " + " | ".join(header) + " |",
        "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|",
    ]
    notes: list[str] = []
    reference = None
    seeds_eps: set[tuple[int, int]] = set()
    cell_eps: dict[tuple[str | None, str], set[int]] = {}
    for b in blocks:
        if b is not None:
            lines.append("| " + " | ".join([f"**{b}**"] + [""] * (len(header) - 1)) + " |")
        best = {
            (g, m): _best(
                [r.stats[m].mean for r in cells.get((b, g), {}).values() if m in r.stats], sp[m]
            )
            for g in groups
            for m in metrics
        }
        for method in methods[b]:
            row = [method]
            for g in groups:
                r = cells.get((b, g), {}).get(method)
                pcols = []
                for m in metrics:
                    if r is None or m not in r.stats:
                        row.append("—")
                        pcols.append("—")
                        continue
                    s = r.stats[m]
                    seeds_eps.add((s.n_seeds, s.n_episodes))
                    cell_eps.setdefault((b, g), set()).add(s.n_episodes)
                    text = f"{_fmt_value(s.mean, sp[m])} ± {_fmt_value(s.std, sp[m])}"
                    # A one-row block (e.g. the no-separation reference) has no "best".
                    if len(methods[b]) > 1 and _fmt_value(s.mean, sp[m]) == best[(g, m)]:
                        text = f"**{text}**"
                    row.append(text)
                    k = r.ks.get(m)
                    reference = reference or r.reference
                    pcols.append("—" if k is None else format_pvalue(k.pvalue))
                    if k is not None and pvalues == "footnote":
                        where = " / ".join(x for x in (b, g) if x)
                        notes.append(
                            f"{where} {sp[m].label}: {r.reference} vs {method} "
                            f"p = {format_pvalue(k.pvalue)}"
                        )
                if pvalues == "columns":
                    row += pcols
            lines.append("| " + " | ".join(row) + " |")
    seeds = sorted({s for s, _ in seeds_eps})
    counts = sorted({e for _, e in seeds_eps})
    if len(counts) <= 1:
        per_cell = ", ".join(map(str, counts))
    else:  # cells of different sizes (e.g. scenario pairs): name each one's
        per_cell = "; ".join(
            " ".join(
                x for x in (" / ".join(y for y in (b, g) if y), ", ".join(map(str, sorted(n))))
                if x
            )
            for (b, g), n in cell_eps.items()
        )
    foot = (
        f"Mean ± std over seeds ({', '.join(map(str, seeds))} seeds; episodes per cell: "
        f"{per_cell}); ↑ higher / ↓ lower is better; best per column in bold."
    )
    if any(sp[m].scale != 1.0 for m in metrics):
        foot += (
            " "
            + ", ".join(
                f"{sp[m].label.rstrip(' ↑↓')} in %" for m in metrics if sp[m].scale == 100.0
            )
            + "."
        )
    if single:
        foot += f" Values: {sp[metrics[0]].label}."
    if reference is not None and pvalues != "none":
        foot += (
            f" p: two-sided two-sample Kolmogorov-Smirnov test of {reference} against the row's"
            " method, episodes pooled across seeds."
        )
    lines += ["", foot]
    if notes:
        lines += [""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


CSV_FIELDS = (
    "block",
    "group",
    "method",
    "metric",
    "mean",
    "std",
    "sem",
    "n_seeds",
    "n_episodes",
    "reference",
    "ks_statistic",
    "ks_pvalue",
    "ks_method",
)


def csv_table(tables: Mapping[TableKey, Sequence[Row]]) -> str:
    """Long ("tidy") CSV, one line per (block, group, method, metric), full float precision."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for key, rows in tables.items():
        block, group = _split_key(key)
        for r in rows:
            for m, s in r.stats.items():
                k = r.ks.get(m)
                w.writerow(
                    {
                        "block": block or "",
                        "group": group,
                        "method": r.method,
                        "metric": m,
                        "mean": repr(s.mean),
                        "std": repr(s.std),
                        "sem": repr(s.sem),
                        "n_seeds": s.n_seeds,
                        "n_episodes": s.n_episodes,
                        "reference": r.reference or "",
                        "ks_statistic": "" if k is None else repr(k.statistic),
                        "ks_pvalue": "" if k is None else repr(k.pvalue),
                        "ks_method": "" if k is None else k.method,
                    }
                )
    return buf.getvalue()


def tables_json(
    tables: Mapping[TableKey, Sequence[Row]], name: str = "", title: str = ""
) -> dict[str, Any]:
    """JSON-ready dict: ``{"name", "title", "tables": [{"block", "group", "rows"}]}``."""
    out = []
    for key, rows in tables.items():
        block, group = _split_key(key)
        out.append({"block": block, "group": group, "rows": [r.as_dict() for r in rows]})
    return {"name": name, "title": title, "tables": out}


def tables_from_json(obj: Mapping[str, Any]) -> dict[TableKey, list[Row]]:
    """Inverse of :func:`tables_json`."""
    res: dict[TableKey, list[Row]] = {}
    for t in obj["tables"]:
        key: TableKey = t["group"] if t["block"] is None else (t["block"], t["group"])
        res[key] = [Row.from_dict(r) for r in t["rows"]]
    return res


def read_tables_json(path: str | Path) -> dict[TableKey, list[Row]]:
    """Load the tables written by :func:`write_tables` (``<name>.json``)."""
    return tables_from_json(json.loads(Path(path).read_text()))


def write_tables(
    folder: str | Path,
    name: str,
    tables: Mapping[TableKey, Sequence[Row]],
    metrics: Sequence[str] | None = None,
    title: str = "",
    pvalues: Literal["columns", "footnote", "none"] = "columns",
    specs: Mapping[str, MetricSpec] | None = None,
) -> dict[str, Path]:
    """Write ``<name>.md``, ``<name>.csv`` and ``<name>.json`` atomically under ``folder``.

    ``tables`` maps a column group (``"Heard"``) or a ``(row block, column group)`` pair to the
    rows of :func:`results_table` (see the module docstring for Tables 1-3 and the supplement's
    tables). Returns ``{"md", "csv", "json"}`` paths.
    """
    folder = Path(folder)
    md = markdown_table(tables, metrics, title, pvalues, specs)
    return {
        "md": atomic_write_text(folder / f"{name}.md", md),
        "csv": atomic_write_text(folder / f"{name}.csv", csv_table(tables)),
        "json": atomic_write_json(folder / f"{name}.json", tables_json(tables, name, title)),
    }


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
