"""The bake commands' global flags (--preset, --config, --set): accepted anywhere on the line
(`python -m m2h_jax.bake acoustics --set K=V show S`), hoisted in front of the subcommand
before argparse reads them."""

from __future__ import annotations

from typing import Any

from m2h_jax.config import Config, ConfigError, add_config_args
from m2h_jax.runs import PRESETS, resolve_config

GLOBAL_FLAGS = ("--config", "--set", "--preset")


def add_global_args(parser: Any) -> None:
    """--preset, --config and --set on a command line's top parser (hoist_global_flags lets
    them stand anywhere, also after a subcommand)."""
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="config preset applied below --config and --set, as in train "
                        "(default: cpu, whose world and sounds are the defaults)")  # fmt: skip
    add_config_args(parser)


def hoist_global_flags(argv: list[str]) -> list[str]:
    """`argv` with every GLOBAL_FLAGS flag (and its value) moved in front: argparse reads a
    flag only at the level it is defined, so `bake acoustics --set K=V show S` would
    otherwise hand it to the wrong parser (or drop it)."""
    front, rest, i = [], [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            rest += argv[i:]
            break
        if arg.split("=", 1)[0] in GLOBAL_FLAGS:
            take = 1 if "=" in arg else 2
            front += argv[i : i + take]
            i += take
        else:
            rest.append(arg)
            i += 1
    return front + rest


def global_config(args: Any, reads_config: bool, command: str) -> Config | None:
    """The config of a bake command (preset, --config, --set); a command that reads none is
    refused (ConfigError naming the flag) when one of them is given."""
    given = [f for f, v in (("--preset", args.preset), ("--config", args.config),
                            ("--set", args.overrides)) if v]  # fmt: skip
    if not reads_config:
        if given:
            raise ConfigError(f"{given[0]}: {command} reads no config (its options are its "
                              "own flags, see --help)")  # fmt: skip
        return None
    return resolve_config(args.preset or "cpu", None, args.config, args.overrides)
