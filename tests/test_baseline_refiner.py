"""A heuristic baseline's own f_R (m2h_jax.training.baseline_refiner): its budget equals Move2Hear's
f_R's (hand-counted env steps and updates), it starts from the f_R Move2Hear's run starts
from, one chunk is its episodes plus U refiner updates on them (recomputed step by step), and
the run folder trains, resumes and is found by the evaluation."""

from __future__ import annotations

import json
import shutil

import jax
import numpy as np
import pytest
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax.agents.episodes import run_episodes
from m2h_jax.agents.policies import Policy, heuristic
from m2h_jax.config import ConfigError, load_config
from m2h_jax.rl import cyclic, learners
from m2h_jax.rl import refiner as fr
from m2h_jax.runs import PRESETS, policy_run_dir
from m2h_jax.training import baseline_refiner as br

L = learners.LEARNERS

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_budget_matches_move2hears_refiner_by_hand():
    """cpu preset: Move2Hear's cycle is U = 6 rollouts of 20 steps on 16 envs = 1920 env
    steps, then 6 refiner updates. Near (T = 20): 96 whole episodes = 1920 steps exactly; far
    (T = 100): 19.2 episodes' worth, so 20 envs = 2000 steps (+4 %)."""
    cfg = load_config(None, list(PRESETS["cpu"]))
    near = learners.spec_from_config(cfg, "near", cfg.nets)
    far = learners.spec_from_config(cfg, "far", cfg.nets)
    assert (br.cycle_envs(near), br.env_steps_per_cycle(near)) == (96, 1920)
    assert (br.cycle_envs(far), br.env_steps_per_cycle(far)) == (20, 2000)
    # 360 refiner updates = 60 cycles, as Move2Hear's 360 PPO updates carry 360 refiner updates.
    assert br.refiner_env_steps(near, 360) == 60 * 1920 == 360 * 20 * 16
    assert br.refiner_env_steps(far, 360) == 60 * 2000
    # f_R examples per cycle: Move2Hear stores U x (rollout + 1) x num_envs = 2016; whole
    # episodes store T + 1 each: 96 x 21 = 2016 near, 20 x 101 = 2020 far.
    assert near.refiner_examples == far.refiner_examples == 2016
    assert (br.cycle_examples(near), br.cycle_examples(far)) == (2016, 2020)
    # The paper preset passes every stored example (refiner_batch 0), 64 envs: far 8064
    # examples need 80 episodes (8080), more than the 77 that hold its 7680 env steps.
    paper = load_config(None, list(PRESETS["paper"]))
    pfar = learners.spec_from_config(paper, "far", paper.nets)
    assert pfar.refiner_examples == 6 * 21 * 64 == 8064
    assert (br.cycle_envs(pfar), br.cycle_examples(pfar)) == (80, 8080)


def test_starts_from_move2hears_initial_refiner(world):  # noqa: F811
    banks, seps = world
    spec = learners.spec_from_config(load_config(None, SMOKE), "near", NET)
    key = jax.random.PRNGKey(7)
    m2h = cyclic.init_train_state(key, spec, seps, banks).refiner
    own = br.init_state(key, spec)
    for a, b in zip(_leaves(m2h), _leaves(own.refiner), strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(own.update) == 0


@pytest.mark.parametrize("kind", ["stand", "random"])
def test_chunk_is_own_episodes_then_u_refiner_updates(world, kind):  # noqa: F811
    """One cycle recomputed from its parts: the agent's episodes on cycle_envs envs with the
    f_R being trained, then U refiner updates (fold_in keys) on all their examples."""
    banks, seps = world
    spec = learners.spec_from_config(load_config(None, SMOKE), "near", NET)  # U = 2, 2 envs
    agent = heuristic(kind, NET)
    state = br.init_state(jax.random.PRNGKey(0), spec)
    key = jax.random.PRNGKey(3)
    new, m = br.make_chunk(spec, agent)(state, key, seps, banks)
    assert int(new.update) == spec.ppo.cycle * spec.ppo.chunk_cycles == 2
    assert set(m) >= {"refiner_loss", "episode_si_sdr", "episode_L_R", "all_finite"}

    k_ep, k_up = jax.random.split(jax.random.fold_in(key, 0))
    n = br.cycle_envs(spec)
    out, data = jax.jit(run_episodes, static_argnums=(1, 2, 7))(
        k_ep, spec, agent, {}, state.refiner, seps, banks, n)
    data = fr.flatten(data)
    assert data.mono.shape[0] == n * (spec.env.max_steps + 1)
    if kind == "stand":  # Stand In-Place never leaves its start pose
        assert np.all(np.asarray(out["node"]) == np.asarray(out["node"])[:1])
    ropt = fr.refiner_optimizer(spec)
    update = jax.jit(lambda k, r: fr.refiner_update(k, spec, r, ropt, data))
    r = state.refiner
    for i in range(spec.ppo.cycle):
        r, _ = update(jax.random.fold_in(k_up, i), r)
    for a, b in zip(_leaves(r), _leaves(new.refiner), strict=True):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-6)
    assert any(not np.array_equal(a, b) for a, b in
               zip(_leaves(state.refiner.params), _leaves(new.refiner.params)))  # fmt: skip


def test_run_folders_and_refusals():
    """Each baseline trains in a folder of its own; nav options (pi_N's) leave it alone;
    DoA is near-target only."""
    from m2h_jax.training.baseline_refiner import check_baseline

    cfg = load_config(None, list(PRESETS["cpu"]))
    stand = policy_run_dir(cfg, "cpu", "near", L["stand"])
    assert stand.name.startswith("stand-near-cpu-")
    assert stand != policy_run_dir(cfg, "cpu", "near", L["random"])
    nav = load_config(None, [*PRESETS["cpu"], "nav.entropy_coef=0.01", "nav.aux_coef=1.0"])
    assert policy_run_dir(nav, "cpu", "far", L["stand"]) == policy_run_dir(cfg, "cpu", "far",
                                                                           L["stand"])
    check_baseline("near", L["doa"])
    with pytest.raises(ConfigError, match="doa has no far-target f_R run"):
        check_baseline("far", L["doa"])
    with pytest.raises(ConfigError, match="novelty has no near-target f_R run"):
        check_baseline("near", L["novelty"])


def test_train_resume_and_evaluation_reads_it(world, tmp_path, monkeypatch):  # noqa: F811
    """A run stopped after its first chunk resumes to the same f_R as an uninterrupted run;
    the finished run is what the evaluation's Stand In-Place uses (no adaptation)."""
    from m2h_jax.eval import suite
    from m2h_jax.training import baseline_refiner as tb

    banks, seps = world
    cfg = load_config(None, SMOKE)
    monkeypatch.setattr(tb, "ensure_separators", lambda *a, **k: seps)
    monkeypatch.setattr(tb, "load_env_banks", lambda *a, **k: banks)
    kw = dict(progress=False)
    stand = L["stand"]
    whole = tb.train_baseline_refiner(cfg, "smoke", "near", stand, tmp_path / "a", False, **kw)
    tb.train_baseline_refiner(cfg, "smoke", "near", stand, tmp_path / "b", False,
                              max_chunks=1, **kw)  # fmt: skip
    assert not (tmp_path / "b/final_eval.json").exists()
    resumed = tb.train_baseline_refiner(cfg, "smoke", "near", stand, tmp_path / "b", True, **kw)
    for out in (whole, resumed):
        assert out["update"] == cfg.ppo.updates and out["env_steps"] == 0
        assert out["refiner_env_steps"] == 2 * br.env_steps_per_cycle(
            learners.spec_from_config(cfg, "near", NET))  # 4 updates = 2 cycles of U = 2
    a = tb.load_finished_baseline(cfg, "near", L["stand"], tmp_path / "a")
    b = tb.load_finished_baseline(cfg, "near", L["stand"], tmp_path / "b")
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    # A damaged last checkpoint: the restore falls back to update 2, which is not finished.
    shutil.copytree(tmp_path / "a", tmp_path / "c")
    last = max((p for p in (tmp_path / "c/ckpt/4").rglob("*") if p.is_file()),
               key=lambda p: p.stat().st_size)  # fmt: skip
    last.write_bytes(last.read_bytes()[:16])
    assert tb.load_finished_baseline(cfg, "near", L["stand"], tmp_path / "c") is None
    info = json.loads((tmp_path / "a/final_eval.json").read_text())
    assert (info["task"], info["learner"]) == ("near", "stand")
    assert [h["update"] for h in info["history"]] == [0, 2, 4]

    spec = learners.spec_from_config(cfg, "near", NET)
    main = suite.Method("move2hear", Policy(NET), {}, br.init_state(
        jax.random.PRNGKey(1), spec).refiner, spec)  # fmt: skip
    # The folder the evaluation reads is the one `train --learner stand` writes.
    assert suite.baseline_refiner_dir(cfg, "smoke", "near", L["stand"]) == policy_run_dir(
        cfg, "smoke", "near", L["stand"])
    runs = {"stand": tmp_path / "a"}
    monkeypatch.setattr(suite, "baseline_refiner_dir",
                        lambda cfg, preset, task, r: runs.get(r.name, tmp_path / "none"))
    methods = suite.heuristic_methods(cfg, "smoke", "near", main, seps, banks, n_adapt=3,
                                      wanted=lambda k: k in ("stand", "random"))  # fmt: skip
    by = {m.id: m for m in methods}
    assert by["stand"].name == "Stand In-Place"
    assert by["stand"].adapt is None  # its own trained f_R, read from the run
    for x, y in zip(_leaves(by["stand"].refiner), _leaves(a), strict=True):
        np.testing.assert_array_equal(x, y)
    assert by["random"].adapt is not None  # no run: adapted from Move2Hear's, as before
    assert by["stand"].refiner_source == f"own: {tmp_path / 'a'}"
    assert by["random"].refiner_source.startswith("adapted: 3 updates")
    assert by["stand"].fingerprint != by["random"].fingerprint
