"""What one evaluation is asked for: `EvalOptions`, the library's input (the command line,
m2h_jax.eval.cli, parses its flags into one; their defaults are these fields')."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from m2h_jax.report.names import name

SUITES = ("main", "ablations", "noise", "k3", "nav", "switch", "media")


@dataclass(frozen=True)
class EvalOptions:
    """An evaluation of the `env` task's runs (the paper's Sec. 5; cli's flags say each)."""

    env: str  # "near" (Table 1) or "far" (Table 2)
    split: str = "test"  # the scenes: test (unseen, the paper's) or val
    sounds: str = "both"  # heard, unheard or both
    preset: str = "cpu"  # the runs' training preset
    config: Path | None = None  # their YAML config (default configs/<env>.yaml)
    overrides: tuple[str, ...] = ()  # their --set flags
    baseline_overrides: tuple[str, ...] | None = None  # the learned baselines' own --set flags
    refiner_updates: int | None = None  # default policy_eval.baseline_refiner_updates
    switch_step: int | None = None  # far: T_N, default policy_eval.switch_step
    far_start_from: str = "every"  # far: the start rule, "every" source or the "target" alone
    episodes: int = 1000  # per seed and condition (paper: 1000)
    seeds: int = 3  # (paper: 3)
    batch: int = 50  # episodes in lock-step per jitted call
    methods: tuple[str, ...] = ()  # only these baselines (identifiers or names; none: all)
    suites: tuple[str, ...] = SUITES
    extra_methods: tuple[str, ...] = field(default_factory=lambda: tuple(
        name(i) for i in ("stand", "proximity", "novelty", "move2hear")))  # noise and k = 3
    snrs: tuple[float, ...] = (30.0, 20.0, 10.0, 5.0)  # microphone-noise SNRs (dB)
    extra_episodes: int | None = None  # noise / k3 / nav / switch / far pi ablations
    media_episodes: int = 3
    run_dir: Path | None = None  # the Move2Hear run (default: the one the config names)
    out: Path | None = None  # default <run dir>/eval/<env>-<split>
    publish: bool = False
    progress: bool = True

    @classmethod
    def from_args(cls, args: Any) -> EvalOptions:
        """The options of parsed command-line arguments (m2h_jax.eval.cli.build_parser)."""
        kw = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
              if f.name != "progress" and hasattr(args, f.name)}  # fmt: skip
        for k in ("overrides", "methods", "suites", "extra_methods", "snrs"):
            kw[k] = tuple(kw.get(k) or ())
        if kw.get("baseline_overrides") is not None:
            kw["baseline_overrides"] = tuple(kw["baseline_overrides"])
        return cls(**kw, progress=not getattr(args, "no_progress", False))


DEFAULTS = EvalOptions(env="near")  # the flags' defaults
