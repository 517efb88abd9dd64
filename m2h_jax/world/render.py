"""Egocentric RGB and depth views by ray casting the scene mesh with Embree (bake half).

Pinhole camera at (x, y, camera_height) facing heading h (0: +x, 1: +y, 2: -x, 3: -y), square
pixels, horizontal field of view `hfov_deg`. Depth is *planar* (distance along the optical
axis, as Habitat's depth sensor reports), in metres, `max_depth` where nothing is hit.

Shading is simple and deterministic: a per-material base colour, a per-object tint, a
procedural texture (planks, tiles, carpet speckle, baseboards), Lambert light from a fixed
sun-like direction plus ambient, and mild distance darkening, so walls, doorways, windows and
furniture are distinct visual cues.
"""

from __future__ import annotations

import numpy as np
import trimesh

from m2h_jax.config import RenderConfig
from m2h_jax.world.materials import MATERIAL_COLOUR, MATERIAL_ID
from m2h_jax.world.mesh import SceneMesh

HEADING_DIRS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.float64)
_LIGHT = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])


def camera_rays(cfg: RenderConfig, heading: int) -> np.ndarray:
    """Unnormalised ray directions [H*W, 3] whose component along the optical axis is 1."""
    f = np.array([*HEADING_DIRS[heading], 0.0])
    right = np.array([f[1], -f[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    tx = np.tan(np.deg2rad(cfg.hfov_deg) / 2)
    ty = tx * cfg.height / cfg.width
    u = (2 * (np.arange(cfg.width) + 0.5) / cfg.width - 1) * tx
    v = (1 - 2 * (np.arange(cfg.height) + 0.5) / cfg.height) * ty
    uu, vv = np.meshgrid(u, v, indexing="xy")  # row = image row (top first)
    d = f[None, None] + uu[..., None] * right + vv[..., None] * up
    return d.reshape(-1, 3)


def _hash01(*ints: np.ndarray) -> np.ndarray:
    """Deterministic per-cell pseudo-random numbers in [0, 1) from integer coordinates."""
    h = np.zeros(np.broadcast(*ints).shape, dtype=np.uint32)
    for k, a in zip((0x9E3779B1, 0x85EBCA77, 0xC2B2AE3D), ints):
        h ^= a.astype(np.int32).view(np.uint32) * np.uint32(k)
        h ^= h >> np.uint32(13)
        h *= np.uint32(0x5BD1E995)
        h ^= h >> np.uint32(15)
    return (h & np.uint32(0xFFFF)).astype(np.float32) / np.float32(65536.0)


def _cells(v: np.ndarray, size: float) -> np.ndarray:
    return np.floor(v / size).astype(np.int32)


def _texture(m: int, p: np.ndarray) -> np.ndarray:
    """Multiplicative texture factor [k] (or [k, 3]) for hits `p` [k, 3] on material `m`."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    if m == MATERIAL_ID["floor_wood"]:  # planks 18 cm wide, 1.2 m long, staggered
        plank = _cells(y, 0.18)
        return 0.8 + 0.3 * _hash01(plank, _cells(x + 0.37 * plank, 1.2))
    if m == MATERIAL_ID["floor_carpet"]:
        return 0.85 + 0.25 * _hash01(_cells(x, 0.025), _cells(y, 0.025))
    if m in (MATERIAL_ID["floor_tile"], MATERIAL_ID["ceiling_tile"]):
        size, w = (0.4, 0.04) if m == MATERIAL_ID["floor_tile"] else (0.6, 0.03)
        grout = (np.abs(x / size - np.round(x / size)) < w) | (
            np.abs(y / size - np.round(y / size)) < w
        )
        return np.where(grout, 0.65, 1.0)
    if m in (MATERIAL_ID["wall_gypsum"], MATERIAL_ID["wall_exterior"]):
        return np.where(z < 0.1, 0.45, 1.0) * (0.93 + 0.07 * np.clip(z / 2.7, 0, 1))  # baseboard
    if m == MATERIAL_ID["fabric"]:
        return 0.9 + 0.15 * _hash01(_cells(x + y, 0.04), _cells(z, 0.04))
    if m in (MATERIAL_ID["wood"], MATERIAL_ID["door_frame"]):
        return 0.85 + 0.15 * np.sin((z + 0.3 * np.sin(3 * (x + y))) * 60) ** 2
    if m == MATERIAL_ID["stone"]:
        return 0.8 + 0.4 * _hash01(_cells(x, 0.016), _cells(y, 0.016), _cells(z, 0.016))
    if m == MATERIAL_ID["glass"]:  # a bright sky gradient: the outside world is not modelled
        return (0.75 + 0.35 * np.clip(z / 2.5, 0, 1))[:, None] * np.array(
            [0.95, 1.0, 1.05], np.float32
        )
    return np.ones(len(p), np.float32)


def face_shading(sm: SceneMesh) -> tuple[np.ndarray, np.ndarray]:
    """Per-face colour [F, 3] (material colour x per-object tint) and Lambert factor [F]."""
    mat, obj = sm.face_material, sm.face_object
    colour = MATERIAL_COLOUR[mat].copy()
    tinted = np.isin(mat, [MATERIAL_ID["fabric"], MATERIAL_ID["wood"]])
    # Tint furniture per object so that pieces of one material are told apart.
    tint = 0.7 + 0.6 * np.stack([_hash01(obj, np.full_like(obj, k)) for k in (1, 2, 3)], 1)
    colour[tinted] = np.clip(colour[tinted] * tint[tinted], 0, 1)
    lam = 0.65 + 0.35 * np.abs(np.asarray(sm.mesh.face_normals) @ _LIGHT)  # two-sided
    return colour.astype(np.float32), lam.astype(np.float32)


def _embree_scene(sm: SceneMesh):
    """An Embree scene of the mesh (embreex, the engine behind trimesh's fast ray queries)."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(
        scene=scene,
        vertices=np.asarray(sm.mesh.vertices, np.float32),
        indices=np.asarray(sm.mesh.faces, np.int32),
    )
    return scene


def render_views(
    sm: SceneMesh, node_xy: np.ndarray, cfg: RenderConfig, chunk: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """RGB [n, 4, H, W, 3] uint8 and planar depth [n, 4, H, W] float32 for every node/heading."""
    n = len(node_xy)
    H, W = cfg.height, cfg.width
    P = H * W
    rgb = np.zeros((n, 4, H, W, 3), np.uint8)
    depth = np.zeros((n, 4, H, W), np.float32)
    scene = _embree_scene(sm)
    f_colour, f_lam = face_shading(sm)
    dirs = np.stack([camera_rays(cfg, h) for h in range(4)]).reshape(-1, 3).astype(np.float32)
    dir_len = np.linalg.norm(dirs, axis=1)
    for s in range(0, n, chunk):
        nodes = node_xy[s : s + chunk]
        c = len(nodes)
        origins = np.concatenate([nodes, np.full((c, 1), cfg.camera_height)], axis=1)
        o = np.repeat(origins.astype(np.float32), 4 * P, axis=0)
        d = np.tile(dirs, (c, 1))
        res = scene.run(o, d, output=1)
        tri = np.asarray(res["primID"]).astype(np.int64)
        hit = tri >= 0
        # Rays have unit component along the optical axis, so the hit distance *is* planar depth.
        t = np.asarray(res["tfar"], np.float32)
        dep = np.where(hit, np.minimum(t, cfg.max_depth), cfg.max_depth).astype(np.float32)
        col = np.zeros((len(o), 3), np.float32)
        idx = np.flatnonzero(hit)
        if len(idx):
            tri, th = tri[idx], t[idx]
            loc = o[idx] + th[:, None] * d[idx]
            mat = sm.face_material[tri]
            rng_m = th * np.tile(dir_len, c)[idx]
            shade = f_lam[tri] * (0.6 + 0.4 * np.exp(-rng_m / 30.0))
            base = f_colour[tri]
            for m in np.unique(mat):
                sel = np.flatnonzero(mat == m)
                tex = _texture(int(m), loc[sel])
                base[sel] *= tex if tex.ndim == 2 else tex[:, None]
            col[idx] = np.clip(base * shade[:, None], 0, 1)
        rgb[s : s + c] = (col * 255 + 0.5).astype(np.uint8).reshape(c, 4, H, W, 3)
        depth[s : s + c] = dep.reshape(c, 4, H, W)
    return rgb, depth


def has_embree() -> bool:
    return bool(trimesh.ray.has_embree)
