"""Env-steps/s of the full Move2Hear training chunk (env + f_B/f_M + f_R + policy + PPO + refiner
updates), compile time separately, and the achieved fraction of the machine's measured matmul
peak (FLOPs of the chunk from XLA's cost analysis). Prints one JSON line.

    python benchmarks/train_throughput.py [--presets cpu,paper] [--chunks 2]

Uses a small synthetic world (2 scenes, dense RIRs as in tests/conftest.py) so it needs no bake;
the nets, env batch and PPO settings are the preset's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def matmul_peak(n: int = 2048, reps: int = 5) -> float:
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    t = time.perf_counter()
    for _ in range(reps):
        f(a).block_until_ready()
    return 2 * n**3 * reps / (time.perf_counter() - t)


def world(render: int):
    import conftest

    banks = conftest.banks.__wrapped__()
    s = np.asarray(banks.scenes.rgb)
    rep_h, rep_w = -(-render // s.shape[-3]), -(-render // s.shape[-2])
    rgb = s.repeat(rep_h, -3).repeat(rep_w, -2)[..., :render, :render, :]
    return banks.replace(scenes=banks.scenes.replace(rgb=jnp.asarray(rgb)))


def bench(preset_name: str, n_chunks: int, peak: float) -> dict:
    from m2h_jax.config import load_config
    from m2h_jax.nets import from_config
    from m2h_jax.rl import move2hear as mh
    from m2h_jax.rl import pretrain as pt
    from m2h_jax.train import PRESETS

    cfg = load_config(None, (), base_overrides=PRESETS[preset_name])
    net = from_config(cfg.nets)
    spec = mh.spec_from_config(cfg, "near", net)
    spec = spec.__class__(**{**spec.__dict__, "chunk_cycles": 1})
    banks = world(cfg.render.width)
    st = pt.init_separators(jax.random.PRNGKey(0), net, pt.make_optimizer(1e-3, 1e-5))
    seps = pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None,
                             step=st.step)  # fmt: skip
    state = mh.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
    chunk = mh.make_chunk(spec)
    key = jax.random.PRNGKey(2)
    t = time.perf_counter()
    compiled = chunk.lower(state, key, seps, banks).compile()
    compile_s = time.perf_counter() - t
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    flops = float(cost.get("flops", float("nan")))
    state, m = compiled(state, key, seps, banks)  # warm-up
    jax.block_until_ready(m)
    t = time.perf_counter()
    for _ in range(n_chunks):
        state, m = compiled(state, key, seps, banks)
    jax.block_until_ready(m)
    dt = (time.perf_counter() - t) / n_chunks
    steps = spec.cycle * spec.rollout * spec.num_envs
    return {
        "preset": preset_name,
        "num_envs": spec.num_envs,
        "env_steps_per_chunk": steps,
        "env_steps_per_s": steps / dt,
        "chunk_s": dt,
        "compile_s": compile_s,
        "chunk_gflop": flops / 1e9,
        "achieved_gflops": flops / dt / 1e9,
        "fraction_of_matmul_peak": flops / dt / peak,
    }


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--presets", default="cpu,paper")
    p.add_argument("--chunks", type=int, default=2)
    args = p.parse_args()
    peak = matmul_peak()
    out = {
        "benchmark": "train_throughput",
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "jax_backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
        },
        "matmul_peak_gflops": peak / 1e9,
        "results": [bench(name, args.chunks, peak) for name in args.presets.split(",")],
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
