"""What the stand-alone diagnostics (`diagnostics.oracle`, `diagnostics.cue_probe`,
`diagnostics.policy_probe`) share: the command-line shell, loading a task's config and frozen
separators, and writing the outputs."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from m2h_jax.config import ConfigError, load_config
from m2h_jax.errors import guard
from m2h_jax.files import atomic_write_json, atomic_write_text
from m2h_jax.rl.learners import spec_from_config
from m2h_jax.runs import PRESETS, task_config_path
from m2h_jax.training.separators import load_separators


def add_tool_args(parser: argparse.ArgumentParser, out_default: str,
                  separators_note: str = "") -> None:  # fmt: skip
    """The flags every stand-alone diagnostic ends with: --seed, --separators, --out (whose
    default `out_default` names) and --no-progress."""
    parser.add_argument("--seed", type=int, default=0, help="episode seed")
    parser.add_argument("--separators", type=Path, default=None,
                        help="separator run folder (default: the one this config and preset "
                        f"name{separators_note})")  # fmt: skip
    parser.add_argument("--out", type=Path, default=None,
                        help=f"output folder (default {out_default})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def tool_main(parser: argparse.ArgumentParser, run: Callable, positive: tuple[str, ...],
              argv: list[str] | None = None) -> int:  # fmt: skip
    """Parse, check that the `positive` integer flags are >= 1, run; a fault becomes one
    line on stderr (errors.guard)."""
    args = parser.parse_args(argv)

    def tool() -> int:
        for name in positive:
            if getattr(args, name) < 1:
                raise ConfigError(f"--{name}: must be >= 1, got {getattr(args, name)}")
        run(args)
        return 0

    return guard(tool)


def load_task(args, task: str):
    """(cfg, frozen separators, NetConfig, EnvParams) for `task` ("near" / "far"): the config
    as training reads it (configs/<task>.yaml unless --config, the preset, --set), the
    separators of --separators or the ones it names, and the task's episode rules."""
    config = args.config if args.config is not None else task_config_path(task)
    cfg = load_config(config, args.overrides, base_overrides=PRESETS[args.preset])
    seps = load_separators(cfg, args.preset, args.separators)
    net = cfg.nets
    return cfg, seps, net, spec_from_config(cfg, task, net).env


def write_outputs(out: Path, stem: str, md: str, summary: dict,
                  plot: Callable[[Path, dict], Path]) -> None:  # fmt: skip
    """`<stem>.md`, `<stem>.json` and `<stem>.png` into `out` (atomic), and the table printed."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / f"{stem}.md", md)
    atomic_write_json(out / f"{stem}.json", summary)
    plot(out / f"{stem}.png", summary)
    print(md)
    print(f"written to {out} ({summary['wall_s']:.0f} s)")
