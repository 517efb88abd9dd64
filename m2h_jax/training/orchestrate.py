"""`python -m m2h_jax.train --env near|far`: one policy run from start to finish. The frozen
separators (pretrained first if needed), the policy's training (training.policy), and what a
finished run leaves: Move2Hear's final table (training.final_table; a far run's composite
needs pi_Q, so it waits for the near run or trains it), curve.png and final_eval.json."""

from __future__ import annotations

import time
from pathlib import Path

import jax

from m2h_jax import distributed
from m2h_jax.agents import episodes as ev
from m2h_jax.config import Config
from m2h_jax.data import load_env_banks
from m2h_jax.files import atomic_write_json
from m2h_jax.report.names import name
from m2h_jax.report.plots import plot_policy_curve
from m2h_jax.rl.learners import MOVE2HEAR, Recipe
from m2h_jax.runlog import run_lock
from m2h_jax.runs import policy_run_dir
from m2h_jax.training.final_table import BASELINES, final_table
from m2h_jax.training.policy import load_finished, train_policy
from m2h_jax.training.separators import ensure_separators


def near_policy(cfg: Config, preset: str, learner: Recipe, seps, train_banks, val_banks,
                progress: bool, devices: int | None):  # fmt: skip
    """`learner`'s finished near-target policy state (pi_Q), for the far-target composite:
    waiting for a near run another process trains, or training it here if there is none."""
    near_dir = policy_run_dir(cfg, preset, "near", learner)
    with run_lock(near_dir, wait=True):
        done = load_finished(cfg, "near", near_dir, seps, train_banks, learner)
        if done is not None:
            return done[0]
        print(f"far-target needs pi_Q: training it in {near_dir}")
        resume = (near_dir / "ckpt").is_dir() and any((near_dir / "ckpt").iterdir())
        state, _, _ = train_policy(cfg, "near", near_dir, resume, seps, train_banks, val_banks,
                                   progress, devices, learner=learner)  # fmt: skip
        return state


def _no_table(learner: Recipe, task: str, history: list, with_table: bool) -> str:
    """The closing line of a run that ends without the final table."""
    last = history[-1] if history else {}
    skipped = "" if with_table else ", final table skipped (--no-final-table)"
    line = ev.val_line(last) if last else "no val record"
    return f"{learner.name} ({task}): final {line}{skipped} (see m2h_jax.eval)"


def run_policy(
    cfg: Config,
    preset_name: str,
    task: str,
    run_dir: Path,
    resume: bool,
    progress: bool = True,
    devices: int | None = None,
    max_chunks: int | None = None,
    learner: Recipe = MOVE2HEAR,
    with_table: bool = True,
    allow_changes: tuple[str, ...] = (),
) -> dict:
    """`--env near|far`: separators (pretrained if needed), policy training, final table
    (Move2Hear's; a learned baseline trains alone and `python -m m2h_jax.eval` compares it
    with the others). `with_table=False` (`--no-final-table`) ends a finished run without the
    table, and a far run without waiting for pi_Q: for a budget whose weights only seed a warm
    start (`nav.init_from`). Returns final_eval.json's content."""
    seps = ensure_separators(cfg, preset_name, progress, devices)
    train_banks = jax.device_put(load_env_banks(cfg, "train", progress))
    val_banks = jax.device_put(load_env_banks(cfg, "val", progress))
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    with run_lock(run_dir):
        state, spec, history = train_policy(
            cfg, task, run_dir, resume, seps, train_banks, val_banks, progress, devices,
            max_chunks, learner, allow_changes,
        )  # fmt: skip
    update = int(state.update)
    out: dict = {"task": task, "learner": learner.name, "update": update, "history": history}
    if update < cfg.ppo.updates:
        out["table"] = f"stopped at update {update} of {cfg.ppo.updates}"
        return out
    out["env_steps"] = update * spec.rollout * spec.num_envs
    title = f"{task}-target, {preset_name} preset"
    if not (learner.final_table and with_table):
        out["table"] = _no_table(learner, task, history, with_table)
        if distributed.is_primary():
            if history and learner.final_table:
                plot_policy_curve(run_dir / "curve.png", history, {}, title)
            atomic_write_json(run_dir / "final_eval.json", out)
        return out
    states = {task: state}
    if task == "far":  # pi_N trains on its own reward; pi_Q joins it for the composite's table
        states["near"] = near_policy(cfg, preset_name, learner, seps, train_banks, val_banks,
                                     progress, devices)  # fmt: skip
    rows, out["table"] = final_table(cfg, task, learner, states, spec, seps, train_banks,
                                     val_banks, progress)  # fmt: skip
    out.update(final=rows, wall_seconds_this_session=time.perf_counter() - t0)
    if not distributed.is_primary():  # the run directory is process 0's
        return out
    if history:
        base = {name(b): rows["heard"][name(b)]["si_sdr"] for b in BASELINES}
        plot_policy_curve(run_dir / "curve.png", history, base, title)
    atomic_write_json(run_dir / "final_eval.json", out)
    return out
