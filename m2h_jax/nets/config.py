"""Network widths and options (:class:`NetConfig`); presets ``paper``, ``cpu``, ``smoke``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

from m2h_jax.nets.layers import (
    HE_GAIN_LEAKY,
    HE_GAIN_RELU,
    ORIG_GAIN_LEAKY,
    ORIG_GAIN_RELU,
    Impl,
)

ClassInput = Literal["orig", "one_hot"]
InitGains = Literal["orig", "he"]


@dataclass(frozen=True)
class NetConfig:
    """Widths of every network and the choices the paper leaves open.

    Attributes:
      unet_widths: encoder conv widths of the f_B / f_M U-Nets (paper: 64..512); the decoder
        mirrors them. Five entries for the 32x32 sliced spectrogram.
      refiner_width: hidden channels of f_R (**orig**: 32).
      refiner_residual: f_R predicts a correction to M~_t, its last conv zero at init, so it
        starts as the identity on f_M's estimate (ours; **orig** False: a plain random map).
      enc_channels: conv widths of E_V / E_B / E_M (paper: 32, 64, 32).
      embed: FC output of each encoder (paper: 512).
      gru_hidden: GRU hidden size of the actor-critic (paper: 512).
      n_actions: MoveForward / TurnLeft / TurnRight.
      n_classes: target classes (speakers 0-9, music 10, background 11).
      class_input: how f_B sees the target class: ``"orig"`` one plane filled with class + 1
        (**orig**), or ``"one_hot"`` planes.
      init_gains: ``"orig"``: the effective Kaiming-normal gains of the original code (it passes
        ``calculate_gain(...)`` as torch's negative-slope argument: ~0.83 / ~0.82); ``"he"``:
        textbook He gains (sqrt(2 / (1 + a^2))).
      impl: ``"fast"`` (matmul formulation, the default on every backend) or ``"plain"``
        (XLA convolutions); both share one parameter tree.
      bn_momentum / bn_eps: BatchNorm (torch momentum 0.1 == flax 0.9; paper eps 1e-5).
    """

    unet_widths: tuple[int, ...] = (64, 128, 256, 512, 512)
    refiner_width: int = 32
    refiner_residual: bool = False
    enc_channels: tuple[int, int, int] = (32, 64, 32)
    embed: int = 512
    gru_hidden: int = 512
    n_actions: int = 3
    n_classes: int = 12
    class_input: ClassInput = "orig"
    init_gains: InitGains = "orig"
    impl: Impl = "fast"
    bn_momentum: float = 0.9
    bn_eps: float = 1e-5

    def replace(self, **kw: object) -> NetConfig:
        return dataclasses.replace(self, **kw)

    @property
    def gain_leaky(self) -> float:
        return ORIG_GAIN_LEAKY if self.init_gains == "orig" else HE_GAIN_LEAKY

    @property
    def gain_relu(self) -> float:
        return ORIG_GAIN_RELU if self.init_gains == "orig" else HE_GAIN_RELU


PRESETS: dict[str, NetConfig] = {
    "paper": NetConfig(),
    # Half-width separators and 256-wide controller: trains on a few CPU cores.
    "cpu": NetConfig(
        unet_widths=(32, 64, 128, 256, 256), refiner_width=32, enc_channels=(16, 32, 16),
        embed=256, gru_hidden=256,
    ),
    # Tiny widths for tests and smoke runs.
    "smoke": NetConfig(
        unet_widths=(8, 8, 16, 16, 16), refiner_width=8, enc_channels=(8, 8, 8), embed=16,
        gru_hidden=16,
    ),
}


def preset(name: str, **overrides: object) -> NetConfig:
    """A named preset (``paper``, ``cpu``, ``smoke``) with optional field overrides."""
    try:
        cfg = PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown net preset {name!r}; known: {sorted(PRESETS)}") from None
    return cfg.replace(**overrides) if overrides else cfg


def from_config(nets_cfg: object) -> NetConfig:
    """The :class:`NetConfig` a run's ``nets`` config section names (preset + options)."""
    return preset(
        nets_cfg.preset, impl=nets_cfg.impl, refiner_residual=nets_cfg.refiner_residual
    )
