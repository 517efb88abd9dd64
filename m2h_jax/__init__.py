"""m2h_jax: active audio-visual source separation (Move2Hear, ICCV 2021) in JAX/Flax."""

__version__ = "0.1.0"
