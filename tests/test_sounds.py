"""Sound bank: power rule, normalization, split disjointness, determinism, importer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import soundfile

from m2h_jax.banks import BankError, load_sound_bank, save_sound_bank, validate_sound_arrays
from m2h_jax.config import load_config
from m2h_jax.config.sounds import SoundsConfig
from m2h_jax.errors import ConfigError
from m2h_jax.sounds.build import build_sound_bank
from m2h_jax.sounds.clips import assign_splits, cut_recording, power
from m2h_jax.sounds.espeak import session
from m2h_jax.sounds.importer import import_folder
from m2h_jax.sounds.measure import pitch_stats, spectral_stats
from m2h_jax.sounds.synth import make_recording

TINY = SoundsConfig(
    clips_per_class=6,
    clips_per_recording=2,
    sentences_per_recording=(1, 2),
    music_seconds=4.0,
    background_seconds=4.0,
)


@pytest.fixture(scope="module")
def tiny_bank():
    return build_sound_bank(TINY, workers=1)


def test_power_rule_and_normalization(tiny_bank):
    b = tiny_bank
    assert b.clips.shape == (12 * 6, 16000) and b.clips.dtype == np.float32
    np.testing.assert_allclose(np.mean(b.clips.astype(np.float64) ** 2, axis=1), 1.2, rtol=1e-5)
    # Each clip is a scaled 1-s slice of its recording whose power exceeds the recording's.
    recs = {}
    for i in range(len(b.clips)):
        lab, rid = int(b.label[i]), int(b.recording[i])
        if rid not in recs:
            recs[rid] = make_recording(TINY, lab, int(b.source_index[i]))[0]
        x = recs[rid]
        seg = x[b.start[i] : b.start[i] + 16000]
        assert power(seg) > power(x)
        scale = np.sqrt(1.2 / power(seg))
        np.testing.assert_allclose(b.clips[i], seg * scale, rtol=1e-4, atol=1e-5)


def test_splits_disjoint_by_recording(tiny_bank):
    b = tiny_bank
    for rid in np.unique(b.recording):
        assert len(np.unique(b.split[b.recording == rid])) == 1
    for c in range(12):
        assert set(b.split[b.label == c].tolist()) == {0, 1, 2}
    validate_sound_arrays(b.arrays(), "tiny")


def test_assign_splits_ratio():
    counts = np.full(190, 4)
    s = assign_splits(counts, (16, 1, 2), np.random.default_rng(0))
    assert np.bincount(s, minlength=3).tolist() == [160, 10, 20]
    s = assign_splits(np.array([5, 1, 9]), (16, 1, 2), np.random.default_rng(0))
    assert sorted(s.tolist()) == [0, 1, 2]


def test_deterministic_and_roundtrip(tiny_bank, tmp_path):
    again = build_sound_bank(TINY, workers=1, classes=[0, 10, 11])
    sel = np.isin(tiny_bank.label, [0, 10, 11])
    np.testing.assert_array_equal(again.clips, tiny_bank.clips[sel])
    np.testing.assert_array_equal(again.split, tiny_bank.split[sel])
    path = save_sound_bank(tmp_path / "b.npz", tiny_bank.arrays(), "h1", tiny_bank.meta)
    bank, record = load_sound_bank(path, "h1")
    np.testing.assert_array_equal(np.asarray(bank.clips), tiny_bank.clips)
    assert record["meta"]["classes"][10] == "music"
    with pytest.raises(BankError, match="expected h2"):
        load_sound_bank(path, "h2")


def test_espeak_deterministic_across_sessions():
    outs = []
    for _ in range(2):
        with session(7) as s:
            s.say("fr+m2", "Bonjour.")  # history inside a session must not leak out of it
            outs.append(s.say("en-us+m3", "The quick brown fox."))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_validation_rejects_bad_arrays(tiny_bank):
    a = dict(tiny_bank.arrays())
    a["split"] = a["split"].copy()
    rid = a["recording"][0]
    a["split"][a["recording"] == rid] = 0
    a["split"][np.flatnonzero(a["recording"] == rid)[0]] = 2
    with pytest.raises(BankError, match="two splits"):
        validate_sound_arrays(a, "x")
    a = dict(tiny_bank.arrays(), clips=tiny_bank.clips * 2)
    with pytest.raises(BankError, match="average power"):
        validate_sound_arrays(a, "x")
    a = dict(tiny_bank.arrays(), label=tiny_bank.label + 5)
    with pytest.raises(BankError, match="label"):
        validate_sound_arrays(a, "x")


def test_classes_sound_like_their_kind(tiny_bank):
    """Measured sanity: speakers are voiced at their pitch, music is harmonic, background not."""
    b, sr = tiny_bank, 16000
    f0 = {}
    for c in range(12):
        clips = b.clips[b.label == c]
        ps = [pitch_stats(x, sr) for x in clips]
        harm = np.mean([p["harmonicity"] for p in ps])
        if c < 10:
            f0[c] = np.nanmedian([p.get("f0_median_hz", np.nan) for p in ps])
            assert 60 < f0[c] < 400
        elif c == 10:
            assert harm > 0.65
        else:
            assert harm < 0.5
            assert np.mean([spectral_stats(x, sr)["flatness"] for x in clips]) > 0.01
    males = [f0[c] for c in (0, 2, 4, 6, 8)]
    females = [f0[c] for c in (1, 3, 5, 7, 9)]
    assert max(males) < min(females)


def test_config_validation():
    with pytest.raises(ConfigError, match="sounds.instruments"):
        load_config(None, ["sounds.instruments=[violin, kazoo]"])
    with pytest.raises(ConfigError, match="sounds.clips_per_class"):
        load_config(None, ["sounds.clips_per_class=5", "sounds.clips_per_recording=4"])
    cfg = load_config(None, ["sounds.clips_per_class=60"]).sounds
    assert dataclasses.replace(cfg, clips_per_class=1973) == SoundsConfig()


def test_cut_recording_power_rule():
    rng = np.random.default_rng(0)
    loud, quiet = rng.standard_normal(32000), 0.1 * rng.standard_normal(48000)
    x = np.concatenate([np.zeros(16000), loud, quiet])
    clips, starts = cut_recording(x, 16000, 10, 0.25, 1.2, rng)
    assert len(clips) == 2 and all(16000 - 4000 <= s <= 32000 + 4000 for s in starts)
    assert len(cut_recording(np.zeros(40000), 16000, 5, 0.25, 1.2)[0]) == 0


def test_importer_mixed_formats_and_corrupt(tmp_path):
    rng = np.random.default_rng(1)
    t = np.arange(3 * 44100) / 44100
    tone = (np.sin(2 * np.pi * 220 * t) * (1 + np.sin(2 * np.pi * 0.5 * t))).astype(np.float32)
    root = tmp_path / "collection"
    (root / "00_alice").mkdir(parents=True)
    (root / "10_music").mkdir()
    (root / "11_noise").mkdir()
    for i in range(3):  # 44.1 kHz mono float32
        soundfile.write(root / "00_alice" / f"a{i}.wav", tone * 0.3 * (i + 1), 44100, "FLOAT")
    for i in range(3):  # 22.05 kHz stereo int16
        st = np.stack([tone[::2], tone[::2][::-1]], 1)
        soundfile.write(root / "10_music" / f"m{i}.wav", st * 0.5, 22050, "PCM_16")
    for i in range(3):  # 8 kHz 24-bit and u8 noise bursts
        x = rng.standard_normal(8000 * 4) * np.repeat(rng.random(8), 4000)
        soundfile.write(root / "11_noise" / f"n{i}.wav", 0.2 * x, 8000,
                        "PCM_24" if i else "PCM_U8")
    (root / "11_noise" / "corrupt.wav").write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunkjunk")
    (root / "11_noise" / "empty.wav").write_bytes(b"")
    soundfile.write(root / "00_alice" / "short.wav", tone[:20000], 44100)
    soundfile.write(root / "00_alice" / "silent.wav", np.zeros(50000), 16000)
    (root / "00_alice" / "notes.txt").write_text("not audio")

    bank, report = import_folder(root, SoundsConfig(max_clips_per_file=3))
    skipped = {f.split("/")[-1]: why for f, why in report.skipped}
    assert set(skipped) == {"corrupt.wav", "empty.wav", "short.wav", "silent.wav", "notes.txt"}
    assert "too short" in skipped["short.wav"] and "silent" in skipped["silent.wav"]
    assert len(report.used) == 9
    assert set(np.unique(bank.label).tolist()) == {0, 10, 11}
    validate_sound_arrays(bank.arrays(), "import")
    for c in (0, 10, 11):
        assert set(bank.split[bank.label == c].tolist()) == {0, 1, 2}
    np.testing.assert_allclose(np.mean(bank.clips.astype(np.float64) ** 2, 1), 1.2, rtol=1e-5)
    assert bank.meta["classes"][10] == "10_music"
