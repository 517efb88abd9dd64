"""Import real SoundSpaces 1.0 data (Matterport3D) scenes: graphs, views, loader (bake).

    python -m m2h_jax.bake soundspaces --root DIR [--scenes S1 S2 ...] [--out OUT]

The command (`acoustics.soundspaces_cli`) reads the SoundSpaces layout
(`soundspaces_layout`) and writes, per scene, OUT/<scene>/scene.npz (a one-scene SceneBank)
and OUT/<scene>/rir.npz (a one-scene dense RIR bank, `acoustics.soundspaces`);
`load_soundspaces(OUT, scenes)` pads and stacks any subset into a SceneBank + rir array
[S, N, 4, N, 2, L] for `banks.DenseRIRBank`. This module holds the scene side: the
navigability graph, the cached views, the one-scene SceneBank arrays, and the loader of
several imported scenes.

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
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, shortest_path

from m2h_jax.banks import (
    NUM_HEADINGS,
    SceneBank,
    load_dense_rir_bank,
    load_scene_bank,
    read_bank_meta,
)
from m2h_jax.world.importers.soundspaces_layout import (
    SoundSpacesError,
    _need,
    habitat_to_scene_xy,
    heading_to_orig_orientation,
    heading_to_rotation,
    load_pickle,
)

GRID_SIZE = 1.0  # metres per graph hop (orig GRID_SIZE)
NOMINAL_WALL_HEIGHT = 3.0  # not in SoundSpaces metadata; unused by the dense acoustics
FLOOR_CARPET = 3  # world.materials id (SoundSpaces mapped floor -> carpet)
MARGIN = 0.5  # metres between the node bounding box and the scene frame's origin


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


def _positions(graph, points: Mapping[int, np.ndarray], where: str) -> dict[int, np.ndarray]:
    """Every graph node's habitat position: its own "point" where it has one (checked against
    points.txt to 1 mm), else points.txt's."""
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
    return pos


def _largest_component(graph, where: str) -> tuple[list[int], list[int]]:
    """(the node ids of the largest connected component, sorted; the other components'
    sizes, largest first)."""
    ids_all = [int(k) for k in graph.nodes]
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
    return keep, dropped


def _moves(graph, keep: list[int], pos: dict) -> tuple[np.ndarray, int, int]:
    """next_node [n, 4] by the orig MoveForward rule (the first neighbour in adjacency order
    in each heading's direction), the off-axis edge ends and the edge ends not 1 m long."""
    ours = {k: i for i, k in enumerate(keep)}
    want = {heading_to_orig_orientation(h): h for h in range(NUM_HEADINGS)}
    next_node = np.tile(np.arange(len(keep), dtype=np.int32)[:, None], (1, NUM_HEADINGS))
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
    return next_node, off_axis, bad_length


def build_graph(graph, points: Mapping[int, np.ndarray], where: str) -> SceneGraph:
    """Keep the largest component; next_node by the orig MoveForward rule; BFS geodesics."""
    pos = _positions(graph, points, where)
    keep, dropped = _largest_component(graph, where)
    ours = {k: i for i, k in enumerate(keep)}
    n = len(keep)
    hab = np.stack([pos[k] for k in keep])
    next_node, off_axis, bad_length = _moves(graph, keep, pos)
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
            "graph_nodes": len(graph.nodes),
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
# One-scene SceneBank arrays
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Loading a bank of several imported scenes
# --------------------------------------------------------------------------------------------


@dataclass
class SoundSpacesBank:
    scenes: SceneBank
    rir: np.ndarray  # [S, N, 4, N, 2, L]: wrap in banks.DenseRIRBank(rir=...)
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
