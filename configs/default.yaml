# The default (CPU-sized) configuration. Every value here equals the built-in default;
# copy this file and edit it, or override single keys: --set world.num_scenes.train=4
world:
  seed: 0
  num_scenes: {train: 16, val: 4, test: 8}   # disjoint scene sets
  min_footprint: [10, 12]       # apartment size range (m), either orientation
  max_footprint: [16, 20]
  min_rooms: 4
  max_rooms: 10
  min_room_side: 3              # m
  wall_height: 2.7              # floor to ceiling (m)
  wall_thickness: 0.12          # interior partitions (m)
  exterior_wall_thickness: 0.25
  door_width: [0.9, 1.2]        # m
  door_height: 2.1
  window_prob: 0.5              # per 4 m of exterior wall
  furniture_per_room: [1, 4]
  column_prob: 0.3              # per room
  grid_spacing: 1.0             # SoundSpaces 1 m grid
  agent_radius: 0.2             # clearance from walls/furniture (m)
  min_component_nodes: 10       # a dropped island this big rejects the scene
  min_source_separation: 8.0    # paper: sources >= 8 m apart (geodesic)
  far_start_range: [4.0, 12.0]  # paper: far-target starts 4-12 m from the sources
  min_far_episodes: 500         # paper: scenes must host >= 500 distinct episodes
  max_redraws: 50
render:
  width: 128                    # orig view size
  height: 128
  hfov_deg: 90.0
  camera_height: 1.5            # m
  max_depth: 20.0               # m, where a ray hits nothing
  store_depth: true
