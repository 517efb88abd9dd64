"""Bank pytrees and their on-disk contract: schema, atomic save, validated load.

A *bank* is a pytree of dense NumPy/JAX arrays that the jitted run half receives as an
argument (never closed over). On disk a bank is one `.npz` file (uncompressed zip, no pickle)
holding its arrays plus a `__meta__` JSON record with:

* `kind` (e.g. "scene_bank") and `schema_version`,
* `config_hash` of the config it was baked from,
* `checksum`: sha256 over every array's name, dtype, shape and bytes, so a tampered or
  partially overwritten file is refused,
* free-form metadata (scene names, class names, ...).

`load_bank` checks all of that plus each field's dtype and (symbolic) shape, then the bank's
own `validate` hook (index ranges, finiteness), and raises `BankError` naming the file and the
field. `save_bank` writes to a temporary file in the same folder and renames it, so an
interrupted bake never leaves a file that loads.

Hashing and scanning a multi-GB bank takes a minute or more on a CPU machine, and every
training or evaluation process loads its banks again. So a full check leaves a stamp beside
the file (`<file>.verified`: its size, mtime and inode, the schema, the fields checked); a
later load of the same, untouched file skips the checksums and value scans of those fields
and keeps the cheap checks (kind, schema, config hash, dtypes, shapes). Rewriting the file
changes its stat, so it is fully checked again; `verify="full"` always checks everything.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from flax import struct

SCHEMA_VERSION = 2
_EPOCH = (1980, 1, 1, 0, 0, 0)
NUM_HEADINGS = 4


class BankError(ValueError):
    """A bank file that cannot be used; the message names the file and the field."""


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """Expected dtype and shape of one bank array; shape entries are ints or symbol names."""

    dtype: str
    shape: tuple[int | str, ...]


# --------------------------------------------------------------------------------------------
# Generic file I/O
# --------------------------------------------------------------------------------------------


def _array_digest(name: str, a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{name}|{a.dtype.str}|{a.shape}|".encode())
    h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def _checksums(arrays: Mapping[str, np.ndarray]) -> dict[str, str]:
    """sha256 per array (so a partial load, e.g. without depth, still verifies what it reads)."""
    return {name: _array_digest(name, arrays[name]) for name in sorted(arrays)}


def save_bank(
    path: str | Path,
    kind: str,
    arrays: Mapping[str, np.ndarray],
    config_hash: str,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Atomically write `arrays` (+ metadata) as a versioned bank file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.ascontiguousarray(np.asarray(v)) for k, v in arrays.items()}
    record = {
        "kind": kind,
        "schema_version": SCHEMA_VERSION,
        "config_hash": config_hash,
        "checksums": _checksums(arrays),
        "meta": dict(meta or {}),
    }
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
                # Fixed timestamps: the same bank gives the same bytes (determinism tests).
                zf.writestr(zipfile.ZipInfo("__meta__.json", _EPOCH), json.dumps(record))
                for name, a in arrays.items():
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, a, allow_pickle=False)
                    zf.writestr(zipfile.ZipInfo(f"{name}.npy", _EPOCH), buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_bank_meta(path: str | Path) -> dict:
    """Read only the `__meta__` record of a bank file (cheap)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            return json.loads(zf.read("__meta__.json"))
    except FileNotFoundError:
        raise BankError(f"{path}: bank file not found") from None
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, OSError, EOFError) as e:
        raise BankError(
            f"{path}: not a valid bank file (truncated or corrupt: {e.__class__.__name__})"
        ) from None


def _stamp_path(path: Path) -> Path:
    return path.with_name(path.name + ".verified")


def _stat_key(path: Path) -> list[int]:
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ino]


def _verified_fields(path: Path) -> set[str]:
    """The fields a stamp vouches for: those fully checked in this very file (else none)."""
    try:
        stamp = json.loads(_stamp_path(path).read_text())
        if stamp.get("stat") == _stat_key(path) and stamp.get("schema_version") == SCHEMA_VERSION:
            return set(stamp.get("fields", ()))
    except (OSError, ValueError):
        pass
    return set()


def _write_stamp(path: Path, stat: list[int], fields: set[str]) -> None:
    """Record a full check (atomic; silently none where the folder is read-only)."""
    stamp = _stamp_path(path)
    tmp = stamp.with_name(f".{stamp.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(json.dumps({"stat": stat, "schema_version": SCHEMA_VERSION,
                                   "fields": sorted(fields)}))  # fmt: skip
        os.replace(tmp, stamp)
    except OSError:
        tmp.unlink(missing_ok=True)


def load_bank(
    path: str | Path,
    kind: str,
    specs: Mapping[str, FieldSpec],
    expected_hash: str | None = None,
    skip: tuple[str, ...] = (),
    validate: Callable[[dict[str, np.ndarray], str], Any] | None = None,
    verify: str = "stamp",
) -> tuple[dict[str, np.ndarray], dict]:
    """Load and check a bank file; return (arrays, record). Fields in `skip` are not read.

    `validate(arrays, where)` is the bank's own value check (ranges, finiteness, graph).
    `verify`: "stamp" skips the checksums and value scans (the finiteness part of the spec
    check, and `validate`) when a stamp shows that this untouched file was fully checked
    before, for every field read now; "full" always runs them. A full check writes the stamp.
    """
    if verify not in ("stamp", "full"):
        raise ValueError(f"load_bank: verify must be 'stamp' or 'full', got {verify!r}")
    path = Path(path)
    record = read_bank_meta(path)
    if record.get("kind") != kind:
        raise BankError(f"{path}: holds a {record.get('kind')!r}, expected a {kind!r}")
    if record.get("schema_version") != SCHEMA_VERSION:
        raise BankError(
            f"{path}: schema_version {record.get('schema_version')} != {SCHEMA_VERSION}; "
            "re-bake it (python -m m2h_jax.bake)"
        )
    if expected_hash is not None and record.get("config_hash") != expected_hash:
        raise BankError(
            f"{path}: baked from config {record.get('config_hash')}, expected {expected_hash}"
        )
    arrays: dict[str, np.ndarray] = {}
    try:
        stat = _stat_key(path)  # before reading: a rewrite meanwhile cannot get stamped
        with zipfile.ZipFile(path) as zf:
            names = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
            for field_name in specs:
                if field_name not in names:
                    raise BankError(f"{path}: field {field_name!r} is missing")
            for name in sorted(names - set(skip)):
                with zf.open(f"{name}.npy") as f:
                    arrays[name] = np.lib.format.read_array(
                        io.BytesIO(f.read()), allow_pickle=False
                    )
    except BankError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise BankError(
            f"{path}: not a valid bank file (truncated or corrupt: {e.__class__.__name__}: {e})"
        ) from None
    trusted = verify == "stamp" and set(arrays) <= _verified_fields(path)
    if not trusted:
        sums = record.get("checksums") or {}
        for name, a in arrays.items():
            if sums.get(name) != _array_digest(name, a):
                raise BankError(
                    f"{path}: field {name!r} checksum mismatch (file modified or damaged)"
                )
    check_specs(arrays, specs, str(path), values=not trusted)
    if not trusted:
        if validate is not None:
            validate(arrays, str(path))
        _write_stamp(path, stat, set(arrays) | _verified_fields(path))
    return arrays, record


def cached_bank(
    path: Path,
    kind: str,
    expected_hash: str,
    bake: Callable[[], tuple[Any, dict]],
    save: Callable[[Path, Any, str, dict], Any],
) -> Path:
    """`path` if it holds a `kind` bank of this schema baked from `expected_hash`; otherwise
    bake it (`bake() -> (bank, meta)`) and save it. Only the metadata is read here: the full
    validation happens when the bank is loaded for use."""
    path = Path(path)
    if path.exists():
        try:
            rec = read_bank_meta(path)
            if (rec.get("kind"), rec.get("schema_version"), rec.get("config_hash")) == (
                kind,
                SCHEMA_VERSION,
                expected_hash,
            ):
                return path
            print(
                f"re-baking {path}: stale (config {rec.get('config_hash')}, "
                f"schema {rec.get('schema_version')})"
            )
        except BankError as e:
            print(f"re-baking: {e}")
    bank, meta = bake()
    save(path, bank, expected_hash, meta)
    return path


def check_specs(
    arrays: Mapping[str, np.ndarray],
    specs: Mapping[str, FieldSpec],
    where: str,
    values: bool = True,
) -> dict[str, int]:
    """Check dtypes and symbolic shapes consistently across fields, and with `values` that
    float fields are finite; return the symbol sizes."""
    dims: dict[str, int] = {}
    for name, spec in specs.items():
        if name not in arrays:
            raise BankError(f"{where}: field {name!r} is missing")
        a = arrays[name]
        if np.dtype(a.dtype) != np.dtype(spec.dtype):
            raise BankError(f"{where}: field {name!r} has dtype {a.dtype}, expected {spec.dtype}")
        if a.ndim != len(spec.shape):
            raise BankError(
                f"{where}: field {name!r} has shape {a.shape}, expected rank {len(spec.shape)} "
                f"{spec.shape}"
            )
        for axis, (n, want) in enumerate(zip(a.shape, spec.shape)):
            if isinstance(want, int):
                ok = n == want
            else:
                ok = dims.setdefault(want, n) == n
            if not ok:
                expect = want if isinstance(want, int) else f"{want}={dims[want]}"
                raise BankError(
                    f"{where}: field {name!r} axis {axis} has size {n}, expected {expect}"
                )
        if values and np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            raise BankError(f"{where}: field {name!r} holds non-finite values")
    return dims


def require(cond: bool, where: str, field_name: str, msg: str) -> None:
    if not cond:
        raise BankError(f"{where}: field {field_name!r} {msg}")


# --------------------------------------------------------------------------------------------
# SceneBank: the baked world (DESIGN §2)
# --------------------------------------------------------------------------------------------

# Symbols: S scenes, N max nodes, Hh image height, Ww image width, E max wall pieces,
# B max boxes, R max rooms, D max doorways.
SCENE_SPECS: dict[str, FieldSpec] = {
    "num_nodes": FieldSpec("int32", ("S",)),
    "node_mask": FieldSpec("bool", ("S", "N")),
    "node_xy": FieldSpec("float32", ("S", "N", 2)),
    "node_room": FieldSpec("int32", ("S", "N")),
    "next_node": FieldSpec("int32", ("S", "N", NUM_HEADINGS)),
    "geodesic": FieldSpec("float32", ("S", "N", "N")),
    "rgb": FieldSpec("uint8", ("S", "N", NUM_HEADINGS, "Hh", "Ww", 3)),
    "footprint": FieldSpec("float32", ("S", 2)),
    "wall_height": FieldSpec("float32", ("S",)),
    "walls": FieldSpec("float32", ("S", "E", 7)),
    "wall_material": FieldSpec("int32", ("S", "E")),
    "wall_mask": FieldSpec("bool", ("S", "E")),
    "boxes": FieldSpec("float32", ("S", "B", 6)),
    "box_material": FieldSpec("int32", ("S", "B")),
    "box_kind": FieldSpec("int32", ("S", "B")),
    "box_mask": FieldSpec("bool", ("S", "B")),
    "rooms": FieldSpec("float32", ("S", "R", 4)),
    "room_mask": FieldSpec("bool", ("S", "R")),
    "room_material": FieldSpec("int32", ("S", "R")),
    "doors": FieldSpec("float32", ("S", "D", 5)),
    "door_mask": FieldSpec("bool", ("S", "D")),
}
SCENE_DEPTH_SPEC = FieldSpec("float32", ("S", "N", NUM_HEADINGS, "Hh", "Ww"))


@struct.dataclass
class SceneBank:
    """Dense arrays for S scenes padded to N nodes (DESIGN §2).

    Headings h = 0..3 face +x, +y, -x, -y (counter-clockwise; TurnLeft is h+1 mod 4).
    Padded nodes have `node_mask` False, `next_node` pointing to themselves and geodesic -1.

    Fields:
      num_nodes [S]            valid nodes per scene (valid nodes are 0..num_nodes-1)
      node_mask [S,N]          True for valid nodes
      node_xy [S,N,2]          node position (m) in the scene frame (x east, y north)
      node_room [S,N]          index of the room holding the node (-1 padded)
      next_node [S,N,4]        MoveForward target per heading (self when blocked)
      geodesic [S,N,N]         all-pairs geodesic distance (m); -1 for padded pairs
      rgb [S,N,4,Hh,Ww,3]      egocentric RGB per (node, heading), uint8
      depth [S,N,4,Hh,Ww]      planar depth (m), float32 (optional; None when not stored)
      footprint [S,2]          apartment size (m)
      wall_height [S]          floor-to-ceiling height (m)
      walls [S,E,7]            vertical wall pieces: x0,y0,x1,y1 (centre line), z0,z1, thickness
      wall_material [S,E]      material id per wall piece (world.materials)
      boxes [S,B,6]            axis-aligned furniture/column boxes: xmin,ymin,zmin,xmax,ymax,zmax
      box_material, box_kind   material id and furniture kind per box
      rooms [S,R,4]            room rectangles xmin,ymin,xmax,ymax
      room_material [S,R]      floor material id per room
      doors [S,D,5]            doorways: x0,y0,x1,y1 (opening along the wall), height
    """

    num_nodes: Any
    node_mask: Any
    node_xy: Any
    node_room: Any
    next_node: Any
    geodesic: Any
    rgb: Any
    depth: Any
    footprint: Any
    wall_height: Any
    walls: Any
    wall_material: Any
    wall_mask: Any
    boxes: Any
    box_material: Any
    box_kind: Any
    box_mask: Any
    rooms: Any
    room_mask: Any
    room_material: Any
    doors: Any
    door_mask: Any

    @property
    def num_scenes(self) -> int:
        return int(self.num_nodes.shape[0])

    @property
    def max_nodes(self) -> int:
        return int(self.node_mask.shape[1])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}
        if self.depth is None:
            del out["depth"]
        return out


def validate_scene_arrays(a: Mapping[str, np.ndarray], where: str) -> None:
    """Shapes, dtypes, index ranges and graph consistency of SceneBank arrays."""
    specs = dict(SCENE_SPECS)
    if "depth" in a:
        specs["depth"] = SCENE_DEPTH_SPEC
    dims = check_specs(a, specs, where)
    n_max = dims["N"]
    num = a["num_nodes"]
    require(
        bool(np.all((num >= 2) & (num <= n_max))), where, "num_nodes", f"must be in [2, {n_max}]"
    )
    idx = np.arange(n_max)[None, :]
    require(
        bool(np.array_equal(a["node_mask"], idx < num[:, None])),
        where,
        "node_mask",
        "must be True exactly for nodes 0..num_nodes-1",
    )
    nxt = a["next_node"]
    require(
        bool(np.all((nxt >= 0) & (nxt < n_max))),
        where,
        "next_node",
        f"indices must be in [0, {n_max})",
    )
    mask = a["node_mask"]
    tgt_valid = np.take_along_axis(mask, nxt.reshape(len(num), -1), axis=1).reshape(nxt.shape)
    require(
        bool(np.all(tgt_valid[mask])),
        where,
        "next_node",
        "points from a valid node to a padded node",
    )
    self_idx = np.broadcast_to(idx[..., None], nxt.shape)
    require(
        bool(np.all(nxt[~mask] == self_idx[~mask])),
        where,
        "next_node",
        "padded nodes must point to themselves",
    )
    geo = a["geodesic"]
    pair = mask[:, :, None] & mask[:, None, :]
    require(bool(np.all(geo[pair] >= 0)), where, "geodesic", "valid pairs must be >= 0 (connected)")
    require(bool(np.all(geo[~pair] == -1)), where, "geodesic", "padded pairs must be -1")
    require(bool(np.all(a["rgb"][~mask] == 0)), where, "rgb", "padded nodes must be black")
    if "depth" in a:
        require(bool(np.all(a["depth"] >= 0)), where, "depth", "must be >= 0")
    room = a["node_room"]
    r_max = a["rooms"].shape[1]
    require(
        bool(np.all((room[mask] >= 0) & (room[mask] < r_max)) and np.all(room[~mask] == -1)),
        where,
        "node_room",
        f"must be in [0, {r_max}) for valid nodes and -1 for padded ones",
    )
    for name in ("wall_material", "box_material", "box_kind", "room_material"):
        require(bool(np.all(a[name] >= 0)), where, name, "ids must be >= 0")


def scene_bank_from_arrays(a: Mapping[str, np.ndarray]) -> SceneBank:
    kw = {f.name: a.get(f.name) for f in dataclasses.fields(SceneBank)}
    return SceneBank(**kw)


def save_scene_bank(
    path: str | Path, bank: SceneBank, config_hash: str, meta: Mapping[str, Any] | None = None
) -> Path:
    arrays = bank.arrays()
    validate_scene_arrays(arrays, str(path))
    return save_bank(path, "scene_bank", arrays, config_hash, meta)


def load_scene_bank(
    path: str | Path, expected_hash: str | None = None, with_depth: bool = True
) -> tuple[SceneBank, dict]:
    """Load a SceneBank file; returns (bank, record) where record['meta'] has scene names.

    `with_depth=False` skips reading the depth images (the agent sees RGB only).
    """
    skip = () if with_depth else ("depth",)
    arrays, record = load_bank(path, "scene_bank", SCENE_SPECS, expected_hash, skip=skip,
                               validate=validate_scene_arrays)  # fmt: skip
    return scene_bank_from_arrays(arrays), record


def select_scenes(bank: Any, idx: Any, specs: Mapping[str, FieldSpec]) -> Any:
    """The sub-bank of scenes `idx` (a list of indices): fields whose spec starts with the
    scene axis "S" are indexed, scene-independent tables (e.g. HRTFs) are kept whole."""
    idx = np.asarray(idx)
    out = {}
    for f in dataclasses.fields(bank):
        v = getattr(bank, f.name)
        spec = specs.get(f.name) or (SCENE_DEPTH_SPEC if f.name == "depth" else None)
        out[f.name] = (
            v[idx] if v is not None and spec is not None and spec.shape[:1] == ("S",) else v
        )
    return type(bank)(**out)


def stack_padded(items: list[np.ndarray], pad_axes: tuple[int, ...], fill: Any = 0) -> np.ndarray:
    """Stack arrays along a new axis 0, padding the given axes to their max size with `fill`."""
    shape = list(items[0].shape)
    for ax in pad_axes:
        shape[ax] = max(it.shape[ax] for it in items)
    out = np.full((len(items), *shape), fill, dtype=items[0].dtype)
    for i, it in enumerate(items):
        out[(i, *tuple(slice(0, n) for n in it.shape))] = it
    return out


# --------------------------------------------------------------------------------------------
# SoundBank: 1-s monaural clips (DESIGN §4)
# --------------------------------------------------------------------------------------------

SPLITS = ("train", "val", "test")
CLIP_SAMPLES = 16000
SOUND_SPECS: dict[str, FieldSpec] = {
    "clips": FieldSpec("float32", ("n", CLIP_SAMPLES)),
    "label": FieldSpec("int32", ("n",)),
    "split": FieldSpec("int32", ("n",)),
    "recording": FieldSpec("int32", ("n",)),
}


@struct.dataclass
class SoundBank:
    """1-s, 16 kHz monaural clips with class labels, split ids and source-recording ids.

    Classes (orig): speakers 0..9, music 10, background 11. `split` indexes SPLITS
    (0 train, 1 val, 2 test); unheard splits share no `recording` with each other.
    """

    clips: Any  # [n, 16000] float32, average power 1.2
    label: Any  # [n] int32
    split: Any  # [n] int32
    recording: Any  # [n] int32

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}


NUM_SOUND_CLASSES = 12  # speakers 0..9, music 10, background 11 (orig)
SOUND_POWER = 1.2  # average power of every clip (orig)


def validate_sound_arrays(
    a: Mapping[str, np.ndarray], where: str, power: float = SOUND_POWER
) -> None:
    """Shapes, dtypes, label/split ranges, finiteness, per-clip power and split disjointness.

    (The cut rule -- clip power above its recording's -- needs the recordings and is checked
    where they exist, in the sounds tests.)
    """
    dims = check_specs(a, SOUND_SPECS, where)
    require(dims["n"] >= 1, where, "clips", "must hold at least one clip")
    label, split, rec = a["label"], a["split"], a["recording"]
    require(
        bool(np.all((label >= 0) & (label < NUM_SOUND_CLASSES))),
        where,
        "label",
        f"must be in [0, {NUM_SOUND_CLASSES})",
    )
    require(bool(np.all((split >= 0) & (split < len(SPLITS)))), where, "split", "must be 0, 1 or 2")
    require(bool(np.all(rec >= 0)), where, "recording", "ids must be >= 0")
    clip_power = np.mean(np.square(a["clips"], dtype=np.float64), axis=1)
    bad = np.flatnonzero(np.abs(clip_power - power) > 1e-3 * power)
    require(
        len(bad) == 0,
        where,
        "clips",
        f"must each have average power {power} (clip {bad[:1].tolist()} has "
        f"{clip_power[bad[:1]].tolist()})",
    )
    # Unheard splits: a source recording contributes to one split (and one class) only.
    order = np.argsort(rec, kind="stable")
    r, s, lab = rec[order], split[order], label[order]
    same = r[1:] == r[:-1]
    require(
        not bool(np.any(same & (s[1:] != s[:-1]))),
        where,
        "split",
        "a recording contributes clips to two splits",
    )
    require(
        not bool(np.any(same & (lab[1:] != lab[:-1]))),
        where,
        "label",
        "a recording is labelled with two classes",
    )


def sound_bank_from_arrays(a: Mapping[str, np.ndarray]) -> SoundBank:
    return SoundBank(**{f.name: a[f.name] for f in dataclasses.fields(SoundBank)})


def save_sound_bank(
    path: str | Path,
    bank: SoundBank | Mapping[str, np.ndarray],
    config_hash: str,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    arrays = bank.arrays() if isinstance(bank, SoundBank) else dict(bank)
    power = float((meta or {}).get("power", SOUND_POWER))
    validate_sound_arrays(arrays, str(path), power)
    return save_bank(path, "sound_bank", arrays, config_hash, meta)


def load_sound_bank(path: str | Path, expected_hash: str | None = None) -> tuple[SoundBank, dict]:
    """Load a SoundBank file; returns (bank, record); record['meta'] names classes/recordings."""
    power = float(read_bank_meta(path).get("meta", {}).get("power", SOUND_POWER))
    arrays, record = load_bank(path, "sound_bank", SOUND_SPECS, expected_hash,
                               validate=lambda a, where: validate_sound_arrays(a, where, power))
    return sound_bank_from_arrays(arrays), record


# --------------------------------------------------------------------------------------------
# AcousticBank: baked path tables and late tails (DESIGN §3)
# --------------------------------------------------------------------------------------------

# Symbols: S scenes, N max nodes, P paths per pair, Bd octave bands, R max rooms, F rfft bins,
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


def validate_acoustic_arrays(a: Mapping[str, np.ndarray], where: str) -> None:
    """Shapes, dtypes, finiteness and index ranges of AcousticBank arrays."""
    dims = check_specs(a, ACOUSTIC_SPECS, where)
    for name in ("path_gain", "late_energy", "room_rt60", "hrtf_gain"):
        require(bool(np.all(a[name] >= 0)), where, name, "must be >= 0")
    require(
        bool(np.all(a["path_gain"][~a["path_mask"]] == 0)),
        where,
        "path_gain",
        "must be 0 where path_mask is False",
    )
    require(
        bool(np.all(a["path_delay"] >= 0) and np.all(a["late_onset"] >= 0)),
        where,
        "path_delay",
        "delays and onsets must be >= 0",
    )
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


def acoustic_bank_from_arrays(a: Mapping[str, np.ndarray]) -> AcousticBank:
    return AcousticBank(**{f.name: a[f.name] for f in dataclasses.fields(AcousticBank)})


def save_acoustic_bank(
    path: str | Path, bank: AcousticBank, config_hash: str, meta: Mapping[str, Any] | None = None
) -> Path:
    arrays = bank.arrays()
    validate_acoustic_arrays(arrays, str(path))
    return save_bank(path, "acoustic_bank", arrays, config_hash, meta)


def load_acoustic_bank(
    path: str | Path, expected_hash: str | None = None
) -> tuple[AcousticBank, dict]:
    """Load an AcousticBank file; returns (bank, record)."""
    arrays, record = load_bank(path, "acoustic_bank", ACOUSTIC_SPECS, expected_hash,
                               validate=validate_acoustic_arrays)  # fmt: skip
    return acoustic_bank_from_arrays(arrays), record


# --------------------------------------------------------------------------------------------
# DenseRIRBank persistence (SoundSpaces importer, issue 9). Owner: world/importers/soundspaces.
# --------------------------------------------------------------------------------------------

DENSE_RIR_KIND = "dense_rir_bank"
DENSE_RIR_DTYPES = ("float16", "float32")


def dense_rir_specs(dtype: str) -> dict[str, FieldSpec]:
    """rir [S,N,4,N,2,L] (scene, receiver, heading, source, ear 0 = left, t) + node_mask [S,N]."""
    return {
        "rir": FieldSpec(dtype, ("S", "N", NUM_HEADINGS, "N", 2, "L")),
        "node_mask": FieldSpec("bool", ("S", "N")),
    }


def validate_dense_rir_arrays(a: Mapping[str, np.ndarray], where: str) -> None:
    """Storage dtype, shapes, finiteness, and silence on padded receivers/sources."""
    dtype = str(np.asarray(a["rir"]).dtype) if "rir" in a else DENSE_RIR_DTYPES[0]
    require(dtype in DENSE_RIR_DTYPES, where, "rir", f"dtype {dtype} not in {DENSE_RIR_DTYPES}")
    check_specs(a, dense_rir_specs(dtype), where)
    rir, mask = a["rir"], a["node_mask"]
    require(bool(np.all(mask[:, 0])), where, "node_mask", "every scene needs node 0")
    for s in range(mask.shape[0]):
        pad = ~mask[s]
        if not pad.any():  # per-scene files have no padding: skip the scan
            continue
        ok = not (np.any(rir[s][pad]) or np.any(rir[s][:, :, pad]))
        require(ok, where, "rir", f"scene {s}: padded nodes must hold silence")


def save_dense_rir_bank(
    path: str | Path,
    rir: np.ndarray,
    node_mask: np.ndarray,
    config_hash: str,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    arrays = {"rir": np.asarray(rir), "node_mask": np.asarray(node_mask, bool)}
    validate_dense_rir_arrays(arrays, str(path))
    meta = {**dict(meta or {}), "rir_dtype": str(arrays["rir"].dtype)}
    return save_bank(path, DENSE_RIR_KIND, arrays, config_hash, meta)


def load_dense_rir_bank(
    path: str | Path, expected_hash: str | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """Load a dense RIR bank file -> ({'rir', 'node_mask'}, record); wrap the rir array in
    `acoustics.dense.DenseRIRBank` for the env."""
    dtype = str(read_bank_meta(path).get("meta", {}).get("rir_dtype", "float32"))
    if dtype not in DENSE_RIR_DTYPES:
        raise BankError(f"{path}: field 'rir' has dtype {dtype}, expected {DENSE_RIR_DTYPES}")
    arrays, record = load_bank(path, DENSE_RIR_KIND, dense_rir_specs(dtype), expected_hash,
                               validate=validate_dense_rir_arrays)  # fmt: skip
    return arrays, record
