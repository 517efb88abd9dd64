"""End to end at the smoke preset, as a user types it: train Move2Hear far (first without its
final table, then resumed for it, which trains pi_Q), the AV Navigator and Novelty, then
`python -m m2h_jax.eval --env far` writes every table, figure and media file, and a second
evaluation is served from its cache. Slow (~15 min): not in CI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=3600)  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


@pytest.mark.slow
def test_smoke_pipeline_far(tmp_path):
    train = ["m2h_jax.train", "--env", "far", "--preset", "smoke", "--no-progress"]
    # --no-final-table ends the far run without pi_Q; resumed without it, the table follows.
    out = _run([*train, "--no-final-table"], tmp_path)
    assert "final table skipped" in out and not list(tmp_path.glob("runs/near-smoke-*"))
    (far_run,) = tmp_path.glob("runs/far-smoke-*")
    assert "final" not in json.loads((far_run / "final_eval.json").read_text())
    assert "Move2Hear" in _run([*train, "--resume"], tmp_path)
    assert "final" in json.loads((far_run / "final_eval.json").read_text())
    for extra in (["--learner", "avnav"], ["--learner", "novelty"]):
        _run([*train, *extra], tmp_path)
    ev = ["m2h_jax.eval", "--env", "far", "--preset", "smoke", "--episodes", "4", "--seeds",
          "2", "--batch", "2", "--extra-episodes", "2", "--media-episodes", "1",
          "--snrs", "20", "5", "--no-progress"]  # fmt: skip
    out = _run(ev, tmp_path)
    folder = Path(json.loads(next(p for p in tmp_path.glob("runs/far-smoke-*/eval/far-test/"
                                                           "summary.json")).read_text())["out"])
    folder = folder if folder.is_absolute() else tmp_path / folder
    table = (folder / "table_far.md").read_text()
    for name in ("Stand In-Place", "Rotate In-Place", "Random", "Proximity Prior", "Novelty",
                 "AV Navigator", "Move2Hear"):  # fmt: skip
        assert name in table, name
    assert "DoA" not in table  # near-target only
    assert "Mixture at the start pose" in table  # the reference block, from Stand's episodes
    assert not list(folder.glob("cache/mixture-*"))  # ... without a second run of them
    nav = (folder / "navigation.md").read_text()
    assert "Move Forward" in nav and "SPL" in nav
    for f in ("steps_heard.png", "steps_unheard.png", "noise.png", "k3.png", "switch_time.png",
              "ablations_far.md", "pairs_far.md", "results_heard.npz", "by_end_far.md",
              "by_distractor_far.md"):
        assert (folder / f).stat().st_size > 0, f
    ablations = (folder / "ablations_far.md").read_text()
    assert "w/o pi_N" in ablations and "oracle pi_N (privileged)" in ablations
    wavs = list((folder / "media" / "Move2Hear").glob("*.wav"))
    assert len(wavs) == 4
    assert "Move2Hear" in out
    # A second run recomputes nothing (cached) and writes the same table.
    _run(ev, tmp_path)
    assert (folder / "table_far.md").read_text() == table
