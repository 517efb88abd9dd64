"""Direct sound and specular image sources in 2.5D (bake half).

Image-source method (J. B. Allen & D. A. Berkley, "Image method for efficiently simulating
small-room acoustics", JASA 65(4), 1979; J. Borish, "Extension of the image model to
arbitrary polyhedra", JASA 75(6), 1984): a path reflecting off planes w1..wk (source side
first) arrives from the image I_k = mirror_k(...mirror_1(s)); it exists if the straight line
receiver -> I_k, traced back, hits each plane inside one of its wall pieces (at the right
height) and every leg of the real path is unobstructed.

Walls are vertical and floor/ceiling horizontal, so wall mirrors act on (x, y) and
floor/ceiling mirrors on z, and they commute: a 3D image is a 2D wall image with one of the
height images z_s, -z_s (floor), 2H - z_s (ceiling), 2H + z_s (floor then ceiling),
z_s - 2H (ceiling then floor). Wall pieces reflect on their faces (centre line +- half the
thickness, on the side the sound comes from).

Gains per octave band: prod sqrt(1 - alpha) over reflections (energy absorption alpha,
as pyroomacoustics), 1/d spherical spreading over the unfolded length d, and air absorption
exp(-m d / 2). The direct sound is always kept; when walls or boxes block it, it is
attenuated by their transmission factors 10^(-TL/20) (and diffraction adds paths, see
`diffraction`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from m2h_jax.acoustics.geometry import EPS, Geometry, occlusion, room_at

Z_CODES = ("", "F", "C", "FC", "CF")
Z_ORDER = np.array([0, 1, 1, 2, 2])
KIND_DIRECT, KIND_REFLECTION, KIND_DIFFRACTION = 0, 1, 2


@dataclass(frozen=True)
class Tables:
    """Per-band material data used by the bake (arrays [num_materials, B] or [B])."""

    absorption: np.ndarray
    transmission: np.ndarray  # amplitude factor per crossing
    ceiling: np.ndarray
    air: np.ndarray  # energy attenuation constant m (1/m)
    c: float = 343.0


@dataclass
class Paths:
    """A flat list of propagation paths, each for pair index `pair` of a batch."""

    pair: np.ndarray  # [V] int
    dist: np.ndarray  # [V] unfolded length (m); delay = dist / c
    gain: np.ndarray  # [V, B] amplitude per band
    az: np.ndarray  # [V] world-frame azimuth of arrival at the receiver (rad)
    el: np.ndarray  # [V] elevation of arrival (rad)
    kind: np.ndarray  # [V] KIND_*
    order: np.ndarray  # [V] number of reflections (0 direct / diffraction)
    emit: np.ndarray  # [V, 3] unit direction the path leaves the source in (directivity)

    @staticmethod
    def empty(num_bands: int) -> Paths:
        shapes = {"gain": (0, num_bands), "emit": (0, 3)}
        return Paths(*(np.zeros(shapes.get(f, (0,))) for f in Paths.__annotations__))

    @staticmethod
    def concat(items: list[Paths]) -> Paths:
        return Paths(
            *(np.concatenate([getattr(p, f) for p in items]) for f in Paths.__annotations__)
        )

    def take(self, idx: np.ndarray) -> Paths:
        return Paths(*(getattr(self, f)[idx] for f in Paths.__annotations__))


def z_image(code: np.ndarray, zs: np.ndarray, h: float) -> np.ndarray:
    """Unfolded image height for floor/ceiling sequence code (index into Z_CODES)."""
    return np.select(
        [code == 0, code == 1, code == 2, code == 3],
        [zs, -zs, 2 * h - zs, 2 * h + zs],
        zs - 2 * h,
    )


def enumerate_sequences(planes: list[int], max_order: int) -> list[tuple[tuple[int, ...], int]]:
    """(wall planes from the source side, z code) for every image up to `max_order`
    reflections, excluding the direct path and consecutive repeats of one plane."""
    out = []
    for nw in range(max_order + 1):
        for seq in itertools.product(planes, repeat=nw):
            if any(a == b for a, b in zip(seq, seq[1:])):
                continue
            for code, zo in enumerate(Z_ORDER):
                if nw + zo <= max_order and (nw + zo) > 0:
                    out.append((seq, code))
    return out


def direct_paths(
    geom: Geometry,
    rx: np.ndarray,
    sx: np.ndarray,
    tab: Tables,
    min_distance: float,
    transmission: bool = True,
) -> tuple[Paths, np.ndarray, np.ndarray]:
    """The direct sound for each pair (rx[i] -> sx[i], [M, 3]); returns (paths, blocked,
    box_hit [M, Bx])."""
    m = len(rx)
    blocked, trans, box_hit = occlusion(
        geom, rx[:, :2], sx[:, :2], rx[:, 2], sx[:, 2], tab.transmission
    )
    v = sx - rx
    d = np.maximum(np.linalg.norm(v, axis=1), min_distance)
    same = np.linalg.norm(v[:, :2], axis=1) < 1e-6
    az = np.where(same, 0.0, np.arctan2(v[:, 1], v[:, 0]))
    el = np.where(same, np.pi / 2, np.arctan2(v[:, 2], np.linalg.norm(v[:, :2], axis=1)))
    gain = np.exp(-0.5 * tab.air[None, :] * d[:, None]) / d[:, None]
    # Leaving the source towards the receiver; straight down when they coincide.
    n3 = np.linalg.norm(v, axis=1, keepdims=True)
    emit = np.where(n3 > 1e-9, -v / np.maximum(n3, 1e-9), np.array([0.0, 0.0, -1.0]))
    if transmission:
        gain = gain * trans
    else:
        gain = gain * (~blocked)[:, None]
    paths = Paths(
        pair=np.arange(m),
        dist=d,
        gain=gain,
        az=az,
        el=el,
        kind=np.full(m, KIND_DIRECT),
        order=np.zeros(m, np.int64),
        emit=emit,
    )
    return paths, blocked, box_hit


def _set_coord(p: np.ndarray, axis: np.ndarray, val: np.ndarray) -> np.ndarray:
    out = p.copy()
    out[..., 0] = np.where(axis == 0, val, p[..., 0])
    out[..., 1] = np.where(axis == 1, val, p[..., 1])
    return out


def _coord(p: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return np.where(axis == 0, p[..., 0], p[..., 1])


def _images(geom: Geometry, sx: np.ndarray, planes: np.ndarray, mm: int):
    """The source's images through each wall plane of every sequence, in order: images
    [nw + 1] of [M, C, 2], and each plane's axis and reflecting face [nw] of [1, C]."""
    cc, nw = planes.shape
    img = [np.broadcast_to(sx[:, None, :2], (mm, cc, 2)).copy()]
    axes, faces = [], []
    for j in range(nw):
        ax = geom.p_axis[planes[:, j]][None, :]
        c = geom.p_c[planes[:, j]][None, :]
        coord = _coord(img[-1], ax)
        face = c + np.sign(coord - c) * geom.p_t[planes[:, j]][None, :]
        img.append(_set_coord(img[-1], ax, 2 * face - coord))
        axes.append(ax)
        faces.append(face)
    return img, axes, faces


def _trace_back(r2: np.ndarray, img: list, axes: list, faces: list, total2: np.ndarray):
    """Trace back from the receiver: p_j on face j along the line to image j. Returns
    (valid [M, C], points p_j [M, C, 2], their fraction t_j of the unfolded path)."""
    nw = len(axes)
    valid = np.ones(total2.shape, bool)
    q = r2
    pts = [None] * nw
    t_at = [None] * nw
    run = np.zeros(total2.shape)
    for j in reversed(range(nw)):
        ax, face = axes[j], faces[j]
        qa, ia = _coord(q, ax), _coord(img[j + 1], ax)
        den = ia - qa
        u = (face - qa) / np.where(np.abs(den) > 1e-12, den, 1.0)
        valid &= (np.abs(den) > 1e-12) & (u > EPS) & (u < 1 - EPS)
        p = q + u[..., None] * (img[j + 1] - q)
        run = run + np.linalg.norm(p - q, axis=-1)
        pts[j], t_at[j] = p, run / np.maximum(total2, 1e-12)
        q = p
    return valid, pts, t_at


def _on_pieces(geom: Geometry, planes: np.ndarray, axes: list, pts: list, t_at: list,
               zr: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, list]:  # fmt: skip
    """Each reflection point must lie on a wall piece of its plane, at a height inside it:
    (valid [M, C], the material of the piece hit per reflection)."""
    h = geom.height
    valid = np.ones(zr.shape, bool)
    mats = []
    for j in range(len(axes)):
        pieces = geom.p_pieces[planes[:, j]]  # [C, K]
        pc = np.maximum(pieces, 0)
        along = np.where(axes[j] == 0, pts[j][..., 1], pts[j][..., 0])[..., None]
        z = _fold(zr + t_at[j] * (zi - zr), h)[..., None]
        on = (
            (pieces[None] >= 0)
            & (along >= geom.w_lo[pc][None])
            & (along < geom.w_hi[pc][None])
            & (z >= geom.w_z0[pc][None])
            & (z < geom.w_z1[pc][None])
        )
        valid &= np.any(on, axis=-1)
        k = np.argmax(on, axis=-1)
        mats.append(
            geom.w_mat[
                np.take_along_axis(np.broadcast_to(pc[None], on.shape), k[..., None], -1)[..., 0]
            ]
        )
    return valid, mats


def _band_gains(geom: Geometry, tab: Tables, mats_v: list, poly: list, knots: list,
                zi_v: np.ndarray, zr_v: np.ndarray) -> np.ndarray:  # fmt: skip
    """Reflection gains per band [V, B]: the wall reflections, then each floor / ceiling
    bounce of the unfolded path (the floor's material read where it is hit)."""
    h = geom.height
    refl = np.ones((len(zi_v), tab.air.shape[0]))
    for m in mats_v:
        refl *= np.sqrt(1.0 - tab.absorption[m])
    for mult in (-1, 0, 1, 2):
        den = zi_v - zr_v
        tb = (mult * h - zr_v) / np.where(np.abs(den) > 1e-12, den, 1.0)
        hit = (np.abs(den) > 1e-12) & (tb > 0) & (tb < 1)
        if not np.any(hit):
            continue
        if mult % 2 == 0:
            xy = _polyline_at(poly, knots, tb)
            alpha = tab.absorption[geom.room_floor_mat[room_at(geom, xy)]]
        else:
            alpha = np.broadcast_to(tab.ceiling, refl.shape)
        refl = np.where(hit[:, None], refl * np.sqrt(1.0 - alpha), refl)
    return refl


def _legs(poly: list, knots: list, zr_v: np.ndarray, zi_v: np.ndarray, nw: int):
    """Legs receiver -> p_nw -> ... -> p_1 -> source, with unfolded heights: (a, b, z
    [V, 3, 2], mask [V, 3])."""
    v = len(zr_v)
    la, lb, lz = np.zeros((v, 3, 2)), np.zeros((v, 3, 2)), np.zeros((v, 3, 2))
    lm = np.zeros((v, 3), bool)
    for k in range(nw + 1):
        la[:, k], lb[:, k] = poly[k], poly[k + 1]
        lz[:, k, 0] = zr_v + knots[k] * (zi_v - zr_v)
        lz[:, k, 1] = zr_v + knots[k + 1] * (zi_v - zr_v)
        lm[:, k] = True
    return la, lb, lz, lm


def _group_candidates(geom: Geometry, rx: np.ndarray, sx: np.ndarray, pair_ids: np.ndarray,
                      group: list, nw: int, tab: Tables):  # fmt: skip
    """reflection_candidates for the sequences of `nw` wall reflections (None: no path)."""
    h = geom.height
    planes = np.array([s for s, _ in group], np.int64).reshape(len(group), nw)
    code = np.array([c for _, c in group], np.int64)
    mm, cc = len(rx), len(group)
    r2 = np.broadcast_to(rx[:, None, :2], (mm, cc, 2))
    zr = np.broadcast_to(rx[:, None, 2], (mm, cc))
    zs = np.broadcast_to(sx[:, None, 2], (mm, cc))
    img, axes, faces = _images(geom, sx, planes, mm)
    zi = z_image(code, zs, h)
    total2 = np.linalg.norm(img[-1] - r2, axis=-1)
    valid, pts, t_at = _trace_back(r2, img, axes, faces, total2)
    on, mats = _on_pieces(geom, planes, axes, pts, t_at, zr, zi)
    valid &= on
    ii, jj = np.nonzero(valid)
    if len(ii) == 0:
        return None
    sel = lambda x, ii=ii, jj=jj: x[ii, jj]  # noqa: E731
    r_v, s_v = rx[ii], sx[ii]
    img_v, zi_v, zr_v = sel(img[-1]), sel(zi), r_v[:, 2]
    pts_v = [sel(p) for p in pts]
    t_v = [sel(t) for t in t_at]
    poly = [r_v[:, :2]] + [pts_v[j] for j in reversed(range(nw))] + [s_v[:, :2]]
    knots = [np.zeros(len(ii))] + [t_v[j] for j in reversed(range(nw))] + [np.ones(len(ii))]
    refl = _band_gains(geom, tab, [sel(m) for m in mats], poly, knots, zi_v, zr_v)
    d3 = np.sqrt(np.sum((img_v - r_v[:, :2]) ** 2, axis=1) + (zi_v - zr_v) ** 2)
    gain = refl * np.exp(-0.5 * tab.air[None, :] * d3[:, None]) / d3[:, None]
    dv = img_v - r_v[:, :2]
    # First leg's direction: the image's towards the receiver, mirrored back through each
    # reflection (a wall flips its axis' component, a floor or ceiling bounce z).
    emit = np.concatenate([-dv, (zr_v - zi_v)[:, None]], 1) / d3[:, None]
    axes_v = [sel(np.broadcast_to(a, valid.shape)) for a in axes]
    for axis in (0, 1):
        flips = sum((a == axis).astype(np.int64) for a in axes_v)
        emit[:, axis] *= np.where(np.asarray(flips) % 2 == 1, -1.0, 1.0)
    emit[:, 2] *= np.where(Z_ORDER[code[jj]] % 2 == 1, -1.0, 1.0)
    paths = Paths(
        pair=pair_ids[ii],
        dist=d3,
        gain=gain,
        az=np.arctan2(dv[:, 1], dv[:, 0]),
        el=np.arctan2(zi_v - zr_v, np.linalg.norm(dv, axis=1)),
        kind=np.full(len(ii), KIND_REFLECTION),
        order=nw + Z_ORDER[code[jj]],
        emit=emit,
    )
    return (paths, *_legs(poly, knots, zr_v, zi_v, nw))


def reflection_candidates(
    geom: Geometry,
    rx: np.ndarray,
    sx: np.ndarray,
    pair_ids: np.ndarray,
    seqs: list[tuple[tuple[int, ...], int]],
    tab: Tables,
) -> tuple[Paths, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Geometrically valid image paths (reflection points on pieces) for pairs rx[i]->sx[i].

    Returns (paths, legs_a [V, 3, 2], legs_b [V, 3, 2], legs_z [V, 3, 2], leg_mask [V, 3]):
    the caller tests the legs for occlusion and drops paths with a blocked leg.
    """
    found = []
    for nw in range(3):
        group = [(s, c) for s, c in seqs if len(s) == nw]
        if group and (out := _group_candidates(geom, rx, sx, pair_ids, group, nw, tab)):
            found.append(out)
    if not found:
        empty = Paths.empty(tab.air.shape[0])
        z3 = np.zeros((0, 3, 2))
        return empty, z3, z3, z3, np.zeros((0, 3), bool)
    paths, la, lb, lz, lm = zip(*found, strict=True)
    return (Paths.concat(list(paths)), np.concatenate(la), np.concatenate(lb),
            np.concatenate(lz), np.concatenate(lm))  # fmt: skip


def visible_reflections(
    geom: Geometry,
    paths: Paths,
    la: np.ndarray,
    lb: np.ndarray,
    lz: np.ndarray,
    lm: np.ndarray,
    tab: Tables,
) -> Paths:
    """Keep the image paths none of whose legs is blocked by a wall piece or a box."""
    if len(paths.pair) == 0:
        return paths
    idx = np.nonzero(lm)
    blocked, _, _ = occlusion(
        geom, la[idx], lb[idx], lz[idx][:, 0], lz[idx][:, 1], tab.transmission
    )
    bad = np.zeros(lm.shape, bool)
    bad[idx] = blocked
    return paths.take(np.flatnonzero(~np.any(bad, axis=1)))


def _fold(z: np.ndarray, h: float) -> np.ndarray:
    m = np.mod(z, 2 * h)
    return np.where(m > h, 2 * h - m, m)


def _polyline_at(poly: list[np.ndarray], knots: list[np.ndarray], t: np.ndarray) -> np.ndarray:
    """Point at global parameter t on the polyline poly[k] (at knots[k])."""
    out = poly[0].copy()
    for k in range(len(poly) - 1):
        t0, t1 = knots[k], knots[k + 1]
        inside = (t >= t0) & (t <= t1)
        u = (t - t0) / np.maximum(t1 - t0, 1e-12)
        out = np.where(inside[:, None], poly[k] + u[:, None] * (poly[k + 1] - poly[k]), out)
    return out
