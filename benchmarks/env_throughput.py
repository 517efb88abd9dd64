"""Benchmark: env-steps/s of our jitted env vs the reference (original-style) env, same run.

Both envs run the same scene, sounds and semantics. The scene is the smallest scene of the
default world's test split (so its dense RIRs fit in memory):
* ours (path tables): the production env, binaural RIRs synthesized from path tables per step;
* ours (dense): the same jitted env reading the dense RIRs the reference uses;
* reference: NumPy/SciPy/librosa, dense RIRs exported from our bake (first 0.5 s, float16,
  shared by the workers through /dev/shm), fftconvolve per source and ear, one process per core.
Random actions, batch sizes 1/16/64/256, k = 2 and 3. Prints a table and one JSON line.

    python benchmarks/env_throughput.py [--batches 1 16 64 256] [--seconds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.machine import machine_info  # noqa: E402
from benchmarks.reference_env import MemmapSpec, RefBanks, VectorReferenceEnv  # noqa: E402
from m2h_jax.acoustics.dense import DenseRIRBank  # noqa: E402
from m2h_jax.acoustics.synth import binaural_rir  # noqa: E402
from m2h_jax.banks import ACOUSTIC_SPECS, SCENE_SPECS, select_scenes  # noqa: E402
from m2h_jax.config import add_config_args, load_config  # noqa: E402
from m2h_jax.data import load_env_banks  # noqa: E402
from m2h_jax.env import core  # noqa: E402
from m2h_jax.env.types import EnvParams  # noqa: E402


def nbytes(tree) -> int:
    """Bytes of a pytree of arrays or ShapeDtypeStructs."""
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def export_dense(acoustics, n: int, path: Path, length: int, chunk: int = 256) -> MemmapSpec:
    """All binaural RIRs [N, 4, N, 2, length] of scene 0 (float16) into a raw file."""
    spec = MemmapSpec(str(path), (1, n, 4, n, 2, length), "float16")
    out = np.memmap(spec.path, dtype=spec.dtype, mode="w+", shape=spec.shape)
    idx = np.stack(np.meshgrid(np.arange(n), np.arange(4), np.arange(n), indexing="ij"), -1)
    idx = idx.reshape(-1, 3)
    fn = jax.jit(jax.vmap(binaural_rir, in_axes=(None, None, 0, 0, 0)))
    flat = out.reshape(-1, 2, length)
    for s in range(0, len(idx), chunk):
        i = idx[s : s + chunk]
        pad = chunk - len(i)
        ii = np.pad(i, ((0, pad), (0, 0)))
        r = np.asarray(fn(acoustics, jnp.int32(0), ii[:, 0], ii[:, 1], ii[:, 2]))[: len(i)]
        flat[s : s + len(i)] = r[..., :length].astype(np.float16)
    out.flush()
    return spec


def time_ours(banks, params: EnvParams, batch: int, seconds: float) -> tuple[float, float]:
    """(env-steps/s, compile seconds) of jit(vmap(step)) with random actions."""
    step = jax.jit(jax.vmap(core.step, in_axes=(0, 0, 0, None, None)), static_argnums=3)
    reset = jax.jit(jax.vmap(core.reset, in_axes=(0, None, None)), static_argnums=1)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    _, state = reset(keys, params, banks)
    acts = jax.random.randint(jax.random.PRNGKey(1), (64, batch), 0, 3)
    t0 = time.perf_counter()
    out = step(keys, state, acts[0], params, banks)
    jax.block_until_ready(out)
    compile_s = time.perf_counter() - t0
    n, t0 = 0, time.perf_counter()
    while True:
        # Stepping past T is harmless (done only flags it); a reset costs about one step.
        out = step(keys, out[1], acts[n % 64], params, banks)
        n += 1
        if n % 4 == 0:
            jax.block_until_ready(out)
            if time.perf_counter() - t0 > seconds:
                break
    jax.block_until_ready(out)
    return n * batch / (time.perf_counter() - t0), compile_s


def time_reference(rb: RefBanks, k: int, batch: int, workers: int, seconds: float) -> float:
    vec = VectorReferenceEnv(rb, batch=batch, workers=workers, task="near", k=k, max_steps=20)
    try:
        vec.run(1)  # warm-up: workers started, RIR pages mapped
        steps = 1
        t0 = time.perf_counter()
        done = vec.run(steps)
        dt = time.perf_counter() - t0
        while dt < seconds / 3:  # grow until the measurement is long enough
            steps *= 2
            t0 = time.perf_counter()
            done = vec.run(steps)
            dt = time.perf_counter() - t0
        return done / dt
    finally:
        vec.close()


def time_parts(banks, batch: int) -> dict:
    """Where our step's time goes: RIR synthesis (k=2) vs the two STFTs, at this batch."""
    s = jnp.zeros(batch, jnp.int32)
    nodes = jnp.arange(batch, dtype=jnp.int32) % int(banks.scenes.num_nodes[0])
    synth = jax.jit(jax.vmap(core.rir_spectra, in_axes=(None, 0, 0, 0, 0)))
    src = jnp.stack([nodes, (nodes + 7) % int(banks.scenes.num_nodes[0])], 1)
    from m2h_jax import dsp

    stft = jax.jit(jax.vmap(lambda w: dsp.stft(w)))
    waves = jnp.ones((batch, 2, 16000))
    out = {}
    for name, fn, args in (
        ("rir_synthesis_k2", synth, (banks.acoustics, s, nodes, s, src)),
        ("stft_binaural", stft, (waves,)),
    ):
        jax.block_until_ready(fn(*args))
        t0, n = time.perf_counter(), 0
        while time.perf_counter() - t0 < 1.0:
            jax.block_until_ready(fn(*args))
            n += 1
        out[name + "_ms"] = 1000 * (time.perf_counter() - t0) / n
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64, 256])
    p.add_argument("--ks", type=int, nargs="+", default=[2, 3])
    p.add_argument("--seconds", type=float, default=3.0, help="measurement time per cell")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--split", default="test", choices=["train", "val", "test"],
                   help="split whose smallest scene is used (default: test)")
    p.add_argument("--rir-length", type=int, default=8000,
                   help="samples of each dense RIR kept for the reference (default 0.5 s: "
                   "beyond the default rooms' RT60; the path-table env keeps the full 1 s)")
    add_config_args(p)
    return p


def _smallest_scene(full):
    """(the banks of the split's smallest scene alone, node padding trimmed to its nodes: the
    dense RIRs are N x 4 x N; its scene bank; its node count)."""
    s = int(np.argmin(np.asarray(full.scenes.num_nodes)))
    n = int(np.asarray(full.scenes.num_nodes)[s])
    scenes = select_scenes(full.scenes, [s], SCENE_SPECS)
    scenes = scenes.replace(node_mask=scenes.node_mask[:, :n], node_xy=scenes.node_xy[:, :n],
                            node_room=scenes.node_room[:, :n],
                            next_node=scenes.next_node[:, :n],
                            geodesic=scenes.geodesic[:, :n, :n], rgb=scenes.rgb[:, :n])
    acoustics = select_scenes(full.acoustics, [s], ACOUSTIC_SPECS)
    return jax.device_put(full.replace(scenes=scenes, acoustics=acoustics)), scenes, n


def _rows(ours, dense, rb, args) -> list[dict]:
    """Env-steps/s of ours (path tables, dense RIRs) and the reference per (k, batch)."""
    rows = []
    for k in args.ks:
        params = EnvParams(task="near", num_sources=k, max_steps=20)
        for b in args.batches:
            o, c = time_ours(ours, params, b, args.seconds)
            d, _ = time_ours(dense, params, b, args.seconds)
            r = time_reference(rb, k, b, args.workers, args.seconds)
            rows.append({"k": k, "batch": b, "ours_path_tables": round(o, 1),
                         "ours_dense": round(d, 1), "reference": round(r, 1),
                         "ratio_path_tables": round(o / r, 2), "ratio_dense": round(d / r, 2),
                         "compile_s": round(c, 2)})  # fmt: skip
            print(f"k={k} batch={b:4d}: ours {o:9.1f}/s  ours-dense {d:9.1f}/s  "
                  f"reference {r:8.1f}/s  ratio {o / r:6.2f}x (dense {d / r:6.2f}x)",
                  flush=True)  # fmt: skip
    return rows


def _memory(full, ours, spec, split: str) -> dict:
    """MB of the split's banks, one scene's dense RIRs, a batch of 64 states and observations."""
    obs, state = jax.eval_shape(jax.vmap(core.reset, in_axes=(0, None, None)),
                                jax.random.split(jax.random.PRNGKey(0), 64), EnvParams(), ours)
    return {
        f"default_{split}_banks": {
            "scenes": round(nbytes(full.scenes) / 2**20, 1),
            "acoustics": round(nbytes(full.acoustics) / 2**20, 1),
            "sounds": round(nbytes(full.sounds) / 2**20, 1),
        },
        "dense_rirs_one_scene": round(float(np.prod(spec.shape)) * 2 / 2**20, 1),
        "batch64_state": round(nbytes(state) / 2**20, 2),
        "batch64_observation": round(nbytes(obs) / 2**20, 2),
    }


def main() -> None:
    args = _parser().parse_args()
    cfg = load_config(args.config, args.overrides)
    full = load_env_banks(cfg, args.split, progress=True)
    ours, scenes, n = _smallest_scene(full)
    shm = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
    rir_path = shm / f"m2h_dense_rir_{os.getpid()}.f16"
    t0 = time.perf_counter()
    spec = export_dense(ours.acoustics, n, rir_path, args.rir_length)
    export_s = time.perf_counter() - t0
    try:
        dense = ours.replace(acoustics=DenseRIRBank(rir=jnp.asarray(spec.open())))
        rb = RefBanks(next_node=np.asarray(scenes.next_node), geodesic=np.asarray(scenes.geodesic),
                      num_nodes=np.asarray(scenes.num_nodes), rgb=np.asarray(scenes.rgb),
                      rir=spec, clips=np.asarray(full.sounds.clips),
                      clip_table=np.asarray(full.clips.table),
                      clip_count=np.asarray(full.clips.count))  # fmt: skip
        rows = _rows(ours, dense, rb, args)
        result = {
            "benchmark": "env_throughput", "scene_nodes": n, "split": args.split,
            "dense_rir_length": args.rir_length, "rows": rows,
            "batch64_k2_ratio": next(
                (r["ratio_path_tables"] for r in rows if r["k"] == 2 and r["batch"] == 64), None),
            "target_ratio": 5.0,
            "step_parts_batch64": {k: round(v, 2) for k, v in time_parts(ours, 64).items()},
            "memory_mb": _memory(full, ours, spec, args.split),
            "dense_export_seconds": round(export_s, 1), "machine": machine_info(),
        }  # fmt: skip
        print(json.dumps(result))
    finally:
        rir_path.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
