"""Running the evaluation's methods: `Runner` runs a method over seeds x batches of lock-step
episodes (one jit per spec and agent), `cached_run` keeps each (tag, method)'s per-episode
results in one npz keyed by everything that fixes them, the banks' content included, so a
rerun computes only what is missing or stale.

Every method is run on the *same* episodes: seed s draws its batches from fold_in(key_s, b), and
an episode's reset depends only on that key (m2h_jax.agents.episodes.run_episodes), so Stand
In-Place, Move2Hear and every baseline hear the same scenes, sources, clips and start poses.
Agents that sample actions draw them from the same keys too.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import jax
import numpy as np

from m2h_jax.agents import episodes as ev
from m2h_jax.env import core
from m2h_jax.errors import replacing
from m2h_jax.eval.suite import Method, method_variant

_PER_STEP = ("L_R", "si_sdr_step", "node", "heading")  # [T + 1, N] in run_episodes
_PER_EPISODE = ("si_sdr", "stft_distance", "si_sdr_passive", "stft_distance_passive",
                "si_sdr_mixture", "stft_distance_mixture", "min_source_distance",
                "start_distance", "distance_to_target", "start_distance_to_distractor",
                "distance_to_distractor", "path_length", "success")  # fmt: skip
# Added after results were first cached: a cache file without them still serves (a table that
# needs one leaves that method out), so a new diagnostic does not force every run again.
_LATER_FIELDS = ("start_distance_to_distractor", "distance_to_distractor")


class Runner:
    """Runs methods over seeds x batches of lock-step episodes; caches one jit per spec/agent."""

    def __init__(self, seps, banks, n_envs: int, seed: int, banks_key: str = ""):
        self.seps, self.banks, self.n_envs, self.seed = seps, banks, n_envs, seed
        self.banks_key = banks_key  # data.banks_fingerprint of `banks`: keys the result cache
        self._fns: dict = {}
        self._banks: dict = {}

    def banks_for(self, sound_split: int):
        """The banks with clip-table row 0 reading `sound_split`'s clips (core.clips_of):
        heard and unheard share a compilation."""
        if sound_split not in self._banks:
            self._banks[sound_split] = core.clips_of(self.banks, sound_split)
        return self._banks[sound_split]

    def _fn(self, m: Method, record: bool, n: int):
        key = (m.spec, m.agent, record, n)
        if key not in self._fns:
            spec = ev.agent_spec(m.spec, m.agent)

            def run(k, params, refiner, seps, banks):
                out, _ = ev.run_episodes(k, spec, m.agent, params, refiner, seps, banks, n,
                                         record)  # fmt: skip
                return out

            self._fns[key] = jax.jit(run)
        return self._fns[key]

    def run(self, m: Method, episodes: int, seeds: int, progress=None) -> dict[str, np.ndarray]:
        """Per-episode results: metric -> [seeds, episodes]; per-step ones -> [seeds, T+1]
        (mean over the seed's episodes); classes [seeds, episodes, k]."""
        m.ready()
        banks = self.banks_for(m.spec.env.sound_split)
        m = method_variant(m, sound_split=0)
        fn = self._fn(m, False, self.n_envs)
        n_batches = -(-episodes // self.n_envs)
        per_seed = []
        for s in range(seeds):
            ks = jax.random.fold_in(jax.random.PRNGKey(self.seed), s)
            outs = []
            for b in range(n_batches):
                o = jax.device_get(fn(jax.random.fold_in(ks, b), m.params, m.refiner, self.seps,
                                      banks))  # fmt: skip
                outs.append(o)
                if progress is not None:
                    progress.update(1)
            cat = {}
            for k in outs[0]:
                axis = 1 if k in _PER_STEP else 0
                v = np.concatenate([np.asarray(o[k]) for o in outs], axis=axis)
                cat[k] = v[:, :episodes] if axis == 1 else v[:episodes]
            per_seed.append(cat)
        res: dict[str, np.ndarray] = {}
        for k in _PER_EPISODE:
            res[k] = np.stack([p[k] for p in per_seed]).astype(np.float64)
        for k in ("L_R", "si_sdr_step"):
            res[k + "_curve"] = np.stack([p[k].mean(axis=1) for p in per_seed])
        for k in ("src_classes", "src_clips"):
            res[k] = np.stack([p[k] for p in per_seed])
        return res

    def record(self, m: Method, n: int) -> dict[str, np.ndarray]:
        """`n` recorded episodes (media): the first draws of seed 0 with batch size n."""
        m.ready()
        banks = self.banks_for(m.spec.env.sound_split)
        m = method_variant(m, sound_split=0)
        fn = self._fn(m, True, n)
        k = jax.random.fold_in(jax.random.PRNGKey(self.seed), 10_000)
        return {k2: np.asarray(v) for k2, v in
                jax.device_get(fn(k, m.params, m.refiner, self.seps, banks)).items()}


def cached_run(runner: Runner, folder: Path, tag: str, m: Method, episodes: int, seeds: int,
               progress=None, mirror: Path | None = None,
               **variant) -> dict[str, np.ndarray]:  # fmt: skip
    """`runner.run(method_variant(m, **variant))`, cached under `folder` as one npz per (tag,
    method): a rerun (after a crash, or with more methods) reuses what matches its settings,
    its weights and the banks' content. A new result is copied to `mirror` too (a published
    evaluation's partial results, m2h_jax.published.partial_dir; `sync_cache` reads them)."""
    meta = json.dumps(dict(episode_key(runner, tag, episodes, seeds, variant), method=m.name,
                           fingerprint=m.fingerprint, spec=repr(m.spec.env),
                           agent=repr(m.agent)), sort_keys=True)  # fmt: skip
    path = folder / f"{tag}__{m.name.replace(' ', '_').replace('/', '-')}.npz"
    if path.is_file():
        with np.load(path) as z:
            # A file without a field the tables need is stale (rerun), not a result.
            if str(z["meta"]) == meta and set(_PER_EPISODE) - set(_LATER_FIELDS) <= set(z.files):
                if progress is not None:
                    progress.update(-(-episodes // runner.n_envs) * seeds)
                return {k: z[k] for k in z.files if k != "meta"}
    res = runner.run(method_variant(m.ready(), **variant), episodes, seeds, progress)
    _savez_atomic(path, meta=np.array(meta), **res)
    if mirror is not None:
        _copy_atomic(path, mirror / path.name)
    return res


def sync_cache(mirror: Path, folder: Path) -> list[str]:
    """Copy into the cache `folder` the results in `mirror` that it lacks (an earlier
    machine's, committed half done); cached_run still checks each against its settings.
    Returns the names copied."""
    copied = []
    for src in sorted(mirror.glob("*.npz")) if mirror.is_dir() else []:
        if not (folder / src.name).is_file():
            _copy_atomic(src, folder / src.name)
            copied.append(src.name)
    return copied


def _copy_atomic(src: Path, dest: Path) -> None:
    """Copy a file through a temporary one beside `dest` (errors.replacing: no torn file, a
    full disk named)."""
    with replacing(dest, "copying a cached evaluation result") as tmp:
        shutil.copyfile(src, tmp)


def episode_key(runner: Runner, tag: str, episodes: int, seeds: int, variant: dict) -> dict:
    """What fixes a cached result's episodes, whatever the method: the tag, counts, seeds,
    episode variant and the banks' content (as JSON reads it back)."""
    return json.loads(json.dumps(dict(tag=tag, episodes=episodes, seeds=seeds,
                                      n_envs=runner.n_envs, seed=runner.seed,
                                      variant=sorted(variant.items()),
                                      banks=runner.banks_key)))  # fmt: skip


def earlier_results(runner: Runner, folder: Path, tag: str, episodes: int, seeds: int,
                    skip: set[str], **variant) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """Results an earlier evaluation cached under `folder` on these very episodes
    (episode_key) for methods not in `skip`: method name -> results. They keep a table's
    rows when --methods leaves their methods out this time."""
    want, out = episode_key(runner, tag, episodes, seeds, variant), {}
    for path in sorted(folder.glob(f"{tag}__*.npz")):
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("method") in skip or {k: meta.get(k) for k in want} != want:
                continue
            if set(_PER_EPISODE) - set(_LATER_FIELDS) <= set(z.files):
                out[meta["method"]] = {k: z[k] for k in z.files if k != "meta"}
    return out


def _savez_atomic(path: Path, **arrays: np.ndarray) -> Path:
    """np.savez through a temporary file in the same folder and os.replace (no torn file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return path


def save_results(path: Path, results: dict[str, dict[str, np.ndarray]]) -> Path:
    """Per-episode results of every method (npz, atomic) for later analysis."""
    return _savez_atomic(path, **{f"{m}/{k}": v for m, r in results.items() for k, v in r.items()})
