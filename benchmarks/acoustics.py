"""Acoustics benchmark: bake time of the default world's acoustics and run-time synthesis
throughput. Prints one JSON line.

    python benchmarks/acoustics.py [--scenes K] [--workers W] [--batch 64]

Bake: floorplans and nodes come from the world generator directly (no view rendering, which
belongs to the world bake); every scene's acoustics is baked exactly as `python -m
m2h_jax.bake acoustics` does. Synthesis: jitted vmapped `binaural_rir_spectrum` at batch 64
on random (node, heading, source) of the first scene, best of several timed repeats.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.machine import machine_info  # noqa: E402


def _job(args):
    from m2h_jax.acoustics.bake import bake_scene_acoustics
    from m2h_jax.config import Config
    from m2h_jax.world.scene import generate_scene_layout

    split, index = args
    cfg = Config()
    seed, fp, graph, _ = generate_scene_layout(cfg, split, index)
    t0 = time.perf_counter()
    arrays, stats = bake_scene_acoustics(fp, graph.node_xy.astype(np.float64), cfg.acoustics, seed)
    stats["seconds"] = time.perf_counter() - t0
    return arrays, stats


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=None, help="bake only the first K scenes")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp

    from m2h_jax.acoustics import synth
    from m2h_jax.acoustics.bake import assemble_acoustic_bank
    from m2h_jax.config import Config

    cfg = Config()
    jobs = [
        (s, i) for s in ("train", "val", "test") for i in range(getattr(cfg.world.num_scenes, s))
    ]
    jobs = jobs[: args.scenes] if args.scenes else jobs
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as ex:
        results = list(ex.map(_job, jobs))
    wall = time.perf_counter() - t0
    stats = [r[1] for r in results]
    pairs = sum(s["pairs"] for s in stats)
    first = results[0][0]
    n = first["node_room"].shape[0]
    per_pair = sum(
        first[k].nbytes
        for k in ("path_delay", "path_gain", "path_dir", "path_mask", "late_energy", "late_onset")
    ) / (n * n)
    parts = {
        k: float(np.sum([s[k] for s in stats]))
        for k in ("t_direct", "t_images", "t_visibility", "t_diffraction", "t_late_pack")
    }
    n_max = max(r[0]["node_room"].shape[0] for r in results)
    r_max = max(r[0]["room_rt60"].shape[0] for r in results)
    scene_bytes = per_pair * n_max**2 + r_max * 2 * 8001 * 8

    bank = jax.tree.map(jnp.asarray, assemble_acoustic_bank([first], cfg.acoustics))
    f = jax.jit(jax.vmap(synth.binaural_rir_spectrum, in_axes=(None, 0, 0, 0, 0)))
    rng = np.random.default_rng(0)
    b = args.batch

    def batch():
        return (
            jnp.zeros(b, jnp.int32),
            jnp.asarray(rng.integers(0, n, b), jnp.int32),
            jnp.asarray(rng.integers(0, 4, b), jnp.int32),
            jnp.asarray(rng.integers(0, n, b), jnp.int32),
        )

    t = time.perf_counter()
    jax.block_until_ready(f(bank, *batch()))
    compile_s = time.perf_counter() - t
    inputs = [batch() for _ in range(20)]
    best = 1e9
    for _ in range(5):
        t = time.perf_counter()
        for x in inputs:
            jax.block_until_ready(f(bank, *x))
        best = min(best, (time.perf_counter() - t) / len(inputs))
    print(
        json.dumps(
            {
                "benchmark": "acoustics",
                "machine": machine_info(),
                "scenes": len(jobs),
                "pairs": pairs,
                "bake_wall_s": round(wall, 1),
                "bake_s_per_scene": round(wall / len(jobs), 2),
                "bake_s_per_1000_pairs": round(1000 * wall / pairs, 3),
                "bake_pairs_per_s": round(pairs / wall, 1),
                "bake_cpu_s_breakdown": {k: round(v, 1) for k, v in parts.items()},
                "paths_per_pair_mean": round(
                    float(np.mean([s["paths_per_pair_mean"] for s in stats])), 2
                ),
                "max_paths": cfg.acoustics.max_paths,
                "bytes_per_pair": per_pair,
                "bytes_per_scene_padded": int(scene_bytes),
                "synth_batch": b,
                "synth_compile_s": round(compile_s, 2),
                "synth_rirs_per_s": round(b / best, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
