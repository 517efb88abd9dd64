"""Reference environment: the original Move2Hear per-step pipeline in NumPy/SciPy.

This is what our jitted env is measured against (DESIGN §9). It follows the original's
structure: one Python env object per episode, dense binaural RIRs held in memory, per step
and per source/ear a `scipy.signal.fftconvolve` of the source clip with the RIR, the mean over
sources, and a librosa STFT (n_fft 1023, hop 512, Hann, centred, reflect padding); a batch of
envs is stepped by one worker process per core, as habitat-lab's VectorEnv does.

Semantics are ours (so that spectrograms can be compared exactly): periodic 1-s sources
(circular convolution = the second period of a linear convolution of two periods), the same
episode rules and the same banks (SceneBank + DenseRIRBank + SoundBank).
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass

import librosa
import numpy as np
import scipy.signal

N = 16000
MONO_RMS = 1.2


def stft_mag(x: np.ndarray) -> np.ndarray:
    return np.abs(
        librosa.stft(
            x,
            n_fft=1023,
            hop_length=512,
            win_length=1023,
            window="hann",
            center=True,
            pad_mode="reflect",
        )
    )


def periodic_convolve(clip: np.ndarray, rir: np.ndarray) -> np.ndarray:
    """Steady state of a periodic 1-s clip through an RIR (any length), by fftconvolve."""
    reps = 1 + -(-len(rir) // N)
    full = scipy.signal.fftconvolve(np.tile(clip, reps), rir)
    return full[(reps - 1) * N : reps * N]


@dataclass(frozen=True)
class MemmapSpec:
    """Dense RIRs in a raw file (e.g. under /dev/shm): every worker maps the same pages."""

    path: str
    shape: tuple[int, ...]
    dtype: str

    def open(self) -> np.ndarray:
        return np.memmap(self.path, dtype=self.dtype, mode="r", shape=self.shape)


@dataclass
class RefBanks:
    """Plain NumPy banks: next_node [S,N,4], geodesic [S,N,N], num_nodes [S], rgb,
    rir [S,N,4,N,2,L], clips [n,16000], clip table [3,12,M] and counts [3,12]."""

    next_node: np.ndarray
    geodesic: np.ndarray
    num_nodes: np.ndarray
    rgb: np.ndarray
    rir: np.ndarray
    clips: np.ndarray
    clip_table: np.ndarray
    clip_count: np.ndarray

    @classmethod
    def from_banks(cls, banks) -> RefBanks:
        """From the jitted env's `Banks` (with a DenseRIRBank)."""
        s = banks.scenes
        return cls(
            next_node=np.asarray(s.next_node),
            geodesic=np.asarray(s.geodesic),
            num_nodes=np.asarray(s.num_nodes),
            rgb=np.asarray(s.rgb),
            rir=np.asarray(banks.acoustics.rir),
            clips=np.asarray(banks.sounds.clips),
            clip_table=np.asarray(banks.clips.table),
            clip_count=np.asarray(banks.clips.count),
        )


class ReferenceEnv:
    """One episode at a time, as the original's per-process env."""

    def __init__(
        self,
        banks: RefBanks,
        task: str = "near",
        k: int = 2,
        max_steps: int = 20,
        sound_split: int = 0,
        seed: int = 0,
    ):
        self.b, self.task, self.k, self.T, self.split = banks, task, k, max_steps, sound_split
        self.rng = np.random.default_rng(seed)

    # ---- episode rules (paper §5), as in the jitted env
    def _sample(self):
        b, rng = self.b, self.rng
        while True:
            scene = int(rng.integers(len(b.num_nodes)))
            n = int(b.num_nodes[scene])
            geo = b.geodesic[scene, :n, :n]
            has = np.flatnonzero((geo >= 8).any(1))
            src = [int(rng.choice(has))]
            allowed = np.ones(n, bool)
            ok = True
            for _ in range(1, self.k):
                allowed &= geo[src[-1]] >= 8
                cand = np.flatnonzero(allowed)
                if len(cand) == 0:
                    ok = False
                    break
                src.append(int(rng.choice(cand)))
            if not ok:
                continue
            if self.task == "near":
                start = src[0]
            else:
                cand = np.flatnonzero(np.all((geo[src] >= 4) & (geo[src] <= 12), 0))
                if len(cand) == 0:
                    continue
                start = int(rng.choice(cand))
            return scene, np.array(src), start

    def reset(self):
        scene, src, start = self._sample()
        target = int(self.rng.integers(11))
        others = self.rng.permutation([c for c in range(12) if c != target])[: self.k - 1]
        classes = np.array([target, *others])
        count = self.b.clip_count[self.split, classes]
        clips = self.b.clip_table[
            self.split, classes, self.rng.integers(0, 2**31 - 1, self.k) % count
        ]
        self.state = dict(
            scene=scene,
            node=start,
            heading=int(self.rng.integers(4)),
            t=0,
            src=src,
            classes=classes,
            clips=clips,
        )
        return self._observe()

    def set_episode(self, scene, node, heading, src, classes, clips):
        self.state = dict(
            scene=int(scene),
            node=int(node),
            heading=int(heading),
            t=0,
            src=np.asarray(src),
            classes=np.asarray(classes),
            clips=np.asarray(clips),
        )
        return self._observe()

    def step(self, action: int):
        s = self.state
        if action == 0:
            s["node"] = int(self.b.next_node[s["scene"], s["node"], s["heading"]])
        elif action == 1:
            s["heading"] = (s["heading"] + 1) % 4
        elif action == 2:
            s["heading"] = (s["heading"] - 1) % 4
        s["t"] += 1
        obs = self._observe()
        return obs, s["t"] >= self.T

    def _observe(self):
        s, b = self.state, self.b
        waves = []
        for i, src in enumerate(s["src"]):
            clip = b.clips[s["clips"][i]]
            rir = np.asarray(b.rir[s["scene"], s["node"], s["heading"], src], np.float32)  # [2, L]
            waves.append(np.stack([periodic_convolve(clip, rir[ear]) for ear in (0, 1)]))
        mix = np.mean(waves, axis=0)
        mix_mag = np.log1p(stft_mag(mix))  # [2, 512, 32]
        target_bin = stft_mag(waves[0])
        mono = stft_mag(b.clips[s["clips"][0]])
        mono *= MONO_RMS / np.sqrt(np.mean(mono**2))
        return {
            "rgb": b.rgb[s["scene"], s["node"], s["heading"]],
            "mix_mag": np.moveaxis(mix_mag, 0, -1).astype(np.float32),
            "target_class": int(s["classes"][0]),
            "target_bin_mag": np.moveaxis(target_bin, 0, -1).astype(np.float32),
            "target_mono_mag": mono.astype(np.float32),
        }


# ---- one worker process per core, each stepping its share of the batch in a Python loop

_WORKER: dict = {}


def _init_worker(banks: RefBanks, kw: dict, seeds: list[int]) -> None:
    if isinstance(banks.rir, MemmapSpec):
        banks.rir = banks.rir.open()
    _WORKER["envs"] = {sd: ReferenceEnv(banks, seed=sd, **kw) for sd in seeds}


def _run_share(args: tuple[list[int], int]) -> int:
    seeds, steps = args
    envs = _WORKER["envs"]
    rng = np.random.default_rng(seeds[0])
    n = 0
    for sd in seeds:
        envs[sd].reset()
    for _ in range(steps):
        for sd in seeds:
            _, done = envs[sd].step(int(rng.integers(3)))
            if done:
                envs[sd].reset()
            n += 1
    return n


class VectorReferenceEnv:
    """B reference envs over W worker processes (spawned: safe beside a multithreaded JAX)."""

    def __init__(self, banks: RefBanks, batch: int, workers: int, **kw):
        self.batch, self.workers = batch, workers
        shares = [list(range(w, batch, workers)) for w in range(workers)]
        self.shares = [s for s in shares if s]
        ctx = mp.get_context("spawn")
        self.pools = [
            ctx.Pool(1, initializer=_init_worker, initargs=(banks, kw, share))
            for share in self.shares
        ]

    def run(self, steps: int) -> int:
        """Step every env `steps` times with random actions; returns env-steps taken."""
        results = [
            p.apply_async(_run_share, ((share, steps),))
            for p, share in zip(self.pools, self.shares)
        ]
        return sum(r.get() for r in results)

    def close(self) -> None:
        for p in self.pools:
            p.terminate()
            p.join()
