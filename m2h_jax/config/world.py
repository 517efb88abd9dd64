"""Config sections of the world bake: procedural apartments and their views (DESIGN §2)."""

from __future__ import annotations

from dataclasses import dataclass, field

from m2h_jax.errors import require as _require


@dataclass(frozen=True)
class SplitCounts:
    """Number of distinct scenes per split (train / val / test are disjoint scene sets)."""

    train: int = 16
    val: int = 4
    test: int = 8

    def __post_init__(self) -> None:
        for name in ("train", "val", "test"):
            _require(getattr(self, name) >= 1, name, "must be >= 1")


@dataclass(frozen=True)
class WorldConfig:
    """Procedural apartments and their navigability graph (DESIGN §2)."""

    seed: int = 0
    num_scenes: SplitCounts = field(default_factory=SplitCounts)
    # Footprint (metres, integers so walls fall on the integer grid and nodes on half-integers).
    min_footprint: tuple[int, int] = (10, 12)
    max_footprint: tuple[int, int] = (16, 20)
    min_rooms: int = 4
    max_rooms: int = 10
    min_room_side: int = 3
    wall_height: float = 2.7
    wall_thickness: float = 0.12
    exterior_wall_thickness: float = 0.25
    door_width: tuple[float, float] = (0.9, 1.2)
    door_height: float = 2.1
    window_prob: float = 0.5
    # Open plan: the share of doorways that are instead an opening the whole shared wall wide
    # (less OPEN_PLAN_STUB m of wall at each end) and the wall's full height, as the living,
    # dining and kitchen areas of many Matterport3D homes open into each other (issue 41). The
    # rooms stay rooms for the late tail, coupled through the opening's area. 0: doorways only.
    open_plan_prob: float = field(default=0.0, metadata={"hash": "omit_default"})
    furniture_per_room: tuple[int, int] = (1, 4)
    column_prob: float = 0.3
    # Navigability (SoundSpaces semantics: 1 m grid, 4-neighbour edges).
    grid_spacing: float = 1.0
    agent_radius: float = 0.2
    min_component_nodes: int = 10
    # Episode hosting (paper §5): sources >= 8 m apart, far starts 4-12 m from the sources.
    min_source_separation: float = 8.0
    far_start_range: tuple[float, float] = (4.0, 12.0)
    min_far_episodes: int = 500
    max_redraws: int = 50

    def __post_init__(self) -> None:
        _require(self.seed >= 0, "seed", "must be >= 0")
        for i in range(2):
            _require(self.min_footprint[i] >= 4, f"min_footprint[{i}]", "must be >= 4 m")
            _require(
                self.max_footprint[i] >= self.min_footprint[i],
                f"max_footprint[{i}]",
                f"must be >= min_footprint[{i}] ({self.min_footprint[i]})",
            )
        _require(self.min_rooms >= 1, "min_rooms", "must be >= 1")
        _require(self.max_rooms >= self.min_rooms, "max_rooms", "must be >= min_rooms")
        _require(self.min_room_side >= 2, "min_room_side", "must be >= 2 m")
        _require(0.5 < self.wall_height <= 10, "wall_height", "must be in (0.5, 10] m")
        _require(0 < self.wall_thickness < 0.5, "wall_thickness", "must be in (0, 0.5) m")
        _require(
            0 < self.exterior_wall_thickness < 0.9,
            "exterior_wall_thickness",
            "must be in (0, 0.9) m",
        )
        lo, hi = self.door_width
        _require(0.5 <= lo <= hi < 2.0, "door_width", "must satisfy 0.5 <= lo <= hi < 2 m")
        _require(
            2 * self.agent_radius < lo,
            "door_width",
            f"narrowest door ({lo} m) must be wider than the agent (2 x {self.agent_radius} m)",
        )
        _require(
            0.5 < self.door_height <= self.wall_height,
            "door_height",
            "must be in (0.5, wall_height]",
        )
        _require(0 <= self.window_prob <= 1, "window_prob", "must be a probability")
        _require(0 <= self.open_plan_prob <= 1, "open_plan_prob", "must be a probability")
        _require(0 <= self.column_prob <= 1, "column_prob", "must be a probability")
        a, b = self.furniture_per_room
        _require(0 <= a <= b, "furniture_per_room", "must satisfy 0 <= lo <= hi")
        _require(
            self.grid_spacing == 1.0, "grid_spacing", "only the 1 m SoundSpaces grid is supported"
        )
        _require(0 < self.agent_radius < 0.5, "agent_radius", "must be in (0, 0.5) m")
        _require(self.min_component_nodes >= 2, "min_component_nodes", "must be >= 2")
        _require(self.min_source_separation > 0, "min_source_separation", "must be > 0")
        lo, hi = self.far_start_range
        _require(0 <= lo <= hi, "far_start_range", "must satisfy 0 <= lo <= hi")
        _require(self.min_far_episodes >= 1, "min_far_episodes", "must be >= 1")
        _require(self.max_redraws >= 1, "max_redraws", "must be >= 1")


@dataclass(frozen=True)
class RenderConfig:
    """Egocentric views pre-rendered for every (node, heading) (DESIGN §2)."""

    width: int = 128
    height: int = 128
    hfov_deg: float = 90.0
    camera_height: float = 1.5
    max_depth: float = 20.0
    store_depth: bool = True

    def __post_init__(self) -> None:
        _require(8 <= self.width <= 1024, "width", "must be in [8, 1024] pixels")
        _require(8 <= self.height <= 1024, "height", "must be in [8, 1024] pixels")
        _require(10 <= self.hfov_deg < 170, "hfov_deg", "must be in [10, 170) degrees")
        _require(0 < self.camera_height, "camera_height", "must be > 0 m")
        _require(self.max_depth > 0, "max_depth", "must be > 0 m")
