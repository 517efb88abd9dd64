"""Procedural multi-room apartments, deterministic from a seed (bake half).

An apartment is an integer-sized rectangular footprint split by binary space partition into
rooms; every split line is a thin interior wall, and doorways are cut into the walls so that
the rooms form one connected plan. Furniture boxes and columns are placed per room type; the
pieces that would cut the free space are dropped afterwards (navgraph.keep_connected). The
plan's types are in m2h_jax.world.floorplan.
"""

from __future__ import annotations

import numpy as np

from m2h_jax.config import WorldConfig
from m2h_jax.world.floorplan import Box, Door, Floorplan, Room, WallPiece
from m2h_jax.world.materials import FURNITURE, KIND_ID, MATERIAL_ID, ROOM_TYPES

# --------------------------------------------------------------------------------------------
# Rooms by binary space partition
# --------------------------------------------------------------------------------------------

Rect = tuple[int, int, int, int]


def split_rooms(
    rng: np.random.Generator, width: int, depth: int, n_rooms: int, min_side: int
) -> tuple[list[Rect], list[tuple[int, int, int, int]]]:
    """BSP the footprint into up to `n_rooms` rectangles; return (rooms, split segments)."""
    rooms: list[Rect] = [(0, 0, width, depth)]
    splits: list[tuple[int, int, int, int]] = []
    while len(rooms) < n_rooms:
        # Prefer splitting big rooms, with some randomness so plans vary.
        order = sorted(
            range(len(rooms)),
            key=lambda i: (
                -((rooms[i][2] - rooms[i][0]) * (rooms[i][3] - rooms[i][1])) * rng.uniform(0.6, 1.0)
            ),
        )
        for i in order:
            x0, y0, x1, y1 = rooms[i]
            w, h = x1 - x0, y1 - y0
            axes = []
            if w >= 2 * min_side:
                axes.append(0)
            if h >= 2 * min_side:
                axes.append(1)
            if not axes:
                continue
            # Split across the longer side (rooms stay compact), otherwise at random.
            if len(axes) == 2 and max(w, h) >= 1.4 * min(w, h):
                axis = 0 if w > h else 1
            else:
                axis = int(rng.choice(axes))
            lo, hi = (x0, x1) if axis == 0 else (y0, y1)
            cut = int(rng.integers(lo + min_side, hi - min_side + 1))
            rooms.pop(i)
            if axis == 0:
                rooms += [(x0, y0, cut, y1), (cut, y0, x1, y1)]
                splits.append((cut, y0, cut, y1))
            else:
                rooms += [(x0, y0, x1, cut), (x0, cut, x1, y1)]
                splits.append((x0, cut, x1, cut))
            break
        else:
            break  # nothing splittable left
    return rooms, splits


def shared_edges(rooms: list[Rect]) -> list[tuple[int, int, int, int, int, int]]:
    """Pairs of rooms sharing a wall: (i, j, axis, line, lo, hi); axis 0 = wall on x=line."""
    out = []
    for i, a in enumerate(rooms):
        for j in range(i + 1, len(rooms)):
            b = rooms[j]
            for axis in (0, 1):
                # a's max side touches b's min side (or vice versa) along this axis.
                amin, amax = a[axis], a[axis + 2]
                bmin, bmax = b[axis], b[axis + 2]
                o = 1 - axis
                lo, hi = max(a[o], b[o]), min(a[o + 2], b[o + 2])
                if hi - lo < 1:
                    continue
                if amax == bmin:
                    out.append((i, j, axis, amax, lo, hi))
                elif bmax == amin:
                    out.append((i, j, axis, amin, lo, hi))
    return out


def _door_span(
    rng: np.random.Generator, lo: int, hi: int, cfg: WorldConfig
) -> tuple[float, float] | None:
    """A door opening on [lo, hi] crossed by a grid row (half-integer) with room for the agent."""
    width = float(rng.uniform(*cfg.door_width))
    slack = width / 2 - cfg.agent_radius - 0.05  # how far the centre may sit off the grid row
    rows = [r + 0.5 for r in range(lo, hi)]
    rng.shuffle(rows)
    for row in rows:
        c_lo = max(row - slack, lo + width / 2 + 0.05)
        c_hi = min(row + slack, hi - width / 2 - 0.05)
        if c_lo <= c_hi:
            c = float(rng.uniform(c_lo, c_hi))
            return c - width / 2, c + width / 2
    return None


OPEN_PLAN_STUB = 0.3  # m of wall left at each end of an open-plan opening
# The rooms that open into each other in an open plan; bedrooms and bathrooms keep doors.
OPEN_KINDS = ("living", "kitchen", "hall", "study")

Doorway = tuple[int, float, float, float, float]  # axis, line, lo, hi, height
Edge = tuple[int, int, int, int]  # the two rooms a doorway joins and their shared [lo, hi]


def open_plan(rng: np.random.Generator, doors: list[Doorway], edges: list[Edge],
              kinds: list[str], cfg: WorldConfig) -> list[Doorway]:  # fmt: skip
    """With probability cfg.open_plan_prob each doorway between two OPEN_KINDS rooms becomes
    an opening the whole shared edge wide less the stubs, at the wall's full height (where
    that is wider than a door)."""
    out = []
    for (axis, line, lo, hi, height), (i, j, e_lo, e_hi) in zip(doors, edges, strict=True):
        both = kinds[i] in OPEN_KINDS and kinds[j] in OPEN_KINDS
        wide = e_hi - e_lo - 2 * OPEN_PLAN_STUB > cfg.door_width[1]
        if rng.uniform() < cfg.open_plan_prob and both and wide:
            lo, hi, height = e_lo + OPEN_PLAN_STUB, e_hi - OPEN_PLAN_STUB, cfg.wall_height
        out.append((axis, line, lo, hi, height))
    return out


def choose_doors(
    rng: np.random.Generator, rooms: list[Rect], cfg: WorldConfig
) -> tuple[list[Doorway], list[Edge]] | None:
    """Doorways (axis, line, lo, hi, height) connecting all rooms, a random spanning tree +
    extras, and the edge each one is cut into."""
    edges = shared_edges(rooms)
    rng.shuffle(edges)
    parent = list(range(len(rooms)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    doors, cut_into = [], []
    for i, j, axis, line, lo, hi in edges:
        joined = find(i) == find(j)
        if joined and rng.uniform() > 0.25:  # a few loops make plans less tree-like
            continue
        span = _door_span(rng, lo, hi, cfg)
        if span is None:
            continue
        parent[find(i)] = find(j)
        doors.append((axis, float(line), span[0], span[1], cfg.door_height))
        cut_into.append((i, j, lo, hi))
    if len({find(i) for i in range(len(rooms))}) != 1:
        return None
    return doors, cut_into


# --------------------------------------------------------------------------------------------
# Walls with doorways and windows
# --------------------------------------------------------------------------------------------


def _cut(
    segments: list[tuple[float, float]], lo: float, hi: float
) -> tuple[list[tuple[float, float]], bool]:
    """Remove [lo, hi] from a list of 1D intervals; report whether it fell inside one."""
    out, hit = [], False
    for a, b in segments:
        if a <= lo and hi <= b:
            hit = True
            if lo - a > 1e-6:
                out.append((a, lo))
            if b - hi > 1e-6:
                out.append((hi, b))
        else:
            out.append((a, b))
    return out, hit


def _piece(axis: int, line: float, a: float, b: float, z0, z1, t, mat) -> WallPiece:
    if axis == 0:  # wall on x = line, running along y
        return WallPiece(line, a, line, b, z0, z1, t, mat)
    return WallPiece(a, line, b, line, z0, z1, t, mat)


def build_walls(
    rng: np.random.Generator,
    width: int,
    depth: int,
    splits: list[tuple[int, int, int, int]],
    doors: list[Doorway],
    cfg: WorldConfig,
) -> tuple[list[WallPiece], list[Door]]:
    H = cfg.wall_height
    gyp, ext = MATERIAL_ID["wall_gypsum"], MATERIAL_ID["wall_exterior"]
    frame, glass = MATERIAL_ID["door_frame"], MATERIAL_ID["glass"]
    te = cfg.exterior_wall_thickness
    pieces: list[WallPiece] = []
    door_out: list[Door] = []

    # Interior walls: each BSP split line, minus the doorways cut into it.
    lines: list[tuple[int, float, list[tuple[float, float]]]] = []
    for x0, y0, x1, y1 in splits:
        if x0 == x1:
            lines.append((0, float(x0), [(float(y0), float(y1))]))
        else:
            lines.append((1, float(y0), [(float(x0), float(x1))]))
    for axis, line, lo, hi, height in doors:
        for k, (ax, ln, segs) in enumerate(lines):
            if ax != axis or ln != line:
                continue
            new, hit = _cut(segs, lo, hi)
            if hit:
                lines[k] = (ax, ln, new)
                if height < H:  # the lintel above a door; an opening has none
                    pieces.append(
                        _piece(axis, line, lo, hi, height, H, cfg.wall_thickness, frame)
                    )
                door_out.append(Door(*(_xy(axis, line, lo) + _xy(axis, line, hi)), height=height))
                break
    for axis, line, segs in lines:
        for a, b in segs:
            pieces.append(_piece(axis, line, a, b, 0.0, H, cfg.wall_thickness, gyp))

    # Exterior walls on the footprint boundary, extended by half a thickness to close corners,
    # with windows (sill, glass, lintel) on some of them.
    boundary = [
        (1, 0.0, -te / 2, width + te / 2),
        (1, float(depth), -te / 2, width + te / 2),
        (0, 0.0, te / 2, depth - te / 2),
        (0, float(width), te / 2, depth - te / 2),
    ]
    # Where interior walls meet the boundary: no window may straddle such a junction.
    junctions: dict[tuple[int, float], list[float]] = {}
    for x0, y0, x1, y1 in splits:
        for px, py in ((x0, y0), (x1, y1)):
            if py in (0, depth):
                junctions.setdefault((1, float(py)), []).append(float(px))
            if px in (0, width):
                junctions.setdefault((0, float(px)), []).append(float(py))
    for axis, line, a, b in boundary:
        segs = [(a, b)]
        blocked = junctions.get((axis, line), [])
        length = b - a
        n_win = int(rng.binomial(max(1, int(length // 4)), cfg.window_prob))
        for _ in range(n_win):
            w = float(rng.uniform(1.0, 2.0))
            lo = float(rng.uniform(a + 0.6, b - 0.6 - w))
            if any(lo - 0.4 < j < lo + w + 0.4 for j in blocked):
                continue
            segs2, hit = _cut(segs, lo - 0.3, lo + w + 0.3)  # keep windows apart
            if not hit:
                continue
            segs = segs2 + [(lo - 0.3, lo), (lo + w, lo + w + 0.3)]
            sill, top = 0.9, min(2.1, H - 0.2)
            pieces.append(_piece(axis, line, lo, lo + w, 0.0, sill, te, ext))
            pieces.append(_piece(axis, line, lo, lo + w, sill, top, te, glass))
            pieces.append(_piece(axis, line, lo, lo + w, top, H, te, ext))
        for s0, s1 in sorted(segs):
            pieces.append(_piece(axis, line, s0, s1, 0.0, H, te, ext))
    return pieces, door_out


def _xy(axis: int, line: float, s: float) -> tuple[float, float]:
    return (line, s) if axis == 0 else (s, line)


# --------------------------------------------------------------------------------------------
# Room types and furniture
# --------------------------------------------------------------------------------------------


def assign_room_types(rng: np.random.Generator, rooms: list[Rect]) -> list[str]:
    """Largest room is the living room; then kitchen, bedrooms, a bathroom, study/hall."""
    order = sorted(
        range(len(rooms)), key=lambda i: -(rooms[i][2] - rooms[i][0]) * (rooms[i][3] - rooms[i][1])
    )
    kinds = [""] * len(rooms)
    pool = [
        "living",
        "kitchen",
        "bedroom",
        "bathroom",
        "bedroom",
        "study",
        "hall",
        "bedroom",
        "study",
        "hall",
    ]
    for rank, i in enumerate(order):
        kinds[i] = pool[rank] if rank < len(pool) else str(rng.choice(["study", "hall", "bedroom"]))
    # Bathrooms are the smallest room: swap if the pool put them elsewhere.
    if "bathroom" in kinds:
        b, smallest = kinds.index("bathroom"), order[-1]
        kinds[b], kinds[smallest] = kinds[smallest], kinds[b]
    return kinds


def _overlaps(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float], m: float
) -> bool:
    return a[0] < b[2] + m and b[0] < a[2] + m and a[1] < b[3] + m and b[1] < a[3] + m


def place_furniture(
    rng: np.random.Generator,
    room: Rect,
    kind: str,
    door_zones: list[tuple[float, float, float, float]],
    taken: list[tuple[float, float, float, float]],
    cfg: WorldConfig,
) -> list[Box]:
    """Rejection-sample furniture inside a room, clear of doorways and each other."""
    boxes: list[Box] = []
    inner = cfg.wall_thickness / 2 + 0.02
    x0, y0, x1, y1 = room[0] + inner, room[1] + inner, room[2] - inner, room[3] - inner
    n = int(rng.integers(cfg.furniture_per_room[0], cfg.furniture_per_room[1] + 1))
    choices = list(ROOM_TYPES[kind][1])
    specs = {f[0]: f for f in FURNITURE}
    for _ in range(n):
        name = str(rng.choice(choices))
        _, mat, sx, sy, height, against_wall = specs[name]
        for _attempt in range(30):
            w, d = float(rng.uniform(*sx)), float(rng.uniform(*sy))
            if rng.uniform() < 0.5:
                w, d = d, w
            if w > x1 - x0 - 0.1 or d > y1 - y0 - 0.1:
                continue
            if against_wall:
                side = int(rng.integers(4))
                if side == 0:
                    bx, by = x0, float(rng.uniform(y0, y1 - d))
                elif side == 1:
                    bx, by = x1 - w, float(rng.uniform(y0, y1 - d))
                elif side == 2:
                    bx, by = float(rng.uniform(x0, x1 - w)), y0
                else:
                    bx, by = float(rng.uniform(x0, x1 - w)), y1 - d
            else:
                bx, by = float(rng.uniform(x0, x1 - w)), float(rng.uniform(y0, y1 - d))
            r = (bx, by, bx + w, by + d)
            if any(_overlaps(r, z, 0.0) for z in door_zones):
                continue
            if any(_overlaps(r, t, 0.45) for t in taken):  # leave walkable gaps between pieces
                continue
            taken.append(r)
            top = cfg.wall_height if height < 0 else height
            boxes.append(Box(r[0], r[1], 0.0, r[2], r[3], top, MATERIAL_ID[mat], KIND_ID[name]))
            break
    return boxes


def place_columns(
    rng: np.random.Generator,
    room: Rect,
    door_zones: list[tuple[float, float, float, float]],
    taken: list[tuple[float, float, float, float]],
    cfg: WorldConfig,
) -> list[Box]:
    """Maybe one structural column, on a wall line corner of the integer grid or free-standing."""
    if rng.uniform() >= cfg.column_prob:
        return []
    s = float(rng.uniform(0.3, 0.5))
    for _ in range(20):
        cx = float(rng.integers(room[0] + 1, room[2]))  # on an integer line: blocks edges
        cy = float(rng.integers(room[1] + 1, room[3]))
        r = (cx - s / 2, cy - s / 2, cx + s / 2, cy + s / 2)
        if any(_overlaps(r, z, 0.0) for z in door_zones) or any(
            _overlaps(r, t, 0.3) for t in taken
        ):
            continue
        taken.append(r)
        return [
            Box(*r[:2], 0.0, *r[2:], cfg.wall_height, MATERIAL_ID["concrete"], KIND_ID["column"])
        ]
    return []


# --------------------------------------------------------------------------------------------
# The whole apartment
# --------------------------------------------------------------------------------------------


def generate_floorplan(rng: np.random.Generator, cfg: WorldConfig) -> Floorplan | None:
    """One draw of an apartment with candidate furniture (navgraph.keep_connected then drops
    the pieces that cut the free space); None when doors cannot connect the rooms."""
    a = int(rng.integers(cfg.min_footprint[0], cfg.max_footprint[0] + 1))
    b = int(rng.integers(cfg.min_footprint[1], cfg.max_footprint[1] + 1))
    width, depth = (a, b) if rng.uniform() < 0.5 else (b, a)
    n_rooms = int(rng.integers(cfg.min_rooms, cfg.max_rooms + 1))
    rects, splits = split_rooms(rng, width, depth, n_rooms, cfg.min_room_side)
    if len(rects) < cfg.min_rooms:
        return None
    chosen = choose_doors(rng, rects, cfg)
    if chosen is None:
        return None
    doors, edges = chosen
    # Open plans draw the room types first (to know which rooms open into each other); a
    # doorway-only plan keeps its draws in their order.
    if cfg.open_plan_prob > 0:
        kinds = assign_room_types(rng, rects)
        doors = open_plan(rng, doors, edges, kinds, cfg)
    walls, door_objs = build_walls(rng, width, depth, splits, doors, cfg)
    if cfg.open_plan_prob == 0:
        kinds = assign_room_types(rng, rects)

    # Keep a 1 m deep zone clear on both sides of every doorway.
    zones = []
    for axis, line, lo, hi, _ in doors:
        if axis == 0:
            zones.append((line - 1.0, lo - 0.1, line + 1.0, hi + 0.1))
        else:
            zones.append((lo - 0.1, line - 1.0, hi + 0.1, line + 1.0))
    candidates: list[Box] = []
    taken: list[tuple[float, float, float, float]] = []
    rooms = []
    for rect, kind in zip(rects, kinds):
        candidates += place_columns(rng, rect, zones, taken, cfg)
        candidates += place_furniture(rng, rect, kind, zones, taken, cfg)
        rooms.append(Room(*rect, kind=kind, floor_material=MATERIAL_ID[ROOM_TYPES[kind][0]]))
    fp = Floorplan(
        width=float(width),
        depth=float(depth),
        wall_height=cfg.wall_height,
        rooms=tuple(rooms),
        walls=tuple(walls),
        doors=tuple(door_objs),
    )
    # Candidate furniture; navgraph.keep_connected drops the pieces that would cut the free
    # space (it needs the navigability graph, which is built from this module's plans).
    return fp.replace(boxes=tuple(candidates))
