"""m2h_jax.sounds"""
