# Far-target (python -m m2h_jax.train --env far): pi_N with the navigation reward (+1 per
# metre gained), starting 4-12 m away, T = 100 (5 rollouts of 20 steps per episode); the
# composite policy runs pi_N for T_N steps, then pi_Q (trained on near-target first if needed).
# Values here equal the built-in defaults (cycle U = 6, far_steps T = 100, switch_step
# T_N = 80 are left to the presets: the smoke preset shrinks them).
# The research options of the far learners are the nav section (m2h_jax.config.NavConfig;
# each key is also accepted under its earlier name ppo.nav_<key>, as RESULTS.md writes them):
# nav.entropy_coef: pi_N's entropy coefficient (unset: the paper's 0.2); RESULTS.md
# round 3 trains with 0.01. It never changes pi_Q, so the near run is reused.
# nav.start_range: [lo, hi] m, far-target training starts only (a curriculum of closer
# starts, unset: world.far_start_range); validation and evaluation keep the world's range.
# nav.aux_coef: > 0 adds a head on pi_N's GRU state that regresses the target's
# egocentric direction (cos, sin), weighted by this in the PPO loss: a training-only,
# privileged goal descriptor (0: the paper). RESULTS.md round 5 trains with 1.0.
# nav.lr: pi_N's own policy learning rate (unset: ppo.lr, the paper's 1e-4).
# nav.init_from: a far run's directory (runs/far-...): pi_N and its f_R start from its
# latest weights, with a fresh Adam state and lr schedule (unset: random weights).
ppo:
  rollout: 20
