"""The golden digest: a fixed-seed run of every piece of math that the upper floors drive, on
the complete config `tests/golden/config.yaml`, summarised leaf by leaf so that a refactor can
prove it changed no number (tests/test_golden.py).

    python tests/golden_digest.py --write     # record tests/golden/digest.json (once per ISA)
    python tests/golden_digest.py             # recompute and compare, as the test does

What it covers: a tiny world baked from the config (two scenes, real image-source acoustics
of order 2, a synthetic clip bank), the first env steps (observations, rewards), a few passive
pretraining steps, one policy chunk for every learner kind (pi_Q, pi_N with and without the
auxiliary head, Novelty, AV Navigator, w/o vision), one baseline f_R adaptation, one
evaluation batch (the far composite), and the run-directory names and config / bank hashes of
the README's commands and of eval/reproduce.py's steps.

Each array is recorded by shape, dtype, a sha256 of its bytes and float64 summaries (sum, sum
of squares, four fixed random projections). Comparison is exact when the bytes agree; a float
leaf whose bytes differ passes when every summary agrees to RTOL relative to the leaf's own
scale (float summation order may legitimately change under a refactor); integer and bool
leaves must be exact.

Only the `# --- adapter` section below calls the project's API: a refactor that moves a
function updates the adapter, never the recorded digest.
"""

from __future__ import annotations

import hashlib
import json
import re
import shlex
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from isa import for_this_cpu

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CONFIG = HERE / "golden" / "config.yaml"
DIGEST = HERE / "golden" / "digest.json"
# The bake's last bits depend on the CPU's vector ISA, not only on the code: on a CPU with
# AVX-512 numpy dispatches its X86_V4 kernels (the acoustic path directions change in the last
# bit: measured, they match again with NPY_DISABLE_CPU_FEATURES=X86_V4) and the baked views
# differ too (likely Embree's own AVX-512 kernels; not confirmed), and everything downstream
# follows. So the math is recorded once per ISA: digest.json (AVX2, where it was
# recorded at f81d6f4) and digest_avx512.json (recorded from the same code on an AVX-512 Intel
# Xeon, after the AVX2 digest had passed there). The names section is plain data, the same in
# both, and is compared from digest.json.
DIGEST_AVX512 = HERE / "golden" / "digest_avx512.json"
RTOL = 1e-5  # per float leaf, relative to its RMS (sum) or norm (projections)
N_PROJ = 4
VERBOSE = __name__ == "__main__"

# --------------------------------------------------------------------------------------------
# adapter: the only place that names the project's functions
# --------------------------------------------------------------------------------------------

from m2h_jax.acoustics.bake import (  # noqa: E402
    acoustics_hash,
    assemble_acoustic_bank,
    bake_scene_acoustics,
)
from m2h_jax.agents import episodes as ev  # noqa: E402
from m2h_jax.agents.policies import Composite, heuristic  # noqa: E402
from m2h_jax.banks import SoundBank  # noqa: E402
from m2h_jax.config import ALIASES, config_hash, load_config  # noqa: E402
from m2h_jax.env import core  # noqa: E402
from m2h_jax.env.types import EnvParams, make_banks  # noqa: E402
from m2h_jax.experiments import reproduce  # noqa: E402
from m2h_jax.rl import cyclic, learners  # noqa: E402
from m2h_jax.rl import pretrain as pt  # noqa: E402
from m2h_jax.runs import policy_run_dir, separator_run_dir  # noqa: E402
from m2h_jax.sounds.build import bank_hash  # noqa: E402
from m2h_jax.train import build_parser, resolve  # noqa: E402
from m2h_jax.world.scene import assemble_bank, bake_scene, world_hash  # noqa: E402

# (name, task, learner, extra --set overrides): one policy chunk each.
LEARNERS = (
    ("pi_Q", "near", "move2hear", ()),
    ("pi_N", "far", "move2hear", ()),
    ("pi_N_aux", "far", "move2hear", ("ppo.nav_aux_coef=1.0",)),
    ("novelty", "near", "novelty", ()),
    ("avnav", "far", "avnav", ()),
    ("novision", "near", "novision", ()),
)


def golden_config(overrides=()):
    return load_config(CONFIG, list(overrides))


def golden_banks(cfg):
    """Two tiny scenes baked from the config, their real acoustics, 108 synthetic clips."""
    baked = [bake_scene(cfg, "train", i) for i in range(2)]
    scenes = assemble_bank(baked)
    acoustic = [bake_scene_acoustics(b.floorplan, b.graph.node_xy.astype(np.float64), cfg.acoustics,
                                     seed=tuple(int(x) for x in np.atleast_1d(b.seed)))[0]
                for b in baked]  # fmt: skip
    rng = np.random.default_rng(0)
    n = 12 * 3 * 3
    label = np.repeat(np.arange(12), 9).astype(np.int32)
    split = np.tile(np.repeat(np.arange(3), 3), 12).astype(np.int32)
    t = np.arange(16000) / 16000
    clips = np.sin(2 * np.pi * rng.uniform(100, 2000, (n, 1)) * t)
    clips = clips + 0.3 * rng.standard_normal((n, 16000))
    clips = (clips * np.sqrt(1.2 / np.mean(clips**2, 1, keepdims=True))).astype(np.float32)
    sounds = SoundBank(clips=clips, label=label, split=split,
                       recording=np.arange(n, dtype=np.int32))  # fmt: skip
    bank = make_banks(scenes, assemble_acoustic_bank(acoustic, cfg.acoustics), sounds)
    return jax.device_put(bank)


def env_steps(cfg, banks) -> dict:
    """Reset and four steps of one near and one far env with fixed actions."""
    out = {}
    for task, steps in (("near", cfg.ppo.near_steps), ("far", cfg.ppo.far_steps)):
        params = EnvParams(task=task, max_steps=steps, reward="nav" if task == "far" else "none",
                           num_sources=cfg.ppo.num_sources,
                           min_source_separation=cfg.world.min_source_separation,
                           far_start_range=tuple(cfg.world.far_start_range))  # fmt: skip
        key = jax.random.PRNGKey(7)
        obs, state = jax.jit(core.reset, static_argnums=1)(key, params, banks)
        rec = {"reset/obs": obs, "reset/state": state}
        step = jax.jit(core.step, static_argnums=3)
        for i, a in enumerate((0, 1, 0, 2)):
            obs, state, r, done, _ = step(jax.random.fold_in(key, i), state, jnp.int32(a), params,
                                          banks)  # fmt: skip
            rec[f"step{i}"] = {"obs": obs, "reward": r, "done": done, "state": state}
        out[task] = rec
    return out


def pretraining(cfg, banks):
    pc = cfg.pretrain
    net = cfg.nets
    rules = dict(num_sources=pc.num_sources, min_source_separation=cfg.world.min_source_separation,
                 far_start_range=tuple(cfg.world.far_start_range))  # fmt: skip
    env = EnvParams(task="passive", sound_split=0, **rules)
    opt = pt.make_optimizer(pc.lr, pc.adam_eps)
    base = jax.random.PRNGKey(pc.seed)
    state = pt.init_separators(jax.random.fold_in(base, 1), net, opt)
    chunk = pt.make_pretrain_chunk(net, opt, env, pc.batch_size, 2, pc.near_fraction,
                                   detach=pc.detach_binaural)
    metrics = []
    for _ in range(2):
        state, m = chunk(state, jax.random.fold_in(base, 2), banks)
        metrics.append(m)
    evaluate = pt.make_evaluator(net, env.replace(sound_split=1), pc.batch_size)
    val = evaluate(state, jax.random.fold_in(base, 1000), banks)
    seps = pt.SeparatorState(params=state.params, batch_stats=state.batch_stats, opt_state=None,
                             step=state.step)  # fmt: skip
    return {"state": state, "metrics": metrics, "val": val}, seps


def policy_chunk(cfg, task, learner, seps, banks):
    net = cfg.nets
    spec = learners.spec_from_config(cfg, task, net, learners.LEARNERS[learner])
    base = jax.random.PRNGKey(cfg.ppo.seed)
    init_fn, chunk = cyclic.make_train(spec)
    state = init_fn(jax.random.fold_in(base, 0), seps, banks)
    init = {"policy": state.policy.params, "refiner": state.refiner.params}
    state, m = chunk(state, jax.random.fold_in(base, 1), seps, banks)
    return {"init": init, "state": state, "metrics": m}, (spec, state)


def baseline_adaptation(cfg, spec, refiner, seps, banks):
    adapt = ev.make_refiner_adapter(spec, heuristic("random", spec.net))
    r = ev.fresh_refiner_opt(spec, refiner)
    r, m = adapt(jax.random.PRNGKey(cfg.policy_eval.seed + 10_001), {}, r, seps, banks)
    return {"refiner": r, "metrics": m}


def evaluation(cfg, far_spec, far_state, near_state, seps, banks):
    pe = cfg.policy_eval
    agent = Composite(far_spec.net, learners.MOVE2HEAR, pe.switch_step, pe.deterministic)
    params = {"pi_N": far_state.policy.params, "pi_Q": near_state.policy.params}
    val_spec = far_spec.with_env(sound_split=1)
    out, data = jax.jit(
        lambda k: ev.run_episodes(k, val_spec, agent, params, far_state.refiner, seps, banks,
                                  far_spec.num_envs)
    )(jax.random.PRNGKey(pe.seed + 1))  # fmt: skip
    return {"episodes": out, "refiner_data": data}


def readme_train_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    lines = re.findall(r"^python -m m2h_jax\.train( [^#\n]*)", text, re.M)
    quoted = re.findall(r"`python -m m2h_jax\.train( [^`]*)`", text)
    return sorted({c.strip() for c in lines + quoted})


def recorded_spelling(cmd: str) -> str:
    """`cmd` with the nav section's keys spelled as the digest recorded them: `ppo.nav_<name>`,
    the alias that still names the same key (config.ALIASES), so a command that now writes
    `nav.<name>` is compared with its own record."""
    for old, new in ALIASES.items():
        cmd = re.sub(rf"(?<![\w.]){re.escape(new)}=", f"{old}=", cmd)
    return cmd


def names_and_hashes() -> dict:
    """Run directories and bank hashes of the README's train commands and reproduce's steps."""
    out: dict = {}
    commands = [("readme", c) for c in readme_train_commands()]
    commands += [(f"reproduce:{s.name}", shlex.join(s.args)) for s in reproduce.steps("round11")
                 if s.module == "m2h_jax.train"]  # fmt: skip
    for origin, cmd in commands:
        args = build_parser().parse_args(shlex.split(cmd))
        stage, cfg = resolve(args)
        rec = {
            "stage": stage,
            "separators": str(separator_run_dir(cfg, args.preset)),
            "world": world_hash(cfg),
            "acoustics": acoustics_hash(cfg),
            "sounds": bank_hash(cfg.sounds),
            "config": config_hash(cfg),
        }
        if stage != "pretrain":
            rec["run_dir"] = str(policy_run_dir(cfg, args.preset, args.env,
                                                learners.LEARNERS[args.learner]))
        out[f"{origin}: {recorded_spelling(cmd)}"] = rec
    out["reproduce:done"] = {s.name: s.done for s in reproduce.steps("round11")}
    return out


def _timed(label, fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    if VERBOSE:
        print(f"  {label}: {time.perf_counter() - t0:.1f} s", flush=True)
    return out


def compute() -> dict:
    cfg = golden_config()
    banks = _timed("banks", golden_banks, cfg)
    run: dict = {"banks": banks, "env": _timed("env", env_steps, cfg, banks)}
    run["pretrain"], seps = _timed("pretrain", pretraining, cfg, banks)
    states = {}
    for name, task, learner, extra in LEARNERS:
        run[f"chunk/{name}"], states[name] = _timed(name, policy_chunk, golden_config(extra),
                                                    task, learner, seps, banks)  # fmt: skip
    spec_q, state_q = states["pi_Q"]
    spec_n, state_n = states["pi_N"]
    run["adapt/random"] = _timed("adapt", baseline_adaptation, cfg, spec_q, state_q.refiner,
                                 seps, banks)
    run["eval/composite"] = _timed("eval", evaluation, cfg, spec_n, state_n, state_q, seps, banks)
    digest = _timed("summarise", summarise, run)
    digest["names"] = _timed("names", names_and_hashes)
    return digest


# --------------------------------------------------------------------------------------------
# summaries and comparison (no project code below)
# --------------------------------------------------------------------------------------------


def _leaf_summary(x) -> dict:
    a = np.asarray(x)
    sha = hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:32]
    rec = {"shape": list(a.shape), "dtype": str(a.dtype), "sha256": sha}
    if a.dtype.kind in "fc":
        f = a.astype(np.complex128 if a.dtype.kind == "c" else np.float64).ravel()
        f = np.abs(f) if a.dtype.kind == "c" else f
        rec["sum"] = float(np.sum(f))
        rec["sumsq"] = float(np.sum(f * f))
        rng = np.random.default_rng(12345)
        rec["proj"] = [float(rng.standard_normal(f.size) @ f) for _ in range(N_PROJ)]
    return rec


def summarise(tree) -> dict:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): _leaf_summary(x) for path, x in flat}


def compare(got: dict, want: dict) -> tuple[list[str], int, int]:
    """(problems, leaves bit-identical, leaves within RTOL only)."""
    problems, exact, close = [], 0, 0
    for key in sorted(set(got) | set(want)):
        if key not in got or key not in want:
            problems.append(f"{key}: {'missing' if key not in got else 'unexpected'}")
            continue
        g, w = got[key], want[key]
        if "sha256" not in w:  # the names section: plain data, exact
            if g != w:
                problems.append(f"{key}: {g!r} != {w!r}")
            continue
        if (g["shape"], g["dtype"]) != (w["shape"], w["dtype"]):
            problems.append(f"{key}: {g['shape']} {g['dtype']} != {w['shape']} {w['dtype']}")
        elif g["sha256"] == w["sha256"]:
            exact += 1
        elif "sum" not in w:
            problems.append(f"{key}: integer/bool leaf differs")
        else:
            n = max(int(np.prod(w["shape"])), 1)
            norm = np.sqrt(max(w["sumsq"], 1e-30))
            ok = abs(g["sumsq"] - w["sumsq"]) <= 2 * RTOL * w["sumsq"] + 1e-12
            ok &= abs(g["sum"] - w["sum"]) <= RTOL * norm * np.sqrt(n) + 1e-12
            ok &= all(abs(a - b) <= RTOL * norm * 10 + 1e-12
                      for a, b in zip(g["proj"], w["proj"], strict=True))  # fmt: skip
            if ok:
                close += 1
            else:
                problems.append(f"{key}: sum {g['sum']!r} vs {w['sum']!r}, sumsq "
                                f"{g['sumsq']!r} vs {w['sumsq']!r}")  # fmt: skip
    return problems, exact, close


def flatten_names(digest: dict) -> dict:
    out = {k: v for k, v in digest.items() if k != "names"}
    for k, v in digest.get("names", {}).items():
        out[f"names/{k}"] = v
    return out


def math_digest_path() -> Path:
    """The recorded digest whose math this CPU can reproduce bit for bit (see DIGEST_AVX512)."""
    return for_this_cpu(DIGEST, DIGEST_AVX512)


def main(argv: list[str]) -> int:
    got = compute()
    path = math_digest_path()
    if "--write" in argv:
        path.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        print(f"wrote {path} ({len(got)} entries)")
        return 0
    print(f"comparing with {path.name}")
    want = json.loads(path.read_text())
    problems, exact, close = compare(flatten_names(got), flatten_names(want))
    print(f"{exact} leaves bit-identical, {close} within rtol {RTOL}, {len(problems)} differ")
    for p in problems[:50]:
        print("  " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
