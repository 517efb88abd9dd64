"""`bake sounds` subcommand: build / import / preview the SoundBank.

python -m m2h_jax.bake sounds                      # default synthesized bank (cached)
python -m m2h_jax.bake sounds --from DIR           # import DIR/<class>/<file>.wav
python -m m2h_jax.bake sounds preview [--out DIR]  # WAVs + spectrograms.png + stats.json
... --config configs/sounds_tiny.yaml --set sounds.clips_per_class=60 --workers 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from m2h_jax.banks import cache_state, check_writable, load_cached, load_sound_bank, save_sound_bank
from m2h_jax.errors import exit_process, guard
from m2h_jax.global_flags import add_global_args, global_config, hoist_global_flags
from m2h_jax.paths import data_dir
from m2h_jax.sounds.build import load_or_build
from m2h_jax.sounds.importer import import_folder, import_hash
from m2h_jax.sounds.preview import write_preview


def add_sounds_parser(subparsers) -> argparse.ArgumentParser:

    p = subparsers.add_parser("sounds", help="build, import or preview the sound bank")
    p.add_argument("action", nargs="?", choices=("build", "preview"), default="build",
                   help="build: bake (or import with --from) the bank and print its clip counts "
                   "(default); preview: also write WAVs, spectrograms.png and stats.json of a "
                   "few clips per class")  # fmt: skip
    p.add_argument("--from", dest="from_dir", type=Path, help="import DIR/<class>/<file>.wav")
    p.add_argument(
        "--out",
        type=Path,
        help="bank file (build) or folder (preview); default under $M2H_DATA/sounds",
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default min(2, cores))")
    p.add_argument("--rebuild", action="store_true", help="ignore a cached bank")
    p.add_argument("--per-class", type=int, default=3, help="preview WAVs per class")
    p.set_defaults(handler=run_sounds)
    return p


def _bank(args) -> tuple[object, dict, Path]:
    cfg = args.cfg.sounds  # preset, --config, --set: resolved by the command line's main
    bank_out = args.out if args.action == "build" else None
    if args.from_dir is None:
        bank, record, path, built = load_or_build(
            cfg, bank_out, args.workers, args.rebuild, show_progress=True
        )
        print(f"{'built' if built else 'cached'} {path}", file=sys.stderr)
        return bank, record, path

    key = import_hash(args.from_dir, cfg)
    path = bank_out or data_dir() / "sounds" / f"import-{key}" / "sound_bank.npz"
    if not args.rebuild and cache_state(path, "sound_bank", key) == "fresh":
        bank, record = load_cached(path, lambda p: load_sound_bank(p, key))
        print(f"cached {path}", file=sys.stderr)
        return bank, record, path
    check_writable(path.parent, "the imported sound bank")
    built, report = import_folder(args.from_dir, cfg)
    for line in report.lines():
        print(line, file=sys.stderr)
    save_sound_bank(path, built.arrays(), key, built.meta)
    dropped = f", {len(report.dropped)} classes dropped" if report.dropped else ""
    print(f"imported {len(report.used)} files ({len(report.skipped)} skipped{dropped}) -> {path}",
          file=sys.stderr)  # fmt: skip
    bank, record = load_sound_bank(path, key)
    return bank, record, path


def run_sounds(args) -> int:
    bank, record, path = _bank(args)
    meta = record["meta"]
    if args.action == "preview":
        out = args.out or path.parent / "preview"
        stats = write_preview(bank, meta, out, per_class=args.per_class)
        print(json.dumps(stats["classes"], indent=1))
        print(f"preview -> {out}", file=sys.stderr)
    else:
        import numpy as np

        split = np.asarray(bank.split)
        print(
            json.dumps(
                {
                    "path": str(path),
                    "clips": int(len(split)),
                    "train": int((split == 0).sum()),
                    "val": int((split == 1).sum()),
                    "test": int((split == 2).sum()),
                    "recordings": int(len(np.unique(np.asarray(bank.recording)))),
                    "build_seconds": meta.get("build_seconds"),
                }
            )
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m m2h_jax.sounds.cli")
    add_global_args(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    add_sounds_parser(sub)
    args = parser.parse_args(hoist_global_flags(list(sys.argv[1:] if argv is None else argv)))

    def sounds() -> int:
        args.cfg = global_config(args, True, "sounds")
        return args.handler(args)

    return guard(sounds, "a bank is written whole or not at all; run the command again")


if __name__ == "__main__":
    exit_process(main())
