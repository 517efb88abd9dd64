"""Policy training: the driver (training.driver) around m2h_jax.rl.cyclic's jitted chunk, for
pi_Q / pi_N with their f_R, a learned baseline with its own f_R, or a learner of the user's
own (an rl.learners.Recipe), and the finished runs it leaves (restored for evaluation,
published).

Per chunk (m2h_jax.training.loop): TensorBoard scalars, a non-finite check (stop with a
message; the last good checkpoint stays), val evaluation every `ppo.eval_every` updates
(history.json), checkpoints every `ppo.ckpt_every` updates. Every val figure comes twice, on
the same episodes: heard (train clips) and unheard (val clips), on val scenes
(env.types.sound_split). What a finished run ends with (the final table, curve.png,
final_eval.json, pi_Q for a far run) is training.orchestrate's.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from m2h_jax import distributed, published
from m2h_jax.agents import episodes as ev
from m2h_jax.agents.policies import Policy
from m2h_jax.config import Config, ConfigError, key_name
from m2h_jax.data import load_env_banks
from m2h_jax.rl import cyclic, learners, sharding
from m2h_jax.rl.learners import MOVE2HEAR, Recipe
from m2h_jax.runlog import Checkpoints
from m2h_jax.runs import run_config
from m2h_jax.training import driver, loop, warm_start
from m2h_jax.training.separators import bank_hashes, load_separators
from m2h_jax.world.navgraph import count_far_episodes


def check_start_range(spec, banks) -> None:
    """Refuse a far-target start range (nav.start_range) under which some train scene
    hosts no episode: rejection sampling would fall back to rule-breaking episodes there."""
    env = spec.env
    geo, mask = np.asarray(banks.scenes.geodesic), np.asarray(banks.scenes.node_mask)
    empty = [i for i in range(geo.shape[0])
             if count_far_episodes(geo[i][np.ix_(mask[i], mask[i])], env.min_source_separation,
                                   *env.far_start_range) == 0]  # fmt: skip
    if empty:
        lo, hi = env.far_start_range
        raise ConfigError(
            f"{key_name('nav.start_range')}: [{lo:g}, {hi:g}] m leaves train scenes {empty} "
            f"with no far-target episode (sources >= {env.min_source_separation:g} m apart, "
            f"the start within the range of both); widen it"
        )


def _validation(cfg: Config, spec, recipe: Recipe, seps, val_banks):
    """`evaluate(state) -> {sounds: metrics}`: the policy alone with its f_R on val scenes,
    heard and unheard on the same `policy_eval.episodes` episodes."""
    agent = Policy(spec.net, recipe, spec.env.task, cfg.policy_eval.deterministic)
    val_spec = spec.with_env(sound_split=0)  # unheard: clips swapped in (ev.evaluate_sounds)
    n_eval = min(spec.num_envs, cfg.policy_eval.episodes)
    evaluate = ev.make_evaluator(val_spec, agent, n_eval)
    n_batches = max(1, cfg.policy_eval.episodes // n_eval)
    key = jax.random.PRNGKey(cfg.policy_eval.seed)

    def metrics(st) -> dict:
        m = ev.evaluate_sounds(evaluate, key, n_batches, {"pi": st.policy.params}, st.refiner,
                               seps, val_banks, "val")  # fmt: skip
        return {s: {k: float(v) for k, v in m[s].items() if np.ndim(v) == 0} for s in m}

    return metrics


def _postfix(m: dict, rate: float) -> dict:
    aux = {"aux": f"{m['aux_loss']:.3f}"} if "aux_loss" in m else {}
    return dict(ret=f"{m['episode_return']:.2f}", L_R=f"{m['episode_L_R']:.3f}",
                sdr=f"{m['episode_si_sdr']:.2f}", sps=f"{rate:.0f}", **aux)  # fmt: skip


def _line(steps_per_update: int):
    def line(update: int, rec: dict) -> str:
        h = rec["heard"]
        return (f"update {update} ({update * steps_per_update} steps): {ev.val_line(rec)}, "
                f"L_R {h['L_R']:.3f}, return {h['return']:.3f} (heard)")

    return line


def train_policy(
    cfg: Config,
    task: str,
    run_dir: Path,
    resume: bool,
    seps,
    train_banks,
    val_banks,
    progress: bool = True,
    devices: int | None = None,
    max_chunks: int | None = None,
    learner: Recipe = MOVE2HEAR,
    allow_changes: tuple[str, ...] = (),
):
    """Train `learner`'s policy of `task` with its f_R (Move2Hear: pi_Q near, pi_N far; a
    learned baseline; or a Recipe of the user's own); returns (state, spec, history).

    The run directory records its config (a resume under another one is refused unless
    `allow_changes` names the keys) and each session's versions and banks (runs.record_run).
    `max_chunks` stops early (tests: a run "killed" after a checkpoint).

    Several processes (m2h_jax.distributed): every process calls this with the same
    arguments; the env batch is sharded over all their devices, process 0 alone reads and
    writes `run_dir` (what it restores is broadcast), and the returned state is global
    (its carry sharded: `sharding.to_host` gathers it)."""
    pc = cfg.ppo
    spec = learners.spec_from_config(cfg, task, cfg.nets, learner)
    # Validation, the final table and the evaluation use `spec` (the world's start range).
    train_spec = learners.training_spec(cfg, spec)
    if train_spec is not spec:
        check_start_range(train_spec, train_banks)
    mesh = sharding.make_mesh(devices)
    driver.check_divisible("ppo.num_envs", spec.num_envs, mesh.size)
    steps_per_update = spec.rollout * spec.num_envs
    label = spec.learner.label

    def build() -> driver.Parts:
        base = jax.random.PRNGKey(pc.seed)
        s, tb, vb = (sharding.replicate(x, mesh) for x in (seps, train_banks, val_banks))
        init, chunk = cyclic.make_train(train_spec, sharding.make_constrain(mesh))
        run_key = jax.random.fold_in(base, 1)
        source = warm_start.source(cfg.nav, task, learner)
        t0 = time.perf_counter()
        return driver.Parts(
            label=f"{task} policy", state=init(jax.random.fold_in(base, 0), s, tb),
            chunk=lambda st: chunk(st, run_key, s, tb), step_of=lambda st: int(st.update),
            total=pc.updates, eval_every=pc.eval_every, ckpt_every=pc.ckpt_every,
            desc=f"train {label}", loop_label=f"{label} training", postfix=_postfix,
            evaluate=_validation(cfg, spec, learner, s, vb), line=_line(steps_per_update),
            extra=lambda u: dict(env_steps=u * steps_per_update,
                                 wall_s=time.perf_counter() - t0),
            x_of=lambda u: u * steps_per_update,
            warm_start=None if source is None else lambda st: warm_start.warm_start(st, source),
            place=lambda st: sharding.place_train_state(st, mesh), first_validation=True,
        )  # fmt: skip

    out = driver.drive("update", build, run_dir, resume, run_config(cfg, task, learner),
                       bank_hashes(cfg), allow_changes, progress, max_chunks)  # fmt: skip
    return out.state, spec, out.history


def load_finished(cfg: Config, task: str, run_dir: Path, seps, train_banks,
                  learner: Recipe = MOVE2HEAR):  # fmt: skip
    """(final state, spec) of a finished policy run, or None (read by process 0 of a
    multi-process run and broadcast). Where `run_dir` holds no finished run, its publication
    (published/<name>, verified and compared with this config) stands in; its Adam states
    are fresh (a published run is for evaluation and warm starts, not for --resume)."""
    has_ckpt = (Path(run_dir) / "ckpt").is_dir()  # (a lookup creates no folder)
    ck = Checkpoints(run_dir / "ckpt") if distributed.is_primary() and has_ckpt else None
    try:
        local = distributed.on_primary_flag(
            lambda: ck is not None and ck.latest_step() == cfg.ppo.updates)
        pub = None if local else published.open_published(run_dir,
                                                          run_config(cfg, task, learner))
        if not local and pub is None:
            return None
        spec = learners.spec_from_config(cfg, task, cfg.nets, learner)

        def like():
            return cyclic.init_train_state(jax.random.PRNGKey(0), spec, seps, train_banks)

        def read():
            if pub is not None:
                fresh = like()
                state = warm_start.with_weights(fresh, published.load_published_weights(
                    pub, warm_start.policy_weights(fresh)))  # fmt: skip
                return np.bool_(int(state.update) == cfg.ppo.updates), state
            state, step = loop.restore_intact(ck, like())
            return np.bool_(step == cfg.ppo.updates), state

        done, state = distributed.on_primary(read, like=lambda: (np.bool_(False), like()))
        if pub is not None and done:
            print(f"{task}-target {learner.name} policy: update {int(state.update)} from {pub}")
        return (state, spec) if done else None
    finally:
        if ck is not None:
            ck.close()


def publish_policy(cfg: Config, preset: str, task: str, run_dir: Path,
                   learner: Recipe = MOVE2HEAR) -> Path:  # fmt: skip
    """Publish the finished policy run `run_dir` (published/<name>/): its final weights and
    record (m2h_jax.published)."""
    seps = load_separators(cfg, preset)
    train_banks = jax.device_put(load_env_banks(cfg, "train", False))
    ck = Checkpoints(run_dir / "ckpt")
    try:
        spec = learners.spec_from_config(cfg, task, cfg.nets, learner)
        state, step = loop.restore_intact(
            ck, cyclic.init_train_state(jax.random.PRNGKey(0), spec, seps, train_banks))
    finally:
        ck.close()
    if step != cfg.ppo.updates or not (run_dir / "final_eval.json").is_file():
        raise ConfigError(f"{run_dir}: not a finished run (update {step} of "
                          f"ppo.updates={cfg.ppo.updates}); only finished runs are published")
    dest = published.publish(run_dir, "policy", warm_start.policy_weights(state))
    print(f"published {run_dir} -> {dest}")
    return dest
