"""Acoustics bake: path tables + late tails for every node pair of every scene (bake half).

Per scene (floorplan + navigation nodes) and ordered pair (receiver node r, source node s):
direct sound (transmitted through what blocks it), image sources up to `max_order` with
every leg visible, first-order diffraction in the shadow zone, then the `max_paths`
strongest paths (band energy) are kept; plus the late tail's per-band energy and onset from
the coupled-room model. Banks are cached per split at
`data_dir()/acoustics/<acoustic hash>/<split>.npz`, the hash covering the world hash, the
acoustics config, the bake version and (for a SOFA HRTF) the file's digest.

Pruning (documented trade-off): with `prune_by_room`, reflections are sought only off the
walls bounding the receiver's and the source's rooms. Every first-order reflection inside a
room and every reflection seen through the doorway joining two rooms is found; reflections
off a third room's walls (two doorways in a straight line) are dropped.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from m2h_jax.acoustics import directivity
from m2h_jax.acoustics import hrtf as hrtf_mod
from m2h_jax.acoustics.diffraction import (
    box_corners,
    diffraction_paths,
    door_jambs,
    node_edge_visibility,
)
from m2h_jax.acoustics.geometry import Geometry, build_geometry, occlusion, room_at
from m2h_jax.acoustics.image_sources import (
    Paths,
    Tables,
    direct_paths,
    enumerate_sequences,
    reflection_candidates,
    visible_reflections,
)
from m2h_jax.acoustics.late import coupled_model, late_energy, tail_spectra
from m2h_jax.acoustics.materials import (
    AIR_ABSORPTION_20C_50_70,
    BAND_CENTERS,
    absorption_table,
    ceiling_absorption,
    transmission_table,
)
from m2h_jax.acoustics.synth import band_kernel_table, band_weights
from m2h_jax.banks import (
    SPLITS,
    AcousticBank,
    cached_bank,
    load_scene_bank,
    save_acoustic_bank,
    stack_padded,
)
from m2h_jax.config import Config, config_hash, to_dict
from m2h_jax.config.acoustics import AcousticsConfig
from m2h_jax.workers import spawn_pool
from m2h_jax.world.floorplan import Floorplan, floorplan_from_arrays
from m2h_jax.world.scene import ensure_world, world_hash

ACOUSTICS_VERSION = 1


def default_tables(cfg: AcousticsConfig) -> Tables:
    return Tables(
        absorption=absorption_table(),
        transmission=transmission_table(),
        ceiling=ceiling_absorption(cfg.ceiling),
        air=AIR_ABSORPTION_20C_50_70.copy(),
        c=cfg.speed_of_sound,
    )


def _image_candidates(geom: Geometry, prx: np.ndarray, psx: np.ndarray, ri: np.ndarray,
                      sj: np.ndarray, room_r: np.ndarray, room_s: np.ndarray,
                      cfg: AcousticsConfig, tab: Tables) -> tuple[list, list]:  # fmt: skip
    """Image-source candidates of every pair, grouped by (receiver room, source room): the
    walls of both rooms only with `cfg.prune_by_room`. Returns (paths, legs) per group."""
    cands, legs = [], []
    all_planes = list(range(len(geom.p_c)))
    for ra in np.unique(room_r):
        for rb in np.unique(room_s):
            sel = np.flatnonzero((room_r[ri] == ra) & (room_s[sj] == rb))
            if len(sel) == 0:
                continue
            if cfg.prune_by_room:
                planes = sorted(set(geom.room_planes(int(ra))) | set(geom.room_planes(int(rb))))
            else:
                planes = all_planes
            seqs = enumerate_sequences(planes, cfg.max_order)
            if not seqs:
                continue
            p, la, lb, lz, lm = reflection_candidates(geom, prx[sel], psx[sel], sel, seqs, tab)
            cands.append(p)
            legs.append((la, lb, lz, lm))
    return cands, legs


def _diffracted(geom: Geometry, rx: np.ndarray, sx: np.ndarray, prx: np.ndarray,
                psx: np.ndarray, ri: np.ndarray, sj: np.ndarray, blocked: np.ndarray,
                box_hit: np.ndarray, cfg: AcousticsConfig, tab: Tables) -> Paths:  # fmt: skip
    """First-order diffraction at door jambs and furniture corners (visibility of each edge
    from every receiver and source node at mid height)."""
    jambs = door_jambs(geom)
    corners = box_corners(geom)
    z_mid = np.full(len(jambs.xy), (cfg.ear_height + cfg.source_height) / 2)
    vr_j = node_edge_visibility(geom, rx, jambs.xy, z_mid, -np.ones(len(z_mid), int), tab)
    vs_j = node_edge_visibility(geom, sx, jambs.xy, z_mid, -np.ones(len(z_mid), int), tab)
    cxy = corners.reshape(-1, 2)
    cz = np.full(len(cxy), (cfg.ear_height + cfg.source_height) / 2)
    own = np.repeat(np.arange(len(corners)), 4)
    vr_c = node_edge_visibility(geom, rx, cxy, cz, own, tab)
    vs_c = node_edge_visibility(geom, sx, cxy, cz, own, tab)
    return diffraction_paths(geom, prx, psx, ri, sj, blocked, box_hit, vr_j, vs_j, vr_c, vs_c,
                             jambs, corners, tab, cfg.min_distance)  # fmt: skip


def compute_pair_paths(
    geom: Geometry,
    rx: np.ndarray,
    sx: np.ndarray,
    room_r: np.ndarray,
    room_s: np.ndarray,
    cfg: AcousticsConfig,
    tab: Tables,
    facing: np.ndarray | None = None,
) -> tuple[Paths, dict]:
    """Paths for the full grid of pairs (receiver i of rx [n, 3], source j of sx [m, 3]);
    `pair` = i * m + j. Rooms index geom.rooms. With `facing` [m, 3] each path is weighted
    by `cfg.source_directivity`'s pattern for the direction it leaves its source in."""
    t0 = time.perf_counter()
    n, m = len(rx), len(sx)
    ri, sj = np.divmod(np.arange(n * m), m)
    prx, psx = rx[ri], sx[sj]
    direct, blocked, box_hit = direct_paths(
        geom, prx, psx, tab, cfg.min_distance, transmission=cfg.transmission
    )
    t1 = time.perf_counter()
    cands, legs = _image_candidates(geom, prx, psx, ri, sj, room_r, room_s, cfg, tab)
    t2 = time.perf_counter()
    if cands:
        pc = Paths.concat(cands)
        la, lb, lz, lm = (np.concatenate([x[k] for x in legs]) for k in range(4))
        refl = visible_reflections(geom, pc, la, lb, lz, lm, tab)
    else:
        refl = direct.take(np.zeros(0, int))
    t3 = time.perf_counter()
    parts = [direct, refl]
    if cfg.diffraction:
        parts.append(_diffracted(geom, rx, sx, prx, psx, ri, sj, blocked, box_hit, cfg, tab))
    t4 = time.perf_counter()
    paths = Paths.concat(parts)
    paths.pair = paths.pair.astype(np.int64)
    if facing is not None and cfg.source_directivity != "omni":
        p = directivity.pattern(cfg.source_directivity)
        paths.gain = paths.gain * directivity.path_gain(p, facing[paths.pair % m], paths.emit)
    stats = {
        "pairs": n * m,
        "candidates": int(sum(len(c.pair) for c in cands)),
        "reflections": int(len(refl.pair)),
        "diffracted": int(len(parts[2].pair)) if cfg.diffraction else 0,
        "blocked_direct": int(blocked.sum()),
        "t_direct": t1 - t0,
        "t_images": t2 - t1,
        "t_visibility": t3 - t2,
        "t_diffraction": t4 - t3,
    }
    return paths, stats


def pack_paths(paths: Paths, num_pairs: int, max_paths: int, cfg: AcousticsConfig):
    """Keep the `max_paths` strongest paths per pair -> fixed-size arrays [pairs, P, ...]."""
    energy = np.sum(paths.gain**2, axis=1)
    order = np.lexsort((-energy, paths.pair))
    pair = paths.pair[order]
    first = np.searchsorted(pair, np.arange(num_pairs))
    rank = np.arange(len(pair)) - first[pair]
    keep = rank < max_paths
    o, pr, rk = order[keep], pair[keep], rank[keep]
    nb = paths.gain.shape[1]
    delay = np.zeros((num_pairs, max_paths), np.float32)
    gain = np.zeros((num_pairs, max_paths, nb), np.float32)
    direc = np.zeros((num_pairs, max_paths, 2), np.float32)
    mask = np.zeros((num_pairs, max_paths), bool)
    delay[pr, rk] = paths.dist[o] / cfg.speed_of_sound * cfg.sample_rate
    gain[pr, rk] = paths.gain[o]
    direc[pr, rk, 0] = np.mod(paths.az[o], 2 * np.pi)
    direc[pr, rk, 1] = paths.el[o]
    mask[pr, rk] = True
    counts = np.bincount(paths.pair, minlength=num_pairs)
    dropped = energy[order][~keep].sum() / max(energy.sum(), 1e-30)
    return delay, gain, direc, mask, counts, float(dropped)


OFFSET_DIRECTIONS = 16  # candidate azimuths of a source's offset from its node
OFFSET_CLEARANCE = 0.15  # m of free line beyond the source in its direction (walls, boxes)


def source_positions(fp: Floorplan, node_xy: np.ndarray, cfg: AcousticsConfig,
                     seed: tuple[int, ...] = (0,)) -> np.ndarray:  # fmt: skip
    """Source position [n, 3] for each node: `source_offset` m from it at `source_height`, in
    a direction drawn per node (seeded) among the 16 azimuths whose line from the node, the
    offset plus OFFSET_CLEARANCE long, crosses no wall and no box at that height; where none
    is free at the full offset, half of it, else on the node. With source_offset 0 every
    source is on its node."""
    n = len(node_xy)
    xy = np.asarray(node_xy, np.float64)
    out = np.concatenate([xy, np.full((n, 1), cfg.source_height)], 1)
    if cfg.source_offset <= 0.0 or n == 0:
        return out
    geom = build_geometry(fp)
    rng = np.random.default_rng([*seed, 0x5013CE])
    az = (np.argsort(rng.random((n, OFFSET_DIRECTIONS)), axis=1) * (2 * np.pi
          / OFFSET_DIRECTIONS))  # fmt: skip
    unit = np.stack([np.cos(az), np.sin(az)], -1)  # [n, D, 2], each row in its own order
    z = np.full(n * OFFSET_DIRECTIONS, cfg.source_height)
    tab = default_tables(cfg)
    placed = np.zeros(n, bool)
    for radius in (cfg.source_offset, cfg.source_offset / 2):
        reach = xy[:, None] + (radius + OFFSET_CLEARANCE) * unit
        blocked, _, _ = occlusion(geom, np.repeat(xy, OFFSET_DIRECTIONS, 0),
                                  reach.reshape(-1, 2), z, z, tab.transmission)  # fmt: skip
        free = ~blocked.reshape(n, OFFSET_DIRECTIONS)
        first = np.argmax(free, axis=1)
        take = ~placed & free.any(axis=1)
        out[take, :2] = xy[take] + radius * unit[take, first[take]]
        placed |= take
    return out


def bake_scene_acoustics(
    fp: Floorplan,
    node_xy: np.ndarray,
    cfg: AcousticsConfig,
    seed: tuple[int, ...] = (0,),
    tab: Tables | None = None,
) -> tuple[dict[str, np.ndarray], dict]:
    """Unpadded per-scene arrays (AcousticBank field names, without the S axis)."""
    tab = tab or default_tables(cfg)
    geom = build_geometry(fp)
    n = len(node_xy)
    rooms = room_at(geom, node_xy.astype(np.float64))
    rx = np.concatenate([node_xy, np.full((n, 1), cfg.ear_height)], 1).astype(np.float64)
    sx = source_positions(fp, node_xy, cfg, seed)
    rooms_s = room_at(geom, sx[:, :2])  # an offset source may stand in a doorway's next room
    facing = directivity.source_facings(n, seed)
    paths, stats = compute_pair_paths(geom, rx, sx, rooms, rooms_s, cfg, tab, facing)
    t0 = time.perf_counter()
    delay, gain, direc, mask, counts, dropped = pack_paths(paths, n * n, cfg.max_paths, cfg)
    rt60, energy, mfp = coupled_model(geom, tab)
    ri, sj = np.divmod(np.arange(n * n), n)
    direct_s = np.linalg.norm(rx[ri] - sx[sj], axis=1) / cfg.speed_of_sound
    onset = direct_s + cfg.max_order * mfp[rooms[ri]] / cfg.speed_of_sound
    late = late_energy(energy, rt60, rooms[ri], rooms_s[sj], onset)
    # A directional source radiates 1/Q of an omni's power with the same on-axis level.
    late = late * directivity.diffuse_power(directivity.pattern(cfg.source_directivity))[None]
    if not cfg.late_tail:
        late = np.zeros_like(late)
    tails = tail_spectra(
        rt60,
        cfg.rir_length,
        cfg.sample_rate,
        cfg.head_radius,
        cfg.tail_fade_ms,
        cfg.speed_of_sound,
        (cfg.tail_seed, *seed),
    )
    nb = len(BAND_CENTERS)
    out = {
        "path_delay": delay.reshape(n, n, -1),
        "path_gain": gain.reshape(n, n, -1, nb).astype(np.float16),
        "path_dir": direc.reshape(n, n, -1, 2).astype(np.float16),
        "path_mask": mask.reshape(n, n, -1),
        "late_energy": late.reshape(n, n, nb).astype(np.float16),
        "late_onset": (onset * cfg.sample_rate).reshape(n, n).astype(np.float32),
        "node_room": rooms.astype(np.int32),
        "room_rt60": rt60.astype(np.float32),
        "tail_spec": tails,
    }
    # float16 may flush tiny gains to zero: keep mask and gains consistent.
    out["path_mask"] &= np.any(out["path_gain"] > 0, axis=-1)
    out["path_gain"][~out["path_mask"]] = 0
    stats.update(
        {
            "paths_per_pair_mean": float(counts.mean()),
            "paths_per_pair_max": int(counts.max()),
            "pairs_over_P": int((counts > cfg.max_paths).sum()),
            "dropped_energy_fraction": dropped,
            "t_late_pack": time.perf_counter() - t0,
        }
    )
    return out, stats


def static_arrays(cfg: AcousticsConfig) -> dict[str, np.ndarray]:
    """Scene-independent bank fields: HRTF table, band kernels, bin interpolation."""
    if cfg.hrtf == "brown_duda":
        g, d = hrtf_mod.brown_duda_table(
            cfg.hrtf_az_step_deg,
            cfg.hrtf_el_step_deg,
            cfg.head_radius,
            cfg.ear_azimuth_deg,
            cfg.speed_of_sound,
            cfg.sample_rate,
        )
    elif cfg.hrtf == "sofa":
        g, d = hrtf_mod.sofa_table(
            cfg.sofa_path, cfg.hrtf_az_step_deg, cfg.hrtf_el_step_deg, cfg.sample_rate
        )
    else:
        g, d = hrtf_mod.omni_table(cfg.hrtf_az_step_deg, cfg.hrtf_el_step_deg)
    freqs = np.fft.rfftfreq(cfg.rir_length, 1 / cfg.sample_rate)
    return {
        "hrtf_gain": g,
        "hrtf_delay": d,
        "band_kernels": band_kernel_table(
            BAND_CENTERS, cfg.kernel_length, cfg.frac_phases, cfg.rir_length, cfg.sample_rate
        ),
        "bin_weights": band_weights(freqs, BAND_CENTERS).astype(np.float32),
    }


def assemble_acoustic_bank(
    scenes: list[dict[str, np.ndarray]], cfg: AcousticsConfig
) -> AcousticBank:
    """Pad per-scene arrays to common N and R and stack with the static tables."""
    out: dict[str, np.ndarray] = {}
    for key in ("path_delay", "path_gain", "path_dir", "path_mask", "late_energy", "late_onset"):
        out[key] = stack_padded(
            [s[key] for s in scenes], (0, 1), False if key == "path_mask" else 0
        )
    out["node_room"] = stack_padded([s["node_room"] for s in scenes], (0,), 0)
    out["room_rt60"] = stack_padded([s["room_rt60"] for s in scenes], (0,), 0)
    out["tail_spec"] = stack_padded([s["tail_spec"] for s in scenes], (0,), 0)
    out.update(static_arrays(cfg))
    return AcousticBank(**out)


# --------------------------------------------------------------------------------------------
# Cache by hash, per split
# --------------------------------------------------------------------------------------------


def acoustics_hash(cfg: Config) -> str:

    extra = f"{world_hash(cfg)}-acoustics-v{ACOUSTICS_VERSION}"
    if cfg.acoustics.hrtf == "sofa":
        extra += "-" + hashlib.sha256(Path(cfg.acoustics.sofa_path).read_bytes()).hexdigest()[:16]
    return config_hash(cfg.acoustics, extra=extra)


def acoustics_dir(data_root: Path, cfg: Config) -> Path:
    return data_root / "acoustics" / acoustics_hash(cfg)


def scene_inputs(scene_bank_path: Path) -> list[tuple[Floorplan, np.ndarray, tuple[int, ...]]]:
    """(floorplan, node_xy, seed) of every scene in a scene bank file."""
    bank, record = load_scene_bank(scene_bank_path)
    meta = record["meta"]
    arrays = bank.arrays()
    out = []
    for i in range(bank.num_scenes):
        a = {k: np.asarray(v)[i] for k, v in arrays.items()}
        n = int(a["num_nodes"])
        fp = floorplan_from_arrays(a, meta["room_kinds"][i])
        out.append((fp, a["node_xy"][:n].astype(np.float64), tuple(meta["scene_seeds"][i])))
    return out


def _bake_job(args):
    fp, node_xy, seed, acfg = args
    t0 = time.perf_counter()
    arrays, stats = bake_scene_acoustics(fp, node_xy, acfg, seed)
    stats["seconds"] = time.perf_counter() - t0
    return arrays, stats


def bake_acoustics_split(
    cfg: Config, scene_bank_path: Path, workers: int | None = None, progress: bool = True
) -> tuple[AcousticBank, dict]:
    inputs = scene_inputs(scene_bank_path)
    jobs = [(fp, xy, seed, cfg.acoustics) for fp, xy, seed in inputs]
    workers = workers if workers is not None else min(os.cpu_count() or 1, len(jobs))
    results = []
    bar = tqdm(
        total=sum(len(j[1]) ** 2 for j in jobs),
        desc=f"bake acoustics/{scene_bank_path.stem}",
        unit="pair",
        unit_scale=True,
        disable=not progress,
    )
    if workers <= 1:
        for job in jobs:
            results.append(_bake_job(job))
            bar.update(len(job[1]) ** 2)
    else:

        # spawn: JAX (used by the occlusion kernel) is not fork-safe.
        with spawn_pool(workers) as ex:
            for job, res in zip(jobs, ex.map(_bake_job, jobs)):
                results.append(res)
                bar.update(len(job[1]) ** 2)
    bar.close()
    bank = assemble_acoustic_bank([r[0] for r in results], cfg.acoustics)
    stats = [r[1] for r in results]
    meta = {
        "split": scene_bank_path.stem,
        "config": to_dict(cfg.acoustics),
        "acoustics_version": ACOUSTICS_VERSION,
        "band_centers": BAND_CENTERS.tolist(),
        "scene_stats": stats,
    }
    return bank, meta


def ensure_acoustics(
    cfg: Config,
    data_root: Path,
    splits: tuple[str, ...] = SPLITS,
    progress: bool = True,
    workers: int | None = None,
) -> dict[str, Path]:
    """Bake (if not cached) the acoustic bank of each split; return their paths."""

    world = ensure_world(cfg, data_root, splits, progress=progress, workers=workers)
    folder, h = acoustics_dir(data_root, cfg), acoustics_hash(cfg)
    out = {}
    for split in splits:
        out[split] = cached_bank(
            folder / f"{split}.npz",
            "acoustic_bank",
            h,
            lambda split=split: bake_acoustics_split(
                cfg, world[split], workers=workers, progress=progress
            ),
            save_acoustic_bank,
        )
    return out
