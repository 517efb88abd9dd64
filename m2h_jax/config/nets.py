"""Network widths and options (:class:`NetConfig`, the `nets` config section); the width
presets ``paper``, ``cpu``, ``mini``, ``smoke`` (WIDTHS)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

from m2h_jax.constants import NUM_ACTIONS, NUM_CLASSES

ClassInput = Literal["orig", "one_hot"]
InitGains = Literal["orig", "he"]
MonoOutput = Literal["magnitude", "mask"]
Impl = Literal["auto", "fast", "plain"]
ConvTaps = Literal["auto", "smallest"]
Preset = Literal["paper", "cpu", "mini", "smoke"]


def torch_kaiming_gain(a: float) -> float:
    """Gain torch's ``kaiming_normal_(w, a)`` uses: ``sqrt(2 / (1 + a^2))`` (leaky_relu default)."""
    return math.sqrt(2.0 / (1.0 + a * a))


# **orig** calls kaiming_normal_(w, calculate_gain(...)), passing the *gain* as the negative slope
# ``a``; these are the effective gains that results in.
ORIG_GAIN_LEAKY = torch_kaiming_gain(math.sqrt(2.0 / (1.0 + 0.2**2)))  # U-Net encoder, ~0.827
ORIG_GAIN_RELU = torch_kaiming_gain(math.sqrt(2.0))  # decoder, f_R, E_*, ~0.816
HE_GAIN_RELU = math.sqrt(2.0)
HE_GAIN_LEAKY = math.sqrt(2.0 / (1.0 + 0.2**2))

WIDTHS: dict[str, dict] = {
    "paper": dict(unet_widths=(64, 128, 256, 512, 512), refiner_width=32,
                  enc_channels=(32, 64, 32), embed=512, gru_hidden=512),
    # Half-width separators and 256-wide controller: trains on a few CPU cores.
    "cpu": dict(unet_widths=(32, 64, 128, 256, 256), refiner_width=32,
                enc_channels=(16, 32, 16), embed=256, gru_hidden=256),
    # The cpu preset's separators with a quarter-width controller and f_R: the mini preset
    # (1 M env steps in about 30 min on 2 cores; docs/training.md, "Presets"). Quarter-width
    # U-Nets (16-128) ran 1.1x faster but left f_M below the mixture within 1 m of the target.
    "mini": dict(unet_widths=(32, 64, 128, 256, 256), refiner_width=16,
                 enc_channels=(8, 16, 8), embed=128, gru_hidden=128),
    # Tiny widths for tests and smoke runs.
    "smoke": dict(unet_widths=(8, 8, 16, 16, 16), refiner_width=8, enc_channels=(8, 8, 8),
                  embed=16, gru_hidden=16),
}  # fmt: skip
_FROM_PRESET = {"hash": "omit_preset"}  # hashed only where it differs from the preset's
_OMIT = {"hash": "omit_default"}


@dataclass(frozen=True)
class NetConfig:
    """Widths of every network and the choices the paper leaves open: the config's `nets`
    section and the static argument of every network (one class for both).

    `preset` names a row of WIDTHS (paper, cpu, mini, smoke); the width fields left unset (None) at
    construction take that row's values. A run's hash holds the preset, impl (``auto`` hashed
    as ``fast``) and refiner_residual, and only those other fields that differ from the
    preset's values (so existing run folders keep their names).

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
      mono_output: what f_M's U-Net outputs: ``"magnitude"``, M~ itself (**orig**), or
        ``"mask"``, a non-negative ratio mask on the ear-mean of |B~| (M~ = mask * mean-ear |B~|,
        the masking form f_B already uses): passing B~ through is then a constant mask.
      init_gains: ``"orig"``: the effective Kaiming-normal gains of the original code (it passes
        ``calculate_gain(...)`` as torch's negative-slope argument: ~0.83 / ~0.82); ``"he"``:
        textbook He gains (sqrt(2 / (1 + a^2))).
      impl: the convolution formulation: ``"fast"`` (matmuls and shifted sums, tuned for
        XLA:CPU), ``"plain"`` (XLA's own convolutions: cuDNN on GPU, the TPU's conv units) or
        ``"auto"`` (the default: decided by the backend, m2h_jax.nets.layers.choose_impl).
        All compute the same function and share one parameter tree. ``auto`` is hashed as
        ``fast`` (the default before it existed), so run folders do not depend on the device.
      conv_taps: how the encoders' (E_V, E_B, E_M) ``fast`` convolutions on mid-sized maps
        pick their form: ``"auto"`` by output size (m2h_jax.nets.layers.SCATTER_MIN_OUT_PIXELS),
        ``"smallest"`` also by the size of the intermediate (scatter where its product is
        smaller than gather's columns: E_B / E_M's first conv, 4x faster on XLA:CPU). The same
        function in another summation order, so a run's numbers move in their last bits; the
        mini preset sets it, the other presets keep ``auto`` and their recorded numbers.
      bn_momentum / bn_eps: BatchNorm (torch momentum 0.1 == flax 0.9; paper eps 1e-5).
    """

    preset: Preset = "cpu"  # the config's default; the command lines' presets set it
    impl: Impl = field(default="auto", metadata={"hash": "as", "values": {"auto": "fast"}})
    refiner_residual: bool = False
    unet_widths: tuple[int, ...] | None = field(default=None, metadata=_FROM_PRESET)
    refiner_width: int | None = field(default=None, metadata=_FROM_PRESET)
    enc_channels: tuple[int, int, int] | None = field(default=None, metadata=_FROM_PRESET)
    embed: int | None = field(default=None, metadata=_FROM_PRESET)
    gru_hidden: int | None = field(default=None, metadata=_FROM_PRESET)
    n_actions: int = field(default=NUM_ACTIONS, metadata=_OMIT)
    n_classes: int = field(default=NUM_CLASSES, metadata=_OMIT)
    class_input: ClassInput = field(default="orig", metadata=_OMIT)
    init_gains: InitGains = field(default="orig", metadata=_OMIT)
    mono_output: MonoOutput = field(default="magnitude", metadata=_OMIT)
    conv_taps: ConvTaps = field(default="auto", metadata=_OMIT)
    bn_momentum: float = field(default=0.9, metadata=_OMIT)
    bn_eps: float = field(default=1e-5, metadata=_OMIT)

    def __post_init__(self) -> None:
        for name, value in WIDTHS[self.preset].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)

    def preset_value(self, name: str):
        """The preset's value of a width field (what the hash leaves out)."""
        return WIDTHS[self.preset][name]

    def replace(self, **kw: object) -> NetConfig:
        return dataclasses.replace(self, **kw)

    @property
    def gain_leaky(self) -> float:
        return ORIG_GAIN_LEAKY if self.init_gains == "orig" else HE_GAIN_LEAKY

    @property
    def gain_relu(self) -> float:
        return ORIG_GAIN_RELU if self.init_gains == "orig" else HE_GAIN_RELU


def preset(name: str, **overrides: object) -> NetConfig:
    """A named preset (``paper``, ``cpu``, ``mini``, ``smoke``) with optional field overrides."""
    if name not in WIDTHS:
        raise KeyError(f"unknown net preset {name!r}; known: {sorted(WIDTHS)}")
    return NetConfig(preset=name, **overrides)  # type: ignore[arg-type]
