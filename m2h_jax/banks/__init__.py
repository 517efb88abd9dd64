"""Bank pytrees and their on-disk contract (DESIGN §10: the contract between bake and run).

* `banks.io`: the file format (versioned `.npz`, no pickle), atomic save, checksums, the
  `.verified` stamp, schema checks (`FieldSpec`, `check_specs`), `BankError`, padding helpers;
* one module per bank schema: `banks.scene` (SceneBank), `banks.sound` (SoundBank),
  `banks.acoustic` (AcousticBank), `banks.dense` (DenseRIRBank).

Every public name is re-exported here: import from `m2h_jax.banks`.
"""

from m2h_jax.banks.acoustic import (
    ACOUSTIC_SPECS,
    AcousticBank,
    acoustic_bank_from_arrays,
    load_acoustic_bank,
    save_acoustic_bank,
    validate_acoustic_arrays,
)
from m2h_jax.banks.dense import (
    DENSE_RIR_DTYPES,
    DENSE_RIR_KIND,
    DenseRIRBank,
    dense_rir_specs,
    load_dense_rir_bank,
    save_dense_rir_bank,
    validate_dense_rir_arrays,
)
from m2h_jax.banks.io import (
    SCHEMA_VERSION,
    BankError,
    FieldSpec,
    cache_state,
    cached_bank,
    check_specs,
    check_writable,
    load_bank,
    load_cached,
    read_bank_meta,
    require,
    save_bank,
    stack_padded,
)
from m2h_jax.banks.scene import (
    NUM_HEADINGS,
    SCENE_DEPTH_SPEC,
    SCENE_SPECS,
    SceneBank,
    load_scene_bank,
    save_scene_bank,
    scene_bank_from_arrays,
    select_scenes,
    validate_scene_arrays,
)
from m2h_jax.banks.sound import (
    CLIP_SAMPLES,
    NUM_SOUND_CLASSES,
    SOUND_POWER,
    SOUND_SPECS,
    SPLITS,
    SoundBank,
    load_sound_bank,
    save_sound_bank,
    sound_bank_from_arrays,
    validate_sound_arrays,
)

__all__ = [
    # io
    "SCHEMA_VERSION",
    "BankError",
    "FieldSpec",
    "cache_state",
    "cached_bank",
    "check_specs",
    "check_writable",
    "load_bank",
    "load_cached",
    "read_bank_meta",
    "require",
    "save_bank",
    "stack_padded",
    # scene
    "NUM_HEADINGS",
    "SCENE_DEPTH_SPEC",
    "SCENE_SPECS",
    "SceneBank",
    "load_scene_bank",
    "save_scene_bank",
    "scene_bank_from_arrays",
    "select_scenes",
    "validate_scene_arrays",
    # sound
    "CLIP_SAMPLES",
    "NUM_SOUND_CLASSES",
    "SOUND_POWER",
    "SOUND_SPECS",
    "SPLITS",
    "SoundBank",
    "load_sound_bank",
    "save_sound_bank",
    "sound_bank_from_arrays",
    "validate_sound_arrays",
    # acoustic
    "ACOUSTIC_SPECS",
    "AcousticBank",
    "acoustic_bank_from_arrays",
    "load_acoustic_bank",
    "save_acoustic_bank",
    "validate_acoustic_arrays",
    # dense
    "DENSE_RIR_DTYPES",
    "DENSE_RIR_KIND",
    "DenseRIRBank",
    "dense_rir_specs",
    "load_dense_rir_bank",
    "save_dense_rir_bank",
    "validate_dense_rir_arrays",
]
