"""SoundSpaces 1.0 data (Matterport3D) on disk: layout, conventions, readers (bake).

The layout the original Move2Hear used (ROOT = SoundSpaces' `data/` folder):

    ROOT/metadata/mp3d/<scene>/points.txt       idx x y z (mesh frame, z up; tab-separated)
    ROOT/metadata/mp3d/<scene>/graph.pkl        networkx.Graph; node = idx, attr `point`
                                                (habitat frame (x, z - 1.5, -y)); 1 m grid
    ROOT/binaural_rirs/mp3d/<scene>/<angle>/<receiver>_<source>.wav   16 kHz float32 (T, 2)
    ROOT/scene_observations/mp3d/<scene>.pkl    {(node, rotation): {"rgb", "depth"}}

Here: the dataset specs, `SoundSpacesError`, the heading / frame conventions (see
`world.importers.soundspaces` for how they were derived), locating a scene's files, points.txt,
and unpickling habitat objects without habitat. The graph, views and the loader are in
`world.importers.soundspaces`; the RIR WAVs are read by `acoustics.soundspaces`.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from m2h_jax.constants import NUM_HEADINGS, SAMPLE_RATE
from m2h_jax.errors import M2HError


@dataclass(frozen=True)
class DatasetSpec:
    sample_rate: int
    height_offset: float  # habitat y = mesh z - height_offset


DATASETS = {"mp3d": DatasetSpec(sample_rate=SAMPLE_RATE, height_offset=1.5)}


class SoundSpacesError(M2HError, ValueError):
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
