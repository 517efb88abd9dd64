"""The far-target policy probe (m2h_jax.diagnostics.policy_probe): the target's side by hand,
the summary statistics on a hand-built record, and the collector on the fixture world (its
geodesic gains are the env's navigation rewards, its action probabilities the policy's)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax.config import load_config
from m2h_jax.diagnostics import policy_probe as pp
from m2h_jax.rl import cyclic, learners

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def test_target_side_quarters():
    deg = np.array([0, 44, 46, 90, 134, 136, 180, -180, -136, -134, -90, -46, -44])
    want = [0, 0, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 0]
    got = np.asarray(pp.target_side(jnp.asarray(np.deg2rad(deg), jnp.float32)))
    assert got.tolist() == want


def test_summary_by_hand():
    # Four steps at 1 m: target left, right, front, back; probabilities (forward, left, right).
    probs = np.array([[0.2, 0.7, 0.1], [0.1, 0.3, 0.6], [0.9, 0.05, 0.05], [0.4, 0.3, 0.3]])
    az = np.array([np.pi / 2, -np.pi / 2, 0.0, np.pi])
    aux = np.stack([np.cos(az + 0.5), np.sin(az + 0.5)], -1)  # every estimate 0.5 rad off
    rec = {"distance": np.array([1.0, 1.0, 1.0, 9.0]), "side": np.array([1, 3, 0, 2]),
           "azimuth": az, "probs": probs, "gain": np.array([0.0, 1.0, 1.0, -1.0]), "aux": aux}
    res = pp.summarise(rec, bins=((0.0, 2.0), (8.0, 10.0), (20.0, 30.0)))
    b0, b1, empty = res["bins"]
    assert b0["steps"] == 3 and b0["side_steps"] == [1, 1, 0, 1]
    np.testing.assert_allclose(b0["turn_toward"], (0.7 + 0.6) / 2)
    np.testing.assert_allclose(b0["turn_away"], (0.1 + 0.3) / 2)
    np.testing.assert_allclose(b0["forward_front"], 0.9)
    assert np.isnan(b0["forward_back"])
    np.testing.assert_allclose(b0["gain_per_step"], 2 / 3)
    np.testing.assert_allclose(b0["aux_cos"], np.cos(0.5), rtol=1e-6)
    np.testing.assert_allclose(b1["forward_back"], 0.4)
    assert np.isnan(b1["turn_toward"]) and b1["steps"] == 1
    assert empty["steps"] == 0 and np.isnan(empty["gain_per_step"])
    np.testing.assert_allclose(res["all"]["gain_per_step"], 0.25)
    assert res["aux"]
    md = pp.to_markdown({**res, "run": "runs/x", "split": "val", "episodes": 1, "steps": 4})
    assert "| 0-2 m | 3 | 0.650 | 0.200 | 0.900 | — | +0.667 | 0.878 |" in md
    no_aux = pp.summarise({**rec, "aux": np.full((4, 2), np.nan)})
    assert not no_aux["aux"] and no_aux["all"]["aux_cos"] is None


def test_collector_on_fixture_world(world):  # noqa: F811
    banks, seps = world
    cfg = load_config(None, SMOKE + ["ppo.nav_aux_coef=1.0", "ppo.rollout=4",
                                     "ppo.far_steps=8", "ppo.near_steps=4"])  # fmt: skip
    spec = learners.spec_from_config(cfg, "far", NET)
    state = cyclic.init_train_state(jax.random.PRNGKey(1), spec, seps, banks)
    rec = jax.device_get(pp.make_collector(spec, 3, 5)(
        jax.random.PRNGKey(0), state.policy.params, state.refiner, seps, banks))  # fmt: skip
    assert rec["probs"].shape == (5, 3, 3) and rec["aux"].shape == (5, 3, 2)
    np.testing.assert_allclose(rec["probs"].sum(-1), 1.0, rtol=1e-5)
    # gains telescope: distance at step t minus at t + 1
    np.testing.assert_allclose(rec["gain"][:-1], rec["distance"][:-1] - rec["distance"][1:],
                               atol=1e-5)  # fmt: skip
    assert set(np.unique(rec["side"])) <= {0, 1, 2, 3}
    res = pp.summarise({k: v.reshape(-1, *v.shape[2:]) for k, v in rec.items()})
    assert res["aux"] and res["all"]["steps"] == 15


def test_missing_run_is_one_line_naming_the_training_command(world, tmp_path, monkeypatch,  # noqa: F811
                                                              capsys):  # fmt: skip
    """No finished far run under the config: exit status 2 and a hint that repeats the --set
    flags (a run trained without them lives in another folder), not a traceback."""
    banks, seps = world
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(pp, "load_task",
                        lambda args, task: (load_config(None, SMOKE + args.overrides), seps,
                                            NET, None))  # fmt: skip
    monkeypatch.setattr(pp, "load_env_banks", lambda cfg, split, progress: banks)
    rc = pp.main(["--preset", "smoke", "--learner", "avnav", "--set", "ppo.nav_aux_coef=1.0"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("error: runs/avnav-far-smoke-")
    assert err.strip().endswith("python -m m2h_jax.train --env far --learner avnav --preset "
                                "smoke --set ppo.nav_aux_coef=1.0"), err  # fmt: skip
