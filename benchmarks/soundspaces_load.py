"""Benchmark: import + load of N SoundSpaces-layout scenes; memory, time, fidelity (JSON line).

    python benchmarks/soundspaces_load.py [--scenes 4] [--grid 6 4] [--rir-ms 500]

Writes N synthetic scenes in the exact SoundSpaces 1.0 layout (world/importers/
soundspaces_fixture.py: 1 m grid graph, 128x128 RGBA view pickles, float32 binaural WAVs with
an exponential tail, RT60 0.5 s, some longer than 1 s), imports them (default options:
-60 dB energy-decay truncation, float16), then times `load_soundspaces` and measures:
* memory of the loaded bank (dense RIRs and scene arrays) and on disk, peak RSS;
* fidelity of each storage choice (truncation -30/-40/-60 dB/none x float16/float32) on one
  scene: error of log1p |STFT| of a received 1-s clip against the exact float32 RIR, and the
  signal-to-error ratio of the received waveform, over random (pose, source) pairs;
* extrapolation to Matterport-sized scenes: N*4*N*2*L*bytes for N = 100..1000 nodes at the
  measured L, and the load time at the measured GB/s.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.machine import machine_info  # noqa: E402


def stft_log1p(w: np.ndarray) -> np.ndarray:
    import librosa

    kw = dict(n_fft=1023, hop_length=512, win_length=1023, window="hann", center=True)
    return np.log1p(np.abs(librosa.stft(w, pad_mode="reflect", **kw)))


def fidelity(root: Path, scene: str, tmp: Path, pairs: int = 150) -> dict:
    from m2h_jax.acoustics.soundspaces import ImportOptions, import_scene
    from m2h_jax.world.importers import soundspaces as ss

    variants = {
        "none_float32": ImportOptions(energy_db=None, dtype="float32"),
        "none_float16": ImportOptions(energy_db=None, dtype="float16"),
        "60dB_float32": ImportOptions(energy_db=60.0, dtype="float32"),
        "60dB_float16": ImportOptions(energy_db=60.0, dtype="float16"),
        "40dB_float16": ImportOptions(energy_db=40.0, dtype="float16"),
        "30dB_float16": ImportOptions(energy_db=30.0, dtype="float16"),
    }
    rirs = {}
    for name, opts in variants.items():
        import_scene(root, scene, tmp / name, opts, log=lambda *_: None)
        rirs[name] = ss.load_soundspaces(tmp / name, [scene]).rir[0]
    ref = rirs["none_float32"].astype(np.float64)
    rng = np.random.default_rng(0)
    t = np.arange(16000) / 16000
    clip = np.sin(2 * np.pi * 440 * t) + 0.3 * rng.standard_normal(16000)
    spec = np.fft.rfft(clip * np.sqrt(1.2 / np.mean(clip**2)))
    n = ref.shape[0]
    picks = [tuple(rng.integers(0, [n, 4, n])) for _ in range(pairs)]

    def received(r):
        return np.fft.irfft(np.fft.rfft(r.astype(np.float64), 16000, axis=-1) * spec, 16000)

    out = {}
    for name, rir in rirs.items():
        err, ser = [], []
        for p in picks:
            w0, w1 = received(ref[p]), received(rir[p])
            if not w0.any():
                continue
            err.append(np.abs(stft_log1p(w1) - stft_log1p(w0)).ravel())
            e = np.sum((w1 - w0) ** 2)
            ser.append(np.inf if e == 0 else 10 * np.log10(np.sum(w0**2) / e))
        e = np.concatenate(err)
        out[name] = {
            "L": int(rir.shape[-1]),
            "bytes_per_pair": int(2 * rir.shape[-1] * rir.dtype.itemsize),
            "log1p_mag_err_mean": float(e.mean()),
            "log1p_mag_err_p999": float(np.quantile(e, 0.999)),
            "log1p_mag_err_max": float(e.max()),
            "ser_db_min": round(float(np.min(ser)), 1),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--grid", type=int, nargs=2, default=(6, 4))
    ap.add_argument("--rir-ms", type=float, default=500.0, help="length of most fixture RIRs")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    from m2h_jax.acoustics.soundspaces import import_scene
    from m2h_jax.world.importers import soundspaces as ss
    from m2h_jax.world.importers.soundspaces_fixture import write_fixture

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root, out = tmp / "data", tmp / "bank"
        names = [f"scene_{i:02d}" for i in range(args.scenes)]
        t0 = time.perf_counter()
        for i, name in enumerate(names):
            write_fixture(
                root,
                name,
                grid=tuple(args.grid),
                image_size=args.image_size,
                rir_samples=int(args.rir_ms * 16),
                seed=i,
            )
        write_s = time.perf_counter() - t0
        wav_bytes = sum(p.stat().st_size for p in (root / "binaural_rirs").rglob("*.wav"))
        t0 = time.perf_counter()
        reports = [
            import_scene(root, s, out, workers=args.workers, log=lambda *_: None) for s in names
        ]
        import_s = time.perf_counter() - t0
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        bank = ss.load_soundspaces(out, names)
        load_s = time.perf_counter() - t0
        rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        scene_bytes = sum(
            np.asarray(v).nbytes for v in bank.scenes.arrays().values() if v is not None
        )
        disk = sum(p.stat().st_size for p in out.rglob("*.npz"))
        fid = fidelity(root, names[0], tmp / "fid")

    s, n, _, _, _, L = bank.rir.shape
    gbps = (bank.rir.nbytes + scene_bytes) / 2**30 / load_s
    extrap = {
        str(nodes): {
            "rir_GiB_float16": round(nodes * 4 * nodes * 2 * L * 2 / 2**30, 2),
            "views_GiB_rgb_depth": round(nodes * 4 * 128 * 128 * (3 + 4) / 2**30, 3),
            "load_s_at_measured_rate": round(nodes * 4 * nodes * 2 * L * 2 / 2**30 / gbps, 1),
        }
        for nodes in (100, 200, 300, 500, 1000)
    }
    print(
        json.dumps(
            {
                "benchmark": "soundspaces_load",
                "scenes": s,
                "max_nodes": n,
                "nodes": [r["nodes"] for r in reports],
                "rir_length": L,
                "rir_dtype": str(bank.rir.dtype),
                "truncation": reports[0]["truncation"],
                "lost_energy_max_db": max(r["lost_energy_max_db"] for r in reports),
                "wav_input_MiB": round(wav_bytes / 2**20, 1),
                "rir_MiB": round(bank.rir.nbytes / 2**20, 1),
                "scene_arrays_MiB": round(scene_bytes / 2**20, 1),
                "disk_MiB": round(disk / 2**20, 1),
                "write_fixture_s": round(write_s, 2),
                "import_s": round(import_s, 2),
                "import_files_per_s": round(sum(r["pairs"] for r in reports) / import_s, 1),
                "load_s": round(load_s, 3),
                "load_GiB_per_s": round(gbps, 2),
                "peak_rss_MiB_before_load": round(rss0 / 1024, 1),
                "peak_rss_MiB_after_load": round(rss1 / 1024, 1),
                "fidelity": fid,
                "extrapolated_per_scene_at_this_L": extrap,
                "machine": machine_info(),
            }
        )
    )


if __name__ == "__main__":
    main()
