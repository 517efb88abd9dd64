"""m2h_jax.agents"""
