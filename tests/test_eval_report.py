"""Evaluation reporting: KS test vs SciPy, SPL, table writers, figures, episode media."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import scipy.stats
import soundfile as sf
from PIL import Image

from m2h_jax.report import breakdowns, media, plots, stats
from m2h_jax.report import tables as report

# --------------------------------------------------------------------------------------------
# stats
# --------------------------------------------------------------------------------------------

RNG = np.random.default_rng(1234)
EXACT_CASES = [
    (RNG.normal(size=5), RNG.normal(0.5, size=7)),
    (RNG.normal(size=10), RNG.normal(1.0, size=10)),  # equal sizes
    (RNG.normal(size=20), RNG.normal(0.5, size=35)),
    (RNG.normal(size=40), RNG.normal(0.7, size=60)),
    (RNG.normal(size=100), RNG.normal(0.3, size=100)),
    (RNG.normal(size=37), RNG.normal(0.4, size=250)),
    (RNG.normal(size=1), RNG.normal(size=50)),
    (RNG.integers(0, 4, 30).astype(float), RNG.integers(1, 5, 45).astype(float)),  # ties
    (RNG.integers(0, 3, 50).astype(float), RNG.integers(0, 3, 50).astype(float)),  # ties
    (np.repeat([1.0, 2.0, 3.0], [5, 5, 5]), np.repeat([1.0, 2.0, 3.0], [2, 8, 5])),
]


@pytest.mark.parametrize("a, b", EXACT_CASES)
def test_ks_exact_matches_scipy(a, b):
    ours = stats.ks_2samp(a, b, method="exact")
    ref = scipy.stats.ks_2samp(a, b, method="exact")
    assert ours.method == "exact"
    assert ours.statistic == pytest.approx(ref.statistic, abs=1e-12)
    assert ours.pvalue == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-14)
    # "auto" picks exact for these sizes (n1 * n2 <= 10000)
    assert stats.ks_2samp(a, b).pvalue == ours.pvalue


def test_ks_clearly_different_and_identical():
    a = RNG.normal(size=60)
    b = RNG.normal(3.0, size=80)
    ours = stats.ks_2samp(a, b)
    ref = scipy.stats.ks_2samp(a, b, method="exact")
    assert ours.statistic > 0.9
    assert ours.pvalue == pytest.approx(ref.pvalue, rel=1e-6)
    assert ours.pvalue < 1e-20
    # D = 1: only the two "all of one sample first" lattice paths reach it
    sep = stats.ks_2samp(a[:7], 10.0 + b[:9])
    assert sep.statistic == 1.0 and sep.pvalue == pytest.approx(2 / math.comb(16, 7), rel=1e-12)
    same = stats.ks_2samp(a, a.copy())
    assert same.statistic == 0.0 and same.pvalue == 1.0
    assert stats.ks_2samp(a, a, method="asymp").pvalue == 1.0
    # order and duplication-invariance of D; symmetric in the two samples
    assert stats.ks_2samp(b, a).pvalue == pytest.approx(ours.pvalue, rel=1e-9)


@pytest.mark.parametrize(
    "n1, n2, shift", [(300, 400, 0.15), (1000, 1500, 0.1), (3000, 3000, 0.06), (500, 2000, 0.2)]
)
def test_ks_asymptotic_close_to_scipy(n1, n2, shift):
    rng = np.random.default_rng(n1 + n2)
    a, b = rng.normal(size=n1), rng.normal(shift, size=n2)
    ours = stats.ks_2samp(a, b)  # n1 * n2 > 10000: asymptotic
    ref = scipy.stats.ks_2samp(a, b, method="asymp")
    assert ours.method == "asymp"
    assert ours.statistic == pytest.approx(ref.statistic, abs=1e-12)
    assert 1e-8 < ref.pvalue < 0.9  # a non-trivial p-value
    assert ours.pvalue == pytest.approx(ref.pvalue, rel=0.05)
    # the exact recursion also scales to evaluation-sized samples and agrees with SciPy's
    if n1 * n2 <= 1_000_000:
        ex = stats.ks_2samp(a, b, method="exact")
        assert ex.pvalue == pytest.approx(
            scipy.stats.ks_2samp(a, b, method="exact").pvalue, rel=1e-6
        )


def test_kolmogorov_sf_matches_scipy():
    for lam in (0.2, 0.6, 1.0, 1.17, 1.19, 1.5, 2.5):
        assert stats.kolmogorov_sf(lam) == pytest.approx(scipy.stats.kstwobign.sf(lam), rel=1e-10)


def test_summarize():
    v = np.array([[1.0, 2.0, 3.0], [2.0, 3.0, 4.0], [4.0, 5.0, np.nan]])
    s = stats.summarize(v)
    seed_means = np.array([2.0, 3.0, 4.5])
    assert s.mean == pytest.approx(np.mean([1, 2, 3, 2, 3, 4, 4, 5]))
    assert s.std == pytest.approx(np.std(seed_means, ddof=1))
    assert s.sem == pytest.approx(np.std(seed_means, ddof=1) / math.sqrt(3))
    assert (s.n_seeds, s.n_episodes) == (3, 8)
    one = stats.summarize(np.array([1.0, 3.0]))
    assert (one.mean, one.std, one.n_seeds) == (2.0, 0.0, 1)


# --------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------


def test_spl_hand_case():
    success = np.array([1, 1, 0, 1])
    shortest = np.array([4.0, 5.0, 3.0, 2.0])
    path = np.array([8.0, 5.0, 10.0, 1.0])  # last: shorter than l (clipped to 1)
    # (4/8 + 5/5 + 0 + 2/2) / 4 = 2.5 / 4
    assert stats.spl(success, shortest, path) == pytest.approx(0.625)
    assert stats.spl_terms(success, shortest, path) == pytest.approx([0.5, 1.0, 0.0, 1.0])
    assert stats.spl([1, 0], [0.0, 0.0], [0.0, 0.0]) == 0.5  # started on the goal


def _fake_results(seed: int, methods: dict[str, float], eps: int = 40) -> dict:
    rng = np.random.default_rng(seed)
    return {
        m: {
            "si_sdr": mu + rng.normal(0, 1.0, (3, eps)),
            "stft_distance": 0.3 - 0.01 * mu + rng.normal(0, 0.01, (3, eps)),
        }
        for m, mu in methods.items()
    }


METHODS = {"Stand In-Place": 3.4, "Random": 3.6, "Novelty": 3.8, "Move2Hear": 4.4}


def test_results_table_values():
    res = _fake_results(0, METHODS)
    rows = report.results_table(res, "Move2Hear")
    assert [r.method for r in rows] == list(METHODS)
    r = rows[1]
    v = res["Random"]["si_sdr"]
    assert r.stats["si_sdr"].mean == pytest.approx(v.mean())
    assert r.stats["si_sdr"].std == pytest.approx(v.mean(1).std(ddof=1))
    ks = stats.ks_2samp(res["Move2Hear"]["si_sdr"].ravel(), v.ravel())
    assert r.ks["si_sdr"].pvalue == pytest.approx(ks.pvalue)
    assert r.ks["si_sdr"].method == "asymp"  # 120 x 120 pooled episodes
    assert rows[-1].ks["si_sdr"] is None
    with pytest.raises(KeyError):
        report.results_table(res, "Oracle")


def _md_rows(md: str) -> list[list[str]]:
    return [
        [c.strip() for c in line.strip().strip("|").split("|")]
        for line in md.splitlines()
        if line.startswith("|")
    ]


def test_tables_round_trip(tmp_path):
    tables = {
        "Heard": report.results_table(_fake_results(1, METHODS), "Move2Hear"),
        "Unheard": report.results_table(_fake_results(2, METHODS), "Move2Hear"),
    }
    paths = report.write_tables(tmp_path, "near_target", tables, title="Table 1: near-target")
    assert {k: p.name for k, p in paths.items()} == {
        "md": "near_target.md",
        "csv": "near_target.csv",
        "json": "near_target.json",
    }
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries

    # CSV parses back to the same numbers
    with open(paths["csv"], newline="") as f:
        lines = list(csv.DictReader(f))
    assert len(lines) == 2 * len(METHODS) * 2
    by = {(x["group"], x["method"], x["metric"]): x for x in lines}
    for group, rows in tables.items():
        for r in rows:
            for m, s in r.stats.items():
                x = by[(group, r.method, m)]
                assert float(x["mean"]) == s.mean and float(x["std"]) == s.std
                assert int(x["n_seeds"]) == 3 and int(x["n_episodes"]) == 120
                if r.method == "Move2Hear":
                    assert x["ks_pvalue"] == ""
                else:
                    assert float(x["ks_pvalue"]) == r.ks[m].pvalue
                    assert x["reference"] == "Move2Hear"

    # JSON round trip restores the rows exactly
    back = report.read_tables_json(paths["json"])
    assert back == {k: list(v) for k, v in tables.items()}
    assert json.loads(paths["json"].read_text())["title"] == "Table 1: near-target"

    # Markdown: paper layout, best per column bold, p-values present
    md = paths["md"].read_text()
    grid = _md_rows(md)
    header = grid[0]
    assert header[:3] == ["Model", "*Heard* SI-SDR ↑", "*Heard* STFT ↓"]
    assert "*Unheard* SI-SDR ↑" in header and "*Unheard* p (SI-SDR)" in header
    body = {row[0]: row for row in grid[2:]}
    assert list(body) == list(METHODS)
    for g, rows in tables.items():
        for metric, pick in (("si_sdr", max), ("stft_distance", min)):
            col = header.index(f"*{g}* {report.METRICS[metric].label}")
            best = pick(rows, key=lambda r: r.stats[metric].mean).method
            for method, row in body.items():
                assert row[col].startswith("**") == (method == best), (g, metric, method)
            pcol = header.index(f"*{g}* p ({report.METRICS[metric].label[:-2]})")
            for r in rows:
                cell = body[r.method][pcol]
                if r.ks[metric] is None:
                    assert cell == "—"
                else:
                    assert float(cell) == pytest.approx(r.ks[metric].pvalue, rel=0.06, abs=1e-3)
    s = tables["Heard"][0].stats["si_sdr"]
    assert f"{s.mean:.2f} ± {s.std:.2f}" in body["Stand In-Place"][1]
    assert "Kolmogorov-Smirnov" in md

    fn = report.markdown_table(tables, pvalues="footnote")
    assert "p (SI-SDR)" not in fn and "Move2Hear vs Random p = " in fn


def test_pair_and_navigation_layouts(tmp_path):
    pairs = ("S vs S", "S vs M", "S vs B", "M vs B")
    methods = {"Proximity Prior": 3.4, "Novelty": 3.6, "Move2Hear": 4.0}
    tables = {
        (cond, p): report.results_table(
            _fake_results(10 * i + j, methods, 20), "Move2Hear", metrics=("si_sdr",)
        )
        for i, cond in enumerate(("Heard", "Unheard"))
        for j, p in enumerate(pairs)
    }
    md = report.markdown_table(tables, metrics=("si_sdr",), pvalues="none")
    grid = _md_rows(md)
    assert grid[0] == ["Model", *(f"*{p}*" for p in pairs)]
    assert grid[2][0] == "**Heard**" and grid[6][0] == "**Unheard**"
    assert [r[0] for r in grid[3:6]] == list(methods)
    for b, block_rows in (("Heard", grid[3:6]), ("Unheard", grid[7:10])):
        for j, p in enumerate(pairs):
            best = max(tables[(b, p)], key=lambda r: r.stats["si_sdr"].mean).method
            assert [r[0] for r in block_rows if r[1 + j].startswith("**")] == [best]
    assert "episodes per cell: 60)" in md  # one size for all (3 seeds x 20): said once

    sized = {  # scenario pairs hold different episode counts: the footnote names each cell's
        (cond, p): report.results_table(
            _fake_results(j, methods, 10 + j + 5 * i), "Move2Hear", metrics=("si_sdr",)
        )
        for i, cond in enumerate(("Heard", "Unheard"))
        for j, p in enumerate(pairs)
    }
    md = report.markdown_table(sized, metrics=("si_sdr",), pvalues="none")
    assert "episodes per cell: Heard / S vs S 30; Heard / S vs M 33;" in md  # pooled seeds
    assert "Unheard / M vs B 54)" in md

    rng = np.random.default_rng(5)

    def nav(p_success: float) -> dict:
        s = (rng.random((3, 50)) < p_success).astype(float)
        l = rng.uniform(4, 12, (3, 50))
        p = l * rng.uniform(1, 3, (3, 50))
        return {"spl": stats.spl_terms(s, l, p), "success": s}

    nav_tables = {
        "Heard": report.results_table({"Random": nav(0.06)}, None, ("spl", "success")),
        ("Standard Split", "Heard"): report.results_table(
            {"AV Navigator": nav(0.3), "Move2Hear": nav(0.7)}, "Move2Hear", ("spl", "success")
        ),
    }
    paths = report.write_tables(tmp_path, "navigation", nav_tables, title="Navigation")
    grid = _md_rows(paths["md"].read_text())
    assert grid[0][:3] == ["Model", "*Heard* SPL ↑", "*Heard* SR ↑"]
    rows = {r[0]: r for r in grid[2:]}
    assert "**Standard Split**" in rows
    sr = nav_tables[("Standard Split", "Heard")][1].stats["success"].mean
    assert rows["Move2Hear"][2].startswith(f"**{100 * sr:.1f}")  # percent, bold in its block
    assert "SR in %" in paths["md"].read_text()


# --------------------------------------------------------------------------------------------
# plots
# --------------------------------------------------------------------------------------------


def _png(path, size=(600, 400)):
    assert path.exists() and path.stat().st_size > 2000
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == size
        arr = np.asarray(im.convert("L"))
    assert arr.std() > 5  # something drawn, not a blank canvas
    return arr


def test_plots_write_pngs(tmp_path):
    rng = np.random.default_rng(0)
    curves = {m: mu + np.cumsum(rng.random((3, 21)) * 0.05, 1) for m, mu in METHODS.items()}
    p = plots.plot_step_curves(tmp_path / "steps.png", curves, title="Fig. 3a")
    assert p == tmp_path / "steps.png"
    _png(p)
    noise = {
        m: {snr: (mu - 10 / snr, 0.1) for snr in (10, 20, 30, 40)} for m, mu in METHODS.items()
    }
    noise["Move2Hear w/o f^R"] = {snr: (3.0 - 10 / snr, 0.1) for snr in (10, 20, 30, 40)}
    _png(plots.plot_noise(tmp_path / "noise.png", noise, dashed=["Move2Hear w/o f^R"]))
    bars = {m: {"Heard": (mu, 0.1), "Unheard": (mu - 1, 0.15)} for m, mu in METHODS.items()}
    _png(plots.plot_bars(tmp_path / "k3.png", bars, size=(5.0, 3.0), dpi=80), (400, 240))
    dist = {m: (rng.uniform(1, 8, 200), mu + rng.normal(0, 1, 200)) for m, mu in METHODS.items()}
    _png(plots.plot_vs_distance(tmp_path / "dist.png", dist, bins=5))
    _png(
        plots.plot_switch_time(
            tmp_path / "switch.png",
            {c: {t: (3 + t / 100 - i, 0.1) for t in (20, 40, 60, 80, 100)}
             for i, c in enumerate(("heard", "unheard"))},
        )
    )
    assert sorted(x.name for x in tmp_path.iterdir()) == [
        "dist.png",
        "k3.png",
        "noise.png",
        "steps.png",
        "switch.png",
    ]


def test_binned_means():
    x = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 3.9])
    y = np.array([1.0, 3.0, 5.0, 7.0, 9.0, np.nan])
    c, m, e, n = plots.binned_means(x, y, [0.0, 1.0, 2.0, 3.0, 4.0])
    assert c.tolist() == [0.5, 1.5, 2.5] and m.tolist() == [2.0, 6.0, 9.0]
    assert n.tolist() == [2, 2, 1] and e[0] == pytest.approx(np.std([1, 3], ddof=1) / np.sqrt(2))


# --------------------------------------------------------------------------------------------
# media
# --------------------------------------------------------------------------------------------


def _record(scenes, with_views: bool) -> media.EpisodeRecord:
    from m2h_jax import dsp

    rng = np.random.default_rng(3)
    s = 1
    n_valid = int(np.asarray(scenes.num_nodes)[s])
    nxt = np.asarray(scenes.next_node)[s]
    node, head, nodes, heads = 0, 0, [0], [0]
    for _ in range(6):  # a real walk on the graph: forward when possible, else turn left
        if nxt[node, head] != node:
            node = int(nxt[node, head])
        else:
            head = (head + 1) % 4
        nodes.append(node)
        heads.append(head)
    t = np.arange(16000) / 16000
    target = np.sin(2 * np.pi * 440 * t).astype(np.float32)
    spec = np.asarray(dsp.stft(target))
    mag, phase = np.abs(spec), np.angle(spec)
    views = None
    if with_views:
        views = np.asarray(scenes.rgb)[s, np.array(nodes), np.array(heads)]
    return media.EpisodeRecord(
        scene=s,
        nodes=np.array(nodes),
        headings=np.array(heads),
        src_nodes=np.array([n_valid - 1, n_valid // 2]),
        src_classes=np.array([3, 10]),
        si_sdr_per_step=np.linspace(1.0, 4.0, len(nodes)),
        mix_start=(0.3 * rng.standard_normal((2, 16000))).astype(np.float32),
        mix_end=(0.6 * rng.standard_normal((2, 16000))).astype(np.float32),
        pred_wave=dsp.wave_from_magnitude(
            (mag * rng.uniform(0.5, 1.5, mag.shape)).astype(np.float32), phase),
        target_wave=dsp.wave_from_magnitude(mag.astype(np.float32), phase),
        views=views,
    )


def test_episode_media(tmp_path, banks):
    import jax


    scenes = jax.tree.map(np.asarray, banks.scenes)  # SceneBank of NumPy arrays
    assert isinstance(scenes.node_xy, np.ndarray)
    rec = _record(scenes, with_views=True)
    out = media.save_episode_media(tmp_path, rec, scenes, prefix="ep0")
    for p in (out.mix_start_wav, out.mix_end_wav):
        x, sr = sf.read(p, dtype="float32")
        assert sr == 16000 and x.shape == (16000, 2)
    start, _ = sf.read(out.mix_start_wav, dtype="float64")
    end, _ = sf.read(out.mix_end_wav, dtype="float64")
    # one gain for both mixtures: the louder (end) one peaks at 0.9, the ratio survives
    assert np.abs(end).max() == pytest.approx(0.9, abs=1e-4)
    assert start.T == pytest.approx(out.mix_gain * rec.mix_start, abs=2 / 32768)
    assert end.T == pytest.approx(out.mix_gain * rec.mix_end, abs=2 / 32768)

    pred_ref, true_ref = rec.pred_wave, rec.target_wave
    pred, sr = sf.read(out.pred_wav, dtype="float64")
    true, _ = sf.read(out.target_wav, dtype="float64")
    assert sr == 16000 and pred.shape == true.shape == (16000,)
    assert out.target_gain == pytest.approx(
        0.9 / max(np.abs(pred_ref).max(), np.abs(true_ref).max()), rel=1e-5
    )
    assert pred == pytest.approx(out.target_gain * pred_ref, abs=2 / 32768)
    assert true == pytest.approx(out.target_gain * true_ref, abs=2 / 32768)
    assert max(np.abs(pred).max(), np.abs(true).max()) <= 0.9 + 1e-4  # no clipping

    with Image.open(out.trajectory_png) as im:
        assert im.format == "PNG" and im.size == (800, 700)
        rgb = np.asarray(im.convert("RGB")).astype(int)
    # the target star is drawn in tab:red (214, 39, 40)
    assert (np.abs(rgb - np.array([214, 39, 40])).sum(-1) < 30).sum() > 20

    with Image.open(out.views_gif) as im:
        assert im.n_frames == len(rec.nodes)
        assert im.size[0] >= 256
    assert out.as_dict()["pred_wav"] == str(tmp_path / "ep0_pred.wav")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]

    plain = media.save_episode_media(tmp_path / "b", _record(scenes, False), scenes)
    assert plain.views_gif is None and plain.trajectory_png.exists()


def test_episode_record_checks():
    with pytest.raises(ValueError, match="headings"):
        media.EpisodeRecord(
            scene=0,
            nodes=np.zeros(3, int),
            headings=np.zeros(2, int),
            src_nodes=np.zeros(2),
            src_classes=np.zeros(2),
            si_sdr_per_step=np.zeros(3),
            mix_start=np.zeros((2, 8)),
            mix_end=np.zeros((2, 8)),
            pred_wave=np.zeros(8),
            target_wave=np.zeros(8),
        )


def test_trajectory_plan_carries_the_banks_room_kinds(banks):
    """The plan rebuilt from bank arrays gets its room labels from the bank metadata (the
    arrays hold none); without them every room falls back to "living"."""
    import dataclasses

    import jax
    from conftest import TINY

    from m2h_jax.config import load_config
    from m2h_jax.world.scene import bake_scene

    scenes = jax.tree.map(np.asarray, banks.scenes)
    baked = bake_scene(load_config(None, TINY), "train", 1).floorplan
    kinds = [r.kind for r in baked.rooms]
    fp = media.scene_floorplan(scenes, 1, kinds)
    assert [r.kind for r in fp.rooms] == kinds
    assert [dataclasses.replace(r, kind="") for r in fp.rooms] == [
        dataclasses.replace(r, kind="") for r in baked.rooms
    ]
    assert len(set(kinds)) > 1  # a real plan mixes kitchens, bedrooms, ...
    assert {r.kind for r in media.scene_floorplan(scenes, 1).rooms} == {"living"}


def test_one_row_block_is_not_bolded():
    """A block with a single method (the no-separation reference) has no best to mark, while
    the methods' block still bolds its best cells."""
    tables = {
        "Heard": report.results_table(_fake_results(1, METHODS), "Move2Hear"),
        ("Reference (no separation)", "Heard"): report.results_table(
            _fake_results(3, {"Mixture at the start pose": 0.0}), None
        ),
    }
    md = report.markdown_table(tables)
    ref = next(line for line in md.splitlines() if line.startswith("| Mixture at the start"))
    assert "**" not in ref
    mine = next(line for line in md.splitlines() if line.startswith("| Move2Hear"))
    assert mine.count("**") >= 2


def test_start_distance_tables_hand_case():
    """Far-target rows by start distance: bins at 6 / 8 / 10 m inside [4, 12] (the last closed),
    means and approach by hand, the KS p against scipy, a bin some seed lacks left out."""
    from m2h_jax.report.breakdowns import start_distance_tables

    d0 = np.array([[4.0, 5.5, 7.0, 12.0], [5.0, 9.0, 11.0, 8.0]])  # no 6-8 / 8-10 m in both
    m2h = {"si_sdr": np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]]),
           "start_distance": d0, "distance_to_target": d0 - 1.0}  # fmt: skip
    stand = {"si_sdr": m2h["si_sdr"] - 0.5, "start_distance": d0, "distance_to_target": d0}
    tables = start_distance_tables({"Heard": {"Stand In-Place": stand, "Move2Hear": m2h}},
                                   (4.0, 12.0))  # fmt: skip
    assert set(tables) == {("start 4-6 m", "Heard"), ("start 10-12 m", "Heard")}
    rows = {r.method: r for r in tables[("start 4-6 m", "Heard")]}
    assert rows["Move2Hear"].stats["si_sdr"].mean == pytest.approx((1 + 2 + 5) / 3)
    assert rows["Move2Hear"].stats["si_sdr"].n_episodes == 3
    assert rows["Move2Hear"].stats["si_sdr"].std == pytest.approx(np.std([1.5, 5.0], ddof=1))
    assert rows["Move2Hear"].stats["approach"].mean == pytest.approx(1.0)
    assert rows["Stand In-Place"].stats["approach"].mean == pytest.approx(0.0)
    far = {r.method: r for r in tables[("start 10-12 m", "Heard")]}
    assert far["Move2Hear"].stats["si_sdr"].mean == pytest.approx((4 + 7) / 2)  # 12 m is in
    d = np.array([4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
    wide = {"si_sdr": np.stack([d, d + 1]), "start_distance": np.full((2, 6), 5.0),
            "distance_to_target": np.zeros((2, 6))}  # fmt: skip
    base = {**wide, "si_sdr": wide["si_sdr"] - 3.0}
    rows = start_distance_tables({"Heard": {"Stand In-Place": base, "Move2Hear": wide}},
                                 (4.0, 12.0))[("start 4-6 m", "Heard")]  # fmt: skip
    p = rows[0].ks["si_sdr"].pvalue
    want = scipy.stats.ks_2samp(np.r_[d, d + 1], np.r_[d, d + 1] - 3.0).pvalue
    assert p == pytest.approx(want, rel=1e-6)


def test_wilcoxon_matches_scipy_with_ties_and_zeros():
    """Our signed-rank p (normal approximation, zeros dropped, tie-corrected) equals SciPy's
    method="approx" on rounded data full of ties and zeros."""
    from m2h_jax.report.stats import wilcoxon_pvalue

    rng = np.random.default_rng(3)
    for shift in (0.0, 0.15, 0.4):
        d = np.round(rng.normal(shift, 1.0, 150), 1)
        d[:7] = 0.0
        ref = scipy.stats.wilcoxon(d, method="approx").pvalue
        assert wilcoxon_pvalue(d) == pytest.approx(ref, rel=1e-9)
    assert wilcoxon_pvalue(np.zeros(5)) == 1.0


def test_paired_test_by_hand_and_tables(tmp_path):
    """paired_test: the mean difference and share by hand, a NaN pair left out, the interval
    around the mean; shapes must match. paired_tables signs a lower-is-better metric so that
    a positive gain means the reference is better, and a spread-only difference (same mean)
    gives no paired significance."""
    from m2h_jax.report import breakdowns as report_mod
    from m2h_jax.report.breakdowns import paired_tables
    from m2h_jax.report.stats import paired_test

    a = np.array([[1.0, 2.0, 3.0, np.nan], [4.0, 5.0, 6.0, 7.0]])
    b = np.array([[0.5, 2.5, 1.0, 0.0], [4.0, 3.0, 6.5, 5.0]])
    r = paired_test(a, b, n_boot=2000)
    d = np.array([0.5, -0.5, 2.0, 0.0, 2.0, -0.5, 2.0])
    assert r.n == 7 and r.mean == pytest.approx(d.mean())
    assert r.share_higher == pytest.approx(4 / 7)
    assert r.ci_low < r.mean < r.ci_high
    with pytest.raises(ValueError, match="same episodes"):
        paired_test(a, b[:, :3])

    rng = np.random.default_rng(0)
    base = rng.normal(0, 1, (3, 64))
    wide = base * 3.0  # same episodes, same centre, three times the spread
    better = base + 0.5
    res = {"Heard": {"Move2Hear": {"si_sdr": better, "stft_distance": -better},
                     "Stand": {"si_sdr": base, "stft_distance": -base},
                     "Wide": {"si_sdr": wide, "stft_distance": -wide}}}  # fmt: skip
    md, js = paired_tables(res, "Move2Hear")
    stand = js["conditions"]["Heard"]["Stand"]
    assert stand["si_sdr"]["mean"] == pytest.approx(0.5)
    assert stand["stft_distance"]["mean"] == pytest.approx(0.5)  # lower distance: positive gain
    assert stand["si_sdr"]["pvalue"] < 1e-10 and stand["si_sdr"]["share_higher"] == 1.0
    assert "Move2Hear" not in js["conditions"]["Heard"]
    assert "| Stand | +0.500" in md and "Wilcoxon" in md
    written = report_mod.write_paired_tables(tmp_path, "paired_far", res, "Move2Hear")
    assert written == md == (tmp_path / "paired_far.md").read_text()
    assert json.loads((tmp_path / "paired_far.json").read_text()) == js
    # KS tells the wide method apart from Stand; a paired test of Stand vs Wide does not
    # find a shift in the mean.
    assert scipy.stats.ks_2samp(base.ravel(), wide.ravel()).pvalue < 1e-6
    assert paired_test(wide, base).pvalue > 0.05


def test_end_distance_table_hand_case():
    """Shares and means per final-distance bin by hand (episodes pooled across seeds; each
    method binned by its own end poses; the last bin open; an empty bin shows 0 %)."""
    d = np.array([[0.0, 0.5, 2.0, 12.0], [4.0, 11.0, 30.0, 0.0]])
    s = np.array([[8.0, 6.0, 3.0, -9.0], [1.0, -5.0, -7.0, 10.0]])
    stand = {"distance_to_target": np.full((2, 4), 9.0), "si_sdr": s - 1.0}
    md, js = breakdowns.end_distance_table(
        {"Heard": {"Stand In-Place": stand, "Move2Hear": {"distance_to_target": d, "si_sdr": s}}},
        edges=(0.0, 1.0, 3.0, 8.0, 11.0, math.inf),
    )
    rows = js["conditions"]["Heard"]["Move2Hear"]
    assert [r["episodes"] for r in rows] == [3, 1, 1, 0, 3]
    assert rows[0]["si_sdr"] == pytest.approx(8.0) and rows[0]["share"] == pytest.approx(3 / 8)
    assert rows[4]["si_sdr"] == pytest.approx(-7.0) and rows[3]["si_sdr"] is None
    st = js["conditions"]["Heard"]["Stand In-Place"]
    assert [r["share"] for r in st] == [0, 0, 0, 1, 0]
    assert st[3]["si_sdr"] == pytest.approx(s.mean() - 1.0)
    assert js["bins"] == ["0-1 m", "1-3 m", "3-8 m", "8-11 m", "≥ 11 m"]
    line = next(x for x in md.splitlines() if x.startswith("| Move2Hear"))
    assert line == "| Move2Hear | 38 % · +8.00 | 12 % · +3.00 | 12 % · +1.00 | 0 % | 38 % · -7.00 |"


def test_write_end_distance_table_round_trips(tmp_path):
    """The written Markdown and JSON equal what end_distance_table returns."""
    res = {"Heard": {"Move2Hear": {"distance_to_target": np.array([[0.0, 12.0]]),
                                   "si_sdr": np.array([[8.0, -9.0]])}}}  # fmt: skip
    md, js = breakdowns.end_distance_table(res)
    assert breakdowns.write_end_distance_table(tmp_path, "by_end_far", res) == md
    assert (tmp_path / "by_end_far.md").read_text() == md
    assert json.loads((tmp_path / "by_end_far.json").read_text()) == js


def test_end_distance_table_by_the_nearest_distractor():
    """key= bins by another distance (the nearest distractor's) and the header names it."""
    res = {"Heard": {"Move2Hear": {"distance_to_target": np.array([[0.0, 12.0]]),
                                   "distance_to_distractor": np.array([[12.0, 0.5]]),
                                   "si_sdr": np.array([[8.0, -9.0]])}}}  # fmt: skip
    md, js = breakdowns.end_distance_table(res, edges=(0.0, 1.0, math.inf),
                                       key="distance_to_distractor", what="the nearest distractor")
    assert [r["si_sdr"] for r in js["conditions"]["Heard"]["Move2Hear"]] == [-9.0, 8.0]
    assert "by the final geodesic distance to the nearest distractor" in md
    # A method whose cached result predates the field is left out.
    res["Heard"]["Stand In-Place"] = {"distance_to_target": np.array([[9.0]]),
                                      "si_sdr": np.array([[1.0]])}  # fmt: skip
    md, js = breakdowns.end_distance_table(res, key="distance_to_distractor")
    assert list(js["conditions"]["Heard"]) == ["Move2Hear"] and "Stand" not in md
