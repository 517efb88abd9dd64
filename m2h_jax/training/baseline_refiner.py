"""`python -m m2h_jax.train --env near|far --learner stand|rotate|doa|random|proximity`: a
heuristic baseline's own f_R, trained on its own episodes with Move2Hear's refiner budget
(m2h_jax.agents.baseline_refiner), in a run folder of its own that `python -m m2h_jax.eval` reads.

The driver is the policy runs' (m2h_jax.training.loop): checkpoints every `ppo.ckpt_every`
refiner updates, resumable, val evaluation of the agent with its f_R every `ppo.eval_every`
(history.json), and final_eval.json with the env steps its f_R was trained on. One process:
it has no policy to shard, and it runs the separators on every env step and the refiner
updates as Move2Hear's run does, without the PPO updates.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from m2h_jax import published
from m2h_jax.agents import baseline_refiner as br
from m2h_jax.agents import episodes as ev
from m2h_jax.agents.policies import Agent, describe
from m2h_jax.config import Config, ConfigError
from m2h_jax.config.training import HEURISTIC_BASELINES
from m2h_jax.data import load_env_banks
from m2h_jax.env.types import SOUNDS
from m2h_jax.rl import learners
from m2h_jax.runlog import Checkpoints, atomic_write_json, run_lock
from m2h_jax.runs import run_config
from m2h_jax.training import loop
from m2h_jax.training.separators import bank_hashes, ensure_separators


def check_baseline(task: str, kind: str) -> None:
    if kind not in HEURISTIC_BASELINES[task]:
        known = ", ".join(HEURISTIC_BASELINES[task])
        raise ConfigError(f"--learner: {kind} has no {task}-target f_R run (heuristic "
                          f"baselines of --env {task}: {known})")


def baseline_spec(cfg: Config, task: str) -> learners.LearnerSpec:
    """The spec a baseline's episodes and f_R updates run under: Move2Hear's of the task (its
    episode rules, env batch, cycle and refiner settings)."""
    return learners.spec_from_config(cfg, task, cfg.nets)


def _like(spec) -> br.BaselineRefinerState:
    return br.init_state(jax.random.PRNGKey(0), spec)


def baseline_weights(state: br.BaselineRefinerState) -> dict:
    """What a published baseline f_R run keeps: f_R's parameters and BatchNorm statistics
    and the refiner updates done; no Adam state."""
    return {"refiner": {"params": state.refiner.params,
                        "batch_stats": state.refiner.batch_stats}, "update": state.update}


def load_finished_baseline(cfg: Config, task: str, kind: str, run_dir: Path):
    """The f_R (RefinerState) of a finished baseline run in `run_dir` (or of its
    publication, published/<name>, verified and compared with this config), or None."""
    ckpt = Path(run_dir) / "ckpt"
    like = _like(baseline_spec(cfg, task))
    if not ckpt.is_dir():
        pub = published.open_published(run_dir, run_config(cfg, task, kind))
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


def publish_baseline(cfg: Config, task: str, kind: str, run_dir: Path) -> Path:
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


def train_baseline_refiner(cfg: Config, preset: str, task: str, kind: str, run_dir: Path,
                           resume: bool, progress: bool = True, max_chunks: int | None = None,
                           allow_changes: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """Train (or resume) `kind`'s own f_R for `task`; returns final_eval.json's content (with
    "table" a one-line summary), written once all `ppo.updates` refiner updates are done."""
    check_baseline(task, kind)
    run_dir = Path(run_dir)
    pc = cfg.ppo
    spec = baseline_spec(cfg, task)
    agent = Agent(kind, spec.net)
    seps = ensure_separators(cfg, preset, progress)
    train_banks = jax.device_put(load_env_banks(cfg, "train", progress))
    val_banks = jax.device_put(load_env_banks(cfg, "val", progress))
    with run_lock(run_dir):
        ckpts = Checkpoints(run_dir / "ckpt")
        try:
            resuming = loop.open_run(ckpts, run_dir, resume, "update",
                                     run_config(cfg, task, kind), bank_hashes(cfg),
                                     allow_changes)  # fmt: skip
            base = jax.random.PRNGKey(pc.seed)
            state = br.init_state(jax.random.fold_in(base, 0), spec)
            hist_path = run_dir / "history.json"
            history: list[dict] = []
            if resuming:
                state, _ = loop.restore_intact(ckpts, state, set_aside=True)
                if hist_path.is_file():
                    history = [h for h in json.loads(hist_path.read_text())
                               if h["update"] <= int(state.update)]  # fmt: skip
                print(f"resumed {kind}'s f_R from update {int(state.update)} in {ckpts.folder}")
            out = _train(cfg, spec, agent, state, history, hist_path, ckpts, run_dir, seps,
                         train_banks, val_banks, progress, max_chunks)  # fmt: skip
        finally:
            ckpts.close()
    return out


def _train(cfg, spec, agent, state, history, hist_path, ckpts, run_dir, seps, train_banks,
           val_banks, progress, max_chunks) -> dict:  # fmt: skip
    pc, pe = cfg.ppo, cfg.policy_eval
    chunk = br.make_chunk(spec, agent)
    run_key = jax.random.fold_in(jax.random.PRNGKey(pc.seed), 1)
    n_eval = min(spec.num_envs, pe.episodes)
    evaluate = ev.make_evaluator(spec.with_env(sound_split=0), agent, n_eval)
    n_batches = max(1, pe.episodes // n_eval)
    eval_key = jax.random.PRNGKey(pe.seed)
    writer = loop.scalar_log(run_dir / "tb")
    name = describe(agent.kind)
    t0 = time.perf_counter()

    def validate(update: int, st, write) -> None:
        m = ev.evaluate_sounds(evaluate, eval_key, n_batches, {}, st.refiner, seps, val_banks,
                               "val")  # fmt: skip
        rec: dict = {s: {k: float(v) for k, v in m[s].items() if np.ndim(v) == 0} for s in m}
        rec.update(update=update, refiner_env_steps=br.refiner_env_steps(spec, update),
                   wall_s=time.perf_counter() - t0)  # fmt: skip
        for s in SOUNDS:  # on the x axis of the train/ scalars (loop.run)
            for k, v in rec[s].items():
                writer.add_scalar(f"val_{s}/{k}", v, rec["refiner_env_steps"])
        writer.flush()
        history.append(rec)
        atomic_write_json(hist_path, history)
        write(f"update {update}: {name} {ev.val_line(rec)}, L_R {rec['heard']['L_R']:.3f} "
              "(heard)")  # fmt: skip

    if int(state.update) == 0 and not history:
        validate(0, state, print)
    state = loop.run(loop.Loop(
        chunk=lambda s: chunk(s, run_key, seps, train_banks), step_of=lambda s: int(s.update),
        total=pc.updates, eval_every=pc.eval_every, ckpt_every=pc.ckpt_every,
        label=f"{name}'s f_R", desc=f"train {agent.kind} f_R", ckpts=ckpts, writer=writer,
        validate=validate,
        postfix=lambda m, rate: dict(L_R=f"{m['episode_L_R']:.3f}",
                                     sdr=f"{m['episode_si_sdr']:.2f}", sps=f"{rate:.0f}"),
        x_of=lambda update: br.refiner_env_steps(spec, update), progress=progress,
        max_chunks=max_chunks,
    ), state)  # fmt: skip
    writer.close()
    update = int(state.update)
    steps = br.refiner_env_steps(spec, update)
    last = history[-1] if history else {}
    out = {"task": spec.env.task, "learner": agent.kind, "update": update, "history": history,
           "env_steps": 0, "refiner_env_steps": steps}  # fmt: skip
    if update < pc.updates:
        out["table"] = f"stopped at update {update} of {pc.updates}"
        return out
    line = ev.val_line(last) if last else "no val record"
    out["table"] = (f"{name} ({spec.env.task}): its own f_R after {update} refiner updates on "
                    f"{steps} env steps of its own episodes; final {line} "
                    "(see m2h_jax.eval)")  # fmt: skip
    atomic_write_json(run_dir / "final_eval.json", out)
    return out
