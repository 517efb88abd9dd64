"""Evaluation episodes of any agent (m2h_jax.agents.policies) with the separators in the loop,
and the on-policy adaptation of a baseline's own f_R (paper §4: every agent trains its own f_R).

Metrics are at the episode's last observation (T), with the GT mono phase (DESIGN §8):
SI-SDR and STFT distance of M''_T (the agent's output) and of M~_T (f_M alone), plus the mean
L^R per step (the paper's per-step curves).
"""

from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np

from m2h_jax import dsp
from m2h_jax.agents.policies import Agent
from m2h_jax.env import core
from m2h_jax.env.types import SOUNDS, Banks, sound_split
from m2h_jax.rl import refiner as fr
from m2h_jax.rl.learners import LearnerSpec
from m2h_jax.rl.pretrain import SeparatorState, scale_to_rms
from m2h_jax.rl.refiner import RefinerBatch, RefinerState
from m2h_jax.rl.rollout import EnvCarry, env_step, reset_carry


def _step_sdr(carry: EnvCarry) -> chex.Array:
    """SI-SDR [N] of the current M'' (GT phase): the per-step curves of the paper's Fig. 3a."""
    es = carry.env_state
    return dsp.separation_metrics(carry.sep.refined, es.target_mono_mag, es.target_mono_phase,
                                  stft_kind="orig")["si_sdr"]  # fmt: skip


def _mixture_wave(env_state, banks: Banks) -> chex.Array:
    """The clean binaural mixture the agent hears at its pose [N, 2, 16000] (paper Eq. 1)."""
    return jax.vmap(lambda s: jnp.mean(core.binaural_sources(s, banks), axis=0))(env_state)


def mixture_metrics(env_state, banks: Banks) -> dict:
    """SI-SDR and STFT distance [N] of the *unprocessed* clean mixture at the current pose: its
    mean-ear magnitude scaled like M^G (RMS 1.2), with the GT phase. The reference every
    separator has to beat (near the target the mixture itself is already clean)."""
    return score_mixture(dsp.stft(_mixture_wave(env_state, banks)), env_state.target_mono_mag,
                         env_state.target_mono_phase)  # fmt: skip


def score_mixture(mix_spec: chex.Array, target_mag: chex.Array, target_phase: chex.Array) -> dict:
    """SI-SDR and STFT distance [N] of binaural mixture spectra [N, 2, F, T] as a prediction
    of the mono target [N, F, T]: mean-ear magnitude, scaled like M^G, GT phase."""
    mag = scale_to_rms(jnp.mean(jnp.abs(mix_spec), axis=-3))
    return dsp.separation_metrics(mag, target_mag, target_phase, stft_kind="orig")


def _episode_results(carry: EnvCarry, start_state, nodes: chex.Array, banks: Banks) -> dict:
    """The final-step metrics [N] of M''_T, of M~_T (w/o f_R) and of the unprocessed mixture,
    and the episode facts the breakdowns read (classes, sources, distances to the target and
    to the nearest distractor, navigation) from the final carry and the trajectory `nodes`
    [T + 1, N]."""
    es = carry.env_state
    pred = dsp.separation_metrics(carry.sep.refined, es.target_mono_mag, es.target_mono_phase,
                                  stft_kind="orig")  # fmt: skip
    passive = dsp.separation_metrics(carry.sep.mono, es.target_mono_mag, es.target_mono_phase,
                                     stft_kind="orig")  # fmt: skip
    mixture = mixture_metrics(es, banks)
    sc = banks.scenes
    xy = sc.node_xy[es.scene[:, None], es.src_nodes]  # [N, k, 2]
    pair = jnp.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
    k = xy.shape[1]
    pair = jnp.where(jnp.eye(k, dtype=bool)[None], jnp.inf, pair)
    moved = (nodes[1:] != nodes[:-1]).astype(jnp.float32)  # 1 m per move
    # Geodesic distance to the nearest distractor (sources 1..k-1), at the start and the end:
    # an agent that follows the loudest sound rather than the target ends near a distractor.
    to_distractor = lambda node: jnp.min(
        sc.geodesic[es.scene[:, None], node[:, None], es.src_nodes[:, 1:]], axis=1)
    return dict(
        si_sdr=pred["si_sdr"],
        stft_distance=pred["stft_distance"],
        si_sdr_passive=passive["si_sdr"],
        stft_distance_passive=passive["stft_distance"],
        si_sdr_mixture=mixture["si_sdr"],
        stft_distance_mixture=mixture["stft_distance"],
        scene=es.scene,
        src_nodes=es.src_nodes,
        src_classes=es.src_classes,
        src_clips=es.src_clips,
        min_source_distance=jnp.min(pair, axis=(1, 2)),
        start_distance=start_state.start_distance,
        distance_to_target=sc.geodesic[es.scene, es.node, es.src_nodes[:, 0]],
        start_distance_to_distractor=to_distractor(start_state.node),
        distance_to_distractor=to_distractor(es.node),
        path_length=jnp.sum(moved, axis=0),
        # Success (supp. AV navigation): the episode ends on the target's node (an agent with
        # Stop holds its pose after stopping, so this is "stopped at the target" for it).
        success=(es.node == es.src_nodes[:, 0]).astype(jnp.float32),
        return_=carry.ep_return,
    )


def run_episodes(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    agent: Agent,
    params: dict,
    refiner: RefinerState,
    seps: SeparatorState,
    banks: Banks,
    n_envs: int,
    record: bool = False,
) -> tuple[dict, RefinerBatch]:
    """One lock-step batch of `n_envs` episodes of `spec.env.max_steps` steps.

    Returns (per-episode results, the teacher-forced f_R examples [T + 1, N, ...]). Results:
    final-step `si_sdr`, `stft_distance` of M''_T, `*_passive` of M~_T (w/o f_R) and
    `*_mixture` of the unprocessed mixture at the final pose (:func:`mixture_metrics`), per-step
    `L_R` and `si_sdr_step` [T + 1, N], the trajectory `node`, `heading` [T + 1, N], and
    episode facts for the breakdowns (classes, sources, distances to the target and to the
    nearest distractor, navigation). The same key
    gives the same episodes for every agent (the reset draws from its own split of the key).
    With `record`, also the mixture waveforms at the start and end pose [N, 2, 16000], the
    views [T + 1, N, H, W, 3] and the final M''_T with the GT magnitude and phase."""
    k_reset, k_run = jax.random.split(key)
    carry = reset_carry(k_reset, spec, seps, refiner, banks, n_envs)
    start_state = carry.env_state
    memory = agent.init_memory(n_envs)

    def observe(c: EnvCarry) -> dict:
        o = {"L_R": c.sep.loss_r, "si_sdr_step": _step_sdr(c), "node": c.env_state.node,
             "heading": c.env_state.heading}  # fmt: skip
        if record:
            o["rgb"] = c.rgb
        return o

    def one(c, xs):
        k, t = xs
        carry, memory = c
        k_act, k_env = jax.random.split(k)
        action, memory = agent.act(k_act, params, memory, carry, t, banks)
        prev = carry.sep
        obs = observe(carry)
        carry, _, _ = env_step(k_env, spec, seps, refiner, banks, carry, action)
        return (carry, memory), (prev.mono, prev.prev_refined, obs)

    steps = spec.env.max_steps
    (carry, _), (mono, prev, obs) = jax.lax.scan(
        one, (carry, memory), (jax.random.split(k_run, steps), jnp.arange(steps))
    )
    last = observe(carry)
    out = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]], 0), obs, last)
    es = carry.env_state
    out.update(_episode_results(carry, start_state, out["node"], banks))
    if record:
        out.update(
            mix_start=_mixture_wave(start_state, banks),
            mix_end=_mixture_wave(es, banks),
            pred_mag=carry.sep.refined,
            target_mag=es.target_mono_mag,
            target_phase=es.target_mono_phase,
        )
    return out, fr.examples(mono, prev, carry.sep, es.target_mono_mag)


def agent_episode(
    key: chex.PRNGKey,
    spec: LearnerSpec,
    agent: Agent,
    params: dict,
    refiner: RefinerState,
    seps: SeparatorState,
    banks: Banks,
    n_envs: int,
) -> tuple[dict, RefinerBatch]:
    """`run_episodes` summarised: means over the batch (`L_R_per_step` [T + 1] per step)."""
    out, data = run_episodes(key, spec, agent, params, refiner, seps, banks, n_envs)
    m = {k: jnp.mean(out[k]) for k in
         ("si_sdr", "stft_distance", "si_sdr_passive", "distance_to_target")}  # fmt: skip
    m["L_R"] = jnp.mean(out["L_R"][-1])
    m["return"] = jnp.mean(out["return_"])
    m["L_R_per_step"] = jnp.mean(out["L_R"], axis=1)
    return m, data


@functools.lru_cache(maxsize=16)
def make_evaluator(spec: LearnerSpec, agent: Agent, n_envs: int):
    """`evaluate(key, params, refiner, seps, banks) -> metrics` over one batch of episodes
    (memoized as cyclic.make_chunk)."""

    def evaluate(key, params, refiner, seps, banks):
        m, _ = agent_episode(key, spec, agent, params, refiner, seps, banks, n_envs)
        return m

    return jax.jit(evaluate)


def evaluate_many(evaluate, key, n_batches: int, *args) -> dict:
    """Mean of `evaluate` over deterministic batches fold_in(key, i)."""
    ms = [jax.device_get(evaluate(jax.random.fold_in(key, i), *args)) for i in range(n_batches)]
    return {k: np.mean([np.asarray(m[k]) for m in ms], axis=0) for k in ms[0]}


def evaluate_sounds(evaluate, key, n_batches: int, params, refiner, seps, banks: Banks,
                    scenes: str) -> dict[str, dict]:  # fmt: skip
    """{"heard" | "unheard": evaluate_many's means} on `scenes`' banks: `evaluate` compiled for
    sound_split 0, the unheard clips swapped in as data (core.clips_of), same episode keys."""
    return {s: evaluate_many(evaluate, key, n_batches, params, refiner, seps,
                             core.clips_of(banks, sound_split(s, scenes)))
            for s in SOUNDS}  # fmt: skip


def val_line(rec: dict) -> str:
    """One val record as a line: SI-SDR heard / unheard (f_M alone)."""
    return "val SI-SDR " + ", ".join(
        f"{s} {rec[s]['si_sdr']:.2f} dB (f_M alone {rec[s]['si_sdr_passive']:.2f})"
        for s in SOUNDS)  # fmt: skip


def agent_spec(spec: LearnerSpec, agent: Agent) -> LearnerSpec:
    """The spec an agent's episodes run under: the AV Navigator needs its learner's carry
    (mixture, Stop flag); every other agent keeps the spec's (views, reward)."""
    learner = agent.episode_learner(spec.learner)
    return spec if learner is spec.learner else dataclasses.replace(spec, learner=learner)


def make_refiner_adapter(spec: LearnerSpec, agent: Agent):
    """`adapt(key, params, refiner, seps, banks) -> (refiner, metrics)`: one refiner update of
    an agent's own f_R on a fresh batch of its own training episodes (`spec.num_envs` envs),
    with a constant lr (start from `fresh_refiner_opt`)."""
    ropt = fr.adapter_optimizer(spec)

    def adapt(key, params, refiner: RefinerState, seps, banks):
        k_ep, k_up = jax.random.split(key)
        _, data = agent_episode(k_ep, spec, agent, params, refiner, seps, banks, spec.num_envs)
        return fr.refiner_update(k_up, spec, refiner, ropt, fr.flatten(data))

    return jax.jit(adapt)


def fresh_refiner_opt(spec: LearnerSpec, refiner: RefinerState) -> RefinerState:
    """The same f_R with a new (constant-lr) Adam state, for a baseline's adaptation."""
    return refiner.replace(opt_state=fr.adapter_optimizer(spec).init(refiner.params))


def adapt_refiner(
    spec: LearnerSpec, agent: Agent, refiner: RefinerState, seps: SeparatorState, banks: Banks,
    key: chex.PRNGKey, updates: int, params: dict | None = None, first: int = 0,
) -> RefinerState:
    """A baseline's own f_R (paper §4: every agent trains its own f_R online): `refiner`
    adapted for `updates` updates on the agent's own train episodes, update i with key
    fold_in(key, first + i), from a fresh constant-lr Adam state."""
    step = make_refiner_adapter(spec, agent)
    r = fresh_refiner_opt(spec, refiner)
    for i in range(updates):
        r, _ = step(jax.random.fold_in(key, first + i), params or {}, r, seps, banks)
    return r
