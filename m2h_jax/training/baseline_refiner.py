"""`python -m m2h_jax.train --env near|far --learner stand|rotate|doa|random|proximity`: a
heuristic baseline's own f_R, trained on its own episodes with Move2Hear's refiner budget
(paper §4: every agent trains its own f_R online with its policy), in a run folder of its own
that `python -m m2h_jax.eval` reads.

Move2Hear's f_R (m2h_jax.rl.cyclic) gets, per cycle, U refiner updates on the examples of the
cycle's U rollouts of `num_envs` envs: U x rollout x num_envs env steps. A heuristic agent has
no policy to update, so a cycle here runs the agent's own whole episodes, on as many envs as
hold at least those env steps and at least as many f_R examples (`cycle_envs`; cpu preset:
exactly as many near-target, 4 % more far-target, where U x rollout is not a whole number of
100-step episodes), and then the same U refiner updates: the same optimizer with the same lr
decay over `ppo.updates`, the same batch and epochs, from the same initial f_R (the key
Move2Hear's run draws it with). `ppo.updates` refiner updates in all. The episodes of a cycle
run in one lock-step batch (near-target U x num_envs envs, U times Move2Hear's rollout batch:
more memory at once, the same work). The f_R in the loop is the one being trained (its
M''_{t-1} feeds the next step), as in Move2Hear's rollouts.

The driver is the policy runs' (training.driver): checkpoints every `ppo.ckpt_every` refiner
updates, resumable, val evaluation of the agent with its f_R every `ppo.eval_every`
(history.json), and final_eval.json with the env steps its f_R was trained on. One process:
it has no policy to shard.
"""

from __future__ import annotations

import time
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from m2h_jax import published
from m2h_jax.agents import episodes as ev
from m2h_jax.agents.episodes import run_episodes
from m2h_jax.agents.policies import Agent, Heuristic, heuristic
from m2h_jax.config import Config, ConfigError
from m2h_jax.data import load_env_banks
from m2h_jax.env.types import Banks
from m2h_jax.files import atomic_write_json
from m2h_jax.report.names import name
from m2h_jax.rl import learners
from m2h_jax.rl import refiner as fr
from m2h_jax.rl.cyclic import all_finite
from m2h_jax.rl.learners import LearnerSpec, Recipe
from m2h_jax.rl.pretrain import SeparatorState
from m2h_jax.runlog import Checkpoints, run_lock
from m2h_jax.runs import run_config
from m2h_jax.training import driver, loop
from m2h_jax.training.separators import bank_hashes, ensure_separators


@struct.dataclass
class BaselineRefinerState:
    """A heuristic baseline's f_R and the refiner updates done (a multiple of U)."""

    refiner: fr.RefinerState
    update: chex.Array  # [] int32


def cycle_envs(spec: LearnerSpec) -> int:
    """Envs of one cycle's episode batch: whole episodes holding at least Move2Hear's cycle,
    both its U x rollout x num_envs env steps and its U x (rollout + 1) x num_envs f_R
    examples (each rollout also stores its last observation; an episode stores T + 1)."""
    steps = spec.ppo.cycle * spec.rollout * spec.num_envs
    t = spec.env.max_steps
    return max(-(-steps // t), -(-spec.refiner_examples // (t + 1)))


def cycle_examples(spec: LearnerSpec) -> int:
    """f_R examples one cycle stores (>= Move2Hear's `spec.refiner_examples`)."""
    return cycle_envs(spec) * (spec.env.max_steps + 1)


def env_steps_per_cycle(spec: LearnerSpec) -> int:
    return cycle_envs(spec) * spec.env.max_steps


def refiner_env_steps(spec: LearnerSpec, updates: int) -> int:
    """Env steps the f_R of a run at `updates` refiner updates was trained on."""
    return updates // spec.ppo.cycle * env_steps_per_cycle(spec)


def init_state(key: chex.PRNGKey, spec: LearnerSpec) -> BaselineRefinerState:
    """The initial f_R of a Move2Hear run with the same key (cyclic.init_train_state draws it
    from the second of three splits), with the training optimizer's state."""
    _, k_ref, _ = jax.random.split(key, 3)
    r = fr.init_refiner(k_ref, spec.net, fr.refiner_optimizer(spec))
    return BaselineRefinerState(refiner=r, update=jnp.int32(0))


def make_chunk(spec: LearnerSpec, agent: Agent):
    """`chunk(state, key, seps, banks) -> (state, metrics)`: `ppo.chunk_cycles` cycles, each
    one batch of the agent's own episodes (`cycle_envs` envs, key fold_in(key, update)) and
    U refiner updates on all of their teacher-forced examples."""
    if not isinstance(agent, Heuristic):
        raise ValueError(f"not a heuristic agent: {agent!r}")
    ropt = fr.refiner_optimizer(spec)
    n_envs, u = cycle_envs(spec), spec.ppo.cycle

    def cycle(state: BaselineRefinerState, key, seps: SeparatorState, banks: Banks):
        k_ep, k_up = jax.random.split(jax.random.fold_in(key, state.update))
        out, data = run_episodes(k_ep, spec, agent, {}, state.refiner, seps, banks, n_envs)
        data = fr.flatten(data)

        def body(r, i):
            return fr.refiner_update(jax.random.fold_in(k_up, i), spec, r, ropt, data)

        r, m = jax.lax.scan(body, state.refiner, jnp.arange(u))
        m = jax.tree.map(jnp.mean, m)
        m.update(episode_si_sdr=jnp.mean(out["si_sdr"]), episode_L_R=jnp.mean(out["L_R"][-1]),
                 episode_si_sdr_passive=jnp.mean(out["si_sdr_passive"]))  # fmt: skip
        return BaselineRefinerState(refiner=r, update=state.update + u), m

    def chunk(state: BaselineRefinerState, key, seps: SeparatorState, banks: Banks):
        state, m = jax.lax.scan(lambda s, _: cycle(s, key, seps, banks), state, None,
                                length=spec.ppo.chunk_cycles)  # fmt: skip
        m = jax.tree.map(jnp.mean, m)
        m["all_finite"] = all_finite(state.refiner.params)
        return state, m

    return jax.jit(chunk)


def check_baseline(task: str, learner: Recipe) -> None:
    """`learner` must be a heuristic baseline of `task`'s tables (ConfigError otherwise)."""
    if learner.trains_policy or task not in learner.baseline_in:
        known = ", ".join(r.name for r in learners.LEARNERS.values()
                          if not r.trains_policy and task in r.baseline_in)  # fmt: skip
        raise ConfigError(f"--learner: {learner.name} has no {task}-target f_R run (heuristic "
                          f"baselines of --env {task}: {known})")


def baseline_spec(cfg: Config, task: str) -> LearnerSpec:
    """The spec a baseline's episodes and f_R updates run under: Move2Hear's of the task (its
    episode rules, env batch, cycle and refiner settings)."""
    return learners.spec_from_config(cfg, task, cfg.nets)


def _like(spec) -> BaselineRefinerState:
    return init_state(jax.random.PRNGKey(0), spec)


def baseline_weights(state: BaselineRefinerState) -> dict:
    """What a published baseline f_R run keeps: f_R's parameters and BatchNorm statistics
    and the refiner updates done; no Adam state."""
    return {"refiner": {"params": state.refiner.params,
                        "batch_stats": state.refiner.batch_stats}, "update": state.update}


def load_finished_baseline(cfg: Config, task: str, learner: Recipe, run_dir: Path):
    """The f_R (RefinerState) of a finished baseline run in `run_dir` (or of its
    publication, published/<name>, verified and compared with this config), or None."""
    ckpt = Path(run_dir) / "ckpt"
    like = _like(baseline_spec(cfg, task))
    if not ckpt.is_dir():
        pub = published.open_published(run_dir, run_config(cfg, task, learner))
        if pub is None:
            return None
        w = published.load_published_weights(pub, baseline_weights(like))
        if int(w["update"]) != cfg.ppo.updates:
            return None
        return like.refiner.replace(**w["refiner"])
    ck = Checkpoints(ckpt)
    try:
        if ck.latest_step() != cfg.ppo.updates:
            return None
        state, step = loop.restore_intact(ck, like)
        # A damaged last checkpoint falls back to an earlier one: that f_R is not finished.
        if step != cfg.ppo.updates or int(state.update) != cfg.ppo.updates:
            return None
        return state.refiner
    finally:
        ck.close()


def publish_baseline(cfg: Config, task: str, run_dir: Path) -> Path:
    """Publish the finished baseline f_R run `run_dir` (published/<name>/)."""
    ck = Checkpoints(Path(run_dir) / "ckpt")
    try:
        state, step = loop.restore_intact(ck, _like(baseline_spec(cfg, task)))
    finally:
        ck.close()
    if step != cfg.ppo.updates or not (Path(run_dir) / "final_eval.json").is_file():
        raise ConfigError(f"{run_dir}: not a finished run (update {step} of "
                          f"ppo.updates={cfg.ppo.updates}); only finished runs are published")
    dest = published.publish(run_dir, "baseline_refiner", baseline_weights(state))
    print(f"published {run_dir} -> {dest}")
    return dest


def _parts(cfg: Config, spec: LearnerSpec, agent: Agent, seps, train_banks,
           val_banks) -> driver.Parts:  # fmt: skip
    """The baseline f_R run's parts of the driver: its chunk, and its validation (the agent
    with its f_R on val scenes, heard and unheard on the same episodes)."""
    pc, pe = cfg.ppo, cfg.policy_eval
    chunk = make_chunk(spec, agent)
    run_key = jax.random.fold_in(jax.random.PRNGKey(pc.seed), 1)
    n_eval = min(spec.num_envs, pe.episodes)
    evaluate = ev.make_evaluator(spec.with_env(sound_split=0), agent, n_eval)
    n_batches = max(1, pe.episodes // n_eval)
    eval_key = jax.random.PRNGKey(pe.seed)
    label = name(agent.id)
    t0 = time.perf_counter()

    def metrics(st) -> dict:
        m = ev.evaluate_sounds(evaluate, eval_key, n_batches, {}, st.refiner, seps, val_banks,
                               "val")  # fmt: skip
        return {s: {k: float(v) for k, v in m[s].items() if np.ndim(v) == 0} for s in m}

    return driver.Parts(
        label=f"{agent.id}'s f_R", state=init_state(jax.random.fold_in(
            jax.random.PRNGKey(pc.seed), 0), spec),
        chunk=lambda s: chunk(s, run_key, seps, train_banks), step_of=lambda s: int(s.update),
        total=pc.updates, eval_every=pc.eval_every, ckpt_every=pc.ckpt_every,
        desc=f"train {agent.id} f_R", loop_label=f"{label}'s f_R",
        postfix=lambda m, rate: dict(L_R=f"{m['episode_L_R']:.3f}",
                                     sdr=f"{m['episode_si_sdr']:.2f}", sps=f"{rate:.0f}"),
        evaluate=metrics,
        line=lambda u, rec: (f"update {u}: {label} {ev.val_line(rec)}, L_R "
                             f"{rec['heard']['L_R']:.3f} (heard)"),
        extra=lambda u: dict(refiner_env_steps=refiner_env_steps(spec, u),
                             wall_s=time.perf_counter() - t0),
        x_of=lambda u: refiner_env_steps(spec, u), first_validation=True,
    )  # fmt: skip


def train_baseline_refiner(cfg: Config, preset: str, task: str, learner: Recipe, run_dir: Path,
                           resume: bool, progress: bool = True, max_chunks: int | None = None,
                           allow_changes: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """Train (or resume) the own f_R of `learner`'s heuristic agent for `task`; returns
    final_eval.json's content (with "table" a one-line summary), written once all
    `ppo.updates` refiner updates are done."""
    check_baseline(task, learner)
    run_dir = Path(run_dir)
    spec = baseline_spec(cfg, task)
    agent = heuristic(learner.name, spec.net)
    seps = ensure_separators(cfg, preset, progress)
    train_banks = jax.device_put(load_env_banks(cfg, "train", progress))
    val_banks = jax.device_put(load_env_banks(cfg, "val", progress))
    with run_lock(run_dir):
        done = driver.drive(
            "update", lambda: _parts(cfg, spec, agent, seps, train_banks, val_banks), run_dir,
            resume, run_config(cfg, task, learner), bank_hashes(cfg), allow_changes, progress,
            max_chunks,
        )  # fmt: skip
    return _final(cfg, spec, agent, done, run_dir)


def _final(cfg: Config, spec: LearnerSpec, agent: Agent, done: driver.Outcome,
           run_dir: Path) -> dict:  # fmt: skip
    """final_eval.json's content (written once every refiner update is done)."""
    update, history, updates = int(done.state.update), done.history, cfg.ppo.updates
    steps = refiner_env_steps(spec, update)
    out = {"task": spec.env.task, "learner": agent.id, "update": update, "history": history,
           "env_steps": 0, "refiner_env_steps": steps}  # fmt: skip
    if update < updates:
        out["table"] = f"stopped at update {update} of {updates}"
        return out
    line = ev.val_line(history[-1]) if history else "no val record"
    out["table"] = (f"{name(agent.id)} ({spec.env.task}): its own f_R after {update} refiner "
                    f"updates on {steps} env steps of its own episodes; final {line} "
                    "(see m2h_jax.eval)")  # fmt: skip
    atomic_write_json(run_dir / "final_eval.json", out)
    return out
