"""The evaluation runs behind `python -m m2h_jax.eval` (JAX half; tables and figures are in
report.py / plots.py / media.py).

Every method is run on the *same* episodes: seed s draws its batches from fold_in(key_s, b), and
an episode's reset depends only on that key (m2h_jax.rl.evaluate.run_episodes), so Stand
In-Place, Move2Hear and every baseline hear the same scenes, sources, clips and start poses.
Agents that sample actions draw them from the same keys too.

Methods (paper §4): Move2Hear (pi_Q near; the composite pi_N -> pi_Q far), Stand In-Place,
Rotate In-Place, DoA (near only), Random, Proximity Prior, Novelty, AV Navigator (far only).
Each has its own f_R: the learned ones trained theirs during policy training; the heuristic
ones adapt a copy of Move2Hear's on their own train-split episodes
(`policy_eval.baseline_refiner_updates` updates) before evaluation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

HEURISTICS = {"near": ("stand", "rotate", "doa", "random", "proximity"),
              "far": ("stand", "rotate", "random", "proximity")}  # fmt: skip
LEARNED = {"near": ("novelty",), "far": ("novelty", "avnav")}
MAIN = "Move2Hear"


@dataclass
class Method:
    """One evaluated agent: its Agent, parameter sets, its own f_R and the spec it runs under."""

    name: str
    agent: Any
    params: dict
    refiner: Any
    spec: Any


class MissingRun(Exception):
    """A run the evaluation needs has no finished checkpoint (the message says how to train)."""


def _restore_policy(cfg, preset: str, task: str, learner: str, seps, train_banks):
    """The final TrainState of a finished run, its spec and run dir (MissingRun if absent)."""
    from m2h_jax.train import policy_run_dir
    from m2h_jax.train_policy import load_finished

    run_dir = policy_run_dir(cfg, preset, task, learner)
    done = load_finished(cfg, task, run_dir, seps, train_banks, learner)
    if done is None:
        flag = "" if learner == "move2hear" else f" --learner {learner}"
        raise MissingRun(
            f"{run_dir}: no finished {learner} {task}-target run (ppo.updates="
            f"{cfg.ppo.updates}); train it with: python -m m2h_jax.train --env {task}{flag} "
            f"--preset {preset}"
        )
    return done[0], done[1], run_dir


def build_methods(cfg, preset: str, task: str, seps, train_banks, only: tuple[str, ...] = (),
                  progress: bool = True, refiner_updates: int | None = None,
                  switch_step: int | None = None) -> tuple[list[Method], list[str]]:  # fmt: skip
    """The methods of `task`'s table in the paper's order; returns (methods, skipped messages).

    Move2Hear is required (MissingRun); a missing learned baseline is skipped with a message.
    `refiner_updates` / `switch_step` override `policy_eval` (evaluation-only settings, so the
    runs are still found under the config they were trained with)."""
    import jax

    from m2h_jax.agents.policies import Agent, describe
    from m2h_jax.rl import evaluate as ev

    pe = cfg.policy_eval
    n_adapt = pe.baseline_refiner_updates if refiner_updates is None else refiner_updates
    t_n = pe.switch_step if switch_step is None else switch_step
    near, near_spec, _ = _restore_policy(cfg, preset, "near", "move2hear", seps, train_banks)
    if task == "near":
        main = Method(MAIN, Agent("move2hear", near_spec.net, deterministic=pe.deterministic),
                      {"pi": near.policy.params}, near.refiner, near_spec)  # fmt: skip
    else:
        far, far_spec, _ = _restore_policy(cfg, preset, "far", "move2hear", seps, train_banks)
        agent = Agent("composite", far_spec.net, switch_step=t_n,
                      deterministic=pe.deterministic)  # fmt: skip
        main = Method(MAIN, agent, {"pi_N": far.policy.params, "pi_Q": near.policy.params},
                      far.refiner, far_spec)  # fmt: skip
    base_spec = main.spec
    methods, skipped = [main], []
    wanted = lambda kind: not only or kind in only or describe(kind) in only
    for kind in LEARNED[task]:
        if not wanted(kind):
            continue
        try:
            st, spec, _ = _restore_policy(cfg, preset, task, kind, seps, train_banks)
        except MissingRun as e:
            skipped.append(str(e))
            continue
        agent = Agent(kind, spec.net, deterministic=pe.deterministic)
        methods.append(Method(describe(kind), agent, {"pi": st.policy.params}, st.refiner, spec))
    key = jax.random.PRNGKey(pe.seed + 2)
    for kind in HEURISTICS[task]:
        if not wanted(kind):
            continue
        agent = Agent(kind, base_spec.net)
        r = main.refiner
        if n_adapt:
            adapt = ev.make_refiner_adapter(base_spec, agent)
            r = ev.fresh_refiner_opt(base_spec, r)
            for i in range(n_adapt):
                r, _ = adapt(jax.random.fold_in(key, i), {}, r, seps, train_banks)
            if progress:
                print(f"  adapted f_R of {describe(kind)} ({n_adapt} updates on its episodes)")
        methods.append(Method(describe(kind), agent, {}, r, base_spec))
    # Table order: the paper's (baselines first, Move2Hear last).
    order = ["Stand In-Place", "Rotate In-Place", "DoA", "Random", "Proximity Prior", "Novelty",
             "AV Navigator", MAIN]  # fmt: skip
    methods.sort(key=lambda m: order.index(m.name) if m.name in order else len(order))
    return methods, skipped


def method_variant(m: Method, **kw) -> Method:
    """The same method under other episode rules (`env` fields: sound_split, noise_snr_db,
    num_sources, ...) or another switch step (`switch_step`) / deterministic flag."""
    agent_kw = {k: kw.pop(k) for k in ("switch_step",) if k in kw}
    spec = dataclasses.replace(m.spec, env=m.spec.env.replace(**kw)) if kw else m.spec
    agent = dataclasses.replace(m.agent, **agent_kw) if agent_kw else m.agent
    return dataclasses.replace(m, spec=spec, agent=agent)


_PER_STEP = ("L_R", "si_sdr_step", "node", "heading")  # [T + 1, N] in run_episodes
_PER_EPISODE = ("si_sdr", "stft_distance", "si_sdr_passive", "stft_distance_passive",
                "min_source_distance", "start_distance", "distance_to_target", "path_length",
                "success")  # fmt: skip


class Runner:
    """Runs methods over seeds x batches of lock-step episodes; caches one jit per spec/agent."""

    def __init__(self, seps, banks, n_envs: int, seed: int):
        self.seps, self.banks, self.n_envs, self.seed = seps, banks, n_envs, seed
        self._fns: dict = {}

    def _fn(self, m: Method, record: bool, n: int):
        import jax

        from m2h_jax.rl import evaluate as ev

        key = (m.spec, m.agent, record, n)
        if key not in self._fns:
            spec = dataclasses.replace(m.spec, kind=_spec_kind(m.agent.kind, m.spec.kind))

            def run(k, params, refiner, seps, banks):
                out, _ = ev.run_episodes(k, spec, m.agent, params, refiner, seps, banks, n,
                                         record)  # fmt: skip
                return out

            self._fns[key] = jax.jit(run)
        return self._fns[key]

    def run(self, m: Method, episodes: int, seeds: int, progress=None) -> dict[str, np.ndarray]:
        """Per-episode results: metric -> [seeds, episodes]; per-step ones -> [seeds, T+1]
        (mean over the seed's episodes); classes [seeds, episodes, k]."""
        import jax

        fn = self._fn(m, False, self.n_envs)
        n_batches = -(-episodes // self.n_envs)
        per_seed = []
        for s in range(seeds):
            ks = jax.random.fold_in(jax.random.PRNGKey(self.seed), s)
            outs = []
            for b in range(n_batches):
                o = jax.device_get(fn(jax.random.fold_in(ks, b), m.params, m.refiner, self.seps,
                                      self.banks))  # fmt: skip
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
        res["src_classes"] = np.stack([p["src_classes"] for p in per_seed])
        return res

    def record(self, m: Method, n: int) -> dict[str, np.ndarray]:
        """`n` recorded episodes (media): the first draws of seed 0 with batch size n."""
        import jax

        fn = self._fn(m, True, n)
        k = jax.random.fold_in(jax.random.PRNGKey(self.seed), 10_000)
        return {k2: np.asarray(v) for k2, v in
                jax.device_get(fn(k, m.params, m.refiner, self.seps, self.banks)).items()}


def _spec_kind(agent_kind: str, spec_kind: str) -> str:
    """The avnav agent needs the avnav carry (mixture, Stop flag); others keep their spec."""
    return "avnav" if agent_kind == "avnav" else spec_kind


def scenario_of(classes: np.ndarray) -> np.ndarray:
    """Scenario pair per episode (supp. table): target vs distractor type, S (speech, classes
    0-9), M (music, 10), B (background, 11), from src_classes [..., k] (target first)."""
    kind = np.where(classes < 10, "S", np.where(classes == 10, "M", "B"))
    tgt = kind[..., 0]
    # With several distractors the "hardest" one names the pair: speech > music > background.
    rank = {"S": 0, "M": 1, "B": 2}
    dis = np.vectorize(lambda *a: min(a, key=rank.get))(*np.moveaxis(kind[..., 1:], -1, 0))
    return np.char.add(np.char.add(tgt, " vs "), dis)


def save_results(path: Path, results: dict[str, dict[str, np.ndarray]]) -> Path:
    """Per-episode results of every method (npz, atomic) for later analysis."""
    import os
    import tempfile

    flat = {f"{m}/{k}": v for m, r in results.items() for k, v in r.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    np.savez(tmp, **flat)
    os.replace(tmp, path)
    return path
