"""Faults on purpose (issue 28), one test per item: each provokes the fault and asserts the
refusal (exit 2, one stderr line naming the key or file, no run directory created) or the
recovery (nothing lost)."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import signal
import struct
import subprocess
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest
import yaml

from m2h_jax import bake, runs, train
from m2h_jax.banks import (
    BankError,
    load_acoustic_bank,
    load_scene_bank,
    load_sound_bank,
    save_bank,
    save_scene_bank,
)
from m2h_jax.config import load_config
from m2h_jax.errors import ConfigError
from m2h_jax.rl.learners import MOVE2HEAR
from m2h_jax.runlog import Checkpoints
from m2h_jax.training import loop

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "world.min_footprint=[10, 12]",
    "world.max_footprint=[11, 13]",
    "world.max_rooms=5",
    "render.width=16",
    "render.height=12",
]


def _refused(capsys, rc: int, *needles: str) -> str:
    """Exit 2 and exactly one stderr line, `error: ...`, holding every needle."""
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("error: "), err
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


# --------------------------------------------------------------------------------------------
# The run directory records its config; a resume under another one is refused
# --------------------------------------------------------------------------------------------


def test_run_dir_records_config_and_a_changed_resume_is_refused(tmp_path, capsys):
    cfg = runs.resolve_config("smoke", "near")
    run_dir = tmp_path / "near-run"
    current = runs.run_config(cfg, "near", MOVE2HEAR)
    runs.record_run(run_dir, current, {"world": "w", "acoustics": "a", "sounds": "s"})
    (run_dir / "ckpt").mkdir()
    # What the run directory records: the resolved config, versions, git revision, banks.
    assert runs.recorded_config(run_dir) == current
    assert yaml.safe_load((run_dir / "config.yaml").read_text())["ppo"]["lr"] == cfg.ppo.lr
    session = json.loads((run_dir / "run.json").read_text())["sessions"][0]
    assert session["versions"]["jax"] == jax.__version__
    assert set(session["banks"]) == {"world", "acoustics", "sounds"} and "git" in session
    before = sorted(p.name for p in run_dir.iterdir())

    base = ["--env", "near", "--preset", "smoke", "--run-dir", str(run_dir), "--resume"]
    rc = train.main([*base, "--set", "ppo.lr=3e-4", "--set", "ppo.reward=nmse"])
    line = _refused(capsys, rc, "--resume", "ppo.lr", "ppo.reward", "--allow-change")
    assert "ppo.updates" not in line
    rc = train.main([*base, "--set", "ppo.updates=8"])  # it sets the lr decay: refused too
    _refused(capsys, rc, "ppo.updates (4 -> 8)")
    assert sorted(p.name for p in run_dir.iterdir()) == before  # nothing written

    # A key that leaves the math alone passes; a named key is allowed (and recorded).
    cfg2 = runs.resolve_config("smoke", "near", None, ["ppo.eval_every=4", "ppo.lr=3e-4"])
    new = runs.run_config(cfg2, "near", MOVE2HEAR)
    with pytest.raises(ConfigError, match=r"ppo.lr \(0.0001 -> 0.0003\)"):
        runs.check_resume(run_dir, new)
    changes = runs.check_resume(run_dir, new, ("ppo.lr",))
    assert set(changes) == {"ppo.eval_every", "ppo.lr"}
    runs.record_run(run_dir, new, {}, ("ppo.lr",), changes)
    last = json.loads((run_dir / "run.json").read_text())["sessions"][-1]
    assert last["allowed_changes"] == ["ppo.lr"] and last["config_changes"]["ppo.lr"][1] == 3e-4
    with pytest.raises(ConfigError, match="--allow-change: ppo.nope is not a key"):
        runs.check_resume(run_dir, new, ("ppo.nope",))


def test_resume_of_a_run_recorded_before_a_field_was_added(tmp_path):
    """A field added later that the run's config.yaml lacks ran at the value every config had
    then: its default (hashed only off it: nets.mono_output), or its legacy value where the
    default has changed since (acoustics.source_offset 0.0, source_directivity omni). Resuming
    at that value passes; at another one, the new default included, is refused."""
    added = ("acoustics.source_offset", "acoustics.source_directivity", "nets.mono_output")
    legacy = ["acoustics.source_offset=0.0", "acoustics.source_directivity=omni"]
    current = runs.run_config(runs.resolve_config("smoke", None, None, legacy), None)
    assert all(k in current for k in added)
    old = {k: v for k, v in current.items() if k not in added}
    runs.record_run(tmp_path, old, {})
    assert runs.check_resume(tmp_path, current) == {}
    default = runs.run_config(runs.resolve_config("smoke", None, None, []), None)
    assert default["acoustics.source_offset"] == 0.5
    with pytest.raises(ConfigError, match=r"acoustics.source_offset \(None -> 0.5\)"):
        runs.check_resume(tmp_path, default)


# --------------------------------------------------------------------------------------------
# A damaged latest checkpoint: fall back to the newest intact one
# --------------------------------------------------------------------------------------------


def _truncate_largest(step_dir: Path) -> None:
    """Cut the largest array data file of a checkpoint in half (orbax keeps it twice: the
    process's OCDBT folder and the merged one)."""
    files = [p for p in step_dir.rglob("*") if p.is_file() and p.parent.name == "d"]
    size = max(p.stat().st_size for p in files)
    for p in files:
        if p.stat().st_size == size:
            os.truncate(p, size // 2)


def _toy_loop(ckpts: Checkpoints, writer, total: int, **kw) -> loop.Loop:
    def chunk(s):
        return {"step": s["step"] + 1, "w": s["w"] * 0.5 + 1.0}, {"loss": float(s["w"].sum())}

    return loop.Loop(chunk=chunk, step_of=lambda s: int(s["step"]), total=total, eval_every=100,
                     ckpt_every=2, label="toy", desc="toy", ckpts=ckpts, writer=writer,
                     validate=lambda *a: None, postfix=lambda m, r: {}, progress=False,
                     **kw)  # fmt: skip


def test_a_damaged_latest_checkpoint_falls_back_to_the_previous_one(tmp_path, capsys):
    like = {"step": np.zeros((), np.int32), "w": np.zeros(300, np.float32)}
    ck = Checkpoints(tmp_path / "ckpt")
    writer = loop.ScalarLog(tmp_path / "tb")
    state = loop.run(_toy_loop(ck, writer, 4), like)  # checkpoints at 2 and 4
    assert ck.latest_step() == 4
    _truncate_largest(tmp_path / "ckpt" / "4")
    got, step = loop.restore_intact(ck, like, set_aside=True)
    out = [ln for ln in capsys.readouterr().out.splitlines() if "warning" in ln]
    assert step == 2 and int(got["step"]) == 2
    assert len(out) == 1 and "ckpt/4: damaged checkpoint" in out[0]
    assert (tmp_path / "ckpt.damaged" / "4").is_dir() and ck.latest_step() == 2
    # The run resumes from there and rewrites step 4: nothing is lost.
    resumed = loop.run(_toy_loop(ck, writer, 6), got)
    other = Checkpoints(tmp_path / "b")
    full = loop.run(_toy_loop(other, writer, 6), like)
    other.close()
    np.testing.assert_array_equal(resumed["w"], full["w"])
    assert ck.latest_step() == 6 and int(state["step"]) == 4
    # None intact: one line naming the folder.
    for s in ck.mngr.all_steps():
        _truncate_largest(tmp_path / "ckpt" / str(s))
    with pytest.raises(ConfigError, match=r"ckpt: no intact checkpoint \(steps \[2, 4, 6\]"):
        loop.restore_intact(ck, like)
    assert "warning" not in capsys.readouterr().out
    ck.close()
    writer.close()


# --------------------------------------------------------------------------------------------
# TensorBoard scalars survive a SIGKILL
# --------------------------------------------------------------------------------------------

_KILLED = r"""
import sys, time
import numpy as np
from m2h_jax.runlog import Checkpoints
from m2h_jax.training import loop
out = sys.argv[1]
def chunk(s):
    if s["step"] == 3:
        print("logged 3 steps", flush=True)
        time.sleep(600)  # killed here
    return {"step": s["step"] + 1}, {"loss": 0.5 * float(s["step"])}
lp = loop.Loop(chunk=chunk, step_of=lambda s: s["step"], total=100, eval_every=1000,
               ckpt_every=1000, label="toy", desc="toy", ckpts=Checkpoints(out + "/ckpt"),
               writer=loop.ScalarLog(out + "/tb"), validate=lambda *a: None,
               postfix=lambda m, r: {}, progress=False)
loop.run(lp, {"step": 0})
"""


def _scalars(events: Path) -> list[tuple[int, str, float]]:
    from tensorboardX.proto import event_pb2

    raw, out, i = events.read_bytes(), [], 0
    while i + 12 <= len(raw):
        (n,) = struct.unpack("<Q", raw[i : i + 8])
        ev = event_pb2.Event.FromString(raw[i + 12 : i + 12 + n])
        out += [(ev.step, v.tag, v.simple_value) for v in ev.summary.value]
        i += 12 + n + 4
    return out


def test_tensorboard_scalars_survive_a_sigkill(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    p = subprocess.Popen([sys.executable, "-c", _KILLED, str(tmp_path)], env=env, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        assert p.stdout.readline().strip() == "logged 3 steps"
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=60)
    assert p.returncode == -signal.SIGKILL
    (events,) = (tmp_path / "tb").glob("events.out.tfevents.*")
    assert _scalars(events) == [(1, "train/loss", 0.0), (2, "train/loss", 0.5),
                                (3, "train/loss", 1.0)]  # fmt: skip


# --------------------------------------------------------------------------------------------
# One error style: refused before any work, one line, exit 2, no run directory
# --------------------------------------------------------------------------------------------


def test_too_many_devices_is_refused_before_any_work(tmp_path, capsys):
    run_dir = tmp_path / "run"
    t0 = time.perf_counter()
    rc = train.main(["--env", "near", "--preset", "smoke", "--devices", "3", "--run-dir",
                     str(run_dir)])  # fmt: skip
    _refused(capsys, rc, "--devices: 3 requested", f"has {jax.device_count()} device")
    assert time.perf_counter() - t0 < 10 and not run_dir.exists()


def test_a_warm_start_from_nowhere_is_refused_before_any_work(tmp_path, capsys):
    run_dir = tmp_path / "run"
    rc = train.main(["--env", "far", "--preset", "smoke", "--run-dir", str(run_dir),
                     "--set", f"nav.init_from={tmp_path / 'nowhere'}"])  # fmt: skip
    _refused(capsys, rc, "nav.init_from", "nowhere holds no checkpoint")
    assert not run_dir.exists()


def _sound_bank(path: Path, meta: dict, classes: int = 12) -> Path:
    """A tiny sound bank (3 clips per class and split), written as a file would be."""
    rng = np.random.default_rng(0)
    n = classes * 3
    clips = rng.standard_normal((n, 16000))
    clips *= np.sqrt(1.2 / np.mean(clips**2, axis=1, keepdims=True))
    arrays = {"clips": clips.astype(np.float32),
              "label": np.repeat(np.arange(classes), 3).astype(np.int32),
              "split": np.tile(np.arange(3), classes).astype(np.int32),
              "recording": np.arange(n, dtype=np.int32)}  # fmt: skip
    return save_bank(path, "sound_bank", arrays, "h", meta)


def test_a_bank_error_during_train_is_one_line_and_leaves_no_run_dir(tmp_path, capsys,
                                                                     monkeypatch):  # fmt: skip
    """A corrupt field value (meta.power: 'loud') met once training has started."""
    monkeypatch.setenv("M2H_DATA", str(tmp_path / "data"))
    loud = _sound_bank(tmp_path / "loud.npz", {"power": "loud"})
    with pytest.raises(BankError, match=r"loud.npz: meta.power is 'loud', expected a positive"):
        load_sound_bank(loud)
    run_dir = tmp_path / "run"
    rc = train.main(["--stage", "pretrain", "--preset", "smoke", "--run-dir", str(run_dir),
                     "--no-progress", "--set", f"sounds.bank={loud}"])  # fmt: skip
    _refused(capsys, rc, "loud.npz", "meta.power")
    assert not run_dir.exists() and not (tmp_path / "data" / "world").exists()


# --------------------------------------------------------------------------------------------
# Global flags in any position; bake --preset
# --------------------------------------------------------------------------------------------


def _bake_cfg(argv: list[str]):
    args = bake.build_parser().parse_args(runs.hoist_global_flags(argv))
    return runs.global_config(args, True, "bake")


def test_global_flags_work_in_any_position_and_bake_takes_a_preset(tmp_path, capsys):
    show = ["show", "val-000", "--source", "0"]
    after = _bake_cfg(["acoustics", *show, "--set", "world.num_scenes.val=1"])
    between = _bake_cfg(["acoustics", "--set", "world.num_scenes.val=1", *show])
    before = _bake_cfg(["--set", "world.num_scenes.val=1", "acoustics", *show])
    assert after == between == before and before.world.num_scenes.val == 1
    smoke = _bake_cfg(["world", "--preset", "smoke"])
    assert smoke == runs.resolve_config("smoke", None) and smoke.world.num_scenes.train == 2
    plain, dflt = _bake_cfg(["world"]), load_config()  # default preset cpu: default banks
    for sec in ("world", "render", "acoustics", "sounds"):
        assert getattr(plain, sec) == getattr(dflt, sec), sec
    rc = bake.main(["soundspaces", "--root", str(tmp_path), "--set", "world.seed=3"])
    _refused(capsys, rc, "--set: bake soundspaces reads no config")
    rc = bake.main(["world", "--preset", "smoke", "--set", "world.seed=-1"])
    _refused(capsys, rc, "world.seed")


# --------------------------------------------------------------------------------------------
# Banks that would load silently wrong
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene_arrays():
    from m2h_jax.world.scene import assemble_bank, bake_scene

    return assemble_bank([bake_scene(load_config(None, TINY), "train", 0)]).arrays()


def test_an_in_place_rewrite_with_restored_mtime_is_noticed(scene_arrays, tmp_path):
    """The same file (inode), size and mtime_ns, other bytes behind the old checksums: a
    stamp of (size, mtime, inode) vouched for it; the ctime gives it away."""
    from m2h_jax.banks import read_bank_meta, scene_bank_from_arrays

    good = save_scene_bank(tmp_path / "w.npz", scene_bank_from_arrays(scene_arrays), "h")
    load_scene_bank(good)  # stamped
    st, record = good.stat(), read_bank_meta(good)
    with zipfile.ZipFile(good) as zf:
        names = [n for n in zf.namelist() if n != "__meta__.json"]
    arrays = {k: v.copy() for k, v in scene_arrays.items()}
    arrays["rgb"][0, 0, 0, 0, 0, 0] ^= 1  # a valid value: only the checksum can tell
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        zf.writestr(zipfile.ZipInfo("__meta__.json", (1980, 1, 1, 0, 0, 0)), json.dumps(record))
        for name in names:
            npy = io.BytesIO()
            np.lib.format.write_array(npy, arrays[name[:-4]], allow_pickle=False)
            zf.writestr(zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0)), npy.getvalue())
    time.sleep(0.01)
    good.write_bytes(buf.getvalue())  # in place
    os.utime(good, ns=(st.st_atime_ns, st.st_mtime_ns))  # `touch -r`: mtime back
    now = good.stat()
    assert (now.st_ino, now.st_size, now.st_mtime_ns) == (st.st_ino, st.st_size, st.st_mtime_ns)
    with pytest.raises(BankError, match="w.npz: field 'rgb' checksum mismatch"):
        load_scene_bank(good)


def _forge_stamp(path: Path) -> None:
    """A stamp that vouches for this very file (as if it had been checked): the values
    must be checked anyway."""
    from m2h_jax.banks import io as bank_io

    stamp = {"stat": bank_io._stat_key(path), "schema_version": bank_io.SCHEMA_VERSION,
             "fields": sorted(k for k in np.load(path).files if k != "__meta__")}  # fmt: skip
    path.with_name(path.name + ".verified").write_text(json.dumps(stamp))


@pytest.mark.parametrize(
    "field, edit, needle",
    [
        ("node_xy", lambda a: a.__setitem__((0, 3, 0), np.nan), "holds non-finite values"),
        ("node_xy", lambda a: a.__setitem__((0, 3, 0), 1e9),
         "must lie inside the scene's footprint"),
        ("next_node", lambda a: a.__setitem__((0, 0, 0), 10_000), "indices must be in"),
        ("next_node", lambda a: a.__setitem__((0, 0, 0), 20),  # a valid node metres away
         "joins nodes more than the grid spacing (1 m) apart"),
        ("geodesic", lambda a: a.__setitem__((0, 0, 1), 1e6), "must be symmetric"),
        ("geodesic", lambda a: a.__setitem__((0, slice(0, 2), slice(0, 2)), [[0, 1e6], [1e6, 0]]),
         "exceeds (nodes - 1) x the grid spacing"),
        ("geodesic", lambda a: a.__setitem__((0, slice(0, 2), slice(0, 2)), 0),
         "is shorter than the straight line"),
    ],
)  # fmt: skip
def test_bad_scene_values_are_refused_on_every_load(scene_arrays, tmp_path, field, edit, needle):
    arrays = {k: v.copy() for k, v in scene_arrays.items()}
    edit(arrays[field])
    path = save_bank(tmp_path / "bad.npz", "scene_bank", arrays, "h")  # checksums consistent
    _forge_stamp(path)
    with pytest.raises(BankError, match=f"bad.npz: field '{field}' {needle}".replace("(", r"\(")
                       .replace(")", r"\)")):  # fmt: skip
        load_scene_bank(path)


def test_soundspaces_geodesics_count_hops(scene_arrays):
    from m2h_jax.banks import validate_scene_arrays

    a = {k: v.copy() for k, v in scene_arrays.items()}
    n = int(a["num_nodes"][0])
    hops = np.abs(np.arange(n)[:, None] - np.arange(n)[None]).astype(np.float32)
    a["geodesic"][0, :n, :n] = hops  # whole hops: fine for "hops", not for a metric graph
    validate_scene_arrays(a, "ss", "hops")
    a["geodesic"][0, 0, 2] = a["geodesic"][0, 2, 0] = 1.5
    with pytest.raises(BankError, match="must count whole hops"):
        validate_scene_arrays(a, "ss", "hops")


def _acoustic_arrays(delay: float) -> dict[str, np.ndarray]:
    """A one-scene, two-node acoustic bank with one path per pair."""
    s, n, p, bd, r, f = 1, 2, 1, 7, 1, 8001
    w = np.full((bd, f), 1.0 / bd, np.float32)
    return {
        "path_delay": np.full((s, n, n, p), delay, np.float32),
        "path_gain": np.full((s, n, n, p, bd), 0.5, np.float16),
        "path_dir": np.zeros((s, n, n, p, 2), np.float16),
        "path_mask": np.ones((s, n, n, p), bool),
        "late_energy": np.zeros((s, n, n, bd), np.float16),
        "late_onset": np.full((s, n, n), 100.0, np.float32),
        "node_room": np.zeros((s, n), np.int32),
        "room_rt60": np.full((s, r, bd), 0.4, np.float32),
        "tail_spec": np.zeros((s, r, 2, f), np.complex64),
        "hrtf_gain": np.ones((4, 2, 2, bd), np.float32),
        "hrtf_delay": np.zeros((4, 2, 2), np.float32),
        "band_kernels": np.zeros((2, bd, 8), np.float32),
        "bin_weights": w,
    }


def test_path_delays_beyond_physical_bounds_are_refused(tmp_path):
    from types import SimpleNamespace

    meta = {"config": {"speed_of_sound": 343.0, "max_order": 2, "min_distance": 0.5}}
    room = SimpleNamespace(footprint=np.array([[10.0, 12.0]]), wall_height=np.array([2.7]))
    ok = save_bank(tmp_path / "ok.npz", "acoustic_bank", _acoustic_arrays(300.0), "h", meta)
    load_acoustic_bank(ok, scenes=room)
    huge = save_bank(tmp_path / "a.npz", "acoustic_bank", _acoustic_arrays(1e12), "h", meta)
    _forge_stamp(huge)
    with pytest.raises(BankError, match="a.npz: field 'path_delay' reaches 1e\\+12 samples"):
        load_acoustic_bank(huge)
    # Within the 1-s RIR, but longer than three legs across a 10 x 12 m box can take.
    far = save_bank(tmp_path / "b.npz", "acoustic_bank", _acoustic_arrays(5000.0), "h", meta)
    load_acoustic_bank(far)
    with pytest.raises(BankError, match=r"b.npz: field 'path_delay' scene \[0\] reaches"):
        load_acoustic_bank(far, scenes=room)
    loud = _acoustic_arrays(300.0)
    loud["path_gain"][:] = 30.0
    path = save_bank(tmp_path / "c.npz", "acoustic_bank", loud, "h", meta)
    with pytest.raises(BankError, match="c.npz: field 'path_gain' reaches 30, above 1 / min"):
        load_acoustic_bank(path)


# --------------------------------------------------------------------------------------------
# Bake workers never fork a process that has loaded JAX
# --------------------------------------------------------------------------------------------

_BAKE = r"""
import jax, jax.numpy as jnp
jnp.ones(3).block_until_ready()  # JAX loaded and its threads running
from m2h_jax.config import load_config
from m2h_jax.world.scene import bake_split
cfg = load_config(None, {tiny!r} + ["world.num_scenes.train=2"])
bank, meta = bake_split(cfg, "train", workers=2, progress=False)
print("baked", bank.num_scenes)
"""


def test_world_bake_workers_are_spawned_not_forked():
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", _BAKE.format(tiny=TINY)], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0 and "baked 2" in r.stdout, r.stderr[-2000:]
    assert "os.fork()" not in r.stderr, r.stderr[-2000:]


# --------------------------------------------------------------------------------------------
# Sound import: dropped classes named, meta.classes true, clear messages; training on it
# --------------------------------------------------------------------------------------------


def _wav(path: Path, seconds: float, rng) -> Path:
    import soundfile

    path.parent.mkdir(parents=True, exist_ok=True)
    soundfile.write(str(path), rng.standard_normal(int(seconds * 16000)) * 0.1, 16000,
                    subtype="PCM_16")  # fmt: skip
    return path


def test_sound_import_names_dropped_classes_and_truncated_files(tmp_path):
    from m2h_jax.config.sounds import SoundsConfig
    from m2h_jax.sounds.build import load_chosen_bank
    from m2h_jax.sounds.importer import import_folder

    rng = np.random.default_rng(0)
    coll = tmp_path / "coll"
    for i in range(3):
        _wav(coll / "a_speech" / f"{i}.wav", 6.0, rng)
    cut = _wav(coll / "b_music" / "cut.wav", 3.0, rng)
    os.truncate(cut, 44 + 2 * 8000)  # header says 3 s, the file holds 0.5 s
    _wav(coll / "b_music" / "short.wav", 15999 / 16000, rng)
    bank, report = import_folder(coll, SoundsConfig())
    lines = report.lines()
    assert "skipped b_music/cut.wav: truncated (its header declares 96000 data bytes, the " \
           "file holds 16000)" in lines  # fmt: skip
    assert "skipped b_music/short.wav: too short (15999 samples at 16000 Hz, a clip needs " \
           "16000)" in lines  # fmt: skip
    assert "dropped class b_music: none of its 2 files is usable" in lines
    assert bank.meta["classes"][:2] == ["a_speech", ""] and set(bank.label.tolist()) == {0}
    # Training on an imported bank needs every class in every split: refused by name.
    path = save_bank(tmp_path / "imp.npz", "sound_bank", bank.arrays(), "k", bank.meta)
    with pytest.raises(BankError, match=r"sounds.bank: .*imp.npz has no train clips of class"
                                        r"\(es\) 1 '', 2 ''"):  # fmt: skip
        load_chosen_bank(path)
    full = _sound_bank(tmp_path / "full.npz", {"classes": [f"c{i}" for i in range(12)]})
    sounds, _, got = load_chosen_bank(full)
    assert got == full and np.asarray(sounds.label).max() == 11


# --------------------------------------------------------------------------------------------
# SoundSpaces import: a truncated RIR is counted with the unreadable ones
# --------------------------------------------------------------------------------------------


def test_soundspaces_truncated_rir_is_counted_and_reported(tmp_path):
    from scipy.io import wavfile

    from m2h_jax.acoustics.soundspaces import import_scene
    from m2h_jax.world.importers.soundspaces_fixture import write_fixture

    write_fixture(tmp_path, "tiny", grid=(3, 2), rir_samples=64, long_rir_samples=64,
                  image_size=8)  # fmt: skip
    clean = import_scene(tmp_path, "tiny", tmp_path / "a", log=lambda *_: None)
    wavs = sorted((tmp_path / "binaural_rirs/mp3d/tiny/0").glob("*.wav"))
    good = next(p for p in wavs if wavfile.read(p)[1].shape[0] >= 32)
    raw = good.read_bytes()
    data = raw.index(b"data") + 8
    good.write_bytes(raw[: data + 8 * 4])  # four whole frames of a longer RIR (float32 x 2)
    with _no_scipy_warning():
        report = import_scene(tmp_path, "tiny", tmp_path / "b", log=lambda *_: None)
    assert report["unreadable_rirs"] == clean["unreadable_rirs"] + 1
    assert str(good) in report["bad_rir_examples"]


class _no_scipy_warning:
    """Fail on a WavFileWarning escaping the importer (it is counted instead)."""

    def __enter__(self):
        import warnings

        from scipy.io import wavfile

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("error", wavfile.WavFileWarning)

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)
        return False


# --------------------------------------------------------------------------------------------
# Through the policy driver (slow): recorded config, a damaged latest checkpoint on resume
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_policy_resume_from_a_damaged_checkpoint_equals_the_uninterrupted_run(banks, tmp_path,
                                                                              capsys):  # fmt: skip
    from test_train_policy import SMOKE, _params, upscale_rgb

    from m2h_jax.nets import preset
    from m2h_jax.rl import pretrain as pt
    from m2h_jax.training.policy import train_policy

    b = upscale_rgb(banks)
    st = pt.init_separators(jax.random.PRNGKey(0), preset("smoke", impl="plain"),
                            pt.make_optimizer(1e-3, 1e-5))  # fmt: skip
    seps = pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None,
                             step=st.step)  # fmt: skip
    cfg = load_config(None, [*SMOKE, "ppo.updates=6"])
    full, _, _ = train_policy(cfg, "near", tmp_path / "a", False, seps, b, b, False)
    part, _, _ = train_policy(cfg, "near", tmp_path / "b", False, seps, b, b, False, max_chunks=2)
    assert int(part.update) == 4 and (tmp_path / "b" / "config.yaml").is_file()
    _truncate_largest(tmp_path / "b" / "ckpt" / "4")
    capsys.readouterr()
    resumed, _, hist = train_policy(cfg, "near", tmp_path / "b", True, seps, b, b, False)
    assert "ckpt/4: damaged checkpoint" in capsys.readouterr().out
    assert int(resumed.update) == 6 and [h["update"] for h in hist] == [0, 2, 4, 6]
    for x, y in zip(_params(full), _params(resumed), strict=True):
        np.testing.assert_array_equal(x, y)
    cfg_lr = load_config(None, [*SMOKE, "ppo.updates=6", "ppo.lr=3e-4"])
    with pytest.raises(ConfigError, match=r"--resume: .* ppo.lr"):
        train_policy(cfg_lr, "near", tmp_path / "b", True, seps, b, b, False)
    sessions = json.loads((tmp_path / "b" / "run.json").read_text())["sessions"]
    assert len(sessions) == 2 and sessions[0]["banks"]["sounds"]


# --------------------------------------------------------------------------------------------
# Issue 43: every fault one line (exit 2, or 130 for an interrupt), nothing half-written
# --------------------------------------------------------------------------------------------


def _env(**kw: str) -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu",
            "M2H_COMPILE_CACHE": "0", **kw}  # fmt: skip


def _lines(text: str) -> list[str]:
    """Non-empty lines, progress bars (carriage-return segments) split apart."""
    return [ln for ln in text.replace("\r", "\n").splitlines() if ln.strip()]


_DAMAGED = r"""
import os, sys
from pathlib import Path
import numpy as np
from m2h_jax.runlog import Checkpoints
from m2h_jax.training import loop
out = Path(sys.argv[1])
like = {f"w{i}": np.random.default_rng(i).standard_normal((64, 64)).astype(np.float32)
        for i in range(40)}  # 40 arrays: orbax reads them concurrently
ck = Checkpoints(out / "ckpt")
ck.save(2, like)
ck.save(4, like)
for p in (out / "ckpt" / "4").rglob("*"):
    if p.is_file() and p.parent.name == "d":
        os.truncate(p, p.stat().st_size // 2)
got, step = loop.restore_intact(ck, like, set_aside=True)
print("restored", step, bool(np.array_equal(got["w3"], like["w3"])))
"""


def test_a_damaged_checkpoint_is_refused_before_orbax_reads_it(tmp_path):
    """Its files against the manifest saved with it: one warning, none of orbax's "Event loop
    is closed" tracebacks (one per array it was still reading when the first read failed)."""
    r = subprocess.run([sys.executable, "-c", _DAMAGED, str(tmp_path)], env=_env(), cwd=ROOT,
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and "Event loop" not in r.stderr, r.stderr[-3000:]
    warn = [ln for ln in _lines(r.stdout) if ln.startswith("warning")]
    assert len(warn) == 1 and "ckpt/4: damaged checkpoint (default/" in warn[0], r.stdout
    assert "were saved), moved to" in warn[0] and "using step 2" in warn[0]
    assert "restored 2 True" in r.stdout


_FULL = r"""
import resource, signal, sys
import numpy as np
from m2h_jax.errors import guard
from m2h_jax.runlog import Checkpoints
kind = sys.argv[2]
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails: EFBIG
noise = np.random.default_rng(0).standard_normal(200_000).astype(np.float32)
if kind == "checkpoint":
    ck = Checkpoints(sys.argv[1])
    ck.save(2, {"w": noise[:8]})
    resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))
    sys.exit(guard(lambda: ck.save(4, {"w": noise})))
from m2h_jax.banks import save_bank
resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))
sys.exit(guard(lambda: save_bank(sys.argv[1] + "/w.npz", "scene_bank", {"x": noise}, "h")))
"""


def _full_disk(folder: Path, kind: str) -> str:
    r = subprocess.run([sys.executable, "-c", _FULL, str(folder), kind], env=_env(), cwd=ROOT,
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    err = _lines(r.stderr)
    assert r.returncode == 2 and len(err) == 1 and err[0].startswith("error: "), r.stderr[-3000:]
    return err[0]


def test_a_full_disk_while_saving_a_checkpoint_is_one_line_and_keeps_the_last_one(tmp_path):
    ckpt = tmp_path / "ckpt"
    line = _full_disk(ckpt, "checkpoint")
    assert f"{ckpt}/4: file too large" in line
    assert "the latest one, step 2, is kept" in line and "--resume" in line
    assert sorted(p.name for p in ckpt.iterdir()) == ["2"]  # no temporary folder left
    like = {"w": np.zeros(8, np.float32)}
    ck = Checkpoints(ckpt)
    assert ck.restore(like)["w"].shape == (8,)
    ck.close()


def test_a_bank_written_onto_a_full_disk_is_one_line_and_leaves_no_file(tmp_path):
    line = _full_disk(tmp_path, "bank")
    assert f"{tmp_path}/w.npz: file too large" in line and "writing a 0.8 MB scene_bank" in line
    assert "$M2H_DATA" in line and not list(tmp_path.iterdir())


@pytest.mark.slow
def test_a_training_run_on_a_full_disk_is_one_line(tmp_path):
    """The real command under a 50 kB file size limit (a full disk, as this process sees it):
    its first checkpoint cannot be written, so it leaves no run directory."""
    import resource

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (50_000, 50_000))

    run_dir = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "m2h_jax.train", "--stage", "pretrain", "--preset",
                        "smoke", "--run-dir", str(run_dir), "--no-progress"], env=_env(),
                       cwd=ROOT, capture_output=True, text=True, timeout=900,
                       preexec_fn=limit)  # fmt: skip
    err = _lines(r.stderr)
    assert r.returncode == 2 and len(err) == 1, r.stderr[-3000:]
    assert "file too large" in err[0] and not run_dir.exists()


def _make_read_only(folder: Path, monkeypatch) -> str:
    """Make writes under `folder` fail as on a read-only filesystem; returns the words the
    refusal uses. chmod where that stops this user (EACCES); as root, which chmod does not
    stop, the calls that create or replace files and folders under it raise EROFS."""
    os.chmod(folder, 0o555)
    try:
        (folder / ".probe").write_text("x")
    except OSError:
        return "permission denied"  # (the test makes it writable again at its end)
    (folder / ".probe").unlink()
    os.chmod(folder, 0o755)
    import builtins
    import errno

    def inside(p) -> bool:
        if not isinstance(p, str | bytes | os.PathLike):
            return False  # a file descriptor
        return Path(os.fsdecode(p)).resolve().is_relative_to(folder.resolve())

    def refuse(p):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(p))

    real = {"open": builtins.open, "os.open": os.open, "mkdir": os.mkdir, "replace": os.replace}

    def fake_open(file, mode="r", *a, **k):
        if inside(file) and any(c in mode for c in "wax+"):
            refuse(file)
        return real["open"](file, mode, *a, **k)

    def fake_os_open(path, flags, *a, **k):
        if inside(path) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            refuse(path)
        return real["os.open"](path, flags, *a, **k)

    def fake_mkdir(path, *a, **k):
        if inside(path):
            refuse(path)
        return real["mkdir"](path, *a, **k)

    def fake_replace(src, dst, *a, **k):
        if inside(dst):
            refuse(dst)
        return real["replace"](src, dst, *a, **k)

    for mod, name, fake in ((builtins, "open", fake_open), (io, "open", fake_open),
                            (os, "open", fake_os_open), (os, "mkdir", fake_mkdir),
                            (os, "replace", fake_replace)):  # fmt: skip
        monkeypatch.setattr(mod, name, fake)
    return "read-only file system"


def test_an_empty_read_only_data_dir_is_refused_before_any_bake(tmp_path, monkeypatch, capsys):
    data = tmp_path / "data"
    data.mkdir()
    words = _make_read_only(data, monkeypatch)
    monkeypatch.setenv("M2H_DATA", str(data))
    run_dir = tmp_path / "run"
    t0 = time.perf_counter()
    rc = train.main(["--stage", "pretrain", "--preset", "smoke", "--run-dir", str(run_dir),
                     "--no-progress"])  # fmt: skip
    _refused(capsys, rc, f"{data}/sounds/", words, "the sound bank into $M2H_DATA")
    assert time.perf_counter() - t0 < 10 and not run_dir.exists()  # no synthesis first
    os.chmod(data, 0o755)


def test_valid_banks_in_a_read_only_data_dir_load(tmp_path, monkeypatch):
    """Their load writes a stamp where it can; where it cannot, nothing fails."""
    path = _sound_bank(tmp_path / "ro" / "s.npz", {})
    _make_read_only(path.parent, monkeypatch)
    bank, _ = load_sound_bank(path)
    assert bank.clips.shape == (36, 16000) and not path.with_name("s.npz.verified").exists()
    os.chmod(path.parent, 0o755)


def test_an_interrupt_is_one_line_exit_130_and_leaves_no_run_dir(tmp_path, capsys, monkeypatch):
    def interrupted(args, stage, cfg, run_dir):
        run_dir.mkdir(parents=True)
        (run_dir / "config.yaml").write_text("{}")
        raise KeyboardInterrupt

    monkeypatch.setattr(train, "train_stage", interrupted)
    run_dir = tmp_path / "run"
    rc = train.main(["--stage", "pretrain", "--preset", "smoke", "--run-dir", str(run_dir)])
    err = _lines(capsys.readouterr().err)
    assert rc == 130 and len(err) == 1 and err[0].startswith("interrupted: "), err
    assert "--resume" in err[0] and not run_dir.exists()


@pytest.mark.slow
def test_ctrl_c_during_a_bake_is_one_line_and_leaves_whole_banks(tmp_path):
    """SIGINT to the bake's process group (as Ctrl-C sends it) while its workers run: exit
    130, one line (no worker tracebacks), and every bank file there loads."""
    import threading

    p = subprocess.Popen([sys.executable, "-m", "m2h_jax.bake", "world", "--preset", "smoke"],
                         env=_env(M2H_DATA=str(tmp_path)), cwd=ROOT, start_new_session=True,
                         stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)  # fmt: skip
    err: list[str] = []
    started = threading.Event()

    def read():
        for chunk in iter(lambda: p.stderr.read(64), ""):
            err.append(chunk)
            if "bake world/" in "".join(err):
                started.set()

    threading.Thread(target=read, daemon=True).start()
    assert started.wait(300), "".join(err)[-2000:]
    time.sleep(1.0)  # the workers are baking scenes
    os.killpg(p.pid, signal.SIGINT)
    assert p.wait(timeout=120) == 130
    time.sleep(0.5)
    lines = [ln for ln in _lines("".join(err)) if "scene/s" not in ln and "%|" not in ln]
    assert len(lines) == 1 and lines[0].startswith("interrupted: "), lines
    assert not [f for f in tmp_path.rglob("*") if ".tmp" in f.name]
    for bank in tmp_path.rglob("*.npz"):
        load_scene_bank(bank)


def test_a_config_that_is_not_utf8_text_or_is_a_folder_is_named(tmp_path, capsys):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes("ppo:\n  lr: 3e-4  # r\xe9glage\n".encode("latin-1"))
    base = ["--stage", "pretrain", "--preset", "smoke", "--run-dir", str(tmp_path / "run")]
    rc = train.main([*base, "--config", str(bad)])
    _refused(capsys, rc, f"{bad}: not UTF-8 text (byte 0xe9 at offset")
    rc = train.main([*base, "--config", str(tmp_path)])
    _refused(capsys, rc, f"{tmp_path}: is a folder; --config takes a YAML file")
    assert not (tmp_path / "run").exists()


def test_resume_with_nothing_to_resume_is_refused(tmp_path, capsys):
    typo = tmp_path / "rnu"
    rc = train.main(["--stage", "pretrain", "--preset", "smoke", "--run-dir", str(typo),
                     "--resume"])  # fmt: skip
    _refused(capsys, rc, f"--resume: {typo} holds no checkpoint", "drop --resume")
    assert not typo.exists()


def test_an_unknown_eval_method_is_refused_with_the_known_names(capsys):
    from m2h_jax.eval.cli import main

    rc = main(["--env", "near", "--preset", "smoke", "--methods", "doa", "nonsense"])
    _refused(capsys, rc, "--methods: unknown 'nonsense' for --env near", "Stand In-Place", "doa")
    rc = main(["--env", "far", "--preset", "smoke", "--methods", "doa"])  # near-target only
    _refused(capsys, rc, "--methods: unknown 'doa' for --env far")
    rc = main(["--env", "near", "--preset", "smoke", "--extra-methods", "stand"])  # a name
    _refused(capsys, rc, "--extra-methods: unknown 'stand'")


@dataclasses.dataclass(frozen=True)
class _Spec:
    env: Any


class _Runner:
    """Stands in for eval.runner.Runner: counts the methods it runs."""

    n_envs, seed = 2, 0

    def __init__(self, banks_key: str):
        self.banks_key, self.ran = banks_key, []

    def run(self, m, episodes, seeds, progress=None):
        from m2h_jax.eval.runner import _PER_EPISODE

        self.ran.append(m.name)
        return {k: np.full((seeds, episodes), float(len(m.name))) for k in _PER_EPISODE}


def test_eval_results_are_cached_by_the_banks_and_a_table_keeps_its_rows(tmp_path, capsys):
    """The result cache follows the banks' content; a rerun with fewer --methods keeps the
    other methods' rows (their results on the same episodes), and a row that cannot be kept
    is named before the table loses it."""
    from types import SimpleNamespace

    from m2h_jax.env.types import EnvParams
    from m2h_jax.eval import runner as R
    from m2h_jax.eval import session as P
    from m2h_jax.eval import suite as S
    from m2h_jax.report import tables as report
    from m2h_jax.report.breakdowns import results_rows
    from m2h_jax.report.names import identifier

    def method(name):  # by its table name
        return S.Method(identifier(name), SimpleNamespace(kind=name), {}, None,
                        _Spec(EnvParams()))  # fmt: skip

    cache, a = tmp_path / "cache", _Runner("banks-a")
    for name in ("Random", S.MAIN, "Stand In-Place"):
        R.cached_run(a, cache, "heard", method(name), 2, 1, sound_split=0)
    R.cached_run(a, cache, "heard", method("Random"), 2, 1, sound_split=0)
    b = _Runner("banks-b")  # the same config naming other banks: nothing is served
    R.cached_run(b, cache, "heard", method("Random"), 2, 1, sound_split=0)
    assert a.ran == ["Random", S.MAIN, "Stand In-Place"] and b.ran == ["Random"]

    ev = SimpleNamespace(opts=SimpleNamespace(methods=["random"], episodes=2, seeds=1),
                         runner=b, out=tmp_path)  # fmt: skip
    now = {m: R.cached_run(b, cache, "heard", method(m), 2, 1, sound_split=0)
           for m in (S.MAIN, "Random")}  # fmt: skip
    assert list(P.keep_earlier_rows(ev, "heard", now, sound_split=0)) == ["Random", S.MAIN]
    ev.runner = a  # banks-a: Stand In-Place ran on these episodes before
    kept = P.keep_earlier_rows(ev, "heard", now, sound_split=0)
    assert list(kept) == ["Stand In-Place", "Random", S.MAIN]
    out = capsys.readouterr().out
    assert "heard: kept the rows of Stand In-Place from" in out and "not in --methods" in out

    full = {"Heard": results_rows(kept)}
    report.write_tables(tmp_path, "table_near", full)
    P.note_dropped_rows(tmp_path / "table_near.json", {"Heard": results_rows(now)})
    assert "table_near.md loses its rows of Stand In-Place" in capsys.readouterr().out


def test_every_damaged_cached_bank_is_refused_with_one_message(scene_arrays, tmp_path,
                                                              monkeypatch):  # fmt: skip
    """World, acoustics and sounds alike: named, never baked again without a word."""
    from m2h_jax.banks import cached_bank, load_cached, read_bank_meta, scene_bank_from_arrays
    from m2h_jax.config.sounds import SoundsConfig
    from m2h_jax.sounds.build import default_bank_path, load_or_build

    monkeypatch.setenv("M2H_DATA", str(tmp_path))
    never = lambda *a: pytest.fail("a damaged bank was baked again")  # noqa: E731
    world = save_scene_bank(tmp_path / "w.npz", scene_bank_from_arrays(scene_arrays), "h")
    meta = {"config": {"speed_of_sound": 343.0, "max_order": 2, "min_distance": 0.5}}
    acoustics = save_bank(tmp_path / "a.npz", "acoustic_bank", _acoustic_arrays(300.0), "h", meta)
    cfg = SoundsConfig()
    sounds = _sound_bank(default_bank_path(cfg), {})

    def refused(path: Path, call) -> str:
        with pytest.raises(BankError) as e:
            call()
        msg = str(e.value)
        assert msg.startswith(f"{path}: damaged cached bank (") and msg.endswith(
            "); remove it and run the command again to bake it afresh"), msg  # fmt: skip
        return msg

    for path in (world, acoustics, sounds):
        os.truncate(path, path.stat().st_size // 2)
    refused(world, lambda: cached_bank(world, "scene_bank", "h", never, never))
    refused(acoustics, lambda: cached_bank(acoustics, "acoustic_bank", "h", never, never))
    refused(sounds, lambda: load_or_build(cfg))
    # Other bytes behind the old checksums (changed in place) read the same way.
    good = save_scene_bank(tmp_path / "g.npz", scene_bank_from_arrays(scene_arrays), "h")
    record = read_bank_meta(good)
    arrays = {k: v.copy() for k, v in scene_arrays.items()}
    arrays["rgb"][0, 0, 0, 0, 0, 0] ^= 1
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        zf.writestr("__meta__.json", json.dumps(record))
        for name, a in arrays.items():
            npy = io.BytesIO()
            np.lib.format.write_array(npy, a, allow_pickle=False)
            zf.writestr(f"{name}.npy", npy.getvalue())
    good.write_bytes(buf.getvalue())
    assert "checksum mismatch" in refused(good, lambda: load_cached(good, load_scene_bank))


def _parsers():
    """Every command line's parser, by name."""
    import importlib

    mods = ("train", "bake", "eval.cli", "diagnostics.calibrate", "experiments.reproduce",
            "experiments.paper_tables", "diagnostics.oracle", "diagnostics.cue_probe",
            "diagnostics.policy_probe")  # fmt: skip
    return {m: importlib.import_module(f"m2h_jax.{m}").build_parser() for m in mods}


def _undocumented(parser, name: str) -> list[str]:
    import argparse

    out = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            helps = {c.dest: c.help for c in a._choices_actions}
            for sub, sp in a.choices.items():
                out += [] if helps.get(sub) else [f"{name} {sub}"]
                out += _undocumented(sp, f"{name} {sub}")
        elif not isinstance(a, argparse._HelpAction) and not a.help:
            out.append(f"{name} {'/'.join(a.option_strings) or a.dest}")
    return out


def test_every_flag_of_every_command_is_documented():
    missing = [m for name, p in _parsers().items() for m in _undocumented(p, name)]
    assert not missing, missing
    assert "$M2H_DATA" in " ".join(train.build_parser().format_help().split())


def test_the_gymnax_example_refuses_bad_arguments_in_one_line(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(ROOT / "examples"))
    import gymnax_ppo

    monkeypatch.chdir(tmp_path)
    for argv, needle in ((["--num-envs", "0"], "--num-envs: must be >= 1, got 0"),
                         (["--updates", "-3"], "--updates: must be >= 1"),
                         (["--updates", "3"], "less than two episodes of 40 steps"),
                         (["--plot", "nowhere/c.png"], "--plot: nowhere is not a folder")):
        _refused(capsys, gymnax_ppo.main(argv), needle)
    assert not list(tmp_path.iterdir())  # nothing left behind


def test_a_missing_separator_run_leaves_no_folder(tmp_path):
    from m2h_jax.training.separators import load_separators

    with pytest.raises(ConfigError, match="no finished separator pretraining"):
        load_separators(runs.resolve_config("smoke", None), "smoke", tmp_path / "seps",
                        published_ok=False)  # fmt: skip
    assert not (tmp_path / "seps").exists()
