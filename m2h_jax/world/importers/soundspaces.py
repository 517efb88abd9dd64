"""Import real SoundSpaces 1.0 data (Matterport3D) into a scene bank + dense RIR bank (bake).

    python -m m2h_jax.bake soundspaces --root DIR [--scenes S1 S2 ...] [--out OUT]

reads the layout the original Move2Hear used (ROOT = SoundSpaces' `data/` folder):

    ROOT/metadata/mp3d/<scene>/points.txt       idx x y z (mesh frame, z up; tab-separated)
    ROOT/metadata/mp3d/<scene>/graph.pkl        networkx.Graph; node = idx, attr `point`
                                                (habitat frame (x, z - 1.5, -y)); 1 m grid
    ROOT/binaural_rirs/mp3d/<scene>/<angle>/<receiver>_<source>.wav   16 kHz float32 (T, 2)
    ROOT/scene_observations/mp3d/<scene>.pkl    {(node, rotation): {"rgb", "depth"}}

and writes, per scene, OUT/<scene>/scene.npz (a one-scene SceneBank) and OUT/<scene>/rir.npz
(a one-scene dense RIR bank); `load_soundspaces(OUT, scenes)` pads and stacks any subset into
a SceneBank + rir array [S, N, 4, N, 2, L] for `acoustics.dense.DenseRIRBank`.

Frames and headings (derived from SoundSpaces/Move2Hear's simulator, tested on a fixture whose
geometry is known):
* Our scene frame is the mesh frame: x east, y north, z up. Habitat (x, y up, z) maps to
  scene (x, -z); node_xy is shifted so the nodes' bounding box starts at 0.5 m.
* Habitat's agent faces -z (scene +y) at rotation 0, and rotation grows counter-clockwise seen
  from above (TurnLeft = +90). So our heading h (facing +x, +y, -x, -y) is rotation
  90 * ((h - 1) % 4): h = 0 -> 270, 1 -> 0, 2 -> 90, 3 -> 180; TurnLeft = h + 1 in both.
* The RIR folder angle is (-rotation) % 360 (the azimuth of the facing direction, clockwise
  from mesh +y): h = 0 -> 90, 1 -> 0, 2 -> 270, 3 -> 180.
* MoveForward (orig): the first graph neighbour whose direction, round(deg(atan2(dz, dx)))
  in the habitat x-z plane, equals the orientation (270 - rotation) % 360 = (-90 h) % 360.
  Off-axis edges never carry a move (counted in the report); geodesic = BFS hops x 1 m over
  all edges (orig: nx.shortest_path_length x GRID_SIZE). Only the largest connected
  component is kept (SoundSpaces keeps every component of >= 10 nodes; our geodesic table
  must be connected), the others are reported.

Acoustics (dense, the real RIRs): a periodic 1-s source only sees an RIR modulo 16000
samples, so each RIR is folded to <= 1 s (exact), then truncated to a common length L chosen
from the energy-decay curves of a pilot sample of pairs (the tail beyond L holds less than
`energy_db` dB of the energy; the exact per-pair loss is measured on the full pass and
reported), and stored as float16 by default. Empty or unreadable WAVs are silence (orig) and
counted. Memory is N * 4 * N * 2 * L * bytes per scene (the report prints it), e.g. N = 300,
L = 0.5 s, float16: 11.5 GB -- see benchmarks/soundspaces_load.py for measured figures.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from m2h_jax.banks import (
    NUM_HEADINGS,
    SceneBank,
    load_dense_rir_bank,
    load_scene_bank,
    read_bank_meta,
    save_dense_rir_bank,
    save_scene_bank,
    scene_bank_from_arrays,
)

IMPORT_VERSION = 1
PERIOD = 16000  # 1-s periodic sources (paper): RIRs are only ever seen modulo this
GRID_SIZE = 1.0  # metres per graph hop (orig GRID_SIZE)
NOMINAL_WALL_HEIGHT = 3.0  # not in SoundSpaces metadata; unused by the dense acoustics
FLOOR_CARPET = 3  # world.materials id (SoundSpaces mapped floor -> carpet)
MARGIN = 0.5  # metres between the node bounding box and the scene frame's origin


@dataclass(frozen=True)
class DatasetSpec:
    sample_rate: int
    height_offset: float  # habitat y = mesh z - height_offset


DATASETS = {"mp3d": DatasetSpec(sample_rate=16000, height_offset=1.5)}


class SoundSpacesError(ValueError):
    """Bad or missing SoundSpaces data; the message names the file or folder."""


# --------------------------------------------------------------------------------------------
# Conventions (see the module docstring)
# --------------------------------------------------------------------------------------------


def heading_to_rotation(h: int) -> int:
    """Our heading (0..3: +x, +y, -x, -y) -> Habitat agent rotation (degrees about +y)."""
    return 90 * ((h - 1) % NUM_HEADINGS)


def heading_to_rir_angle(h: int) -> int:
    """Our heading -> SoundSpaces RIR folder angle, (-rotation) % 360."""
    return (-heading_to_rotation(h)) % 360


def heading_to_orig_orientation(h: int) -> int:
    """Our heading -> orig `get_orientation()` = (270 - rotation) % 360 (habitat atan2(dz, dx))."""
    return (270 - heading_to_rotation(h)) % 360


def habitat_to_scene_xy(p: np.ndarray) -> np.ndarray:
    """Habitat (x, y up, z) -> scene/mesh (x east, y north): (x, -z)."""
    p = np.asarray(p, np.float64)
    return np.stack([p[..., 0], -p[..., 2]], axis=-1)


# --------------------------------------------------------------------------------------------
# Paths and readers
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneFiles:
    scene: str
    points: Path
    graph: Path
    rir_dir: Path
    observations: Path | None


def _need(path: Path, what: str) -> Path:
    if not path.exists():
        raise SoundSpacesError(f"{path}: missing ({what})")
    return path


def list_scenes(root: Path, dataset: str = "mp3d") -> list[str]:
    meta = _need(root / "metadata" / dataset, "the SoundSpaces metadata folder, one per scene")
    return sorted(p.name for p in meta.iterdir() if p.is_dir())


def scene_files(
    root: Path,
    scene: str,
    dataset: str = "mp3d",
    observations: Path | None = None,
    with_views: bool = True,
) -> SceneFiles:
    """Locate and check one scene's files (missing folders are errors)."""
    root = Path(root)
    _need(root, "the SoundSpaces data root")
    meta = _need(root / "metadata" / dataset / scene, f"metadata of scene {scene!r}")
    obs_dir = observations if observations is not None else root / "scene_observations" / dataset
    rir_dir = _need(root / "binaural_rirs" / dataset / scene, f"binaural RIRs of scene {scene!r}")
    for h in range(NUM_HEADINGS):
        _need(rir_dir / str(heading_to_rir_angle(h)), "an RIR angle folder (0, 90, 180, 270)")
    obs = Path(obs_dir) / f"{scene}.pkl"
    return SceneFiles(
        scene=scene,
        points=_need(meta / "points.txt", "node positions"),
        graph=_need(meta / "graph.pkl", "navigability graph"),
        rir_dir=rir_dir,
        observations=_need(obs, "cached observations; pass --no-views to import without")
        if with_views
        else None,
    )


def read_points(path: Path, spec: DatasetSpec) -> dict[int, np.ndarray]:
    """points.txt -> {idx: habitat (x, z - h, -y)} (SoundSpaces' load_points transform)."""
    try:
        data = np.loadtxt(path, ndmin=2)
    except ValueError as e:
        raise SoundSpacesError(f"{path}: not a table of 'idx x y z' rows ({e})") from None
    if data.shape[1] != 4 or len(data) == 0:
        raise SoundSpacesError(f"{path}: expected rows 'idx x y z', got shape {data.shape}")
    idx = data[:, 0].astype(np.int64)
    if len(np.unique(idx)) != len(idx):
        raise SoundSpacesError(f"{path}: duplicate point indices")
    hab = np.stack([data[:, 1], data[:, 3] - spec.height_offset, -data[:, 2]], axis=1)
    return dict(zip(idx.tolist(), hab))


class _Stub(dict):
    """Stand-in for any class of habitat / habitat_sim / magnum / quaternion in a pickle.

    A dict subclass so that pickled dict subclasses (habitat's Observations) keep their items;
    object state lands in attributes, list items in `_items`.
    """

    def __init__(self, *args, **kwargs):
        super().__init__()
        self._args = args

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:
            state = {**(state[0] or {}), **(state[1] or {})}
        if isinstance(state, Mapping):
            self.__dict__.update(state)
        else:
            self.__dict__["_state"] = state

    def append(self, x):
        self.__dict__.setdefault("_items", []).append(x)

    def extend(self, xs):
        self.__dict__.setdefault("_items", []).extend(xs)


_STUB_ROOTS = {"habitat", "habitat_sim", "habitat_baselines", "magnum", "quaternion"}


class _StubUnpickler(pickle.Unpickler):
    """Unpickle habitat objects without importing habitat (classes become `_Stub`s)."""

    _cache: dict[tuple[str, str], type] = {}

    def find_class(self, module: str, name: str) -> Any:
        if module.split(".")[0] in _STUB_ROOTS:
            key = (module, name)
            if key not in self._cache:
                self._cache[key] = type(name, (_Stub,), {"__module__": module})
            return self._cache[key]
        return super().find_class(module, name)


def load_pickle(path: Path) -> Any:
    try:
        with open(path, "rb") as f:
            return _StubUnpickler(f).load()
    except Exception as e:  # garbage bytes raise anything from KeyError to MemoryError
        raise SoundSpacesError(f"{path}: unreadable pickle ({e.__class__.__name__}: {e})") from None


def read_graph(path: Path):
    g = load_pickle(path)
    if not (hasattr(g, "nodes") and hasattr(g, "adj")):
        raise SoundSpacesError(f"{path}: expected a pickled networkx Graph, got {type(g)}")
    return g


# --------------------------------------------------------------------------------------------
# Graph
# --------------------------------------------------------------------------------------------


@dataclass
class SceneGraph:
    node_ids: np.ndarray  # [n] SoundSpaces point index of each of our nodes (ascending)
    habitat: np.ndarray  # [n, 3] habitat positions
    node_xy: np.ndarray  # [n, 2] scene frame, shifted by `origin`
    origin: np.ndarray  # [2] scene-frame position of (0, 0) in mesh coordinates
    next_node: np.ndarray  # [n, 4]
    geodesic: np.ndarray  # [n, n]
    report: dict = field(default_factory=dict)


def build_graph(graph, points: Mapping[int, np.ndarray], where: str) -> SceneGraph:
    """Keep the largest component; next_node by the orig MoveForward rule; BFS geodesics."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components, shortest_path

    ids_all = [int(k) for k in graph.nodes]
    missing = [k for k in ids_all if k not in points]
    if missing:
        raise SoundSpacesError(
            f"{where}: {len(missing)} graph nodes are not in points.txt ({len(points)} points), "
            f"e.g. {missing[:5]}: mismatched node sets"
        )
    pos = {}
    worst = 0.0
    for k in ids_all:
        p = graph.nodes[k].get("point")
        q = points[k]
        if p is not None:
            p = np.asarray(p, np.float64).reshape(-1)
            if p.shape != (3,):
                raise SoundSpacesError(f"{where}: node {k} has point {p!r}, expected (x, y, z)")
            worst = max(worst, float(np.abs(p - q).max()))
        pos[k] = q if p is None else p
    if worst > 1e-3:
        raise SoundSpacesError(
            f"{where}: graph node points differ from points.txt (habitat frame) by up to "
            f"{worst:.3f} m: wrong points.txt or dataset height offset"
        )
    index = {k: i for i, k in enumerate(ids_all)}
    rows, cols = [], []
    for a, b in graph.edges():
        rows += [index[int(a)], index[int(b)]]
        cols += [index[int(b)], index[int(a)]]
    m = len(ids_all)
    adj = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, m))
    n_comp, labels = connected_components(adj, directed=False)
    sizes = np.bincount(labels, minlength=n_comp)
    main = int(np.argmax(sizes))
    dropped = sorted((int(s) for c, s in enumerate(sizes) if c != main), reverse=True)
    keep = sorted(k for k in ids_all if labels[index[k]] == main)
    if len(keep) < 2:
        raise SoundSpacesError(f"{where}: the graph's largest component has {len(keep)} node")
    ours = {k: i for i, k in enumerate(keep)}
    n = len(keep)
    hab = np.stack([pos[k] for k in keep])
    want = {heading_to_orig_orientation(h): h for h in range(NUM_HEADINGS)}
    next_node = np.tile(np.arange(n, dtype=np.int32)[:, None], (1, NUM_HEADINGS))
    off_axis, bad_length = 0, 0
    for i, k in enumerate(keep):
        done = set()
        for nb in graph.adj[k]:  # adjacency order, first match wins (orig)
            d = pos[int(nb)] - pos[k]
            direction = int(np.around(np.rad2deg(np.arctan2(d[2], d[0])))) % 360
            if abs(np.hypot(d[0], d[2]) - GRID_SIZE) > 0.05:
                bad_length += 1
            h = want.get(direction)
            if h is None:
                off_axis += 1
            elif h not in done:
                next_node[i, h] = ours[int(nb)]
                done.add(h)
    e_r, e_c = [], []
    for a, b in graph.edges():
        if int(a) in ours and int(b) in ours:
            e_r += [ours[int(a)], ours[int(b)]]
            e_c += [ours[int(b)], ours[int(a)]]
    sub = csr_matrix((np.ones(len(e_r)), (e_r, e_c)), shape=(n, n))
    geodesic = (shortest_path(sub, directed=False, unweighted=True) * GRID_SIZE).astype(np.float32)
    xy = habitat_to_scene_xy(hab)
    origin = xy.min(axis=0) - MARGIN
    return SceneGraph(
        node_ids=np.asarray(keep, np.int64),
        habitat=hab,
        node_xy=(xy - origin).astype(np.float32),
        origin=origin,
        next_node=next_node,
        geodesic=geodesic,
        report={
            "graph_nodes": m,
            "points": len(points),
            "nodes": n,
            "dropped_components": dropped,
            "off_axis_edge_ends": off_axis,
            "edges_not_1m": bad_length // 2,
        },
    )


# --------------------------------------------------------------------------------------------
# Views
# --------------------------------------------------------------------------------------------


def _field(obs: Any, key: str) -> Any:
    if isinstance(obs, Mapping) and key in obs:
        return obs[key]
    return getattr(obs, "__dict__", {}).get(key)


def read_views(
    path: Path, node_ids: Sequence[int], with_depth: bool = True
) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """Cached observations -> rgb [n,4,H,W,3] uint8, depth [n,4,H,W] float32 (or None)."""
    cache = load_pickle(path)
    if not isinstance(cache, Mapping):
        raise SoundSpacesError(
            f"{path}: expected a dict keyed by (node, rotation), got {type(cache)}"
        )
    table = {}
    for key, v in cache.items():
        try:
            node, rot = key
            table[(int(node), int(round(float(rot))) % 360)] = v
        except (TypeError, ValueError):
            raise SoundSpacesError(f"{path}: key {key!r} is not a (node, rotation) pair") from None
    wanted = [(int(k), heading_to_rotation(h)) for k in node_ids for h in range(NUM_HEADINGS)]
    absent = [w for w in wanted if w not in table]
    if absent:
        raise SoundSpacesError(
            f"{path}: {len(absent)} of {len(wanted)} (node, rotation) views are missing, e.g. "
            f"{absent[:4]} (the pickle holds {len(table)} views): mismatched node sets"
        )
    rgbs, depths = [], []
    for w in wanted:
        rgb = _field(table[w], "rgb")
        if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[-1] not in (3, 4):
            raise SoundSpacesError(f"{path}: view {w} has no HxWx3/4 'rgb' array")
        if rgb.dtype != np.uint8:
            raise SoundSpacesError(f"{path}: view {w} 'rgb' has dtype {rgb.dtype}, expected uint8")
        rgbs.append(rgb[..., :3])
        d = _field(table[w], "depth") if with_depth else None
        depths.append(None if d is None else np.asarray(d, np.float32).reshape(rgb.shape[:2]))
    shapes = {r.shape for r in rgbs}
    if len(shapes) != 1:
        raise SoundSpacesError(f"{path}: views have different sizes {sorted(shapes)}")
    n = len(node_ids)
    hw = rgbs[0].shape[:2]
    rgb = np.stack(rgbs).reshape(n, NUM_HEADINGS, *hw, 3)
    depth = None
    if with_depth and all(d is not None for d in depths):
        depth = np.stack(depths).reshape(n, NUM_HEADINGS, *hw)
        if not np.all(np.isfinite(depth)) or np.any(depth < 0):
            raise SoundSpacesError(f"{path}: depth holds negative or non-finite values")
    report = {"views": len(wanted), "image": list(hw), "depth": depth is not None}
    return rgb, depth, report


# --------------------------------------------------------------------------------------------
# RIRs
# --------------------------------------------------------------------------------------------


def read_rir(path: Path, sample_rate: int) -> tuple[np.ndarray | None, str]:
    """One WAV -> ([2, T] float64 folded to <= 1 s, 'ok') or (None, 'empty'|'unreadable'|
    'missing'). Silence, as the orig, for the last three; a wrong rate is an error."""
    from scipy.io import wavfile

    try:
        rate, x = wavfile.read(path)
    except FileNotFoundError:
        return None, "missing"
    except (ValueError, EOFError, OSError):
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
        import multiprocessing as mp

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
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


def scene_arrays(g: SceneGraph, rgb: np.ndarray, depth: np.ndarray | None) -> dict:
    """One-scene SceneBank arrays: one room covering the nodes, no walls/boxes/doors."""
    n = len(g.node_ids)
    fp = g.node_xy.max(axis=0) + MARGIN
    a = {
        "num_nodes": np.array([n], np.int32),
        "node_mask": np.ones((1, n), bool),
        "node_xy": g.node_xy[None],
        "node_room": np.zeros((1, n), np.int32),
        "next_node": g.next_node[None].astype(np.int32),
        "geodesic": g.geodesic[None],
        "rgb": rgb[None],
        "footprint": fp[None].astype(np.float32),
        "wall_height": np.array([NOMINAL_WALL_HEIGHT], np.float32),
        # One masked-out entry each: no walls/furniture/doors are known (size-0 axes would
        # break banks._checksum's memoryview cast).
        "walls": np.zeros((1, 1, 7), np.float32),
        "wall_material": np.zeros((1, 1), np.int32),
        "wall_mask": np.zeros((1, 1), bool),
        "boxes": np.zeros((1, 1, 6), np.float32),
        "box_material": np.zeros((1, 1), np.int32),
        "box_kind": np.zeros((1, 1), np.int32),
        "box_mask": np.zeros((1, 1), bool),
        "rooms": np.array([[[0.0, 0.0, fp[0], fp[1]]]], np.float32),
        "room_mask": np.ones((1, 1), bool),
        "room_material": np.full((1, 1), FLOOR_CARPET, np.int32),
        "doors": np.zeros((1, 1, 5), np.float32),
        "door_mask": np.zeros((1, 1), bool),
    }
    if depth is not None:
        a["depth"] = depth[None].astype(np.float32)
    return a


def _db(fraction: float) -> float | None:
    return None if fraction <= 0 else round(10 * float(np.log10(fraction)), 2)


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
    if not rebuild and scene_path.exists() and rir_path_.exists():
        try:
            if (
                read_bank_meta(scene_path).get("config_hash") == key
                and read_bank_meta(rir_path_).get("config_hash") == key
            ):
                report = read_bank_meta(scene_path)["meta"]["report"]
                log(f"{scene}: cached ({dest})")
                return report
        except ValueError:
            pass
    t0 = time.perf_counter()
    g = build_graph(read_graph(files.graph), read_points(files.points, spec), str(files.graph))
    n = len(g.node_ids)
    if opts.views:
        rgb, depth, view_report = read_views(files.observations, g.node_ids, opts.depth)
    else:
        rgb, depth, view_report = np.zeros((n, NUM_HEADINGS, 1, 1, 3), np.uint8), None, {}
    if opts.length is not None:
        length, how = int(opts.length), "fixed"
    elif opts.energy_db is None:
        length, how = PERIOD, "none (folded to 1 s)"
    else:
        need = pilot_length(
            files.rir_dir, g.node_ids, spec.sample_rate, opts.energy_db, opts.pilot_pairs
        )
        length, how = need, f"energy decay -{opts.energy_db:g} dB (pilot of {opts.pilot_pairs})"
    length = int(min(max(-(-length // 64) * 64, 64), PERIOD))
    nbytes = n * NUM_HEADINGS * n * 2 * length * np.dtype(opts.dtype).itemsize
    if nbytes > opts.max_gb * 2**30:
        raise SoundSpacesError(
            f"{scene}: dense RIRs would take {nbytes / 2**30:.1f} GiB ({n} nodes, L = {length}); "
            f"above --max-gb {opts.max_gb:g}: lower --energy-db or --length, or raise --max-gb"
        )
    rir, lost, bad = read_rirs(
        files.rir_dir, g.node_ids, spec.sample_rate, length, opts.dtype, workers
    )
    pairs = lost.size
    n_missing = len(bad["missing"])
    if n_missing > opts.max_missing_fraction * pairs:
        raise SoundSpacesError(
            f"{files.rir_dir}: {n_missing} of {pairs} RIR files are missing (e.g. "
            f"{bad['missing'][:2]}): mismatched node sets between graph.pkl and the RIRs?"
        )
    thr = 10 ** (-(opts.energy_db or 60.0) / 10)
    report = {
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
        "missing_rirs": n_missing,
        "bad_rir_examples": (bad["empty"] + bad["unreadable"] + bad["missing"])[:5],
        "seconds": round(time.perf_counter() - t0, 2),
    }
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


# --------------------------------------------------------------------------------------------
# Loading a bank of several imported scenes
# --------------------------------------------------------------------------------------------


@dataclass
class SoundSpacesBank:
    scenes: SceneBank
    rir: np.ndarray  # [S, N, 4, N, 2, L]: wrap in acoustics.dense.DenseRIRBank(rir=...)
    names: list[str]
    records: list[dict]


def imported_scenes(out: Path) -> list[str]:
    out = Path(out)
    if not out.is_dir():
        raise SoundSpacesError(f"{out}: no imported SoundSpaces scenes here")
    return sorted(p.name for p in out.iterdir() if (p / "scene.npz").exists())


def load_soundspaces(
    out: str | Path,
    scenes: Iterable[str] | None = None,
    num_nodes: int | None = None,
    length: int | None = None,
) -> SoundSpacesBank:
    """Load imported scenes, padded to a common node count N and RIR length L.

    Fix `num_nodes`/`length` to keep array shapes (hence compiled code) identical when
    swapping scene subsets in and out of memory.
    """
    out = Path(out)
    names = list(scenes) if scenes is not None else imported_scenes(out)
    if not names:
        raise SoundSpacesError(f"{out}: no imported SoundSpaces scenes here")
    banks, records, rir_meta = [], [], []
    for name in names:
        bank, rec = load_scene_bank(_need(out / name / "scene.npz", f"imported scene {name!r}"))
        banks.append(bank)
        records.append(rec)
        rir_meta.append(read_bank_meta(_need(out / name / "rir.npz", f"RIRs of {name!r}")))
    n_max = max(int(b.num_nodes[0]) for b in banks)
    l_max = max(int(m["meta"]["report"]["rir_length"]) for m in rir_meta)
    n_pad = num_nodes or n_max
    l_pad = length or l_max
    if n_pad < n_max or l_pad < l_max:
        raise SoundSpacesError(f"num_nodes/length {n_pad}/{l_pad} < needed {n_max}/{l_max}")
    dtypes = {m["meta"]["rir_dtype"] for m in rir_meta}
    if len(dtypes) != 1:
        raise SoundSpacesError(f"{out}: scenes stored with different RIR dtypes {dtypes}")
    rir = np.zeros((len(names), n_pad, NUM_HEADINGS, n_pad, 2, l_pad), dtypes.pop())
    for i, name in enumerate(names):
        a, _ = load_dense_rir_bank(out / name / "rir.npz", records[i]["config_hash"])
        r = a["rir"][0]
        if r.shape[0] != int(banks[i].num_nodes[0]):
            raise SoundSpacesError(
                f"{out / name}: rir.npz has {r.shape[0]} nodes, scene.npz "
                f"{int(banks[i].num_nodes[0])}: mismatched node counts (re-import it)"
            )
        n, L = r.shape[0], r.shape[-1]
        rir[i, :n, :, :n, :, :L] = r
        del a, r
    return SoundSpacesBank(
        scenes=stack_scene_banks(banks, n_pad), rir=rir, names=names, records=records
    )


def stack_scene_banks(banks: Sequence[SceneBank], n_pad: int) -> SceneBank:
    """Stack one-scene SceneBanks (no walls/boxes/doors, one room) padded to n_pad nodes."""
    per = []
    for b in banks:
        a = {k: np.asarray(v)[0] for k, v in b.arrays().items()}
        n = int(a["num_nodes"])
        p = n_pad - n
        a["node_mask"] = np.arange(n_pad) < n
        a["node_xy"] = np.pad(a["node_xy"], ((0, p), (0, 0)))
        a["node_room"] = np.pad(a["node_room"], (0, p), constant_values=-1)
        a["next_node"] = np.concatenate(
            [a["next_node"], np.repeat(np.arange(n, n_pad)[:, None], NUM_HEADINGS, 1)]
        ).astype(np.int32)
        geo = -np.ones((n_pad, n_pad), np.float32)
        geo[:n, :n] = a["geodesic"]
        a["geodesic"] = geo
        a["rgb"] = np.pad(a["rgb"], ((0, p),) + ((0, 0),) * 4)
        if "depth" in a:
            a["depth"] = np.pad(a["depth"], ((0, p),) + ((0, 0),) * 3)
        per.append(a)
    shapes = {a["rgb"].shape[2:] for a in per}
    if len(shapes) != 1:
        raise SoundSpacesError(f"scenes have different view sizes {sorted(shapes)}")
    keys = set.intersection(*(set(a) for a in per))  # depth only if every scene has it
    out = {k: np.stack([a[k] for a in per]) for k in keys}
    out.setdefault("depth", None)
    return SceneBank(**{k: out.get(k) for k in SceneBank.__dataclass_fields__})


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_soundspaces_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "soundspaces",
        help="import SoundSpaces 1.0 data (mp3d RIRs, graphs, cached views) into scene banks",
    )
    p.add_argument(
        "--root",
        type=Path,
        required=True,
        help="SoundSpaces data folder holding metadata/, binaural_rirs/, scene_observations/",
    )
    p.add_argument("--scenes", nargs="*", default=None, help="scene names (default: all)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: $M2H_DATA/soundspaces/<dataset>)",
    )
    p.add_argument("--dataset", default="mp3d", choices=sorted(DATASETS))
    p.add_argument(
        "--observations",
        type=Path,
        default=None,
        help="folder of <scene>.pkl (default: ROOT/scene_observations/<dataset>)",
    )
    p.add_argument("--no-views", action="store_true", help="import without cached views")
    p.add_argument("--no-depth", action="store_true", help="do not store depth")
    p.add_argument(
        "--energy-db",
        type=float,
        default=60.0,
        help="truncate RIRs where the remaining energy is below -DB dB (default 60)",
    )
    p.add_argument(
        "--length",
        type=int,
        default=None,
        help="fixed RIR length in samples (overrides --energy-db)",
    )
    p.add_argument("--no-truncation", action="store_true", help="keep 1 s (folded) RIRs")
    p.add_argument("--dtype", default="float16", choices=("float16", "float32"))
    p.add_argument("--max-gb", type=float, default=64.0, help="refuse scenes above this size")
    p.add_argument("--workers", type=int, default=1, help="processes reading WAVs")
    p.add_argument("--rebuild", action="store_true", help="ignore cached imports")
    p.set_defaults(func=run_soundspaces)
    return p


def run_soundspaces(args: argparse.Namespace) -> int:
    from m2h_jax.banks import BankError
    from m2h_jax.paths import data_dir

    opts = ImportOptions(
        dataset=args.dataset,
        energy_db=None if args.no_truncation else args.energy_db,
        length=args.length,
        dtype=args.dtype,
        depth=not args.no_depth,
        views=not args.no_views,
        max_gb=args.max_gb,
    )
    out = args.out or data_dir() / "soundspaces" / args.dataset
    try:
        scenes = args.scenes or list_scenes(args.root, args.dataset)
        if not scenes:
            raise SoundSpacesError(f"{args.root / 'metadata' / args.dataset}: no scenes")
        t0 = time.perf_counter()
        reports = [
            import_scene(args.root, s, out, opts, args.workers, args.observations, args.rebuild)
            for s in scenes
        ]
    except (SoundSpacesError, BankError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    total = sum(r["rir_bytes"] for r in reports)
    print(
        f"imported {len(reports)} scenes into {out} in {time.perf_counter() - t0:.1f} s; "
        f"dense RIRs {total / 2**30:.2f} GiB in all. Load with "
        "m2h_jax.world.importers.soundspaces.load_soundspaces(OUT, scenes)"
    )
    return 0
