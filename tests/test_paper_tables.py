"""Tables 1-3 in the paper's layout (m2h_jax.experiments.paper_tables): each cell holds the
numbers of the evaluation's own table (checked against NumPy and SciPy on the same episodes), the
paper's numbers are the paper's (checked against its LaTeX source when it is beside the
repository), and an evaluation not run yet is named, never filled in."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from m2h_jax.constants import SOUNDS
from m2h_jax.experiments import paper_tables as P
from m2h_jax.experiments import reproduce
from m2h_jax.report import tables as report
from m2h_jax.report.stats import format_pvalue

PAPER_TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "move2hear_iccv21.tex"


def _results(methods: list[str], rng, shift: float = 0.0) -> dict:
    """method -> metric -> [3 seeds, 8 episodes]; Move2Hear `shift` dB better."""
    return {m: {"si_sdr": rng.normal(shift * (m == "Move2Hear"), 1.0, (3, 8)),
                "stft_distance": rng.uniform(0.1, 0.6, (3, 8))} for m in methods}  # fmt: skip


def _write(root: Path, key: str, tables: dict) -> None:
    path = P.SOURCES[key].path(root)
    report.write_tables(path.parent, path.stem, tables, title="t")


def test_cells_hold_the_evaluation_numbers(tmp_path):
    rng = np.random.default_rng(0)
    far = {g: _results(list(P.PAPER_FAR), rng, 2.0) for g in P.GROUPS}
    _write(tmp_path, "table2", {g: report.results_table(far[g]) for g in P.GROUPS})
    oracle = {g: _results(["oracle pi_N (privileged)"], rng) for g in P.GROUPS}
    _write(tmp_path, "bound", {**{g: report.results_table(_results(["Move2Hear"], rng))
                                  for g in P.GROUPS},
                               **{(P.BOUND, g): report.results_table(oracle[g], None)
                                  for g in P.GROUPS}})  # fmt: skip
    text = P.render(tmp_path)
    t2, t3 = text.split("### Table 3")
    rows = {line.split(" | ")[0][2:]: line.strip("| ").split(" | ")
            for line in t2.splitlines() if line.startswith("| ")}  # fmt: skip
    # Stand In-Place, unheard: mean over all episodes, std over the seeds' means, KS p of
    # Move2Hear against it over the pooled episodes, then the paper's unheard numbers.
    r = far["Unheard"]["Stand In-Place"]
    want = f"{r['si_sdr'].mean():.2f} ± {r['si_sdr'].mean(axis=1).std(ddof=1):.2f} / "
    p = stats.ks_2samp(far["Unheard"]["Move2Hear"]["si_sdr"].ravel(), r["si_sdr"].ravel()).pvalue
    cells = rows["Stand In-Place"]
    assert cells[4].startswith(want) and cells[4].endswith(f"{r['stft_distance'].mean():.3f}")
    assert cells[5] == format_pvalue(p)
    assert cells[6] == "0.09 / 0.416" and cells[3] == "0.74 / 0.390"
    # Move2Hear (2 dB better by construction) is bold in SI-SDR and has no p of its own.
    assert rows["Move2Hear"][1].startswith("**") and rows["Move2Hear"][2] == ""
    assert rows["Move2Hear"][3] == "3.50 / 0.291"
    # The bound row: its own numbers, no test, never bold.
    b = oracle["Heard"]["oracle pi_N (privileged)"]
    bound = rows["bound: oracle pi_N (privileged)"]
    assert bound[1] == f"{b['si_sdr'].mean():.2f} / {b['stft_distance'].mean():.3f}"
    assert "**" not in " ".join(bound)
    assert "(24 episodes per cell over 3 seeds)" in text
    src = P.SOURCES["table2"].path(tmp_path), P.SOURCES["bound"].path(tmp_path)
    assert f"From `{src[0]}`, `{src[1]}`" in t2
    # What is not evaluated is named with its command, and nothing is made up for it.
    assert "Table 1: not evaluated yet" in text and "--only eval-near`" in text
    assert "Table 3 (far): not evaluated yet" in text
    (abl,) = [x for x in t3.splitlines() if x.startswith("| w/o f_R |")]
    assert abl.strip("| ").split(" | ")[1:] == ["—", "—", "—", "2.64 / 0.320", "—", "1.57 / 0.361"]


def test_ablation_cells_carry_their_p(tmp_path):
    rng = np.random.default_rng(1)
    abl = {g: _results(["Move2Hear", "w/o f_R", "w/o vision"], rng, 1.0) for g in P.GROUPS}
    _write(tmp_path, "ablations_near", {g: report.results_table(abl[g]) for g in P.GROUPS})
    text = P.render(tmp_path)
    (line,) = [x for x in text.splitlines() if x.startswith("| w/o vision |")]
    r, ref = abl["Heard"]["w/o vision"], abl["Heard"]["Move2Hear"]["si_sdr"].ravel()
    p = format_pvalue(stats.ks_2samp(ref, r["si_sdr"].ravel()).pvalue)
    near_heard = line.strip("| ").split(" | ")[1].replace("**", "")
    assert near_heard == f"{r['si_sdr'].mean():.2f} / {r['stft_distance'].mean():.3f} (p {p})"
    assert "Table 3 (near)" not in text and "Table 3 (far): not evaluated" in text


def test_main_writes_the_markdown(tmp_path, capsys):
    # The default plan's Markdown is its tables.json's (nothing evaluated: all named missing).
    assert P.main(["--root", str(tmp_path)]) == 0
    out = (tmp_path / "runs" / "tables.md").read_text()
    assert out.strip() == capsys.readouterr().out.strip()
    assert out.strip() == P.render_json(P.tables_json(tmp_path, P.DEFAULT_PLAN)).strip()
    assert "Not evaluated yet: `eval-near-s0`" in out
    assert P.main(["--root", str(tmp_path), "--out", "-"]) == 0
    assert capsys.readouterr().out.strip() == out.strip()
    # round 11's tables come from its own evaluations' files, and it has no tables.json.
    assert P.main(["--root", str(tmp_path), "--plan", "round11", "--out", "-"]) == 0
    assert capsys.readouterr().out.strip() == P.render(tmp_path).strip()
    with pytest.raises(SystemExit) as e:
        P.main(["--root", str(tmp_path), "--plan", "round11", "--json", "t.json"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--json: --plan round11 has no tables.json" in err


# The paper's row labels, as its LaTeX writes them.
TEX_NAMES = {"Novelty": "Novelty~\\citep{bellemare2016unifying}",
             "AV Navigator": "AV Navigator~\\citep{chen2020soundspaces}",
             "Move2Hear": "Move2Hear (Ours)", "w/o f_R": "Move2Hear w/o $f^R$",
             "w/o vision": "Move2Hear w/o $V_t$", "w/o pi_N": "Move2Hear w/o $\\pi^\\mathcal{N}$",
             "w/o pi_Q": "Move2Hear w/o $\\pi^\\mathcal{Q}$"}  # fmt: skip


def _tex_rows(tex: str, caption: str) -> dict[str, tuple[float, ...]]:
    """label -> the four numbers of each row of the tabular just before `caption`."""
    end = tex.index(caption)
    body = tex[tex.rindex("\\begin{tabular}", 0, end):end]
    rows = {}
    for line in body.splitlines():
        parts = [p.strip() for p in line.split("&")]
        if len(parts) == 5:
            nums = [re.sub(r"\\textbf\{([^}]*)\}", r"\1", p).strip(" \\") for p in parts[1:]]
            try:
                rows[parts[0]] = tuple(float(n) for n in nums)
            except ValueError:
                continue  # the header
    return rows


@pytest.mark.skipif(not PAPER_TEX.is_file(), reason="the paper's source is not beside the repo")
def test_paper_numbers_are_the_papers():
    tex = PAPER_TEX.read_text()
    near = _tex_rows(tex, "\\caption{Near-Target AAViSS")
    far = _tex_rows(tex, "\\caption{Far-Target AAViSS")
    for ours, theirs in ((P.PAPER_NEAR, near), (P.PAPER_FAR, far)):
        assert len(theirs) == len(ours)
        for name, nums in ours.items():
            assert theirs[TEX_NAMES.get(name, name)] == nums, name
    abl = _tex_rows(tex, "\\caption{Ablation of our Move2Hear model on Far-Target")
    assert len(abl) == len(P.PAPER_ABLATIONS)
    for name, nums in P.PAPER_ABLATIONS.items():
        assert abl["Move2Hear" if name == "Move2Hear" else TEX_NAMES[name]] == nums, name


def _write_eval(root: Path, step: str, results: dict, budgets: dict, ablations=None,
                plan: str = "tables-mini") -> None:
    """An evaluation folder as `python -m m2h_jax.eval` leaves it: per-episode results per
    condition, summary.json with the methods' budgets (and the ablations' per-episode rows)."""
    import json

    from m2h_jax.eval import runner

    folder = P.eval_folder(root, step, plan)
    folder.mkdir(parents=True)
    for cond in SOUNDS:
        runner.save_results(folder / f"results_{cond}.npz", results)
        if ablations is not None:
            runner.save_results(folder / f"ablations_{cond}.npz", ablations)
    (folder / "summary.json").write_text(json.dumps({"budgets": budgets}))
    # The step's own marker (reproduce's), holding what it must.
    planned = next(s for s in reproduce.steps(plan) if s.name == step)
    (root / planned.done).write_text("\n".join(("marker", *planned.holds)) + "\n")


def test_tables_json_pools_the_seeds_and_tests_every_row_against_the_pool(tmp_path):
    """tables.json (issue 44's shape): Move2Hear per seed and pooled over its three training
    seeds, a learned baseline pooled over its two, each baseline tested against the pool, by
    hand with NumPy and SciPy on the same arrays; budgets from the evaluations' summaries;
    the plan's preset; the evaluations not run are named as missing."""
    rng = np.random.default_rng(1)
    s0 = _results(["Stand In-Place", "Random", "Novelty", "Move2Hear"], rng, shift=0.5)
    s1 = _results(["Novelty", "Move2Hear"], rng, shift=0.8)
    s2 = _results(["Move2Hear"], rng, shift=0.2)
    b0 = {"Move2Hear": {"env_steps": 1002240, "refiner_env_steps": 1002240},
          "Stand In-Place": {"env_steps": 0, "refiner_env_steps": 1002240},
          "Random": {"env_steps": 0, "refiner_env_steps": 2000},
          "Novelty": {"env_steps": 1002240, "refiner_env_steps": 1002240}}  # fmt: skip
    abl = {"Move2Hear": s0["Move2Hear"], "w/o f_R": _results(["x"], rng)["x"]}
    _write_eval(tmp_path, "eval-near-s0", s0, b0, abl)
    _write_eval(tmp_path, "eval-near-s1", s1, {"Move2Hear": {"env_steps": 1002240}})
    _write_eval(tmp_path, "eval-near-s2", s2, {"Move2Hear": {"env_steps": 1002240}})
    # Another step's summary.json in eval-far-s0's folder (as eval-far-extra leaves it) does
    # not make eval-far-s0 evaluated: its own marker decides.
    far = P.eval_folder(tmp_path, "eval-far-s0")
    far.mkdir(parents=True)
    (far / "summary.json").write_text('{"budgets": {}}')
    out = P.tables_json(tmp_path)
    assert out["preset"] == "mini" and out["far"] == {}
    assert out["missing"] == ["eval-far-s0", "eval-far-s1", "eval-far-s2", "eval-far-s0-target",
                              "eval-far-s1-target", "eval-far-s2-target"]  # fmt: skip
    heard = out["near"]["heard"]
    assert set(heard) == {"Stand In-Place", "Random", "Novelty", "Move2Hear",
                          "Move2Hear (seed 0)", "Move2Hear (seed 1)", "Move2Hear (seed 2)"}
    keys = {"si_sdr_mean", "si_sdr_std", "stft_mean", "n", "env_steps", "refiner_env_steps",
            "ks_p", "paired_p"}  # fmt: skip
    assert all(keys <= set(r) for r in heard.values())
    runs = [s0, s1, s2]
    pooled = np.concatenate([s["Move2Hear"]["si_sdr"] for s in runs])  # [9, 8]
    m = heard["Move2Hear"]
    assert m["si_sdr_mean"] == pytest.approx(pooled.mean(), abs=1e-12)
    assert m["si_sdr_std"] == pytest.approx(np.std(pooled.mean(1), ddof=1), abs=1e-12)
    assert m["n"] == 72 and m["seeds"] == 3 and m["ks_p"] is None
    assert heard["Move2Hear (seed 2)"]["si_sdr_mean"] == pytest.approx(
        s2["Move2Hear"]["si_sdr"].mean())
    stand = s0["Stand In-Place"]["si_sdr"]
    r = heard["Stand In-Place"]
    assert r["ks_p"] == pytest.approx(
        stats.ks_2samp(pooled.ravel(), stand.ravel(), method="exact").pvalue, rel=1e-6)
    d = np.concatenate([s["Move2Hear"]["si_sdr"] - stand for s in runs])
    wil = stats.wilcoxon(d.ravel(), method="approx", correction=False, zero_method="wilcox")
    assert r["paired_p"] == pytest.approx(wil.pvalue, rel=1e-6)
    assert (r["env_steps"], r["refiner_env_steps"], r["n"]) == (0, 1002240, 24)
    assert heard["Random"]["refiner_env_steps"] == 2000
    # Novelty: pooled over its two training seeds, paired on its per-episode seed mean.
    nov = np.concatenate([s0["Novelty"]["si_sdr"], s1["Novelty"]["si_sdr"]])
    r = heard["Novelty"]
    assert (r["n"], r["seeds"]) == (48, 2) and r["si_sdr_mean"] == pytest.approx(nov.mean())
    assert r["ks_p"] == pytest.approx(
        stats.ks_2samp(pooled.ravel(), nov.ravel(), method="exact").pvalue, rel=1e-6)
    nov_mean = (s0["Novelty"]["si_sdr"] + s1["Novelty"]["si_sdr"]) / 2
    d = np.concatenate([s["Move2Hear"]["si_sdr"] - nov_mean for s in runs])
    wil = stats.wilcoxon(d.ravel(), method="approx", correction=False, zero_method="wilcox")
    assert r["paired_p"] == pytest.approx(wil.pvalue, rel=1e-6)
    ab = out["ablations"]["near"]["heard"]
    assert set(ab) == {"Move2Hear (seed 0)", "w/o f_R"}
    assert ab["w/o f_R"]["refiner_env_steps"] == 0 and ab["Move2Hear (seed 0)"]["ks_p"] is None
    assert ab["w/o f_R"]["ks_p"] == pytest.approx(stats.ks_2samp(
        s0["Move2Hear"]["si_sdr"].ravel(), abl["w/o f_R"]["si_sdr"].ravel(),
        method="exact").pvalue, rel=1e-6)  # fmt: skip


def test_verdict_counts_the_seeds_above_every_baseline(tmp_path):
    """The verdict per seed, against hand-made episodes: a seed 3 dB above every baseline
    holds (KS p tiny), one 3 dB below the best baseline does not and names that one, one level with
    it does not (KS p large)."""
    rng = np.random.default_rng(3)

    def res(mean):
        return {"si_sdr": rng.normal(mean, 0.3, (3, 40)), "stft_distance": np.ones((3, 40))}

    s0 = {"Stand In-Place": res(0.0), "Proximity Prior": res(1.0), "Novelty": res(0.5),
          "Move2Hear": res(4.0)}  # fmt: skip
    s1 = {"Novelty": res(0.5), "Move2Hear": res(-2.0)}
    s2 = {"Move2Hear": res(1.0)}
    for k, s in enumerate((s0, s1, s2)):
        _write_eval(tmp_path, f"eval-near-s{k}", s, {})
    v = P.tables_json(tmp_path)["verdict"]["near"]["heard"]
    assert (v["seeds_holding"], v["seeds"]) == (1, 3)
    assert v["baselines"] == ["Novelty", "Proximity Prior", "Stand In-Place"]
    assert v["by_seed"]["0"]["holds"] and v["by_seed"]["0"]["ks_p"] < 1e-10
    assert v["by_seed"]["0"]["strongest"] == "Proximity Prior"
    mine, prox = s0["Move2Hear"]["si_sdr"], s0["Proximity Prior"]["si_sdr"]
    assert v["by_seed"]["0"]["margin_db"] == pytest.approx(mine.mean() - prox.mean())
    s1v = v["by_seed"]["1"]
    assert not s1v["holds"] and s1v["strongest"] == "Proximity Prior" and s1v["margin_db"] < -2
    s2v = v["by_seed"]["2"]
    assert not s2v["holds"] and s2v["strongest"] == "Proximity Prior" and s2v["ks_p"] > 0.05
    md = P.render_json(P.tables_json(tmp_path))
    assert "holds for 1 of 3 seeds" in md and "seed 1 does not (strongest Proximity Prior" in md


def test_tables_json_markdown_shows_each_cell_and_budget(tmp_path):
    rng = np.random.default_rng(2)
    s0 = _results(["Stand In-Place", "Move2Hear"], rng, shift=0.5)
    s1 = _results(["Move2Hear"], rng, shift=0.5)
    budget = {"env_steps": 1000320, "refiner_env_steps": 1000320}
    _write_eval(tmp_path, "eval-near-s0", s0, {"Move2Hear": budget,
                                              "Stand In-Place": {"refiner_env_steps": 7}},
                plan="tables")
    _write_eval(tmp_path, "eval-near-s1", s1, {"Move2Hear": budget}, plan="tables")
    data = P.tables_json(tmp_path, "tables")
    assert data["preset"] == "cpu"
    md = P.render_json(data)
    lines = {ln.split(" | ")[0].lstrip("| "): ln for ln in md.splitlines() if ln.startswith("| ")}
    cell = data["near"]["heard"]["Stand In-Place"]
    assert (f"{cell['si_sdr_mean']:.2f} ± {cell['si_sdr_std']:.2f} / {cell['stft_mean']:.3f}"
            in lines["Stand In-Place"])  # fmt: skip
    assert lines["Stand In-Place"].endswith("| 0 | 7 |")
    assert "3.49 / 0.287" in lines["Stand In-Place"]  # the paper's heard cell beside ours
    assert lines["Move2Hear (seed 1)"].endswith("| 1,000,320 | 1,000,320 |")
    order = [k for k in lines if k in ("Stand In-Place", "Move2Hear", "Move2Hear (seed 0)")]
    assert order == ["Stand In-Place", "Move2Hear", "Move2Hear (seed 0)"]
    assert "`eval-far-s0`" in md  # named, never filled in
    assert "at the `cpu` preset" in md


def test_results_md_tables_are_tables_json_regenerated():
    """RESULTS.md's tables.json block is exactly what paper_tables renders from
    docs/results/tables.json (and there is no such block without the file)."""
    import json

    root = Path(__file__).resolve().parents[1]
    block = P.results_block((root / "RESULTS.md").read_text())
    path = root / "docs" / "results" / "tables.json"
    if not path.is_file():
        assert block is None, "RESULTS.md has a tables.json block but no tables.json"
        return
    assert block is not None, "docs/results/tables.json exists but RESULTS.md lacks its block"
    assert block.strip() == P.render_json(json.loads(path.read_text())).strip()
