"""Triangle mesh of a floorplan with trimesh (bake half).

Every wall piece and furniture box becomes a closed box, every room a floor quad, and the
footprint a ceiling quad. Faces keep their material id and an object id so that the renderer
(and anyone inspecting an exported `.glb`/`.ply`) can tell surfaces apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from m2h_jax.world.floorplan import Floorplan
from m2h_jax.world.materials import MATERIAL_COLOUR, MATERIAL_ID

# Unit-cube corners and 12 outward-facing triangles (counter-clockwise seen from outside).
_CUBE_V = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    dtype=np.float64,
)
_CUBE_F = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],  # bottom (-z)
        [4, 5, 6],
        [4, 6, 7],  # top (+z)
        [0, 1, 5],
        [0, 5, 4],  # -y
        [2, 3, 7],
        [2, 7, 6],  # +y
        [1, 2, 6],
        [1, 6, 5],  # +x
        [3, 0, 4],
        [3, 4, 7],  # -x
    ],
    dtype=np.int64,
)


@dataclass(frozen=True)
class SceneMesh:
    mesh: trimesh.Trimesh
    face_material: np.ndarray  # [F] int32
    face_object: np.ndarray  # [F] int32 (walls, boxes, floors, ceiling numbered in that order)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return lo + _CUBE_V * (hi - lo), _CUBE_F.copy()


def _quad(x0, y0, x1, y1, z, up: bool) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]] if up else [[0, 2, 1], [0, 3, 2]], dtype=np.int64)
    return v, f


def build_mesh(fp: Floorplan) -> SceneMesh:
    parts: list[tuple[np.ndarray, np.ndarray, int]] = []
    for w in fp.walls:
        x0, y0, x1, y1 = w.rect()
        parts.append((*_box((x0, y0, w.z0), (x1, y1, w.z1)), w.material))
    for b in fp.boxes:
        parts.append((*_box((b.xmin, b.ymin, b.zmin), (b.xmax, b.ymax, b.zmax)), b.material))
    for r in fp.rooms:
        parts.append((*_quad(r.xmin, r.ymin, r.xmax, r.ymax, 0.0, up=True), r.floor_material))
    parts.append(
        (*_quad(0, 0, fp.width, fp.depth, fp.wall_height, up=False), MATERIAL_ID["ceiling_tile"])
    )
    verts, faces, mats, objs = [], [], [], []
    offset = 0
    for k, (v, f, m) in enumerate(parts):
        verts.append(v)
        faces.append(f + offset)
        mats.append(np.full(len(f), m, np.int32))
        objs.append(np.full(len(f), k, np.int32))
        offset += len(v)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    face_material = np.concatenate(mats)
    colours = (MATERIAL_COLOUR[face_material] * 255).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(
        mesh, face_colors=np.concatenate([colours, np.full((len(colours), 1), 255, np.uint8)], 1)
    )
    return SceneMesh(mesh, face_material, np.concatenate(objs))


def export_mesh(sm: SceneMesh, path: str | Path) -> Path:
    """Write the mesh as .glb, .gltf, .ply or .obj (by suffix), with per-face colours."""
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in ("glb", "gltf", "ply", "obj"):
        raise ValueError(f"{path}: mesh export needs a .glb, .gltf, .ply or .obj suffix")
    path.parent.mkdir(parents=True, exist_ok=True)
    sm.mesh.export(path)
    return path
