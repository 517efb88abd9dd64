"""Floorplans of multi-room apartments (bake half): the plan's dataclasses (wall pieces,
boxes, rooms, doors) and their dense-array form in the scene bank. The procedural generator
lives in m2h_jax.world.layout.

Coordinates: metres, x east, y north, z up, footprint [0, W] x [0, H]. Walls lie on integer
lines and the 1 m navigation grid on half-integers, so every room of w x h metres holds
w x h grid points and every doorway is crossed by one grid edge.

Geometry is 2.5D: every wall *piece* is a vertical axis-aligned slab
(centre line x0,y0 -> x1,y1, heights z0..z1, thickness, material). A doorway is a gap in the
full-height pieces with a lintel piece above it; a window is a glass piece between a sill
piece and a lintel piece. The acoustics layer reads exactly these pieces.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from m2h_jax.world.materials import MATERIAL_ID


@dataclass(frozen=True)
class WallPiece:
    """A vertical slab: centre line (x0,y0)-(x1,y1), axis-aligned, heights z0..z1."""

    x0: float
    y0: float
    x1: float
    y1: float
    z0: float
    z1: float
    thickness: float
    material: int

    def rect(self) -> tuple[float, float, float, float]:
        """2D footprint xmin, ymin, xmax, ymax: the slab is thick across its line only."""
        h = self.thickness / 2
        hx, hy = (h, 0.0) if self.x0 == self.x1 else (0.0, h)
        return (
            min(self.x0, self.x1) - hx,
            min(self.y0, self.y1) - hy,
            max(self.x0, self.x1) + hx,
            max(self.y0, self.y1) + hy,
        )


@dataclass(frozen=True)
class Box:
    """An axis-aligned furniture box or column."""

    xmin: float
    ymin: float
    zmin: float
    xmax: float
    ymax: float
    zmax: float
    material: int
    kind: int


@dataclass(frozen=True)
class Room:
    xmin: int
    ymin: int
    xmax: int
    ymax: int
    kind: str = "living"
    floor_material: int = MATERIAL_ID["floor_wood"]

    @property
    def area(self) -> int:
        return (self.xmax - self.xmin) * (self.ymax - self.ymin)


@dataclass(frozen=True)
class Door:
    """A doorway: the opening (x0,y0)-(x1,y1) along its wall line, open from 0 to `height`."""

    x0: float
    y0: float
    x1: float
    y1: float
    height: float


@dataclass(frozen=True)
class Floorplan:
    width: float
    depth: float
    wall_height: float
    rooms: tuple[Room, ...]
    walls: tuple[WallPiece, ...]
    doors: tuple[Door, ...]
    boxes: tuple[Box, ...] = field(default_factory=tuple)

    def replace(self, **kw) -> Floorplan:
        return dataclasses.replace(self, **kw)


# --------------------------------------------------------------------------------------------
# Dense arrays <-> Floorplan (the scene bank stores the arrays)
# --------------------------------------------------------------------------------------------


def floorplan_arrays(fp: Floorplan) -> dict[str, np.ndarray]:
    """The floorplan as unpadded arrays (field names as in SceneBank)."""
    walls = np.array(
        [[w.x0, w.y0, w.x1, w.y1, w.z0, w.z1, w.thickness] for w in fp.walls], np.float32
    ).reshape(-1, 7)
    boxes = np.array(
        [[b.xmin, b.ymin, b.zmin, b.xmax, b.ymax, b.zmax] for b in fp.boxes], np.float32
    ).reshape(-1, 6)
    rooms = np.array([[r.xmin, r.ymin, r.xmax, r.ymax] for r in fp.rooms], np.float32).reshape(
        -1, 4
    )
    doors = np.array([[d.x0, d.y0, d.x1, d.y1, d.height] for d in fp.doors], np.float32).reshape(
        -1, 5
    )
    return {
        "footprint": np.array([fp.width, fp.depth], np.float32),
        "wall_height": np.float32(fp.wall_height),
        "walls": walls,
        "wall_material": np.array([w.material for w in fp.walls], np.int32),
        "wall_mask": np.ones(len(fp.walls), bool),
        "boxes": boxes,
        "box_material": np.array([b.material for b in fp.boxes], np.int32),
        "box_kind": np.array([b.kind for b in fp.boxes], np.int32),
        "box_mask": np.ones(len(fp.boxes), bool),
        "rooms": rooms,
        "room_mask": np.ones(len(fp.rooms), bool),
        "room_material": np.array([r.floor_material for r in fp.rooms], np.int32),
        "doors": doors,
        "door_mask": np.ones(len(fp.doors), bool),
    }


def floorplan_from_arrays(
    a: dict[str, np.ndarray], room_kinds: list[str] | None = None
) -> Floorplan:
    """Rebuild a Floorplan from one scene's (possibly padded) bank arrays."""
    walls = tuple(
        WallPiece(*map(float, w), material=int(m))
        for w, m, k in zip(a["walls"], a["wall_material"], a["wall_mask"])
        if k
    )
    boxes = tuple(
        Box(*map(float, b), material=int(m), kind=int(kd))
        for b, m, kd, k in zip(a["boxes"], a["box_material"], a["box_kind"], a["box_mask"])
        if k
    )
    rooms = tuple(
        Room(
            *(int(round(v)) for v in r),
            kind=(room_kinds[i] if room_kinds else "living"),
            floor_material=int(m),
        )
        for i, (r, m, k) in enumerate(zip(a["rooms"], a["room_material"], a["room_mask"]))
        if k
    )
    doors = tuple(Door(*map(float, d)) for d, k in zip(a["doors"], a["door_mask"]) if k)
    fw, fd = (float(v) for v in a["footprint"])
    return Floorplan(fw, fd, float(a["wall_height"]), rooms, walls, doors, boxes)
