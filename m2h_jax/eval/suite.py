"""The evaluation runs behind `python -m m2h_jax.eval` (JAX half; tables and figures are in
report.py / plots.py / media.py).

Every method is run on the *same* episodes: seed s draws its batches from fold_in(key_s, b), and
an episode's reset depends only on that key (m2h_jax.agents.episodes.run_episodes), so Stand
In-Place, Move2Hear and every baseline hear the same scenes, sources, clips and start poses.
Agents that sample actions draw them from the same keys too.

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
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from m2h_jax import published
from m2h_jax.agents import episodes as ev
from m2h_jax.agents.policies import Composite, OracleNav, Policy, heuristic
from m2h_jax.env import core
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


_PER_STEP = ("L_R", "si_sdr_step", "node", "heading")  # [T + 1, N] in run_episodes
_PER_EPISODE = ("si_sdr", "stft_distance", "si_sdr_passive", "stft_distance_passive",
                "si_sdr_mixture", "stft_distance_mixture", "min_source_distance",
                "start_distance", "distance_to_target", "start_distance_to_distractor",
                "distance_to_distractor", "path_length", "success")  # fmt: skip
# Added after results were first cached: a cache file without them still serves (a table that
# needs one leaves that method out), so a new diagnostic does not force every run again.
_LATER_FIELDS = ("start_distance_to_distractor", "distance_to_distractor")


class Runner:
    """Runs methods over seeds x batches of lock-step episodes; caches one jit per spec/agent."""

    def __init__(self, seps, banks, n_envs: int, seed: int, banks_key: str = ""):
        self.seps, self.banks, self.n_envs, self.seed = seps, banks, n_envs, seed
        self.banks_key = banks_key  # data.banks_fingerprint of `banks`: keys the result cache
        self._fns: dict = {}
        self._banks: dict = {}

    def banks_for(self, sound_split: int):
        """The banks with clip-table row 0 reading `sound_split`'s clips (core.clips_of):
        heard and unheard share a compilation."""
        if sound_split not in self._banks:
            self._banks[sound_split] = core.clips_of(self.banks, sound_split)
        return self._banks[sound_split]

    def _fn(self, m: Method, record: bool, n: int):
        key = (m.spec, m.agent, record, n)
        if key not in self._fns:
            spec = ev.agent_spec(m.spec, m.agent)

            def run(k, params, refiner, seps, banks):
                out, _ = ev.run_episodes(k, spec, m.agent, params, refiner, seps, banks, n,
                                         record)  # fmt: skip
                return out

            self._fns[key] = jax.jit(run)
        return self._fns[key]

    def run(self, m: Method, episodes: int, seeds: int, progress=None) -> dict[str, np.ndarray]:
        """Per-episode results: metric -> [seeds, episodes]; per-step ones -> [seeds, T+1]
        (mean over the seed's episodes); classes [seeds, episodes, k]."""
        m.ready()
        banks = self.banks_for(m.spec.env.sound_split)
        m = method_variant(m, sound_split=0)
        fn = self._fn(m, False, self.n_envs)
        n_batches = -(-episodes // self.n_envs)
        per_seed = []
        for s in range(seeds):
            ks = jax.random.fold_in(jax.random.PRNGKey(self.seed), s)
            outs = []
            for b in range(n_batches):
                o = jax.device_get(fn(jax.random.fold_in(ks, b), m.params, m.refiner, self.seps,
                                      banks))  # fmt: skip
                outs.append(o)
                if progress is not None:
                    progress.update(1)
            cat = {}
            for k in outs[0]:
                axis = 1 if k in _PER_STEP else 0
                v = np.concatenate([np.asarray(o[k]) for o in outs], axis=axis)
                cat[k] = v[:, :episodes] if axis == 1 else v[:episodes]
            per_seed.append(cat)
        res: dict[str, np.ndarray] = {}
        for k in _PER_EPISODE:
            res[k] = np.stack([p[k] for p in per_seed]).astype(np.float64)
        for k in ("L_R", "si_sdr_step"):
            res[k + "_curve"] = np.stack([p[k].mean(axis=1) for p in per_seed])
        for k in ("src_classes", "src_clips"):
            res[k] = np.stack([p[k] for p in per_seed])
        return res

    def record(self, m: Method, n: int) -> dict[str, np.ndarray]:
        """`n` recorded episodes (media): the first draws of seed 0 with batch size n."""
        m.ready()
        banks = self.banks_for(m.spec.env.sound_split)
        m = method_variant(m, sound_split=0)
        fn = self._fn(m, True, n)
        k = jax.random.fold_in(jax.random.PRNGKey(self.seed), 10_000)
        return {k2: np.asarray(v) for k2, v in
                jax.device_get(fn(k, m.params, m.refiner, self.seps, banks)).items()}


def cached_run(runner: Runner, folder: Path, tag: str, m: Method, episodes: int, seeds: int,
               progress=None, **variant) -> dict[str, np.ndarray]:  # fmt: skip
    """`runner.run(method_variant(m, **variant))`, cached under `folder` as one npz per (tag,
    method): a rerun (after a crash, or with more methods) reuses what matches its settings,
    its weights and the banks' content."""
    meta = json.dumps(dict(episode_key(runner, tag, episodes, seeds, variant), method=m.name,
                           fingerprint=m.fingerprint, spec=repr(m.spec.env),
                           agent=repr(m.agent)), sort_keys=True)  # fmt: skip
    path = folder / f"{tag}__{m.name.replace(' ', '_').replace('/', '-')}.npz"
    if path.is_file():
        with np.load(path) as z:
            # A file without a field the tables need is stale (rerun), not a result.
            if str(z["meta"]) == meta and set(_PER_EPISODE) - set(_LATER_FIELDS) <= set(z.files):
                if progress is not None:
                    progress.update(-(-episodes // runner.n_envs) * seeds)
                return {k: z[k] for k in z.files if k != "meta"}
    res = runner.run(method_variant(m.ready(), **variant), episodes, seeds, progress)
    _savez_atomic(path, meta=np.array(meta), **res)
    return res


def episode_key(runner: Runner, tag: str, episodes: int, seeds: int, variant: dict) -> dict:
    """What fixes a cached result's episodes, whatever the method: the tag, counts, seeds,
    episode variant and the banks' content (as JSON reads it back)."""
    return json.loads(json.dumps(dict(tag=tag, episodes=episodes, seeds=seeds,
                                      n_envs=runner.n_envs, seed=runner.seed,
                                      variant=sorted(variant.items()),
                                      banks=runner.banks_key)))  # fmt: skip


def earlier_results(runner: Runner, folder: Path, tag: str, episodes: int, seeds: int,
                    skip: set[str], **variant) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """Results an earlier evaluation cached under `folder` on these very episodes
    (episode_key) for methods not in `skip`: method name -> results. They keep a table's
    rows when --methods leaves their methods out this time."""
    want, out = episode_key(runner, tag, episodes, seeds, variant), {}
    for path in sorted(folder.glob(f"{tag}__*.npz")):
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("method") in skip or {k: meta.get(k) for k in want} != want:
                continue
            if set(_PER_EPISODE) - set(_LATER_FIELDS) <= set(z.files):
                out[meta["method"]] = {k: z[k] for k in z.files if k != "meta"}
    return out


# The paper's order, the registry's: the baselines first, Move2Hear last.
TABLE_ORDER = (*(name(r.name) for r in LEARNERS.values() if r.baseline_in), MAIN)


def table_rank(method: str) -> int:
    return TABLE_ORDER.index(method) if method in TABLE_ORDER else len(TABLE_ORDER)


def scenario_of(classes: np.ndarray) -> np.ndarray:
    """Scenario pair per episode (supp. table): target vs distractor type, S (speech, classes
    0-9), M (music, 10), B (background, 11), from src_classes [..., k] (target first)."""
    kind = np.where(classes < 10, "S", np.where(classes == 10, "M", "B"))
    tgt = kind[..., 0]
    # With several distractors the "hardest" one names the pair: speech > music > background.
    rank = {"S": 0, "M": 1, "B": 2}
    dis = np.vectorize(lambda *a: min(a, key=rank.get))(*np.moveaxis(kind[..., 1:], -1, 0))
    return np.char.add(np.char.add(tgt, " vs "), dis)


def _savez_atomic(path: Path, **arrays: np.ndarray) -> Path:
    """np.savez through a temporary file in the same folder and os.replace (no torn file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return path


def save_results(path: Path, results: dict[str, dict[str, np.ndarray]]) -> Path:
    """Per-episode results of every method (npz, atomic) for later analysis."""
    return _savez_atomic(path, **{f"{m}/{k}": v for m, r in results.items() for k, v in r.items()})
