"""Config loading: defaults, YAML files, dotted overrides, and refusals that name the key."""

import pytest

from m2h_jax.config import ConfigError, config_from_dict, config_hash, load_config
from m2h_jax.rl.learners import LEARNERS as L

M2H = L["move2hear"]


def test_defaults_and_overrides(tmp_path):
    cfg = load_config(None, ["world.num_scenes.train=3", "render.width=64", "world.seed=7"])
    assert cfg.world.num_scenes.train == 3
    assert cfg.render.width == 64
    assert cfg.world.seed == 7
    assert cfg.render.height == 128  # untouched default
    y = tmp_path / "c.yaml"
    y.write_text("world:\n  seed: 5\n  door_width: [1.0, 1.1]\n")
    cfg2 = load_config(y, ["world.seed=6"])
    assert cfg2.world.seed == 6  # command line wins over the file
    assert cfg2.world.door_width == (1.0, 1.1)


def test_frozen():
    cfg = load_config()
    with pytest.raises(AttributeError):
        cfg.world.seed = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("world.nope=1", "world.nope"),
        ("nope.seed=1", "nope"),
        ("world.seed=abc", "world.seed"),
        ("world.seed=1.5", "world.seed"),
        ("render.store_depth=3", "render.store_depth"),
        ("world.num_scenes=4", "world.num_scenes"),
        ("world.num_scenes.val=0", "world.num_scenes.val"),
        ("world.door_width=[1.2, 0.9]", "world.door_width"),
        ("world.door_width=[1.0]", "world.door_width"),
        ("world.max_rooms=2", "world.max_rooms"),
        ("render.camera_height=9", "render.camera_height"),
        ("world.seed", "world.seed"),
    ],
)
def test_refusals_name_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        load_config(None, [override])
    msg = str(e.value)
    assert msg.startswith(key + ":") or msg.startswith(key + "="), msg
    assert "\n" not in msg


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("world: [1, 2\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config(bad)
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(lst)


def test_hash_tracks_content():
    a = load_config().world
    b = load_config(None, ["world.seed=1"]).world
    assert config_hash(a) == config_hash(load_config().world)
    assert config_hash(a) != config_hash(b)


def test_shipped_configs_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "configs"
    assert load_config(root / "default.yaml") == load_config()  # the file documents defaults
    paper = load_config(root / "paper.yaml")
    assert (paper.world.num_scenes.train, paper.world.num_scenes.val) == (24, 8)
    assert paper.world.num_scenes.test == 15


def test_nav_entropy_coef_hash_and_run_folders():
    """pi_N's entropy coefficient: left out of hashes at its default (old runs keep their
    folders), part of a far run's folder, never of the near run's (pi_Q ignores it)."""
    import dataclasses
    import hashlib
    import json

    from m2h_jax.config import hash_view, to_dict
    from m2h_jax.nets import preset
    from m2h_jax.rl import learners
    from m2h_jax.runs import policy_run_dir

    cfg = load_config()
    # the ppo section hashes as it did before the research options existed (nav at defaults)
    before = hashlib.sha256(json.dumps([to_dict(cfg.ppo)], sort_keys=True).encode()).hexdigest()
    assert config_hash(hash_view(cfg)["ppo"]) == before[:16]
    # a non-default one joins ppo's view as ppo.nav_<name>, where it was first kept
    nav_cfg = dataclasses.replace(cfg, nav=dataclasses.replace(cfg.nav, entropy_coef=0.01))
    assert hash_view(nav_cfg)["ppo"] == {**to_dict(cfg.ppo), "nav_entropy_coef": 0.01}
    assert "nav" not in hash_view(nav_cfg)
    # every other section hashes exactly as its plain to_dict did
    # (less the fields added later that hash only when set: sounds.bank)
    for f in dataclasses.fields(cfg):
        if f.name not in ("ppo", "nav", "nets"):
            sec = getattr(cfg, f.name)
            later = {g.name for g in dataclasses.fields(sec)
                     if g.metadata.get("hash") in ("omit_default", "omit_legacy")}  # fmt: skip
            plain = {k: v for k, v in to_dict(sec).items() if k not in later}
            plain.update({g.name: getattr(sec, g.name) for g in dataclasses.fields(sec)
                          if g.metadata.get("hash") == "omit_legacy"
                          and getattr(sec, g.name) != g.metadata["legacy"]})  # fmt: skip
            assert hash_view(sec) == plain, f.name
    # a field hashed only off its legacy value: the legacy value keeps the old hash whatever
    # the default, any other value (a new default too) is hashed
    ac = cfg.acoustics
    legacy = dataclasses.replace(ac, source_directivity="omni", source_offset=0.0)
    assert "source_directivity" not in hash_view(legacy)
    assert "source_offset" not in hash_view(legacy)
    talker = dataclasses.replace(ac, source_directivity="talker", source_offset=0.5)
    assert hash_view(talker) == {**hash_view(legacy), "source_directivity": "talker",
                                 "source_offset": 0.5}  # fmt: skip
    # nets hashes as the three keys it had before the widths joined it, unless one is changed
    assert hash_view(cfg.nets) == {"preset": "cpu", "impl": "fast", "refiner_residual": False}
    wide = load_config(None, ["nets.embed=64"]).nets
    assert (wide.preset, wide.embed, wide.gru_hidden) == ("cpu", 64, 256)
    assert hash_view(wide) == {**hash_view(cfg.nets), "embed": 64}

    base = load_config()
    nav = load_config(None, ["ppo.nav_entropy_coef=0.01"])
    assert policy_run_dir(nav, "cpu", "near", M2H) == policy_run_dir(base, "cpu", "near", M2H)
    assert policy_run_dir(nav, "cpu", "far", M2H) != policy_run_dir(base, "cpu", "far", M2H)
    # a learned baseline on near-target episodes does use it
    assert policy_run_dir(nav, "cpu", "near", L["novelty"]) != policy_run_dir(
        base, "cpu", "near", L["novelty"]
    )

    net = preset("smoke")
    assert learners.spec_from_config(base, "near", net).entropy_coef == 0.01  # paper: pi_Q
    assert learners.spec_from_config(base, "far", net).entropy_coef == 0.2  # paper: pi_N
    assert learners.spec_from_config(nav, "far", net).entropy_coef == 0.01
    assert learners.spec_from_config(nav, "near", net).entropy_coef == 0.01
    both = load_config(None, ["ppo.entropy_coef=0.05", "ppo.nav_entropy_coef=0.3"])
    assert learners.spec_from_config(both, "near", net).entropy_coef == 0.05
    assert learners.spec_from_config(both, "far", net).entropy_coef == 0.3
    with pytest.raises(ConfigError, match="ppo.nav_entropy_coef"):
        load_config(None, ["ppo.nav_entropy_coef=-1"])


def test_nav_lr_is_the_nav_learners_own():
    """ppo.nav_lr: pi_N's (and the other navigation-reward learners') policy learning rate;
    pi_Q keeps ppo.lr, and the near Move2Hear run's folder ignores it."""
    from m2h_jax.nets import preset
    from m2h_jax.rl import learners
    from m2h_jax.runs import policy_run_dir

    base, fast = load_config(), load_config(None, ["ppo.nav_lr=5e-4"])
    net = preset("smoke")
    assert learners.spec_from_config(base, "far", net).lr == 1e-4
    assert learners.spec_from_config(fast, "far", net).lr == 5e-4
    assert learners.spec_from_config(fast, "near", net).lr == 1e-4
    assert learners.spec_from_config(fast, "near", net, L["novelty"]).lr == 5e-4
    assert policy_run_dir(fast, "cpu", "near", M2H) == policy_run_dir(base, "cpu", "near", M2H)
    assert policy_run_dir(fast, "cpu", "far", M2H) != policy_run_dir(base, "cpu", "far", M2H)
    with pytest.raises(ConfigError, match="ppo.nav_lr"):
        load_config(None, ["ppo.nav_lr=0"])
    # YAML 1.1 reads "5e-4" (no ".") as a string; a float field takes it as the number
    assert load_config(None, ["ppo.lr=3E-4"]).ppo.lr == 3e-4
    with pytest.raises(ConfigError, match="ppo.lr: expected a number, got 'fast'"):
        load_config(None, ["ppo.lr=fast"])


@pytest.mark.parametrize(
    "override",
    ["ppo.nav_start_range=[4, 6]", "ppo.nav_aux_coef=1.0", "ppo.nav_init_from=runs/far-cpu-0"],
)
def test_far_only_fields_name_far_run_folders_only(override):
    """The far curriculum's start range, pi_N's auxiliary weight and its warm-start source
    name the far run's folder, never the near run's."""
    from m2h_jax.runs import policy_run_dir

    base = load_config()
    cur = load_config(None, [override])
    assert config_hash(cur) != config_hash(base)
    assert policy_run_dir(cur, "cpu", "near", M2H) == policy_run_dir(base, "cpu", "near", M2H)
    assert policy_run_dir(cur, "cpu", "far", M2H) != policy_run_dir(base, "cpu", "far", M2H)
    for learner in ("novelty", "avnav", "novision"):  # no near run of any learner reads it
        assert policy_run_dir(cur, "cpu", "near", L[learner]) == policy_run_dir(
            base, "cpu", "near", L[learner]
        )
        assert policy_run_dir(cur, "cpu", "far", L[learner]) != policy_run_dir(
            base, "cpu", "far", L[learner]
        )


def test_far_only_fields_refusals():
    assert load_config(None, ["ppo.nav_start_range=[4, 6]"]).nav.start_range == (4.0, 6.0)
    assert load_config(None, ["nav.start_range=[4, 6]"]).nav.start_range == (4.0, 6.0)
    with pytest.raises(ConfigError, match="ppo.nav_lr: given twice"):
        config_from_dict({"ppo": {"nav_lr": 1e-3}, "nav": {"lr": 1e-3}})
    with pytest.raises(ConfigError, match="ppo.nav_start_range"):
        load_config(None, ["ppo.nav_start_range=[6, 4]"])
    with pytest.raises(ConfigError, match="ppo.nav_start_range"):
        load_config(None, ["ppo.nav_start_range=[4]"])
    with pytest.raises(ConfigError, match="ppo.nav_aux_coef"):
        load_config(None, ["ppo.nav_aux_coef=-0.5"])


def test_paper_yaml_and_the_paper_preset_agree():
    """configs/paper.yaml (for commands without --preset, e.g. bake) and `--preset paper` set the
    same scale: the scene counts are written in both places, so a test keeps them one."""
    from pathlib import Path

    from m2h_jax.runs import PRESETS

    root = Path(__file__).resolve().parent.parent / "configs"
    assert load_config(root / "paper.yaml").world == load_config(None, PRESETS["paper"]).world
