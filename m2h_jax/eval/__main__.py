"""`python -m m2h_jax.eval`: see m2h_jax.eval.cli."""

from m2h_jax.errors import exit_process
from m2h_jax.eval.cli import main
from m2h_jax.paths import enable_compile_cache

enable_compile_cache()
exit_process(main())
