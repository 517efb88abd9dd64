"""`python -m m2h_jax.eval.oracle`: alias kept for existing command lines; the diagnostic
lives in m2h_jax.eval.diagnostics.oracle."""

from m2h_jax.errors import exit_process
from m2h_jax.eval.diagnostics.oracle import main
from m2h_jax.paths import enable_compile_cache

if __name__ == "__main__":
    enable_compile_cache()
    exit_process(main())
