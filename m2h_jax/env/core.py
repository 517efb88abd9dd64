"""The jitted environment: episode sampling, pose transitions, binaural mixing, observations.

Functional and gymnax-style (DESIGN §5):

    obs, state = reset(key, params, banks)
    obs, state, reward, done, info = step(key, state, action, params, banks)

`params` (EnvParams) is static; `banks` (Banks) is an argument, never closed over, so one
compiled step serves any scene set of the same shapes. Everything vmaps over envs, and a batch
may mix scenes. Episodes are fixed-length (`done` when t == T), so vectorized envs reset in
lock-step; `step` does not auto-reset (the gymnax wrapper does).

Mixing (paper Eq. 1): each source's periodic 1-s clip is circularly convolved with the binaural
RIR of (scene, agent node, heading, source node) through one real FFT, and the mixture is the
mean over the k sources. The agent hears log1p |STFT| of the mixture.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from m2h_jax import dsp
from m2h_jax.acoustics.dense import DenseRIRBank, dense_rir_spectrum
from m2h_jax.acoustics.synth import binaural_rir_spectrum
from m2h_jax.constants import (
    MOVE_FORWARD,
    N_BINS,
    N_FRAMES,
    NUM_CLASSES,
    NUM_TARGET_CLASSES,
    TARGET_RMS,
    TURN_LEFT,
    TURN_RIGHT,
)
from m2h_jax.env import rewards
from m2h_jax.env.types import Banks, EnvParams, EnvState, Observation

N = dsp.N_SAMPLES


# --------------------------------------------------------------------------------------------
# Episode sampling
# --------------------------------------------------------------------------------------------


def _choice(key: chex.PRNGKey, mask: chex.Array) -> tuple[chex.Array, chex.Array]:
    """Uniform index among True entries of `mask`, and whether there was any."""
    logits = jnp.where(mask, 0.0, -jnp.inf)
    return jax.random.categorical(key, logits).astype(jnp.int32), mask.any()


def sample_sources_and_start(
    key: chex.PRNGKey, params: EnvParams, banks: Banks, scene: chex.Array
) -> tuple[chex.Array, chex.Array, chex.Array]:
    """Source nodes [k] (target first), the start node, and whether the rules were met, by
    rejection inside jit (False only if `max_sampling_tries` draws all failed: a scene too
    small for the rules; reset reports it as info["episode_valid"]).

    Sources sit at distinct nodes >= `min_source_separation` apart (geodesic); near-target
    starts at the target; far-target starts within `far_start_range` of every source (paper §5;
    `far_start_from="target"`: of the target alone, the other reading of the paper's words);
    passive (pretraining) starts at any node.
    """
    geo = banks.scenes.geodesic[scene]
    valid = banks.scenes.node_mask[scene]
    sep = params.min_source_separation
    lo, hi = params.far_start_range
    k = params.num_sources

    def draw(key):
        keys = jax.random.split(key, k + 1)
        has_partner = valid & ((geo >= sep) & valid[None, :]).any(axis=1)
        first, ok = _choice(keys[0], has_partner)
        nodes = [first]
        allowed = valid
        for i in range(1, k):
            allowed = allowed & (geo[nodes[-1]] >= sep)
            n_i, ok_i = _choice(keys[i], allowed)
            nodes.append(n_i)
            ok = ok & ok_i
        src = jnp.stack(nodes)
        if params.task == "near":
            start = src[0]
        elif params.task == "passive":
            start, _ = _choice(keys[k], valid)
        else:
            ruled = src if params.far_start_from == "every" else src[:1]  # [k or 1]
            in_range = valid & jnp.all((geo[ruled] >= lo) & (geo[ruled] <= hi), axis=0)
            start, ok_s = _choice(keys[k], in_range)
            ok = ok & ok_s
        return src, start, ok

    def cond(c):
        return (~c[3]) & (c[4] < params.max_sampling_tries)

    def body(c):
        key, _, _, _, tries = c
        key, sub = jax.random.split(key)
        src, start, ok = draw(sub)
        return key, src, start, ok, tries + 1

    init = (key, jnp.zeros(k, jnp.int32), jnp.int32(0), jnp.bool_(False), jnp.int32(0))
    _, src, start, ok, _ = jax.lax.while_loop(cond, body, init)
    return src, start, ok


def sample_classes(key: chex.PRNGKey, k: int) -> chex.Array:
    """k distinct classes: the target (a speaker or music) first, then distractors of any
    other class (paper §5: G in {speakers, music}, D in {speakers, music, background})."""
    k1, k2 = jax.random.split(key)
    target = jax.random.randint(k1, (), 0, NUM_TARGET_CLASSES)
    scores = jax.random.uniform(k2, (NUM_CLASSES,)).at[target].set(jnp.inf)
    others = jnp.argsort(scores)[: k - 1]
    return jnp.concatenate([target[None], others]).astype(jnp.int32)


def sample_clips(
    key: chex.PRNGKey, params: EnvParams, banks: Banks, classes: chex.Array
) -> chex.Array:
    """One clip of each class from the episode's sound split."""
    count = banks.clips.count[params.sound_split, classes]
    pick = jax.random.randint(key, classes.shape, 0, jnp.iinfo(jnp.int32).max) % count
    return banks.clips.table[params.sound_split, classes, pick]


def clips_of(banks: Banks, split: int) -> Banks:
    """`banks` whose clip index row 0 reads `split`'s clips: episodes of EnvParams(sound_split=
    split) from a function compiled for sound_split=0 (the split is static in EnvParams, the
    clip index is data), so heard and unheard evaluations share one compilation. Same draws:
    sample_clips reads the same counts and indices from row 0 as from row `split`."""
    rows = jnp.asarray([split, 1, 2])
    c = banks.clips
    return banks.replace(clips=c.replace(table=c.table[rows], count=c.count[rows]))


# --------------------------------------------------------------------------------------------
# Acoustics and observations
# --------------------------------------------------------------------------------------------


def rir_spectra(acoustics, scene, node, heading, src_nodes) -> chex.Array:
    """Binaural RIR spectra [k, 2, 8001] of every source at the agent's pose."""
    fn = dense_rir_spectrum if isinstance(acoustics, DenseRIRBank) else binaural_rir_spectrum
    return jax.vmap(fn, in_axes=(None, None, None, None, 0))(
        acoustics, scene, node, heading, src_nodes
    )


def binaural_sources(state: EnvState, banks: Banks) -> chex.Array:
    """Each source's binaural waveform at the agent [k, 2, 16000] (periodic convolution)."""
    h = rir_spectra(banks.acoustics, state.scene, state.node, state.heading, state.src_nodes)
    return jnp.fft.irfft(h * state.src_spec[:, None, :], n=N, axis=-1)


def add_noise(key: chex.PRNGKey, wave: chex.Array, snr_db: float | None) -> chex.Array:
    """Additive white microphone noise at `snr_db` relative to each channel's power."""
    if snr_db is None:
        return wave
    power = jnp.mean(wave**2, axis=-1, keepdims=True)
    sigma = jnp.sqrt(power / (10.0 ** (snr_db / 10.0)))
    return wave + sigma * jax.random.normal(key, wave.shape)


def observe(
    key: chex.PRNGKey, state: EnvState, params: EnvParams, banks: Banks
) -> tuple[Observation, dict]:
    """Observation at the current pose and the ground truth that losses and metrics need."""
    waves = binaural_sources(state, banks)  # [k, 2, N]
    mix = add_noise(key, jnp.mean(waves, axis=0), params.noise_snr_db)  # paper Eq. 1
    mix_spec = dsp.stft(mix)  # [2, F, T]
    target_spec = dsp.stft(waves[0])
    rgb = banks.scenes.rgb[state.scene, state.node, state.heading]
    obs = Observation(
        rgb=rgb,
        mix_mag=dsp.to_channels_last(dsp.log1p_mag(mix_spec)),
        target_class=state.src_classes[0],
    )
    geo = banks.scenes.geodesic[state.scene]
    info = {
        "target_bin_mag": dsp.to_channels_last(jnp.abs(target_spec)),  # [F, T, 2]
        "target_mono_mag": state.target_mono_mag,
        "target_mono_phase": state.target_mono_phase,
        "mix_bin_mag": dsp.to_channels_last(jnp.abs(mix_spec)),
        "distance_to_target": geo[state.node, state.src_nodes[0]],
        "node": state.node,
        "heading": state.heading,
        "scene": state.scene,
        "src_nodes": state.src_nodes,
        "src_classes": state.src_classes,
        "t": state.t,
    }
    chex.assert_shape(obs.mix_mag, (N_BINS, N_FRAMES, 2))
    chex.assert_shape(info["target_bin_mag"], (N_BINS, N_FRAMES, 2))
    return obs, info


def mono_target(clip: chex.Array) -> tuple[chex.Array, chex.Array]:
    """GT monaural magnitude (scaled to RMS 1.2 over all bins, orig) and phase [F, T]."""
    spec = dsp.stft(clip)
    mag, phase = dsp.magphase(spec)
    rms = jnp.sqrt(jnp.mean(mag**2))
    return mag * (TARGET_RMS / jnp.maximum(rms, 1e-8)), phase


# --------------------------------------------------------------------------------------------
# reset / step
# --------------------------------------------------------------------------------------------


def reset(key: chex.PRNGKey, params: EnvParams, banks: Banks) -> tuple[Observation, EnvState]:
    obs, state, _ = reset_with_info(key, params, banks)
    return obs, state


def reset_with_info(key: chex.PRNGKey, params: EnvParams, banks: Banks):
    k_scene, k_src, k_cls, k_clip, k_head, k_obs = jax.random.split(key, 6)
    n_scenes = banks.scenes.num_nodes.shape[0]
    scene = jax.random.randint(k_scene, (), 0, n_scenes)
    src, start, valid = sample_sources_and_start(k_src, params, banks, scene)
    classes = sample_classes(k_cls, params.num_sources)
    clips_idx = sample_clips(k_clip, params, banks, classes)
    clips = banks.sounds.clips[clips_idx]  # [k, N]
    mono_mag, mono_phase = mono_target(clips[0])
    dist = banks.scenes.geodesic[scene, start, src[0]]
    state = EnvState(
        scene=scene.astype(jnp.int32),
        node=start.astype(jnp.int32),
        heading=jax.random.randint(k_head, (), 0, 4).astype(jnp.int32),
        t=jnp.int32(0),
        src_nodes=src,
        src_classes=classes,
        src_clips=clips_idx.astype(jnp.int32),
        src_spec=jnp.fft.rfft(clips, axis=-1).astype(jnp.complex64),
        target_mono_mag=mono_mag,
        target_mono_phase=mono_phase,
        start_distance=dist,
        prev_distance=dist,
    )
    obs, info = observe(k_obs, state, params, banks)
    return obs, state, {**info, "episode_valid": valid}


def transition(state: EnvState, action: chex.Array, banks: Banks) -> EnvState:
    """SoundSpaces pose transition: turns always succeed, MoveForward follows next_node."""
    fwd = banks.scenes.next_node[state.scene, state.node, state.heading]
    node = jnp.where(action == MOVE_FORWARD, fwd, state.node)
    turn = jnp.where(action == TURN_LEFT, 1, jnp.where(action == TURN_RIGHT, -1, 0))
    return state.replace(
        node=node.astype(jnp.int32), heading=((state.heading + turn) % 4).astype(jnp.int32)
    )


def step(
    key: chex.PRNGKey, state: EnvState, action: chex.Array, params: EnvParams, banks: Banks
) -> tuple[Observation, EnvState, chex.Array, chex.Array, dict]:
    chex.assert_rank(action, 0)
    new = transition(state, action, banks)
    dist = banks.scenes.geodesic[new.scene, new.node, new.src_nodes[0]]
    if params.reward == "nav":
        reward = rewards.navigation(new.prev_distance, dist)  # +1 per metre gained (pi_N)
    else:
        reward = jnp.float32(0.0)
    new = new.replace(t=new.t + 1, prev_distance=dist)
    done = new.t >= params.max_steps
    obs, info = observe(key, new, params, banks)
    return obs, new, reward, done, info


# --------------------------------------------------------------------------------------------
# Privileged labels (probes, auxiliary losses; never part of an observation)
# --------------------------------------------------------------------------------------------


def direction_labels(state: EnvState, banks: Banks) -> dict[str, chex.Array]:
    """Per env [N]: `distance` (geodesic, m), `azimuth` (rad in (-pi, pi], CCW from the
    heading; headings 0..3 = +x, +y, -x, -y and TurnLeft is heading + 1), `best_dir` (relative
    heading offset of the neighbour nearest the target: 0 front, 1 left, 2 back, 3 right)."""
    sc = banks.scenes
    tgt = state.src_nodes[:, 0]
    heads = (state.heading[:, None] + jnp.arange(4)[None]) % 4  # [N, 4] by offset
    nxt = sc.next_node[state.scene[:, None], state.node[:, None], heads]
    d_next = sc.geodesic[state.scene[:, None], nxt, tgt[:, None]]
    v = sc.node_xy[state.scene, tgt] - sc.node_xy[state.scene, state.node]
    az = jnp.arctan2(v[:, 1], v[:, 0]) - state.heading * (jnp.pi / 2)
    return {
        "distance": sc.geodesic[state.scene, state.node, tgt],
        "azimuth": jnp.arctan2(jnp.sin(az), jnp.cos(az)),
        "best_dir": jnp.argmin(d_next, axis=1).astype(jnp.int32),
    }


def target_direction_vector(state: EnvState, banks: Banks) -> chex.Array:
    """(cos, sin) of the target's egocentric azimuth [N, 2] (`direction_labels`): the goal
    descriptor that pi_N's auxiliary head regresses (`ppo.nav_aux_coef`)."""
    az = direction_labels(state, banks)["azimuth"]
    return jnp.stack([jnp.cos(az), jnp.sin(az)], axis=-1)
