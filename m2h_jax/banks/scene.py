"""SceneBank: the baked world (DESIGN §2) -- schema, validation, save / load, sub-banks."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from flax import struct

from m2h_jax.banks.io import (
    FieldSpec,
    check_specs,
    load_bank,
    read_bank_meta,
    require,
    save_bank,
)
from m2h_jax.constants import NUM_HEADINGS  # re-exported by m2h_jax.banks

# Symbols: S scenes, N max nodes, Hh image height, Ww image width, E max wall pieces,
# B max boxes, R max rooms, D max doorways.
SCENE_SPECS: dict[str, FieldSpec] = {
    "num_nodes": FieldSpec("int32", ("S",)),
    "node_mask": FieldSpec("bool", ("S", "N")),
    "node_xy": FieldSpec("float32", ("S", "N", 2)),
    "node_room": FieldSpec("int32", ("S", "N")),
    "next_node": FieldSpec("int32", ("S", "N", NUM_HEADINGS)),
    "geodesic": FieldSpec("float32", ("S", "N", "N")),
    "rgb": FieldSpec("uint8", ("S", "N", NUM_HEADINGS, "Hh", "Ww", 3)),
    "footprint": FieldSpec("float32", ("S", 2)),
    "wall_height": FieldSpec("float32", ("S",)),
    "walls": FieldSpec("float32", ("S", "E", 7)),
    "wall_material": FieldSpec("int32", ("S", "E")),
    "wall_mask": FieldSpec("bool", ("S", "E")),
    "boxes": FieldSpec("float32", ("S", "B", 6)),
    "box_material": FieldSpec("int32", ("S", "B")),
    "box_kind": FieldSpec("int32", ("S", "B")),
    "box_mask": FieldSpec("bool", ("S", "B")),
    "rooms": FieldSpec("float32", ("S", "R", 4)),
    "room_mask": FieldSpec("bool", ("S", "R")),
    "room_material": FieldSpec("int32", ("S", "R")),
    "doors": FieldSpec("float32", ("S", "D", 5)),
    "door_mask": FieldSpec("bool", ("S", "D")),
}
SCENE_DEPTH_SPEC = FieldSpec("float32", ("S", "N", NUM_HEADINGS, "Hh", "Ww"))


@struct.dataclass
class SceneBank:
    """Dense arrays for S scenes padded to N nodes (DESIGN §2).

    Headings h = 0..3 face +x, +y, -x, -y (counter-clockwise; TurnLeft is h+1 mod 4).
    Padded nodes have `node_mask` False, `next_node` pointing to themselves and geodesic -1.

    Fields:
      num_nodes [S]            valid nodes per scene (valid nodes are 0..num_nodes-1)
      node_mask [S,N]          True for valid nodes
      node_xy [S,N,2]          node position (m) in the scene frame (x east, y north)
      node_room [S,N]          index of the room holding the node (-1 padded)
      next_node [S,N,4]        MoveForward target per heading (self when blocked)
      geodesic [S,N,N]         all-pairs geodesic distance (m); -1 for padded pairs
      rgb [S,N,4,Hh,Ww,3]      egocentric RGB per (node, heading), uint8
      depth [S,N,4,Hh,Ww]      planar depth (m), float32 (optional; None when not stored)
      footprint [S,2]          apartment size (m)
      wall_height [S]          floor-to-ceiling height (m)
      walls [S,E,7]            vertical wall pieces: x0,y0,x1,y1 (centre line), z0,z1, thickness
      wall_material [S,E]      material id per wall piece (world.materials)
      boxes [S,B,6]            axis-aligned furniture/column boxes: xmin,ymin,zmin,xmax,ymax,zmax
      box_material, box_kind   material id and furniture kind per box
      rooms [S,R,4]            room rectangles xmin,ymin,xmax,ymax
      room_material [S,R]      floor material id per room
      doors [S,D,5]            doorways: x0,y0,x1,y1 (opening along the wall), height
    """

    num_nodes: Any
    node_mask: Any
    node_xy: Any
    node_room: Any
    next_node: Any
    geodesic: Any
    rgb: Any
    depth: Any
    footprint: Any
    wall_height: Any
    walls: Any
    wall_material: Any
    wall_mask: Any
    boxes: Any
    box_material: Any
    box_kind: Any
    box_mask: Any
    rooms: Any
    room_mask: Any
    room_material: Any
    doors: Any
    door_mask: Any

    @property
    def num_scenes(self) -> int:
        return int(self.num_nodes.shape[0])

    @property
    def max_nodes(self) -> int:
        return int(self.node_mask.shape[1])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}
        if self.depth is None:
            del out["depth"]
        return out


def validate_scene_arrays(
    a: Mapping[str, np.ndarray], where: str, geodesic: str = "metric"
) -> None:
    """Shapes, dtypes, finiteness, index ranges, positions inside the footprint and graph
    consistency of SceneBank arrays. `geodesic`: "metric" (generated worlds: path lengths in
    m, at least the straight line) or "hops" (imported SoundSpaces scenes: hop counts)."""
    specs = dict(SCENE_SPECS)
    if "depth" in a:
        specs["depth"] = SCENE_DEPTH_SPEC
    dims = check_specs(a, specs, where)
    n_max = dims["N"]
    num = a["num_nodes"]
    require(
        bool(np.all((num >= 2) & (num <= n_max))), where, "num_nodes", f"must be in [2, {n_max}]"
    )
    idx = np.arange(n_max)[None, :]
    require(
        bool(np.array_equal(a["node_mask"], idx < num[:, None])),
        where,
        "node_mask",
        "must be True exactly for nodes 0..num_nodes-1",
    )
    nxt = a["next_node"]
    require(
        bool(np.all((nxt >= 0) & (nxt < n_max))),
        where,
        "next_node",
        f"indices must be in [0, {n_max})",
    )
    mask = a["node_mask"]
    tgt_valid = np.take_along_axis(mask, nxt.reshape(len(num), -1), axis=1).reshape(nxt.shape)
    require(
        bool(np.all(tgt_valid[mask])),
        where,
        "next_node",
        "points from a valid node to a padded node",
    )
    self_idx = np.broadcast_to(idx[..., None], nxt.shape)
    require(
        bool(np.all(nxt[~mask] == self_idx[~mask])),
        where,
        "next_node",
        "padded nodes must point to themselves",
    )
    geo = a["geodesic"]
    pair = mask[:, :, None] & mask[:, None, :]
    require(bool(np.all(geo[pair] >= 0)), where, "geodesic", "valid pairs must be >= 0 (connected)")
    require(bool(np.all(geo[~pair] == -1)), where, "geodesic", "padded pairs must be -1")
    require(bool(np.all(a["rgb"][~mask] == 0)), where, "rgb", "padded nodes must be black")
    if "depth" in a:
        require(bool(np.all(a["depth"] >= 0)), where, "depth", "must be >= 0")
    room = a["node_room"]
    r_max = a["rooms"].shape[1]
    require(
        bool(np.all((room[mask] >= 0) & (room[mask] < r_max)) and np.all(room[~mask] == -1)),
        where,
        "node_room",
        f"must be in [0, {r_max}) for valid nodes and -1 for padded ones",
    )
    for name in ("wall_material", "box_material", "box_kind", "room_material"):
        require(bool(np.all(a[name] >= 0)), where, name, "ids must be >= 0")
    check_geometry(a, where)
    for s in range(len(num)):
        check_geodesics(a, s, where, geodesic)


# Slack for float32 positions and distances (m).
_TOL_M = 1e-3
GRID_SPACING_M = 1.0  # the navigability grid of generated worlds (world.grid_spacing)


def check_geometry(a: Mapping[str, np.ndarray], where: str) -> None:
    """Footprints and wall heights of a plausible building, nodes inside their footprint."""
    fp, h = a["footprint"], a["wall_height"]
    require(bool(np.all((fp > 0) & (fp < 1e4))), where, "footprint", "must be in (0, 1e4) m")
    require(bool(np.all((h > 0) & (h < 100))), where, "wall_height", "must be in (0, 100) m")
    xy, mask = a["node_xy"], a["node_mask"]
    inside = (xy >= -_TOL_M) & (xy <= fp[:, None, :] + _TOL_M)
    bad = np.argwhere(mask & ~np.all(inside, axis=-1))
    require(len(bad) == 0, where, "node_xy",
            f"must lie inside the scene's footprint (scene {bad[:1, 0].tolist()} node "
            f"{bad[:1, 1].tolist()})")  # fmt: skip


def check_geodesics(a: Mapping[str, np.ndarray], s: int, where: str, mode: str) -> None:
    """Scene `s`'s graph and geodesics: edges no longer than the grid spacing (1 m, or one
    hop); geodesics symmetric, zero on the diagonal, at most (nodes - 1) x the spacing;
    "metric" ones at least the straight-line distance, "hops" ones whole multiples of one
    hop."""
    n = int(a["num_nodes"][s])
    geo = a["geodesic"][s, :n, :n].astype(np.float64)
    at = f"(scene {s})"
    require(bool(np.all(np.diag(geo) == 0)), where, "geodesic", f"must be 0 on the diagonal {at}")
    tol = _TOL_M + 1e-5 * geo
    require(bool(np.all(np.abs(geo - geo.T) <= tol)), where, "geodesic", f"must be symmetric {at}")
    xy = a["node_xy"][s, :n].astype(np.float64)
    edge = np.linalg.norm(xy[a["next_node"][s, :n]] - xy[:, None], axis=-1)  # 0: blocked
    if mode == "hops":
        spacing = geo[geo > 0].min(initial=1.0)  # one hop
        steps = geo / spacing
        require(bool(np.all(np.abs(steps - np.round(steps)) <= 1e-3)), where, "geodesic",
                f"must count whole hops of {spacing:g} m {at}")  # fmt: skip
    else:
        spacing = GRID_SPACING_M
        line = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
        require(bool(np.all(geo >= line - tol)), where, "geodesic",
                f"is shorter than the straight line between node positions {at}")  # fmt: skip
    # A 4-neighbour grid's edges join adjacent nodes: a longer one is a wrong next_node.
    far = np.argwhere(edge > spacing * (1 + 1e-3) + _TOL_M)
    require(len(far) == 0, where, "next_node",
            f"joins nodes more than the grid spacing ({spacing:g} m) apart (scene {s}: node "
            f"{far[:1, 0].tolist()} heading {far[:1, 1].tolist()}, "
            f"{edge.max():.3g} m)")  # fmt: skip
    bound = (n - 1) * spacing
    require(bool(np.all(geo <= bound + tol)), where, "geodesic",
            f"exceeds (nodes - 1) x the grid spacing = {bound:.3g} m {at}")  # fmt: skip


def scene_bank_from_arrays(a: Mapping[str, np.ndarray]) -> SceneBank:
    kw = {f.name: a.get(f.name) for f in dataclasses.fields(SceneBank)}
    return SceneBank(**kw)


def save_scene_bank(
    path: str | Path, bank: SceneBank, config_hash: str, meta: Mapping[str, Any] | None = None
) -> Path:
    arrays = bank.arrays()
    validate_scene_arrays(arrays, str(path), geodesic_mode(meta or {}))
    return save_bank(path, "scene_bank", arrays, config_hash, meta)


def geodesic_mode(meta: Mapping[str, Any]) -> str:
    """How a scene bank's geodesics are measured: "hops" for imported SoundSpaces scenes
    (BFS hop counts), "metric" for generated worlds (path lengths along the graph)."""
    source = meta.get("source") if isinstance(meta, Mapping) else None
    return "hops" if source == "soundspaces" else "metric"


def load_scene_bank(
    path: str | Path, expected_hash: str | None = None, with_depth: bool = True
) -> tuple[SceneBank, dict]:
    """Load a SceneBank file; returns (bank, record) where record['meta'] has scene names.

    `with_depth=False` skips reading the depth images (the agent sees RGB only).
    """
    skip = () if with_depth else ("depth",)
    mode = geodesic_mode(read_bank_meta(path).get("meta", {}))
    arrays, record = load_bank(
        path,
        "scene_bank",
        SCENE_SPECS,
        expected_hash,
        skip=skip,
        validate=lambda a, where: validate_scene_arrays(a, where, mode),
    )
    return scene_bank_from_arrays(arrays), record


def select_scenes(bank: Any, idx: Any, specs: Mapping[str, FieldSpec]) -> Any:
    """The sub-bank of scenes `idx` (a list of indices): fields whose spec starts with the
    scene axis "S" are indexed, scene-independent tables (e.g. HRTFs) are kept whole."""
    idx = np.asarray(idx)
    out = {}
    for f in dataclasses.fields(bank):
        v = getattr(bank, f.name)
        spec = specs.get(f.name) or (SCENE_DEPTH_SPEC if f.name == "depth" else None)
        out[f.name] = (
            v[idx] if v is not None and spec is not None and spec.shape[:1] == ("S",) else v
        )
    return type(bank)(**out)
