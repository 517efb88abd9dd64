"""The calibration's jitted episodes (m2h_jax.diagnostics.calibrate): the near-target
listening-pose oracle with a second draw of each episode's clips, heuristic agents on shared
episodes, and random walks recording the direction cue and the separators' scores at every
pose. Pure functions of the frozen separators f_B, f_M and the banks."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np

from m2h_jax import dsp
from m2h_jax.acoustics.bake import scene_inputs, source_positions
from m2h_jax.agents.episodes import score_mixture
from m2h_jax.agents.policies import heuristic
from m2h_jax.diagnostics import cue_probe, interaural, oracle, walks
from m2h_jax.env import core
from m2h_jax.env.types import NUM_ACTIONS, Banks, EnvParams, EnvState
from m2h_jax.nets import NetConfig
from m2h_jax.paths import data_dir
from m2h_jax.rl.pretrain import SeparatorState, separate
from m2h_jax.world.scene import ensure_world

ORACLE_NODES = 16  # nearest nodes scored: >= the 13 within 2 m of a 1 m grid


def source_ear_distance(state: EnvState, banks: Banks, source_xyz: chex.Array,
                        ear_height: float) -> chex.Array:  # fmt: skip
    """Unclamped 3-D distance [N] from the target source (its baked position, `source_xyz`
    [S, Nn, 3]: beside its node with acoustics.source_offset) to the ears' centre (m)."""
    src = source_xyz[state.scene, state.src_nodes[:, 0]]
    ear = banks.scenes.node_xy[state.scene, state.node]
    d = src[:, :2] - ear
    return jnp.sqrt(jnp.sum(d**2, axis=-1) + (src[:, 2] - ear_height) ** 2)


def source_table(cfg, split: str, num_nodes: int, progress: bool) -> np.ndarray:
    """Every node's source position [S, num_nodes, 3] as the acoustics bake placed it
    (acoustics.bake.source_positions on the split's floorplans; padded nodes 0)."""
    world = ensure_world(cfg, data_dir(), (split,), progress=progress)[split]
    scenes = scene_inputs(world)
    out = np.zeros((len(scenes), num_nodes, 3), np.float32)
    for i, (fp, xy, seed) in enumerate(scenes):
        out[i, : len(xy)] = source_positions(fp, xy, cfg.acoustics, seed)
    return out


def redraw_clips(key: chex.PRNGKey, state: EnvState, env: EnvParams, banks: Banks) -> EnvState:
    """The same episode (scene, sources, classes, pose) with another draw of each class's clip."""
    idx = core.sample_clips(key, env, banks, state.src_classes)
    clips = banks.sounds.clips[idx]
    mag, phase = core.mono_target(clips[0])
    return state.replace(src_clips=idx.astype(jnp.int32), target_mono_mag=mag,
                         target_mono_phase=phase,
                         src_spec=jnp.fft.rfft(clips, axis=-1).astype(jnp.complex64))  # fmt: skip


def make_oracle_scorer(net: NetConfig, env: EnvParams, k: int = ORACLE_NODES):
    """jit: (keys [B, 2], seps, banks) -> the oracle's pose scores (diagnostics.oracle
    .pose_scores) of B near-target episodes, with `f_M_b` and `mixture_b`: the scores under a
    second draw of the episode's clips."""

    def one(key, seps, banks):
        k_ep, k_clip = jax.random.split(key)
        _, state, _ = core.reset_with_info(k_ep, env, banks)
        a = oracle.pose_scores(net, seps, state, banks, k)
        b = oracle.pose_scores(net, seps, redraw_clips(k_clip, state, env, banks), banks, k)
        return {**a, "f_M_b": b["f_M"], "mixture_b": b["mixture"],
                "target_alone_b": b["target_alone"]}  # fmt: skip

    return jax.jit(jax.vmap(one, in_axes=(0, None, None)))


def final_scores(net: NetConfig, seps: SeparatorState, obs, state: EnvState) -> dict:
    """SI-SDR [N] of f_M's M~ and of the raw mixture at the current poses (GT phase)."""
    _, mono, _ = separate(net, seps.params, seps.batch_stats, obs.mix_mag, obs.target_class,
                          False)  # fmt: skip
    tm, tp = state.target_mono_mag, state.target_mono_phase
    return {"f_M": dsp.separation_metrics(mono, tm, tp, stft_kind="orig")["si_sdr"]}


def make_agent_runner(net: NetConfig, env: EnvParams, kinds: tuple[str, ...], n_envs: int):
    """jit: (key, seps, banks) -> {kind: f_M's SI-SDR [n_envs] at the last step} for heuristic
    agents on the same `n_envs` episodes (the reset key is shared; each agent acts with its
    own key stream)."""
    agents = {kd: heuristic(kd, net) for kd in kinds}

    def last_step(agent, key, obs, state, seps, banks):
        def body(c, k):
            obs, state, memory = c
            k_act, k_env = jax.random.split(k)
            action, memory = agent.rule(k_act, memory, state, banks)
            obs, state, _, _, _ = jax.vmap(core.step, in_axes=(0, 0, 0, None, None))(
                jax.random.split(k_env, n_envs), state, action, env, banks)  # fmt: skip
            return (obs, state, memory), None

        keys = jax.random.split(key, env.max_steps)
        (obs, state, _), _ = jax.lax.scan(body, (obs, state, agent.init_memory(n_envs)), keys)
        return final_scores(net, seps, obs, state)["f_M"]

    def run(key, seps, banks):
        k_reset, k_run = jax.random.split(key)
        obs, state = jax.vmap(core.reset, in_axes=(0, None, None))(
            jax.random.split(k_reset, n_envs), env, banks)  # fmt: skip
        return {name: last_step(agent, k_run, obs, state, seps, banks)
                for name, agent in agents.items()}  # fmt: skip

    return jax.jit(run)


def make_walk_collector(net: NetConfig, env: EnvParams, n_envs: int, steps: int,
                        ear_height: float):  # fmt: skip
    """jit: (key, seps, banks, source_xyz [S, Nn, 3]) -> per-step records [steps, n_envs] of
    uniformly random walks: cue_probe's features and labels, the walk, step and action taken
    (walks.walk_fields), the 3-D distance from the target's baked position (source_table) to
    the ears and the SI-SDR of f_M, of the raw mixture and of the target alone at each pose."""

    def observe(obs, state, seps, banks, source_xyz):
        bin_sep, mono, _ = separate(net, seps.params, seps.batch_stats, obs.mix_mag,
                                    obs.target_class, False)  # fmt: skip
        tm, tp = state.target_mono_mag, state.target_mono_phase
        per_source = jax.vmap(lambda s: core.binaural_sources(s, banks))(state)  # [N, k, 2, L]
        mix_spec = dsp.stft(jnp.mean(per_source, axis=1))  # [N, 2, F, T]
        # the target's own binaural sound, no distractor: what reverberation and the head
        # alone leave of it at this pose
        alone_spec = dsp.stft(per_source[:, 0])
        return {"b_sep": cue_probe.band_log_power(bin_sep),
                "mixture": cue_probe.band_log_power(jnp.expm1(obs.mix_mag)),
                "target_alone": cue_probe.band_log_power(dsp.to_channels_last(jnp.abs(alone_spec))),
                # the phase the observation drops (cue_probe's interaural probe)
                "mixture_interaural": interaural.interaural_features(mix_spec),
                "target_alone_interaural": interaural.interaural_features(alone_spec),
                "f_M_db": dsp.separation_metrics(mono, tm, tp, stft_kind="orig")["si_sdr"],
                "mixture_db": score_mixture(mix_spec, tm, tp)["si_sdr"],
                "target_alone_db": score_mixture(alone_spec, tm, tp)["si_sdr"],
                "distance_3d": source_ear_distance(state, banks, source_xyz, ear_height),
                "onset_share_db": cue_probe.target_onset_share_db(state, banks),
                **core.direction_labels(state, banks)}  # fmt: skip

    def collect(key, seps, banks, source_xyz):
        k0, k1 = jax.random.split(key)
        obs, state = jax.vmap(core.reset, in_axes=(0, None, None))(
            jax.random.split(k0, n_envs), env, banks)  # fmt: skip

        def body(c, k):
            obs, state = c
            ka, ks = jax.random.split(k)
            action = jax.random.randint(ka, (n_envs,), 0, NUM_ACTIONS)
            rec = {**observe(obs, state, seps, banks, source_xyz),
                   **walks.walk_fields(state, action)}  # fmt: skip
            obs, state, _, _, _ = jax.vmap(core.step, in_axes=(0, 0, 0, None, None))(
                jax.random.split(ks, n_envs), state, action, env, banks)  # fmt: skip
            return (obs, state), rec

        return jax.lax.scan(body, (obs, state), jax.random.split(k1, steps))[1]

    return jax.jit(collect)
