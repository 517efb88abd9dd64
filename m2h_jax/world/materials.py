"""Surface materials and furniture kinds of the procedural world.

The world layer only names materials; the acoustics layer maps each name to measured
absorption/transmission data, and the renderer maps each to a colour and a texture.
Ids are stable (they are stored in scene banks): append, never reorder.
"""

from __future__ import annotations

import numpy as np

# id -> name. SoundSpaces mapped wall -> gypsum, floor -> carpet, ceiling -> acoustic tile,
# door/furniture -> wood, window -> glass (DESIGN §3); we keep finer names so that the
# acoustics can pick a matching absorption table per surface.
MATERIALS: tuple[str, ...] = (
    "wall_gypsum",  # 0 interior partition, painted plasterboard
    "wall_exterior",  # 1 exterior wall, plastered brick/concrete
    "floor_wood",  # 2 parquet
    "floor_carpet",  # 3 carpet on concrete
    "floor_tile",  # 4 ceramic tile
    "ceiling_tile",  # 5 acoustic ceiling tile
    "door_frame",  # 6 wooden frame/lintel around doorways
    "glass",  # 7 window pane
    "fabric",  # 8 upholstered furniture (sofa, bed, armchair)
    "wood",  # 9 wooden furniture (table, wardrobe, shelf)
    "stone",  # 10 kitchen/bath counter
    "concrete",  # 11 structural column
)
MATERIAL_ID = {name: i for i, name in enumerate(MATERIALS)}

# Furniture kinds: name -> (material, size range x (m), size range y (m), height (m),
# against_wall). Sizes are for the kind's canonical orientation; placement may rotate 90°.
FURNITURE: tuple[tuple[str, str, tuple[float, float], tuple[float, float], float, bool], ...] = (
    ("sofa", "fabric", (1.7, 2.2), (0.8, 0.95), 0.85, True),
    ("bed", "fabric", (1.4, 1.8), (1.9, 2.1), 0.6, True),
    ("armchair", "fabric", (0.75, 0.9), (0.75, 0.9), 0.9, False),
    ("table", "wood", (0.9, 1.6), (0.7, 1.0), 0.75, False),
    ("wardrobe", "wood", (1.0, 2.0), (0.55, 0.65), 2.0, True),
    ("bookshelf", "wood", (0.8, 1.2), (0.3, 0.4), 1.9, True),
    ("counter", "stone", (1.4, 2.6), (0.6, 0.65), 0.9, True),
    ("column", "concrete", (0.3, 0.5), (0.3, 0.5), -1.0, False),  # -1: floor to ceiling
)
FURNITURE_KINDS: tuple[str, ...] = tuple(f[0] for f in FURNITURE)
KIND_ID = {name: i for i, name in enumerate(FURNITURE_KINDS)}

# Room types: name -> (floor material, furniture kinds drawn from, weight by area rank).
ROOM_TYPES: dict[str, tuple[str, tuple[str, ...]]] = {
    "living": ("floor_wood", ("sofa", "armchair", "table", "bookshelf")),
    "bedroom": ("floor_carpet", ("bed", "wardrobe", "armchair", "bookshelf")),
    "kitchen": ("floor_tile", ("counter", "table")),
    "bathroom": ("floor_tile", ("counter",)),
    "study": ("floor_wood", ("table", "bookshelf", "armchair")),
    "hall": ("floor_wood", ("bookshelf",)),
}

# Base colours (RGB in [0, 1]) for the renderer; kept here so the top-down plot matches.
MATERIAL_COLOUR = np.array(
    [
        [0.86, 0.84, 0.78],  # wall_gypsum: warm off-white
        [0.78, 0.74, 0.68],  # wall_exterior: beige plaster
        [0.62, 0.44, 0.26],  # floor_wood: oak
        [0.45, 0.50, 0.58],  # floor_carpet: blue-grey
        [0.80, 0.80, 0.82],  # floor_tile: light grey
        [0.95, 0.95, 0.93],  # ceiling_tile: white
        [0.36, 0.22, 0.12],  # door_frame: dark wood
        [0.60, 0.80, 0.95],  # glass: sky blue
        [0.25, 0.40, 0.65],  # fabric: blue (tinted per object)
        [0.55, 0.35, 0.18],  # wood: walnut (tinted per object)
        [0.35, 0.35, 0.38],  # stone: dark granite
        [0.62, 0.62, 0.60],  # concrete
    ],
    dtype=np.float32,
)
assert MATERIAL_COLOUR.shape == (len(MATERIALS), 3)
