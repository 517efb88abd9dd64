"""`python -m m2h_jax.experiments.paper_tables` (`--out -`: print only, else also
runs/tables.md): the paper's Tables 1-3 in its layout, our numbers beside the paper's, read
from the evaluations that `m2h_jax.experiments.reproduce` runs.

For the plans `tables-mini` (the default) and `tables` the Markdown is that of their
tables.json (:func:`tables_json`, :func:`render_json`: Move2Hear per training seed and
pooled, every baseline, the ablations, the verdict per seed). For `--plan round11`, each table
comes from one evaluation's `<table>.json` (written by `python -m m2h_jax.eval`):
Table 1 from `eval-near`'s `table_near.json`, Table 2 from `eval-far-table2`'s `table_far.json`
with the privileged bound of `eval-far-bound`, Table 3 from the ablation tables of `eval-near`
and `eval-far-table3`. A cell reads "mean ± std over seeds / STFT distance"; p is the two-sided
KS p-value of Move2Hear against the row, in SI-SDR (the paper's test); **bold** marks our best
row per column. An evaluation not run yet is named with the command that runs it, so the
output never mixes in numbers from elsewhere. The paper's numbers (Matterport3D scenes,
recorded sounds, 38 M training steps per policy) are copied from its Tables 1-3 (Majumder et
al., "Move2Hear", ICCV 2021); tests check them against the paper's source where available.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from m2h_jax import published
from m2h_jax.constants import SOUNDS
from m2h_jax.experiments import plans, reproduce
from m2h_jax.files import atomic_write_json, atomic_write_text
from m2h_jax.report import stats
from m2h_jax.report.names import BLOCKS, SOUND_LABELS, name
from m2h_jax.report.stats import format_pvalue
from m2h_jax.report.tables import Row, tables_from_json

Paper = dict[str, tuple[float, float, float, float]]  # row -> heard SI-SDR, STFT, unheard ...


def _named(rows: dict[str, tuple]) -> Paper:
    """The paper's rows, keyed by method identifier, under their display names (report.names)."""
    return {name(k): v for k, v in rows.items()}


# Table 1 (near-target), Table 2 (far-target) and Table 3 (far-target ablations).
PAPER_NEAR: Paper = _named({
    "stand": (3.49, 0.287, 2.40, 0.325), "rotate": (3.45, 0.285, 2.50, 0.321),
    "doa": (3.63, 0.280, 2.59, 0.316), "random": (3.68, 0.280, 2.57, 0.319),
    "proximity": (3.74, 0.276, 2.63, 0.315), "novelty": (3.82, 0.276, 2.86, 0.318),
    "move2hear": (4.31, 0.260, 3.20, 0.298),
})  # fmt: skip
PAPER_FAR: Paper = _named({
    "stand": (0.74, 0.390, 0.09, 0.416), "rotate": (1.01, 0.382, 0.26, 0.412),
    "random": (1.15, 0.378, 0.46, 0.402), "novelty": (1.74, 0.356, 1.31, 0.367),
    "avnav": (1.46, 0.368, 0.72, 0.396), "move2hear": (3.50, 0.291, 2.33, 0.333),
})  # fmt: skip
PAPER_ABLATIONS: Paper = _named({
    "move2hear": (3.50, 0.291, 2.33, 0.333), "no_refiner": (2.64, 0.320, 1.57, 0.361),
    "novision": (3.32, 0.300, 2.12, 0.343), "no_pi_n": (2.64, 0.318, 1.88, 0.347),
    "no_pi_q": (3.08, 0.304, 1.99, 0.343),
})  # fmt: skip
BOUND = BLOCKS["bound"]  # the far ablation table's block (eval.parts)
GROUPS = tuple(SOUND_LABELS.values())


ROUND11 = "round11"  # the reproduce plan of the SOURCES below (the cpu preset's round 11)


@dataclass(frozen=True)
class Source:
    """One evaluation's table: the reproduction step that writes it and the file's name in
    that step's output folder."""

    step: str
    file: str

    def path(self, root: Path) -> Path:
        step = next(s for s in reproduce.steps(ROUND11) if s.name == self.step)
        return root / Path(step.done).parent / self.file

    def command(self) -> str:
        return f"python -m m2h_jax.experiments.reproduce --only {self.step}"


SOURCES = {
    "table1": Source("eval-near", "table_near.json"),
    "table2": Source("eval-far-table2", "table_far.json"),
    "bound": Source("eval-far-bound", "ablations_far.json"),
    "ablations_near": Source("eval-near", "ablations_near.json"),
    "ablations_far": Source("eval-far-table3", "ablations_far.json"),
}

Tables = dict[str, dict[str, Row]]  # "Heard" / "Unheard" -> method -> row (one block)


def load(root: Path, source: Source, block: str | None = None) -> Tables | None:
    """The rows of one block of an evaluation's table (None: the file does not exist)."""
    path = source.path(root)
    if not path.is_file():
        return None
    tables = tables_from_json(json.loads(path.read_text()))
    out: Tables = {}
    for key, rows in tables.items():
        kb, group = key if isinstance(key, tuple) else (None, key)
        if kb == block:
            out[group] = {r.method: r for r in rows}
    return out


def _mean(row: Row | None, metric: str) -> float:
    return row.stats[metric].mean if row is not None and metric in row.stats else math.nan


def _best(rows: dict[str, Row], metric: str, higher: bool) -> float:
    vals = [round(_mean(r, metric), 2 if metric == "si_sdr" else 3) for r in rows.values()]
    vals = [v for v in vals if math.isfinite(v)]
    return (max if higher else min)(vals) if vals else math.nan


def _bold(text: str, value: float, best: float, digits: int) -> str:
    return f"**{text}**" if math.isfinite(value) and round(value, digits) == best else text


def _cell(row: Row | None, rows: dict[str, Row], with_std: bool = True) -> str:
    """ "mean ± std / STFT" of one row, our best per column in bold; "—" when missing."""
    if row is None:
        return "—"
    sdr, stft = row.stats["si_sdr"], row.stats["stft_distance"]
    s = _bold(f"{sdr.mean:.2f}", sdr.mean, _best(rows, "si_sdr", True), 2)
    if with_std and math.isfinite(sdr.std):
        s += f" ± {sdr.std:.2f}"
    return s + " / " + _bold(f"{stft.mean:.3f}", stft.mean, _best(rows, "stft_distance", False), 3)


def _p(row: Row | None) -> str:
    ks = None if row is None else row.ks.get("si_sdr")
    return "" if ks is None else format_pvalue(ks.pvalue)


def _paper(p: tuple[float, float, float, float] | None, group: int) -> str:
    return "" if p is None else f"{p[2 * group]:.2f} / {p[2 * group + 1]:.3f}"


def _episodes(t: Tables) -> str:
    """ "192 episodes per cell over 3 seeds" (every distinct count, should cells differ)."""
    stats = [s for rows in t.values() for r in rows.values() for s in r.stats.values()]
    n = "/".join(str(v) for v in sorted({s.n_episodes for s in stats}))
    seeds = "/".join(str(v) for v in sorted({s.n_seeds for s in stats}))
    return f"{n} episodes per cell over {seeds} seeds"


def _missing(what: str, source: Source, root: Path) -> str:
    return (f"*{what}: not evaluated yet ({source.path(root)} is missing); run "
            f"`{source.command()}`.*\n")  # fmt: skip


def main_table(title: str, ours: Tables, paper: Paper, bound: Tables | None = None) -> str:
    """Table 1 or 2: a row per method in the paper's order (ours not in the paper after)."""
    head = ("| Model | ours *Heard* SI-SDR / STFT | p | paper | ours *Unheard* SI-SDR / STFT "
            "| p | paper |\n|:---|---:|---:|---:|---:|---:|---:|")  # fmt: skip
    names = list(paper) + [m for g in GROUPS for m in ours.get(g, {}) if m not in paper]
    lines = [f"### {title} ({_episodes(ours)})", "", head]
    for m in dict.fromkeys(names):
        cells = []
        for i, g in enumerate(GROUPS):
            rows = ours.get(g, {})
            cells += [_cell(rows.get(m), rows), _p(rows.get(m)), _paper(paper.get(m), i)]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    bound = bound or {}
    for m in dict.fromkeys(n for g in GROUPS for n in bound.get(g, {})):
        cells = []
        for g in GROUPS:  # not a baseline: never bold, no test
            cells += [_cell(bound.get(g, {}).get(m), {}, with_std=False), "", ""]
        lines.append(f"| bound: {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def ablation_table(near: Tables | None, far: Tables | None, paper: Paper) -> str:
    """Table 3: near and far columns of ours, the paper's far columns beside (it has no near
    ablations); each cell "SI-SDR / STFT (KS p)"."""
    head = ("| Model | near *Heard* | near *Unheard* | far *Heard* | paper far *Heard* "
            "| far *Unheard* | paper far *Unheard* |\n"
            "|:---|---:|---:|---:|---:|---:|---:|")  # fmt: skip
    names = list(paper) + [m for t in (near, far) if t for g in GROUPS for m in t.get(g, {})]
    lines = ["### Table 3: ablations", "", head]
    for m in dict.fromkeys(names):
        cells = []
        for t, with_paper in ((near, False), (far, True)):
            for i, g in enumerate(GROUPS):
                rows = (t or {}).get(g, {})
                p = _p(rows.get(m))
                cells.append(_cell(rows.get(m), rows, with_std=False) + (f" (p {p})" if p else ""))
                if with_paper:
                    cells.append(_paper(paper.get(m), i))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render(root: Path) -> str:
    """Every table, from what is evaluated under `root`; a missing evaluation is named."""
    parts = ["# Tables 1-3, ours beside the paper's\n",
             "Ours: final step, test scenes (unseen), SI-SDR (dB, ground-truth phase) ± std over "
             "seeds / STFT distance; p: KS test of Move2Hear against the row (SI-SDR). Paper: "
             "Majumder et al. 2021, Tables 1-3.\n"]  # fmt: skip
    def source(*keys: str) -> str:
        return "From " + ", ".join(f"`{SOURCES[k].path(root)}`" for k in keys) + ".\n"

    t1, t2 = load(root, SOURCES["table1"]), load(root, SOURCES["table2"])
    if t1:
        parts += [main_table("Table 1: near-target", t1, PAPER_NEAR), source("table1")]
    else:
        parts.append(_missing("Table 1", SOURCES["table1"], root))
    if t2:
        bound = load(root, SOURCES["bound"], BOUND)
        parts += [main_table("Table 2: far-target", t2, PAPER_FAR, bound),
                  source("table2", *(["bound"] if bound else []))]  # fmt: skip
        if bound is None:
            parts.append(_missing("The privileged bound", SOURCES["bound"], root))
    else:
        parts.append(_missing("Table 2", SOURCES["table2"], root))
    an, af = load(root, SOURCES["ablations_near"]), load(root, SOURCES["ablations_far"])
    parts.append(ablation_table(an, af, PAPER_ABLATIONS))
    done = [k for k, t in (("ablations_near", an), ("ablations_far", af)) if t is not None]
    if done:
        parts.append(source(*done))
    for t, key in ((an, "ablations_near"), (af, "ablations_far")):
        if t is None:
            parts.append(_missing(f"Table 3 ({key.split('_')[1]})", SOURCES[key], root))
    return "\n".join(parts)


# --------------------------------------------------------------------------------------------
# tables.json: the evaluations of `reproduce --plan tables-mini` (or tables), machine-readable
# --------------------------------------------------------------------------------------------

# Per plan and task: the evaluation of seed 0's Move2Hear with every baseline and the
# ablations, then each later seed's Move2Hear (with that seed's learned baselines, where
# trained) on the same episodes (far_from_target: the far start's other rule).
def _evals(seeds: tuple[int, ...]) -> dict[str, tuple[str, ...]]:
    return {"near": tuple(f"eval-near-s{s}" for s in seeds),
            "far": tuple(f"eval-far-s{s}" for s in seeds),
            "far_from_target": tuple(f"eval-far-s{s}-target" for s in seeds)}  # fmt: skip


TABLES_EVALS = {"tables": _evals((0, 1)), "tables-mini": _evals(plans.MINI_SEEDS)}
PLAN_PRESETS = {"tables": "cpu", "tables-mini": "mini"}
DEFAULT_PLAN = "tables-mini"
MAIN = name("move2hear")
# The paper's ordering holds for a seed in a cell when it is above every baseline of the
# paper's table with KS p at most this (Tables 1-2: "p <= 0.05").
VERDICT_P = 0.05


def seed_row(k: int) -> str:
    return f"{MAIN} (seed {k})"


def eval_folder(root: Path, step_name: str, plan: str = DEFAULT_PLAN) -> Path:
    """The output folder of one of `plan`'s evaluation steps (in its run folder, or in that
    run's publication where the run folder does not hold it)."""
    step = next(s for s in reproduce.steps(plan) if s.name == step_name)
    return published.locate(root, Path(step.done).parent)


def load_results(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """An evaluation's per-episode results (`results_<cond>.npz`, `ablations_<cond>.npz`):
    method -> metric -> [seeds, episodes]."""
    out: dict[str, dict[str, np.ndarray]] = {}
    with np.load(path) as z:
        for key in z.files:
            method, metric = key.rsplit("/", 1)
            out.setdefault(method, {})[metric] = z[key]
    return out


def _flat(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, np.float64).reshape(-1)
    return v[np.isfinite(v)]


def json_row(values: list[dict], budget: dict, ref: dict | None) -> dict:
    """One method's cell from its training seeds' results (each metric -> [eval seeds,
    episodes], all on the same episodes): SI-SDR mean (every finite episode) and std (of the
    per-seed means), STFT distance mean, `n` episode results, its budgets, and the KS and
    paired (Wilcoxon) p-values of `ref` (Move2Hear; None for itself) against it. `ref` holds
    one [eval seeds, episodes] array per Move2Hear training seed; the paired test pairs each
    of them with this method's mean over its training seeds, episode by episode."""
    pooled = {k: np.concatenate([v[k] for v in values]) for k in ("si_sdr", "stft_distance")}
    sdr = stats.summarize(pooled["si_sdr"])
    row = {"si_sdr_mean": sdr.mean, "si_sdr_std": sdr.std,
           "stft_mean": stats.summarize(pooled["stft_distance"]).mean, "n": sdr.n_episodes,
           "env_steps": int(budget.get("env_steps", 0)),
           "refiner_env_steps": int(budget.get("refiner_env_steps", 0)),
           "ks_p": None, "paired_p": None}  # fmt: skip
    if len(values) > 1:
        row["seeds"] = len(values)
    if ref is not None:
        mine = np.mean([np.asarray(v["si_sdr"], np.float64) for v in values], axis=0)
        row["ks_p"] = stats.ks_2samp(_flat(np.concatenate(ref["si_sdr"])),
                                     _flat(pooled["si_sdr"])).pvalue
        row["paired_p"] = stats.paired_test(np.concatenate(ref["si_sdr"]),
                                            np.concatenate([mine] * len(ref["si_sdr"]))).pvalue
    return row


def task_rows(results: list[dict | None], budgets: list[dict]) -> dict:
    """Rows of one task and condition from its evaluations (seed 0's first; None: not run):
    every method of seed 0's evaluation, a learned baseline pooled over the evaluations that
    hold it, Move2Hear per training seed and pooled (the reference of every test)."""
    runs = [(r, b) for r, b in zip(results, budgets, strict=True) if r is not None]
    ref = {k: [r[MAIN][k] for r, _ in runs] for k in ("si_sdr", "stft_distance")}
    rows = {m: json_row([r[m] for r, _ in runs if m in r], budgets[0].get(m, {}), ref)
            for m in results[0] if m != MAIN}  # fmt: skip
    for k, (r, b) in enumerate(zip(results, budgets, strict=True)):
        if r is not None:
            rows[seed_row(k)] = json_row([r[MAIN]], b.get(MAIN, {}), None)
    rows[MAIN] = json_row([r[MAIN] for r, _ in runs], budgets[0].get(MAIN, {}), None)
    rows[MAIN]["seeds"] = len(runs)
    return rows


def _summary(folder: Path) -> dict | None:
    path = folder / "summary.json"
    return json.loads(path.read_text()).get("budgets", {}) if path.is_file() else None


def tables_json(root: Path, plan: str = DEFAULT_PLAN) -> dict:
    """tables.json of `plan`'s evaluations: {"near"|"far": {"heard"|"unheard": {METHOD:
    cell}}}, "far_from_target" in the same shape (starts 4-12 m from the target alone),
    Table 3's rows under "ablations" (Move2Hear seed 0's, tested against it), "verdict" per
    task, condition and Move2Hear seed, the plan's "preset", and "missing": the evaluation
    steps not run yet (a task without its seed 0 evaluation is left out)."""
    out: dict = {"preset": PLAN_PRESETS[plan], "near": {}, "far": {}, "far_from_target": {},
                 "ablations": {"near": {}, "far": {}}, "verdict": {}, "missing": []}
    done = {s.name for s in reproduce.steps(plan) if s.is_done(root)}
    for task, names in TABLES_EVALS[plan].items():
        folders = [eval_folder(root, s, plan) for s in names]
        # By the step's own marker: another step's summary.json may share its folder
        # (eval-near-extra writes eval/near-test before eval-near-s0 does).
        budgets = [_summary(f) if s in done else None for s, f in zip(names, folders)]
        out["missing"] += [s for s in names if s not in done]
        if budgets[0] is None:
            continue
        for cond in SOUNDS:
            files = [f / f"results_{cond}.npz" for f in folders]
            if not files[0].is_file():
                continue
            results = [load_results(p) if p.is_file() else None for p in files]
            out[task][cond] = task_rows(results, [b or {} for b in budgets])
            out["verdict"].setdefault(task, {})[cond] = verdict(results, task)
            abl = folders[0] / f"ablations_{cond}.npz"
            if abl.is_file():
                out["ablations"].setdefault(task, {})[cond] = ablation_rows(load_results(abl),
                                                                            budgets[0])
    return out


def verdict(results: list[dict | None], task: str) -> dict:
    """For each Move2Hear training seed: does the paper's ordering hold, i.e. is it above every
    baseline of the paper's table (each pooled over its training seeds) with KS p <= 0.05?
    "strongest" names the baseline that decides it: of those it fails against the one with
    the smallest margin, else the one it beats by the least."""
    paper = PAPER_NEAR if task == "near" else PAPER_FAR
    base = {m: [_flat(r[m]["si_sdr"]) for r in results if r is not None and m in r]
            for m in paper if m != MAIN and results[0] is not None and m in results[0]}
    by_seed = {}
    for k, r in enumerate(results):
        if r is None:
            continue
        mine = _flat(r[MAIN]["si_sdr"])
        cells = {}
        for m, vals in base.items():
            theirs = np.concatenate(vals)
            cells[m] = (float(mine.mean() - theirs.mean()), stats.ks_2samp(mine, theirs).pvalue)
        if not cells:  # seed 0's evaluation holds none of the paper's baselines
            continue
        strongest = min(cells, key=lambda m: (cells[m][0] > 0 and cells[m][1] <= VERDICT_P,
                                            cells[m][0]))  # fmt: skip
        margin, p = cells[strongest]
        by_seed[str(k)] = {"holds": all(d > 0 and q <= VERDICT_P for d, q in cells.values()),
                           "strongest": strongest, "margin_db": margin, "ks_p": p}  # fmt: skip
    held = sum(v["holds"] for v in by_seed.values())
    return {"seeds_holding": held, "seeds": len(by_seed), "baselines": sorted(base),
            "by_seed": by_seed}  # fmt: skip


def ablation_rows(rows: dict, budgets: dict) -> dict:
    """Table 3's rows of seed 0's evaluation, each tested against its Move2Hear (seed 0). The
    w/o f_R row is f_M alone (no f_R); w/o pi_N / pi_Q run Move2Hear's own networks."""
    ref = {k: [rows[MAIN][k]] for k in ("si_sdr", "stft_distance")}
    main = budgets.get(MAIN, {})
    out = {}
    for m, v in rows.items():
        budget = ({**main, "refiner_env_steps": 0} if m == name("no_refiner")
                  else budgets.get(m, main))  # fmt: skip
        out[seed_row(0) if m == MAIN else m] = json_row([v], budget,
                                                         None if m == MAIN else ref)
    return out


# The Markdown of tables.json: RESULTS.md holds it between these markers, and a test
# regenerates it from docs/results/tables.json (nothing in it is typed by hand).
JSON_BEGIN = "<!-- tables.json: begin (python -m m2h_jax.experiments.paper_tables --from-json) -->"
JSON_END = "<!-- tables.json: end -->"
JSON_TITLES = {"near": ("Table 1: near-target", PAPER_NEAR),
               "far": ("Table 2: far-target", PAPER_FAR),
               "far_from_target": ("Table 2, starts 4-12 m from the target alone", PAPER_FAR)}


def _json_cell(c: dict | None) -> list[str]:
    if c is None:
        return ["—", "", ""]
    p = lambda v: "" if v is None else format_pvalue(v)  # noqa: E731
    return [f"{c['si_sdr_mean']:.2f} ± {c['si_sdr_std']:.2f} / {c['stft_mean']:.3f}",
            p(c["ks_p"]), p(c["paired_p"])]


def _json_table(title: str, by_cond: dict, paper: Paper) -> str:
    """One table of tables.json: a row per method (the paper's order, then ours), per sound
    condition ours (SI-SDR mean ± std over seeds / STFT), the KS and paired p of pooled
    Move2Hear against the row, and the paper's; then each row's budgets."""
    present = [m for c in SOUNDS for m in by_cond.get(c, {})]
    seeds = sorted({m for m in present if m.startswith(f"{MAIN} (seed ")})
    names = [m for m in paper if m != MAIN] + [
        m for m in present if m not in paper and m != MAIN and m not in seeds] + [MAIN, *seeds]
    names = [m for m in dict.fromkeys(names) if any(m in by_cond.get(c, {}) for c in SOUNDS)]
    n = sorted({r["n"] for c in SOUNDS for r in by_cond.get(c, {}).values()})
    lines = [f"### {title} (test scenes; episode results per cell: {'/'.join(map(str, n))})",
             "", "| Model | *Heard* SI-SDR ± std / STFT | KS p | paired p | paper | *Unheard* "
             "SI-SDR ± std / STFT | KS p | paired p | paper | env steps | f_R env steps |",
             "|:---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for m in names:
        cells: list[str] = []
        for i, c in enumerate(SOUNDS):
            cells += _json_cell(by_cond.get(c, {}).get(m))
            cells.append(_paper(paper.get(m), i))
        any_cell = next(by_cond[c][m] for c in SOUNDS if m in by_cond.get(c, {}))
        cells += [f"{any_cell['env_steps']:,}", f"{any_cell['refiner_env_steps']:,}"]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _verdict_text(by_cond: dict) -> str:
    """One line per sound condition: for how many Move2Hear seeds the paper's ordering holds,
    and for each seed the strongest baseline against it (margin, KS p)."""
    lines = []
    for cond, v in by_cond.items():
        seeds = "; ".join(
            f"seed {k} {'holds' if s['holds'] else 'does not'} (strongest {s['strongest']}: "
            f"{s['margin_db']:+.2f} dB, KS p {format_pvalue(s['ks_p'])})"
            for k, s in v["by_seed"].items())  # fmt: skip
        lines.append(f"* {cond}: the paper's ordering (above every baseline, KS p ≤ "
                     f"{VERDICT_P}) holds for {v['seeds_holding']} of {v['seeds']} seeds; "
                     f"{seeds}.")  # fmt: skip
    return "\n".join(lines) + "\n" if lines else ""


def render_json(data: dict) -> str:
    """The Markdown of tables.json: Tables 1 and 2 (and Table 2 under the other start rule),
    Table 3, and the evaluations still missing."""
    preset = f" at the `{data['preset']}` preset" if data.get("preset") else ""
    parts = [f"Ours{preset}: final step, SI-SDR (dB, ground-truth phase) mean ± std over "
             "evaluation seeds / STFT distance; a learned baseline and Move2Hear pooled over "
             "their training seeds; p: pooled Move2Hear against the row, KS (the paper's test) "
             "and paired Wilcoxon on the same episodes. Paper: Majumder et al. 2021, Tables "
             "1-3.\n"]  # fmt: skip
    for task, (title, paper) in JSON_TITLES.items():
        if data.get(task):
            parts.append(_json_table(title, data[task], paper))
            parts.append(_verdict_text(data.get("verdict", {}).get(task, {})))
    for task in ("near", "far"):
        abl = data.get("ablations", {}).get(task)
        if abl:
            paper = PAPER_ABLATIONS if task == "far" else {}
            parts.append(_json_table(f"Table 3: ablations, {task}-target", abl,
                                     {**paper, seed_row(0): paper.get(MAIN)} if paper else {}))
    if data.get("missing"):
        parts.append("Not evaluated yet: " + ", ".join(f"`{m}`" for m in data["missing"]) + ".\n")
    return "\n".join(parts)


def results_block(text: str) -> str | None:
    """The tables.json block of RESULTS.md's text (between the markers), or None."""
    if JSON_BEGIN not in text:
        return None
    return text.split(JSON_BEGIN, 1)[1].split(JSON_END, 1)[0].strip("\n")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m m2h_jax.experiments.paper_tables",
        description="Print the paper's Tables 1-3 in its layout, ours beside the paper's, from "
        "the evaluations of python -m m2h_jax.experiments.reproduce (run from the repository "
        "root).",
    )
    p.add_argument("--root", type=Path, default=Path("."),
                   help="the repository root, where runs/ lives (default: the current folder)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help="also write the tables of --plan's evaluations (Move2Hear per seed "
                   "and pooled, every baseline, the ablations, with budgets, p-values and "
                   "the verdict per seed) as JSON here, e.g. docs/results/tables.json")
    p.add_argument("--plan", choices=sorted([*TABLES_EVALS, ROUND11]), default=DEFAULT_PLAN,
                   help=f"the reproduce plan whose evaluations are read (default "
                   f"{DEFAULT_PLAN}: issue 44's, at the mini preset; tables: issue 27's, cpu; "
                   f"{ROUND11}: the cpu tables of RESULTS.md's round 11, Markdown only)")
    p.add_argument("--from-json", type=Path, default=None, metavar="PATH",
                   help="print the Markdown of a tables.json (what RESULTS.md holds between "
                   "its tables.json markers) and nothing else")
    p.add_argument("--out", default="runs/tables.md",
                   help="also write the Markdown here, relative to --root (default "
                   "runs/tables.md; - to print only)")  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.from_json is not None:
        print(render_json(json.loads(args.from_json.read_text())))
        return 0
    if args.plan == ROUND11:
        if args.json is not None:
            parser.error(f"--json: --plan {ROUND11} has no tables.json (its evaluations "
                         f"predate it); use --plan {DEFAULT_PLAN} or --plan tables")
        text = render(args.root)
    else:
        data = tables_json(args.root, args.plan)
        text = render_json(data)
    print(text)
    if args.json is not None:
        path = atomic_write_json(args.root / args.json, data)
        missing = f" (not evaluated yet: {', '.join(data['missing'])})" if data["missing"] else ""
        print(f"tables.json written to {path}{missing}", file=sys.stderr)
    if args.out != "-":
        path = atomic_write_text(args.root / args.out, text)
        print(f"written to {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
