"""The evaluation runner (m2h_jax.eval.suite) and CLI: every method sees the same episodes, a
fixed seed gives identical results, the scenario pairs are named as the supplement's table, and
a missing run is refused with the command that trains it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax.agents.policies import Composite, Policy, heuristic
from m2h_jax.config import load_config
from m2h_jax.eval import runner as R
from m2h_jax.eval import suite as S
from m2h_jax.report import breakdowns
from m2h_jax.rl import cyclic, learners

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@pytest.fixture(scope="module")
def methods(world):  # noqa: F811
    banks, seps = world
    spec = learners.spec_from_config(load_config(None, SMOKE), "near", NET)
    st = cyclic.init_train_state(jax.random.PRNGKey(3), spec, seps, banks)
    net = spec.net
    return [
        S.Method("move2hear", Policy(net), {"pi": st.policy.params}, st.refiner, spec),
        S.Method("stand", heuristic("stand", net), {}, st.refiner, spec),
        S.Method("doa", heuristic("doa", net), {}, st.refiner, spec),
    ]


def test_same_episodes_for_every_method_and_deterministic(world, methods):  # noqa: F811
    banks, seps = world
    runner = R.Runner(seps, banks, n_envs=4, seed=7)
    res = {m.name: runner.run(m, episodes=6, seeds=2) for m in methods}
    again = R.Runner(seps, banks, n_envs=4, seed=7).run(methods[0], episodes=6, seeds=2)
    for k, v in res["Move2Hear"].items():
        np.testing.assert_array_equal(v, again[k], err_msg=k)
    T = methods[0].spec.env.max_steps
    for r in res.values():
        assert r["si_sdr"].shape == (2, 6) and np.all(np.isfinite(r["si_sdr"]))
        assert r["si_sdr_step_curve"].shape == (2, T + 1)
        for k in ("src_classes", "start_distance", "min_source_distance"):
            np.testing.assert_array_equal(r[k], res["Move2Hear"][k], err_msg=k)
    # Seeds draw different episodes; the final step's curve value is the final SI-SDR's mean.
    assert not np.array_equal(res["DoA"]["src_classes"][0], res["DoA"]["src_classes"][1])
    np.testing.assert_allclose(res["DoA"]["si_sdr_step_curve"][:, -1],
                               res["DoA"]["si_sdr"].mean(1), rtol=1e-4)  # fmt: skip
    # Stand In-Place never moves; a different seed for the runner changes the episodes.
    np.testing.assert_array_equal(res["Stand In-Place"]["path_length"], 0)
    assert np.all(np.isfinite(res["Stand In-Place"]["si_sdr_mixture"]))  # the reference row
    other = R.Runner(seps, banks, n_envs=4, seed=8).run(methods[1], episodes=6, seeds=1)
    assert not np.array_equal(other["src_classes"][0], res["Stand In-Place"]["src_classes"][0])


def test_variants_change_the_episode_rules(world, methods):  # noqa: F811
    banks, seps = world
    runner = R.Runner(seps, banks, n_envs=4, seed=7)
    base = runner.run(methods[1], episodes=4, seeds=1)
    k3 = runner.run(S.method_variant(methods[1], num_sources=3), episodes=4, seeds=1)
    noisy = runner.run(S.method_variant(methods[1], noise_snr_db=0.0), episodes=4, seeds=1)
    assert base["src_classes"].shape[-1] == 2 and k3["src_classes"].shape[-1] == 3
    assert not np.allclose(noisy["si_sdr_passive"], base["si_sdr_passive"])
    np.testing.assert_array_equal(noisy["src_classes"], base["src_classes"])
    # Heard / unheard: clips of the train / test split (one compiled function for both).
    split = np.asarray(banks.sounds.split)
    unheard = runner.run(S.method_variant(methods[1], sound_split=2), episodes=4, seeds=1)
    assert np.all(split[base["src_clips"]] == 0) and np.all(split[unheard["src_clips"]] == 2)
    np.testing.assert_array_equal(unheard["src_classes"], base["src_classes"])


def test_scenario_pairs():
    classes = np.array([[0, 3], [10, 2], [4, 11], [10, 11], [2, 11, 10], [10, 10, 1]],
                       dtype=object)  # fmt: skip
    two = np.array([c for c in classes[:4]], np.int32)
    np.testing.assert_array_equal(breakdowns.scenario_of(two),
                                  ["S vs S", "M vs S", "S vs B", "M vs B"])  # fmt: skip
    three = np.array([c for c in classes[4:]], np.int32)
    # With two distractors the harder one names the pair (speech > music > background).
    np.testing.assert_array_equal(breakdowns.scenario_of(three), ["S vs M", "M vs S"])


def test_cli_refuses_missing_runs(tmp_path, capsys):
    from m2h_jax.eval.cli import main

    rc = main(["--env", "near", "--preset", "smoke", "--set", "pretrain.steps=987655",
               "--out", str(tmp_path)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2
    assert "no finished separator pretraining" in err and "--stage pretrain" in err
    rc = main(["--env", "near", "--episodes", "0"])
    assert rc == 2 and "--episodes" in capsys.readouterr().err
    # A run folder of the wrong task, or no finished run at all, is refused by name.
    far = tmp_path / "far-run"
    far.mkdir()
    (far / "final_eval.json").write_text('{"task": "far", "learner": "move2hear"}')
    assert main(["--env", "near", "--run-dir", str(far)]) == 2
    err = capsys.readouterr().err
    assert str(far) in err and "far-target run" in err and "use --env far" in err
    assert main(["--env", "near", "--run-dir", str(tmp_path)]) == 2
    assert "not a finished policy run" in capsys.readouterr().err


def test_cached_run_reuses_matching_results(world, methods, tmp_path, monkeypatch):  # noqa: F811
    banks, seps = world
    runner = R.Runner(seps, banks, n_envs=4, seed=7)
    first = R.cached_run(runner, tmp_path, "heard", methods[1], 4, 1, sound_split=0)

    def boom(*a, **k):
        raise AssertionError("recomputed a cached result")

    monkeypatch.setattr(runner, "run", boom)
    again = R.cached_run(runner, tmp_path, "heard", methods[1], 4, 1, sound_split=0)
    for k, v in first.items():
        np.testing.assert_array_equal(v, again[k])
    # Other settings (episodes, variant) are not served from the cache.
    with pytest.raises(AssertionError, match="recomputed"):
        R.cached_run(runner, tmp_path, "heard", methods[1], 8, 1, sound_split=0)
    with pytest.raises(AssertionError, match="recomputed"):
        R.cached_run(runner, tmp_path, "heard", methods[1], 4, 1, sound_split=2)


def test_cached_run_mirrors_each_result_for_the_next_machine(world, methods, tmp_path,  # noqa: F811
                                                             monkeypatch):
    """With a mirror (a published evaluation's partial results), each new result is copied
    there; the next machine's empty cache, synced from it, serves it without running."""
    banks, seps = world
    runner = R.Runner(seps, banks, n_envs=4, seed=7)
    mirror = tmp_path / "published" / ".partial" / "near-run" / "eval" / "near-test" / "cache"
    first = R.cached_run(runner, tmp_path / "here", "heard", methods[1], 4, 1, mirror=mirror,
                         sound_split=0)  # fmt: skip
    (name,) = [p.name for p in (tmp_path / "here").iterdir()]
    assert [p.name for p in mirror.iterdir()] == [name]
    assert (mirror / name).read_bytes() == (tmp_path / "here" / name).read_bytes()
    fresh = tmp_path / "there"
    assert R.sync_cache(mirror, fresh) == [name]
    assert R.sync_cache(mirror, fresh) == []  # what the cache holds is not copied again
    assert R.sync_cache(tmp_path / "nothing", fresh) == []

    def boom(*a, **k):
        raise AssertionError("recomputed a mirrored result")

    monkeypatch.setattr(runner, "run", boom)
    again = R.cached_run(runner, fresh, "heard", methods[1], 4, 1, mirror=mirror, sound_split=0)
    for k, v in first.items():
        np.testing.assert_array_equal(v, again[k])


def test_a_published_evaluation_resumes_from_its_partial_results(tmp_path, monkeypatch, capsys):
    """eval --publish starts by copying published/.partial's results of its evaluation into
    out/cache, says so, and mirrors there; without --publish nothing is mirrored."""
    from m2h_jax import published
    from m2h_jax.eval.options import EvalOptions
    from m2h_jax.eval.session import _resume_published

    monkeypatch.chdir(tmp_path)
    run = Path("runs") / "near-mini-0123abcd"
    out = run / "eval" / "near-test"
    out.mkdir(parents=True)
    mirror = published.partial_dir(run, out) / "cache"
    mirror.mkdir(parents=True)
    (mirror / "heard__Move2Hear.npz").write_bytes(b"results")
    opts = EvalOptions(env="near", publish=True)
    assert _resume_published(opts, run, out) == mirror
    assert (out / "cache" / "heard__Move2Hear.npz").read_bytes() == b"results"
    assert "resuming: 1 cached results from published/.partial/" in capsys.readouterr().out
    assert _resume_published(EvalOptions(env="near"), run, out) is None
    assert _resume_published(opts, run, tmp_path / "elsewhere") is None  # not in the run


def test_cached_run_serves_old_files_and_reruns_incomplete_ones(world, methods, tmp_path):  # noqa: F811
    """A cache file written before the distractor distances existed still serves (without
    them); one that lacks a field the tables need is run again and rewritten in full."""
    banks, seps = world
    runner = R.Runner(seps, banks, n_envs=4, seed=7)
    first = R.cached_run(runner, tmp_path, "heard", methods[1], 4, 1, sound_split=0)
    (path,) = tmp_path.glob("heard__*.npz")
    with np.load(path) as z:
        full = {k: z[k] for k in z.files}
    later = ("distance_to_distractor", "start_distance_to_distractor")
    np.savez(path, **{k: v for k, v in full.items() if k not in later})
    old = R.cached_run(runner, tmp_path, "heard", methods[1], 4, 1, sound_split=0)
    assert not set(later) & set(old)
    np.testing.assert_array_equal(old["si_sdr"], first["si_sdr"])
    np.savez(path, **{k: v for k, v in full.items() if k != "path_length"})
    again = R.cached_run(runner, tmp_path, "heard", methods[1], 4, 1, sound_split=0)
    np.testing.assert_array_equal(again["path_length"], first["path_length"])
    with np.load(path) as z:
        assert {"path_length", *later} <= set(z.files)


def test_distance_to_the_nearest_distractor_by_hand(world):  # noqa: F811
    """distance_to_distractor (start and end) is the geodesic table read at the episode's
    scene, pose and distractor nodes, the minimum over distractors (k = 3 here); an agent
    that does not move ends where it started."""
    from m2h_jax.agents import episodes as ev

    banks, seps = world
    spec = learners.spec_from_config(load_config(None, SMOKE), "near", NET)
    spec = dataclasses.replace(spec, env=spec.env.replace(num_sources=3))
    st = cyclic.init_train_state(jax.random.PRNGKey(3), spec, seps, banks)
    geo = np.asarray(banks.scenes.geodesic)
    for kind in ("random", "stand"):
        out, _ = ev.run_episodes(jax.random.PRNGKey(11), spec, heuristic(kind, NET), {}, st.refiner,
                                 seps, banks, 4)  # fmt: skip
        out = jax.device_get(out)
        sc, nodes, src = out["scene"], out["node"], out["src_nodes"]
        assert src.shape == (4, 3)
        for i in range(4):
            for t, name in ((0, "start_distance_to_distractor"), (-1, "distance_to_distractor")):
                want = min(geo[sc[i], nodes[t, i], src[i, j]] for j in (1, 2))
                assert out[name][i] == pytest.approx(want), (kind, i, name)
        if kind == "stand":
            np.testing.assert_array_equal(out["distance_to_distractor"],
                                          out["start_distance_to_distractor"])  # fmt: skip
        else:
            assert (nodes[-1] != nodes[0]).any()  # the random agent moved


def test_mixture_reference_is_the_observed_mixture_scored_like_a_prediction(world):  # noqa: F811
    """evaluate.mixture_metrics (the table's "no separation" reference) re-renders the mixture
    at the pose; it must equal scoring the env's own observation of it (mean ear, RMS 1.2)."""
    import jax.numpy as jnp

    from m2h_jax import dsp
    from m2h_jax.agents import episodes as ev
    from m2h_jax.env import core
    from m2h_jax.rl import pretrain as pt

    banks, _ = world
    env = learners.spec_from_config(load_config(None, SMOKE), "near", NET).env
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    _, states, info = jax.vmap(core.reset_with_info, in_axes=(0, None, None))(keys, env, banks)
    got = jax.jit(ev.mixture_metrics)(states, banks)
    mag = pt.scale_to_rms(jnp.mean(info["mix_bin_mag"], axis=-1))
    want = dsp.separation_metrics(mag, info["target_mono_mag"], info["target_mono_phase"],
                                  stft_kind="orig")  # fmt: skip
    for k in ("si_sdr", "stft_distance"):
        np.testing.assert_allclose(np.asarray(got[k]), np.asarray(want[k]), rtol=1e-4, atol=1e-4)


def test_missing_run_hint_repeats_the_flags(tmp_path, monkeypatch):
    """A learned baseline trained under --set overrides lives in its own folder: the hint to
    train it must carry the same flags, or the command trains a run the evaluation won't find."""
    monkeypatch.chdir(tmp_path)
    cfg = load_config(None, SMOKE + ["ppo.nav_entropy_coef=0.01"])
    with pytest.raises(S.MissingRun) as e:
        S.restore_policy(cfg, "smoke", "far", learners.LEARNERS["novelty"], None, None,
                         train_flags=" --set ppo.nav_entropy_coef=0.01")  # fmt: skip
    msg = str(e.value)
    assert msg.endswith(
        "train it with: python -m m2h_jax.train --env far --learner novelty --preset smoke"
        " --set ppo.nav_entropy_coef=0.01"
    ), msg


def test_far_novision_hint_names_both_runs(tmp_path, monkeypatch):
    """The far-target w/o vision needs a near and a far novision run; with neither, the hint
    names the near one first and then the far one."""
    monkeypatch.chdir(tmp_path)
    cfg = load_config(None, SMOKE)
    with pytest.raises(S.MissingRun) as e:
        S.novision_method(cfg, "smoke", "far", None, None, None)
    msg = str(e.value)
    assert "python -m m2h_jax.train --env near --learner novision --preset smoke" in msg, msg
    assert msg.endswith("then train its far pi_N with --env far --learner novision)"), msg


def test_oracle_nav_walks_the_shortest_path_then_hands_over(world):  # noqa: F811
    """The privileged bound of the far ablations: pi_N replaced by the shortest path. With
    T_N = T it ends on the target wherever 3 d <= T (at most two turns per hop) and never
    farther than it started; it keeps pi_Q and f_R, and its own fingerprint."""
    banks, seps = world
    cfg = load_config(None, SMOKE + ["world.min_source_separation=3.0",
                                     "world.far_start_range=[1, 4]"])  # fmt: skip
    spec = learners.spec_from_config(cfg, "far", NET)
    st = cyclic.init_train_state(jax.random.PRNGKey(3), spec, seps, banks)
    T = spec.env.max_steps
    params = {"pi_N": st.policy.params, "pi_Q": st.policy.params}
    main = S.Method("move2hear", Composite(NET, switch_step=T), params, st.refiner, spec)
    main.fingerprint = S.fingerprint(params, st.refiner.params)
    om = S.oracle_nav_method(main)
    assert om.params.keys() == {"pi_Q"} and om.refiner is main.refiner
    assert om.agent.switch_step == T and om.fingerprint != main.fingerprint
    r = R.Runner(seps, banks, n_envs=4, seed=7).run(om, episodes=8, seeds=1)
    d0, d = r["start_distance"], r["distance_to_target"]
    reach = 3 * d0 <= T
    assert reach.any() and (d0 >= 1).all()
    np.testing.assert_array_equal(d[reach], 0)
    assert (d <= d0).all()
    np.testing.assert_array_equal(r["path_length"][reach], d0[reach])  # no wasted move


def test_learned_baselines_restore_under_their_own_config(monkeypatch):
    """`baseline_cfg` / `baseline_flags` (eval --baseline-set) name the learned baselines'
    runs; Move2Hear's two runs keep the main config (here one with a pi_N warm start)."""
    from types import SimpleNamespace

    calls = []

    def fake_restore(cfg, preset, task, learner, seps, banks, run_dir=None, train_flags=""):
        calls.append((task, learner.name, cfg.nav.init_from, train_flags))
        st = SimpleNamespace(policy=SimpleNamespace(params={"w": np.ones(2)}),
                             refiner=SimpleNamespace(params={"r": np.ones(1)}))  # fmt: skip
        return st, SimpleNamespace(net=NET), Path("/nonexistent/run")  # no budget: 0 steps

    monkeypatch.setattr(S, "restore_policy", fake_restore)
    cfg = load_config(None, SMOKE + ["ppo.nav_init_from=runs/far-x"])
    base = load_config(None, SMOKE + ["ppo.nav_entropy_coef=0.01"])
    flags = " --set ppo.nav_entropy_coef=0.01"
    methods, skipped = S.build_methods(cfg, "smoke", "far", None, None, ("novelty", "avnav"),
                                       False, baseline_cfg=base, baseline_flags=flags)  # fmt: skip
    assert [m.name for m in methods] == ["Novelty", "AV Navigator", S.MAIN] and not skipped
    assert [c[:3] for c in calls] == [("near", "move2hear", "runs/far-x"),
                                      ("far", "move2hear", "runs/far-x"),
                                      ("far", "novelty", None), ("far", "avnav", None)]  # fmt: skip
    assert calls[2][3] == calls[3][3] == flags
    calls.clear()
    S.build_methods(cfg, "smoke", "far", None, None, ("novelty",), False)  # default: cfg
    assert calls[-1][1:3] == ("novelty", "runs/far-x")


def test_run_env_steps_add_up_over_warm_starts(tmp_path):
    """tables.json's env_steps: a warm-started run counts the runs it started from
    (config.yaml's nav.init_from, followed back), and a finished run without its final table
    reads its history."""
    import json

    import yaml

    from m2h_jax.eval.suite import run_env_steps

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d in (a, b, c):
        d.mkdir()
    (a / "final_eval.json").write_text(json.dumps({"env_steps": 115200}))
    (a / "config.yaml").write_text(yaml.safe_dump({"nav": {"init_from": None}}))
    (b / "history.json").write_text(json.dumps([{"env_steps": 0}, {"env_steps": 115200}]))
    (b / "config.yaml").write_text(yaml.safe_dump({"nav": {"init_from": str(a)}}))
    (c / "final_eval.json").write_text(json.dumps({"env_steps": 115200}))
    (c / "config.yaml").write_text(yaml.safe_dump({"nav": {"init_from": str(b)}}))
    assert run_env_steps(a) == 115200
    assert run_env_steps(c) == 3 * 115200


def test_far_start_from_is_far_only_and_defaults_to_every_source():
    from m2h_jax.config import ConfigError
    from m2h_jax.eval import cli

    args = cli.build_parser().parse_args(["--env", "far"])
    assert args.far_start_from == "every"
    opts = lambda argv: cli.EvalOptions.from_args(cli.build_parser().parse_args(argv))  # noqa: E731
    cli.check(opts(["--env", "far", "--far-start-from", "target"]))
    with pytest.raises(ConfigError, match="--far-start-from: applies to --env far only"):
        cli.check(opts(["--env", "near", "--far-start-from", "target"]))
