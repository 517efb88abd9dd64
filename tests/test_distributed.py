"""Several processes on jax.distributed (m2h_jax.distributed): two processes on 127.0.0.1, one
CPU device each, pretrain f_B, f_M for a smoke step and train pi_Q for a chunk (stopped, then
resumed with --resume semantics) through the real drivers; the result equals one process with
two host devices (`--xla_force_host_platform_device_count=2`), same seed and global batch.

Tolerance: both runs execute the same SPMD program on two partitions; only the transport of
the cross-device sums differs (gloo between processes, in-process copies otherwise). A sum of
two partial results is exact in either order, so the figures agree bit for bit; the check
allows 1e-6 relative (documented in docs/multihost.md) so a gloo build that splits sums
differently would show as a small, named difference rather than a flaky failure.

It runs in CI within two minutes with no compile cache (the three processes share none;
84-102 s in five runs on the quiet 2-core machine, docs/multihost.md): the tiny fixture world,
the plain conv impl, 4-step episodes, no pretraining validation (the policy's validation is
compared), and in every process (three processes share two cores) LLVM at -O1,
single-threaded Eigen, XLA:CPU's loop emitters instead of its MLIR fusion emitters and one
LLVM module per program instead of a parallel codegen split.
Each worker prints its phase times into its log."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent

# The worker: `ref OUT` (one process, two host devices) or `proc OUT PORT ID` (one of two).
_WORKER = r"""
import sys, time
T0 = time.perf_counter()
def phase(name): print(f"phase {{name}}: {{time.perf_counter() - T0:.1f}} s", flush=True)
sys.path.insert(0, {tests!r})
mode, out = sys.argv[1], sys.argv[2]
from pathlib import Path
import jax
import numpy as np
import conftest
from test_train_policy import SMOKE, upscale_rgb  # (sets the tests' shared compile cache)
from m2h_jax import distributed
from m2h_jax.config import load_config
from m2h_jax.rl import sharding
from m2h_jax.training.policy import train_policy
from m2h_jax.training.separators import load_separators, run_pretrain
# No persistent compile cache at all (the tests' shared one is switched off): every process
# starts cold, and the resumed chunk reuses the in-process compile (cyclic.make_chunk).
jax.config.update("jax_enable_compilation_cache", False)
if mode == "proc":
    distributed.initialize(f"127.0.0.1:{{sys.argv[3]}}", 2, int(sys.argv[4]))
    assert jax.process_count() == 2 and jax.local_device_count() == 1, jax.devices()
assert jax.device_count() == 2, jax.devices()
phase("start")

run = Path(out) / "runs"  # the same folder for both processes: only process 0 writes it
banks = upscale_rgb(conftest.banks.__wrapped__())
cfg = load_config(None, SMOKE + {settings!r})
pre = run_pretrain(cfg, run / "sep", False, progress=False, banks=(banks, banks))
phase("pretrain")
seps = load_separators(cfg, "smoke", run / "sep")
state, spec, _ = train_policy(cfg, "near", run / "near", False, seps, banks, banks,
                              progress=False, max_chunks=1)
assert int(state.update) == cfg.ppo.cycle
phase("policy chunk")
rows = [s.data.shape[0] for s in state.carry.h.addressable_shards]
assert sum(rows) == spec.num_envs // jax.process_count(), rows  # each process: its share
assert rows == [spec.num_envs // 2] * jax.local_device_count(), rows
state, _, hist = train_policy(cfg, "near", run / "near", True, seps, banks, banks,
                              progress=False)
assert int(state.update) == cfg.ppo.updates
phase("resumed")
host = sharding.to_host((seps.params, state.policy.params, state.refiner.params,
                         state.carry.h, state.carry.sep.loss_r))
leaves = [np.asarray(x) for x in jax.tree.leaves(host)]
assert pre["val"] == {{}}, pre["val"]
if distributed.is_primary():
    np.savez(Path(out) / "result.npz", *leaves,
             hist=np.array([h["heard"]["si_sdr"] for h in hist]))
print("OK", jax.process_index())
"""

SETTINGS = [  # one pretraining step; pi_Q: one update per chunk, two chunks (the second resumed)
    "pretrain.steps=1",
    "pretrain.chunk=1",
    "pretrain.batch_size=4",
    "pretrain.near_fraction=0.5",
    "pretrain.eval_every=1",
    "pretrain.ckpt_every=1",
    "pretrain.eval_batches=0",  # no pretraining validation (the policy's is compared)
    "pretrain.samples=0",  # (the samples' writer is process 0's like every other file)
    "ppo.num_envs=4",
    "ppo.rollout=4",  # short episodes: the test checks layouts, not learning
    "ppo.near_steps=4",
    "ppo.cycle=1",
    "ppo.updates=2",
    "ppo.eval_every=2",
    "ppo.ckpt_every=1",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args: list[str], log: Path, env: dict) -> subprocess.Popen:
    code = _WORKER.format(tests=str(TESTS), settings=SETTINGS)
    log = open(log, "w")  # noqa: SIM115 (closed with the process)
    return subprocess.Popen([sys.executable, "-c", code, *args], cwd=ROOT, env=env,
                            stdout=log, stderr=subprocess.STDOUT, text=True)  # fmt: skip


def _wait(procs: list[subprocess.Popen], out: Path, timeout: float) -> None:
    t_end = time.monotonic() + timeout
    try:
        for p in procs:
            p.wait(timeout=max(1.0, t_end - time.monotonic()))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    logs = "\n".join(f.read_text()[-3000:] for f in sorted(out.glob("log-*.txt")))
    assert all(p.returncode == 0 for p in procs), logs


def test_two_processes_equal_one_process_with_two_devices(tmp_path):
    # Compile-time settings, the same in all three processes (the comparison is between the two
    # layouts, not against the default flags' floats): LLVM at -O1 compiles ~1.4x faster and
    # runs these few steps about as fast; the legacy loop emitters and an unsplit LLVM module
    # together take another ~25 % off (docs/multihost.md).
    fast = ("--xla_backend_optimization_level=1 --xla_cpu_multi_thread_eigen=false"
            " --xla_cpu_use_fusion_emitters=false --xla_cpu_parallel_codegen_split_count=1")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu", "XLA_FLAGS": fast}
    ref, multi = tmp_path / "ref", tmp_path / "multi"
    ref.mkdir()
    multi.mkdir()
    t0 = time.perf_counter()
    port = str(_free_port())
    two = [_start(["proc", str(multi), port, str(i)], tmp_path / f"log-{i}.txt", env)
           for i in (0, 1)]  # fmt: skip
    two_devices = f"{fast} --xla_force_host_platform_device_count=2"
    one = _start(["ref", str(ref)], tmp_path / "log-ref.txt", {**env, "XLA_FLAGS": two_devices})
    _wait([*two, one], tmp_path, timeout=600)
    wall = time.perf_counter() - t0
    a, b = np.load(ref / "result.npz"), np.load(multi / "result.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-6, atol=1e-7, err_msg=k)
    exact = all(np.array_equal(a[k], b[k]) for k in a.files)
    print(f"two processes vs one process with two devices: bit-identical {exact}")
    # Process 0 alone wrote the run directory: one checkpoint set, one history, one log.
    runs = multi / "runs"
    assert sorted(p.name for p in (runs / "near" / "ckpt").iterdir() if p.name.isdigit()) == [
        "1", "2"]  # fmt: skip
    assert (runs / "near" / "history.json").is_file()
    assert (runs / "sep" / "pretrain_metrics.json").is_file()
    assert len(list((runs / "near" / "tb").iterdir())) == 2  # one events file per session
    print(f"two processes + reference: {wall:.1f} s")
    assert wall < 600, wall  # a hang guard; the 2-minute budget is measured (docs/multihost.md)


@pytest.mark.parametrize("flags, needed", [
    (["--coordinator", "127.0.0.1:1"], "--num-processes"),
    (["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
    (["--coordinator", "h:1", "--num-processes", "2", "--process-id", "2"], "--process-id"),
])  # fmt: skip
def test_bad_process_flags_are_one_line_errors(flags, needed, capsys):
    from m2h_jax.train import main

    assert main(["--preset", "smoke", *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needed in err[0], err
