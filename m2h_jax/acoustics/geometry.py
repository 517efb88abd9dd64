"""2.5D acoustic geometry of a floorplan and vectorized occlusion tests (bake half).

The world's walls are vertical, axis-aligned slabs (pieces with a height range) and its
furniture axis-aligned boxes; floor (z = 0) and ceiling (z = H) are planes. A sound path is a
polyline whose plan view is a chain of 2D legs and whose height varies linearly with the
*unfolded* path length; floor/ceiling bounces fold that height back into [0, H]
(triangle wave), so one 2D leg can be tested against walls and boxes at the right heights
without splitting it at floor/ceiling bounces.

Occlusion kernels run in JAX (fused on CPU, ~10x faster than NumPy temporaries) on padded,
fixed-size chunks so each shape compiles once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from m2h_jax.world.floorplan import Floorplan

EPS = 1e-6
CHUNK = 16384  # legs per occlusion-kernel call (fixed: one compile per obstacle count)


@dataclass(frozen=True)
class Geometry:
    """Arrays describing one scene for the acoustics bake.

    walls: axis 0 = piece on the line x = c (running along y), 1 = on y = c; extent
    [lo, hi] along the line, heights [z0, z1], thickness t, material id.
    planes: the distinct wall lines (axis, c) with their pieces (reflectors).
    """

    height: float
    w_axis: np.ndarray  # [E] int
    w_c: np.ndarray  # [E]
    w_lo: np.ndarray
    w_hi: np.ndarray
    w_z0: np.ndarray
    w_z1: np.ndarray
    w_t: np.ndarray
    w_mat: np.ndarray  # [E] int
    b_rect: np.ndarray  # [Bx, 4] xmin, ymin, xmax, ymax
    b_z: np.ndarray  # [Bx, 2]
    b_mat: np.ndarray  # [Bx] int
    p_axis: np.ndarray  # [L] int
    p_c: np.ndarray  # [L]
    p_t: np.ndarray  # [L] face offset = thickness / 2 of its pieces
    p_pieces: np.ndarray  # [L, K] wall-piece indices on the line, -1 padded
    rooms: np.ndarray  # [R, 4]
    room_floor_mat: np.ndarray  # [R] int
    doors: np.ndarray  # [D, 5] x0, y0, x1, y1, height

    @property
    def num_walls(self) -> int:
        return len(self.w_c)

    def room_planes(self, r: int) -> list[int]:
        """Planes (wall lines) bounding room r: its four sides."""
        x0, y0, x1, y1 = self.rooms[r]
        out = []
        for axis, c in ((0, x0), (0, x1), (1, y0), (1, y1)):
            hit = np.flatnonzero((self.p_axis == axis) & (np.abs(self.p_c - c) < 1e-6))
            out.extend(int(h) for h in hit)
        return out


def build_geometry(fp: Floorplan) -> Geometry:
    walls = fp.walls
    axis = np.array([0 if w.x0 == w.x1 else 1 for w in walls], np.int64)
    c = np.array([w.x0 if a == 0 else w.y0 for w, a in zip(walls, axis)], np.float64)
    lo = np.array(
        [min(w.y0, w.y1) if a == 0 else min(w.x0, w.x1) for w, a in zip(walls, axis)], np.float64
    )
    hi = np.array(
        [max(w.y0, w.y1) if a == 0 else max(w.x0, w.x1) for w, a in zip(walls, axis)], np.float64
    )
    keys = sorted({(int(a), round(float(cc), 6)) for a, cc in zip(axis, c)})
    pieces = [
        [i for i in range(len(walls)) if axis[i] == a and abs(c[i] - cc) < 1e-6] for a, cc in keys
    ]
    k_max = max(len(p) for p in pieces) if pieces else 1
    p_pieces = -np.ones((len(keys), k_max), np.int64)
    for i, p in enumerate(pieces):
        p_pieces[i, : len(p)] = p
    boxes = fp.boxes
    return Geometry(
        height=float(fp.wall_height),
        w_axis=axis,
        w_c=c,
        w_lo=lo,
        w_hi=hi,
        w_z0=np.array([w.z0 for w in walls], np.float64),
        w_z1=np.array([w.z1 for w in walls], np.float64),
        w_t=np.array([w.thickness for w in walls], np.float64),
        w_mat=np.array([w.material for w in walls], np.int64),
        b_rect=np.array([[b.xmin, b.ymin, b.xmax, b.ymax] for b in boxes], np.float64).reshape(
            -1, 4
        ),
        b_z=np.array([[b.zmin, b.zmax] for b in boxes], np.float64).reshape(-1, 2),
        b_mat=np.array([b.material for b in boxes], np.int64),
        p_axis=np.array([k[0] for k in keys], np.int64),
        p_c=np.array([k[1] for k in keys], np.float64),
        p_t=np.array([max(walls[i].thickness for i in p) / 2 for p in pieces], np.float64),
        p_pieces=p_pieces,
        rooms=np.array([[r.xmin, r.ymin, r.xmax, r.ymax] for r in fp.rooms], np.float64),
        room_floor_mat=np.array([r.floor_material for r in fp.rooms], np.int64),
        doors=np.array([[d.x0, d.y0, d.x1, d.y1, d.height] for d in fp.doors], np.float64).reshape(
            -1, 5
        ),
    )


def room_at(geom: Geometry, xy: np.ndarray) -> np.ndarray:
    """Index of the room containing each point (nearest room centre when on a boundary)."""
    r = geom.rooms
    inside = (
        (xy[..., None, 0] >= r[:, 0])
        & (xy[..., None, 0] <= r[:, 2])
        & (xy[..., None, 1] >= r[:, 1])
        & (xy[..., None, 1] <= r[:, 3])
    )
    centre = (r[:, :2] + r[:, 2:]) / 2
    d = np.sum((xy[..., None, :] - centre) ** 2, axis=-1)
    return np.argmin(np.where(inside, d, d + 1e6), axis=-1)


def fold_height(z: jnp.ndarray, h: float) -> jnp.ndarray:
    """Unfolded height -> real height in [0, h] (mirror images across floor and ceiling)."""
    m = jnp.mod(z, 2 * h)
    return jnp.where(m > h, 2 * h - m, m)


# --------------------------------------------------------------------------------------------
# Occlusion kernels (JAX)
# --------------------------------------------------------------------------------------------


def _wall_hits(a, b, za, zb, walls, h):
    """[V, E] True where leg a->b crosses a wall piece's centre plane inside the piece."""
    axis, c, lo, hi, z0, z1 = (walls[:, i] for i in range(6))
    is_x = axis[None, :] < 0.5
    pa = jnp.where(is_x, a[:, None, 0], a[:, None, 1])
    pb = jnp.where(is_x, b[:, None, 0], b[:, None, 1])
    qa = jnp.where(is_x, a[:, None, 1], a[:, None, 0])
    qb = jnp.where(is_x, b[:, None, 1], b[:, None, 0])
    den = pb - pa
    safe = jnp.where(jnp.abs(den) > 1e-9, den, 1.0)
    u = (c[None, :] - pa) / safe
    q = qa + u * (qb - qa)
    z = fold_height(za[:, None] + u * (zb - za)[:, None], h)
    return (
        (jnp.abs(den) > 1e-9)
        & (u > EPS)
        & (u < 1 - EPS)
        & (q > lo[None, :])
        & (q < hi[None, :])
        & (z > z0[None, :])
        & (z < z1[None, :])
    )


def _box_hits(a, b, za, zb, boxes, h):
    """[V, Bx] True where leg a->b passes through a box at a height inside it."""
    d = b - a
    t_lo, t_hi = jnp.zeros(a.shape[0])[:, None], jnp.ones(a.shape[0])[:, None]
    for k in range(2):
        dk = d[:, None, k]
        safe = jnp.where(jnp.abs(dk) > 1e-12, dk, 1.0)
        t1 = (boxes[None, :, k] - a[:, None, k]) / safe
        t2 = (boxes[None, :, k + 2] - a[:, None, k]) / safe
        inside = (a[:, None, k] > boxes[None, :, k]) & (a[:, None, k] < boxes[None, :, k + 2])
        par = jnp.abs(dk) <= 1e-12
        t_lo = jnp.maximum(
            t_lo, jnp.where(par, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t1, t2))
        )
        t_hi = jnp.minimum(
            t_hi, jnp.where(par, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t1, t2))
        )
    hit2d = t_lo < t_hi - EPS
    zu0 = za[:, None] + t_lo * (zb - za)[:, None]
    zu1 = za[:, None] + t_hi * (zb - za)[:, None]
    zl, zh = jnp.minimum(zu0, zu1), jnp.maximum(zu0, zu1)
    f0, f1 = fold_height(zu0, h), fold_height(zu1, h)
    has_floor = jnp.floor(zh / (2 * h)) >= jnp.ceil(zl / (2 * h))
    has_ceil = jnp.floor((zh - h) / (2 * h)) >= jnp.ceil((zl - h) / (2 * h))
    fmin = jnp.where(has_floor, 0.0, jnp.minimum(f0, f1))
    fmax = jnp.where(has_ceil, h, jnp.maximum(f0, f1))
    return hit2d & (fmin < boxes[None, :, 5]) & (fmax > boxes[None, :, 4])


@partial(jax.jit, static_argnums=(6,))
def _occlusion_kernel(a, b, za, zb, walls, boxes, h, wall_logt, box_logt):
    wh = _wall_hits(a, b, za, zb, walls, h)
    bh = _box_hits(a, b, za, zb, boxes, h)
    log_t = wh.astype(jnp.float32) @ wall_logt + bh.astype(jnp.float32) @ box_logt
    return jnp.any(wh, axis=1), log_t, bh


def _pad_rows(x: np.ndarray, n: int, fill: float = 0.0) -> np.ndarray:
    out = np.full((n, *x.shape[1:]), fill, np.float32)
    out[: len(x)] = x
    return out


def occlusion(
    geom: Geometry,
    a: np.ndarray,
    b: np.ndarray,
    za: np.ndarray,
    zb: np.ndarray,
    transmission: np.ndarray,
    skip_box: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Test legs a->b (2D, unfolded heights za->zb) against every wall piece and box.

    Returns (blocked [V] bool, transmission amplitude per band [V, B] through everything the
    leg crosses, box_hit [V, Bx] bool). `skip_box[V]` (or -1) names one box a leg may cross
    (the box whose corner it diffracts around); it then neither blocks nor attenuates.
    """
    v = len(a)
    nb = transmission.shape[1]
    e_pad = max(8, -(-geom.num_walls // 8) * 8)
    bx = len(geom.b_mat)
    b_pad = max(8, -(-bx // 8) * 8)
    walls = np.zeros((e_pad, 6), np.float32)
    walls[:, 4:6] = (1.0, 0.0)  # padded pieces: empty height range, never hit
    walls[: geom.num_walls] = np.stack(
        [geom.w_axis, geom.w_c, geom.w_lo, geom.w_hi, geom.w_z0, geom.w_z1], 1
    )
    boxes = np.zeros((b_pad, 6), np.float32)
    boxes[:, 0:4] = (1e6, 1e6, 1e6 + 1, 1e6 + 1)  # padded boxes: far away
    if bx:
        boxes[:bx] = np.concatenate([geom.b_rect, geom.b_z], 1)
    log_tr = np.log(np.maximum(transmission, 1e-12)).astype(np.float32)
    wall_logt = _pad_rows(log_tr[geom.w_mat], e_pad)
    box_logt = _pad_rows(log_tr[geom.b_mat] if bx else np.zeros((0, nb)), b_pad)
    blocked = np.zeros(v, bool)
    log_t = np.zeros((v, nb), np.float64)
    box_hit = np.zeros((v, bx), bool)
    for s in range(0, v, CHUNK):
        n = min(CHUNK, v - s)
        ab = [_pad_rows(x[s : s + n], CHUNK) for x in (a, b)]
        zs = [_pad_rows(x[s : s + n, None], CHUNK)[:, 0] for x in (za, zb)]
        wb, lt, bh = _occlusion_kernel(
            ab[0], ab[1], zs[0], zs[1], walls, boxes, geom.height, wall_logt, box_logt
        )
        wb, lt, bh = np.asarray(wb)[:n], np.asarray(lt)[:n].astype(np.float64), np.asarray(bh)
        bh = bh[:n, :bx]
        if skip_box is not None and bx:
            own = np.arange(bx)[None, :] == skip_box[s : s + n, None]
            lt -= (bh & own).astype(np.float64) @ log_tr[geom.b_mat].astype(np.float64)
            bh = bh & ~own
        blocked[s : s + n] = wb | np.any(bh, axis=1)
        box_hit[s : s + n] = bh
        log_t[s : s + n] = lt
    return blocked, np.exp(log_t), box_hit
