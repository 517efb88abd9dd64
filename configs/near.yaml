# Near-target policy training (python -m m2h_jax.train --env near): pi_Q with the quality
# reward, starting at the target, T = 20. Values here equal the built-in defaults; presets
# (--preset smoke|cpu|paper) apply below this file and --set above it.
ppo:
  rollout: 20          # paper: trajectory rollouts of 20 steps (= one near-target episode)
  near_steps: 20       # T
  reward: l1           # L^R: paper L1 | nmse (orig normalized MSE)
  terminal_coef: 10.0  # -10 L^R_T at t = T - 1
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.1
  epochs: 4
  value_coef: 0.5
  lr: 1.0e-4
  refiner_lr: 5.0e-4
