"""Published runs: what of a finished run outlives the machine, committed to git.

A run folder (`runs/<name>/`: orbax checkpoints with Adam states, TensorBoard logs) lives and
dies with the machine. `published/<name>/` keeps what later work reads of it:

* the final weights, no optimizer state: ``weights-000.npz`` ... (each array under its pytree
  path, e.g. ``policy/params/gru/...``; shards kept under ``MAX_FILE_BYTES``);
* its record: ``config.yaml`` (the config it trained with), ``run.json`` (sessions, git
  revision, bank hashes), ``history.json``, ``final_eval.json`` / ``pretrain_metrics.json``,
  ``curve.png``; for an evaluation, ``eval/<env>-<split>/`` (per-episode arrays, tables,
  summary);
* ``manifest.json``: each file's size and SHA-256.

Every command that looks a run up by name (train's separators and warm starts, eval,
reproduce, calibrate, paper_tables) falls back on ``published/<name>`` when ``runs/<name>``
holds no finished run: `open_published` verifies every checksum (a tampered or truncated file
is refused, naming it) and compares the recorded config with the one asked for (refused,
naming the keys). Folders are relative to the working directory, as `runs/` is.
"""

from __future__ import annotations

import filecmp
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from m2h_jax.errors import M2HError
from m2h_jax.files import file_sha256

ROOT = Path("published")
MANIFEST = "manifest.json"
MAX_FILE_BYTES = 5 * 1024**2  # each file (git stays light; issue 40)
# All of published/: issue 40's 60 MB held one plan's few runs; issue 44's tables-mini plan
# publishes 23 runs (~1 MB each), the mini separators (33 MB) and its evaluations (per-episode
# arrays, ~0.4 MB per method and condition at 1000 x 3 episodes): about 100 MB.
MAX_TOTAL_BYTES = 150 * 1024**2
SHARD_BYTES = 4 * 1024**2  # weights per .npz shard
# The record files of a run folder that are published where present.
RECORDS = ("config.yaml", "run.json", "history.json", "final_eval.json", "pretrain_metrics.json",
           "curve.png")  # fmt: skip
EVAL_SUFFIXES = (".json", ".npz", ".md", ".png", ".csv")
PARTIAL = ".partial"  # unfinished evaluations' cached results (partial_dir)


class PublishedError(M2HError, ValueError):
    """A published run that cannot be used (a checksum, a size, a config that differs); the
    message names the file or the keys."""


def published_dir(run_dir: Path | str, root: Path = ROOT) -> Path:
    """Where the run folder `run_dir` (runs/<name>) is published: `root`/<name>."""
    return Path(root) / Path(run_dir).name


def partial_dir(run_dir: Path | str, eval_dir: Path | str, root: Path = ROOT) -> Path:
    """Where an unfinished published evaluation `eval_dir` (inside `run_dir`) keeps its
    finished methods' cached results, `root`/.partial/<name>/<eval_dir in the run>/: an
    evaluation longer than a session, committed half done, resumes on the next machine.
    Outside every publication (no manifest, not counted in MAX_TOTAL_BYTES); `publish_eval`
    removes it."""
    rel = Path(eval_dir).resolve().relative_to(Path(run_dir).resolve())
    return Path(root) / PARTIAL / Path(run_dir).name / rel


# --------------------------------------------------------------------------------------------
# Weights <-> flat {path: array}
# --------------------------------------------------------------------------------------------


def _key(entry: Any) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(entry, attr):
            return str(getattr(entry, attr))
    return str(entry)


def flatten(tree: Any) -> dict[str, np.ndarray]:
    """{"a/b/c": array} of a pytree of arrays (dicts, flax structs)."""
    import jax

    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {"/".join(_key(k) for k in path): np.asarray(leaf) for path, leaf in leaves}


def unflatten(like: Any, arrays: dict[str, np.ndarray], where: Path) -> Any:
    """`like` with every leaf replaced by `arrays[path]`; a missing path or another shape or
    dtype is refused, naming it."""
    import jax

    paths, treedef = jax.tree_util.tree_flatten_with_path(like)
    out = []
    for path, leaf in paths:
        name = "/".join(_key(k) for k in path)
        if name not in arrays:
            raise PublishedError(f"{where}: no weights for {name} (published from another "
                                 "network layout?)")  # fmt: skip
        a, ref = arrays[name], np.asarray(leaf)
        if a.shape != ref.shape or a.dtype != ref.dtype:
            raise PublishedError(f"{where}: {name} is {a.dtype}{list(a.shape)}, expected "
                                 f"{ref.dtype}{list(ref.shape)}")  # fmt: skip
        out.append(a)
    extra = sorted(set(arrays) - {"/".join(_key(k) for k in p) for p, _ in paths})
    if extra:
        raise PublishedError(f"{where}: weights {extra[0]} (and {len(extra) - 1} more) belong "
                             "to no parameter of this network")  # fmt: skip
    return jax.tree_util.tree_unflatten(treedef, out)


def _write_shards(folder: Path, arrays: dict[str, np.ndarray]) -> list[str]:
    """Pack the arrays into weights-NNN.npz files of at most SHARD_BYTES each (an array
    larger than MAX_FILE_BYTES alone is refused)."""
    shards: list[dict[str, np.ndarray]] = []
    sizes: list[int] = []
    for name in sorted(arrays, key=lambda k: -arrays[k].nbytes):  # first fit, largest first
        a = arrays[name]
        if a.nbytes > MAX_FILE_BYTES:
            raise PublishedError(f"{name}: {a.nbytes / 2**20:.1f} MB, more than the "
                                 f"{MAX_FILE_BYTES >> 20} MB a published file may hold")
        i = next((i for i, n in enumerate(sizes) if n + a.nbytes <= SHARD_BYTES), len(sizes))
        if i == len(sizes):
            shards.append({})
            sizes.append(0)
        shards[i][name] = a
        sizes[i] += a.nbytes
    names = []
    for i, shard in enumerate(shards):
        names.append(f"weights-{i:03d}.npz")
        np.savez(folder / names[-1], **shard)
    return names


def read_weights(pub: Path, manifest: dict) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    for name in manifest["weights"]:
        with np.load(pub / name, allow_pickle=False) as z:
            arrays.update({k: z[k] for k in z.files})
    return arrays


# --------------------------------------------------------------------------------------------
# Publish
# --------------------------------------------------------------------------------------------


def _manifest(folder: Path, meta: dict) -> dict:
    files = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != MANIFEST:
            rel = p.relative_to(folder).as_posix()
            size = p.stat().st_size
            if size > MAX_FILE_BYTES:
                raise PublishedError(f"{p}: {size / 2**20:.1f} MB, more than the "
                                     f"{MAX_FILE_BYTES >> 20} MB a published file may hold")
            files[rel] = {"bytes": size, "sha256": file_sha256(p)}
    return {**meta, "files": files}


def _check_total(root: Path, replacing: Path, adding: int) -> None:
    """Refuse when `root` would pass MAX_TOTAL_BYTES with `adding` bytes in place of the
    publication `replacing` (other runs' publications count; hidden work folders do not)."""
    total = adding + sum(
        p.stat().st_size for p in Path(root).rglob("*")
        if p.is_file() and replacing not in p.parents
        and not any(part.startswith(".") for part in p.relative_to(root).parts)
    )  # fmt: skip
    if total > MAX_TOTAL_BYTES:
        raise PublishedError(f"{root}: publishing {replacing.name} would bring {root}/ to "
                             f"{total / 2**20:.1f} MB, over its {MAX_TOTAL_BYTES >> 20} MB")


def _swap_in(tmp: Path, dest: Path) -> None:
    """Replace `dest` by the finished folder `tmp` (a crash leaves one of the two whole)."""
    old = dest.with_name(f".{dest.name}.old-{os.getpid()}")
    if dest.exists():
        os.replace(dest, old)
    os.replace(tmp, dest)
    shutil.rmtree(old, ignore_errors=True)


def _same_files(a: Path, b: Path) -> bool:
    """Whether two folders hold the same files byte for byte, their manifests aside."""
    def files(root: Path) -> set[Path]:
        return {p.relative_to(root) for p in root.rglob("*") if p.is_file() and p.name != MANIFEST}

    names = files(a)
    return names == files(b) and all(filecmp.cmp(a / n, b / n, shallow=False) for n in names)


def publish(run_dir: Path, kind: str, weights: Any, root: Path = ROOT) -> Path:
    """Copy the finished run `run_dir`'s `weights` (a pytree: final parameters and BatchNorm
    statistics, no optimizer state) and its record into `root`/<name>/ with a manifest; an
    earlier publication of it is replaced whole, its evaluations kept. `kind`: "separators",
    "policy" or "baseline_refiner"."""
    run_dir = Path(run_dir)
    dest = published_dir(run_dir, root)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        names = _write_shards(tmp, flatten(weights))
        for rec in RECORDS:
            if (run_dir / rec).is_file():
                shutil.copy2(run_dir / rec, tmp / rec)
        if not (tmp / "config.yaml").is_file():
            raise PublishedError(f"{run_dir}: no config.yaml (not a run folder of train?)")
        if (dest / "eval").is_dir():  # evaluations published earlier stay
            shutil.copytree(dest / "eval", tmp / "eval")
        if dest.is_dir() and _same_files(tmp, dest):
            return dest  # republished unchanged (a policy run's separators): keep its manifest
        from m2h_jax.records import git_revision

        manifest = _manifest(tmp, {"run": run_dir.name, "kind": kind, "weights": names,
                                   "published": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                   "git": git_revision()})  # fmt: skip
        _check_total(Path(root), dest, sum(f["bytes"] for f in manifest["files"].values()))
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        _swap_in(tmp, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest


def publish_eval(run_dir: Path, eval_dir: Path, root: Path = ROOT) -> Path:
    """Add an evaluation's outputs (`eval_dir`, inside `run_dir`: per-episode arrays,
    tables, summary) to `run_dir`'s publication, replacing the files of the same names and
    keeping the others, and re-write its manifest."""
    run_dir, eval_dir = Path(run_dir), Path(eval_dir)
    dest = published_dir(run_dir, root)
    manifest = verify(dest)
    rel = eval_dir.relative_to(run_dir)
    tmp = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(dest, tmp)
    try:
        # Merged into what is there: another step evaluated into the same folder on another
        # machine (eval-near-extra's noise.json before eval-near-s0) keeps its files.
        (tmp / rel).mkdir(parents=True, exist_ok=True)
        for p in sorted(eval_dir.iterdir()):
            if p.is_file() and p.suffix in EVAL_SUFFIXES:
                shutil.copy2(p, tmp / rel / p.name)
        meta = {k: v for k, v in manifest.items() if k != "files"}
        new = _manifest(tmp, meta)
        _check_total(Path(root), dest, sum(f["bytes"] for f in new["files"].values()))
        (tmp / MANIFEST).write_text(json.dumps(new, indent=2, sort_keys=True) + "\n")
        _swap_in(tmp, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _remove_partial(partial_dir(run_dir, eval_dir, root), Path(root) / PARTIAL)
    return dest / rel


def _remove_partial(folder: Path, top: Path) -> None:
    """Remove a finished evaluation's partial results and the folders it leaves empty."""
    shutil.rmtree(folder, ignore_errors=True)
    for parent in folder.parents:
        if parent == top.parent or not parent.is_dir() or any(parent.iterdir()):
            break
        parent.rmdir()


# --------------------------------------------------------------------------------------------
# Find, verify, compare
# --------------------------------------------------------------------------------------------


def verify(pub: Path) -> dict:
    """The manifest of the published run `pub`, once every file it lists matches its size
    and SHA-256 (PublishedError naming the first that does not, or a file it does not list)."""
    pub = Path(pub)
    path = pub / MANIFEST
    try:
        manifest = json.loads(path.read_text())
        files = manifest["files"]
    except (OSError, ValueError, KeyError, TypeError):
        raise PublishedError(f"{path}: not a readable manifest") from None
    for rel, want in files.items():
        p = pub / rel
        if not p.is_file():
            raise PublishedError(f"{p}: listed in {path} but missing")
        if p.stat().st_size != want["bytes"] or file_sha256(p) != want["sha256"]:
            raise PublishedError(f"{p}: its checksum differs from {path} (changed or damaged "
                                 "since it was published; restore it with git checkout)")
    extra = [p for p in sorted(pub.rglob("*"))
             if p.is_file() and p.name != MANIFEST and p.relative_to(pub).as_posix() not in files]
    if extra:
        raise PublishedError(f"{extra[0]}: not listed in {path} (added after publishing)")
    return manifest


def config_differences(pub: Path, current: dict) -> list[str]:
    """The dotted keys (with both values) where the published run's config.yaml differs from
    the flattened config `current` in a key that changes the math (records.free_keys are
    evaluation cadences and sample counts; a key recorded before it existed counts at the
    value its run had, records.later_defaults)."""
    from m2h_jax.records import (
        _is_free,
        config_changes,
        free_keys,
        later_defaults,
        recorded_config,
    )

    recorded = recorded_config(pub) or {}
    later, free = later_defaults(), free_keys()
    changes = config_changes(recorded, current)
    return [f"{k} ({a!r} published, {b!r} asked for)" for k, (a, b) in changes.items()
            if not _is_free(k, free)
            and not (k not in recorded and k in later and b == later[k])]  # fmt: skip


def open_published(run_dir: Path, current: dict | None, root: Path = ROOT) -> Path | None:
    """`root`/<name> of the run folder `run_dir` when it is published, verified and
    configured as `current` asks (PublishedError otherwise); None when it is not published.
    `current` None skips the config comparison (a caller that compares itself)."""
    pub = published_dir(run_dir, root)
    if not (pub / MANIFEST).is_file():
        return None
    verify(pub)
    if current is not None:
        diff = config_differences(pub, current)
        if diff:
            raise PublishedError(f"{pub}: published with another config than the one asked "
                                 f"for: {'; '.join(diff)}")  # fmt: skip
    return pub


def load_published_weights(pub: Path, like: Any) -> Any:
    """The weights of the (verified) published run `pub`, in the structure of `like`."""
    manifest = json.loads((Path(pub) / MANIFEST).read_text())
    return unflatten(like, read_weights(Path(pub), manifest), Path(pub))


def record_dir(run_dir: Path, marker: str = "final_eval.json", root: Path = ROOT) -> Path:
    """Where the record of the run folder `run_dir` is read: `run_dir` itself when it holds
    `marker`, else its publication when that holds it, else `run_dir`."""
    run_dir = Path(run_dir)
    pub = published_dir(run_dir, root)
    if not (run_dir / marker).is_file() and (pub / marker).is_file():
        return pub
    return run_dir


def locate(root: Path, rel: Path | str) -> Path:
    """`root`/`rel` (a path inside a run folder, runs/<name>/...) where it exists, else the
    same path inside that run's publication (`root`/published/<name>/...) where that exists
    and its publication verifies (PublishedError naming a damaged file), else `root`/`rel`."""
    rel = Path(rel)
    here = Path(root) / rel
    if here.exists() or len(rel.parts) < 2 or rel.parts[0] != "runs":
        return here
    pub = Path(root) / ROOT / rel.parts[1]
    there = pub.joinpath(*rel.parts[2:])
    if (pub / MANIFEST).is_file() and there.exists():
        verify(pub)
        return there
    return here
