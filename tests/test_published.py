"""Published runs (m2h_jax.published): weights and records round-trip exactly, every file is
checked against the manifest (a tampered one is refused by name), a config that differs is
refused naming its keys, the size limits hold; and end to end, a smoke run published here is
evaluated in a fresh clone of the repository that holds no runs/ at all."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from m2h_jax import published as P
from m2h_jax.files import file_sha256

ROOT = Path(__file__).resolve().parents[1]


def _run_folder(tmp_path: Path, config: dict, name: str = "near-smoke-0123abcd") -> Path:
    run = tmp_path / "runs" / name
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    (run / "final_eval.json").write_text(json.dumps({"task": "near", "env_steps": 160}))
    (run / "history.json").write_text("[]")
    return run


def _weights(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {"policy": {"params": {"fc": {"kernel": rng.normal(size=(300, 700)).astype(np.float32),
                                         "bias": np.zeros(700, np.float32)}}},
            "refiner": {"params": {"w": rng.normal(size=(9, 9)).astype(np.float32)},
                        "batch_stats": {"mean": np.ones(4, np.float32)}},
            "update": np.int32(4)}  # fmt: skip


def test_publish_round_trip_and_manifest(tmp_path):
    cfg = {"ppo": {"lr": 1e-4, "updates": 4}, "nets": {"preset": "smoke"}}
    run = _run_folder(tmp_path, cfg)
    w = _weights()
    # The 300 x 700 kernel (0.8 MB) and the rest go into shards of at most SHARD_BYTES.
    dest = P.publish(run, "policy", w, root=tmp_path / "published")
    assert dest == tmp_path / "published" / run.name
    manifest = P.verify(dest)
    assert set(manifest["files"]) >= {"config.yaml", "final_eval.json", "history.json",
                                      "weights-000.npz"}  # fmt: skip
    assert manifest["kind"] == "policy" and manifest["run"] == run.name
    for rel, f in manifest["files"].items():
        assert f["sha256"] == file_sha256(dest / rel) and f["bytes"] <= P.MAX_FILE_BYTES
    like = {k: v for k, v in _weights(seed=1).items()}  # other values, same structure
    got = P.load_published_weights(dest, like)
    for k, v in P.flatten(w).items():
        np.testing.assert_array_equal(P.flatten(got)[k], v, err_msg=k)
    # The run's config, flattened as runs.run_config does, is what it was published with.
    assert P.open_published(run, {"ppo.lr": 1e-4, "ppo.updates": 4, "nets.preset": "smoke"},
                            root=tmp_path / "published") == dest  # fmt: skip
    # A record read where the run folder lacks it comes from the publication.
    shutil.rmtree(run)
    assert P.record_dir(run, root=tmp_path / "published") == dest


def test_tampered_or_added_file_is_refused_by_name(tmp_path):
    run = _run_folder(tmp_path, {"ppo": {"lr": 1e-4}})
    dest = P.publish(run, "policy", _weights(), root=tmp_path / "published")
    shard = dest / "weights-000.npz"
    data = bytearray(shard.read_bytes())
    data[-100] ^= 0xFF  # one flipped byte, same size
    shard.write_bytes(bytes(data))
    with pytest.raises(P.PublishedError, match="weights-000.npz: its checksum differs"):
        P.open_published(run, None, root=tmp_path / "published")
    dest = P.publish(run, "policy", _weights(), root=tmp_path / "published")  # republished
    P.verify(dest)
    (dest / "extra.json").write_text("{}")
    with pytest.raises(P.PublishedError, match="extra.json: not listed"):
        P.verify(dest)
    (dest / "extra.json").unlink()
    (dest / "history.json").unlink()
    with pytest.raises(P.PublishedError, match="history.json: listed in .* but missing"):
        P.verify(dest)


def test_other_config_is_refused_naming_the_keys(tmp_path):
    run = _run_folder(tmp_path, {"ppo": {"lr": 1e-4, "updates": 4, "eval_every": 2}})
    P.publish(run, "policy", _weights(), root=tmp_path / "published")
    asked = {"ppo.lr": 3e-4, "ppo.updates": 4, "ppo.eval_every": 7}
    with pytest.raises(P.PublishedError) as e:
        P.open_published(run, asked, root=tmp_path / "published")
    msg = str(e.value)
    assert "ppo.lr (0.0001 published, 0.0003 asked for)" in msg
    assert "eval_every" not in msg  # a cadence: leaves the training math alone
    # Weights of another layout are refused naming the parameter.
    like = _weights()
    like["policy"]["params"]["fc"]["kernel"] = np.zeros((300, 701), np.float32)
    with pytest.raises(P.PublishedError, match="policy/params/fc/kernel is float32"):
        P.load_published_weights(P.published_dir(run, tmp_path / "published"), like)


def test_size_limits(tmp_path, monkeypatch):
    run = _run_folder(tmp_path, {"ppo": {"lr": 1e-4}})
    big = {"w": np.zeros(P.MAX_FILE_BYTES // 4 + 1, np.float32)}
    with pytest.raises(P.PublishedError, match="w: 5.0 MB, more than the 5 MB"):
        P.publish(run, "policy", big, root=tmp_path / "published")
    # The weights take 0.84 MB: within 1.5 MB, and again when republished (it replaces
    # itself; its work folder is not counted twice).
    monkeypatch.setattr(P, "MAX_TOTAL_BYTES", 1_500_000)
    P.publish(run, "policy", _weights(), root=tmp_path / "published")
    P.publish(run, "policy", _weights(seed=1), root=tmp_path / "published")
    other = _run_folder(tmp_path, {"ppo": {"lr": 1e-4}}, "far-smoke-4567cdef")  # 1.7 MB in all
    with pytest.raises(P.PublishedError, match="would bring .* to 1.6 MB, over its"):
        P.publish(other, "policy", _weights(), root=tmp_path / "published")
    assert not (tmp_path / "published" / other.name).exists()  # nothing half-written
    assert not list((tmp_path / "published").glob(".*"))  # no work folder left behind


def test_partial_results_live_outside_the_publication_until_it_has_the_evaluation(tmp_path):
    """An unfinished evaluation's mirrored results sit in published/.partial/<run>/<eval>/,
    out of every manifest and of the size cap; publishing the evaluation removes them."""
    run = _run_folder(tmp_path, {"ppo": {"lr": 1e-4}})
    root = tmp_path / "published"
    dest = P.publish(run, "policy", _weights(), root=root)
    out = run / "eval" / "near-test"
    out.mkdir(parents=True)
    partial = P.partial_dir(run, out, root)
    assert partial == root / ".partial" / run.name / "eval" / "near-test"
    (partial / "cache").mkdir(parents=True)
    (partial / "cache" / "heard__Stand_In-Place.npz").write_bytes(b"x" * 1000)
    P.verify(dest)  # the publication does not see them
    (out / "table_near.md").write_text("| Move2Hear | 1 |\n")
    P.publish_eval(run, out, root=root)
    assert not (root / ".partial").exists()
    assert "eval/near-test/table_near.md" in P.verify(dest)["files"]
    # Another run's partial results are left alone.
    other = root / ".partial" / "far-smoke-0123abcd" / "eval" / "far-test" / "cache"
    other.mkdir(parents=True)
    P.publish_eval(run, out, root=root)
    assert other.is_dir()


def test_a_second_evaluation_into_the_same_folder_keeps_the_first_ones_files(tmp_path):
    """eval-near-s0 after eval-near-extra, on a machine whose runs/ lacks the latter's
    outputs: its files replace those of the same names and leave the others published."""
    run = _run_folder(tmp_path, {"ppo": {"lr": 1e-4}})
    root = tmp_path / "published"
    dest = P.publish(run, "policy", _weights(), root=root)
    out = run / "eval" / "near-test"
    out.mkdir(parents=True)
    (out / "noise.json").write_text('{"noise": 1}')
    (out / "summary.json").write_text('{"first": 1}')
    P.publish_eval(run, out, root=root)
    for p in out.iterdir():
        p.unlink()
    (out / "summary.json").write_text('{"second": 2}')
    (out / "table_near.md").write_text("| Move2Hear | 1 |\n")
    P.publish_eval(run, out, root=root)
    files = P.verify(dest)["files"]
    names = ("noise.json", "summary.json", "table_near.md")
    assert {f"eval/near-test/{n}" for n in names} <= set(files)
    assert (dest / "eval/near-test/noise.json").read_text() == '{"noise": 1}'
    assert (dest / "eval/near-test/summary.json").read_text() == '{"second": 2}'


def test_republishing_the_same_run_keeps_its_manifest(tmp_path):
    """A policy run republishes its separators: unchanged, the publication (its manifest's
    time and git revision included) stays as it was; changed weights replace it."""
    run = _run_folder(tmp_path, {"ppo": {"lr": 1e-4}})
    dest = P.publish(run, "policy", _weights(), root=tmp_path / "published")
    first = (dest / P.MANIFEST).read_bytes()
    manifest = json.loads(first)
    manifest["published"] = "2000-01-01T00:00:00+0000"  # as if published long ago
    (dest / P.MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    kept = (dest / P.MANIFEST).read_bytes()
    P.publish(run, "policy", _weights(), root=tmp_path / "published")
    assert (dest / P.MANIFEST).read_bytes() == kept
    P.publish(run, "policy", _weights(seed=1), root=tmp_path / "published")
    assert json.loads((dest / P.MANIFEST).read_bytes())["published"] != manifest["published"]
    P.verify(dest)


def _run(args: list[str], cwd: Path, env: dict, ok: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=1800)  # fmt: skip
    if ok:
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def _git(*args: str, cwd: Path) -> None:
    subprocess.run(["git", "-c", "user.name=test", "-c", "user.email=test@example.com", *args],
                   cwd=cwd, check=True, capture_output=True)  # fmt: skip


def test_published_smoke_run_evaluates_in_a_fresh_clone(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "M2H_DATA": str(tmp_path / "data")}
    work = tmp_path / "work"
    work.mkdir()
    out = _run(["m2h_jax.train", "--env", "near", "--preset", "smoke", "--no-progress",
                "--publish"], work, env).stdout  # fmt: skip
    assert "published" in out
    pubs = sorted(p.name for p in (work / "published").iterdir())
    assert [p.split("-")[0] for p in pubs] == ["near", "separators"], pubs
    for p in pubs:
        manifest = P.verify(work / "published" / p)
        assert not any("ckpt" in f or "opt_state" in f for f in manifest["files"])
    # The repository as the next machine gets it: a clone whose commit holds published/ (and
    # this tree's code: `python -m` runs the package of its working folder, the clone's).
    origin = tmp_path / "origin"
    _git("clone", "--quiet", "--depth", "1", f"file://{ROOT}", str(origin), cwd=tmp_path)
    for part in ("published", "m2h_jax", "configs"):
        shutil.rmtree(origin / part, ignore_errors=True)
    shutil.copytree(work / "published", origin / "published")
    for part in ("m2h_jax", "configs"):
        shutil.copytree(ROOT / part, origin / part,
                        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    _git("add", "-A", cwd=origin)
    _git("commit", "--quiet", "-m", "publish the smoke runs", cwd=origin)
    fresh = tmp_path / "fresh"
    _git("clone", "--quiet", f"file://{origin}", str(fresh), cwd=tmp_path)
    assert not (fresh / "runs").exists()
    ev = ["m2h_jax.eval", "--env", "near", "--preset", "smoke", "--episodes", "4", "--seeds",
          "1", "--batch", "2", "--suites", "main", "--methods", "stand", "--no-progress"]
    out = _run(ev, fresh, env).stdout
    assert f"from published/{pubs[1]}" in out and f"from published/{pubs[0]}" in out
    (table,) = fresh.glob("runs/near-smoke-*/eval/near-test/table_near.md")
    text = table.read_text()
    assert "Move2Hear" in text and "Stand In-Place" in text
    assert not list(fresh.glob("runs/*/ckpt"))  # nothing was trained there
    # train finds the published run as it finds a finished local one: nothing to train.
    out = _run(["m2h_jax.train", "--env", "near", "--preset", "smoke", "--no-progress"], fresh,
               env).stdout  # fmt: skip
    assert f"finished and published in published/{pubs[0]}" in out
    assert not list(fresh.glob("runs/*/ckpt"))
    # The same numbers as the run evaluated where it was trained.
    _run(ev, work, env)
    (here,) = work.glob("runs/near-smoke-*/eval/near-test/table_near.md")
    assert here.read_text() == text
    # A tampered published file is refused, naming it; nothing is evaluated.
    shard = fresh / "published" / pubs[0] / "weights-000.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01
    shard.write_bytes(bytes(data))
    r = _run(ev, fresh, env, ok=False)
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"published/{pubs[0]}/weights-000.npz: its checksum differs" in r.stderr


def test_reproduce_counts_a_published_step_as_done(tmp_path):
    from m2h_jax.experiments.reproduce import Step

    run = _run_folder(tmp_path, {"ppo": {"lr": 1e-4}})
    step = Step("near-m2h", "m2h_jax.train", ("--env", "near"),
                f"runs/{run.name}/final_eval.json", "Table 1")  # fmt: skip
    eval_step = Step("eval-near", "m2h_jax.eval", ("--env", "near"),
                     f"runs/{run.name}/eval/near-test/table_near.md", "Table 1",
                     holds=("| Stand In-Place",))  # fmt: skip
    assert step.is_done(tmp_path)  # the local marker
    P.publish(run, "policy", _weights(), root=tmp_path / "published")
    out = run / "eval" / "near-test"
    out.mkdir(parents=True)
    (out / "table_near.md").write_text("| Move2Hear | 1 |\n| Stand In-Place | 0 |\n")
    P.publish_eval(run, out, root=tmp_path / "published")
    shutil.rmtree(run)  # the next machine: runs/ is gone, published/ came with git
    assert step.is_done(tmp_path) and eval_step.is_done(tmp_path)
    pub = tmp_path / "published" / run.name
    assert P.verify(pub)["files"]["eval/near-test/table_near.md"]["bytes"] > 0
    (pub / "final_eval.json").write_text("{}")  # changed by hand
    with pytest.raises(P.PublishedError, match="final_eval.json: its checksum differs"):
        step.is_done(tmp_path)
