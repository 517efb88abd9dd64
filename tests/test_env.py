"""The jitted env against independent references: scipy convolution, librosa STFT, the
NumPy pose transition, and the paper's episode rules."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import librosa
import numpy as np
import pytest
import scipy.signal

from m2h_jax.env import core
from m2h_jax.env.types import EnvParams, far_params, near_params
from m2h_jax.rl.gymnax_env import Move2HearGymnax
from m2h_jax.world.navgraph import step_pose


def _librosa_mag(x: np.ndarray) -> np.ndarray:
    return np.abs(
        librosa.stft(
            x,
            n_fft=1023,
            hop_length=512,
            win_length=1023,
            window="hann",
            center=True,
            pad_mode="reflect",
        )
    )


def test_mixture_matches_scipy_reference(banks):
    params = near_params()
    obs, state, info = jax.jit(core.reset_with_info, static_argnums=1)(
        jax.random.PRNGKey(3), params, banks
    )
    s, n, h = int(state.scene), int(state.node), int(state.heading)
    clips = np.asarray(banks.sounds.clips)[np.asarray(state.src_clips)]
    rir = np.asarray(banks.acoustics.rir)
    waves = []
    for i, src in enumerate(np.asarray(state.src_nodes)):
        # periodic source: linear convolution of two periods, keep the second one
        two = np.tile(clips[i], 2)
        waves.append(
            np.stack(
                [
                    scipy.signal.fftconvolve(two, rir[s, n, h, src, ear])[16000:32000]
                    for ear in (0, 1)
                ]
            )
        )
    mix = np.mean(waves, axis=0)
    ref = np.log1p(_librosa_mag(mix))  # [2, 512, 32]
    got = np.moveaxis(np.asarray(obs.mix_mag), -1, 0)
    np.testing.assert_allclose(got, ref, rtol=1e-3, atol=2e-4)
    tgt = np.moveaxis(np.asarray(info["target_bin_mag"]), -1, 0)
    np.testing.assert_allclose(tgt, _librosa_mag(waves[0]), rtol=1e-3, atol=2e-3)
    mono = _librosa_mag(clips[0])
    mono *= 1.2 / np.sqrt(np.mean(mono**2))
    np.testing.assert_allclose(np.asarray(info["target_mono_mag"]), mono, rtol=1e-3, atol=1e-3)
    assert np.sqrt(np.mean(np.asarray(info["target_mono_mag"]) ** 2)) == pytest.approx(
        1.2, rel=1e-4
    )
    np.testing.assert_array_equal(obs.rgb, np.asarray(banks.scenes.rgb)[s, n, h])
    assert int(obs.target_class) == int(state.src_classes[0])


@pytest.mark.parametrize(
    "params", [near_params(), far_params(), far_params(num_sources=3), EnvParams(task="passive"),
               far_params(far_start_from="target")]
)
def test_episode_rules_hold_over_many_episodes(banks, params):
    k = params.num_sources

    def sample(key, banks):
        k1, k2, k3 = jax.random.split(key, 3)
        scene = jax.random.randint(k1, (), 0, 2)
        src, start, ok = core.sample_sources_and_start(k2, params, banks, scene)
        return scene, src, start, core.sample_classes(k3, k), ok

    keys = jax.random.split(jax.random.PRNGKey(0), 3000)
    scene, src, start, cls, ok = jax.jit(jax.vmap(sample, in_axes=(0, None)))(keys, banks)
    scene, src, start, cls, ok = map(np.asarray, (scene, src, start, cls, ok))
    assert ok.all()
    geo = np.asarray(banks.scenes.geodesic)
    num = np.asarray(banks.scenes.num_nodes)
    assert np.all(src < num[scene, None]) and np.all(start < num[scene])
    for i in range(k):
        for j in range(i + 1, k):
            assert np.all(geo[scene, src[:, i], src[:, j]] >= 8.0)  # >= 8 m apart, distinct
    d = geo[scene[:, None], start[:, None], src]
    if params.task == "near":
        np.testing.assert_array_equal(start, src[:, 0])
    elif params.task == "passive":
        assert len(np.unique(start)) > 50 and np.mean(start == src[:, 0]) < 0.05
    elif params.far_start_from == "every":
        assert np.all((d >= 4.0) & (d <= 12.0))
    else:  # 4-12 m from the target alone: some starts are nearer a distractor than 4 m
        assert np.all((d[:, 0] >= 4.0) & (d[:, 0] <= 12.0))
        assert np.mean(d[:, 1] < 4.0) > 0.02
    assert np.all(cls[:, 0] <= 10)  # target: a speaker or music
    assert all(len(set(row)) == k for row in cls.tolist())  # distinct classes
    assert len(np.unique(cls[:, 0])) == 11 and len(np.unique(cls[:, 1:])) == 12
    assert len(np.unique(scene)) == 2 and len(np.unique(src[:, 0])) > 50


def test_clips_come_from_the_requested_split(banks):
    for split in (0, 1, 2):
        params = EnvParams(sound_split=split)
        keys = jax.random.split(jax.random.PRNGKey(split), 200)
        cls = jax.vmap(lambda kk: core.sample_classes(kk, 2))(keys)
        idx = jax.vmap(core.sample_clips, in_axes=(0, None, None, 0))(keys, params, banks, cls)
        idx = np.asarray(idx)
        assert np.all(np.asarray(banks.sounds.split)[idx] == split)
        np.testing.assert_array_equal(np.asarray(banks.sounds.label)[idx], np.asarray(cls))


def test_clips_of_draws_what_the_split_draws(banks):
    """Swapping split s's clip index into row 0 (how heard and unheard share one compiled
    evaluation) draws exactly the clips EnvParams(sound_split=s) draws, key for key."""
    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    cls = jax.vmap(lambda kk: core.sample_classes(kk, 2))(keys)
    draw = jax.vmap(core.sample_clips, in_axes=(0, None, None, 0))
    for split in (0, 1, 2):
        want = draw(keys, EnvParams(sound_split=split), banks, cls)
        got = draw(keys, EnvParams(sound_split=0), core.clips_of(banks, split), cls)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_heard_and_unheard_mean_one_thing_on_every_split():
    from m2h_jax.env.types import describe_sounds, sound_split

    assert [sound_split("heard", s) for s in ("train", "val", "test")] == [0, 0, 0]
    assert [sound_split("unheard", s) for s in ("val", "test")] == [1, 2]
    assert describe_sounds("unheard", "val") == "val scenes, unheard sounds (val clips)"
    assert describe_sounds("heard", "test") == "test scenes, heard sounds (train clips)"
    with pytest.raises(ValueError, match="sounds"):
        sound_split("seen", "val")


def test_moves_follow_next_node_and_compile_once(banks):
    params = near_params()
    B = 4
    reset = jax.jit(jax.vmap(core.reset, in_axes=(0, None, None)), static_argnums=1)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(keys, state, actions, banks):
        return jax.vmap(core.step, in_axes=(0, 0, 0, None, None))(
            keys, state, actions, params, banks
        )

    _, state = reset(jax.random.split(jax.random.PRNGKey(1), B), params, banks)
    nxt = np.asarray(banks.scenes.next_node)
    rng = np.random.default_rng(0)
    moved = 0
    for t in range(12):
        a = rng.integers(0, 3, B)
        before = (np.asarray(state.node), np.asarray(state.heading))
        _, state, reward, done, info = step(
            jax.random.split(jax.random.PRNGKey(t), B), state, jnp.asarray(a, jnp.int32), banks
        )
        for b in range(B):
            want = step_pose(
                nxt[int(state.scene[b])], int(before[0][b]), int(before[1][b]), int(a[b])
            )
            assert (int(state.node[b]), int(state.heading[b])) == want
            moved += int(want[0] != before[0][b])
        np.testing.assert_array_equal(np.asarray(state.t), t + 1)
        assert np.all(np.asarray(done) == (t + 1 >= params.max_steps))
        np.testing.assert_array_equal(reward, 0.0)
    assert moved > 0
    # new bank contents of the same shapes: no retrace (banks are arguments, not constants)
    banks2 = banks.replace(sounds=banks.sounds.replace(clips=banks.sounds.clips * 0.5))
    step(jax.random.split(jax.random.PRNGKey(99), B), state, jnp.zeros(B, jnp.int32), banks2)


def test_nav_reward_is_geodesic_progress(banks):
    params = far_params(reward="nav")
    _, state = jax.jit(core.reset, static_argnums=1)(jax.random.PRNGKey(5), params, banks)
    geo = np.asarray(banks.scenes.geodesic)[int(state.scene)]
    tgt = int(state.src_nodes[0])
    step = jax.jit(core.step, static_argnums=3)
    total = 0.0
    for t in range(15):
        d0 = geo[int(state.node), tgt]
        _, state, r, _, info = step(
            jax.random.PRNGKey(t), state, jnp.int32(t % 3 == 2), params, banks
        )
        d1 = geo[int(state.node), tgt]
        assert float(r) == pytest.approx(d0 - d1)
        assert float(info["distance_to_target"]) == d1
        total += float(r)
    assert total == pytest.approx(float(state.start_distance) - geo[int(state.node), tgt])


def test_microphone_noise_has_the_requested_snr(banks):
    key = jax.random.PRNGKey(0)
    wave = jax.random.normal(key, (2, 16000)) * jnp.array([[1.0], [3.0]])
    noisy = core.add_noise(jax.random.PRNGKey(1), wave, 10.0)
    noise = np.asarray(noisy - wave)
    snr = 10 * np.log10(np.mean(np.asarray(wave) ** 2, 1) / np.mean(noise**2, 1))
    np.testing.assert_allclose(snr, 10.0, atol=0.2)
    assert core.add_noise(key, wave, None) is wave


def test_gymnax_wrapper_autoresets_under_log_wrapper(banks):
    purerl = pytest.importorskip("gymnax.wrappers.purerl")
    env = purerl.LogWrapper(Move2HearGymnax(EnvParams(max_steps=3), banks))
    params = env.default_params
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    assert obs.mix_mag.shape == (512, 32, 2)
    step = jax.jit(env.step)
    t_seen = []
    for t in range(7):
        action = env.action_space(params).sample(jax.random.PRNGKey(t))
        obs, state, r, term, trunc, info = step(jax.random.PRNGKey(100 + t), state, action, params)
        t_seen.append(int(state.env_state.time))
        assert not bool(term)
        assert bool(trunc) == ((t + 1) % 3 == 0)
    assert t_seen == [1, 2, 0, 1, 2, 0, 1]  # auto-reset after T = 3 steps
    assert env.observation_space(params).spaces["rgb"].shape == (12, 16, 3)


def test_impossible_rules_are_reported_not_hidden(banks):
    """A scene too small for the rules yields episode_valid False (never a silent violation)."""
    params = EnvParams(task="far", min_source_separation=1000.0, max_sampling_tries=4)
    _, _, info = jax.jit(core.reset_with_info, static_argnums=1)(
        jax.random.PRNGKey(0), params, banks
    )
    assert not bool(info["episode_valid"])
    _, _, info = jax.jit(core.reset_with_info, static_argnums=1)(
        jax.random.PRNGKey(0), far_params(), banks
    )
    assert bool(info["episode_valid"])
