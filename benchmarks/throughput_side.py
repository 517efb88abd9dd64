"""One side of `train_throughput.py --against REV`: the training benchmark of the source tree
`--tree` (the working tree, or a git worktree of REV), run with that tree's code alone on the
path. Prints one JSON line.

It imports nothing of the tree it sits in: it loads `<tree>/benchmarks/train_throughput.py`
(that revision's own `bench`) and times that revision's pretraining step (`rl/pretrain.py`),
so an old revision is measured by its own code. Besides the chunk figures it reports, per
preset, a hash of the resolved spec (the policy run folder's name, which hashes every config
section the chunk reads, plus the benchmark world's array shapes), the `m2h_jax.__file__` it
imported and the load average before and after.

    python benchmarks/throughput_side.py --tree PATH [--presets cpu] [--chunks 2]
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import sys
import time
from pathlib import Path


def _load(tree: Path):
    """The tree's train_throughput module, with the tree first on the path (and, for a
    revision before issue 42, whose benchmark built its world from the tests' fixture, that
    revision's tests/)."""
    old = not (tree / "m2h_jax" / "data.py").is_file() or "synthetic_banks" not in (
        tree / "m2h_jax" / "data.py").read_text()
    sys.path[:0] = [str(tree), *([str(tree / "tests")] if old else [])]
    spec = importlib.util.spec_from_file_location(
        "tree_train_throughput", tree / "benchmarks" / "train_throughput.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    import m2h_jax

    where = Path(m2h_jax.__file__).resolve()
    if where.parent != (tree / "m2h_jax").resolve():
        raise SystemExit(f"throughput_side: imported {where}, not the tree {tree}")
    return mod, str(where)


def _api():
    """(PRESETS, run_dir(cfg, preset, env) of Move2Hear, net_of(cfg)) at this revision (runs.py
    since the redesign; the learner an object since issue 42)."""
    try:
        from m2h_jax.runs import PRESETS, policy_run_dir
    except ImportError:  # before the redesign: train.py and nets.from_config
        from m2h_jax.nets import from_config
        from m2h_jax.train import PRESETS, policy_run_dir

        return PRESETS, policy_run_dir, lambda cfg: from_config(cfg.nets)
    try:
        from m2h_jax.rl.learners import MOVE2HEAR
    except ImportError:  # before issue 42: the learner a string, Move2Hear's by default
        return PRESETS, policy_run_dir, lambda cfg: cfg.nets
    return (PRESETS, lambda cfg, preset, env: policy_run_dir(cfg, preset, env, MOVE2HEAR),
            lambda cfg: cfg.nets)


def _config(preset: str, overrides: tuple[str, ...] = ()):
    """The preset's resolved config at this revision, with `--set` overrides (the tree's side)."""
    from m2h_jax.config import load_config

    presets, _, _ = _api()
    return load_config(None, list(overrides), base_overrides=presets[preset])


def flat_config(preset: str, overrides: tuple[str, ...] = ()) -> dict[str, str]:
    """`section.field -> repr(value)` of the resolved config: what a spec mismatch names."""
    import dataclasses

    def walk(d: dict, pre: str = ""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from walk(v, f"{pre}{k}.")
            else:
                yield f"{pre}{k}", repr(v)

    return dict(walk(dataclasses.asdict(_config(preset, overrides))))


def spec_hash(mod, preset: str, overrides: tuple[str, ...] = ()) -> str:
    import jax

    _, policy_run_dir, _ = _api()
    cfg = _config(preset, overrides)
    banks = mod.world(cfg.render.width)
    shapes = sorted((jax.tree_util.keystr(p), tuple(x.shape), str(x.dtype))
                    for p, x in jax.tree_util.tree_flatten_with_path(banks)[0])  # fmt: skip
    # The run folder's name hashes every section the chunk and the pretraining step read, with
    # fields added since at their legacy values left out, so an old revision can compare equal.
    text = json.dumps([policy_run_dir(cfg, preset, "near").name, shapes])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _timed_scan(step, state, n: int, reps: int = 3) -> float:
    """Seconds per step of `n` steps of `step(state, i) -> state` in one jitted scan."""
    import jax

    body = lambda c, i: (step(c, i), None)  # noqa: E731
    run = jax.jit(lambda s: jax.lax.scan(body, s, jax.numpy.arange(n))[0])
    compiled = run.lower(state).compile()
    jax.block_until_ready(compiled(state))
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(compiled(state))
        best = min(best, time.perf_counter() - t)
    return best / n


def pretrain_bench(mod, preset: str, n: int = 10, overrides: tuple[str, ...] = ()) -> dict:
    """The pretraining step (placements, mixing, STFT, f_B and f_M forward and backward, Adam)
    against f_B + f_M forward and backward alone on one fixed batch: same compiled nets, impl
    and batch, both inside a jitted scan of `n` steps."""
    import jax

    from m2h_jax.env.types import EnvParams
    from m2h_jax.rl import pretrain as pt

    _, _, net_of = _api()
    cfg = _config(preset, overrides)
    net, pc = net_of(cfg), cfg.pretrain
    banks = mod.world(cfg.render.width)
    env = EnvParams(task="passive", sound_split=0, num_sources=pc.num_sources,
                    min_source_separation=cfg.world.min_source_separation,
                    far_start_range=tuple(cfg.world.far_start_range))  # fmt: skip
    opt = pt.make_optimizer(pc.lr, pc.adam_eps)
    state = pt.init_separators(jax.random.PRNGKey(0), net, opt)
    key = jax.random.PRNGKey(1)

    def full(s, i):
        b = pt.pretrain_batch(jax.random.fold_in(key, i), env, banks, pc.batch_size,
                              pc.near_fraction)  # fmt: skip
        return pt.update(net, opt, s, b)[0]

    batch = jax.jit(lambda k: pt.pretrain_batch(k, env, banks, pc.batch_size, pc.near_fraction))(
        key
    )
    grad = jax.grad(pt.losses, argnums=1, has_aux=True)

    def nets_only(s, i):  # gradients folded into the state so nothing is dead code
        g, (_, _, stats, _) = grad(net, s.params, s.batch_stats, batch, True)
        p = jax.tree.map(lambda p, g: p - 1e-9 * g, s.params, g)
        return s.replace(params=p, batch_stats=stats)

    t_full = _timed_scan(full, state, n)
    t_nets = _timed_scan(nets_only, state, n)
    return {
        "pretrain_batch_size": pc.batch_size,
        "pretrain_samples_per_s": pc.batch_size / t_full,
        "pretrain_step_s": t_full,
        "pretrain_nets_fwd_bwd_s": t_nets,
        "pretrain_overhead": t_full / t_nets,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tree", required=True, type=Path, help="source tree to measure")
    p.add_argument("--presets", default="cpu", help="comma-separated presets")
    p.add_argument("--chunks", type=int, default=2, help="timed chunks per preset")
    p.add_argument("--no-pretrain", action="store_true", help="skip the pretraining timing")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for this side (the working tree's side only: an old "
                   "revision's bench takes none)")  # fmt: skip
    args = p.parse_args()
    sets = tuple(args.set)
    tree = args.tree.resolve()
    load0 = os.getloadavg()
    mod, where = _load(tree)
    peak = mod.matmul_peak()
    results = []
    for name in args.presets.split(","):
        extra = {"overrides": sets} if sets else {}  # an old bench has no such argument
        r = {"spec_hash": spec_hash(mod, name, sets), "config": flat_config(name, sets),
             **mod.bench(name, args.chunks, peak, **extra)}  # fmt: skip
        if not args.no_pretrain:
            r.update(pretrain_bench(mod, name, overrides=sets))
        results.append(r)
    print(json.dumps({"tree": str(tree), "m2h_jax_file": where, "load_before": load0,
                      "load_after": os.getloadavg(), "matmul_peak_gflops": peak / 1e9,
                      "results": results}))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
