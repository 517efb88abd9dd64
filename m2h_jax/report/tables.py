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
  ``metrics=("spl", "success")`` (per-episode SPL terms from
  :func:`m2h_jax.report.stats.spl_terms`, success 0/1; shown in percent like the paper).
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

from m2h_jax.files import atomic_write_json, atomic_write_text
from m2h_jax.report.names import name
from m2h_jax.report.stats import (
    KSMethod,
    KSResult,
    Summary,
    format_pvalue,
    ks_2samp,
    summarize,
)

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
    reference: str | None = name("move2hear"),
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


def _best(values: list[float], spec: MetricSpec) -> str | None:
    shown = [_fmt_value(v, spec) for v in values if math.isfinite(v)]
    if not shown:
        return None
    pick = max if spec.higher_is_better else min
    return pick(shown, key=float)


def _column_head(group: str, metric: str, spec: MetricSpec, single: bool,
                 p: bool = False) -> str:  # fmt: skip
    """Header of one column: the group in italics and the metric's label (the label left out
    when the table has one metric), or `p (<label>)` for its KS p-value column."""
    label = f"p ({spec.label.rstrip(' ↑↓')})" if p else spec.label
    if single and not p:
        label = ""
    return " ".join(x for x in (f"*{group}*" if group else "", label) if x) or label


def _header(groups: Sequence[str], metrics: Sequence[str], sp: Mapping[str, MetricSpec],
            pvalues: str) -> list[str]:  # fmt: skip
    """The header cells: Model, then per column group its metrics (and their p columns)."""
    single = len(metrics) == 1
    header = ["Model"]
    for g in groups:
        header += [_column_head(g, m, sp[m], single) for m in metrics]
        if pvalues == "columns":
            header += [_column_head(g, m, sp[m], single, p=True) for m in metrics]
    return header


@dataclass
class _Tally:
    """What the rows of :func:`markdown_table` gather for its footnote: the KS footnotes, the
    reference method, the (seeds, episodes) pairs seen and the episode counts per cell."""

    notes: list[str] = field(default_factory=list)
    reference: str | None = None
    seeds_eps: set[tuple[int, int]] = field(default_factory=set)
    cell_eps: dict[tuple[str | None, str], set[int]] = field(default_factory=dict)


def _best_per_column(
    block_cells, groups: Sequence[str], metrics: Sequence[str], sp: Mapping[str, MetricSpec]
) -> dict[tuple[str, str], str | None]:
    """The best shown mean per (group, metric) among one row block's rows (`block_cells`:
    group -> method -> Row)."""
    return {
        (g, m): _best(
            [r.stats[m].mean for r in block_cells.get(g, {}).values() if m in r.stats], sp[m]
        )
        for g in groups
        for m in metrics
    }


def _row_cells(method: str, block: str | None, group: str, r: Row | None,
               metrics: Sequence[str], sp: Mapping[str, MetricSpec], best, highlight: bool,
               pvalues: str, tally: _Tally) -> tuple[list[str], list[str]]:  # fmt: skip
    """One method's cells in one column group, `mean ± std` per metric (the column's best in
    bold when `highlight`), and its p-value cells; gathers the footnote's facts in `tally`."""
    cells, pcols = [], []
    for m in metrics:
        if r is None or m not in r.stats:
            cells.append("—")
            pcols.append("—")
            continue
        s = r.stats[m]
        tally.seeds_eps.add((s.n_seeds, s.n_episodes))
        tally.cell_eps.setdefault((block, group), set()).add(s.n_episodes)
        text = f"{_fmt_value(s.mean, sp[m])} ± {_fmt_value(s.std, sp[m])}"
        if highlight and _fmt_value(s.mean, sp[m]) == best[(group, m)]:
            text = f"**{text}**"
        cells.append(text)
        k = r.ks.get(m)
        tally.reference = tally.reference or r.reference
        pcols.append("—" if k is None else format_pvalue(k.pvalue))
        if k is not None and pvalues == "footnote":
            where = " / ".join(x for x in (block, group) if x)
            tally.notes.append(
                f"{where} {sp[m].label}: {r.reference} vs {method} p = {format_pvalue(k.pvalue)}"
            )
    return cells, pcols


def _block_lines(block: str | None, groups: Sequence[str], metrics: Sequence[str], cells,
                 methods: Sequence[str], sp: Mapping[str, MetricSpec], n_columns: int,
                 pvalues: str, tally: _Tally) -> list[str]:  # fmt: skip
    """The Markdown lines of one row block: its bold title row (unless unnamed), then one
    line per method."""
    lines = []
    if block is not None:
        lines.append("| " + " | ".join([f"**{block}**"] + [""] * (n_columns - 1)) + " |")
    block_cells = {g: cells.get((block, g), {}) for g in groups}
    best = _best_per_column(block_cells, groups, metrics, sp)
    # A one-row block (e.g. the no-separation reference) has no "best".
    highlight = len(methods) > 1
    for method in methods:
        row = [method]
        for g in groups:
            values, pcols = _row_cells(method, block, g, block_cells[g].get(method), metrics, sp,
                                       best, highlight, pvalues, tally)  # fmt: skip
            row += values
            if pvalues == "columns":
                row += pcols
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _episodes_per_cell(tally: _Tally) -> str:
    """The footnote's episode count per cell: one number, or (cells of different sizes, e.g.
    scenario pairs) each cell's own."""
    counts = sorted({e for _, e in tally.seeds_eps})
    if len(counts) <= 1:
        return ", ".join(map(str, counts))
    return "; ".join(
        " ".join(
            x for x in (" / ".join(y for y in (b, g) if y), ", ".join(map(str, sorted(n)))) if x
        )
        for (b, g), n in tally.cell_eps.items()
    )


def _footnote(metrics: Sequence[str], sp: Mapping[str, MetricSpec], pvalues: str,
              tally: _Tally) -> str:  # fmt: skip
    """The footnote under the table: seeds and episodes, which way is better, percent
    metrics, the single metric's name, and what the p-values test (KS, Sec. 5)."""
    seeds = sorted({s for s, _ in tally.seeds_eps})
    foot = (
        f"Mean ± std over seeds ({', '.join(map(str, seeds))} seeds; episodes per cell: "
        f"{_episodes_per_cell(tally)}); ↑ higher / ↓ lower is better; best per column in bold."
    )
    if any(sp[m].scale != 1.0 for m in metrics):
        foot += (
            " "
            + ", ".join(
                f"{sp[m].label.rstrip(' ↑↓')} in %" for m in metrics if sp[m].scale == 100.0
            )
            + "."
        )
    if len(metrics) == 1:
        foot += f" Values: {sp[metrics[0]].label}."
    if tally.reference is not None and pvalues != "none":
        foot += (
            f" p: two-sided two-sample Kolmogorov-Smirnov test of {tally.reference} against the"
            " row's method, episodes pooled across seeds."
        )
    return foot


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
    header = _header(groups, metrics, sp, pvalues)
    lines = []
    if title:
        lines += [f"**{title}**", ""]
    lines += [
        "| " + " | ".join(header) + " |",
        "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|",
    ]
    tally = _Tally()
    for b in blocks:
        lines += _block_lines(b, groups, metrics, cells, methods[b], sp, len(header), pvalues,
                              tally)  # fmt: skip
    lines += ["", _footnote(metrics, sp, pvalues, tally)]
    if tally.notes:
        lines += [""] + [f"- {n}" for n in tally.notes]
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
