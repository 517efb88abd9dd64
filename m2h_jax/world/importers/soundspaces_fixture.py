"""A small synthetic dataset written in the exact SoundSpaces 1.0 (mp3d) on-disk layout.

Used by the importer's tests and benchmark; it encodes a known geometry so that every
convention the importer relies on is checked against files, not against our own code:

    ROOT/metadata/mp3d/<scene>/points.txt            idx x y z (mesh frame, z up), tab-separated
    ROOT/metadata/mp3d/<scene>/graph.pkl             networkx.Graph, node = idx, attr `point`
                                                     (habitat frame: (x, z - 1.5, -y))
    ROOT/binaural_rirs/mp3d/<scene>/<angle>/<r>_<s>.wav   float32 (T, 2), 16 kHz, col 0 = left
    ROOT/scene_observations/mp3d/<scene>.pkl         {(node, rotation): {"rgb", "depth"}}

Geometry: a `gx` x `gy` grid of 1 m cells (mesh frame) minus one pillar cell, a dead-end node
west of the grid's first cell (its only neighbour is due east, +x), and a 2-node island that
the importer must drop. points.txt also lists a few points that are not in the graph, and
indices are shuffled so graph node ids are not 0..n-1.

Views follow Habitat's convention: at rotation r (degrees about +y, counter-clockwise seen
from above) the agent faces habitat (-sin r, 0, -cos r), i.e. mesh (-sin r, cos r). Each view's
upper half is painted with the colour of the compass direction it faces (COMPASS_RGB, mesh
frame), its lower half with the node id. RIR folder angles follow SoundSpaces' comment: the
azimuth of the facing direction, clockwise from mesh +y (+y is 0, +x is 90). Each RIR's direct
sound is louder and earlier at the ear on the source's side (ILD/ITD), plus a decaying tail.
"""

from __future__ import annotations

import contextlib
import pickle
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.io import wavfile

from m2h_jax.constants import SAMPLE_RATE

HEIGHT_OFFSET = 1.5  # mp3d: habitat y = mesh z - 1.5
ROTATIONS = (0, 90, 180, 270)
# Facing direction in the mesh frame -> colour painted on the view's upper half.
COMPASS_RGB = {
    (1, 0): (255, 0, 0),
    (0, 1): (0, 255, 0),
    (-1, 0): (0, 0, 255),
    (0, -1): (255, 255, 0),
}


@dataclass
class Fixture:
    root: Path
    scene: str
    grid_ids: dict[tuple[int, int], int]  # (i, j) grid cell -> SoundSpaces point index
    dead_end: int  # index of the node whose only neighbour is due east
    island: tuple[int, ...]
    empty_rir: Path  # a zero-length WAV (silence)
    bad_rir: Path  # garbage bytes (unreadable -> silence)
    main_nodes: tuple[int, ...] = field(default=())  # SoundSpaces ids of the kept component


def habitat_facing_mesh(rotation: int) -> tuple[int, int]:
    r = np.deg2rad(rotation)
    return int(round(-np.sin(r))), int(round(np.cos(r)))


def mesh_azimuth(v: np.ndarray) -> float:
    """Clockwise angle (deg) of a mesh-frame xy vector from +y (SoundSpaces' RIR azimuth)."""
    return float(np.rad2deg(np.arctan2(v[0], v[1])) % 360)


@contextlib.contextmanager
def _fake_habitat_module():
    """Register a stand-in `habitat.core.simulator.Observations` so pickles name it."""
    names = ("habitat", "habitat.core", "habitat.core.simulator")
    if any(n in sys.modules for n in names):
        raise RuntimeError("a real habitat is imported; the fixture fakes its module names")
    mods = {n: types.ModuleType(n) for n in names}

    class Observations(dict):  # habitat.core.simulator.Observations is a dict subclass
        pass

    Observations.__module__ = "habitat.core.simulator"
    Observations.__qualname__ = "Observations"
    mods["habitat.core.simulator"].Observations = Observations
    sys.modules.update(mods)
    try:
        yield Observations
    finally:
        for n in names:
            sys.modules.pop(n, None)


def _rir(rng, listener, facing_az, source, length, tail_level=0.05, rt60=0.5) -> np.ndarray:
    d_vec = source - listener
    d = max(float(np.hypot(*d_vec)), 0.3)
    theta = np.deg2rad(mesh_azimuth(d_vec) - facing_az) if d_vec.any() else 0.0
    side = np.sin(theta)  # > 0: source to the listener's right
    out = np.zeros((length, 2), np.float32)
    delay = 8 + d / 343.0 * SAMPLE_RATE
    gain = 1.0 / d
    for ear, sign in ((0, -1.0), (1, 1.0)):  # ear 0 = left
        t = min(int(round(delay - 6 * sign * side)), length - 1)
        out[t, ear] += gain * (1 + 0.5 * sign * side)
    t = np.arange(length)
    env = tail_level * gain * np.exp(-6.9 * t / (rt60 * SAMPLE_RATE)) * (t > delay)
    out += (env[:, None] * rng.standard_normal((length, 2))).astype(np.float32)
    return out


def _write_graph(meta: Path, ids: dict, nodes: list, mesh: np.ndarray) -> None:
    """points.txt (mesh frame) and graph.pkl (habitat points, 4-neighbour edges)."""
    import networkx as nx

    with open(meta / "points.txt", "w") as f:
        for k, (x, y, z) in enumerate(mesh):
            f.write(f"{k}\t{x:.6f}\t{y:.6f}\t{z:.6f}\n")

    def habitat(k: int) -> tuple[float, float, float]:
        x, y, z = mesh[k]
        return (float(x), float(z - HEIGHT_OFFSET), float(-y))

    g = nx.Graph()
    for c in nodes:
        g.add_node(ids[c], point=habitat(ids[c]))
    node_set = set(nodes)
    for i, j in nodes:
        for di, dj in ((1, 0), (0, 1)):
            if (i + di, j + dj) in node_set:
                g.add_edge(ids[(i, j)], ids[(i + di, j + dj)])
    with open(meta / "graph.pkl", "wb") as f:
        pickle.dump(g, f)


def _write_views(root: Path, scene: str, ids: dict, nodes: list, image_size: int, rgba: bool,
                 observation_style: str) -> None:  # fmt: skip
    """Views for every graph node (as SoundSpaces caches them), RGBA or RGB: the top half the
    facing's compass colour, the bottom half the node id; depth the id + rotation / 1000."""
    h = image_size
    obs: dict = {}
    for c in nodes:
        k = ids[c]
        for rot in ROTATIONS:
            img = np.zeros((h, h, 4 if rgba else 3), np.uint8)
            img[: h // 2, :, :3] = COMPASS_RGB[habitat_facing_mesh(rot)]
            img[h // 2 :, :, :3] = k
            if rgba:
                img[..., 3] = 255
            depth = np.full((h, h, 1), k + rot / 1000.0, np.float32)
            obs[(k, rot)] = {"rgb": img, "depth": depth}
    obs_dir = root / "scene_observations" / "mp3d"
    obs_dir.mkdir(parents=True, exist_ok=True)
    if observation_style == "habitat":
        with _fake_habitat_module() as cls:
            wrapped = {key: cls(v) for key, v in obs.items()}
            with open(obs_dir / f"{scene}.pkl", "wb") as f:
                pickle.dump(wrapped, f)
    else:
        with open(obs_dir / f"{scene}.pkl", "wb") as f:
            pickle.dump(obs, f)


def _write_rirs(rir_root: Path, rng: np.random.Generator, mesh: np.ndarray, main: list,
                rir_samples: int, long_rir_samples: int) -> tuple[Path, Path]:  # fmt: skip
    """receiver_source.wav per folder angle for the main component, as SoundSpaces stores them
    (float32 WAVs; a few long ones), plus one empty and one unreadable file: (empty, bad)."""
    for rot in ROTATIONS:
        angle = (-rot) % 360  # folder = (-rotation) % 360
        facing = np.array(habitat_facing_mesh(rot), float)
        assert abs(mesh_azimuth(facing) - angle) < 1e-6  # SoundSpaces' azimuth convention
        folder = rir_root / str(angle)
        folder.mkdir(parents=True, exist_ok=True)
        for r in main:
            for s in main:
                length = long_rir_samples if (r + 2 * s + rot // 90) % 11 == 0 else rir_samples
                x = _rir(rng, mesh[r, :2], angle, mesh[s, :2], length)
                wavfile.write(folder / f"{r}_{s}.wav", SAMPLE_RATE, x)
    r0, s0, s1 = main[0], main[1], main[2]
    empty = rir_root / "90" / f"{r0}_{s0}.wav"
    wavfile.write(empty, SAMPLE_RATE, np.zeros((0, 2), np.float32))
    bad = rir_root / "180" / f"{r0}_{s1}.wav"
    bad.write_bytes(b"this is not a RIFF file")
    return empty, bad


def write_fixture(
    root: str | Path,
    scene: str = "fixture_a",
    *,
    grid: tuple[int, int] = (6, 3),
    origin: tuple[float, float, float] = (3.2, -7.6, 0.1),
    observation_style: str = "dict",
    rgba: bool = True,
    image_size: int = 32,
    rir_samples: int = 2400,
    long_rir_samples: int = 17000,
    seed: int = 0,
) -> Fixture:
    """Write one scene in the SoundSpaces layout; return what the tests need to know."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    gx, gy = grid
    pillar = (2, 1)
    cells = [(i, j) for j in range(gy) for i in range(gx) if (i, j) != pillar]
    cells.append((-1, 0))  # dead end, west of cell (0, 0)
    island = [(gx + 4, gy + 3), (gx + 5, gy + 3)]
    extra = [(gx + 1, 0), (0, gy + 2), (gx + 2, gy + 2)]
    all_cells = cells + island + extra
    order = rng.permutation(len(all_cells))
    ids = {c: int(k) for c, k in zip(all_cells, order)}
    ox, oy, oz = origin
    mesh = np.zeros((len(all_cells), 3))
    for c, k in ids.items():
        mesh[k] = (ox + c[0], oy + c[1], oz)
    meta = root / "metadata" / "mp3d" / scene
    meta.mkdir(parents=True, exist_ok=True)
    _write_graph(meta, ids, cells + island, mesh)
    _write_views(root, scene, ids, cells + island, image_size, rgba, observation_style)
    main = [ids[c] for c in cells]
    empty, bad = _write_rirs(root / "binaural_rirs" / "mp3d" / scene, rng, mesh, main,
                             rir_samples, long_rir_samples)  # fmt: skip
    return Fixture(
        root=root,
        scene=scene,
        grid_ids={c: ids[c] for c in cells},
        dead_end=ids[(-1, 0)],
        island=tuple(ids[c] for c in island),
        empty_rir=empty,
        bad_rir=bad,
        main_nodes=tuple(main),
    )
