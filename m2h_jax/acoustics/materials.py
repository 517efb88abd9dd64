"""Octave-band acoustic data of the world's materials (bake half).

Bands: the seven octave bands 125 Hz .. 8 kHz (`BAND_CENTERS`); at 16 kHz sampling the 8 kHz
band is the half band below Nyquist.

Absorption coefficients (random-incidence, energy) are copied from the table that
pyroomacoustics ships in `data/materials.json`, which in turn is taken from
M. Vorländer, *Auralization: Fundamentals of Acoustics, Modelling, Simulation, Algorithms and
Acoustic Virtual Reality*, Springer 2008, Appendix "Table of absorption coefficients".
Rows that stop at 4 kHz are extended to 8 kHz with their 4 kHz value (as pyroomacoustics does
when it interpolates). pyroomacoustics itself is only a test dependency.

Air absorption: energy attenuation constants m (1/m) at 20 °C, 50-70 % relative humidity,
from the same source (pyroomacoustics `parameters.air_absorption_table`, Vorländer 2008, after
ISO 9613-1). A path of length d is attenuated by exp(-m d / 2) in amplitude, and the Eyring
equivalent absorption area gains the term 4 m V.

Transmission loss (dB per band) for the direct sound through a wall piece or an obstructing
box:
* interior gypsum partition and wooden door/lintel: the values quoted in DESIGN §3
  (a single-stud 12.7 mm gypsum partition of about STC 33 and a hollow-core wood door of
  about STC 20, the usual laboratory figures for such elements, cf. M. Long, *Architectural
  Acoustics*, Elsevier 2006, ch. 9); 8 kHz repeats the 4 kHz value;
* heavy homogeneous elements (exterior brick, concrete column, glass, stone, wood furniture):
  the field-incidence mass law TL = 20 log10(m'' f) - 47 dB (Long 2006, ch. 9) with surface
  mass m'' in kg/m^2, capped at 60 dB (flanking limit) and, for
  glass, at its coincidence plateau (~30 dB for 4 mm panes);
* upholstered furniture (fabric): a soft porous obstacle, a few dB rising with frequency.
"""

from __future__ import annotations

import numpy as np

from m2h_jax.world.materials import MATERIALS

BAND_CENTERS = np.array([125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0])
NUM_BANDS = len(BAND_CENTERS)

# Vorländer (2008) absorption rows, as shipped in pyroomacoustics materials.json.
VORLANDER: dict[str, tuple[float, ...]] = {
    "hard_surface": (0.02, 0.02, 0.03, 0.03, 0.04, 0.05, 0.05),
    "brick_wall_rough": (0.03, 0.03, 0.03, 0.04, 0.05, 0.07, 0.07),
    "rough_concrete": (0.02, 0.03, 0.03, 0.03, 0.04, 0.07, 0.07),
    "ceramic_tiles": (0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02),
    "marble_floor": (0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02),
    "plasterboard": (0.15, 0.10, 0.06, 0.04, 0.04, 0.05, 0.05),
    "wooden_lining": (0.27, 0.23, 0.22, 0.15, 0.10, 0.07, 0.06),
    "glass_window": (0.10, 0.05, 0.04, 0.03, 0.03, 0.03, 0.03),
    "wood_16mm": (0.18, 0.12, 0.10, 0.09, 0.08, 0.07, 0.07),
    "wooden_door": (0.14, 0.10, 0.06, 0.08, 0.10, 0.10, 0.10),
    "audience_floor": (0.09, 0.06, 0.05, 0.05, 0.05, 0.04, 0.04),
    "carpet_6mm_closed_cell_foam": (0.03, 0.09, 0.25, 0.31, 0.33, 0.44, 0.44),
    "chairs_upholstered_cloth": (0.44, 0.60, 0.77, 0.89, 0.82, 0.70, 0.70),
    "ceiling_plasterboard": (0.20, 0.15, 0.10, 0.08, 0.04, 0.02, 0.02),
    "ceiling_fissured_tile": (0.49, 0.53, 0.53, 0.75, 0.92, 0.99, 0.99),
}

# World material -> Vorländer row (SoundSpaces used gypsum/carpet/acoustic tile/wood/glass).
MATERIAL_ABSORPTION_ROW: dict[str, str] = {
    "wall_gypsum": "plasterboard",
    "wall_exterior": "brick_wall_rough",
    "floor_wood": "audience_floor",  # parquet: 2 layers of wood on sleepers over concrete
    "floor_carpet": "carpet_6mm_closed_cell_foam",
    "floor_tile": "ceramic_tiles",
    "ceiling_tile": "ceiling_fissured_tile",
    "door_frame": "wooden_door",
    "glass": "glass_window",
    "fabric": "chairs_upholstered_cloth",
    "wood": "wood_16mm",
    "stone": "marble_floor",
    "concrete": "rough_concrete",
}

# Ceilings are not stored per surface in the scene bank: the config names the row
# (plasterboard by default: a typical apartment; "ceiling_fissured_tile" is SoundSpaces' tile).
CEILING_ROWS = ("ceiling_plasterboard", "ceiling_fissured_tile", "plasterboard", "hard_surface")

AIR_ABSORPTION_20C_50_70 = np.array([0.1, 0.3, 0.6, 1.0, 1.7, 4.1, 13.5]) * 1e-3


def mass_law_tl(surface_mass: float, cap: float = 60.0) -> np.ndarray:
    """Field-incidence mass law TL = 20 log10(m'' f) - 47 dB, capped (Long 2006, ch. 9)."""
    return np.minimum(20.0 * np.log10(surface_mass * BAND_CENTERS) - 47.0, cap)


_GYPSUM_TL = np.array([17.0, 31.0, 33.0, 40.0, 38.0, 36.0, 36.0])
_DOOR_TL = np.array([14.0, 19.0, 23.0, 18.0, 17.0, 21.0, 21.0])
TRANSMISSION_LOSS_DB: dict[str, np.ndarray] = {
    "wall_gypsum": _GYPSUM_TL,
    "wall_exterior": mass_law_tl(450.0),  # 250 mm plastered brick
    "floor_wood": np.full(NUM_BANDS, 60.0),  # floors are never crossed
    "floor_carpet": np.full(NUM_BANDS, 60.0),
    "floor_tile": np.full(NUM_BANDS, 60.0),
    "ceiling_tile": np.full(NUM_BANDS, 60.0),
    "door_frame": _DOOR_TL,
    "glass": mass_law_tl(10.0, cap=30.0),  # 4 mm pane, coincidence plateau ~30 dB
    "fabric": np.array([1.0, 2.0, 3.0, 5.0, 7.0, 9.0, 10.0]),
    "wood": mass_law_tl(25.0, cap=40.0),  # wardrobe/shelf: two 18 mm boards + contents
    "stone": mass_law_tl(80.0),
    "concrete": mass_law_tl(900.0),  # 0.4 m concrete column: effectively opaque
}


def absorption_table() -> np.ndarray:
    """[num_materials, B] energy absorption coefficient per world material id."""
    return np.array([VORLANDER[MATERIAL_ABSORPTION_ROW[m]] for m in MATERIALS], np.float64)


def transmission_table() -> np.ndarray:
    """[num_materials, B] amplitude transmission factor 10^(-TL/20) per world material id."""
    tl = np.array([TRANSMISSION_LOSS_DB[m] for m in MATERIALS], np.float64)
    return 10.0 ** (-tl / 20.0)


def ceiling_absorption(row: str) -> np.ndarray:
    return np.array(VORLANDER[row], np.float64)
