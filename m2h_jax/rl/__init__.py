"""m2h_jax.rl"""
