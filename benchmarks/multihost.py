"""Scaling from one to two processes on jax.distributed (m2h_jax.distributed): env-steps/s of
the full Move2Hear training chunk (env + f_B/f_M + f_R + policy + PPO + refiner updates) in one
process on one CPU device, then in two processes on 127.0.0.1 with one CPU device each, the
same global env batch, side by side in one run. Prints one JSON line with the ratio.

    python benchmarks/multihost.py [--preset smoke] [--num-envs 8] [--chunks 3]

Two processes on one machine share its cores and talk through gloo over loopback, so the
ratio measures the multi-process machinery's overhead and whatever parallelism the cores
leave (a one-process XLA run already uses every core for its intra-op threads); on two
hosts each process gets its own cores. Compile time is reported apart. Uses the small
synthetic world of m2h_jax.data.synthetic_banks (no bake).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_WORKER = r"""
import json, sys, time
sys.path.insert(0, {root!r})
import jax
if len(sys.argv) > 1:
    from m2h_jax import distributed
    distributed.initialize(f"127.0.0.1:{{sys.argv[1]}}", 2, int(sys.argv[2]))
import numpy as np
from benchmarks.train_throughput import world
from m2h_jax.config import load_config
from m2h_jax.rl import cyclic, learners, pretrain as pt, sharding
from m2h_jax.runs import PRESETS
cfg = load_config(None, list(PRESETS[{preset!r}]) + ["ppo.num_envs={num_envs}"])
banks = world(cfg.render.width)
net = cfg.nets
st = pt.init_separators(jax.random.PRNGKey(0), net, pt.make_optimizer(1e-3, 1e-5))
seps = pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None, step=st.step)
spec = learners.spec_from_config(cfg, "near", net)
mesh = sharding.make_mesh()
seps, banks = sharding.replicate(seps, mesh), sharding.replicate(banks, mesh)
state = sharding.place_train_state(cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps,
                                                           banks), mesh)
chunk = cyclic.make_chunk(spec, sharding.make_constrain(mesh))
key = jax.random.PRNGKey(2)
t = time.perf_counter()
state, m = jax.block_until_ready(chunk(state, key, seps, banks))
compile_s = time.perf_counter() - t
t = time.perf_counter()
for _ in range({chunks}):
    state, m = jax.block_until_ready(chunk(state, key, seps, banks))
run_s = time.perf_counter() - t
steps = {chunks} * spec.ppo.chunk_updates * spec.rollout * spec.num_envs
if jax.process_index() == 0:
    print("RESULT " + json.dumps({{"processes": jax.process_count(), "devices": jax.device_count(),
        "env_steps_per_s": steps / run_s, "first_chunk_s": compile_s, "run_s": run_s}}))
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _result(out: str) -> dict:
    return json.loads(next(line[7:] for line in out.splitlines() if line.startswith("RESULT ")))


def run(preset: str, num_envs: int, chunks: int, timeout: float = 1800) -> dict:
    code = _WORKER.format(root=str(ROOT), preset=preset,
                          num_envs=num_envs, chunks=chunks)  # fmt: skip
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)
    one = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=timeout, check=True)  # fmt: skip
    port = str(_port())
    procs = [subprocess.Popen([sys.executable, "-c", code, port, str(i)], env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for i in (0, 1)]  # fmt: skip
    outs = [p.communicate(timeout=timeout) for p in procs]
    if any(p.returncode for p in procs):
        raise RuntimeError("\n".join(o[1][-3000:] for o in outs))
    a, b = _result(one.stdout), _result(outs[0][0])
    return {"one_process": a, "two_processes": b,
            "ratio_two_over_one": b["env_steps_per_s"] / a["env_steps_per_s"]}  # fmt: skip


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from benchmarks.machine import machine_info

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="smoke", help="nets and PPO settings (m2h_jax.runs)")
    p.add_argument("--num-envs", type=int, default=8, help="global env batch (even)")
    p.add_argument("--chunks", type=int, default=3, help="timed chunks after the first")
    args = p.parse_args()
    t = time.perf_counter()
    out = run(args.preset, args.num_envs, args.chunks)
    out.update(preset=args.preset, num_envs=args.num_envs, chunks=args.chunks,
               wall_s=time.perf_counter() - t, machine=machine_info())  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
