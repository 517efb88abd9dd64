"""m2h_jax.acoustics"""
