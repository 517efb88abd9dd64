"""m2h_jax.world"""
