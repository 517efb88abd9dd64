"""The table a finished Move2Hear run ends with: Move2Hear against Stand In-Place and Random on
val, heard and unheard sounds on the same episodes (env.types.sound_split). Each baseline's f_R
starts from Move2Hear's and is adapted on its own train episodes
(`policy_eval.baseline_refiner_updates` updates; paper §4: every agent trains its own f_R).
The full comparison is `python -m m2h_jax.eval`'s."""

from __future__ import annotations

import jax

from m2h_jax.agents import episodes as ev
from m2h_jax.agents.policies import Composite, Policy, heuristic
from m2h_jax.config import Config
from m2h_jax.env.types import SOUNDS, describe_sounds
from m2h_jax.report.names import name
from m2h_jax.rl.learners import Recipe

BASELINES = ("stand", "random")  # the heuristic agents beside the trained method
# The first update of the baselines' adaptation: its keys apart from training's validation.
FIRST_ADAPT_UPDATE = 10_000


def format_table(rows: dict[str, dict[str, dict]], episodes: int) -> str:
    """rows: sounds -> agent -> metrics; one block per sound condition."""
    lines = [f"final-step separation ({episodes} episodes, GT phase)"]
    for sounds, block in rows.items():
        lines.append(f"{describe_sounds(sounds, 'val')}:")
        lines.append(f"{'agent':<28}{'SI-SDR dB':>11}{'STFT dist':>11}{'f_M SI-SDR':>12}"
                     f"{'dist m':>8}")  # fmt: skip
        for agent, m in block.items():
            lines.append(
                f"{agent:<28}{m['si_sdr']:>11.2f}{m['stft_distance']:>11.3f}"
                f"{m['si_sdr_passive']:>12.2f}{m['distance_to_target']:>8.2f}"
            )
    return "\n".join(lines)


def _main_agent(cfg: Config, task: str, recipe: Recipe, states: dict, net):
    """(row identifier, agent, parameter sets, f_R) of the trained method: pi_Q near, the
    composite (pi_N for T_N steps, then pi_Q) far with the f_R trained on far episodes."""
    pe = cfg.policy_eval
    if task == "near":
        agent = Policy(net, recipe, "near", pe.deterministic)
        return "pi_q", agent, {"pi": states["near"].policy.params}, states["near"].refiner
    agent = Composite(net, recipe, pe.switch_step, pe.deterministic)
    params = {"pi_N": states["far"].policy.params, "pi_Q": states["near"].policy.params}
    return "composite", agent, params, states["far"].refiner


def final_table(cfg: Config, task: str, recipe: Recipe, states: dict, spec, seps, train_banks,
                val_banks, progress: bool = True) -> tuple[dict, str]:  # fmt: skip
    """({sounds: {agent name: metrics}}, the table as text) of the trained method (`states`:
    task -> final TrainState; far needs the near run's pi_Q) and the two baselines."""
    pe = cfg.policy_eval
    net = spec.net
    main_id, main, params, refiner = _main_agent(cfg, task, recipe, states, net)
    n = min(spec.num_envs, pe.final_episodes)
    batches = max(1, pe.final_episodes // n)
    key = jax.random.PRNGKey(pe.seed + 1)
    rows: dict = {s: {} for s in SOUNDS}
    for ident, agent in ((main_id, main), *((b, heuristic(b, net)) for b in BASELINES)):
        r = refiner
        if not agent.policies and pe.baseline_refiner_updates:
            r = ev.adapt_refiner(spec, agent, refiner, seps, train_banks, key,
                                 pe.baseline_refiner_updates, first=FIRST_ADAPT_UPDATE)
        evaluate = ev.make_evaluator(spec.with_env(sound_split=0), agent, n)
        m = ev.evaluate_sounds(evaluate, key, batches, params if agent.policies else {}, r,
                               seps, val_banks, "val")  # fmt: skip
        for s in SOUNDS:
            rows[s][name(ident)] = {k: (v.tolist() if hasattr(v, "tolist") else v)
                                    for k, v in m[s].items()}  # fmt: skip
        if progress:
            print(f"  evaluated {name(ident)}: SI-SDR "
                  + ", ".join(f"{s} {float(m[s]['si_sdr']):.2f} dB" for s in SOUNDS))
    return rows, format_table(rows, batches * n)
