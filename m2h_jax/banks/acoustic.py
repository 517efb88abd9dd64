"""AcousticBank: baked path tables and late tails (DESIGN §3) -- schema, validation, save / load."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from flax import struct

from m2h_jax.banks.io import (
    BankError,
    FieldSpec,
    check_specs,
    load_bank,
    nonneg_max,
    read_bank_meta,
    require,
    save_bank,
)

# Ha/He HRTF grid (azimuth, elevation), Q fractional-delay phases (+1), L FIR taps.
ACOUSTIC_SPECS: dict[str, FieldSpec] = {
    "path_delay": FieldSpec("float32", ("S", "N", "N", "P")),
    "path_gain": FieldSpec("float16", ("S", "N", "N", "P", "Bd")),
    "path_dir": FieldSpec("float16", ("S", "N", "N", "P", 2)),
    "path_mask": FieldSpec("bool", ("S", "N", "N", "P")),
    "late_energy": FieldSpec("float16", ("S", "N", "N", "Bd")),
    "late_onset": FieldSpec("float32", ("S", "N", "N")),
    "node_room": FieldSpec("int32", ("S", "N")),
    "room_rt60": FieldSpec("float32", ("S", "R", "Bd")),
    "tail_spec": FieldSpec("complex64", ("S", "R", 2, "F")),
    "hrtf_gain": FieldSpec("float32", ("Ha", "He", 2, "Bd")),
    "hrtf_delay": FieldSpec("float32", ("Ha", "He", 2)),
    "band_kernels": FieldSpec("float32", ("Q", "Bd", "L")),
    "bin_weights": FieldSpec("float32", ("Bd", "F")),
}


@struct.dataclass
class AcousticBank:
    """Per-scene acoustic path tables for every (receiver node, source node) pair (DESIGN §3).

    The run-time synth (m2h_jax.acoustics.synth) renders binaural RIRs from it inside jit.
    Fields:
      path_delay [S,N,N,P]     arrival time of each path at the head centre (samples @16 kHz)
      path_gain [S,N,N,P,Bd]   amplitude per octave band (125 Hz..8 kHz), 1/r-normalized
      path_dir [S,N,N,P,2]     world-frame azimuth (counter-clockwise from +x) and elevation of
                               arrival (rad)
      path_mask [S,N,N,P]      valid paths (padding and padded nodes False)
      late_energy [S,N,N,Bd]   energy of the late reverberant tail per band
      late_onset [S,N,N]       tail start (samples)
      node_room [S,N]          receiving room of each node (0 for padded nodes)
      room_rt60 [S,R,Bd]       Eyring RT60 per room and band (s; 0 for padded rooms)
      tail_spec [S,R,2,F]      rfft of unit-energy binaural noise tails per room
      hrtf_gain [Ha,He,2,Bd]   HRTF octave-band gain per head-frame direction and ear (0 left)
      hrtf_delay [Ha,He,2]     HRTF ear delay relative to the head centre (samples)
      band_kernels [Q,Bd,L]    band crossover FIRs per fractional-delay phase
      bin_weights [Bd,F]       octave crossover weights per rfft bin (sum over bands = 1)
    """

    path_delay: Any
    path_gain: Any
    path_dir: Any
    path_mask: Any
    late_energy: Any
    late_onset: Any
    node_room: Any
    room_rt60: Any
    tail_spec: Any
    hrtf_gain: Any
    hrtf_delay: Any
    band_kernels: Any
    bin_weights: Any

    @property
    def num_scenes(self) -> int:
        return int(self.path_delay.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}


@dataclasses.dataclass(frozen=True)
class PathLimits:
    """What the bake can produce, from its acoustics config (the bank's `meta.config`): no
    path longer than (max(max_order, 1) + 1) legs across the scene's box (image sources of
    max_order reflections, or a first-order diffraction), no gain above 1 / min_distance."""

    speed_of_sound: float = 343.0
    sample_rate: int = 16000
    rir_length: int = 16000
    max_order: int = 2
    min_distance: float = 0.5

    def max_delay(self, diagonal: np.ndarray | float) -> np.ndarray:
        """Longest path delay (samples) in scenes whose box has this diagonal (m)."""
        legs = max(self.max_order, 1) + 1
        return np.asarray(legs * np.asarray(diagonal) / self.speed_of_sound * self.sample_rate)


def path_limits(meta: Mapping[str, Any], where: str) -> PathLimits:
    """PathLimits of a bank's metadata (defaults for what it does not record)."""
    cfg = meta.get("config") if isinstance(meta, Mapping) else None
    cfg = cfg if isinstance(cfg, Mapping) else {}
    kw = {}
    for f in dataclasses.fields(PathLimits):
        v = cfg.get(f.name, f.default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
            raise BankError(f"{where}: meta.config.{f.name} is {v!r}, expected a positive number")
        kw[f.name] = type(f.default)(v)
    return PathLimits(**kw)


def validate_acoustic_arrays(
    a: Mapping[str, np.ndarray],
    where: str,
    limits: PathLimits | None = None,
    diagonal: np.ndarray | None = None,
) -> None:
    """Shapes, dtypes, finiteness, index ranges and physical bounds of AcousticBank arrays:
    delays within the RIR (and, given each scene's box `diagonal` [S] in m, within what
    paths across that box take), gains at most 1 / min_distance (`limits`)."""
    lim = limits or PathLimits()
    dims = check_specs(a, ACOUSTIC_SPECS, where)
    top = {}
    for name in ("path_gain", "late_energy", "room_rt60", "hrtf_gain", "path_delay", "late_onset"):
        top[name] = nonneg_max(a[name])
        require(top[name] is not None, where, name, "must be >= 0")
    require(
        bool(np.all(a["path_gain"][~a["path_mask"]] == 0)),
        where,
        "path_gain",
        "must be 0 where path_mask is False",
    )
    # 1% slack: float16 gains, float32 delays.
    g_max = 1.0 / lim.min_distance
    require(top["path_gain"] <= 1.01 * g_max, where, "path_gain",
            f"reaches {top['path_gain']:.3g}, above 1 / min_distance = {g_max:.3g}")  # fmt: skip
    for name in ("path_delay", "late_onset"):
        rir = lim.rir_length
        require(top[name] < rir, where, name,
                f"reaches {top[name]:.3g} samples, beyond the {rir}-sample RIR")  # fmt: skip
    if diagonal is not None:
        require(len(diagonal) == dims["S"], where, "path_delay",
                f"holds {dims['S']} scenes, its scene bank {len(diagonal)}")  # fmt: skip
        bound = lim.max_delay(diagonal) * 1.01 + 1
        d = np.where(a["path_mask"], a["path_delay"], 0).reshape(len(bound), -1).max(axis=1)
        bad = np.flatnonzero(d > bound)
        first = bad[:1]
        require(len(bad) == 0, where, "path_delay",
                f"scene {first.tolist()} reaches {d[first].tolist()} samples, beyond the "
                f"{bound[first].round(1).tolist()} paths across its box can take")  # fmt: skip
    room = a["node_room"]
    require(
        bool(np.all((room >= 0) & (room < dims["R"]))),
        where,
        "node_room",
        f"must be in [0, {dims['R']})",
    )
    require(
        bool(np.all(np.isfinite(a["tail_spec"].view(np.float32)))),
        where,
        "tail_spec",
        "holds non-finite values",
    )
    require(
        bool(np.allclose(a["bin_weights"].sum(0), 1.0, atol=1e-4)),
        where,
        "bin_weights",
        "must sum to 1 over bands at every bin",
    )


def scene_diagonals(scenes: Any) -> np.ndarray:
    """Each scene's box diagonal (m): footprint and wall height of a SceneBank."""
    fp = np.asarray(scenes.footprint, np.float64)
    h = np.asarray(scenes.wall_height, np.float64)
    return np.sqrt(np.sum(fp**2, axis=-1) + h**2)


def acoustic_bank_from_arrays(a: Mapping[str, np.ndarray]) -> AcousticBank:
    return AcousticBank(**{f.name: a[f.name] for f in dataclasses.fields(AcousticBank)})


def save_acoustic_bank(
    path: str | Path, bank: AcousticBank, config_hash: str, meta: Mapping[str, Any] | None = None
) -> Path:
    arrays = bank.arrays()
    validate_acoustic_arrays(arrays, str(path), path_limits(meta or {}, str(path)))
    return save_bank(path, "acoustic_bank", arrays, config_hash, meta)


def load_acoustic_bank(
    path: str | Path, expected_hash: str | None = None, scenes: Any = None
) -> tuple[AcousticBank, dict]:
    """Load an AcousticBank file; returns (bank, record). Given the SceneBank it was baked
    for (`scenes`), path delays are also checked against each scene's size."""
    limits = path_limits(read_bank_meta(path).get("meta", {}), str(path))
    diagonal = None if scenes is None else scene_diagonals(scenes)
    arrays, record = load_bank(path, "acoustic_bank", ACOUSTIC_SPECS, expected_hash,
                               validate=lambda a, where: validate_acoustic_arrays(
                                   a, where, limits, diagonal))  # fmt: skip
    return acoustic_bank_from_arrays(arrays), record
