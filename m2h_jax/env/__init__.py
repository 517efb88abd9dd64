"""m2h_jax.env"""
