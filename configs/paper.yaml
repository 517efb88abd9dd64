# The paper's scale: 24/8/15 train/val/test scenes (Matterport3D counts in Move2Hear §5).
world:
  num_scenes: {train: 24, val: 8, test: 15}
