"""Env-steps/s of the full Move2Hear training chunk (env + f_B/f_M + f_R + policy + PPO + refiner
updates), compile time separately, and the achieved fraction of the machine's measured matmul
peak. Prints one JSON line.

    python benchmarks/train_throughput.py [--presets cpu,paper] [--chunks 2] [--breakdown]

The FLOPs are the chunk's matmuls and convolutions counted from its jaxpr with every scan's
trip count (benchmarks/flops.py). XLA's own cost analysis counts each loop body once, which
for a chunk (scans over updates, rollout steps, PPO epochs, GRU steps) undercounts about 15x;
it is printed beside ours for reference. `--breakdown` also times the three phases of one
update separately (rollout, PPO policy update, one refiner update) with their FLOPs, so the
time per update can be split among them, and the networks alone at the same shapes
(`nets_alone`: no env, mixing, STFT, losses or Adam), whose sum bounds an update of the same
math from below on this machine's kernels.

Uses a small synthetic world (m2h_jax.data.synthetic_banks: 2 scenes, dense RIRs) so it needs
no bake; the nets, env batch and PPO settings are the preset's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from benchmarks.flops import matmul_flops  # noqa: E402
from benchmarks.machine import machine_info  # noqa: E402


def matmul_peak(n: int = 2048, reps: int = 5) -> float:
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    t = time.perf_counter()
    for _ in range(reps):
        f(a).block_until_ready()
    return 2 * n**3 * reps / (time.perf_counter() - t)


def world(render: int):
    """The synthetic world's banks with `render` x `render` views (upscaled, nearest)."""
    from m2h_jax.data import synthetic_banks

    banks = jax.device_put(synthetic_banks())
    s = np.asarray(banks.scenes.rgb)
    rep_h, rep_w = -(-render // s.shape[-3]), -(-render // s.shape[-2])
    rgb = s.repeat(rep_h, -3).repeat(rep_w, -2)[..., :render, :render, :]
    return banks.replace(scenes=banks.scenes.replace(rgb=jnp.asarray(rgb)))


def _timed(fn, *args, reps: int = 2):
    """(seconds per call after a warm-up, matmul/conv FLOPs per call, output) of
    jit(fn)(*args)."""
    compiled = jax.jit(fn).lower(*args).compile()
    out = jax.block_until_ready(compiled(*args))
    t = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(compiled(*args))
    return (time.perf_counter() - t) / reps, matmul_flops(fn, *args), out


def breakdown(spec, state, key, seps, banks, peak: float) -> dict:
    """Seconds and FLOPs of one update's phases: a rollout, the PPO policy update, and one
    refiner update over a cycle's worth of stored steps (a cycle runs `ppo.cycle` of each)."""
    from m2h_jax.rl import cyclic, learners, rollout
    from m2h_jax.rl import refiner as fr

    def roll(k, params, refiner, carry):
        return rollout.rollout(k, spec, params, refiner, seps, banks, carry)

    t_roll, f_roll, (carry, trs, trace) = _timed(roll, key, state.policy.params, state.refiner,
                                                 state.carry)  # fmt: skip
    popt, ropt = learners.policy_optimizer(spec), fr.refiner_optimizer(spec)
    boot = jnp.zeros((spec.num_envs,))

    def ppo_update(k, policy, trs, h0):
        return cyclic.ppo_policy_update(k, spec, policy, popt, trs, h0, boot, jnp.int32(0))

    t_ppo, f_ppo, _ = _timed(ppo_update, key, state.policy, trs, state.carry.h)
    one = fr.flatten(fr.examples(trace.mono, trace.prev_refined, carry.sep,
                                 carry.env_state.target_mono_mag))  # fmt: skip
    data = jax.tree.map(lambda x: jnp.concatenate([x] * spec.ppo.cycle, 0), one)

    def refiner_update(k, refiner, data):
        return fr.refiner_update(k, spec, refiner, ropt, data)

    t_ref, f_ref, _ = _timed(refiner_update, key, state.refiner, data)
    total = t_roll + t_ppo + t_ref
    out = {
        name: {"s": t, "share": t / total, "gflop": f / 1e9,
               "fraction_of_matmul_peak": f / t / peak}
        for name, t, f in (("rollout", t_roll, f_roll), ("ppo_update", t_ppo, f_ppo),
                           ("refiner_update", t_ref, f_ref))
    }  # fmt: skip
    out["nets_alone"] = nets_alone(spec, state, seps, carry, trs, data, peak)
    return out


def nets_alone(spec, state, seps, carry, trs, data, peak: float) -> dict:
    """Seconds per update of the networks alone, at the chunk's shapes and with its compiled
    convolutions: a rollout's f_B + f_M + f_R forwards and policy steps (no env, no mixing, no
    STFT), the PPO epochs' policy forward + backward (no loss, no Adam), and the refiner
    update's f_R forward + backward. Their sum bounds the update from below for the same math
    on this machine's kernels: no rearrangement of the chunk around them runs faster than it."""
    from m2h_jax.nets import AcousticMemoryRefiner
    from m2h_jax.rl import rollout

    learner, pnet, p = spec.learner, spec.policy_net, spec.ppo
    n = spec.num_envs
    mix = jax.random.uniform(jax.random.PRNGKey(3), (n, *carry.sep.bin_sep.shape[1:]))
    target = carry.env_state.target_mono_mag
    target_class = jnp.zeros((n,), jnp.int32)  # the class planes cost the same for any class

    def nudge(tree, x):  # a carried dependency, so XLA cannot hoist the work out of the loop
        return jax.tree.map(lambda a: a + 1e-30 * x.astype(a.dtype), tree)

    def roll_nets(params, refiner, c0):
        def one(c, _):
            sep = rollout.observe_separators(
                spec.net, seps, refiner, nudge(mix, c.h[0, 0]), target_class,
                c.sep.refined, target, p.reward,
            )  # fmt: skip
            c = c.replace(sep=sep)
            h, logits, value = rollout.policy_step(learner, pnet, params, c)
            return c.replace(h=h + 1e-30 * logits.sum()), None

        return jax.lax.scan(one, c0, None, length=spec.rollout)[0].h

    mb = n // p.minibatches
    mtrs = jax.tree.map(lambda x: x[:, :mb], trs)

    def ppo_nets(params, h0):
        def loss(q):
            logits, values = rollout.policy_apply(learner, pnet, q, h0, mtrs.inputs,
                                                  mtrs.episode_start)[1:]  # fmt: skip
            return logits.sum() + values.sum()

        def one(q, _):
            return jax.tree.map(lambda a, g: a - 1e-9 * g, q, jax.grad(loss)(q)), None

        return jax.lax.scan(one, params, None, length=p.epochs * p.minibatches)[0]

    k = min(spec.refiner_pass, data.mono.shape[0]) // p.refiner_minibatches
    b = jax.tree.map(lambda x: x[:k], data)

    def ref_nets(refiner):
        def loss(q, stats):
            pred, new = AcousticMemoryRefiner(spec.net).apply(
                {"params": q, "batch_stats": stats}, b.mono, b.prev_refined, train=True,
                mutable=["batch_stats"],
            )  # fmt: skip
            return jnp.mean(jnp.abs(pred - b.target)), new["batch_stats"]

        def one(r, _):
            g, stats = jax.grad(loss, has_aux=True)(*r)
            return (jax.tree.map(lambda a, d: a - 1e-9 * d, r[0], g), stats), None

        n_steps = p.refiner_epochs * p.refiner_minibatches
        return jax.lax.scan(one, (refiner.params, refiner.batch_stats), None, length=n_steps)[0]

    pol = state.policy.params
    parts = {
        "rollout_nets": _timed(roll_nets, pol, state.refiner, state.carry),
        "ppo_nets": _timed(ppo_nets, pol, state.carry.h[:mb]),
        "refiner_nets": _timed(ref_nets, state.refiner),
    }
    total = sum(t for t, _, _ in parts.values())
    steps = spec.rollout * n
    return {
        **{name: {"s": t, "gflop": f / 1e9, "fraction_of_matmul_peak": f / t / peak}
           for name, (t, f, _) in parts.items()},
        "s": total,
        "env_steps_per_s": steps / total,
    }  # fmt: skip


def bench(preset_name: str, n_chunks: int, peak: float, split: bool = False,
          overrides: tuple[str, ...] = ()) -> dict:  # fmt: skip
    from m2h_jax.config import load_config
    from m2h_jax.rl import cyclic, learners
    from m2h_jax.rl import pretrain as pt
    from m2h_jax.runs import PRESETS

    cfg = load_config(None, list(overrides), base_overrides=PRESETS[preset_name])
    net = cfg.nets
    spec = learners.spec_from_config(cfg, "near", net)
    spec = dataclasses.replace(spec, ppo=dataclasses.replace(spec.ppo, chunk_cycles=1))
    banks = world(cfg.render.width)
    st = pt.init_separators(jax.random.PRNGKey(0), net, pt.make_optimizer(1e-3, 1e-5))
    seps = pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None,
                             step=st.step)  # fmt: skip
    state = cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
    chunk = cyclic.make_chunk(spec)
    key = jax.random.PRNGKey(2)
    t = time.perf_counter()
    compiled = chunk.lower(state, key, seps, banks).compile()
    compile_s = time.perf_counter() - t
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    xla_flops = float(cost.get("flops", float("nan")))  # loop bodies counted once
    flops = matmul_flops(cyclic.make_chunk(spec, jit=False), state, key, seps, banks)
    state, m = compiled(state, key, seps, banks)  # warm-up
    jax.block_until_ready(m)
    t = time.perf_counter()
    for _ in range(n_chunks):
        state, m = compiled(state, key, seps, banks)
    jax.block_until_ready(m)
    dt = (time.perf_counter() - t) / n_chunks
    steps = spec.ppo.cycle * spec.rollout * spec.num_envs
    phases = breakdown(spec, state, key, seps, banks, peak) if split else None
    return {
        "preset": preset_name,
        "num_envs": spec.num_envs,
        "env_steps_per_chunk": steps,
        "env_steps_per_s": steps / dt,
        "chunk_s": dt,
        "compile_s": compile_s,
        "chunk_gflop": flops / 1e9,
        "xla_cost_analysis_gflop": xla_flops / 1e9,
        "achieved_gflops": flops / dt / 1e9,
        "fraction_of_matmul_peak": flops / dt / peak,
        **({"breakdown": phases} if phases else {}),
    }


def _run_side(tree: Path, presets: str, chunks: int, sets: tuple[str, ...] = ()) -> dict:
    """One run of benchmarks/throughput_side.py on `tree`, in a fresh process whose path holds
    that tree alone (its cwd, no PYTHONPATH)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    cmd = [sys.executable, str(ROOT / "benchmarks" / "throughput_side.py"), "--tree", str(tree),
           "--presets", presets, "--chunks", str(chunks),
           *(a for kv in sets for a in ("--set", kv))]  # fmt: skip
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if proc.returncode:
        sys.stderr.write(proc.stderr[-4000:])
        raise SystemExit(f"train_throughput: the benchmark of {tree} failed "
                         f"(exit {proc.returncode})")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def worktree(rev: str) -> Path:
    """A detached git worktree of `rev` (reused when it is already there)."""
    sha = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=ROOT,
                         capture_output=True, text=True)  # fmt: skip
    if sha.returncode:
        raise SystemExit(f"train_throughput: --against {rev!r} is not a commit of {ROOT}")
    path = Path(tempfile.gettempdir()) / f"m2h_against_{sha.stdout.strip()[:12]}"
    if not (path / "m2h_jax").is_dir():
        subprocess.run(["git", "worktree", "add", "--detach", "--force", str(path),
                        sha.stdout.strip()], cwd=ROOT, check=True, capture_output=True)  # fmt: skip
    return path


def _spec_mismatch(name: str, per: dict) -> str:
    """The refusal for unequal specs, naming each config field the two sides resolve apart."""
    a, b = per["tree"][0]["config"], per["against"][0].get("config", {})
    diff = [f"{k}: {a.get(k, '<absent>')} here, {b.get(k, '<absent>')} there"
            for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]  # fmt: skip
    return (f"train_throughput: preset {name}: the two sides resolve different specs; refusing "
            f"to compare them. Fields that differ (absent fields may be legacy-equal; pin this "
            f"tree's side to the other's values with --set KEY=VALUE):\n  " + "\n  ".join(diff))


def against(rev: str, presets: str, chunks: int, rounds: int, sets: tuple[str, ...] = ()) -> dict:
    """The working tree and REV's worktree, each benchmarked by its own code, alternating
    (`rounds` runs each, the order flipped every round); medians per preset. `sets` are config
    overrides for the working tree's side (to pin it to REV's defaults where those moved)."""
    sides = {"tree": ROOT, "against": worktree(rev)}
    runs: dict[str, list[dict]] = {"tree": [], "against": []}
    for r in range(rounds):
        for side in ("tree", "against") if r % 2 == 0 else ("against", "tree"):
            print(f"round {r + 1}/{rounds}: {side} ({sides[side]})", file=sys.stderr, flush=True)
            runs[side].append(_run_side(sides[side], presets, chunks,
                                        sets if side == "tree" else ()))  # fmt: skip
    out = []
    for i, name in enumerate(presets.split(",")):
        per = {side: [run["results"][i] for run in runs[side]] for side in runs}
        hashes = {side: {r["spec_hash"] for r in per[side]} for side in per}
        if len(hashes["tree"] | hashes["against"]) != 1:
            raise SystemExit(_spec_mismatch(name, per))
        def med(side: str, key: str, per=per) -> float:
            return float(np.median([r[key] for r in per[side]]))

        out.append({
            "preset": name,
            "spec_hash": hashes["tree"].pop(),
            "env_steps_per_s": med("tree", "env_steps_per_s"),
            "against_env_steps_per_s": med("against", "env_steps_per_s"),
            "speedup_vs_against": med("tree", "env_steps_per_s")
            / med("against", "env_steps_per_s"),
            "fraction_of_matmul_peak": med("tree", "fraction_of_matmul_peak"),
            "pretrain_samples_per_s": med("tree", "pretrain_samples_per_s"),
            "against_pretrain_samples_per_s": med("against", "pretrain_samples_per_s"),
            "pretrain_overhead": med("tree", "pretrain_overhead"),
            "compile_s": med("tree", "compile_s"),
            "against_compile_s": med("against", "compile_s"),
            "rounds": {side: [round(r["env_steps_per_s"], 2) for r in per[side]] for side in per},
        })  # fmt: skip
    return {
        "against": rev,
        "against_tree": str(sides["against"]),
        "tree_overrides": list(sets),
        "m2h_jax_files": {side: sorted({r["m2h_jax_file"] for r in runs[side]}) for side in runs},
        "load_average": {side: [r["load_before"] + r["load_after"] for r in runs[side]]
                         for side in runs},  # fmt: skip
        "matmul_peak_gflops": {side: [r["matmul_peak_gflops"] for r in runs[side]]
                               for side in runs},  # fmt: skip
        "results": out,
    }


def main() -> int:
    p = argparse.ArgumentParser(description="Env-steps/s and fraction of matmul peak of the "
                                "jitted Move2Hear training chunk (synthetic 2-scene world).")
    p.add_argument("--presets", nargs="+", default=["cpu,paper"],
                   help="presets to measure, in one run (space- or comma-separated: mini cpu); "
                   "with both mini and cpu the line also gives mini_over_cpu, the ratio of "
                   "their env_steps_per_s")  # fmt: skip
    p.add_argument("--chunks", type=int, default=2, help="timed chunks per preset")
    p.add_argument("--breakdown", action="store_true",
                   help="also time one update's rollout, PPO update and refiner update, "
                   "and the networks alone at the same shapes (nets_alone)")
    p.add_argument("--against", metavar="REV",
                   help="also benchmark git revision REV with its own code (a worktree, a "
                   "subprocess each), alternating with the working tree; prints medians and "
                   "speedup_vs_against")  # fmt: skip
    p.add_argument("--rounds", type=int, default=3, help="runs of each side with --against")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for this working tree (repeatable); with --against "
                   "it pins this side to REV's defaults where they have moved since (the "
                   "refusal on unequal specs names the fields)")  # fmt: skip
    args = p.parse_args()
    args.presets = ",".join(n for a in args.presets for n in a.split(",") if n)
    sets = tuple(args.set)
    machine = machine_info()
    if args.against:
        if args.rounds < 1:
            p.error("--rounds must be >= 1")
        out = {"benchmark": "train_throughput", "machine": machine,
               **against(args.against, args.presets, args.chunks, args.rounds, sets)}  # fmt: skip
        print(json.dumps(out))
        return 0
    from benchmarks.throughput_side import pretrain_bench, spec_hash

    peak = matmul_peak()
    here = sys.modules[__name__]
    results = []
    for name in args.presets.split(","):
        r = {"spec_hash": spec_hash(here, name, sets),
             **bench(name, args.chunks, peak, args.breakdown, sets)}  # fmt: skip
        r.update(pretrain_bench(here, name, overrides=sets))
        results.append(r)
    out = {"benchmark": "train_throughput", "machine": machine,
           "load_average": os.getloadavg(), "matmul_peak_gflops": peak / 1e9,
           "results": results}  # fmt: skip
    rate = {r["preset"]: r["env_steps_per_s"] for r in results}
    if "mini" in rate and "cpu" in rate:
        out["mini_over_cpu"] = rate["mini"] / rate["cpu"]
    for r in results:  # a human line per preset on stderr; the JSON line is stdout's only one
        print(f"{r['preset']}: {r['env_steps_per_s']:.1f} env-steps/s "
              f"({r['fraction_of_matmul_peak']:.1%} of the matmul peak), compile "
              f"{r['compile_s']:.1f} s, 1 M env steps in {1e6 / r['env_steps_per_s'] / 60:.0f} "
              "min", file=sys.stderr)  # fmt: skip
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
