"""m2h_jax.nets"""
