"""Import real SoundSpaces 1.0 data (Matterport3D) into a scene bank + dense RIR bank (bake):
the acoustic reading of the binaural RIR WAVs, and `import_scene`, which composes one scene.

    python -m m2h_jax.bake soundspaces --root DIR [--scenes S1 S2 ...] [--out OUT]

The command (`acoustics.soundspaces_cli`) reads the layout in
`world.importers.soundspaces_layout`, the graph and views with `world.importers.soundspaces`
and the RIRs here, and writes, per scene, OUT/<scene>/scene.npz (a one-scene SceneBank) and
OUT/<scene>/rir.npz (a one-scene dense RIR bank), which `load_soundspaces(OUT, scenes)` of
`world.importers.soundspaces` loads.

Acoustics (dense, the real RIRs): a periodic 1-s source only sees an RIR modulo 16000
samples, so each RIR is folded to <= 1 s (exact), then truncated to a common length L chosen
from the energy-decay curves of a pilot sample of pairs (the tail beyond L holds less than
`energy_db` dB of the energy; the exact per-pair loss is measured on the full pass and
reported), and stored as float16 by default. Empty or unreadable WAVs are silence (orig) and
counted. Memory is N * 4 * N * 2 * L * bytes per scene (the report prints it), e.g. N = 300,
L = 0.5 s, float16: 11.5 GB -- see benchmarks/soundspaces_load.py for measured figures.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.io import wavfile

from m2h_jax.banks import (
    NUM_HEADINGS,
    read_bank_meta,
    save_dense_rir_bank,
    save_scene_bank,
    scene_bank_from_arrays,
)
from m2h_jax.constants import CLIP_SAMPLES
from m2h_jax.workers import spawn_pool
from m2h_jax.world.importers.soundspaces import build_graph, read_views, scene_arrays
from m2h_jax.world.importers.soundspaces_layout import (
    DATASETS,
    SceneFiles,
    SoundSpacesError,
    heading_to_rir_angle,
    read_graph,
    read_points,
    scene_files,
)

IMPORT_VERSION = 1
PERIOD = CLIP_SAMPLES  # 1-s periodic sources (paper): RIRs are only ever seen modulo this


# --------------------------------------------------------------------------------------------
# RIRs
# --------------------------------------------------------------------------------------------


def read_rir(path: Path, sample_rate: int) -> tuple[np.ndarray | None, str]:
    """One WAV -> ([2, T] float64 folded to <= 1 s, 'ok') or (None, 'empty'|'unreadable'|
    'missing'). Silence, as the orig, for the last three; a wrong rate is an error."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", wavfile.WavFileWarning)
            rate, x = wavfile.read(path)
    except FileNotFoundError:
        return None, "missing"
    except (ValueError, EOFError, OSError):
        return None, "unreadable"
    # scipy reads a file cut short up to where it ends, with only a warning: a truncated
    # RIR is as unreadable as a malformed one (silence, counted, named in the report).
    if any("EOF" in str(w.message) or "truncat" in str(w.message).lower() for w in caught):
        return None, "unreadable"
    if rate != sample_rate:
        raise SoundSpacesError(f"{path}: sample rate {rate} Hz, expected {sample_rate} Hz")
    if x.ndim != 2 or x.shape[1] != 2:
        return (None, "empty") if x.size == 0 else (None, "unreadable")
    if len(x) == 0:
        return None, "empty"
    x = x.T.astype(np.float64)  # raw sample values, as the orig convolves them
    if not np.all(np.isfinite(x)):
        return None, "unreadable"
    if x.shape[1] > PERIOD:  # exact for periodic 1-s sources
        n = -(-x.shape[1] // PERIOD)
        x = np.pad(x, ((0, 0), (0, n * PERIOD - x.shape[1]))).reshape(2, n, PERIOD).sum(1)
    return x, "ok"


def decay_length(x: np.ndarray, energy_db: float) -> int:
    """Samples needed so that the tail beyond holds <= -energy_db dB of the RIR's energy."""
    e = np.sum(x**2, axis=0)
    tail = np.cumsum(e[::-1])[::-1]  # energy from t to the end (Schroeder integral)
    if len(e) == 0 or tail[0] <= 0:
        return 0
    idx = np.flatnonzero(tail <= tail[0] * 10 ** (-energy_db / 10))
    return int(idx[0]) if idx.size else len(e)


def rir_path(rir_dir: Path, heading: int, receiver: int, source: int) -> Path:
    return rir_dir / str(heading_to_rir_angle(heading)) / f"{receiver}_{source}.wav"


@dataclass(frozen=True)
class _RowJob:
    rir_dir: str
    receivers: tuple[int, ...]
    sources: tuple[int, ...]
    sample_rate: int
    length: int
    dtype: str


def _read_rows(job: _RowJob) -> tuple[np.ndarray, np.ndarray, dict[str, list[str]]]:
    """RIRs of some receivers -> ([r,4,n,2,L], lost-energy fraction [r,4,n], bad files)."""
    n, L = len(job.sources), job.length
    out = np.zeros((len(job.receivers), NUM_HEADINGS, n, 2, L), job.dtype)
    lost = np.zeros((len(job.receivers), NUM_HEADINGS, n))
    bad: dict[str, list[str]] = {"empty": [], "unreadable": [], "missing": []}
    rir_dir = Path(job.rir_dir)
    for i, r in enumerate(job.receivers):
        for h in range(NUM_HEADINGS):
            for j, s in enumerate(job.sources):
                path = rir_path(rir_dir, h, r, s)
                x, status = read_rir(path, job.sample_rate)
                if x is None:
                    bad[status].append(str(path))
                    continue
                total = float(np.sum(x**2))
                kept = x[:, :L]
                if total > 0:
                    lost[i, h, j] = max(total - float(np.sum(kept**2)), 0.0) / total
                out[i, h, j, :, : kept.shape[1]] = kept
    return out, lost, bad


def pilot_length(
    rir_dir: Path, node_ids: Sequence[int], sample_rate: int, energy_db: float, pairs: int, seed=0
) -> int:
    """Energy-decay length (samples, <= 1 s) over a random sample of (pose, source) pairs."""
    rng = np.random.default_rng(seed)
    n = len(node_ids)
    total = NUM_HEADINGS * n * n
    picks = rng.choice(total, size=min(pairs, total), replace=False)
    need = 0
    for p in picks:
        h, r, s = np.unravel_index(p, (NUM_HEADINGS, n, n))
        x, _ = read_rir(rir_path(rir_dir, int(h), node_ids[r], node_ids[s]), sample_rate)
        if x is not None:
            need = max(need, decay_length(x, energy_db))
    return need


def read_rirs(
    rir_dir: Path,
    node_ids: Sequence[int],
    sample_rate: int,
    length: int,
    dtype: str,
    workers: int = 1,
    chunk: int = 8,
) -> tuple[np.ndarray, np.ndarray, dict[str, list[str]]]:
    """All RIRs of a scene -> rir [n,4,n,2,L], lost-energy fractions [n,4,n], bad files."""
    ids = tuple(int(k) for k in node_ids)
    jobs = [
        _RowJob(str(rir_dir), ids[i : i + chunk], ids, sample_rate, length, dtype)
        for i in range(0, len(ids), chunk)
    ]
    if workers > 1 and len(jobs) > 1:
        with spawn_pool(workers) as ex:
            parts = list(ex.map(_read_rows, jobs))
    else:
        parts = [_read_rows(j) for j in jobs]
    rir = np.concatenate([p[0] for p in parts])
    lost = np.concatenate([p[1] for p in parts])
    bad = {k: [f for p in parts for f in p[2][k]] for k in ("empty", "unreadable", "missing")}
    return rir, lost, bad


# --------------------------------------------------------------------------------------------
# One scene
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImportOptions:
    dataset: str = "mp3d"
    energy_db: float | None = 60.0  # None: no truncation (keep the folded 1 s)
    length: int | None = None  # fixed L in samples (overrides energy_db)
    pilot_pairs: int = 2000
    dtype: str = "float16"
    depth: bool = True
    views: bool = True
    max_missing_fraction: float = 0.01
    max_gb: float = 64.0

    def key(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def import_hash(files: SceneFiles, opts: ImportOptions) -> str:
    h = hashlib.sha256(f"soundspaces|{IMPORT_VERSION}|{json.dumps(opts.key())}".encode())
    for p in (files.points, files.graph, files.observations):
        if p is not None:
            st = p.stat()
            h.update(f"{p.resolve()}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def _db(fraction: float) -> float | None:
    return None if fraction <= 0 else round(10 * float(np.log10(fraction)), 2)


def _cached_report(scene_path: Path, rir_path: Path, key: str) -> dict | None:
    """The report of an import whose two files carry this input's key (None: import again)."""
    if not (scene_path.exists() and rir_path.exists()):
        return None
    try:
        if (read_bank_meta(scene_path).get("config_hash") == key
                and read_bank_meta(rir_path).get("config_hash") == key):  # fmt: skip
            return read_bank_meta(scene_path)["meta"]["report"]
    except ValueError:
        pass
    return None


def _rir_length(files: SceneFiles, node_ids: np.ndarray, spec, opts: ImportOptions):
    """(RIR length in samples, a multiple of 64 within one period, and how it was chosen)."""
    if opts.length is not None:
        length, how = int(opts.length), "fixed"
    elif opts.energy_db is None:
        length, how = PERIOD, "none (folded to 1 s)"
    else:
        need = pilot_length(
            files.rir_dir, node_ids, spec.sample_rate, opts.energy_db, opts.pilot_pairs
        )
        length, how = need, f"energy decay -{opts.energy_db:g} dB (pilot of {opts.pilot_pairs})"
    return int(min(max(-(-length // 64) * 64, 64), PERIOD)), how


def _import_report(scene: str, g, view_report: dict, length: int, how: str, spec,
                   opts: ImportOptions, rir: np.ndarray, lost: np.ndarray, bad: dict,
                   seconds: float) -> dict:  # fmt: skip
    """What an import reports: the graph's and views' facts, the RIRs' length, size and the
    energy their truncation lost, and the silent files."""
    pairs = lost.size
    thr = 10 ** (-(opts.energy_db or 60.0) / 10)
    return {
        "scene": scene,
        **g.report,
        **view_report,
        "rir_length": length,
        "rir_length_ms": round(1000 * length / spec.sample_rate, 2),
        "truncation": how,
        "rir_dtype": opts.dtype,
        "rir_bytes": int(rir.nbytes),
        "pairs": int(pairs),
        "pairs_over_threshold": int(np.sum(lost > thr)),
        "lost_energy_max_db": _db(float(lost.max(initial=0.0))),
        "lost_energy_mean_db": _db(float(lost.mean()) if pairs else 0.0),
        "empty_rirs": len(bad["empty"]),
        "unreadable_rirs": len(bad["unreadable"]),
        "missing_rirs": len(bad["missing"]),
        "bad_rir_examples": (bad["empty"] + bad["unreadable"] + bad["missing"])[:5],
        "seconds": round(seconds, 2),
    }


def import_scene(
    root: Path,
    scene: str,
    out: Path,
    opts: ImportOptions = ImportOptions(),
    workers: int = 1,
    observations: Path | None = None,
    rebuild: bool = False,
    log=print,
) -> dict:
    """Import one scene into OUT/<scene>/{scene,rir}.npz (cached by input + options); report."""
    if opts.dataset not in DATASETS:
        raise SoundSpacesError(f"--dataset: {opts.dataset!r} not supported (only {list(DATASETS)})")
    if opts.dtype not in ("float16", "float32"):
        raise SoundSpacesError(f"--dtype: expected float16 or float32, got {opts.dtype!r}")
    spec = DATASETS[opts.dataset]
    files = scene_files(root, scene, opts.dataset, observations, opts.views)
    key = import_hash(files, opts)
    dest = Path(out) / scene
    scene_path, rir_path_ = dest / "scene.npz", dest / "rir.npz"
    if not rebuild and (report := _cached_report(scene_path, rir_path_, key)) is not None:
        log(f"{scene}: cached ({dest})")
        return report
    t0 = time.perf_counter()
    g = build_graph(read_graph(files.graph), read_points(files.points, spec), str(files.graph))
    n = len(g.node_ids)
    if opts.views:
        rgb, depth, view_report = read_views(files.observations, g.node_ids, opts.depth)
    else:
        rgb, depth, view_report = np.zeros((n, NUM_HEADINGS, 1, 1, 3), np.uint8), None, {}
    length, how = _rir_length(files, g.node_ids, spec, opts)
    nbytes = n * NUM_HEADINGS * n * 2 * length * np.dtype(opts.dtype).itemsize
    if nbytes > opts.max_gb * 2**30:
        raise SoundSpacesError(
            f"{scene}: dense RIRs would take {nbytes / 2**30:.1f} GiB ({n} nodes, L = {length}); "
            f"above --max-gb {opts.max_gb:g}: lower --energy-db or --length, or raise --max-gb"
        )
    rir, lost, bad = read_rirs(
        files.rir_dir, g.node_ids, spec.sample_rate, length, opts.dtype, workers
    )
    n_missing = len(bad["missing"])
    if n_missing > opts.max_missing_fraction * lost.size:
        raise SoundSpacesError(
            f"{files.rir_dir}: {n_missing} of {lost.size} RIR files are missing (e.g. "
            f"{bad['missing'][:2]}): mismatched node sets between graph.pkl and the RIRs?"
        )
    report = _import_report(scene, g, view_report, length, how, spec, opts, rir, lost, bad,
                            time.perf_counter() - t0)  # fmt: skip
    meta = {
        "scene_names": [scene],
        "source": "soundspaces",
        "dataset": opts.dataset,
        "node_ids": [g.node_ids.tolist()],
        "origin": [g.origin.tolist()],
        "sample_rate": spec.sample_rate,
        "report": report,
    }
    arrays = scene_arrays(g, rgb, depth)
    save_scene_bank(scene_path, scene_bank_from_arrays(arrays), key, meta)
    save_dense_rir_bank(rir_path_, rir[None], np.ones((1, n), bool), key, meta)
    (dest / "import_report.json").write_text(json.dumps(report, indent=1))
    log(format_report(report))
    return report


def format_report(r: Mapping[str, Any]) -> str:
    bad = r["empty_rirs"] + r["unreadable_rirs"] + r["missing_rirs"]
    return (
        f"{r['scene']}: {r['nodes']} nodes (of {r['graph_nodes']} in graph.pkl; dropped "
        f"components {r['dropped_components']}), off-axis edge ends {r['off_axis_edge_ends']}; "
        f"RIRs {r['pairs']} x {r['rir_length_ms']} ms {r['rir_dtype']} = "
        f"{r['rir_bytes'] / 2**20:.1f} MiB, truncation {r['truncation']}: lost energy max "
        f"{r['lost_energy_max_db']} dB, mean {r['lost_energy_mean_db']} dB, "
        f"{r['pairs_over_threshold']} pairs over threshold; {bad} silent files "
        f"({r['empty_rirs']} empty, {r['unreadable_rirs']} unreadable, {r['missing_rirs']} "
        f"missing); {r['seconds']} s"
    )
