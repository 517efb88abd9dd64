"""`python -m m2h_jax.eval`: see m2h_jax.eval.cli."""

import sys

from m2h_jax.eval.cli import main

sys.exit(main())
