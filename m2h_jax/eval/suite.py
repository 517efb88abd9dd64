"""The methods `python -m m2h_jax.eval` compares (m2h_jax.eval.runner runs them on the same
episodes; the tables and figures are m2h_jax.report's).

Methods (paper §4): Move2Hear (pi_Q near; the composite pi_N -> pi_Q far), Stand In-Place,
Rotate In-Place, DoA (near only), Random, Proximity Prior, Novelty, AV Navigator (far only).
Each has its own f_R: the learned ones trained theirs during policy training; a heuristic one
reads the f_R its own run trained (`python -m m2h_jax.train --learner stand ...`: Move2Hear's
refiner budget on its own episodes) where that run is finished, else adapts a copy of
Move2Hear's on its own train-split episodes (`policy_eval.baseline_refiner_updates` updates)
before evaluation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from m2h_jax import published
from m2h_jax.agents import episodes as ev
from m2h_jax.agents.policies import Composite, OracleNav, Policy, heuristic
from m2h_jax.report.names import identifier, name
from m2h_jax.rl.learners import LEARNERS, MOVE2HEAR, Recipe
from m2h_jax.runs import policy_run_dir
from m2h_jax.training.baseline_refiner import load_finished_baseline, refiner_env_steps
from m2h_jax.training.policy import load_finished

MAIN = name("move2hear")


@dataclass
class Method:
    """One evaluated agent: its identifier (its row's name is looked up, report.names), its
    Agent, parameter sets, its own f_R and the spec it runs under.

    `adapt` (heuristic baselines) turns the given f_R into the agent's own on first use, so an
    evaluation whose results are cached never pays for it. `fingerprint` identifies the weights
    (it keys the result cache: a retrained run invalidates its cached results)."""

    id: str
    agent: Any
    params: dict
    refiner: Any
    spec: Any
    adapt: Any = None
    fingerprint: str = ""
    # Where its f_R comes from (summary.json): "trained with its policy", "own: <run dir>"
    # (a heuristic's own f_R run) or "adapted: <n> updates from Move2Hear's".
    refiner_source: str = "trained with its policy"
    # Training budgets (tables.json): the policy's env steps, cumulative over warm starts (0
    # for a heuristic), and the env steps its f_R was trained on.
    env_steps: int = 0
    refiner_env_steps: int = 0

    @property
    def name(self) -> str:
        return name(self.id)

    def ready(self) -> Method:
        if self.adapt is not None:
            self.refiner, self.adapt = self.adapt(self.refiner), None
        return self


def fingerprint(*trees: Any, extra: str = "") -> str:
    """A short hash of weights (float64 sums of every leaf) and settings."""
    sums = [float(np.abs(np.asarray(x, np.float64)).sum()) for x in jax.tree.leaves(trees)]
    return hashlib.sha256((repr(sums) + extra).encode()).hexdigest()[:12]


class MissingRun(Exception):
    """A run the evaluation needs has no finished checkpoint (the message says how to train)."""


def train_flags(config: Path | None, overrides: list[str]) -> str:
    """The --config / --set flags that name a run folder, to end a MissingRun's training hint
    (a run trained without them lives in another folder)."""
    return (f" --config {config}" if config is not None else "") + "".join(
        f" --set {o}" for o in overrides
    )


def run_env_steps(run_dir: Path) -> int:
    """A finished run's training env steps, cumulative over warm starts: its own
    (final_eval.json) plus those of the run its nav.init_from names (config.yaml), and so on."""
    import yaml

    run_dir = published.record_dir(Path(run_dir))  # a published run's record where not local
    final, hist = run_dir / "final_eval.json", run_dir / "history.json"
    info = json.loads(final.read_text()) if final.is_file() else {}
    if "env_steps" not in info and hist.is_file():  # finished, its final table not written
        info = (json.loads(hist.read_text()) or [{}])[-1]
    steps = int(info.get("env_steps", 0))
    cfg_file = run_dir / "config.yaml"
    source = None
    if cfg_file.is_file():
        source = (yaml.safe_load(cfg_file.read_text()).get("nav") or {}).get("init_from")
    return steps + (run_env_steps(Path(source)) if source else 0)


def check_run_dir(run_dir: Path, task: str, learner: Recipe = MOVE2HEAR) -> None:
    """A run folder given by hand must hold a finished run of this task and learner."""
    f = Path(run_dir) / "final_eval.json"
    if not f.is_file():
        raise MissingRun(f"{run_dir}: not a finished policy run (no final_eval.json)")
    info = json.loads(f.read_text())
    # Records before the learner field were Move2Hear's.
    got_task, got_learner = info.get("task"), info.get("learner", MOVE2HEAR.name)
    if (got_task, got_learner) != (task, learner.name):
        raise MissingRun(
            f"{run_dir}: a {got_learner} {got_task}-target run, but --env {task} needs a "
            f"{learner.name} {task}-target run" + (f" (use --env {got_task})" if
                                                    got_learner == learner.name else "")
        )  # fmt: skip


def restore_policy(cfg, preset: str, task: str, learner: Recipe, seps, train_banks,
                   run_dir: Path | None = None, train_flags: str = ""):  # fmt: skip
    """The final TrainState of a finished run, its spec and run dir (MissingRun if absent).
    `run_dir` overrides the folder the config names (checked for task and learner);
    `train_flags` (e.g. " --set k=v") end the training command the message suggests."""
    if run_dir is not None:
        check_run_dir(run_dir, task, learner)
    run_dir = Path(run_dir) if run_dir is not None else policy_run_dir(cfg, preset, task, learner)
    done = load_finished(cfg, task, run_dir, seps, train_banks, learner)
    if done is None:
        raise MissingRun(
            f"{run_dir}: no finished {learner.name} {task}-target run (ppo.updates="
            f"{cfg.ppo.updates}); train it with: python -m m2h_jax.train --env {task}"
            f"{learner.train_flag} --preset {preset}{train_flags}"
        )
    return done[0], done[1], run_dir


def _main_method(cfg, preset: str, task: str, seps, train_banks, switch_step: int | None,
                 run_dir: Path | None, train_flags: str) -> Method:
    """Move2Hear: pi_Q near; far the composite (pi_N for T_N steps, then pi_Q) with the f_R
    trained on far-target episodes (MissingRun if a run is not finished)."""
    pe = cfg.policy_eval
    near, near_spec, near_run = restore_policy(cfg, preset, "near", MOVE2HEAR, seps,
                                               train_banks, run_dir if task == "near" else None,
                                               train_flags)  # fmt: skip
    if task == "near":
        main = Method("move2hear", Policy(near_spec.net, MOVE2HEAR, "near", pe.deterministic),
                      {"pi": near.policy.params}, near.refiner, near_spec)  # fmt: skip
        main.env_steps = main.refiner_env_steps = run_env_steps(near_run)
    else:
        far, far_spec, far_run = restore_policy(cfg, preset, "far", MOVE2HEAR, seps,
                                                train_banks, run_dir)  # fmt: skip
        t_n = pe.switch_step if switch_step is None else switch_step
        agent = Composite(far_spec.net, MOVE2HEAR, t_n, pe.deterministic)
        main = Method("move2hear", agent, {"pi_N": far.policy.params,
                                           "pi_Q": near.policy.params}, far.refiner, far_spec)
        # pi_N's budget (pi_Q's is the near run's); its f_R trained on far-target episodes.
        main.env_steps = main.refiner_env_steps = run_env_steps(far_run)
    main.fingerprint = fingerprint(main.params, main.refiner.params)
    return main


def learned_baselines(cfg, preset: str, task: str, seps, train_banks, wanted, train_flags: str,
                      deterministic: bool) -> tuple[list[Method], list[str]]:  # fmt: skip
    """The learned baselines of `task`'s table (rl.learners.LEARNERS: those with a policy),
    each with the f_R it trained; a missing run is skipped with its message."""
    methods, skipped = [], []
    for r in LEARNERS.values():
        if not (r.trains_policy and task in r.baseline_in and wanted(r.name)):
            continue
        try:
            st, spec, run = restore_policy(cfg, preset, task, r, seps, train_banks,
                                           train_flags=train_flags)  # fmt: skip
        except MissingRun as e:
            skipped.append(str(e))
            continue
        agent = Policy(spec.net, r, task, deterministic)
        steps = run_env_steps(run)
        methods.append(Method(r.name, agent, {"pi": st.policy.params}, st.refiner, spec,
                              fingerprint=fingerprint(st.policy.params, st.refiner.params),
                              env_steps=steps, refiner_env_steps=steps))  # fmt: skip
    return methods, skipped


def build_methods(cfg, preset: str, task: str, seps, train_banks, only: tuple[str, ...] = (),
                  progress: bool = True, refiner_updates: int | None = None,
                  switch_step: int | None = None,
                  run_dir: Path | None = None,
                  train_flags: str = "", baseline_cfg=None,
                  baseline_flags: str | None = None) -> tuple[list[Method], list[str]]:  # fmt: skip
    """The methods of `task`'s table in the paper's order; returns (methods, skipped messages).

    Move2Hear is required (MissingRun); a missing learned baseline is skipped with a message.
    `only`: the baselines to include (identifiers or display names; Move2Hear always).
    `refiner_updates` / `switch_step` override `policy_eval` (evaluation-only settings, so the
    runs are still found under the config they were trained with). `run_dir`: the Move2Hear
    run of `task` to evaluate (default: the one the config names). `train_flags`: see
    restore_policy. `baseline_cfg` / `baseline_flags`: the config and flags that name the
    learned baselines' runs, when they were trained with other settings than Move2Hear's
    (default: `cfg` / `train_flags`)."""
    pe = cfg.policy_eval
    n_adapt = pe.baseline_refiner_updates if refiner_updates is None else refiner_updates
    main = _main_method(cfg, preset, task, seps, train_banks, switch_step, run_dir, train_flags)
    wanted_ids = {identifier(o) for o in only}
    wanted = lambda ident: not only or ident in wanted_ids
    methods, skipped = learned_baselines(
        baseline_cfg or cfg, preset, task, seps, train_banks, wanted,
        train_flags if baseline_flags is None else baseline_flags, pe.deterministic,
    )  # fmt: skip
    methods += heuristic_methods(cfg, preset, task, main, seps, train_banks, n_adapt, wanted,
                                 progress)  # fmt: skip
    methods = sorted([main, *methods], key=lambda m: table_rank(m.name))
    return methods, skipped


def baseline_refiner_dir(cfg, preset: str, task: str, learner: Recipe) -> Path:
    """The run folder of a heuristic baseline's own f_R (`python -m m2h_jax.train --learner
    NAME`, m2h_jax.training.baseline_refiner)."""
    return policy_run_dir(cfg, preset, task, learner)


def heuristic_methods(cfg, preset: str, task: str, main: Method, seps, train_banks,
                      n_adapt: int, wanted, progress: bool = True) -> list[Method]:  # fmt: skip
    """The heuristic baselines of `task`, each with its own f_R: the one its f_R run trained
    (Move2Hear's refiner budget on its own episodes) where that run is finished, else a copy of
    Move2Hear's adapted for `n_adapt` updates on its own train episodes (0: not adapted)."""
    key = jax.random.PRNGKey(cfg.policy_eval.seed + 2)
    base_spec, out = main.spec, []
    for r in LEARNERS.values():
        if r.trains_policy or task not in r.baseline_in or not wanted(r.name):
            continue
        agent = heuristic(r.name, base_spec.net)
        run = baseline_refiner_dir(cfg, preset, task, r)
        own = load_finished_baseline(cfg, task, r, run)
        if own is not None:
            if progress:
                print(f"  {name(r.name)}: its own f_R from {run}")
            steps = refiner_env_steps(base_spec, cfg.ppo.updates)  # all of them are done
            out.append(Method(r.name, agent, {}, own, base_spec,
                              fingerprint=fingerprint(own.params, extra=f"own:{run}"),
                              refiner_source=f"own: {run}", refiner_env_steps=steps))
            continue

        def adapt(refiner, agent=agent):
            refiner = ev.adapt_refiner(base_spec, agent, refiner, seps, train_banks, key, n_adapt)
            if progress:
                print(f"  adapted f_R of {name(agent.id)} ({n_adapt} updates on its own "
                      "train episodes)")  # fmt: skip
            return refiner

        out.append(Method(r.name, agent, {}, main.refiner, base_spec,
                          adapt if n_adapt else None,
                          fingerprint(main.refiner.params, extra=f"adapt{n_adapt}"),
                          f"adapted: {n_adapt} updates from Move2Hear's (no finished {run})",
                          # Move2Hear's f_R, then one batch of num_envs episodes per update
                          refiner_env_steps=main.refiner_env_steps
                          + n_adapt * base_spec.num_envs * base_spec.env.max_steps))
    return out


def novision_method(cfg, preset: str, task: str, seps, train_banks, main: Method,
                    train_flags: str = "") -> Method:  # fmt: skip
    """Table 3's "w/o vision": Move2Hear trained and run with blank views (`--learner
    novision`; far: its pi_N with its own near pi_Q). MissingRun if not trained."""
    novision = LEARNERS["novision"]
    try:
        near, near_spec, _ = restore_policy(cfg, preset, "near", novision, seps,
                                            train_banks, train_flags=train_flags)  # fmt: skip
    except MissingRun as e:
        if task == "near":
            raise
        raise MissingRun(f"{e} (the far-target w/o vision runs its own near pi_Q after T_N; "
                         f"then train its far pi_N with --env far --learner novision)") from None
    if task == "near":
        params, st, spec = {"pi": near.policy.params}, near, near_spec
    else:
        st, spec, _ = restore_policy(cfg, preset, "far", novision, seps, train_banks,
                                     train_flags=train_flags)  # fmt: skip
        params = {"pi_N": st.policy.params, "pi_Q": near.policy.params}
    run = policy_run_dir(cfg, preset, task, novision)
    steps = run_env_steps(run)
    return dataclasses.replace(main, id="novision", params=params, refiner=st.refiner,
                               spec=spec, fingerprint=fingerprint(params, st.refiner.params),
                               env_steps=steps, refiner_env_steps=steps)  # fmt: skip


def oracle_nav_method(main: Method) -> Method:
    """Far-target "oracle pi_N": the composite with pi_N replaced by the shortest path to the
    target (m2h_jax.agents.heuristics.shortest_path; privileged), then the same pi_Q and f_R.
    Not a baseline: the bound on what a better pi_N could add to the composite."""
    agent = OracleNav(main.agent.net, main.agent.recipe, main.agent.switch_step,
                      main.agent.deterministic)  # fmt: skip
    params = {"pi_Q": main.params["pi_Q"]}
    return dataclasses.replace(main, id="oracle_nav", agent=agent, params=params,
                               fingerprint=fingerprint(params, main.refiner.params,
                                                       extra="oracle_nav"))  # fmt: skip


def method_variant(m: Method, **kw) -> Method:
    """The same method under other episode rules (`env` fields: sound_split, noise_snr_db,
    num_sources, ...) or another switch step (`switch_step`) / deterministic flag."""
    agent_kw = {k: kw.pop(k) for k in ("switch_step",) if k in kw}
    spec = dataclasses.replace(m.spec, env=m.spec.env.replace(**kw)) if kw else m.spec
    agent = dataclasses.replace(m.agent, **agent_kw) if agent_kw else m.agent
    return dataclasses.replace(m, spec=spec, agent=agent)


# The paper's order, the registry's: the baselines first, Move2Hear last.
TABLE_ORDER = (*(name(r.name) for r in LEARNERS.values() if r.baseline_in), MAIN)


def table_rank(method: str) -> int:
    return TABLE_ORDER.index(method) if method in TABLE_ORDER else len(TABLE_ORDER)
