"""SoundSpaces 1.0 importer against a fixture in the exact SoundSpaces layout.

Every expected value is computed here from the fixture's files with numpy / scipy / pickle /
networkx / librosa (mesh-frame geometry from points.txt, compass colours painted on the views,
RIR folders chosen by SoundSpaces' documented azimuth convention), never through the
importer's own helpers.
"""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import librosa
import networkx as nx
import numpy as np
import pytest
import scipy.signal
from scipy.io import wavfile

from m2h_jax import bake
from m2h_jax.acoustics.dense import DenseRIRBank
from m2h_jax.acoustics.soundspaces import ImportOptions, import_scene
from m2h_jax.banks import BankError, SoundBank, load_dense_rir_bank, save_dense_rir_bank
from m2h_jax.env import core
from m2h_jax.env.types import EnvParams, make_banks
from m2h_jax.world.importers import soundspaces as ss
from m2h_jax.world.importers.soundspaces_fixture import COMPASS_RGB, write_fixture
from m2h_jax.world.navgraph import step_pose

HEADING_VEC = [(1, 0), (0, 1), (-1, 0), (0, -1)]  # our headings, mesh frame (x east, y north)
SCENES = ("fixture_a", "fixture_b")


def folder_angle(h: int) -> int:
    """SoundSpaces: RIR azimuth of the facing direction, clockwise from mesh +y (+x is 90)."""
    vx, vy = HEADING_VEC[h]
    return int(round(np.rad2deg(np.arctan2(vx, vy)))) % 360


def pickle_rotation(h: int) -> int:
    """Habitat rotation whose facing (-sin r, 0, -cos r) is, in mesh (x, -z), our heading."""
    for r in (0, 90, 180, 270):
        t = np.deg2rad(r)
        if (round(-np.sin(t)), round(np.cos(t))) == HEADING_VEC[h]:
            return r
    raise AssertionError


def read_wav_rir(root: Path, scene: str, h: int, r: int, s: int) -> np.ndarray:
    """[2, T] float64 straight from the file (zeros for empty/unreadable, as the orig)."""
    path = root / "binaural_rirs" / "mp3d" / scene / str(folder_angle(h)) / f"{r}_{s}.wav"
    try:
        rate, x = wavfile.read(path)
    except ValueError:
        return np.zeros((2, 1))
    assert rate == 16000
    return np.zeros((2, 1)) if len(x) == 0 else x.T.astype(np.float64)


def mesh_points(root: Path, scene: str) -> np.ndarray:
    return np.loadtxt(root / "metadata" / "mp3d" / scene / "points.txt")[:, 1:3]


def load_graph(root: Path, scene: str) -> nx.Graph:
    with open(root / "metadata" / "mp3d" / scene / "graph.pkl", "rb") as f:
        return pickle.load(f)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("ss_root")
    fa = write_fixture(root, "fixture_a")
    fb = write_fixture(
        root, "fixture_b", grid=(4, 3), observation_style="habitat", rgba=False, seed=1
    )
    exact = tmp_path_factory.mktemp("ss_exact")
    small = tmp_path_factory.mktemp("ss_small")
    opts = ImportOptions(energy_db=None, dtype="float32")
    reports = {s: import_scene(root, s, exact, opts, log=lambda *_: None) for s in SCENES}
    for s in SCENES:
        import_scene(root, s, small, ImportOptions(), log=lambda *_: None)
    return {
        "root": root,
        "fx": {"fixture_a": fa, "fixture_b": fb},
        "exact": ss.load_soundspaces(exact, SCENES),
        "small": ss.load_soundspaces(small, SCENES),
        "reports": reports,
        "exact_dir": exact,
        "small_dir": small,
    }


def node_ids(bank: ss.SoundSpacesBank, i: int) -> list[int]:
    return bank.records[i]["meta"]["node_ids"][0]


@pytest.mark.parametrize("i", [0, 1])
def test_graph_headings_and_geodesics_match_the_files(data, i):
    root, bank = data["root"], data["exact"]
    scene = SCENES[i]
    g = load_graph(root, scene)
    mesh = mesh_points(root, scene)
    ids = node_ids(bank, i)
    main = max(nx.connected_components(g), key=len)
    assert ids == sorted(main)  # largest component only, in SoundSpaces index order
    n = len(ids)
    assert int(bank.scenes.num_nodes[i]) == n
    xy = np.asarray(bank.scenes.node_xy[i, :n])
    np.testing.assert_allclose(xy - xy[0], mesh[ids] - mesh[ids[0]], atol=1e-5)  # mesh frame
    nxt = np.asarray(bank.scenes.next_node[i, :n])
    for a, k in enumerate(ids):
        for h, v in enumerate(HEADING_VEC):
            want = [b for b, j in enumerate(ids) if j in g[k] and np.allclose(mesh[j] - mesh[k], v)]
            assert nxt[a, h] == (want[0] if want else a), (k, h)
    geo = np.asarray(bank.scenes.geodesic[i, :n, :n])
    lengths = dict(nx.all_pairs_shortest_path_length(g.subgraph(main)))
    np.testing.assert_array_equal(geo, [[lengths[a][b] for b in ids] for a in ids])
    # known geometry: the dead end's only neighbour is due east (+x): only heading 0 moves
    fx = data["fx"][scene]
    d = ids.index(fx.dead_end)
    east = ids.index(fx.grid_ids[(0, 0)])
    assert nxt[d].tolist() == [east, d, d, d]
    assert data["reports"][scene]["dropped_components"] == [2]  # the island
    assert not set(fx.island) & set(ids)


@pytest.mark.parametrize("i", [0, 1])
def test_views_match_the_pickle_and_face_the_heading(data, i):
    root, bank = data["root"], data["exact"]
    ids = node_ids(bank, i)
    rgb = np.asarray(bank.scenes.rgb[i])
    depth = np.asarray(bank.scenes.depth[i])
    h2 = rgb.shape[2] // 2
    for a, k in enumerate(ids):
        for h in range(4):
            assert (rgb[a, h, :h2] == COMPASS_RGB[HEADING_VEC[h]]).all(), (k, h)
            assert (rgb[a, h, h2:] == k).all()
            np.testing.assert_allclose(depth[a, h], k + pickle_rotation(h) / 1000, rtol=1e-6)
    assert (rgb[len(ids) :] == 0).all()  # padded nodes are black
    if i == 0:  # plain-dict RGBA pickle: compare with the file directly
        with open(root / "scene_observations" / "mp3d" / "fixture_a.pkl", "rb") as f:
            cache = pickle.load(f)
        for a, k in enumerate(ids):
            for h in range(4):
                np.testing.assert_array_equal(
                    rgb[a, h], cache[(k, pickle_rotation(h))]["rgb"][..., :3]
                )


def test_rirs_match_the_files_and_bad_files_are_silence(data):
    root, bank = data["root"], data["exact"]
    rng = np.random.default_rng(0)
    for i, scene in enumerate(SCENES):
        ids = node_ids(bank, i)
        n = len(ids)
        picks = [tuple(rng.integers(0, [n, 4, n])) for _ in range(40)]
        for a, h, b in picks:
            x = read_wav_rir(root, scene, h, ids[a], ids[b])
            reps = -(-x.shape[1] // 16000)  # fold modulo 1 s (periodic sources)
            x = np.pad(x, ((0, 0), (0, reps * 16000 - x.shape[1]))).reshape(2, reps, 16000).sum(1)
            got = np.asarray(bank.rir[i, a, h, b], np.float64)
            np.testing.assert_allclose(got[:, : x.shape[1]], x, atol=1e-6)
            assert not got[:, x.shape[1] :].any()
        fx = data["fx"][scene]
        for path in (fx.empty_rir, fx.bad_rir):
            h = [folder_angle(k) for k in range(4)].index(int(path.parent.name))
            r, s = map(int, path.stem.split("_"))
            assert not np.asarray(bank.rir[i, ids.index(r), h, ids.index(s)]).any()
        rep = data["reports"][scene]
        assert (rep["empty_rirs"], rep["unreadable_rirs"], rep["missing_rirs"]) == (1, 1, 0)
    # interaural cues: facing north (heading 1), a source due east is on the right (ear 1)
    fx = data["fx"]["fixture_a"]
    ids = node_ids(bank, 0)
    a, b = ids.index(fx.grid_ids[(0, 1)]), ids.index(fx.grid_ids[(4, 1)])
    left, right = np.abs(np.asarray(bank.rir[0, a, 1, b])).max(axis=-1)
    assert right > 1.2 * left
    left, right = np.abs(np.asarray(bank.rir[0, a, 3, b])).max(axis=-1)  # facing south
    assert left > 1.2 * right


def tiny_sounds() -> SoundBank:
    rng = np.random.default_rng(0)
    m = 12 * 3 * 2
    label = np.repeat(np.arange(12), 6).astype(np.int32)
    split = np.tile(np.repeat(np.arange(3), 2), 12).astype(np.int32)
    t = np.arange(16000) / 16000
    clips = np.sin(2 * np.pi * rng.uniform(100, 2000, (m, 1)) * t) + 0.3 * rng.standard_normal(
        (m, 16000)
    )
    clips = (clips * np.sqrt(1.2 / np.mean(clips**2, 1, keepdims=True))).astype(np.float32)
    return SoundBank(clips=clips, label=label, split=split, recording=np.arange(m, dtype=np.int32))


def env_banks(bank: ss.SoundSpacesBank):
    return jax.device_put(make_banks(bank.scenes, DenseRIRBank(rir=bank.rir), tiny_sounds()))


def stft_mag(x: np.ndarray) -> np.ndarray:
    kw = dict(n_fft=1023, hop_length=512, win_length=1023, window="hann", center=True)
    return np.abs(librosa.stft(x, pad_mode="reflect", **kw))


def reference_mix(data, state, clips) -> np.ndarray:
    """log1p |STFT| [2,512,32] of the mixture, from the WAV files and scipy convolution."""
    root, bank = data["root"], data["exact"]
    i = int(state.scene)
    ids = node_ids(bank, i)
    waves = []
    for c, src in zip(clips, np.asarray(state.src_nodes)):
        x = read_wav_rir(root, SCENES[i], int(state.heading), ids[int(state.node)], ids[int(src)])
        reps = -(-x.shape[1] // 16000) + 1  # enough periods for the steady state
        y = [scipy.signal.fftconvolve(np.tile(c, reps), x[e]) for e in (0, 1)]
        waves.append(np.stack([v[(reps - 1) * 16000 : reps * 16000] for v in y]))
    return np.log1p(stft_mag(np.mean(waves, axis=0)))


def test_mixture_spectrogram_of_a_fixed_episode_matches_scipy(data):
    banks = env_banks(data["exact"])
    params = EnvParams(min_source_separation=3.0)
    reset = jax.jit(core.reset_with_info, static_argnums=1)
    step = jax.jit(core.step, static_argnums=3)
    obs, state, _ = reset(jax.random.PRNGKey(7), params, banks)
    clips = np.asarray(banks.sounds.clips)[np.asarray(state.src_clips)]
    nxt = np.asarray(banks.scenes.next_node)
    for t, action in enumerate([None, 0, 1, 0, 2, 2, 0]):
        if action is not None:
            before = (int(state.node), int(state.heading))
            obs, state, *_ = step(jax.random.PRNGKey(t), state, jnp.int32(action), params, banks)
            assert (int(state.node), int(state.heading)) == step_pose(
                nxt[int(state.scene)], *before, action
            )
        got = np.moveaxis(np.asarray(obs.mix_mag), -1, 0)
        np.testing.assert_allclose(got, reference_mix(data, state, clips), rtol=1e-3, atol=3e-4)
        s, n, h = int(state.scene), int(state.node), int(state.heading)
        np.testing.assert_array_equal(obs.rgb, np.asarray(banks.scenes.rgb)[s, n, h])


def test_truncated_float16_bank_is_close_and_reported(data):
    exact, small = data["exact"], data["small"]
    assert small.rir.dtype == np.float16 and small.rir.shape[-1] < exact.rir.shape[-1]
    for rec in small.records:
        rep = rec["meta"]["report"]
        assert rep["lost_energy_max_db"] <= -60.0 + 0.5 and rep["pairs_over_threshold"] == 0
    params = EnvParams(min_source_separation=3.0)
    obs_fn = jax.jit(jax.vmap(core.reset, in_axes=(0, None, None)), static_argnums=1)
    keys = jax.random.split(jax.random.PRNGKey(0), 16)
    a, _ = obs_fn(keys, params, env_banks(exact))
    b, _ = obs_fn(keys, params, env_banks(small))
    err = np.abs(np.asarray(a.mix_mag) - np.asarray(b.mix_mag))
    # -60 dB tail + float16 (measured: max ~0.05, mean ~2e-4 on log1p |STFT|)
    assert err.max() < 0.1 and err.mean() < 1e-3


def test_far_episodes_reset_and_step_on_the_imported_bank(data):
    banks = env_banks(data["small"])
    params = EnvParams(task="far", max_steps=8, min_source_separation=3.0, far_start_range=(1, 4))
    B = 8
    reset = jax.jit(jax.vmap(core.reset, in_axes=(0, None, None)), static_argnums=1)
    step = jax.jit(jax.vmap(core.step, in_axes=(0, 0, 0, None, None)), static_argnums=3)
    obs, state = reset(jax.random.split(jax.random.PRNGKey(1), B), params, banks)
    geo = np.asarray(banks.scenes.geodesic)
    d = geo[np.asarray(state.scene)[:, None], np.asarray(state.node)[:, None], state.src_nodes]
    assert np.all((d >= 1) & (d <= 4))
    for t in range(params.max_steps):
        a = jnp.asarray(np.random.default_rng(t).integers(0, 3, B), jnp.int32)
        obs, state, r, done, info = step(
            jax.random.split(jax.random.PRNGKey(t), B), state, a, params, banks
        )
        assert np.isfinite(np.asarray(obs.mix_mag)).all()
    assert np.asarray(done).all()
    assert np.all(np.asarray(state.node) < np.asarray(banks.scenes.num_nodes)[state.scene])


# ---------------------------------------------------------------------------------------------
# Bad data: clear messages
# ---------------------------------------------------------------------------------------------


@pytest.fixture
def tiny(tmp_path):
    write_fixture(tmp_path, "tiny", grid=(3, 2), rir_samples=64, long_rir_samples=64, image_size=8)
    return tmp_path


def _corrupt_rate(root):
    p = next((root / "binaural_rirs/mp3d/tiny/0").glob("*.wav"))
    wavfile.write(p, 44100, np.zeros((10, 2), np.float32))


def _drop_view(root):
    p = root / "scene_observations/mp3d/tiny.pkl"
    cache = pickle.loads(p.read_bytes())
    del cache[next(iter(cache))]
    p.write_bytes(pickle.dumps(cache))


def _drop_point(root):
    p = root / "metadata/mp3d/tiny/points.txt"
    g = load_graph(root, "tiny")
    k = max(g.nodes)
    lines = [ln for ln in p.read_text().splitlines() if int(ln.split("\t")[0]) != k]
    p.write_text("\n".join(lines) + "\n")


def _drop_rirs(root):
    for p in list((root / "binaural_rirs/mp3d/tiny/90").glob("*.wav"))[:10]:
        p.unlink()


@pytest.mark.parametrize(
    "corrupt, needle",
    [
        (lambda r: shutil.rmtree(r / "metadata/mp3d/tiny"), "metadata of scene 'tiny'"),
        (lambda r: shutil.rmtree(r / "binaural_rirs/mp3d/tiny/270"), "RIR angle folder"),
        (lambda r: (r / "scene_observations/mp3d/tiny.pkl").unlink(), "cached observations"),
        (
            lambda r: (r / "scene_observations/mp3d/tiny.pkl").write_bytes(b"\x80junk"),
            "unreadable pickle",
        ),
        (lambda r: (r / "metadata/mp3d/tiny/graph.pkl").write_bytes(b""), "unreadable pickle"),
        (_corrupt_rate, "sample rate 44100 Hz, expected 16000 Hz"),
        (_drop_view, "views are missing"),
        (_drop_point, "not in points.txt"),
        (_drop_rirs, "RIR files are missing"),
    ],
)
def test_bad_data_gives_clear_messages(tiny, tmp_path, corrupt, needle):
    corrupt(tiny)
    with pytest.raises(ss.SoundSpacesError, match=needle.replace("(", r"\(")):
        import_scene(tiny, "tiny", tmp_path / "out", log=lambda *_: None)


def test_cli_imports_caches_and_reports_errors(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["soundspaces", "--root", str(tiny), "--out", str(out), "--dtype", "float32"]
    assert bake.main(argv) == 0
    text = capsys.readouterr().out
    assert "tiny: 6 nodes" in text and "1 empty, 1 unreadable" in text
    assert bake.main(argv) == 0 and "cached" in capsys.readouterr().out
    bank = ss.load_soundspaces(out)
    assert bank.names == ["tiny"] and bank.rir.dtype == np.float32
    assert bake.main(["soundspaces", "--root", str(tmp_path / "nope")]) == 2
    assert "error:" in capsys.readouterr().err


def test_dense_rir_bank_file_round_trip_and_validation(tmp_path):
    rir = np.random.default_rng(0).standard_normal((1, 3, 4, 3, 2, 5)).astype(np.float16)
    mask = np.array([[True, True, False]])
    with pytest.raises(BankError, match="padded nodes must hold silence"):
        save_dense_rir_bank(tmp_path / "bad.npz", rir, mask, "h")
    rir[:, 2], rir[:, :, :, 2] = 0, 0
    save_dense_rir_bank(tmp_path / "ok.npz", rir, mask, "h", {"x": 1})
    a, rec = load_dense_rir_bank(tmp_path / "ok.npz", "h")
    np.testing.assert_array_equal(a["rir"], rir)
    assert a["rir"].dtype == np.float16 and rec["meta"]["x"] == 1


def test_training_banks_come_from_the_imported_scenes(data, tmp_path, monkeypatch):
    """`soundspaces.root` makes train/eval load the imported scenes (same env, dense RIRs)."""
    from m2h_jax.acoustics.dense import DenseRIRBank
    from m2h_jax.config import ConfigError, load_config
    from m2h_jax.data import load_env_banks

    monkeypatch.setenv("M2H_DATA", str(tmp_path))
    tiny_sounds = [
        "sounds.clips_per_class=6",
        "sounds.clips_per_recording=2",
        "sounds.sentences_per_recording=[1, 2]",
        "sounds.music_seconds=4.0",
        "sounds.background_seconds=4.0",
    ]
    split_scenes = [f"soundspaces.{k}=[{SCENES[0]}, {SCENES[1]}]" for k in ("train", "val", "test")]
    cfg = load_config(None, [f"soundspaces.root={data['small_dir']}", *split_scenes, *tiny_sounds])
    banks = load_env_banks(cfg, "train", progress=False)
    assert isinstance(banks.acoustics, DenseRIRBank)
    np.testing.assert_array_equal(banks.scenes.num_nodes, data["small"].scenes.num_nodes)
    np.testing.assert_array_equal(banks.acoustics.rir, data["small"].rir)
    assert banks.scenes.depth is None  # the agent sees RGB only
    with pytest.raises(ConfigError, match="soundspaces.val: list the imported scenes"):
        load_config(None, [f"soundspaces.root={data['small_dir']}", split_scenes[0]])
