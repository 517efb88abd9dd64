"""The baked world: graph invariants, hand-built rooms, views, determinism, bank validation."""

from __future__ import annotations

import json
import os
import zipfile
from collections import deque

import numpy as np
import pytest

from m2h_jax.banks import BankError, load_scene_bank, save_bank, save_scene_bank
from m2h_jax.config import RenderConfig, load_config
from m2h_jax.world.floorplan import Box, Floorplan, Room, WallPiece
from m2h_jax.world.materials import MATERIAL_ID
from m2h_jax.world.mesh import build_mesh, export_mesh
from m2h_jax.world.navgraph import (
    HEADING_STEP,
    MOVE_FORWARD,
    TURN_LEFT,
    TURN_RIGHT,
    build_navgraph,
    obstacle_rects,
    step_pose,
)
from m2h_jax.world.render import render_views
from m2h_jax.world.scene import assemble_bank, bake_scene, ensure_world, world_hash

TINY = [
    "world.num_scenes.train=2",
    "world.num_scenes.val=1",
    "world.num_scenes.test=1",
    "world.min_footprint=[10, 12]",
    "world.max_footprint=[11, 13]",
    "world.max_rooms=5",
    "render.width=16",
    "render.height=12",
]


@pytest.fixture(scope="module")
def tiny_cfg():
    return load_config(None, TINY)


@pytest.fixture(scope="module")
def tiny_scenes(tiny_cfg):
    return [bake_scene(tiny_cfg, "train", i) for i in range(2)]


def box_room(w: int, h: int, walls=(), boxes=(), t: float = 0.2) -> Floorplan:
    """A hand-built rectangular room with exterior walls centred on its boundary."""
    H = 2.7
    m = MATERIAL_ID["wall_exterior"]
    ext = (
        WallPiece(-t / 2, 0, w + t / 2, 0, 0, H, t, m),
        WallPiece(-t / 2, h, w + t / 2, h, 0, H, t, m),
        WallPiece(0, t / 2, 0, h - t / 2, 0, H, t, m),
        WallPiece(w, t / 2, w, h - t / 2, 0, H, t, m),
    )
    return Floorplan(
        float(w), float(h), H, (Room(0, 0, w, h),), ext + tuple(walls), (), tuple(boxes)
    )


# ------------------------------------------------------------------ independent references


def point_rect_dist(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Distance from points [k,2] to one rectangle by clamping (independent of navgraph)."""
    c = np.clip(p, r[:2], r[2:])
    return np.linalg.norm(p - c, axis=1)


def move_is_free(a, b, rects, radius) -> bool:
    pts = a + np.linspace(0, 1, 201)[:, None] * (b - a)
    return all(point_rect_dist(pts, r).min() > radius for r in rects)


def bfs(next_node: np.ndarray, src: int) -> np.ndarray:
    dist = np.full(len(next_node), -1)
    dist[src] = 0
    q = deque([src])
    while q:
        u = q.popleft()
        for v in next_node[u]:
            if dist[v] < 0:
                dist[v] = dist[u] + 1
                q.append(v)
    return dist


# ------------------------------------------------------------------ graph


def test_graph_invariants_on_generated_scenes(tiny_cfg, tiny_scenes):
    w = tiny_cfg.world
    for s in tiny_scenes:
        g, fp = s.graph, s.floorplan
        rects = obstacle_rects(fp, w.door_height)
        xy = g.node_xy.astype(np.float64)
        n = g.num_nodes
        assert n >= 80
        for u in range(n):
            for h in range(4):
                v = g.next_node[u, h]
                target = xy[u] + HEADING_STEP[h]
                if v != u:
                    # an edge is exactly one 1 m step in the facing direction, and free
                    np.testing.assert_allclose(xy[v], target, atol=1e-6)
                    assert move_is_free(xy[u], xy[v], rects, w.agent_radius)
                else:
                    # blocked: either no node there or the straight move hits something
                    there = np.where(np.all(np.abs(xy - target) < 1e-6, axis=1))[0]
                    assert len(there) == 0 or not move_is_free(xy[u], target, rects, w.agent_radius)
        # nodes keep their clearance
        for r in rects:
            assert point_rect_dist(xy, r).min() > w.agent_radius
        # edges are symmetric (moving back along the opposite heading returns)
        for h in range(4):
            v = g.next_node[:, h]
            moved = v != np.arange(n)
            assert np.all(g.next_node[v[moved], (h + 2) % 4] == np.arange(n)[moved])
        geo = g.geodesic
        np.testing.assert_array_equal(geo, geo.T)
        assert np.all(np.diag(geo) == 0)
        for src in (0, n // 2, n - 1):
            np.testing.assert_array_equal(geo[src], bfs(g.next_node, src))
        # triangle inequality over all triples (via min-plus product)
        assert np.all(geo[:, None, :] <= geo[:, :, None] + geo[None, :, :] + 1e-6)
        assert np.all(np.isfinite(geo)) and geo.max() >= w.min_source_separation


def test_actions_follow_soundspaces_semantics(tiny_scenes):
    g = tiny_scenes[0].graph
    rng = np.random.default_rng(0)
    node, heading = 0, 0
    for _ in range(500):
        a = int(rng.integers(3))
        n2, h2 = step_pose(g.next_node, node, heading, a)
        if a == MOVE_FORWARD:
            assert h2 == heading and n2 == g.next_node[node, heading]
            if n2 != node:  # moved exactly 1 m the way it faces
                step = g.node_xy[n2] - g.node_xy[node]
                np.testing.assert_allclose(step, HEADING_STEP[heading], atol=1e-6)
        else:
            assert n2 == node  # turning never moves
            assert h2 == (heading + (1 if a == TURN_LEFT else -1)) % 4
        node, heading = n2, h2
    assert step_pose(g.next_node, 0, 3, TURN_LEFT) == (0, 0)
    assert step_pose(g.next_node, 0, 0, TURN_RIGHT) == (0, 3)
    with pytest.raises(ValueError, match="action"):
        step_pose(g.next_node, 0, 0, 3)


def test_wall_between_grid_points_removes_edge():
    # 4 x 2 m room; an interior wall on x = 2 from y = 0 to 1 cuts the lower row only.
    wall = WallPiece(2, 0, 2, 1.0, 0, 2.7, 0.1, MATERIAL_ID["wall_gypsum"])
    g = build_navgraph(box_room(4, 2, walls=[wall]), agent_radius=0.2, block_below=2.1)
    idx = {tuple(p): i for i, p in enumerate(g.node_xy.tolist())}
    assert len(idx) == 8
    a, b = idx[(1.5, 0.5)], idx[(2.5, 0.5)]
    c, d = idx[(1.5, 1.5)], idx[(2.5, 1.5)]
    assert g.next_node[a, 0] == a and g.next_node[b, 2] == b  # blocked both ways: stay
    assert g.next_node[c, 0] == d and g.next_node[d, 2] == c  # the upper row is open
    assert g.geodesic[a, b] == 3.0  # around the wall: up, across, down


def test_lintel_does_not_block_but_furniture_does():
    frame = MATERIAL_ID["door_frame"]
    lintel = WallPiece(2, 0, 2, 2.0, 2.1, 2.7, 0.1, frame)  # only above 2.1 m
    sofa = Box(0.75, 1.25, 0, 1.25, 1.75, 0.8, MATERIAL_ID["fabric"], 0)
    g = build_navgraph(box_room(4, 2, walls=[lintel], boxes=[sofa]), 0.2, 2.1)
    pts = {tuple(p) for p in g.node_xy.tolist()}
    assert (0.5, 1.5) in pts and (1.5, 1.5) in pts  # 0.25 m from the sofa: free
    assert len(pts) == 8
    idx = {tuple(p): i for i, p in enumerate(g.node_xy.tolist())}
    a, b = idx[(0.5, 1.5)], idx[(1.5, 1.5)]
    assert g.next_node[a, 0] == a  # the sofa lies across this move
    assert g.next_node[idx[(1.5, 0.5)], 0] == idx[(2.5, 0.5)]  # under the lintel: free
    assert b in g.next_node[idx[(1.5, 0.5)]]


def test_small_islands_are_dropped():
    # A 1 x 1 m pocket closed by a wall: its single node is not part of the graph.
    gyp = MATERIAL_ID["wall_gypsum"]
    walls = [WallPiece(1, 0, 1, 1, 0, 2.7, 0.1, gyp), WallPiece(0, 1, 1, 1, 0, 2.7, 0.1, gyp)]
    g = build_navgraph(box_room(3, 3, walls=walls), 0.2, 2.1)
    assert g.num_nodes == 8 and g.dropped_islands == (1,)
    assert (0.5, 0.5) not in {tuple(p) for p in g.node_xy.tolist()}


# ------------------------------------------------------------------ views


def test_depth_matches_known_wall_and_headings_differ():
    t = 0.2
    fp = box_room(6, 4, t=t)
    cfg = RenderConfig(width=33, height=21, hfov_deg=90.0, camera_height=1.5, max_depth=20.0)
    cam = np.array([[1.5, 2.5]], np.float32)
    rgb, depth = render_views(build_mesh(fp), cam, cfg)
    assert rgb.shape == (1, 4, 21, 33, 3) and rgb.dtype == np.uint8
    assert depth.shape == (1, 4, 21, 33) and depth.dtype == np.float32
    # Facing +x the wall's inner face is at x = 6 - t/2: planar depth is the same on every
    # pixel that sees it (the central rows/cols; corners see the side walls or floor).
    want = 6 - t / 2 - 1.5
    pixel = 2 * np.tan(np.pi / 4) / 33 * want  # one pixel's footprint at that range
    centre = depth[0, 0, 8:13, 14:19]
    assert np.all(np.abs(centre - want) < pixel), centre
    # Facing -x the wall is at x = t/2; facing +y at y = 4 - t/2.
    assert abs(depth[0, 2, 10, 16] - (1.5 - t / 2)) < pixel
    assert abs(depth[0, 1, 10, 16] - (4 - t / 2 - 2.5)) < pixel
    # Looking down the centre row hits the floor for the bottom rows: depth < wall depth.
    assert depth[0, 0, -1, 16] < want
    for h in range(4):
        for k in range(h + 1, 4):
            assert np.abs(rgb[0, h].astype(int) - rgb[0, k].astype(int)).sum() > 0


def test_scene_views_and_mesh_export(tiny_scenes, tmp_path):
    s = tiny_scenes[0]
    assert s.rgb.shape[0] == s.graph.num_nodes
    # every view sees something (no empty frames) and views differ across headings
    assert np.all(s.rgb.reshape(len(s.rgb), 4, -1).max(-1) > 0)
    diff = np.abs(s.rgb[:, 0].astype(int) - s.rgb[:, 2].astype(int)).mean(axis=(1, 2, 3))
    assert np.mean(diff > 1) > 0.9
    assert np.all(s.depth > 0)
    sm = build_mesh(s.floorplan)
    assert sm.mesh.is_winding_consistent
    assert len(sm.face_material) == len(sm.mesh.faces)
    for suffix in ("glb", "ply"):
        p = export_mesh(sm, tmp_path / f"scene.{suffix}")
        assert p.stat().st_size > 1000
    with pytest.raises(ValueError, match="suffix"):
        export_mesh(sm, tmp_path / "scene.txt")


# ------------------------------------------------------------------ bank


def test_bank_roundtrip_and_determinism(tiny_cfg, tmp_path):
    a = ensure_world(tiny_cfg, tmp_path / "a", ("val",), progress=False, workers=1)["val"]
    b = ensure_world(tiny_cfg, tmp_path / "b", ("val",), progress=False, workers=1)["val"]
    assert a.read_bytes() == b.read_bytes()  # same seed -> identical bank bytes
    bank, record = load_scene_bank(a, expected_hash=world_hash(tiny_cfg))
    assert record["meta"]["scene_names"] == ["val-000"]
    assert bank.rgb.shape[1:] == (bank.max_nodes, 4, 12, 16, 3)
    other = load_config(None, [*TINY, "world.seed=1"])
    c = ensure_world(other, tmp_path / "c", ("val",), progress=False, workers=1)["val"]
    assert c.read_bytes() != a.read_bytes()


def test_splits_hold_distinct_scenes(tiny_cfg, tiny_scenes):
    val = bake_scene(tiny_cfg, "val", 0)
    plans = [s.floorplan for s in tiny_scenes] + [val.floorplan]
    assert len({(p.width, p.depth, p.walls) for p in plans}) == 3


def test_padding_and_masks(tiny_scenes):
    bank = assemble_bank(tiny_scenes)
    n = [s.graph.num_nodes for s in tiny_scenes]
    assert bank.max_nodes == max(n)
    small = int(np.argmin(n))
    k = n[small]
    assert not bank.node_mask[small, k:].any() and bank.node_mask[small, :k].all()
    assert np.all(bank.next_node[small, k:] == np.arange(k, max(n))[:, None])
    assert np.all(bank.geodesic[small, k:] == -1)


def test_tampered_and_truncated_banks_are_refused(tiny_scenes, tmp_path):
    bank = assemble_bank(tiny_scenes[:1])
    good = save_scene_bank(tmp_path / "good.npz", bank, "h1", {"scene_names": ["x"]})
    load_scene_bank(good)
    # truncated
    data = good.read_bytes()
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(BankError, match="trunc.npz: not a valid bank file"):
        load_scene_bank(trunc)
    # one flipped byte inside the rgb payload
    tam = tmp_path / "tampered.npz"
    with zipfile.ZipFile(good) as zf:
        info = zf.getinfo("rgb.npy")
    raw = bytearray(data)
    pos = info.header_offset + 200  # inside the stored member
    raw[pos] ^= 0xFF
    tam.write_bytes(bytes(raw))
    with pytest.raises(BankError, match="tampered.npz"):
        load_scene_bank(tam)
    # wrong config hash
    with pytest.raises(BankError, match="baked from config h1"):
        load_scene_bank(good, expected_hash="other")
    # a foreign writer with a bad field: named in the error
    arrays = bank.arrays()
    arrays["next_node"] = arrays["next_node"].astype(np.int64)
    bad = save_bank(tmp_path / "bad.npz", "scene_bank", arrays, "h1")
    with pytest.raises(BankError, match="bad.npz: field 'next_node' has dtype int64"):
        load_scene_bank(bad)
    arrays = bank.arrays()
    arrays["next_node"] = arrays["next_node"].copy()
    arrays["next_node"][0, 0, 0] = 10_000
    bad2 = save_bank(tmp_path / "bad2.npz", "scene_bank", arrays, "h1")
    with pytest.raises(BankError, match="field 'next_node' indices must be in"):
        load_scene_bank(bad2)
    arrays = bank.arrays()
    del arrays["geodesic"]
    bad3 = save_bank(tmp_path / "bad3.npz", "scene_bank", arrays, "h1")
    with pytest.raises(BankError, match="field 'geodesic' is missing"):
        load_scene_bank(bad3)
    with pytest.raises(BankError, match="not found"):
        load_scene_bank(tmp_path / "nope.npz")


def test_interrupted_save_leaves_no_file(tiny_scenes, tmp_path, monkeypatch):
    bank = assemble_bank(tiny_scenes[:1])
    target = tmp_path / "x.npz"

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(np.lib.format, "write_array", boom)
    with pytest.raises(KeyboardInterrupt):
        save_scene_bank(target, bank, "h")
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_scene_room_kinds_come_from_the_baked_banks_metadata(tiny_cfg, tmp_path, monkeypatch):
    """eval's trajectory plans label rooms from the bank metadata (the arrays hold no kinds)."""
    from m2h_jax.data import scene_room_kinds

    monkeypatch.setenv("M2H_DATA", str(tmp_path))
    kinds = scene_room_kinds(tiny_cfg, "val")
    assert kinds == [[r.kind for r in bake_scene(tiny_cfg, "val", 0).floorplan.rooms]]
    assert any(tmp_path.iterdir())  # baked under M2H_DATA, not the user cache


def test_a_verified_stamp_skips_the_checks_of_an_untouched_bank(tiny_scenes, tmp_path,
                                                                monkeypatch):  # fmt: skip
    import m2h_jax.banks as B

    bank = assemble_bank(tiny_scenes[:1])
    good = save_scene_bank(tmp_path / "good.npz", bank, "h1", {"scene_names": ["x"]})
    stamp = tmp_path / "good.npz.verified"
    digests = []
    real_digest = B.io._array_digest
    monkeypatch.setattr(B.io, "_array_digest", lambda n, a: digests.append(n) or real_digest(n, a))
    # A partial load checks (and stamps) only what it reads.
    load_scene_bank(good, with_depth=False)
    assert stamp.is_file() and "depth" not in digests and "rgb" in digests
    digests.clear()
    load_scene_bank(good, with_depth=False)
    assert digests == []  # untouched file, every field read was checked before
    load_scene_bank(good)  # depth was never checked: everything is, again
    assert "depth" in digests
    digests.clear()
    loaded, _ = load_scene_bank(good)
    assert digests == [] and np.array_equal(loaded.rgb, bank.rgb)
    B.load_bank(good, "scene_bank", B.SCENE_SPECS, verify="full")  # checks despite the stamp
    assert "rgb" in digests
    # A file written again at the same path is fully checked again: bad values are refused,
    arrays = bank.arrays()
    arrays["next_node"] = arrays["next_node"].copy()
    arrays["next_node"][0, 0, 0] = 10_000
    save_bank(good, "scene_bank", arrays, "h1")
    with pytest.raises(BankError, match="good.npz: field 'next_node' indices must be in"):
        load_scene_bank(good)
    # and so is one changed in place (same inode and size, later mtime).
    good = save_scene_bank(tmp_path / "good.npz", bank, "h1", {"scene_names": ["x"]})
    load_scene_bank(good)
    raw = bytearray(good.read_bytes())
    with zipfile.ZipFile(good) as zf:
        raw[zf.getinfo("rgb.npy").header_offset + 200] ^= 0xFF
    st = good.stat()
    good.write_bytes(bytes(raw))
    os.utime(good, ns=(st.st_atime_ns, st.st_mtime_ns + 10**6))
    with pytest.raises(BankError, match="good.npz"):
        load_scene_bank(good)
    # A stamp from another schema vouches for nothing.
    good = save_scene_bank(tmp_path / "good.npz", bank, "h1", {"scene_names": ["x"]})
    load_scene_bank(good)
    rec = json.loads(stamp.read_text())
    stamp.write_text(json.dumps({**rec, "schema_version": -1}))
    digests.clear()
    load_scene_bank(good)
    assert "rgb" in digests


def test_open_plan_openings_join_open_rooms_full_height_without_lintel():
    """world.open_plan_prob = 1: every doorway between two OPEN_KINDS rooms on a wide enough
    edge is an opening of that edge less the stubs, at the wall's full height, with no lintel
    piece over it; bedrooms and bathrooms keep their doors; 0 leaves every plan as it was."""
    from m2h_jax.config import WorldConfig
    from m2h_jax.world import layout
    from m2h_jax.world.floorplan import floorplan_arrays

    openings = 0
    for seed in range(12):
        plain = layout.generate_floorplan(np.random.default_rng(seed), WorldConfig())
        again = layout.generate_floorplan(np.random.default_rng(seed),
                                          WorldConfig(open_plan_prob=0.0))  # fmt: skip
        if plain is None:
            assert again is None
            continue
        a, b = floorplan_arrays(plain), floorplan_arrays(again)
        assert all(np.array_equal(a[k], b[k]) for k in a)
        assert all(d.height == WorldConfig().door_height for d in plain.doors)
        fp = layout.generate_floorplan(np.random.default_rng(seed), WorldConfig(open_plan_prob=1.0))
        if fp is None:
            continue
        for d in fp.doors:
            if d.height < fp.wall_height:
                continue
            openings += 1
            axis = 0 if abs(d.x0 - d.x1) < 1e-9 else 1
            line = d.x0 if axis == 0 else d.y0
            lo, hi = sorted((d.y0, d.y1) if axis == 0 else (d.x0, d.x1))
            # the two rooms it joins are open kinds sharing [lo - stub, hi + stub] of the line
            def span(r, axis=axis):  # (sides on the opening's axis, extent along its line)
                if axis == 0:
                    return (r.xmin, r.xmax), (r.ymin, r.ymax)
                return (r.ymin, r.ymax), (r.xmin, r.xmax)

            side = [r for r in fp.rooms if line in span(r)[0]
                    and span(r)[1][0] <= lo and hi <= span(r)[1][1]]  # fmt: skip
            assert len(side) == 2 and all(r.kind in layout.OPEN_KINDS for r in side)
            shared = (max(span(r)[1][0] for r in side), min(span(r)[1][1] for r in side))
            assert lo == pytest.approx(shared[0] + layout.OPEN_PLAN_STUB)
            assert hi == pytest.approx(shared[1] - layout.OPEN_PLAN_STUB)
            over = [w for w in fp.walls
                    if (w.x0 == w.x1 == line if axis == 0 else w.y0 == w.y1 == line)
                    and max(lo, min((w.y0, w.y1) if axis == 0 else (w.x0, w.x1)))
                    < min(hi, max((w.y0, w.y1) if axis == 0 else (w.x0, w.x1)))]
            assert over == []  # no lintel, no wall across the opening
    assert openings >= 5
