"""Move2Hear policy training on the tiny fixture world: the chunk compiles once, a smoke run
finishes, a stopped run resumes to the same parameters, a non-finite update keeps the last
good checkpoint, and 1 vs 2 devices agree (subprocess)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from m2h_jax.config import load_config
from m2h_jax.nets import NoveltyPolicy, preset
from m2h_jax.rl import cyclic, learners, rollout
from m2h_jax.rl import pretrain as pt

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

NET = preset("smoke", impl="plain")

SMOKE = [
    "nets.preset=smoke",
    "nets.impl=plain",  # as the smoke preset of m2h_jax.train: compiles ~2x faster
    "ppo.num_envs=2",
    "ppo.cycle=2",
    "ppo.updates=4",
    "ppo.eval_every=2",
    "ppo.ckpt_every=2",
    "ppo.refiner_epochs=1",
    "ppo.refiner_batch=16",
    "policy_eval.episodes=2",
]


def upscale_rgb(banks):
    """The fixture renders 16x12; E_V's conv stack needs >= 36 px."""
    rgb = np.asarray(banks.scenes.rgb).repeat(3, -3).repeat(3, -2)
    return banks.replace(scenes=banks.scenes.replace(rgb=jnp.asarray(rgb)))


@pytest.fixture(scope="module")
def world(banks):
    net = NET
    st = pt.init_separators(jax.random.PRNGKey(0), net, pt.make_optimizer(1e-3, 1e-5))
    seps = pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None,
                             step=st.step)  # fmt: skip
    return upscale_rgb(banks), seps


def _params(state):
    return [np.asarray(x) for x in jax.tree.leaves((state.policy.params, state.refiner))]


def test_quality_reward_telescopes(world):
    """Return of an episode = L^R_0 - (1 + 10) L^R_T (paper reward, our index convention)."""
    banks, seps = world
    cfg = load_config(None, SMOKE)
    spec = learners.spec_from_config(cfg, "near", NET)
    state = cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
    l0 = state.carry.sep.loss_r
    carry, trs, _ = jax.jit(
        lambda s: rollout.rollout(
            jax.random.PRNGKey(2), spec, s.policy.params, s.refiner, seps, banks, s.carry
        )  # fmt: skip
    )(state)
    lt = carry.sep.loss_r
    np.testing.assert_allclose(trs.reward.sum(0), l0 - 11.0 * lt, rtol=1e-4, atol=1e-5)
    done = trs.done[:, 0]
    assert bool(done[-1]) and not bool(done[:-1].any())
    assert bool(trs.episode_start[0].all()) and not bool(trs.episode_start[1:].any())


@dataclass(frozen=True)
class QuietLearner(learners.Learner):
    """A learner of this test's own: the views-only network of Novelty, rewarded after each
    step with minus f_R's loss on the new observation (-L^R_{t+1})."""

    kind: ClassVar[str] = "quiet"
    label: ClassVar[str] = "quiet"

    def module(self, net):
        return NoveltyPolicy(net)

    def inputs(self, carry):
        return {"rgb": carry.rgb}

    def reward(self, ctx, terminal_coef):
        return -ctx.loss_after


def test_a_learner_of_ones_own_trains_through_the_same_driver(world, tmp_path):
    """train_policy takes a Recipe, so a learner defined outside m2h_jax trains, validates and
    checkpoints like the registry's, in a run folder named after it."""
    from m2h_jax.runs import policy_run_dir
    from m2h_jax.training.policy import train_policy

    banks, seps = world
    cfg = load_config(None, [*SMOKE, "ppo.updates=2"])
    mine = learners.Recipe("quiet", near=QuietLearner)
    state, spec, history = train_policy(cfg, "near", tmp_path / "run", False, seps, banks,
                                        banks, progress=False, learner=mine)  # fmt: skip
    assert isinstance(spec.learner, QuietLearner) and int(state.update) == 2
    assert [h["update"] for h in history] == [0, 2]
    # The return of -L^R per step is negative; the quality reward's telescopes to L_0 - 11 L_T.
    assert all(np.isfinite(h["heard"]["return"]) and h["heard"]["return"] < 0 for h in history)
    assert (tmp_path / "run" / "ckpt" / "2").is_dir()
    assert policy_run_dir(cfg, "smoke", "near", mine).name.startswith("quiet-near-smoke-")
    assert mine.tasks() == ("near",) and not mine.reads_nav("far")


def test_chunk_compiles_once_and_smoke_trains(world, tmp_path):
    from m2h_jax.training.policy import train_policy

    banks, seps = world
    cfg = load_config(None, SMOKE)
    t0 = time.perf_counter()
    state, spec, history = train_policy(
        cfg, "near", tmp_path / "run", False, seps, banks, banks, progress=False
    )
    wall = time.perf_counter() - t0
    assert int(state.update) == 4
    assert [h["update"] for h in history] == [0, 2, 4]
    # every val record holds both sound conditions, measured on the same episodes
    assert all(np.isfinite(h[s]["si_sdr"]) for h in history for s in ("heard", "unheard"))
    assert wall < 600, wall  # a hang guard only: timings belong to benchmarks (DESIGN §9)
    chunk = cyclic.make_chunk(spec)
    s1, _ = chunk(state, jax.random.PRNGKey(0), seps, banks)
    chunk(s1, jax.random.PRNGKey(0), seps, banks)
    assert chunk._cache_size() == 1


@pytest.mark.slow
def test_resume_equals_uninterrupted_and_nan_keeps_checkpoint(world, tmp_path, monkeypatch):
    from m2h_jax.runlog import Checkpoints
    from m2h_jax.training import policy as tp

    banks, seps = world
    cfg = load_config(None, SMOKE)
    full, _, _ = tp.train_policy(cfg, "near", tmp_path / "a", False, seps, banks, banks, False)
    # "Killed" after its first chunk (checkpoint at update 2), then resumed.
    part, _, _ = tp.train_policy(cfg, "near", tmp_path / "b", False, seps, banks, banks, False,
                                 max_chunks=1)  # fmt: skip
    assert int(part.update) == 2
    resumed, _, hist = tp.train_policy(cfg, "near", tmp_path / "b", True, seps, banks, banks,
                                       False)  # fmt: skip
    assert int(resumed.update) == 4
    assert [h["update"] for h in hist] == [0, 2, 4]
    for a, b in zip(_params(full), _params(resumed), strict=True):
        np.testing.assert_array_equal(a, b)

    # A non-finite update stops training and leaves the last good checkpoint in place.
    real = cyclic.make_chunk

    def poisoned(spec, constrain=None, jit=True):
        inner = real(spec, constrain or (lambda t, a: t), jit=False)

        def chunk(state, key, s, b):
            st, m = inner(state, key, s, b)
            p = jax.tree.map(lambda x: x * jnp.nan, st.policy.params)
            return st.replace(policy=st.policy.replace(params=p)), {**m, "all_finite": 0.0}

        return jax.jit(chunk)

    monkeypatch.setattr(cyclic, "make_chunk", poisoned)
    cfg6 = load_config(None, [*SMOKE, "ppo.updates=6"])
    with pytest.raises(FloatingPointError, match="last good checkpoint"):
        tp.train_policy(cfg6, "near", tmp_path / "b", True, seps, banks, banks, False,
                        allow_changes=("ppo.updates",))  # (it sets the lr decay)
    ck = Checkpoints(tmp_path / "b" / "ckpt")
    assert ck.latest_step() == 4
    ck.close()


_TWO_DEVICES = r"""
import os, sys
sys.path.insert(0, {tests!r})
import jax, jax.numpy as jnp, numpy as np
assert jax.device_count() == 2, jax.devices()
import conftest
from test_train_policy import upscale_rgb, SMOKE
from m2h_jax.config import load_config
from m2h_jax.nets import preset
from m2h_jax.rl import cyclic, learners, pretrain as pt, sharding
banks = upscale_rgb(conftest.banks.__wrapped__())
net = preset("smoke", impl="plain")
st = pt.init_separators(jax.random.PRNGKey(0), net, pt.make_optimizer(1e-3, 1e-5))
seps = pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None, step=st.step)
cfg = load_config(None, SMOKE + ["ppo.minibatches=2"])
spec = learners.spec_from_config(cfg, "near", net)
state0 = cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
out = []
for n in (1, 2):
    mesh = sharding.make_mesh(n)
    s = sharding.place_train_state(state0, mesh)
    chunk = cyclic.make_chunk(spec, sharding.make_constrain(mesh))
    s, m = chunk(s, jax.random.PRNGKey(2), sharding.replicate(seps, mesh),
                 sharding.replicate(banks, mesh))
    if n == 2:
        assert len(s.carry.h.sharding.device_set) == 2
    out.append(jax.device_get((s.policy.params, s.refiner.params, m)))
for a, b in zip(jax.tree.leaves(out[0]), jax.tree.leaves(out[1])):
    np.testing.assert_allclose(a, b, rtol=2e-3, atol=2e-5)
print("OK")
"""


@pytest.mark.slow
def test_one_vs_two_devices_same_update():
    tests = str(Path(__file__).resolve().parent)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    r = subprocess.run(
        [sys.executable, "-c", _TWO_DEVICES.format(tests=tests)],
        env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout[-2000:] + r.stderr[-4000:]


def test_episode_rules_follow_the_world_config():
    """The env samples episodes under the same rules the world accepted its scenes with."""
    cfg = load_config(None, ["world.min_source_separation=5.0", "world.far_start_range=[3, 9]"])
    for task in ("near", "far"):
        spec = learners.spec_from_config(cfg, task, preset("smoke"))
        assert spec.env.min_source_separation == 5.0
        assert spec.env.far_start_range == (3.0, 9.0)


def test_nav_start_range_narrows_training_starts_only(world):
    """ppo.nav_start_range: far-target training episodes start within it of every source;
    the spec that validation and evaluation use keeps the world's range; near is untouched."""
    from m2h_jax.env.core import reset_with_info

    banks, _ = world
    rules = ["world.min_source_separation=3.0", "world.far_start_range=[1, 6]"]
    cfg = load_config(None, rules + ["ppo.nav_start_range=[1, 2]"])
    spec = learners.spec_from_config(cfg, "far", NET)
    train = learners.training_spec(cfg, spec)
    assert spec.env.far_start_range == (1.0, 6.0)
    assert train.env.far_start_range == (1.0, 2.0)
    near = learners.spec_from_config(cfg, "near", NET)
    assert learners.training_spec(cfg, near) is near
    plain = load_config(None, rules)
    far_plain = learners.spec_from_config(plain, "far", NET)
    assert learners.training_spec(plain, far_plain) is far_plain

    keys = jax.random.split(jax.random.PRNGKey(3), 64)

    def starts(env):
        draw = jax.vmap(lambda k, b: reset_with_info(k, env, b), in_axes=(0, None))
        _, state, info = draw(keys, banks)
        geo = np.asarray(banks.scenes.geodesic)
        s, n, src = (np.asarray(x) for x in (state.scene, state.node, state.src_nodes))
        d = geo[s[:, None], n[:, None], src]  # [64, k] start -> every source
        return d, np.asarray(info["episode_valid"])

    d_train, ok_train = starts(train.env)
    d_world, ok_world = starts(spec.env)
    assert ok_train.all() and ok_world.all()
    assert (d_train >= 1.0).all() and (d_train <= 2.0).all()
    assert (d_world >= 1.0).all() and (d_world <= 6.0).all()
    assert d_world.max() > 2.0  # the world's range does reach beyond the curriculum's

    from m2h_jax.config import ConfigError
    from m2h_jax.training.policy import check_start_range

    check_start_range(train, banks)  # every fixture scene hosts 1-2 m starts
    far_cfg = load_config(None, rules + ["ppo.nav_start_range=[40, 50]"])
    empty = learners.training_spec(far_cfg, spec)
    with pytest.raises(ConfigError, match=r"nav.start_range \(formerly ppo.nav_start_range\): "
                                          r"\[40, 50\] m leaves train scenes \[0, 1\]"):
        check_start_range(empty, banks)


def test_nav_aux_head_far_only_and_trains(world):
    """ppo.nav_aux_coef: pi_N (far) gets the auxiliary head, pi_Q (near) and the far Novelty
    baseline do not; the rollout's targets are the unit vector of the target's egocentric
    azimuth, checked against the scene geometry by hand; one chunk trains it (finite aux_loss),
    and acting without the head gives the same logits as with it."""
    from m2h_jax.env.core import direction_labels

    banks, seps = world
    cfg = load_config(None, SMOKE + ["ppo.nav_aux_coef=0.5", "ppo.rollout=4", "ppo.far_steps=8",
                                  "ppo.near_steps=4"])
    spec = learners.spec_from_config(cfg, "far", NET)
    assert (spec.aux_coef, spec.aux_dim) == (0.5, 2)
    assert learners.spec_from_config(cfg, "near", NET).aux_dim == 0
    assert learners.spec_from_config(cfg, "far", NET, learners.LEARNERS["novelty"]).aux_dim == 0
    assert learners.spec_from_config(cfg, "far", NET, learners.LEARNERS["avnav"]).aux_dim == 2
    assert learners.spec_from_config(load_config(None, SMOKE), "far", NET).aux_dim == 0

    state = cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
    assert "aux_head" in state.policy.params["actor_critic"]
    _, trs, _ = jax.jit(
        lambda s: rollout.rollout(
            jax.random.PRNGKey(2), spec, s.policy.params, s.refiner, seps, banks, s.carry
        )  # fmt: skip
    )(state)
    assert trs.aux_target.shape == (spec.rollout, spec.num_envs, 2)
    # Hand check at the first step: the target's bearing in the scene frame minus the heading.
    es = state.carry.env_state
    xy = np.asarray(banks.scenes.node_xy)
    s, node, tgt, hd = (np.asarray(a) for a in (es.scene, es.node, es.src_nodes[:, 0],
                                                 es.heading))  # fmt: skip
    v = xy[s, tgt] - xy[s, node]
    az = np.arctan2(v[:, 1], v[:, 0]) - hd * np.pi / 2
    np.testing.assert_allclose(np.asarray(trs.aux_target[0]),
                               np.stack([np.cos(az), np.sin(az)], -1), atol=1e-5)  # fmt: skip
    lab = direction_labels(es, banks)
    np.testing.assert_allclose(np.cos(np.asarray(lab["azimuth"])), np.cos(az), atol=1e-5)

    inputs = jax.tree.map(lambda a: a[:1], trs.inputs)
    h0 = jnp.zeros((spec.num_envs, NET.gru_hidden))
    start = trs.episode_start[:1]
    _, logits, values = rollout.policy_apply(spec.learner, spec.policy_net, state.policy.params,
                                             h0, inputs, start)  # fmt: skip
    _, l2, v2, aux = rollout.policy_apply_aux(spec.learner, spec.policy_net, state.policy.params,
                                              h0, inputs, start)  # fmt: skip
    np.testing.assert_allclose(logits, l2, rtol=1e-6)
    np.testing.assert_allclose(values, v2, rtol=1e-6)
    assert aux.shape == (1, spec.num_envs, 2)

    chunk = cyclic.make_chunk(spec)
    new, m = chunk(state, jax.random.PRNGKey(0), seps, banks)
    assert np.isfinite(float(m["aux_loss"])) and float(m["aux_loss"]) > 0
    before = np.asarray(state.policy.params["actor_critic"]["aux_head"]["kernel"])
    after = np.asarray(new.policy.params["actor_critic"]["aux_head"]["kernel"])
    assert not np.allclose(before, after)


def test_warm_start_copies_weights_not_optimizer(world, tmp_path):
    """ppo.nav_init_from: pi_N's and f_R's weights (and f_R's BatchNorm statistics) come from
    the source checkpoint; Adam, the update count and the env carry stay the new run's; a
    source without a checkpoint or with other networks is a ConfigError naming the key."""
    from m2h_jax.config import ConfigError
    from m2h_jax.runlog import Checkpoints
    from m2h_jax.training.warm_start import warm_start

    banks, seps = world
    cfg = load_config(None, SMOKE + ["ppo.rollout=4", "ppo.far_steps=8", "ppo.near_steps=4"])
    spec = learners.spec_from_config(cfg, "far", NET)
    src = cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
    src = src.replace(update=jnp.asarray(7, jnp.int32),
                      refiner=src.refiner.replace(batch_stats=jax.tree.map(
                          lambda x: x + 1.0, src.refiner.batch_stats)))  # fmt: skip
    ck = Checkpoints(tmp_path / "src" / "ckpt")
    ck.save(7, src)
    ck.close()
    fresh = cyclic.init_train_state(jax.random.PRNGKey(2), spec, seps, banks)
    warm = warm_start(fresh, tmp_path / "src")
    for a, b in zip(jax.tree.leaves((src.policy.params, src.refiner.params,
                                     src.refiner.batch_stats)),
                    jax.tree.leaves((warm.policy.params, warm.refiner.params,
                                     warm.refiner.batch_stats)), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not all(np.allclose(a, b) for a, b in zip(jax.tree.leaves(fresh.policy.params),
                                                     jax.tree.leaves(src.policy.params)))
    for a, b in zip(jax.tree.leaves((fresh.policy.opt_state, fresh.refiner.opt_state,
                                     fresh.carry, fresh.update)),
                    jax.tree.leaves((warm.policy.opt_state, warm.refiner.opt_state,
                                     warm.carry, warm.update)), strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

    with pytest.raises(ConfigError, match=r"\(formerly ppo.nav_init_from\): .*holds no checkpoint"):
        warm_start(fresh, tmp_path / "nowhere")
    aux_cfg = load_config(None, [*SMOKE, "ppo.rollout=4", "ppo.far_steps=8", "ppo.near_steps=4",
                                 "ppo.nav_aux_coef=1.0"])
    aux_spec = learners.spec_from_config(aux_cfg, "far", NET)
    aux_state = cyclic.init_train_state(jax.random.PRNGKey(2), aux_spec, seps, banks)
    with pytest.raises(ConfigError, match=r"ppo.nav_init_from\): .*aux_head"):
        warm_start(aux_state, tmp_path / "src")


def test_warm_started_run_begins_where_its_source_ended(world, tmp_path):
    """train_policy with ppo.nav_init_from: its update-0 validation equals the source run's
    last one (same weights, same val episodes), and it then trains its own full schedule."""
    from m2h_jax.training.policy import train_policy

    banks, seps = world
    far = SMOKE + ["ppo.rollout=4", "ppo.far_steps=8", "ppo.near_steps=4", "ppo.updates=2"]
    src, _, h_src = train_policy(load_config(None, far), "far", tmp_path / "a", False, seps,
                                 banks, banks, progress=False)  # fmt: skip
    cfg = load_config(None, [*far, f"ppo.nav_init_from={tmp_path / 'a'}"])
    warm, _, h = train_policy(cfg, "far", tmp_path / "b", False, seps, banks, banks,
                              progress=False)  # fmt: skip
    assert int(src.update) == 2 and int(warm.update) == 2
    assert [x["update"] for x in h] == [0, 2]
    assert set(h_src[-1]) - {"update", "env_steps", "wall_s"} == {"heard", "unheard"}
    for s in ("heard", "unheard"):
        assert "si_sdr" in h_src[-1][s]
        for k in h_src[-1][s]:
            np.testing.assert_allclose(h[0][s][k], h_src[-1][s][k], rtol=1e-5, err_msg=k)


def test_warm_start_source_only_for_far_runs():
    """nav.init_from (alias ppo.nav_init_from) is a "far" option: every near-target run (whose
    folders ignore the key) starts from random weights; far pi_N and far learners use it."""
    from m2h_jax.training import warm_start

    nav = load_config(None, ["ppo.nav_init_from=runs/far-cpu-x"]).nav
    L = learners.LEARNERS
    for learner in ("move2hear", "avnav", "novelty"):
        assert warm_start.source(nav, "far", L[learner]) == Path("runs/far-cpu-x")
    for learner in ("move2hear", "novision", "novelty", "avnav"):
        assert warm_start.source(nav, "near", L[learner]) is None
    assert warm_start.source(load_config().nav, "far", L["move2hear"]) is None
