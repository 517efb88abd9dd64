"""`python -m m2h_jax.bake acoustics ...`: bake, inspect and export the acoustics.

acoustics [--split S]                       bake (cached) acoustic banks
acoustics show SCENE --source NODE          heat map PNG of received level + WAVs at nodes
          [--nodes N ...] [--headings H ...] [--out DIR]
acoustics export SCENE --out FILE.npy       dense binaural RIRs [1, N, 4, N, 2, L] float16
          [--nodes N ...] [--length L]      (DenseRIRBank layout; subset of receivers/sources)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from m2h_jax.acoustics import directivity, synth
from m2h_jax.acoustics.bake import acoustics_dir, ensure_acoustics, source_positions
from m2h_jax.acoustics.late import schroeder_t30
from m2h_jax.banks import SPLITS, load_acoustic_bank, load_cached, load_scene_bank
from m2h_jax.constants import CLIP_POWER, CLIP_SAMPLES, SAMPLE_RATE
from m2h_jax.paths import data_dir
from m2h_jax.world.floorplan import floorplan_from_arrays
from m2h_jax.world.scene import ensure_world, parse_scene


def add_acoustics_parser(sub) -> argparse.ArgumentParser:

    pa = sub.add_parser("acoustics", help="bake / show / export the acoustic path tables")
    pa.add_argument("--split", choices=[*SPLITS, "all"], default="all",
                    help="which split's acoustic banks to bake (default: all)")
    pa.add_argument("--workers", type=int, default=None, help="parallel processes")
    asub = pa.add_subparsers(dest="acoustics_command", required=False)
    ps = asub.add_parser("show", help="received-level heat map PNG and WAVs for one source")
    ps.add_argument("scene", help="SPLIT-INDEX, e.g. val-000")
    ps.add_argument("--source", type=int, required=True, help="source node index")
    ps.add_argument("--nodes", type=int, nargs="*", default=None, help="listening nodes")
    ps.add_argument("--headings", type=int, nargs="*", default=[0], help="headings 0..3")
    ps.add_argument("--out", type=Path, default=Path("acoustics_show"),
                    help="folder for the PNG, the WAVs and report.json (default ./acoustics_show)")
    pe = asub.add_parser("export", help="dense binaural RIRs of one scene (.npy, float16)")
    pe.add_argument("scene", help="SPLIT-INDEX, e.g. val-000")
    pe.add_argument("--out", type=Path, required=True,
                    help="the .npy file to write (its node list goes beside it, FILE.json)")
    pe.add_argument("--nodes", type=int, nargs="*", default=None, help="node subset")
    pe.add_argument("--length", type=int, default=CLIP_SAMPLES, help="samples kept per RIR")
    pa.set_defaults(func=cmd_acoustics)
    return pa


def _load(args, split: str):
    import jax
    import jax.numpy as jnp

    cfg = args.cfg  # preset, --config, --set: m2h_jax.bake resolves them
    world = ensure_world(cfg, data_dir(), (split,))[split]
    acoustics = ensure_acoustics(cfg, data_dir(), (split,))[split]
    scenes, record = load_cached(world, lambda p: load_scene_bank(p, with_depth=False))
    bank, arec = load_cached(acoustics, lambda p: load_acoustic_bank(p, scenes=scenes))
    return cfg, scenes, record, jax.tree.map(jnp.asarray, bank), arec


def cmd_acoustics(args) -> int:
    if args.acoustics_command == "show":
        return cmd_show(args)
    if args.acoustics_command == "export":
        return cmd_export(args)

    cfg = args.cfg
    splits = SPLITS if args.split == "all" else (args.split,)
    t0 = time.perf_counter()
    paths = ensure_acoustics(cfg, data_dir(), splits, workers=args.workers)
    for split, path in paths.items():
        print(f"{split}: {path} ({path.stat().st_size / 2**20:.1f} MB)")
    where = acoustics_dir(data_dir(), cfg)
    print(f"acoustics ready in {time.perf_counter() - t0:.1f} s under {where}")
    return 0


def demo_clip(n: int = CLIP_SAMPLES, fs: int = SAMPLE_RATE) -> np.ndarray:
    """A periodic 1-s test sound: three voiced 'syllables' (120 Hz harmonics) and a click."""
    t = np.arange(n) / fs
    x = np.zeros(n)
    for k, (t0, f0) in enumerate(((0.05, 120.0), (0.25, 140.0), (0.45, 110.0))):
        env = np.exp(-0.5 * ((t - t0 - 0.06) / 0.03) ** 2)
        x += env * sum(np.sin(2 * np.pi * f0 * h * t + k) / h for h in range(1, 30))
    x[int(0.75 * fs)] += 8.0
    return (x / np.sqrt(np.mean(x**2)) * np.sqrt(CLIP_POWER)).astype(np.float32)


def measure(h: np.ndarray, fs: int = SAMPLE_RATE) -> dict:
    """Level, direct-to-reverberant ratio, T30 (Schroeder), 4k/500 tilt, ITD of a binaural RIR."""
    import scipy.signal as sps

    e = np.sum(h**2, axis=-1)
    mono = h.mean(0)
    peak = int(np.argmax(np.abs(mono)))
    direct = np.sum(mono[max(peak - 40, 0) : peak + 40] ** 2)
    rest = max(np.sum(mono**2) - direct, 1e-30)

    def band(fc):
        sos = sps.butter(4, [fc / np.sqrt(2), fc * np.sqrt(2)], "bandpass", fs=fs, output="sos")
        return sps.sosfiltfilt(sos, mono)

    b5, b4k = band(500.0), band(4000.0)
    w0 = max(peak - 40, 0)
    seg = h[:, w0 : w0 + 120]  # direct sound only
    lags = np.arange(-16, 17)
    xc = [np.sum(seg[0] * np.roll(seg[1], k)) for k in lags]
    itd = lags[int(np.argmax(xc))] / fs
    return {
        "level_db": float(10 * np.log10(e.mean())),
        "drr_db": float(10 * np.log10(direct / rest)),
        "t30_500_s": schroeder_t30(b5, fs),
        "t30_1k_s": schroeder_t30(band(1000.0), fs),
        "tilt_4k_500_db": float(10 * np.log10(np.sum(b4k**2) / np.sum(b5**2))),
        "itd_ms_left_lead": float(-itd * 1e3),
    }


FULL_SCALE = 0.999  # a WAV's peak at "full scale" (write_wav refuses what would clip)


def cmd_show(args) -> int:
    import jax

    from m2h_jax.report.media import pair_gain, write_wav
    from m2h_jax.report.scene import save_level_map

    split, idx = parse_scene(args.scene)
    cfg, scenes, record, bank, _ = _load(args, split)
    a = {k: np.asarray(v)[idx] for k, v in scenes.arrays().items() if v is not None}
    n = int(a["num_nodes"])
    fp = floorplan_from_arrays(a, record["meta"]["room_kinds"][idx])
    xy = a["node_xy"][:n]
    src = args.source
    rir = jax.jit(jax.vmap(synth.binaural_rir, in_axes=(None, None, 0, None, None)))
    h_all = np.asarray(rir(bank, idx, np.arange(n), 0, src))  # [n, 2, L]
    level = 10 * np.log10(np.mean(np.sum(h_all**2, axis=-1), axis=-1))
    # Where the bake put the source (beside its node by acoustics.source_offset) and, for a
    # directional one, which way it faces.
    seed = tuple(record["meta"]["scene_seeds"][idx])
    sx = source_positions(fp, xy.astype(np.float64), cfg.acoustics, seed)[src]
    facing = (directivity.source_facings(n, seed)[src]
              if cfg.acoustics.source_directivity != "omni" else None)  # fmt: skip
    nodes = args.nodes if args.nodes is not None else _default_nodes(xy, a["node_room"][:n], src)
    title = (f"{args.scene}: source node {src} ({cfg.acoustics.source_directivity}, "
             f"{cfg.acoustics.source_offset:g} m beside its node)")  # fmt: skip
    png = save_level_map(args.out / f"level_{args.scene}_src{src}.png", fp, xy, level, src,
                         sx, facing, nodes, title)  # fmt: skip
    clip = demo_clip()
    # The signals at 1/8 of full scale (lowered where that would clip), the RIRs at full scale.
    quiet = lambda x: min(1 / 8, pair_gain(x, peak=FULL_SCALE))  # noqa: E731
    write_wav(args.out / "dry.wav", np.tile(clip, 3), quiet(clip))
    report = {"png": str(png), "source": src, "nodes": {}}
    for k in nodes:
        for hd in args.headings:
            spec = synth.binaural_rir_spectrum(bank, idx, int(k), int(hd), src)
            h = np.fft.irfft(np.asarray(spec), CLIP_SAMPLES)
            y = np.fft.irfft(np.fft.rfft(clip)[None] * np.asarray(spec), CLIP_SAMPLES)
            write_wav(args.out / f"node{k}_h{hd}.wav", np.tile(y, 3), quiet(y))
            write_wav(args.out / f"rir_node{k}_h{hd}.wav", h, pair_gain(h, peak=FULL_SCALE))
            m = measure(h)
            m["room"] = int(a["node_room"][k])
            m["distance_m"] = float(np.linalg.norm(xy[k] - xy[src]))
            report["nodes"][f"{k}/h{hd}"] = m
    (args.out / "report.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))
    return 0


def _default_nodes(xy, rooms, src) -> list[int]:
    """Near the source, across its room, and the nearest and farthest nodes of other rooms."""
    d = np.linalg.norm(xy - xy[src], axis=1)
    same = np.flatnonzero(rooms == rooms[src])
    other = np.flatnonzero(rooms != rooms[src])
    out = [int(same[np.argsort(d[same])[min(1, len(same) - 1)]]), int(same[np.argmax(d[same])])]
    if len(other):
        out += [int(other[np.argmin(d[other])]), int(other[np.argmax(d[other])])]
    return out


def cmd_export(args) -> int:
    import jax
    import jax.numpy as jnp

    split, idx = parse_scene(args.scene)
    _, scenes, _, bank, _ = _load(args, split)
    n = int(np.asarray(scenes.num_nodes)[idx])
    nodes = np.arange(n) if args.nodes is None else np.asarray(args.nodes)
    m, length = len(nodes), args.length
    out = np.lib.format.open_memmap(args.out, "w+", np.float16, (1, m, 4, m, 2, length))
    f = jax.jit(jax.vmap(synth.binaural_rir, in_axes=(None, None, None, None, 0)))
    for i, r in enumerate(nodes):
        for hd in range(4):
            h = f(bank, idx, int(r), hd, jnp.asarray(nodes, jnp.int32))
            out[0, i, hd] = np.asarray(h[..., :length], np.float16)
    out.flush()
    meta = {"scene": args.scene, "nodes": nodes.tolist(), "layout": "[S,N,4,N,2,L] float16"}
    Path(str(args.out) + ".json").write_text(json.dumps(meta))
    print(f"wrote {args.out} ({out.nbytes / 2**20:.1f} MB)")
    return 0
